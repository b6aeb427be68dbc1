//! What a finished loop hands back ([`LoopOutcome`]), what the process
//! around it knows ([`ProcessFacts`]), and the one function that assembles
//! the two into the [`ControllerReport`] written at exit (its schema is the
//! `controller-report` crate's).

use crate::faults::Faults;
use crate::reporter::ReporterResult;
use controller_report::ControllerReport;
use loop_core::config::WaitStrategy;
use loop_core::cycle::controller_cycle::CycleCounts;
use loop_core::cycle::{ControllerExit, SkipLedger};
use loop_core::protocol::RejectCounts;
use loop_platform::alloc_count::CycleAllocations;
use loop_platform::health::HealthCounts;
use loop_platform::rt::RtReport;
use loop_platform::thread_counters::ThreadCounterReport;
use loop_stats::StoredHistogram;
use loop_transport::ReceiveErrors;

/// What the real-time loop hands back when it ends.
pub(crate) struct LoopOutcome {
    /// How the loop ended.
    pub(crate) exit: ControllerExit,
    /// The cycle machine's counts.
    pub(crate) counts: CycleCounts,
    /// The skipped states.
    pub(crate) skips: SkipLedger,
    /// States refused before they reached the cycle.
    pub(crate) rejected_states: RejectCounts,
    /// Receive errors on the state subscriber.
    pub(crate) receive_errors: ReceiveErrors,
    /// Answers the law saturated.
    pub(crate) saturated: u64,
    /// Ring records the reporter could not keep up with.
    pub(crate) records_dropped: u64,
    /// Allocations in the real-time cycles.
    pub(crate) allocations: CycleAllocations,
    /// Whole memories the real-time thread copied.
    pub(crate) memory_copies_on_rt_thread: u64,
    /// Memories the reporter handed over.
    pub(crate) memories_received: u64,
    /// Wake latency and compute time.
    pub(crate) histograms: Vec<StoredHistogram>,
    /// The real-time thread's counters after its warm-up.
    pub(crate) hygiene: ThreadCounterReport,
}

/// What the process around the loop knows: its set-up, its faults and
/// what its threads did.
pub(crate) struct ProcessFacts<const N: usize> {
    /// The wait strategy.
    pub(crate) wait: WaitStrategy,
    /// What the OS granted.
    pub(crate) rt: RtReport,
    /// The trial learning started at.
    pub(crate) first_trial: u32,
    /// The injected faults.
    pub(crate) faults: Faults,
    /// What the health thread did.
    pub(crate) health: HealthCounts,
    /// What the reporter thread did.
    pub(crate) reporter: ReporterResult<N>,
}

/// The report of a finished loop in its process.
pub(crate) fn assemble<const N: usize>(
    outcome: LoopOutcome,
    facts: ProcessFacts<N>,
) -> ControllerReport<N> {
    let (o, rep) = (outcome, facts.reporter);
    ControllerReport {
        exit: o.exit,
        wait: facts.wait,
        rt: facts.rt,
        first_trial: facts.first_trial,
        answered: o.counts.answered,
        skipped: o.skips.count,
        rejected_states: o.rejected_states,
        receive_errors: o.receive_errors,
        skipped_ticks: o.skips.ticks,
        skipped_ticks_truncated: o.skips.truncated,
        saturated: o.saturated,
        ready_answers: o.counts.ready_answers,
        trials_abandoned: o.counts.abandoned,
        metrics_records_dropped: o.records_dropped,
        checkpoints_written: rep.checkpoints,
        metrics_lines_not_written: rep.metrics_lines_not_written,
        allocations: o.allocations,
        memory_copies_on_rt_thread: o.memory_copies_on_rt_thread,
        memories_received: o.memories_received,
        trials: rep.trials,
        histograms: o.histograms,
        fault_busy_us: facts.faults.busy_ns / 1000,
        fault_bad_torque_every: facts.faults.bad_torque_every,
        fault_hygiene: facts.faults.hygiene,
        hygiene: o.hygiene,
        health: facts.health,
        metrics_rotations: rep.metrics_rotations,
        trials_elided: rep.trials_elided,
        interval_log: rep.interval_log,
        between_trials: rep.between_trials,
    }
}
