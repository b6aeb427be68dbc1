//! The controller process: waits for each state, computes the DO-ILC torque,
//! publishes it and notifies, then updates its learning memory (docs/design.md, "The cycle").
//!
//! This is the real-time shell: set-up, the wait (`wait`), and the cycle
//! state machine (`common::cycle::ControllerCycle`), which decides what each
//! state calls for: READY, abandon, or a torque (docs/protocol.md).
//!
//! The real-time cycle allocates nothing, takes no lock and does no I/O. Per
//! tick it pushes the errors and z into a wait-free ring; the reporter thread
//! (`reporter`) turns them into trial metrics, keeps a shadow of the
//! learning memory (the same additions in the same order, so the same bits)
//! and writes the checkpoint after every completed trial.

use crate::checkpoint;
use crate::hygiene_fault::{HygieneFault, Injector};
use crate::law::{DoIlc, LearningMemory};
use crate::lockstep::Resume;
use crate::metrics::TrialMetrics;
use crate::reporter::{
    reporter, RecordKind, ReporterFiles, ReporterMail, RtMail, TickRecord, TrialRows, MEMORY_RING,
};
use crate::wait::{Waited, Waiter};
use common::alloc_count::{self, CycleAllocations};
use common::cli::ConfigArgs;
use common::clock;
use common::config::WaitStrategy;
pub use common::cycle::ControllerExit;
use common::cycle::{ControllerCycle, Step};
use common::exit::ProcessError;
use common::health::{HealthCounts, HealthThread, Heartbeat, StatusOut};
use common::intervals::HlogCounts;
use common::ipc::{self, ControllerPorts, LoopServices};
use common::protocol::{self, RejectCounts, ReplyKind, ReplyTimes};
use common::rt::{self, RtReport, RtRequest};
use common::spsc;
use common::stats::{LatencyHistogram, Series, StoredHistogram};
use common::thread_counters::{CycleHygiene, HygieneMeter};
use common::{Config, TickId};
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
    /// States refused before they reached the cycle (a plant that breaks
    /// the wire contract), by cause.
    #[serde(default)]
    pub rejected_states: RejectCounts,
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

fn log(quiet: bool, msg: impl AsRef<str>) {
    if !quiet {
        eprintln!("controller: {}", msg.as_ref());
    }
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
    let mut cfg = args.config.load(&[])?;
    if args.strict {
        cfg.rt.strict = true;
    }
    if let Some(w) = args.wait {
        cfg.controller.wait = w;
    }
    common::signals::install_stop_handlers()
        .map_err(|e| ProcessError::Other(format!("cannot install signal handlers: {e}")))?;
    for w in common::rt::affinity_warnings(&cfg.rt) {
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
                    "cannot move the old checkpoint {} aside: {}",
                    ck_path.display(),
                    common::fsutil::io_reason(ck_path.parent().unwrap_or(&ck_path), &e)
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
            "{:?}: {} states answered, {} skipped, {} malformed states refused, {} trials reported, {} checkpoints",
            report.exit,
            report.answered,
            report.skipped,
            report.rejected_states.total(),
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
/// The real-time loop: the shell around [`ControllerCycle`], which holds
/// every rule of the protocol. Each state: wait for it, let the cycle close
/// a trial and decide, then answer READY, tell the reporter, or compute,
/// send and learn. Everything it touches is allocated before the first state.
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
    let watchdog_ns = cfg.controller.watchdog_ms * 1_000_000;
    let period_ns = cfg.period_ns();
    let early_ns = cfg.controller.hybrid_early_us * 1000;
    let mut waiter = Waiter::new(cfg.controller.wait, ports, early_ns, period_ns)?;
    let mut wake = LatencyHistogram::new();
    let mut compute = LatencyHistogram::new();
    let mut saturated = 0u64;
    let mut cycle = ControllerCycle::new(cfg.run_shape(), cfg.controller.learning, first_trial);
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
    let mut meter = HygieneMeter::new(common::thread_counters::DEFAULT_WARMUP_CYCLES);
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
        let state = match waiter.wait(ports, give_up_at, expected_at, &mut cycle) {
            Waited::State(s) => s,
            Waited::Lost => break ControllerExit::PlantLost,
            Waited::Stop => break ControllerExit::StoppedBySignal,
        };
        let t_receive = clock::now_ns();
        heartbeat.beat();
        last_seq = state.seq;
        give_up_at = t_receive + watchdog_ns;
        expected_at = Some(state.t_sched_ns + period_ns);
        if let Some(c) = cycle.trial_over(&state) {
            let close = RecordKind::Close { misses: c.misses };
            tx.push(TickRecord::marker(c.trial, close));
            if c.awaits_memory {
                mail.awaiting = true;
            }
        }
        let (index, end) = match cycle.step(&state, || mail.collect(&mut law)) {
            Step::Exit(e) => break e,
            Step::AwaitMemory | Step::Ignore => continue, // the plant holds meanwhile
            Step::Abandon { trial } => {
                tx.push(TickRecord::marker(trial, RecordKind::Abandon));
                mail.awaiting = true;
                continue;
            }
            Step::SendReady { trial } => {
                let kind = ReplyKind::Ready { trial };
                let times = ReplyTimes {
                    receive_ns: t_receive,
                    send_ns: clock::now_ns(),
                };
                let cmd = protocol::reply(kind, state.seq, [0.0; 3], times);
                ipc::send(&ports.torque_pub, &ports.torque_notifier, cmd)?;
                continue;
            }
            Step::Compute { index, end } => (index, end),
        };
        let n = index as usize;
        let out = law.compute(n, &state.q, &state.qd);
        let answered = cycle.counts().answered;
        let tau = faults.apply(out.tau.into(), t_receive, answered, injector.as_mut());
        let t_send = clock::now_ns();
        let kind = ReplyKind::Torque {
            seq: state.seq,
            trial: state.trial,
        };
        let cmd = protocol::reply(
            kind,
            state.seq,
            tau,
            ReplyTimes {
                receive_ns: t_receive,
                send_ns: t_send,
            },
        );
        ipc::send(&ports.torque_pub, &ports.torque_notifier, cmd)?;
        // After the answer is out: learn, hand the errors to the reporter, record.
        law.learn(n, &out.z);
        tx.push(TickRecord {
            trial: state.trial,
            index,
            kind: RecordKind::Sample { end },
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
        cycle.answered(&state);
        meter.at_cycle(cycle.counts().answered);
        saturated += u64::from(out.saturated);
    };
    let counts = cycle.counts();
    let allocations =
        CycleAllocations::since(counts.answered, alloc_start, ipc_start, system_start);
    let memory_copies_on_rt_thread = crate::law::memory_copies_on_this_thread() - copies_start;
    drop(armed);
    drop(pool);
    let hygiene = meter.finish(counts.answered);
    drop(injector);
    if exit == ControllerExit::StoppedBySignal {
        // Tell the plant we are leaving.
        let now = clock::now_ns();
        let bye = protocol::reply(
            ReplyKind::Shutdown,
            last_seq,
            [0.0; 3],
            ReplyTimes::all(now),
        );
        let _ = ipc::send(&ports.torque_pub, &ports.torque_notifier, bye);
    }
    let dropped = tx.dropped();
    drop(tx);
    let rejected_states = cycle.rejects();
    let skips = cycle.into_skips();
    Ok(ControllerReport {
        exit,
        wait: cfg.controller.wait,
        rt: RtReport::default(),
        first_trial,
        answered: counts.answered,
        skipped: skips.count,
        rejected_states,
        skipped_ticks: skips.ticks,
        skipped_ticks_truncated: skips.truncated,
        saturated,
        ready_answers: counts.ready_answers,
        trials_abandoned: counts.abandoned,
        metrics_records_dropped: dropped,
        checkpoints_written: 0,
        metrics_lines_not_written: 0,
        allocations,
        memory_copies_on_rt_thread,
        memories_received: mail.received,
        trials: Vec::new(),
        histograms: vec![
            StoredHistogram::of(Series::ControllerWakeLatency, &wake),
            StoredHistogram::of(Series::ControllerCompute, &compute),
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

impl Faults {
    /// The injected faults of one answer (`answered` torques sent before
    /// it): busy-wait to `t_receive + busy`, the hygiene regression, a bad
    /// torque every N answers.
    fn apply(
        &self,
        mut tau: [f64; 3],
        t_receive: u64,
        answered: u64,
        injector: Option<&mut Injector>,
    ) -> [f64; 3] {
        if self.busy_ns > 0 {
            while clock::now_ns() < t_receive + self.busy_ns {
                std::hint::spin_loop();
            }
        }
        if let Some(inj) = injector {
            inj.cycle();
        }
        if self.bad_torque_every > 0 && (answered + 1).is_multiple_of(self.bad_torque_every) {
            let k = (answered + 1) / self.bad_torque_every;
            tau[(k % 3) as usize] = [f64::NAN, f64::INFINITY, 1e9][(k % 3) as usize];
        }
        tau
    }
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
