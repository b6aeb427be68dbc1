//! The controller process: waits for each state, computes the DO-ILC torque,
//! publishes it and notifies, then updates its learning memory (design §3).
//!
//! The real-time cycle allocates nothing, takes no lock and does no I/O. Per
//! tick it pushes the errors into a wait-free ring; a normal-priority
//! reporter thread turns them into trial metrics and writes them out.

use crate::law::DoIlc;
use crate::metrics::{MetricsAccumulator, TrialMetrics};
use common::alloc_count::{self, CycleAllocations};
use common::cli::ConfigArgs;
use common::clock::{self, Wake};
use common::config::WaitStrategy;
use common::exit::ProcessError;
use common::ipc::{self, ControllerPorts, LoopServices};
use common::rt::{self, RtReport, RtRequest};
use common::spsc;
use common::stats::{LatencyHistogram, StoredHistogram};
use common::wire::*;
use common::Config;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of the controller process.
#[derive(Debug, Clone, clap::Args)]
pub struct ControllerArgs {
    #[command(flatten)]
    /// Configuration.
    pub config: ConfigArgs,
    /// Write the statistics report (JSON) here at exit.
    #[arg(long, value_name = "FILE")]
    pub stats_out: Option<PathBuf>,
    /// Append one JSON line of metrics per completed trial to this file.
    #[arg(long, value_name = "FILE")]
    pub metrics_out: Option<PathBuf>,
    /// Wait strategy (overrides controller.wait).
    #[arg(long, value_enum)]
    pub wait: Option<WaitArg>,
    /// Fail if any real-time setting is refused (overrides rt.strict).
    #[arg(long)]
    pub strict: bool,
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
}

/// `--wait` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WaitArg {
    /// Block on the iceoryx2 listener.
    Event,
    /// Busy-poll the subscriber.
    Spin,
    /// Sleep until shortly before the expected tick, then poll.
    Hybrid,
}

impl WaitArg {
    fn name(self) -> &'static str {
        match self {
            WaitArg::Event => "event",
            WaitArg::Spin => "spin",
            WaitArg::Hybrid => "hybrid",
        }
    }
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
    /// States received and answered.
    pub answered: u64,
    /// States skipped because a newer one was already waiting (overruns).
    pub skipped: u64,
    /// Their seqs (up to the plant's `MAX_RECORDED_SEQS`), for the offline replay.
    pub skipped_seqs: Vec<u64>,
    /// True when more were skipped than `skipped_seqs` holds.
    pub skipped_seqs_truncated: bool,
    /// Ring records the reporter could not keep up with.
    pub metrics_records_dropped: u64,
    /// Allocations in the real-time cycles.
    pub allocations: CycleAllocations,
    /// Trial metrics, in order.
    pub trials: Vec<TrialMetrics>,
    /// controller wake latency and compute time.
    pub histograms: Vec<StoredHistogram>,
    /// Busy wait injected per cycle (us); non-zero only in fault-injection runs.
    pub fault_busy_us: u64,
}

/// Names of the controller's histograms.
pub mod hist {
    /// t_receive − t_publish.
    pub const WAKE_LATENCY: &str = "controller_wake_latency";
    /// t_send − t_receive.
    pub const COMPUTE: &str = "controller_compute";
}

/// What the real-time cycle hands the reporter, per tick.
#[derive(Debug, Clone, Copy)]
struct TickRecord {
    trial: u32,
    index: u32,
    flags: u32,
    e: Vector3<f64>,
    ed: Vector3<f64>,
}

/// Outcome of one wait.
enum Waited {
    State(JointState),
    Lost,
    Stop,
}

/// States the controller skipped (preallocated record): older states it
/// found queued behind a newer one, and states that never reached it
/// (overwritten while it was descheduled), seen as gaps in seq.
struct Skipped {
    count: u64,
    seqs: Vec<u64>,
    truncated: bool,
    next_expected: u64,
}

impl Skipped {
    #[inline]
    fn note(&mut self, seq: u64) {
        self.count += 1;
        if self.seqs.len() < self.seqs.capacity() {
            self.seqs.push(seq);
        } else {
            self.truncated = true;
        }
    }
}

/// Receives everything waiting and keeps the newest; records the others as skipped.
#[inline]
fn receive_latest(ports: &ControllerPorts, skipped: &mut Skipped) -> Option<JointState> {
    let mut latest: Option<JointState> = None;
    while let Ok(Some(sample)) = alloc_count::in_ipc(|| ports.state_sub.receive()) {
        let s = *sample;
        if s.seq < skipped.next_expected {
            continue; // duplicate or from an earlier plant instance
        }
        for lost in skipped.next_expected..s.seq {
            skipped.note(lost);
        }
        if let Some(old) = latest {
            skipped.note(old.seq);
        }
        skipped.next_expected = s.seq + 1;
        latest = Some(s);
    }
    latest
}

struct Waiter {
    strategy: WaitStrategy,
    fd: i32,
    early_ns: u64,
    period_ns: u64,
}

impl Waiter {
    /// Waits for the next state until `give_up_at` (CLOCK_MONOTONIC ns).
    #[inline]
    fn wait(
        &self,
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
                    // ppoll's timeout is exact; cap it so that signals are seen promptly.
                    let timeout = (give_up_at - now).min(10 * self.period_ns.max(1_000_000));
                    if clock::wait_readable(self.fd, timeout) == Wake::Ready {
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

/// The reporter: trial metrics from the ring, outside the real-time path.
fn reporter(
    mut rx: spsc::Consumer<TickRecord>,
    metrics_out: Option<PathBuf>,
    quiet: bool,
) -> std::thread::JoinHandle<Result<Vec<TrialMetrics>, String>> {
    std::thread::Builder::new()
        .name("ilc-reporter".into())
        .spawn(move || {
            let mut file = match &metrics_out {
                Some(p) => Some(
                    std::fs::OpenOptions::new()
                        .create(true)
                        .append(true)
                        .open(p)
                        .map_err(|e| format!("cannot open {}: {e}", p.display()))?,
                ),
                None => None,
            };
            let mut acc = MetricsAccumulator::new();
            let mut current: Option<u32> = None;
            let mut out = Vec::new();
            let mut finish = |acc: &mut MetricsAccumulator, trial: u32, out: &mut Vec<TrialMetrics>| -> Result<(), String> {
                let m = acc.finish(trial);
                if let Some(f) = file.as_mut() {
                    let line = serde_json::to_string(&m).map_err(|e| e.to_string())?;
                    writeln!(f, "{line}").and_then(|_| f.flush()).map_err(|e| format!("writing metrics: {e}"))?;
                }
                if !quiet {
                    println!(
                        "trial {:>3}: max|e| = {:.3e} {:.3e} {:.3e} rad, rms e = {:.3e} {:.3e} {:.3e} rad ({} samples)",
                        m.trial, m.max_abs_e[0], m.max_abs_e[1], m.max_abs_e[2], m.rms_e[0], m.rms_e[1], m.rms_e[2], m.samples
                    );
                }
                out.push(m);
                Ok(())
            };
            loop {
                match rx.pop() {
                    Some(r) => {
                        if current.is_some_and(|c| c != r.trial) {
                            // A trial ended without its last tick reaching us.
                            finish(&mut acc, current.expect("some"), &mut out)?;
                        }
                        current = Some(r.trial);
                        acc.push(&r.e, &r.ed);
                        if r.flags & FLAG_TRIAL_END != 0 {
                            finish(&mut acc, r.trial, &mut out)?;
                            current = None;
                        }
                        let _ = r.index;
                    }
                    None if rx.producer_gone() => {
                        if let Some(c) = current {
                            // Partial trial at shutdown: not reported as a trial.
                            let _ = c;
                        }
                        return Ok(out);
                    }
                    None => std::thread::sleep(Duration::from_millis(2)),
                }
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
    let prefix = cfg.services.prefix.clone();
    let (node, cleaned) = ipc::create_node(&prefix, "controller")?;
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
    let reporter = reporter(rx, args.metrics_out.clone(), args.quiet);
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
    let law = DoIlc::new(&cfg);
    if args.fault_busy_us > 0 {
        eprintln!(
            "controller: FAULT INJECTION: busy-waiting {} us in every cycle",
            args.fault_busy_us
        );
    }
    let result = run_loop(
        &cfg,
        &ports,
        law,
        tx,
        args.connect_timeout,
        args.fault_busy_us * 1000,
    );
    let trials = reporter
        .join()
        .map_err(|_| ProcessError::Other("reporter thread panicked".into()))?
        .map_err(ProcessError::Other)?;
    let mut report = result?;
    report.trials = trials;
    report.rt = guard.report.clone();
    report.fault_busy_us = args.fault_busy_us;
    drop(ports);
    drop(services);
    drop(node);
    if let Some(path) = &args.stats_out {
        let text = serde_json::to_string_pretty(&report)
            .map_err(|e| ProcessError::Other(e.to_string()))?;
        std::fs::write(path, text)
            .map_err(|e| ProcessError::Other(format!("cannot write {}: {e}", path.display())))?;
    }
    log(
        args.quiet,
        format!(
            "{:?}: {} states answered, {} skipped",
            report.exit, report.answered, report.skipped
        ),
    );
    let code = match report.exit {
        ControllerExit::RunComplete
        | ControllerExit::PlantStopped
        | ControllerExit::StoppedBySignal => common::exit::OK,
        ControllerExit::PlantLost => {
            eprintln!(
                "controller: error: the plant went silent (no state for {} ms); is it still running?",
                cfg.controller.watchdog_ms
            );
            common::exit::PEER_LOST
        }
    };
    Ok((report, code))
}

fn run_loop(
    cfg: &Config,
    ports: &ControllerPorts,
    mut law: DoIlc,
    mut tx: spsc::Producer<TickRecord>,
    connect_timeout_s: f64,
    fault_busy_ns: u64,
) -> Result<ControllerReport, ProcessError> {
    let ticks = cfg.ticks_per_trial() as u32;
    let watchdog_ns = cfg.controller.watchdog_ms * 1_000_000;
    let period_ns = cfg.period_ns();
    let waiter = Waiter {
        strategy: cfg.controller.wait,
        fd: ipc::listener_fd(&ports.state_listener),
        early_ns: cfg.controller.hybrid_early_us * 1000,
        period_ns,
    };
    let mut wake = LatencyHistogram::new();
    let mut compute = LatencyHistogram::new();
    let mut answered = 0u64;
    let mut skipped = Skipped {
        count: 0,
        seqs: Vec::with_capacity(plant::process::MAX_RECORDED_SEQS),
        truncated: false,
        next_expected: 0,
    };
    let mut give_up_at = clock::now_ns() + (connect_timeout_s * 1e9) as u64;
    let mut expected_at: Option<u64> = None;
    let mut last_seq = 0u64;
    let alloc_start = alloc_count::thread_stats();
    let ipc_start = alloc_count::thread_ipc_stats();
    let armed = alloc_count::ArmedScope::new();
    let exit = loop {
        let state = match waiter.wait(ports, give_up_at, expected_at, &mut skipped) {
            Waited::State(s) => s,
            Waited::Lost => break ControllerExit::PlantLost,
            Waited::Stop => break ControllerExit::StoppedBySignal,
        };
        let t_receive = clock::now_ns();
        if state.flags & FLAG_RUN_COMPLETE != 0 {
            break ControllerExit::RunComplete;
        }
        if state.flags & FLAG_SHUTDOWN != 0 {
            break ControllerExit::PlantStopped;
        }
        if state.index >= ticks {
            // Cannot happen with a matching contract; never index out of the memory.
            continue;
        }
        let n = state.index as usize;
        let out = law.compute(n, &state.q, &state.qd);
        if fault_busy_ns > 0 {
            while clock::now_ns() < t_receive + fault_busy_ns {
                std::hint::spin_loop();
            }
        }
        let t_send = clock::now_ns();
        let cmd = TorqueCommand {
            seq: state.seq,
            trial: state.trial,
            flags: 0,
            tau: out.tau.into(),
            t_receive_ns: t_receive,
            t_send_ns: t_send,
        };
        alloc_count::in_ipc(|| {
            ipc::publish(&ports.torque_pub, cmd)?;
            ports
                .torque_notifier
                .notify()
                .map_err(|e| ipc::IpcError::Iceoryx {
                    what: "notify".into(),
                    detail: format!("{e:?}"),
                })?;
            Ok::<(), ipc::IpcError>(())
        })?;
        // After the answer is out: learn, hand the errors to the reporter, record.
        law.learn(n, &out.z);
        tx.push(TickRecord {
            trial: state.trial,
            index: state.index,
            flags: state.flags,
            e: out.e,
            ed: out.ed,
        });
        wake.record_diff(t_receive, state.t_publish_ns);
        compute.record_diff(t_send, t_receive);
        answered += 1;
        last_seq = state.seq;
        give_up_at = t_receive + watchdog_ns;
        expected_at = Some(state.t_sched_ns + period_ns);
    };
    let allocations = CycleAllocations::since(answered, alloc_start, ipc_start);
    drop(armed);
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
        let _ = ipc::publish(&ports.torque_pub, bye);
        let _ = ports.torque_notifier.notify();
    }
    let dropped = tx.dropped();
    drop(tx);
    Ok(ControllerReport {
        exit,
        wait: cfg.controller.wait,
        rt: RtReport::default(),
        answered,
        skipped: skipped.count,
        skipped_seqs: skipped.seqs,
        skipped_seqs_truncated: skipped.truncated,
        metrics_records_dropped: dropped,
        allocations,
        trials: Vec::new(),
        histograms: vec![
            StoredHistogram::new(hist::WAKE_LATENCY, &wake),
            StoredHistogram::new(hist::COMPUTE, &compute),
        ],
        fault_busy_us: 0,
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
