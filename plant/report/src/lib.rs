//! The plant process's report, as it writes it at exit (`--stats-out`)
//! and as the bench reads it: what the loop did, tick by tick counted, what
//! the operating system granted, what the driver behind the cycle did, and
//! the faults injected. Schema only: the plant fills it
//! (`plant::report::assemble`), every reader takes it from here.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

use loop_core::config::Overrun;
use loop_core::cycle::{MissCauses, PlantExit};
use loop_core::protocol::RejectCounts;
use loop_core::TickId;
use loop_platform::alloc_count::CycleAllocations;
use loop_platform::ftrace::BreakHit;
use loop_platform::health::HealthCounts;
use loop_platform::rt::RtReport;
use loop_platform::thread_counters::ThreadCounterReport;
use loop_stats::intervals::HlogCounts;
use loop_stats::{StoredHistogram, WindowTails};
use loop_transport::ReceiveErrors;
use serde::{Deserialize, Serialize};

/// The plant's statistics, written at exit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantReport {
    /// How the run ended.
    pub exit: PlantExit,
    /// What the driver behind the cycle did (`plant.hardware`): its calls,
    /// their longest times, and the failure that ended the run, if any.
    #[serde(default)]
    pub driver: plant_hardware::DriverReport,
    /// What the OS granted.
    pub rt: RtReport,
    /// Dead iceoryx2 nodes cleaned at start.
    pub dead_nodes_cleaned: usize,
    /// Ticks run, holds included (one wake-latency sample each).
    pub ticks: u64,
    /// Ticks inside trials (answered + missed).
    pub trial_ticks: u64,
    /// Ticks spent holding the safe state, waiting for a controller.
    pub hold_ticks: u64,
    /// Trials restarted from their beginning because the controller was lost or replaced.
    pub restarts: u32,
    /// Times the controller was declared lost (or left) while a trial ran.
    pub controller_losses: u32,
    /// Ticks answered in time with an accepted torque.
    pub answered: u64,
    /// Ticks that missed (answered + missed = trial_ticks).
    pub missed: u64,
    /// Misses by cause.
    pub misses_by_cause: MissCauses,
    /// Answers that arrived after their deadline (discarded, never integrated).
    pub stale_torques: u64,
    /// Torques rejected as NaN, infinite or over the limit.
    pub rejected_torques: u64,
    /// Answers refused before they reached the cycle (a controller that
    /// breaks the wire contract), by cause.
    #[serde(default)]
    pub rejected_answers: RejectCounts,
    /// iceoryx2 errors receiving answers, by cause (each ends that tick's
    /// receive; the tick misses if no answer came).
    #[serde(default)]
    pub receive_errors: ReceiveErrors,
    /// The overrun policy the loop ran with (`plant.overrun`; a report
    /// without the key ran its late ticks back to back).
    #[serde(default = "ran_back_to_back")]
    pub overrun: Overrun,
    /// Ticks dropped by `plant.overrun = "skip"`. Each dropped trial tick
    /// is also a miss (plant woke late) with its fallback, and in
    /// `missed_ticks`; a dropped hold tick brakes, as every hold tick does.
    #[serde(default)]
    pub overrun_skipped_ticks: u64,
    /// Of `overrun_skipped_ticks`, those of holds between trials.
    #[serde(default)]
    pub overrun_skipped_hold_ticks: u64,
    /// The closest two ticks that ran, wake to wake (ns): at least half a
    /// period under `skip` (None before two ticks ran).
    #[serde(default)]
    pub min_tick_gap_ns: Option<u64>,
    /// First missed tick, if any.
    pub first_miss: Option<TickId>,
    /// Every tick at which the fallback was applied (up to [`loop_core::miss_fallback::MAX_RECORDED_TICKS`]),
    /// so the run can be replayed offline bit for bit.
    pub missed_ticks: Vec<TickId>,
    /// True when more misses happened than `missed_ticks` holds.
    pub missed_ticks_truncated: bool,
    /// Misses in trial attempts that were abandoned and restarted: counted in
    /// `missed`, but not listed in `missed_ticks` (the restart erased their effect).
    pub missed_in_abandoned_attempts: u64,
    /// Allocations in the real-time cycles.
    pub allocations: CycleAllocations,
    /// Page faults, context switches and system calls of the real-time
    /// thread after its warm-up.
    #[serde(default)]
    pub hygiene: ThreadCounterReport,
    /// wake latency, cycle execution, state-to-torque latency, slack.
    pub histograms: Vec<StoredHistogram>,
    /// Wake latency's 1 % tail in each window of the run (what `bench ci`
    /// compares with the floor's windows).
    #[serde(default)]
    pub wake_latency_tails: WindowTails,
    /// The injected late wake (us; 0 = none): see `--fault-wake-late-us`.
    #[serde(default)]
    pub fault_wake_late_us: u64,
    /// The injected stall, if any: see `--fault-stall`.
    #[serde(default)]
    pub fault_stall: Option<Stall>,
    /// Status records the health thread had no room for.
    #[serde(default)]
    pub status_records_dropped: u64,
    /// What the health thread did (watchdog pings, status lines).
    #[serde(default)]
    pub health: HealthCounts,
    /// Tick records the telemetry thread did not get (its ring was full):
    /// the interval log and the watchers miss them, the report does not.
    #[serde(default)]
    pub telemetry_records_dropped: u64,
    /// What the telemetry thread wrote and published.
    #[serde(default)]
    pub telemetry: TelemetryCounts,
    /// What `--break-us` did (None without it).
    #[serde(default)]
    pub break_trace: Option<BreakReport>,
}

impl PlantReport {
    /// The exit code of the process that wrote this report.
    pub fn exit_code(&self) -> u8 {
        match self.exit {
            PlantExit::Completed | PlantExit::StoppedBySignal => loop_transport::process::OK,
            PlantExit::ControllerLost | PlantExit::ControllerLeft => {
                loop_transport::process::PEER_LOST
            }
            PlantExit::HardwareFailed => loop_transport::process::HARDWARE_FAILED,
        }
    }

    /// The one-line summary printed at exit.
    pub fn summary(&self) -> String {
        format!(
            "{:?}: {} ticks in trials, {} answered, {} missed ({} unanswered, {} rejected), {} held, {} restarts, {} malformed answers refused, {} receive errors{}, {} ticks skipped after overruns; hardware `{}`: longest read {:.1} us, longest write {:.1} us, {} calls over a period",
            self.exit,
            self.trial_ticks,
            self.answered,
            self.missed,
            self.misses_by_cause.unanswered,
            self.rejected_torques,
            self.hold_ticks,
            self.restarts,
            self.rejected_answers.total(),
            self.receive_errors.total(),
            self.receive_errors.causes_text(),
            self.overrun_skipped_ticks,
            self.driver.name,
            self.driver.worst_read_ns as f64 / 1e3,
            self.driver.worst_write_ns as f64 / 1e3,
            self.driver.calls_over_a_period,
        )
    }
}

/// An injected stall of the plant (`--fault-stall`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stall {
    /// The tick before which the plant stalls.
    pub at: TickId,
    /// How long (ms).
    pub ms: u64,
}

/// What `--break-us` did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BreakReport {
    /// The limit (us).
    pub limit_us: u64,
    /// The tick that passed it, if one did.
    pub hit: Option<BreakHit>,
    /// Why no trace could be marked (tracefs missing, no permission).
    pub problem: Option<String>,
}

/// What the telemetry thread reports at the end.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TelemetryCounts {
    /// The interval log.
    pub hlog: HlogCounts,
    /// Snapshots published for watchers.
    pub snapshots: u64,
    /// Why there were none, when the service could not be opened (empty: it was).
    pub publish_problem: String,
}

/// The policy of a report that names none.
fn ran_back_to_back() -> Overrun {
    Overrun::CatchUp
}
