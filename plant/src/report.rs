//! What a finished loop hands back ([`LoopOutcome`]), what the process
//! around it knows ([`ProcessFacts`]), and the one function that assembles
//! the two into the [`PlantReport`] written at exit (its schema is the
//! `plant-report` crate's).

use crate::faults::Faults;
use loop_core::cycle::{PlantCycle, PlantExit};
use loop_platform::alloc_count::CycleAllocations;
use loop_platform::health::HealthCounts;
use loop_platform::rt::RtReport;
use loop_platform::thread_counters::ThreadCounterReport;
use loop_stats::{LatencyHistogram, Series, StoredHistogram, WindowedTail};
use loop_transport::ReceiveErrors;
use plant_report::{BreakReport, PlantReport, TelemetryCounts};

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
