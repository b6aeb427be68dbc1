//! The plant's report: what a finished loop hands back ([`LoopOutcome`]),
//! what the process around it knows ([`ProcessFacts`]), and the one
//! function that assembles the two into the [`PlantReport`] written at exit.

use crate::args::Stall;
use crate::faults::{BreakReport, Faults};
use crate::telemetry::TelemetryCounts;
use loop_core::config::Overrun;
use loop_core::cycle::{MissCauses, PlantCycle, PlantExit};
use loop_core::protocol::RejectCounts;
use loop_core::TickId;
use loop_platform::alloc_count::CycleAllocations;
use loop_platform::health::HealthCounts;
use loop_platform::rt::RtReport;
use loop_platform::thread_counters::ThreadCounterReport;
use loop_stats::{LatencyHistogram, Series, StoredHistogram, WindowTails, WindowedTail};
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

/// The cycle's timing histograms (preallocated); the miss accounting is
/// the state machine's (`cycle::MissLedger`).
pub(crate) struct CycleStats {
    pub(crate) wake: LatencyHistogram,
    pub(crate) wake_tail: WindowedTail,
    pub(crate) exec: LatencyHistogram,
    pub(crate) latency: LatencyHistogram,
    pub(crate) slack: LatencyHistogram,
}

impl CycleStats {
    pub(crate) fn new() -> Self {
        CycleStats {
            wake: LatencyHistogram::new(),
            wake_tail: WindowedTail::new(),
            exec: LatencyHistogram::new(),
            latency: LatencyHistogram::new(),
            slack: LatencyHistogram::new(),
        }
    }
}

/// What the real-time loop hands back when it ends.
pub(crate) struct LoopOutcome<const N: usize> {
    /// How the loop ended.
    pub(crate) exit: PlantExit,
    /// Ticks run.
    pub(crate) ticks: u64,
    /// The cycle machine, with its counts and its miss ledger.
    pub(crate) cycle: PlantCycle<N>,
    /// The timing histograms.
    pub(crate) stats: CycleStats,
    /// The faults as given, and the trace break as it ended.
    pub(crate) faults: Faults,
    /// Status records the health thread had no room for.
    pub(crate) status_records_dropped: u64,
    /// Tick records the telemetry thread had no room for.
    pub(crate) telemetry_records_dropped: u64,
    /// Allocations in the real-time cycles.
    pub(crate) allocations: CycleAllocations,
    /// The real-time thread's counters after its warm-up.
    pub(crate) hygiene: ThreadCounterReport,
    /// Receive errors on the torque subscriber.
    pub(crate) receive_errors: ReceiveErrors,
    /// What `plant.overrun` did.
    pub(crate) overruns: crate::overrun::Overruns,
    /// What the driver behind the cycle did.
    pub(crate) driver: plant_hardware::DriverReport,
}

/// What the process around the loop knows: its set-up and its threads.
pub(crate) struct ProcessFacts {
    /// What the OS granted.
    pub(crate) rt: RtReport,
    /// Dead iceoryx2 nodes cleaned at start.
    pub(crate) dead_nodes_cleaned: usize,
    /// What the health thread did.
    pub(crate) health: HealthCounts,
    /// What the telemetry thread did.
    pub(crate) telemetry: TelemetryCounts,
    /// The trace break's report from its opening (None without `--break-us`).
    pub(crate) break_opened: Option<BreakReport>,
}

impl PlantReport {
    /// The report of a finished loop in its process.
    pub(crate) fn assemble<const N: usize>(
        outcome: LoopOutcome<N>,
        facts: ProcessFacts,
    ) -> PlantReport {
        let LoopOutcome {
            exit,
            ticks,
            cycle,
            stats,
            faults,
            status_records_dropped,
            telemetry_records_dropped,
            allocations,
            hygiene,
            receive_errors,
            overruns,
            driver,
        } = outcome;
        let counts = cycle.counts();
        let m = cycle.misses().clone();
        PlantReport {
            exit,
            rt: facts.rt,
            dead_nodes_cleaned: facts.dead_nodes_cleaned,
            ticks,
            trial_ticks: counts.trial_ticks,
            hold_ticks: counts.hold_ticks,
            restarts: counts.restarts,
            controller_losses: counts.controller_losses,
            answered: m.answered,
            missed: m.missed,
            misses_by_cause: m.causes,
            stale_torques: m.stale,
            rejected_torques: m.rejected,
            rejected_answers: cycle.rejects(),
            receive_errors,
            overrun: overruns.policy,
            overrun_skipped_ticks: overruns.skipped,
            overrun_skipped_hold_ticks: overruns.skipped_in_holds,
            min_tick_gap_ns: overruns.min_gap_ns,
            first_miss: m.first_miss,
            missed_ticks: m.missed_ticks,
            missed_ticks_truncated: m.truncated,
            missed_in_abandoned_attempts: m.missed_in_abandoned_attempts,
            allocations,
            hygiene,
            driver,
            histograms: vec![
                StoredHistogram::of(Series::PlantWakeLatency, &stats.wake),
                StoredHistogram::of(Series::PlantCycleExec, &stats.exec),
                StoredHistogram::of(Series::StateToTorque, &stats.latency),
                StoredHistogram::of(Series::Slack, &stats.slack),
            ],
            wake_latency_tails: stats.wake_tail.report(),
            fault_wake_late_us: faults.wake_late_us,
            fault_stall: faults.stall,
            status_records_dropped,
            health: facts.health,
            telemetry_records_dropped,
            telemetry: facts.telemetry,
            break_trace: faults.break_outcome(facts.break_opened),
        }
    }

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

/// The policy of a report that names none.
fn ran_back_to_back() -> Overrun {
    Overrun::CatchUp
}
