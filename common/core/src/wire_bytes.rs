//! The wire types as bytes, for a transport that is not shared memory (the
//! cross-host bridge): every field little-endian, in declaration order, no
//! padding, so two hosts of any byte order read the same sample. The
//! encodings are exactly as long as the `#[repr(C)]` types (for 3 joints
//! 96, 56 and 672 bytes: the types have no padding), and a buffer of
//! another length is refused, never guessed at.

use crate::wire::{
    joint_state_size, torque_command_size, JointState, TelemetrySnapshot, TorqueCommand,
    TELEMETRY_TRIALS,
};

/// A byte buffer that is not a sample of the expected type.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("a {what} is {expected} bytes on the wire, this one has {got}")]
pub struct WireBytesError {
    /// The type that was expected.
    pub what: &'static str,
    /// Its length.
    pub expected: usize,
    /// The buffer's length.
    pub got: usize,
}

/// A wire type with a fixed-length little-endian encoding.
pub trait WireBytes: Sized {
    /// Encoded length in bytes.
    const LEN: usize;
    /// The type's name in errors.
    const WHAT: &'static str;
    /// Writes the sample into `out` (exactly [`Self::LEN`] bytes).
    fn encode_into(&self, out: &mut [u8]);
    /// Reads a sample from exactly [`Self::LEN`] bytes.
    fn decode(bytes: &[u8]) -> Result<Self, WireBytesError>;
}

/// Sequential little-endian writer over a slice of the right length.
struct Put<'a> {
    out: &'a mut [u8],
    at: usize,
}

impl Put<'_> {
    fn bytes<const N: usize>(&mut self, b: [u8; N]) {
        self.out[self.at..self.at + N].copy_from_slice(&b);
        self.at += N;
    }
    fn u64(&mut self, v: u64) {
        self.bytes(v.to_le_bytes())
    }
    fn u32(&mut self, v: u32) {
        self.bytes(v.to_le_bytes())
    }
    fn f64(&mut self, v: f64) {
        self.bytes(v.to_le_bytes())
    }
}

/// Sequential little-endian reader over a slice of the right length.
struct Get<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Get<'_> {
    fn bytes<const N: usize>(&mut self) -> [u8; N] {
        let mut b = [0u8; N];
        b.copy_from_slice(&self.bytes[self.at..self.at + N]);
        self.at += N;
        b
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.bytes())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.bytes())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.bytes())
    }
    fn f64s<const N: usize>(&mut self) -> [f64; N] {
        std::array::from_fn(|_| self.f64())
    }
    fn u64s<const N: usize>(&mut self) -> [u64; N] {
        std::array::from_fn(|_| self.u64())
    }
}

fn checked<T: WireBytes>(bytes: &[u8]) -> Result<Get<'_>, WireBytesError> {
    if bytes.len() == T::LEN {
        Ok(Get { bytes, at: 0 })
    } else {
        Err(WireBytesError {
            what: T::WHAT,
            expected: T::LEN,
            got: bytes.len(),
        })
    }
}

fn put(out: &mut [u8], len: usize) -> Put<'_> {
    assert_eq!(out.len(), len, "encode_into needs exactly {len} bytes");
    Put { out, at: 0 }
}

impl<const N: usize> WireBytes for JointState<N> {
    const LEN: usize = joint_state_size(N);
    const WHAT: &'static str = "JointState";

    fn encode_into(&self, out: &mut [u8]) {
        let mut p = put(out, Self::LEN);
        p.u64(self.seq);
        p.u32(self.trial);
        p.u32(self.index);
        p.u64(self.t_sched_ns);
        p.u64(self.t_wake_ns);
        p.u64(self.t_publish_ns);
        self.q.iter().for_each(|v| p.f64(*v));
        self.qd.iter().for_each(|v| p.f64(*v));
        p.u32(self.flags);
        p.u32(self.misses);
    }

    fn decode(bytes: &[u8]) -> Result<Self, WireBytesError> {
        let mut g = checked::<Self>(bytes)?;
        Ok(JointState {
            seq: g.u64(),
            trial: g.u32(),
            index: g.u32(),
            t_sched_ns: g.u64(),
            t_wake_ns: g.u64(),
            t_publish_ns: g.u64(),
            q: g.f64s(),
            qd: g.f64s(),
            flags: g.u32(),
            misses: g.u32(),
        })
    }
}

impl<const N: usize> WireBytes for TorqueCommand<N> {
    const LEN: usize = torque_command_size(N);
    const WHAT: &'static str = "TorqueCommand";

    fn encode_into(&self, out: &mut [u8]) {
        let mut p = put(out, Self::LEN);
        p.u64(self.seq);
        p.u32(self.trial);
        p.u32(self.flags);
        self.tau.iter().for_each(|v| p.f64(*v));
        p.u64(self.t_receive_ns);
        p.u64(self.t_send_ns);
    }

    fn decode(bytes: &[u8]) -> Result<Self, WireBytesError> {
        let mut g = checked::<Self>(bytes)?;
        Ok(TorqueCommand {
            seq: g.u64(),
            trial: g.u32(),
            flags: g.u32(),
            tau: g.f64s(),
            t_receive_ns: g.u64(),
            t_send_ns: g.u64(),
        })
    }
}

impl WireBytes for TelemetrySnapshot {
    const LEN: usize = 672;
    const WHAT: &'static str = "TelemetrySnapshot";

    fn encode_into(&self, out: &mut [u8]) {
        let mut p = put(out, Self::LEN);
        p.u64(self.number);
        p.u64(self.window_start_ns);
        p.u64(self.ticks);
        self.wake_ns.iter().for_each(|v| p.u64(*v));
        self.state_to_torque_ns.iter().for_each(|v| p.u64(*v));
        p.u64(self.answered);
        self.misses_by_cause.iter().for_each(|v| p.u64(*v));
        p.u64(self.records_dropped);
        p.u32(self.trial);
        p.u32(self.index);
        p.f64(self.trial_max_abs_e);
        p.u32(self.recent_first_trial);
        p.u32(self.recent_count);
        self.recent_max_abs_e.iter().for_each(|v| p.f64(*v));
    }

    fn decode(bytes: &[u8]) -> Result<Self, WireBytesError> {
        let mut g = checked::<Self>(bytes)?;
        Ok(TelemetrySnapshot {
            number: g.u64(),
            window_start_ns: g.u64(),
            ticks: g.u64(),
            wake_ns: g.u64s(),
            state_to_torque_ns: g.u64s(),
            answered: g.u64(),
            misses_by_cause: g.u64s(),
            records_dropped: g.u64(),
            trial: g.u32(),
            index: g.u32(),
            trial_max_abs_e: g.f64(),
            recent_first_trial: g.u32(),
            recent_count: g.u32(),
            recent_max_abs_e: g.f64s::<TELEMETRY_TRIALS>(),
        })
    }
}

// The encodings are the types' sizes: no padding is left out or invented.
const _: () = assert!(<JointState as WireBytes>::LEN == core::mem::size_of::<JointState>());
const _: () = assert!(<TorqueCommand as WireBytes>::LEN == core::mem::size_of::<TorqueCommand>());
const _: () = assert!(<JointState<7> as WireBytes>::LEN == core::mem::size_of::<JointState<7>>());
const _: () =
    assert!(<TorqueCommand<7> as WireBytes>::LEN == core::mem::size_of::<TorqueCommand<7>>());
const _: () =
    assert!(<TelemetrySnapshot as WireBytes>::LEN == core::mem::size_of::<TelemetrySnapshot>());

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip<T: WireBytes + PartialEq + std::fmt::Debug>(v: &T) -> Vec<u8> {
        let mut buf = vec![0u8; T::LEN];
        v.encode_into(&mut buf);
        assert_eq!(&T::decode(&buf).unwrap(), v);
        buf
    }

    #[test]
    fn every_field_survives_and_lands_where_the_layout_says() {
        let s = JointState {
            seq: 0x0102_0304_0506_0708,
            trial: 7,
            index: 2999,
            t_sched_ns: 11,
            t_wake_ns: 12,
            t_publish_ns: 13,
            q: [1.5, -2.25, 3.0],
            qd: [f64::MIN_POSITIVE, -0.0, 1e300],
            flags: 0x21,
            misses: 9,
        };
        let b = round_trip(&s);
        assert_eq!(b[..8], [8, 7, 6, 5, 4, 3, 2, 1], "seq little-endian first");
        assert_eq!(b[88..92], 0x21u32.to_le_bytes(), "flags at offset 88");
        let t = TorqueCommand {
            seq: 5,
            trial: 2,
            flags: 1,
            tau: [10.0, -20.0, f64::MAX],
            t_receive_ns: u64::MAX,
            t_send_ns: 3,
        };
        let b = round_trip(&t);
        assert_eq!(b[48..56], 3u64.to_le_bytes(), "t_send last");
        let mut m = TelemetrySnapshot {
            number: 4,
            misses_by_cause: [1, 2, 3, 4, 5, 6],
            recent_count: 64,
            ..Default::default()
        };
        m.recent_max_abs_e[63] = 0.125;
        let b = round_trip(&m);
        assert_eq!(b[664..672], 0.125f64.to_le_bytes(), "the last trial last");
    }

    #[test]
    fn a_buffer_of_another_length_is_refused_with_both_lengths() {
        let e = TorqueCommand::<3>::decode(&[0u8; 55]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "a TorqueCommand is 56 bytes on the wire, this one has 55"
        );
        assert!(JointState::<3>::decode(&[0u8; 97]).is_err());
        assert!(TelemetrySnapshot::decode(&[]).is_err());
        // A sample of another joint count is another length, so refused.
        let six = [0u8; joint_state_size(6)];
        assert_eq!(
            JointState::<3>::decode(&six).unwrap_err().to_string(),
            "a JointState is 96 bytes on the wire, this one has 144"
        );
        assert!(JointState::<6>::decode(&six).is_ok());
        assert!(TorqueCommand::<7>::decode(&[0u8; 88]).is_ok());
    }

    #[test]
    fn a_seven_joint_sample_keeps_every_joint_in_order() {
        let s = JointState::<7> {
            seq: 1,
            q: std::array::from_fn(|i| i as f64 + 0.5),
            qd: std::array::from_fn(|i| -(i as f64)),
            flags: 0x21,
            ..Default::default()
        };
        let b = round_trip(&s);
        assert_eq!(
            b[40..48],
            0.5f64.to_le_bytes(),
            "q[0] after the three times"
        );
        assert_eq!(b[88..96], 6.5f64.to_le_bytes(), "q[6]");
        assert_eq!(
            b[144..152],
            (-6.0f64).to_le_bytes(),
            "qd[6] last of the joints"
        );
        assert_eq!(b[152..156], 0x21u32.to_le_bytes(), "then the flags");
        let t = TorqueCommand::<7> {
            tau: std::array::from_fn(|i| 10.0 * i as f64),
            t_send_ns: 9,
            ..Default::default()
        };
        let b = round_trip(&t);
        assert_eq!(b[64..72], 60.0f64.to_le_bytes(), "tau[6]");
        assert_eq!(b[80..88], 9u64.to_le_bytes(), "t_send last");
    }
}
