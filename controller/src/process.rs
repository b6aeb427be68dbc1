//! The controller process: waits for each state, computes the DO-ILC torque,
//! publishes it and notifies, then updates its learning memory (design §3).
//!
//! The real-time cycle allocates nothing, takes no lock and does no I/O. Per
//! tick it pushes the errors and z into a wait-free ring; a normal-priority
//! reporter thread turns them into trial metrics, keeps a shadow of the
//! learning memory (the same additions in the same order, so the same bits)
//! and writes the checkpoint after every completed trial.
//!
//! Joining: the controller only runs a trial it saw start. To a hold state
//! (or mid-trial, when it did not see the start) it answers READY(k), k the
//! trial it will run next (1, or the checkpoint's next trial); the plant then
//! starts trial k from its reset state.

use crate::checkpoint;
use crate::hygiene_fault::{HygieneFault, Injector};
use crate::law::{DoIlc, LearningMemory};
use crate::learning::{LearningPolicy, TrialVerdict};
use crate::lockstep::Resume;
use crate::metrics::{MetricsAccumulator, TrialMetrics};
use common::alloc_count::{self, CycleAllocations};
use common::cli::ConfigArgs;
use common::clock::{self, Wake};
use common::config::{LearningMode, WaitStrategy};
use common::deadline::DeadlineTimer;
use common::exit::ProcessError;
use common::health::{HealthCounts, HealthThread, Heartbeat, StatusOut};
use common::hygiene::{CycleHygiene, HygieneMeter};
use common::intervals::{HlogCounts, HlogSink, NONE};
use common::ipc::{self, ControllerPorts, LoopServices};
use common::rt::{self, RtReport, RtRequest};
use common::spsc;
use common::stats::{LatencyHistogram, StoredHistogram};
use common::wire::*;
use common::{Config, TickId};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of the controller process.
#[derive(Debug, Clone, clap::Args)]
pub struct ControllerArgs {
    #[command(flatten)]
    /// Configuration.
    pub config: ConfigArgs,
    /// Write the statistics report (JSON) here at exit (`-`: standard
    /// output; the trial rows then go to standard error).
    #[arg(long, value_name = "FILE")]
    pub stats_out: Option<PathBuf>,
    /// Append one JSON line of metrics per completed trial to this file.
    #[arg(long, value_name = "FILE")]
    pub metrics_out: Option<PathBuf>,
    /// Rotate `--metrics-out` to `<file>.1` every N trials (0: never), so a
    /// run until stopped keeps at most 2 × N trial lines on disk; the report
    /// (`--stats-out`) then keeps the last N trials.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub metrics_keep: u64,
    /// Learning checkpoint, written atomically after every completed trial
    /// (default: `<services.prefix>-checkpoint.json` in the working folder).
    #[arg(long, value_name = "FILE")]
    pub checkpoint: Option<PathBuf>,
    /// Resume learning from the checkpoint (refused, with the reason, if it
    /// is damaged or was learned under another configuration).
    #[arg(long)]
    pub resume: bool,
    /// Resume when the checkpoint exists, start fresh when it does not (for
    /// service managers; a damaged checkpoint is still refused).
    #[arg(long, conflicts_with = "resume")]
    pub resume_if_present: bool,
    /// Wait strategy (overrides controller.wait).
    #[arg(long, value_enum)]
    pub wait: Option<WaitStrategy>,
    /// Fail if any real-time setting is refused (overrides rt.strict).
    #[arg(long)]
    pub strict: bool,
    /// Write one-second interval histograms here (HdrHistogram interval
    /// log, `.hlog`), from the reporter thread.
    #[arg(long, value_name = "FILE")]
    pub hlog: Option<PathBuf>,
    /// How long to wait for the plant to appear and start its clock (s).
    #[arg(long, default_value_t = 30.0, value_name = "S")]
    pub connect_timeout: f64,
    /// Print nothing but errors and trial rows.
    #[arg(long)]
    pub quiet: bool,
    /// FAULT INJECTION, for testing the CI gate: busy-wait this long (us) in
    /// every cycle between receiving the state and sending the torque.
    #[arg(long, hide = true, default_value_t = 0, value_name = "US")]
    pub fault_busy_us: u64,
    /// FAULT INJECTION, for testing the plant's torque checks: every Nth
    /// answer carries a bad torque (NaN, +inf, then 1e9 N m, in turn).
    #[arg(long, hide = true, default_value_t = 0, value_name = "N")]
    pub fault_bad_torque_every: u64,
    /// FAULT INJECTION, for testing the CI gate's hygiene checks: one
    /// allocation, file write, contended lock or fresh page in every cycle.
    #[arg(long, hide = true, value_enum, value_name = "KIND")]
    pub fault_hygiene: Option<HygieneFault>,
}

/// How the controller's run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerExit {
    /// The plant announced the end of the run.
    RunComplete,
    /// The plant announced its shutdown.
    PlantStopped,
    /// SIGINT/SIGTERM.
    StoppedBySignal,
    /// No state within the watchdog period.
    PlantLost,
}

/// The controller's statistics, written at exit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerReport {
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
    pub trials: Vec<TrialMetrics>,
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
    pub hygiene: CycleHygiene,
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
}

/// Names of the controller's histograms.
pub mod hist {
    /// t_receive − t_publish.
    pub const WAKE_LATENCY: &str = "controller_wake_latency";
    /// t_send − t_receive.
    pub const COMPUTE: &str = "controller_compute";
}

/// Record flag: the trial in progress was abandoned (discard its partial sums).
const RECORD_ABANDON: u32 = 1 << 31;
/// Record flag: close the trial now. Carries no sample. Paper mode sends it
/// when the trial ended without its last tick reaching the controller; robust
/// mode sends it for every trial, once the plant has said how many misses the
/// trial had (in `misses`), and waits for the next memory.
const RECORD_CLOSE: u32 = 1 << 30;

/// Memories travelling between the real-time thread and the reporter, in
/// rings that never allocate: a few buffers circulate, none is freed on the
/// real-time thread.
const MEMORY_RING: usize = 4;

/// What the real-time cycle hands the reporter, per tick.
#[derive(Debug, Clone, Copy)]
struct TickRecord {
    trial: u32,
    index: u32,
    flags: u32,
    /// With `RECORD_CLOSE` in robust mode: the plant's misses in the trial.
    misses: u32,
    e: Vector3<f64>,
    ed: Vector3<f64>,
    z: Vector3<f64>,
    /// The state's scheduled tick (the interval clock; 0 in a marker).
    t_ns: u64,
    /// Wake latency and compute time (ns), in [`SERIES`] order.
    timings: [u64; 2],
}

/// The histograms of the controller's interval log, in `TickRecord::timings` order.
const SERIES: [&str; 2] = [hist::WAKE_LATENCY, hist::COMPUTE];

impl TickRecord {
    /// A record that carries no sample (`RECORD_*` flags).
    fn marker(trial: u32, flags: u32, misses: u32) -> Self {
        TickRecord {
            trial,
            index: 0,
            flags,
            misses,
            e: Vector3::zeros(),
            ed: Vector3::zeros(),
            z: Vector3::zeros(),
            t_ns: 0,
            timings: [NONE; 2],
        }
    }
}

/// The real-time thread's halves of the memory rings.
struct RtMail {
    from_reporter: spsc::Consumer<LearningMemory>,
    back: spsc::Producer<LearningMemory>,
    /// A memory is due from the reporter before the next trial may start.
    awaiting: bool,
    /// Memories received.
    received: u64,
}

impl RtMail {
    /// True when no memory is awaited; otherwise takes the awaited memory
    /// if it has arrived, swaps it into the law (O(1)) and hands the old
    /// buffer back, so nothing is freed on the real-time thread.
    #[inline]
    fn collect(&mut self, law: &mut DoIlc) -> bool {
        if !self.awaiting {
            return true;
        }
        let Some(mut m) = self.from_reporter.pop() else {
            return false;
        };
        law.swap_memory(&mut m);
        if let Err(m) = self.back.try_push(m) {
            // Cannot happen (fewer buffers circulate than the ring holds);
            // never free on the real-time thread.
            std::mem::forget(m);
        }
        self.awaiting = false;
        self.received += 1;
        true
    }
}

/// Outcome of one wait.
enum Waited {
    State(JointState),
    Lost,
    Stop,
}

/// Trial states the controller skipped (preallocated record): older states
/// it found queued behind a newer one, and states that never reached it
/// (overwritten while it was descheduled), seen as gaps in seq.
struct Skipped {
    count: u64,
    ticks: Vec<TickId>,
    truncated: bool,
    next_seq: u64,
    /// The trial tick expected with `next_seq`, when inside a trial.
    next_tick: Option<TickId>,
    ticks_per_trial: u32,
}

impl Skipped {
    #[inline]
    fn note(&mut self, t: TickId) {
        self.count += 1;
        if self.ticks.len() < self.ticks.capacity() {
            self.ticks.push(t);
        } else {
            self.truncated = true;
        }
    }

    /// Forgets the skips noted since the list had `len` entries (states of a
    /// trial attempt this controller did not run, or abandoned).
    fn forget_since(&mut self, len: usize) {
        if len < self.ticks.len() {
            self.count -= (self.ticks.len() - len) as u64;
            self.ticks.truncate(len);
        }
    }

    /// Accounts for a received state: notes the trial ticks between the
    /// expected one and it (lost states), then expects its successor.
    #[inline]
    fn saw(&mut self, s: &JointState) {
        let in_trial = s.flags & (FLAG_HOLD | FLAG_RUN_COMPLETE | FLAG_SHUTDOWN) == 0;
        if let Some(mut t) = self.next_tick {
            // Bounded: at most the seq gap.
            for _ in self.next_seq..s.seq {
                if in_trial && (t.trial, t.index) >= (s.trial, s.index) {
                    break;
                }
                if !in_trial && t.index == 0 {
                    break; // the trial had ended; what followed were holds
                }
                self.note(t);
                t = t.next(self.ticks_per_trial);
            }
        }
        self.next_seq = s.seq + 1;
        let here = TickId {
            trial: s.trial,
            index: s.index,
        };
        self.next_tick = in_trial.then(|| here.next(self.ticks_per_trial));
    }
}

/// Receives everything waiting and keeps the newest; records the others as skipped.
#[inline]
fn receive_latest(ports: &ControllerPorts, skipped: &mut Skipped) -> Option<JointState> {
    let mut latest: Option<JointState> = None;
    while let Ok(Some(sample)) = alloc_count::in_ipc(|| ports.state_sub.receive()) {
        let s = *sample;
        if s.seq < skipped.next_seq {
            continue; // duplicate, or from an earlier plant instance
        }
        if let Some(old) = latest {
            if old.flags & (FLAG_HOLD | FLAG_RUN_COMPLETE | FLAG_SHUTDOWN) == 0 {
                skipped.note(TickId {
                    trial: old.trial,
                    index: old.index,
                });
            }
        }
        skipped.saw(&s);
        latest = Some(s);
    }
    latest
}

struct Waiter {
    strategy: WaitStrategy,
    fd: i32,
    early_ns: u64,
    period_ns: u64,
    /// The event wait's deadline (common::deadline): no timer on the wake path.
    timer: DeadlineTimer,
}

impl Waiter {
    /// The event wait's deadline from `now`: `give_up_at`, capped so that a
    /// signal that raced the wait is seen within 10 periods.
    fn event_deadline(&self, now: u64, give_up_at: u64) -> u64 {
        give_up_at.min(now + 10 * self.period_ns.max(1_000_000))
    }

    /// Waits for the next state until `give_up_at` (CLOCK_MONOTONIC ns).
    #[inline]
    fn wait(
        &mut self,
        ports: &ControllerPorts,
        give_up_at: u64,
        expected_at: Option<u64>,
        skipped: &mut Skipped,
    ) -> Waited {
        if self.strategy == WaitStrategy::Hybrid {
            if let Some(t) = expected_at {
                let wake = t.saturating_sub(self.early_ns);
                if wake > clock::now_ns() && wake < give_up_at {
                    let _ = clock::sleep_until(wake);
                }
            }
        }
        if self.strategy == WaitStrategy::Event {
            // Armed now, while the peer computes: off the latency path.
            let until = self.event_deadline(clock::now_ns(), give_up_at);
            self.timer.arm_at(until);
        }
        let mut polls = 0u32;
        loop {
            if let Some(s) = receive_latest(ports, skipped) {
                return Waited::State(s);
            }
            if common::signals::stop_requested() {
                return Waited::Stop;
            }
            match self.strategy {
                WaitStrategy::Event => {
                    let now = clock::now_ns();
                    if now >= give_up_at {
                        return Waited::Lost;
                    }
                    if self.timer.armed_at().is_none_or(|a| a <= now) {
                        let until = self.event_deadline(now, give_up_at);
                        self.timer.arm_at(until);
                    }
                    if self.timer.wait_readable(self.fd) == Wake::Ready {
                        alloc_count::in_ipc(|| ipc::drain_listener(&ports.state_listener));
                    }
                }
                WaitStrategy::Spin | WaitStrategy::Hybrid => {
                    polls = polls.wrapping_add(1);
                    if polls.is_multiple_of(256) {
                        if clock::now_ns() >= give_up_at {
                            return Waited::Lost;
                        }
                        // Keep the event queue from filling while we poll.
                        alloc_count::in_ipc(|| ipc::drain_listener(&ports.state_listener));
                    }
                    std::hint::spin_loop();
                }
            }
        }
    }
}

fn log(quiet: bool, msg: impl AsRef<str>) {
    if !quiet {
        eprintln!("controller: {}", msg.as_ref());
    }
}

/// What the reporter produced.
struct ReporterResult {
    trials: Vec<TrialMetrics>,
    checkpoints: u32,
    metrics_lines_not_written: u64,
    metrics_rotations: u32,
    trials_elided: u64,
    interval_log: HlogCounts,
}

/// Where the reporter prints a row per completed trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TrialRows {
    /// Nowhere (`--quiet`).
    Off,
    /// Standard output.
    Stdout,
    /// Standard error (standard output carries the report: `--stats-out -`).
    Stderr,
}

/// The reporter's two memory rings (its halves).
struct ReporterMail {
    to_rt: spsc::Producer<LearningMemory>,
    back: spsc::Consumer<LearningMemory>,
}

/// Where the reporter writes: the checkpoint, the trial lines, the rows.
struct ReporterOutputs {
    cfg: Config,
    checkpoint: PathBuf,
    metrics: Option<common::fsutil::RotatingLines>,
    rows: TrialRows,
}

/// The reporter's state: it mirrors the real-time thread's learning memory
/// (the same additions in the same order, so the same bits), closes trials
/// (metrics, learning policy, checkpoint, output) and hands the real-time
/// thread the memories it waits for.
struct Reporter {
    io: ReporterOutputs,
    policy: LearningPolicy,
    mail: ReporterMail,
    /// Buffers for the next memory (returned by the real-time thread).
    spares: Vec<LearningMemory>,
    /// The real-time thread's memory, as it learns during the trial.
    shadow: LearningMemory,
    /// The memory the trial in progress started from.
    committed: LearningMemory,
    acc: MetricsAccumulator,
    current: Option<u32>,
    out: ReporterResult,
    /// Trials the report keeps (0: all; `--metrics-keep`).
    keep: usize,
}

impl Reporter {
    fn robust(&self) -> bool {
        self.policy.mode() == LearningMode::Robust
    }

    /// One record from the real-time thread (`dropped`: records lost so far).
    fn handle(&mut self, r: TickRecord, dropped: u64) -> Result<(), String> {
        if r.flags & RECORD_ABANDON != 0 {
            // The trial is run again from its start: forget it, send its
            // starting memory back.
            self.shadow.copy_from(&self.committed);
            let _ = self.acc.finish(0);
            self.current = None;
            return self.send_committed();
        }
        if self.robust() && r.flags & RECORD_CLOSE != 0 {
            // Robust: every trial is closed here, with its misses.
            return self.close(r.trial, u64::from(r.misses), dropped);
        }
        if let Some(c) = self
            .current
            .filter(|&c| c != r.trial || r.flags & RECORD_CLOSE != 0)
        {
            // Trial c ended without its last tick reaching us: close it now.
            self.close(c, 0, dropped)?;
        }
        if r.flags & RECORD_CLOSE != 0 {
            return Ok(());
        }
        self.current = Some(r.trial);
        self.acc.push(&r.e, &r.ed);
        self.shadow.add(r.index as usize, &r.z);
        if !self.robust() && r.flags & FLAG_TRIAL_END != 0 {
            self.close(r.trial, 0, dropped)?;
        }
        Ok(())
    }

    /// Hands the real-time thread a copy of `committed`, in a spare buffer.
    fn send_committed(&mut self) -> Result<(), String> {
        while let Some(b) = self.mail.back.pop() {
            self.spares.push(b);
        }
        let mut m = self.spares.pop().unwrap_or_else(|| self.committed.clone());
        m.copy_from(&self.committed);
        self.mail
            .to_rt
            .try_push(m)
            .map_err(|_| "the memory ring to the real-time thread is full".to_string())
    }

    /// Ends trial `trial`: metrics, the learning policy's verdict, the next
    /// memory (sent to the real-time thread in robust mode), the outputs.
    fn close(&mut self, trial: u32, misses: u64, dropped: u64) -> Result<(), String> {
        let mut m = self.acc.finish(trial);
        self.current = None;
        let robust = self.robust();
        let mut next = self.spares.pop().unwrap_or_else(|| self.committed.clone());
        let verdict = if dropped > 0 && robust {
            // The shadow misses records: learning from it would corrupt the memory.
            next.copy_from(&self.committed);
            TrialVerdict::Discarded { misses }
        } else {
            let (start, learned) = (self.committed.sums(), self.shadow.sums());
            self.policy
                .end_trial(&m, misses, start, learned, next.sums_mut())
        };
        self.committed.copy_from(&next);
        self.shadow.copy_from(&next);
        self.spares.push(next);
        if robust {
            m.learning = Some(verdict);
            self.send_committed()?;
            say_verdict(&self.io.cfg, trial, verdict);
        }
        self.io
            .write(&m, &self.committed, &self.policy, dropped, &mut self.out)?;
        self.out.trials.push(m);
        if self.keep > 0 && self.out.trials.len() > self.keep {
            // A run until stopped: the report keeps the last `keep` trials.
            let extra = self.out.trials.len() - self.keep;
            self.out.trials.drain(..extra);
            self.out.trials_elided += extra as u64;
        }
        self.out.metrics_rotations = self.io.metrics.as_ref().map_or(0, |f| f.rotations());
        Ok(())
    }
}

/// The robust law's log line for a trial not learned from as usual.
fn say_verdict(cfg: &Config, trial: u32, verdict: TrialVerdict) {
    let c = &cfg.controller;
    match verdict {
        TrialVerdict::Learned => {}
        TrialVerdict::Discarded { misses } => eprintln!(
            "controller: learning: trial {trial} had {misses} misses (more than controller.learn-max-misses = {}); its update is discarded, trial {} starts from trial {trial}'s memory",
            c.learn_max_misses,
            trial + 1
        ),
        TrialVerdict::RestoredBest { best_trial } => eprintln!(
            "controller: learning: max |e| stayed above {} x the best trial's for {} trials; restored the memory of trial {best_trial}",
            c.supervisor_factor, c.supervisor_trials
        ),
    }
}

impl ReporterOutputs {
    /// The checkpoint (unless records were lost), the trial line, the row.
    fn write(
        &mut self,
        m: &TrialMetrics,
        memory: &LearningMemory,
        policy: &LearningPolicy,
        dropped: u64,
        out: &mut ReporterResult,
    ) -> Result<(), String> {
        if dropped == 0 {
            let payload = checkpoint::payload(&self.cfg, m.trial, memory.sums())
                .with_supervisor(policy.state(), policy.best_memory());
            match checkpoint::save(&self.checkpoint, &payload) {
                Ok(()) => out.checkpoints += 1,
                Err(e) => eprintln!(
                    "controller: warning: cannot write the checkpoint {}: {e}",
                    self.checkpoint.display()
                ),
            }
        } else {
            eprintln!("controller: warning: the reporter fell behind; the checkpoint is not written (its memory would be incomplete)");
        }
        if let Some(f) = self.metrics.as_mut() {
            let line = serde_json::to_string(m).map_err(|e| e.to_string())?;
            // A metrics file that cannot be written (disk full) must not stop
            // the checkpoints: say it once, count the lines, go on.
            if let Err(e) = f.append(&line) {
                if out.metrics_lines_not_written == 0 {
                    eprintln!("controller: warning: cannot append to the metrics file: {e} (the trials stay in the report)");
                }
                out.metrics_lines_not_written += 1;
            }
        }
        if self.rows != TrialRows::Off {
            let row = format!(
                "trial {:>3}: max|e| = {:.3e} {:.3e} {:.3e} rad, rms e = {:.3e} {:.3e} {:.3e} rad ({} samples)",
                m.trial, m.max_abs_e[0], m.max_abs_e[1], m.max_abs_e[2], m.rms_e[0], m.rms_e[1], m.rms_e[2], m.samples
            );
            if self.rows == TrialRows::Stderr {
                eprintln!("{row}");
            } else {
                println!("{row}");
            }
        }
        Ok(())
    }
}

/// The files the reporter writes.
struct ReporterFiles {
    /// `--metrics-out`, rotated at `--metrics-keep` lines.
    metrics_out: Option<PathBuf>,
    metrics_keep: u64,
    /// The checkpoint.
    checkpoint: PathBuf,
    /// `--hlog`.
    hlog: Option<PathBuf>,
}

/// The reporter thread: trial metrics, the learning policy and the
/// checkpoint, outside the real-time path.
fn reporter(
    mut rx: spsc::Consumer<TickRecord>,
    cfg: Config,
    start: Resume,
    mail: ReporterMail,
    files: ReporterFiles,
    rows: TrialRows,
) -> std::thread::JoinHandle<Result<ReporterResult, String>> {
    let ReporterFiles {
        metrics_out,
        metrics_keep,
        checkpoint: checkpoint_path,
        hlog,
    } = files;
    // A housekeeping thread: SCHED_OTHER off the real-time core, whatever
    // policy the process was started with.
    let cpus = cfg.rt.housekeeping();
    common::rt::spawn_housekeeping("ilc-reporter", cpus, move || {
        let metrics = match &metrics_out {
            Some(p) => Some(
                common::fsutil::RotatingLines::open(p, metrics_keep)
                    .map_err(|e| format!("cannot open {}: {e}", p.display()))?,
            ),
            None => None,
        };
        let period_ns = cfg.period_ns();
        // The interval log is a by-product: without it the run goes on.
        let mut intervals =
            HlogSink::new(SERIES, hlog.as_deref(), "controller").unwrap_or_else(|e| {
                eprintln!("controller: warning: cannot create the interval log: {e}");
                HlogSink::new(SERIES, None, "controller").expect("no file to create")
            });
        let mut policy = LearningPolicy::for_config(&cfg);
        policy.restore(start.supervisor, start.best_memory.as_deref());
        let mut rep = Reporter {
            io: ReporterOutputs {
                cfg,
                checkpoint: checkpoint_path,
                metrics,
                rows,
            },
            policy,
            mail,
            spares: vec![start.memory.clone(), start.memory.clone()],
            shadow: start.memory.clone(),
            committed: start.memory,
            acc: MetricsAccumulator::new(),
            current: None,
            out: ReporterResult {
                trials: Vec::new(),
                checkpoints: 0,
                metrics_lines_not_written: 0,
                metrics_rotations: 0,
                trials_elided: 0,
                interval_log: HlogCounts::default(),
            },
            keep: metrics_keep as usize,
        };
        loop {
            let r = match rx.pop() {
                Some(r) => r,
                None if !rx.producer_gone() => {
                    std::thread::sleep(Duration::from_millis(2));
                    continue;
                }
                // Gone: what it pushed between the pop above and leaving is
                // visible now, and must not be lost.
                None => match rx.pop() {
                    Some(r) => r,
                    None => {
                        // A trial cut short at shutdown is neither reported nor checkpointed.
                        rep.out.interval_log = intervals.finish(period_ns, &mut |_| {});
                        return Ok(rep.out);
                    }
                },
            };
            if r.t_ns != 0 {
                intervals.record(r.t_ns, &r.timings, &mut |_| {});
            }
            rep.handle(r, rx.dropped())?;
        }
    })
    .expect("spawn reporter thread")
}

fn rt_runtime() -> String {
    let read = |f: &str| {
        std::fs::read_to_string(format!("/proc/sys/kernel/{f}")).map(|s| s.trim().to_string())
    };
    match (read("sched_rt_runtime_us"), read("sched_rt_period_us")) {
        (Ok(r), Ok(p)) => format!("{r} us per {p} us"),
        _ => "unknown".into(),
    }
}

/// The checkpoint path of a run.
pub fn checkpoint_path(args: &ControllerArgs, cfg: &Config) -> PathBuf {
    args.checkpoint
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("{}-checkpoint.json", cfg.services.prefix)))
}

/// Runs the controller process until the plant ends the run.
pub fn run(args: &ControllerArgs) -> Result<(ControllerReport, u8), ProcessError> {
    let mut overrides = Vec::new();
    if args.strict {
        overrides.push("rt.strict=true".to_string());
    }
    if let Some(w) = args.wait {
        overrides.push(format!("controller.wait=\"{}\"", w.name()));
    }
    let cfg = args.config.load(&overrides)?;
    common::signals::install_stop_handlers()
        .map_err(|e| ProcessError::Other(format!("cannot install signal handlers: {e}")))?;
    for w in cfg.rt.affinity_warnings() {
        log(args.quiet, format!("warning: {w}"));
    }
    // Learning memory: fresh, or from the checkpoint (never used silently).
    let ck_path = checkpoint_path(args, &cfg);
    let resume = args.resume || (args.resume_if_present && ck_path.exists());
    let start = if resume {
        let p = checkpoint::load(&ck_path, &cfg)
            .map_err(|e| ProcessError::Checkpoint(e.to_string()))?;
        if cfg.task.trials != 0 && p.completed_trials >= cfg.task.trials {
            return Err(ProcessError::Checkpoint(format!(
                "checkpoint {} already holds all {} trials; nothing to resume",
                ck_path.display(),
                cfg.task.trials
            )));
        }
        log(
            args.quiet,
            format!(
                "resuming from {}: {} trials learned, next trial {}",
                ck_path.display(),
                p.completed_trials,
                p.completed_trials + 1
            ),
        );
        Resume {
            first_trial: p.completed_trials + 1,
            memory: LearningMemory::from_sums(p.sums),
            supervisor: p.supervisor,
            best_memory: p.best_sums,
        }
    } else {
        if ck_path.exists() {
            // Learned data is never lost: move the old checkpoint aside.
            let stamp = clock::now_ns();
            let aside = ck_path.with_extension(format!("json.{stamp}.bak"));
            std::fs::rename(&ck_path, &aside).map_err(|e| {
                ProcessError::Other(format!(
                    "cannot move the old checkpoint {} aside: {e}",
                    ck_path.display()
                ))
            })?;
            log(
                args.quiet,
                format!(
                    "starting fresh; the previous checkpoint was moved to {}",
                    aside.display()
                ),
            );
        }
        Resume::fresh(&cfg)
    };
    let first_trial = start.first_trial;
    let prefix = cfg.services.prefix.clone();
    let (node, cleaned) = ipc::create_node(&cfg.services, "controller")?;
    if cleaned > 0 {
        log(
            args.quiet,
            format!("cleaned the resources of {cleaned} dead iceoryx2 node(s)"),
        );
    }
    let services = LoopServices::open(
        &node,
        &cfg,
        Duration::from_secs_f64(args.connect_timeout),
        true,
    )?;
    let ports = ControllerPorts::new(&services, &prefix)?;
    log(
        args.quiet,
        format!(
            "connected to the plant on prefix `{prefix}` (wait: {})",
            cfg.controller.wait.name()
        ),
    );
    // The reporter is spawned before the real-time setup, so it keeps the normal policy.
    let (tx, rx) = spsc::ring::<TickRecord>(2 * cfg.ticks_per_trial() + 1024);
    let (to_rt, from_reporter) = spsc::ring::<LearningMemory>(MEMORY_RING);
    let (back, returned) = spsc::ring::<LearningMemory>(MEMORY_RING);
    let memory = start.memory.clone();
    let reporter = reporter(
        rx,
        cfg.clone(),
        start,
        ReporterMail {
            to_rt,
            back: returned,
        },
        ReporterFiles {
            metrics_out: args.metrics_out.clone(),
            metrics_keep: args.metrics_keep,
            checkpoint: ck_path.clone(),
            hlog: args.hlog.clone(),
        },
        if args.quiet {
            TrialRows::Off
        } else if args.stats_out.as_deref() == Some(std::path::Path::new("-")) {
            TrialRows::Stderr
        } else {
            TrialRows::Stdout
        },
    );
    let mut request = RtRequest::from_config(&cfg.rt, false);
    if cfg.controller.wait == WaitStrategy::Spin && request.fifo_priority.take().is_some() {
        // A busy-polling SCHED_FIFO thread exhausts sched_rt_runtime_us and gets
        // the whole CPU's real-time class (the plant too) throttled.
        log(
            args.quiet,
            format!("rt: sched-fifo not requested for `spin`: a busy-polling FIFO thread is throttled by sched_rt_runtime_us ({}); spinning at SCHED_OTHER", rt_runtime()),
        );
    }
    let guard = rt::apply(&request)?;
    for line in guard.report.lines() {
        log(args.quiet, format!("rt: {line}"));
    }
    let heartbeat = Heartbeat::default();
    let health = HealthThread::for_process(
        "controller",
        "ilc-health",
        &cfg.rt,
        heartbeat.clone(),
        StatusOut::Off,
        || None,
    )
    .map_err(|e| ProcessError::Other(format!("cannot start the health thread: {e}")))?;
    if args.fault_busy_us > 0 {
        eprintln!(
            "controller: FAULT INJECTION: busy-waiting {} us in every cycle",
            args.fault_busy_us
        );
    }
    if args.fault_bad_torque_every > 0 {
        eprintln!(
            "controller: FAULT INJECTION: a bad torque every {} answers",
            args.fault_bad_torque_every
        );
    }
    let law = DoIlc::with_memory(&cfg, memory);
    if let Some(k) = args.fault_hygiene {
        eprintln!(
            "controller: FAULT INJECTION: one {} regression in every cycle",
            k.name()
        );
    }
    let faults = Faults {
        busy_ns: args.fault_busy_us * 1000,
        bad_torque_every: args.fault_bad_torque_every,
        hygiene: args.fault_hygiene,
    };
    let mail = RtMail {
        from_reporter,
        back,
        awaiting: false,
        received: 0,
    };
    let result = run_loop(
        &cfg,
        &ports,
        law,
        first_trial,
        tx,
        mail,
        args.connect_timeout,
        faults,
        &heartbeat,
    );
    let health_counts = health.stop();
    let rep = reporter
        .join()
        .map_err(|_| ProcessError::Other("reporter thread panicked".into()))?
        .map_err(ProcessError::Other)?;
    let mut report = result?;
    report.trials = rep.trials;
    report.checkpoints_written = rep.checkpoints;
    report.metrics_lines_not_written = rep.metrics_lines_not_written;
    report.metrics_rotations = rep.metrics_rotations;
    report.trials_elided = rep.trials_elided;
    report.interval_log = rep.interval_log;
    report.rt = guard.report.clone();
    report.health = health_counts;
    report.fault_busy_us = args.fault_busy_us;
    report.fault_bad_torque_every = args.fault_bad_torque_every;
    report.fault_hygiene = args.fault_hygiene;
    drop(ports);
    drop(services);
    drop(node);
    if let Some(path) = &args.stats_out {
        let text = serde_json::to_string_pretty(&report)
            .map_err(|e| ProcessError::Other(e.to_string()))?;
        common::fsutil::write_report(path, &text)
            .map_err(|e| ProcessError::Other(format!("cannot write {}: {e}", path.display())))?;
    }
    log(
        args.quiet,
        format!(
            "{:?}: {} states answered, {} skipped, {} trials reported, {} checkpoints",
            report.exit,
            report.answered,
            report.skipped,
            report.trials.len(),
            report.checkpoints_written
        ),
    );
    let code = match report.exit {
        ControllerExit::RunComplete
        | ControllerExit::PlantStopped
        | ControllerExit::StoppedBySignal => common::exit::OK,
        ControllerExit::PlantLost => {
            eprintln!(
                "controller: error: the plant went silent (no state for {} ms); is it still running? Learning is kept in {}",
                cfg.controller.watchdog_ms,
                ck_path.display()
            );
            common::exit::PEER_LOST
        }
    };
    Ok((report, code))
}

/// Injected faults (all zero in normal runs).
#[derive(Debug, Clone, Copy)]
struct Faults {
    busy_ns: u64,
    bad_torque_every: u64,
    hygiene: Option<HygieneFault>,
}

#[allow(clippy::too_many_arguments)]
fn run_loop(
    cfg: &Config,
    ports: &ControllerPorts,
    mut law: DoIlc,
    first_trial: u32,
    mut tx: spsc::Producer<TickRecord>,
    mut mail: RtMail,
    connect_timeout_s: f64,
    faults: Faults,
    heartbeat: &Heartbeat,
) -> Result<ControllerReport, ProcessError> {
    let ticks = cfg.ticks_per_trial() as u32;
    let watchdog_ns = cfg.controller.watchdog_ms * 1_000_000;
    let period_ns = cfg.period_ns();
    let mut waiter = Waiter {
        strategy: cfg.controller.wait,
        fd: ipc::listener_fd(&ports.state_listener),
        early_ns: cfg.controller.hybrid_early_us * 1000,
        period_ns,
        timer: DeadlineTimer::new().map_err(|e| {
            ProcessError::Other(format!("creating the deadline timer (timerfd): {e}"))
        })?,
    };
    let mut wake = LatencyHistogram::new();
    let mut compute = LatencyHistogram::new();
    let (mut answered, mut ready_answers, mut saturated) = (0u64, 0u64, 0u64);
    let mut abandoned = 0u32;
    let mut skipped = Skipped {
        count: 0,
        ticks: Vec::with_capacity(common::replay::MAX_RECORDED_TICKS),
        truncated: false,
        next_seq: 0,
        next_tick: None,
        ticks_per_trial: ticks,
    };
    let robust = cfg.controller.learning == LearningMode::Robust;
    let mut next_trial = first_trial;
    let mut joined: Option<u32> = None;
    // Robust: the trial whose last tick was answered, until the plant says
    // how many misses it had (its first hold after it, or the run's end).
    let mut pending_close: Option<u32> = None;
    // The plant's miss counter when the trial in progress started.
    let mut misses_base = 0u32;
    // Length of the skipped list at the end of the last trial this controller
    // completed: later skips count only once it runs a trial of its own.
    let mut committed_skips = 0usize;
    let mut has_run = false;
    let mut give_up_at = clock::now_ns() + (connect_timeout_s * 1e9) as u64;
    let mut expected_at: Option<u64> = None;
    let mut last_seq = 0u64;
    let mut injector = match faults.hygiene {
        Some(k) => Some(
            Injector::new(k, cfg.rt.housekeeping())
                .map_err(|e| ProcessError::Other(format!("cannot set up --fault-hygiene: {e}")))?,
        ),
        None => None,
    };
    let mut meter = HygieneMeter::new(common::hygiene::DEFAULT_WARMUP_CYCLES);
    // From here to the loop's end this thread's allocations (iceoryx2's
    // per-loan handles) come from the real-time pool, none from the system.
    let pool = common::rt_pool::install()
        .map_err(|e| ProcessError::Other(format!("real-time pool: {e}")))?;
    let alloc_start = alloc_count::thread_stats();
    let ipc_start = alloc_count::thread_ipc_stats();
    let system_start = alloc_count::thread_system_count();
    let copies_start = crate::law::memory_copies_on_this_thread();
    let armed = alloc_count::ArmedScope::new();
    let exit = loop {
        let state = match waiter.wait(ports, give_up_at, expected_at, &mut skipped) {
            Waited::State(s) => s,
            Waited::Lost => break ControllerExit::PlantLost,
            Waited::Stop => break ControllerExit::StoppedBySignal,
        };
        let t_receive = clock::now_ns();
        heartbeat.beat();
        last_seq = state.seq;
        give_up_at = t_receive + watchdog_ns;
        expected_at = Some(state.t_sched_ns + period_ns);
        let complete = state.flags & FLAG_RUN_COMPLETE != 0;
        if robust {
            let between =
                state.flags & (FLAG_HOLD | FLAG_BETWEEN_TRIALS) == FLAG_HOLD | FLAG_BETWEEN_TRIALS;
            let shutdown = state.flags & FLAG_SHUTDOWN != 0;
            let open = pending_close.or(joined);
            let over = |k: u32| {
                (between && state.trial == k) || complete || (shutdown && pending_close == Some(k))
            };
            if let Some(k) = open.filter(|&k| over(k)) {
                // Trial k is over (its end seen or not): the reporter closes
                // it with its misses and prepares the next trial's memory.
                tx.push(TickRecord::marker(
                    k,
                    RECORD_CLOSE,
                    state.misses.saturating_sub(misses_base),
                ));
                (next_trial, joined, pending_close) = (k + 1, None, None);
                committed_skips = skipped.ticks.len();
                mail.awaiting = !(complete || shutdown);
            }
        } else if let Some(k) = joined {
            let later = state.flags & FLAG_HOLD == 0 && state.trial > k;
            if later || complete {
                // The end of trial k went by unseen (its last states were
                // skipped): close it as its last tick would have, then go on.
                (next_trial, joined) = (k + 1, None);
                committed_skips = skipped.ticks.len();
                tx.push(TickRecord::marker(k, RECORD_CLOSE, 0));
            }
        }
        if complete {
            break ControllerExit::RunComplete;
        }
        if state.flags & FLAG_SHUTDOWN != 0 {
            break ControllerExit::PlantStopped;
        }
        if !mail.collect(&mut law) {
            continue; // the next memory is not here yet: the plant holds meanwhile
        }
        let hold = state.flags & FLAG_HOLD != 0;
        // A controller joins a trial at its start; one that has been running
        // trials may also go straight on into the next one if it missed its
        // first states (they count as skipped). A controller new to the run
        // never joins an attempt mid-way: it asks for a restart instead.
        let starts_ours = state.index == 0 && state.trial == next_trial;
        let continues = has_run && joined.is_none() && state.trial == next_trial;
        if hold || (joined != Some(state.trial) && !starts_ours && !continues) {
            if let Some(k) = joined.take().or(pending_close.take()) {
                // The plant gave up on the trial we were running: forget what
                // this trial taught, it will be run again from its start. The
                // reporter sends the trial's starting memory back; READY waits for it.
                skipped.forget_since(committed_skips);
                tx.push(TickRecord::marker(k, RECORD_ABANDON, 0));
                abandoned += 1;
                mail.awaiting = true;
                continue;
            }
            let cmd = TorqueCommand {
                seq: state.seq,
                trial: next_trial,
                flags: FLAG_READY,
                t_receive_ns: t_receive,
                t_send_ns: clock::now_ns(),
                ..Default::default()
            };
            ipc::send(&ports.torque_pub, &ports.torque_notifier, cmd)?;
            misses_base = state.misses;
            ready_answers += 1;
            continue;
        }
        if joined != Some(state.trial) {
            joined = Some(state.trial);
            if state.index == 0 {
                misses_base = state.misses;
            }
            if !has_run {
                // What it saw before its first trial were another run's states.
                skipped.forget_since(committed_skips);
            }
            has_run = true;
        }
        if state.index >= ticks {
            continue; // cannot happen with a matching contract; never index out of the memory
        }
        let n = state.index as usize;
        let out = law.compute(n, &state.q, &state.qd);
        if faults.busy_ns > 0 {
            while clock::now_ns() < t_receive + faults.busy_ns {
                std::hint::spin_loop();
            }
        }
        if let Some(inj) = injector.as_mut() {
            inj.cycle();
        }
        let mut tau: [f64; 3] = out.tau.into();
        if faults.bad_torque_every > 0 && (answered + 1).is_multiple_of(faults.bad_torque_every) {
            let k = (answered + 1) / faults.bad_torque_every;
            tau[(k % 3) as usize] = [f64::NAN, f64::INFINITY, 1e9][(k % 3) as usize];
        }
        let t_send = clock::now_ns();
        let cmd = TorqueCommand {
            seq: state.seq,
            trial: state.trial,
            flags: 0,
            tau,
            t_receive_ns: t_receive,
            t_send_ns: t_send,
        };
        ipc::send(&ports.torque_pub, &ports.torque_notifier, cmd)?;
        // After the answer is out: learn, hand the errors to the reporter, record.
        law.learn(n, &out.z);
        tx.push(TickRecord {
            trial: state.trial,
            index: state.index,
            flags: state.flags,
            misses: 0,
            e: out.e,
            ed: out.ed,
            z: out.z,
            t_ns: state.t_sched_ns,
            timings: [
                t_receive.saturating_sub(state.t_publish_ns),
                t_send.saturating_sub(t_receive),
            ],
        });
        wake.record_diff(t_receive, state.t_publish_ns);
        compute.record_diff(t_send, t_receive);
        answered += 1;
        meter.at_cycle(answered);
        saturated += u64::from(out.saturated);
        if state.flags & FLAG_TRIAL_END != 0 {
            // O(1): paper mode learns on in the same memory; robust mode
            // waits for the plant's word on the trial's misses, then for the
            // reporter's filtered memory.
            joined = None;
            if robust {
                pending_close = Some(state.trial);
            } else {
                next_trial = state.trial + 1;
                committed_skips = skipped.ticks.len();
            }
        }
    };
    let allocations = CycleAllocations::since(answered, alloc_start, ipc_start, system_start);
    let memory_copies_on_rt_thread = crate::law::memory_copies_on_this_thread() - copies_start;
    drop(armed);
    drop(pool);
    let hygiene = meter.finish(answered);
    drop(injector);
    if exit == ControllerExit::StoppedBySignal {
        // Tell the plant we are leaving.
        let now = clock::now_ns();
        let bye = TorqueCommand {
            seq: last_seq,
            flags: FLAG_SHUTDOWN,
            t_receive_ns: now,
            t_send_ns: now,
            ..Default::default()
        };
        let _ = ipc::send(&ports.torque_pub, &ports.torque_notifier, bye);
    }
    let dropped = tx.dropped();
    drop(tx);
    Ok(ControllerReport {
        exit,
        wait: cfg.controller.wait,
        rt: RtReport::default(),
        first_trial,
        answered,
        skipped: skipped.count,
        skipped_ticks: skipped.ticks,
        skipped_ticks_truncated: skipped.truncated,
        saturated,
        ready_answers,
        trials_abandoned: abandoned,
        metrics_records_dropped: dropped,
        checkpoints_written: 0,
        metrics_lines_not_written: 0,
        allocations,
        memory_copies_on_rt_thread,
        memories_received: mail.received,
        trials: Vec::new(),
        histograms: vec![
            StoredHistogram::new(hist::WAKE_LATENCY, &wake),
            StoredHistogram::new(hist::COMPUTE, &compute),
        ],
        fault_busy_us: 0,
        fault_bad_torque_every: 0,
        fault_hygiene: None,
        hygiene,
        health: HealthCounts::default(),
        metrics_rotations: 0,
        trials_elided: 0,
        interval_log: HlogCounts::default(),
    })
}

/// Exits the process with the outcome of [`run`], printing errors.
pub fn main_with(args: &ControllerArgs) -> std::process::ExitCode {
    match run(args) {
        Ok((_, code)) => std::process::ExitCode::from(code),
        Err(e) => {
            eprintln!("controller: error: {e}");
            std::process::ExitCode::from(e.exit_code())
        }
    }
}
