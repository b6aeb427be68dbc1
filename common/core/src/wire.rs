//! Fixed-size wire types exchanged between the plant and the controller.
//!
//! Arrays only (no nalgebra types), `#[repr(C)]`, explicit padding, a
//! compile-time size check, and a layout version that is part of every
//! service name and of the type names, so a peer built with another layout
//! never connects silently. The joint samples take the joint count `N` as a
//! const generic (3 by default, the PUMA-3): their size, `48 + 16 N` and
//! `32 + 8 N` bytes, tells every count apart, and iceoryx2 compares sizes
//! when a peer opens a service, so a peer built for another count is
//! refused there.

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::*;

/// Version of the wire layout below; bump it on any change to these types.
pub const WIRE_LAYOUT_VERSION: u32 = 2;

/// `JointState::flags`: this tick is the first of a trial (the plant was reset).
pub const FLAG_TRIAL_START: u32 = 1 << 0;
/// `JointState::flags`: this tick is the last of a trial.
pub const FLAG_TRIAL_END: u32 = 1 << 1;
/// `JointState::flags`: the plant was reset to the trajectory start before this tick.
pub const FLAG_RESET: u32 = 1 << 2;
/// `JointState::flags` / `TorqueCommand::flags`: the sender is shutting down;
/// this is its last sample.
pub const FLAG_SHUTDOWN: u32 = 1 << 3;
/// `JointState::flags`: the run is complete (all trials done); sent once, after the last tick.
pub const FLAG_RUN_COMPLETE: u32 = 1 << 4;
/// `JointState::flags`: the plant holds its safe state (brake) between trials
/// and waits for a controller to answer with [`FLAG_READY`].
pub const FLAG_HOLD: u32 = 1 << 5;
/// `JointState::flags`, with [`FLAG_HOLD`]: the hold follows the completed
/// trial `JointState::trial` (robust learning: the plant waits between
/// trials while the controller prepares the next trial's memory), and
/// `JointState::misses` counts that trial's misses too.
pub const FLAG_BETWEEN_TRIALS: u32 = 1 << 7;
/// `TorqueCommand::flags`: the controller is ready to run trial
/// `TorqueCommand::trial` from its start (answer to a hold, or a request to
/// restart after the plant lost its previous controller).
pub const FLAG_READY: u32 = 1 << 6;

/// The plant's state at one tick of an `N`-joint arm, published at the
/// start of the tick.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("puma_ilc::JointState::v2")
)]
#[repr(C)]
pub struct JointState<const N: usize = 3> {
    /// Tick number since the plant started (never wraps in practice).
    pub seq: u64,
    /// Trial number k, from 1.
    pub trial: u32,
    /// Tick within the trial, from 0.
    pub index: u32,
    /// Scheduled wake-up time of this tick (CLOCK_MONOTONIC, ns).
    pub t_sched_ns: u64,
    /// Actual wake-up time (CLOCK_MONOTONIC, ns).
    pub t_wake_ns: u64,
    /// Time just before publishing (CLOCK_MONOTONIC, ns).
    pub t_publish_ns: u64,
    /// Joint positions (rad, or m for a prismatic joint).
    pub q: [f64; N],
    /// Joint velocities (rad/s, or m/s).
    pub qd: [f64; N],
    /// `FLAG_*` bits.
    pub flags: u32,
    /// Deadline misses the plant has counted so far in this run (a health
    /// counter for observers; it also fills what would be padding).
    pub misses: u32,
}

/// The controller's answer to one state of an `N`-joint arm.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("puma_ilc::TorqueCommand::v2")
)]
#[repr(C)]
pub struct TorqueCommand<const N: usize = 3> {
    /// The `JointState::seq` this command answers.
    pub seq: u64,
    /// The trial of that state.
    pub trial: u32,
    /// `FLAG_*` bits (only `FLAG_SHUTDOWN` is meaningful here).
    pub flags: u32,
    /// Joint torques (N m, or N for a prismatic joint), held over the period.
    pub tau: [f64; N],
    /// Time the controller received the state (CLOCK_MONOTONIC, ns).
    pub t_receive_ns: u64,
    /// Time just before publishing this command (CLOCK_MONOTONIC, ns).
    pub t_send_ns: u64,
}

impl<const N: usize> Default for JointState<N> {
    fn default() -> Self {
        JointState {
            seq: 0,
            trial: 0,
            index: 0,
            t_sched_ns: 0,
            t_wake_ns: 0,
            t_publish_ns: 0,
            q: [0.0; N],
            qd: [0.0; N],
            flags: 0,
            misses: 0,
        }
    }
}

impl<const N: usize> Default for TorqueCommand<N> {
    fn default() -> Self {
        TorqueCommand {
            seq: 0,
            trial: 0,
            flags: 0,
            tau: [0.0; N],
            t_receive_ns: 0,
            t_send_ns: 0,
        }
    }
}

/// Completed trials whose max |e| a [`TelemetrySnapshot`] carries.
pub const TELEMETRY_TRIALS: usize = 64;

/// Once per second of the loop, the plant's housekeeping thread publishes
/// what the last second looked like (for `bench watch`; never on the
/// real-time thread). Latencies in ns, 0 when none was measured.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("puma_ilc::TelemetrySnapshot::v2")
)]
#[repr(C)]
pub struct TelemetrySnapshot {
    /// Snapshots published so far, from 1.
    pub number: u64,
    /// Start of the second (CLOCK_MONOTONIC, ns).
    pub window_start_ns: u64,
    /// Ticks in the second.
    pub ticks: u64,
    /// Plant wake latency p50, p99 and max over the second.
    pub wake_ns: [u64; 3],
    /// State-to-torque latency p50, p99 and max over the second's answered ticks.
    pub state_to_torque_ns: [u64; 3],
    /// Answered ticks in the second.
    pub answered: u64,
    /// Misses since the start of the run, by cause: plant woke late,
    /// controller woke late, controller computed late, delivery late,
    /// unanswered, rejected torque.
    pub misses_by_cause: [u64; 6],
    /// Records the real-time thread could not hand over (ring full).
    pub records_dropped: u64,
    /// The trial in progress (0 while holding before the first).
    pub trial: u32,
    /// Its tick.
    pub index: u32,
    /// Largest |q_d − q| of the trial in progress so far (rad).
    pub trial_max_abs_e: f64,
    /// Number of the first trial in `recent_max_abs_e`.
    pub recent_first_trial: u32,
    /// Completed trials in `recent_max_abs_e` (at most [`TELEMETRY_TRIALS`]).
    pub recent_count: u32,
    /// Largest |e| of the most recent completed trials, oldest first.
    pub recent_max_abs_e: [f64; TELEMETRY_TRIALS],
}

impl Default for TelemetrySnapshot {
    fn default() -> Self {
        TelemetrySnapshot {
            number: 0,
            window_start_ns: 0,
            ticks: 0,
            wake_ns: [0; 3],
            state_to_torque_ns: [0; 3],
            answered: 0,
            misses_by_cause: [0; 6],
            records_dropped: 0,
            trial: 0,
            index: 0,
            trial_max_abs_e: 0.0,
            recent_first_trial: 0,
            recent_count: 0,
            recent_max_abs_e: [0.0; TELEMETRY_TRIALS],
        }
    }
}

/// The size of a [`JointState<N>`] in bytes: no padding, and one size per
/// joint count.
pub const fn joint_state_size(joints: usize) -> usize {
    48 + 16 * joints
}

/// The size of a [`TorqueCommand<N>`] in bytes: no padding, and one size per
/// joint count.
pub const fn torque_command_size(joints: usize) -> usize {
    32 + 8 * joints
}

/// Checks, at compile time, that the samples of `N` joints have the sizes
/// above and the alignment of a `u64`.
macro_rules! assert_joint_layout {
    ($($n:literal)*) => {$(
        const _: () = assert!(core::mem::size_of::<JointState<$n>>() == joint_state_size($n));
        const _: () = assert!(core::mem::align_of::<JointState<$n>>() == 8);
        const _: () = assert!(core::mem::size_of::<TorqueCommand<$n>>() == torque_command_size($n));
        const _: () = assert!(core::mem::align_of::<TorqueCommand<$n>>() == 8);
    )*};
}
assert_joint_layout!(1 2 3 4 5 6 7 8 9 10 11 12);
const _: () = assert!(core::mem::size_of::<JointState>() == 96);
const _: () = assert!(core::mem::size_of::<TorqueCommand>() == 56);
const _: () = assert!(core::mem::size_of::<TelemetrySnapshot>() == 672);
const _: () = assert!(core::mem::align_of::<TelemetrySnapshot>() == 8);
