//! The controller process's report, as it writes it at exit
//! (`--stats-out`) and as the bench reads it: what the loop answered and
//! skipped, each trial's metrics, what the law's between-trials half took,
//! what the operating system granted, and the faults injected. Schema
//! only: the controller fills it (`controller::report::assemble`), every
//! reader takes it from here.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

use ilc::laws::BetweenTrialsTime;
use ilc::metrics::TrialMetrics;
use loop_core::config::WaitStrategy;
use loop_core::cycle::ControllerExit;
use loop_core::protocol::RejectCounts;
use loop_core::TickId;
use loop_platform::alloc_count::CycleAllocations;
use loop_platform::health::HealthCounts;
use loop_platform::rt::RtReport;
use loop_platform::thread_counters::ThreadCounterReport;
use loop_stats::intervals::HlogCounts;
use loop_stats::StoredHistogram;
use loop_transport::ReceiveErrors;
use serde::{Deserialize, Serialize};

/// The controller's statistics for an arm of `N` joints, written at exit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerReport<const N: usize = 3> {
    /// How the run ended.
    pub exit: ControllerExit,
    /// Wait strategy used.
    pub wait: WaitStrategy,
    /// What the OS granted.
    pub rt: RtReport,
    /// Trial learning resumed at (1 when fresh).
    pub first_trial: u32,
    /// Trial states received and answered with a torque.
    pub answered: u64,
    /// Trial states skipped: older ones queued behind a newer one, and ones
    /// that never arrived (overwritten while descheduled).
    pub skipped: u64,
    /// States refused before they reached the cycle (a plant that breaks
    /// the wire contract), by cause.
    #[serde(default)]
    pub rejected_states: RejectCounts,
    /// iceoryx2 errors receiving states, by cause (each ends that wait's
    /// receive; the state is skipped if it never came through).
    #[serde(default)]
    pub receive_errors: ReceiveErrors,
    /// The skipped ticks (up to `MAX_RECORDED_TICKS`), for the offline replay.
    pub skipped_ticks: Vec<TickId>,
    /// True when more were skipped than `skipped_ticks` holds.
    pub skipped_ticks_truncated: bool,
    /// Answers whose torque the law saturated at `plant.torque-limit`.
    #[serde(default)]
    pub saturated: u64,
    /// Hold states answered with READY.
    pub ready_answers: u64,
    /// Trials abandoned mid-way (the plant lost us and restarted the trial); the
    /// memory was restored to the start of that trial each time.
    pub trials_abandoned: u32,
    /// Ring records the reporter could not keep up with.
    pub metrics_records_dropped: u64,
    /// Checkpoints written.
    pub checkpoints_written: u32,
    /// Trial lines that could not be appended to `--metrics-out` (disk full).
    #[serde(default)]
    pub metrics_lines_not_written: u64,
    /// Allocations in the real-time cycles.
    pub allocations: CycleAllocations,
    /// Whole learning memories the real-time thread copied (0: every trial
    /// boundary is an O(1) swap; copies happen on the reporter thread).
    #[serde(default)]
    pub memory_copies_on_rt_thread: u64,
    /// Memories the reporter handed over to the real-time thread (robust:
    /// one per trial; both modes: one per abandoned trial).
    #[serde(default)]
    pub memories_received: u64,
    /// Trial metrics, in order.
    pub trials: Vec<TrialMetrics<N>>,
    /// controller wake latency and compute time.
    pub histograms: Vec<StoredHistogram>,
    /// Busy wait injected per cycle (us); non-zero only in fault-injection runs.
    pub fault_busy_us: u64,
    /// Bad torque injected every N answers; non-zero only in fault-injection runs.
    pub fault_bad_torque_every: u64,
    /// The injected hygiene regression, if any (`--fault-hygiene`).
    #[serde(default)]
    pub fault_hygiene: Option<HygieneFault>,
    /// Page faults, context switches and system calls of the real-time
    /// thread after its warm-up.
    #[serde(default)]
    pub hygiene: ThreadCounterReport,
    /// What the health thread did (watchdog pings).
    #[serde(default)]
    pub health: HealthCounts,
    /// Times `--metrics-out` was rotated (`--metrics-keep`).
    #[serde(default)]
    pub metrics_rotations: u32,
    /// Completed trials left out of `trials` (`--metrics-keep`: the report
    /// keeps the last N).
    #[serde(default)]
    pub trials_elided: u64,
    /// What the reporter wrote to the interval log (`--hlog`).
    #[serde(default)]
    pub interval_log: HlogCounts,
    /// What the law's between-trials half took, against its budget.
    #[serde(default)]
    pub between_trials: BetweenTrialsTime,
}

impl<const N: usize> ControllerReport<N> {
    /// The exit code of the process that wrote this report.
    pub fn exit_code(&self) -> u8 {
        match self.exit {
            ControllerExit::RunComplete
            | ControllerExit::PlantStopped
            | ControllerExit::StoppedBySignal => loop_transport::process::OK,
            ControllerExit::PlantLost => loop_transport::process::PEER_LOST,
        }
    }

    /// The one-line summary printed at exit.
    pub fn summary(&self) -> String {
        format!(
            "{:?}: {} states answered, {} skipped, {} malformed states refused, {} trials reported, {} checkpoints, {} receive errors{}; between trials: longest {:.3} ms of a {} ms budget, {} past it",
            self.exit,
            self.answered,
            self.skipped,
            self.rejected_states.total(),
            self.trials.len(),
            self.checkpoints_written,
            self.receive_errors.total(),
            self.receive_errors.causes_text(),
            self.between_trials.max_ns as f64 / 1e6,
            self.between_trials.budget_ns as f64 / 1e6,
            self.between_trials.over_budget,
        )
    }
}

/// One kind of injected hygiene regression (`--fault-hygiene`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum HygieneFault {
    /// One heap allocation per cycle.
    Alloc,
    /// One `write(2)`-family call to a file per cycle.
    Write,
    /// One contended mutex per cycle.
    Lock,
    /// One fresh page touched per cycle.
    Page,
}

impl HygieneFault {
    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Alloc => "alloc",
            Self::Write => "write",
            Self::Lock => "lock",
            Self::Page => "page",
        }
    }
}
