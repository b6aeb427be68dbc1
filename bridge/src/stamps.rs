//! The loop's time stamps across two clocks.
//!
//! Each host stamps with its own CLOCK_MONOTONIC, and two hosts' clocks
//! share no origin. The controller's host sends, with each torque, when its
//! bridge received the state from the network (`r_in`), when it published
//! it to the controller (`r_pub`, the state's `t_publish` there) and when
//! it sent the torque back (`r_out`). The plant's bridge keeps, per seq,
//! when it sent the state (`t_forwarded`). From durations alone it then
//!
//! - writes the torque's `t_receive` and `t_send` in the plant's clock, the
//!   controller's own shares (its wake, its compute) unchanged, so that the
//!   whole network lies in the plant's "delivery" share, where a late or
//!   lost network sample is booked;
//! - measures the network's round trip: the time the state and its torque
//!   spent between the two bridges, less the remote host's residence.

use loop_core::wire::TorqueCommand;

/// The controller-side bridge's stamps, carried after the torque's bytes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RemoteStamps {
    /// The state arrived from the network (remote clock, ns).
    pub r_in: u64,
    /// The state was published to the controller (remote clock, ns).
    pub r_pub: u64,
    /// The torque was sent to the network (remote clock, ns).
    pub r_out: u64,
}

/// Length of [`RemoteStamps`] on the wire.
pub const REMOTE_STAMPS_LEN: usize = 24;

impl RemoteStamps {
    /// Little-endian, `r_in`, `r_pub`, `r_out`.
    pub fn encode(&self) -> [u8; REMOTE_STAMPS_LEN] {
        let mut b = [0u8; REMOTE_STAMPS_LEN];
        b[..8].copy_from_slice(&self.r_in.to_le_bytes());
        b[8..16].copy_from_slice(&self.r_pub.to_le_bytes());
        b[16..].copy_from_slice(&self.r_out.to_le_bytes());
        b
    }

    /// The inverse of [`RemoteStamps::encode`]; None for another length.
    pub fn decode(b: &[u8]) -> Option<Self> {
        let word = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"));
        (b.len() == REMOTE_STAMPS_LEN).then(|| RemoteStamps {
            r_in: word(0),
            r_pub: word(8),
            r_out: word(16),
        })
    }
}

/// Rewrites `cmd`'s `t_receive` and `t_send` into the plant's clock: the
/// controller woke `t_receive − r_pub` after its state was published and
/// computed `t_send − t_receive`; both are laid from `t_forwarded`, when
/// the plant's bridge sent the state.
pub fn into_plant_clock<const N: usize>(
    cmd: &mut TorqueCommand<N>,
    remote: &RemoteStamps,
    t_forwarded: u64,
) {
    let wake = cmd.t_receive_ns.saturating_sub(remote.r_pub);
    let compute = cmd.t_send_ns.saturating_sub(cmd.t_receive_ns);
    cmd.t_receive_ns = t_forwarded + wake;
    cmd.t_send_ns = cmd.t_receive_ns + compute;
}

/// The network's round trip of one tick: from the state's sending to the
/// torque's arrival at the plant's bridge, less the remote host's residence
/// (`r_out − r_in`). Saturates at 0 on stamps that contradict each other.
pub fn network_round_trip(t_forwarded: u64, t_arrived: u64, remote: &RemoteStamps) -> u64 {
    let residence = remote.r_out.saturating_sub(remote.r_in);
    t_arrived
        .saturating_sub(t_forwarded)
        .saturating_sub(residence)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_controllers_shares_keep_their_length_and_the_network_goes_to_delivery() {
        // Remote clock 1e9 ahead. The state left the plant's bridge at 1000,
        // crossed in 300, waited 5 in the remote bridge, the controller woke
        // 20 later and computed 7, the torque crossed back in 400.
        let (t_fwd, off) = (1_000u64, 1_000_000_000u64);
        let remote = RemoteStamps {
            r_in: off + 1_300,
            r_pub: off + 1_305,
            r_out: off + 1_335,
        };
        let mut cmd: TorqueCommand = TorqueCommand {
            t_receive_ns: off + 1_325,
            t_send_ns: off + 1_332,
            ..Default::default()
        };
        into_plant_clock(&mut cmd, &remote, t_fwd);
        assert_eq!(
            cmd.t_receive_ns, 1_020,
            "wake of 20 from the state's sending"
        );
        assert_eq!(cmd.t_send_ns, 1_027, "compute of 7");
        let arrived = 1_335 + 400;
        assert_eq!(network_round_trip(t_fwd, arrived, &remote), 700);
        // The delivery share the plant will see holds both legs and both residences.
        assert_eq!(arrived - cmd.t_send_ns, 708);
    }

    #[test]
    fn stamps_cross_as_24_bytes_and_nothing_else_decodes() {
        let s = RemoteStamps {
            r_in: 1,
            r_pub: u64::MAX,
            r_out: 3,
        };
        assert_eq!(RemoteStamps::decode(&s.encode()), Some(s));
        assert_eq!(RemoteStamps::decode(&[0; 23]), None);
    }

    #[test]
    fn contradicting_stamps_saturate_instead_of_wrapping() {
        let remote = RemoteStamps {
            r_in: 10,
            r_pub: 50,
            r_out: 1_000,
        };
        assert_eq!(network_round_trip(100, 200, &remote), 0);
        let mut cmd: TorqueCommand = TorqueCommand {
            t_receive_ns: 40,
            t_send_ns: 30,
            ..Default::default()
        };
        into_plant_clock(&mut cmd, &remote, 7);
        assert_eq!((cmd.t_receive_ns, cmd.t_send_ns), (7, 7));
    }
}
