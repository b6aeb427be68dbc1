//! The plant process: owns the clock and closes the loop over iceoryx2
//! (docs/design.md, "The cycle"). One cycle, at tick n:
//!
//! 1. sleep until t_n = t_0 + n·T (absolute `clock_nanosleep`), stamp the wake;
//! 2. publish the state x_n (stamped t_sched / t_wake / t_publish) and notify;
//! 3. wait for the torque answering seq n until the deadline t_n + D;
//! 4. integrate x_{n+1} with that torque, or with the fallback on a miss.
//!
//! This is the real-time shell: set-up, the ticker, the answer wait
//! (`wait`), and the cycle state machine (`common::cycle::PlantCycle`),
//! which decides what to publish, which answer counts, which torque to
//! integrate and what comes next (docs/protocol.md).
//!
//! The cycle allocates nothing, takes no lock, does no I/O: figures go into
//! preallocated histograms and counters and are reported after the run.

use crate::telemetry::{PlantTelemetry, PlantTick, TelemetryCounts};
use crate::wait::AnswerWait;
use arm::Arm;
use common::alloc_count::{self, CycleAllocations};
use common::cli::ConfigArgs;
use common::clock;
pub use common::cycle::{torque_acceptable, MissCauses, PlantExit};

use common::cycle::{Advance, CycleRules, PlantCycle, PublishTimes};
use common::exit::ProcessError;
use common::ftrace::{BreakHit, BreakKind, TraceBreak};
use common::health::{HealthCounts, HealthThread, Heartbeat, StatusOut};
use common::intervals::{DrainThread, NONE};
use common::ipc::{self, LoopServices, PlantPorts};
use common::protocol::{self, RejectCounts, StateKind, StateTimes};
use common::rt::{self, RtReport, RtRequest};
use common::spsc;
use common::stats::{LatencyHistogram, Series, StoredHistogram, WindowTails, WindowedTail};
use common::thread_counters::{CycleHygiene, HygieneMeter};
use common::{Config, TickId, Trajectory};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of the plant process.
#[derive(Debug, Clone, clap::Args)]
pub struct PlantArgs {
    #[command(flatten)]
    /// Configuration.
    pub config: ConfigArgs,
    /// Write the statistics report (JSON) here at exit (`-`: standard output).
    #[arg(long, value_name = "FILE")]
    pub stats_out: Option<PathBuf>,
    /// Fail if any real-time setting is refused (overrides rt.strict).
    #[arg(long)]
    pub strict: bool,
    /// When the controller is lost, hold the safe state and wait for a new
    /// one (overrides plant.on-controller-loss).
    #[arg(long)]
    pub wait_for_controller: bool,
    /// How long to wait for a controller before the clock starts (s).
    #[arg(long, default_value_t = 30.0, value_name = "S")]
    pub connect_timeout: f64,
    /// Write one-second interval histograms here (HdrHistogram interval
    /// log, `.hlog`), from the housekeeping thread.
    #[arg(long, value_name = "FILE")]
    pub hlog: Option<PathBuf>,
    /// Print nothing but errors.
    #[arg(long)]
    pub quiet: bool,
    /// FAULT INJECTION, for testing the CI latency gate: wake this long (us)
    /// after each tick's scheduled time (a mis-programmed timer).
    #[arg(long, hide = true, default_value_t = 0, value_name = "US")]
    pub fault_wake_late_us: u64,
    /// FAULT INJECTION, for testing recovery from a host stall: at tick
    /// INDEX of trial TRIAL (first attempt only), sleep MS ms past the tick,
    /// as a hypervisor that deschedules the plant's vCPU would.
    #[arg(long, hide = true, value_name = "TRIAL:INDEX:MS", value_parser = parse_stall)]
    pub fault_stall: Option<Stall>,
    /// When a tick's wake latency or state-to-torque latency passes N us,
    /// write a mark to ftrace's trace_marker and stop tracing (as
    /// cyclictest -b), so the trace ends with what delayed that tick.
    #[arg(long, value_name = "N")]
    pub break_us: Option<u64>,
    /// The ftrace instance for --break-us (default: tracefs's top level).
    #[arg(long, value_name = "DIR", requires = "break_us")]
    pub trace_instance: Option<PathBuf>,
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

/// Opens the trace break of `--break-us`; a failure is reported, not fatal.
fn open_break(args: &PlantArgs) -> (Option<TraceBreak>, Option<BreakReport>) {
    let Some(limit_us) = args.break_us else {
        return (None, None);
    };
    let dir = match &args.trace_instance {
        Some(d) => Ok(d.clone()),
        None => common::ftrace::tracefs_root(),
    };
    let opened = dir.and_then(|d| {
        TraceBreak::open(&d, limit_us)
            .map_err(|e| format!("cannot open {}/trace_marker: {e}", d.display()))
    });
    let report = |problem| BreakReport {
        limit_us,
        hit: None,
        problem,
    };
    match opened {
        Ok(b) => (Some(b), Some(report(None))),
        Err(e) => {
            log(
                args.quiet,
                format!("--break-us: {e}; going on without a trace"),
            );
            (None, Some(report(Some(e))))
        }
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

fn parse_stall(s: &str) -> Result<Stall, String> {
    let rule = "expected TRIAL:INDEX:MS, e.g. 3:1200:130";
    let parts: Vec<&str> = s.split(':').collect();
    let [trial, index, ms] = parts[..] else {
        return Err(rule.into());
    };
    let num = |v: &str| {
        v.trim()
            .parse::<u64>()
            .map_err(|_| format!("`{v}`: {rule}"))
    };
    let (trial, index, ms) = (num(trial)?, num(index)?, num(ms)?);
    Ok(Stall {
        at: TickId {
            trial: u32::try_from(trial).map_err(|_| rule.to_string())?,
            index: u32::try_from(index).map_err(|_| rule.to_string())?,
        },
        ms,
    })
}

/// The plant's statistics, written at exit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantReport {
    /// How the run ended.
    pub exit: PlantExit,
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
    /// First missed tick, if any.
    pub first_miss: Option<TickId>,
    /// Every tick at which the fallback was applied (up to [`common::miss_fallback::MAX_RECORDED_TICKS`]),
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
    pub hygiene: CycleHygiene,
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
struct CycleStats {
    wake: LatencyHistogram,
    wake_tail: WindowedTail,
    exec: LatencyHistogram,
    latency: LatencyHistogram,
    slack: LatencyHistogram,
}

impl CycleStats {
    fn new() -> Self {
        CycleStats {
            wake: LatencyHistogram::new(),
            wake_tail: WindowedTail::new(),
            exec: LatencyHistogram::new(),
            latency: LatencyHistogram::new(),
            slack: LatencyHistogram::new(),
        }
    }
}

fn log(quiet: bool, msg: impl AsRef<str>) {
    if !quiet {
        eprintln!("plant: {}", msg.as_ref());
    }
}

/// Runs the plant process to the end of the run. Returns its report (also
/// written to `--stats-out`) and the exit code.
pub fn run(args: &PlantArgs) -> Result<(PlantReport, u8), ProcessError> {
    let mut cfg = args.config.load(&[])?;
    if args.strict {
        cfg.rt.strict = true;
    }
    if args.wait_for_controller {
        cfg.plant.on_controller_loss = common::config::OnControllerLoss::Wait;
    }
    common::signals::install_stop_handlers()
        .map_err(|e| ProcessError::Other(format!("cannot install signal handlers: {e}")))?;
    for w in common::rt::affinity_warnings(&cfg.rt) {
        log(args.quiet, format!("warning: {w}"));
    }
    let prefix = cfg.services.prefix.clone();
    let (node, cleaned) = ipc::create_node(&cfg.services, "plant")?;
    if cleaned > 0 {
        log(
            args.quiet,
            format!("cleaned the resources of {cleaned} dead iceoryx2 node(s)"),
        );
    }
    let services = LoopServices::create(&node, &cfg)?;
    let mut ports = PlantPorts::new(&services)?;
    // Real-time setup before the wait, so that READY means "set up" and a
    // controller unit ordered after this one can start.
    let guard = rt::apply(&RtRequest::from_config(&cfg.rt, true))?;
    for line in guard.report.lines() {
        log(args.quiet, format!("rt: {line}"));
    }
    let heartbeat = Heartbeat::default();
    let (ticks_tx, ticks_rx) = spsc::ring::<PlantTick>(common::intervals::RING_RECORDS);
    let (tcfg, hlog) = (cfg.clone(), args.hlog.clone());
    let telemetry_thread = DrainThread::spawn(
        "plant-telemetry",
        cfg.rt.housekeeping(),
        ticks_rx,
        move || PlantTelemetry::new(&tcfg, hlog.as_deref()),
    )
    .map_err(|e| ProcessError::Other(format!("cannot start the telemetry thread: {e}")))?;
    let (status_tx, status_rx) = spsc::ring::<TrialStatus>(STATUS_RING);
    let health = HealthThread::for_process(
        "plant",
        "plant-health",
        &cfg.rt,
        heartbeat.clone(),
        status_out(args),
        status_lines(status_rx),
    )
    .map_err(|e| ProcessError::Other(format!("cannot start the health thread: {e}")))?;
    log(
        args.quiet,
        format!("services up on prefix `{prefix}`; waiting for a controller"),
    );
    wait_for_controller(&services, args.connect_timeout, &heartbeat)?;
    let hold_limit_ticks = (args.connect_timeout * 1e9) as u64 / cfg.period_ns();
    if args.fault_wake_late_us > 0 {
        eprintln!(
            "plant: FAULT INJECTION: waking {} us after every tick",
            args.fault_wake_late_us
        );
    }
    if let Some(st) = args.fault_stall {
        eprintln!(
            "plant: FAULT INJECTION: stalling {} ms before tick {} of trial {}",
            st.ms, st.at.index, st.at.trial
        );
    }
    let (trace_break, break_report) = open_break(args);
    let faults = Faults {
        wake_late_us: args.fault_wake_late_us,
        stall: args.fault_stall,
        trace_break,
    };
    let telemetry = Telemetry {
        heartbeat,
        status: status_tx,
        ticks: ticks_tx,
    };
    let result = run_loop(&cfg, &mut ports, hold_limit_ticks.max(1), faults, telemetry);
    let health_counts = health.stop();
    let telemetry_counts = telemetry_thread.stop().unwrap_or_default();
    let mut report = result?;
    report.health = health_counts;
    report.telemetry = telemetry_counts;
    // The loop reports an open break; one that could not be opened says why.
    if report.break_trace.is_none() {
        report.break_trace = break_report;
    }
    report.rt = guard.report.clone();
    report.dead_nodes_cleaned = cleaned;
    drop(ports);
    drop(services);
    drop(node);
    let code = match report.exit {
        PlantExit::Completed | PlantExit::StoppedBySignal => common::exit::OK,
        PlantExit::ControllerLost | PlantExit::ControllerLeft => common::exit::PEER_LOST,
    };
    if let Some(path) = &args.stats_out {
        let text = serde_json::to_string_pretty(&report)
            .map_err(|e| ProcessError::Other(e.to_string()))?;
        common::fsutil::write_report(path, &text)
            .map_err(|e| ProcessError::Other(format!("cannot write {}: {e}", path.display())))?;
    }
    log(
        args.quiet,
        format!(
            "{:?}: {} ticks in trials, {} answered, {} missed ({} unanswered, {} rejected), {} held, {} restarts, {} malformed answers refused",
            report.exit,
            report.trial_ticks,
            report.answered,
            report.missed,
            report.misses_by_cause.unanswered,
            report.rejected_torques,
            report.hold_ticks,
            report.restarts,
            report.rejected_answers.total()
        ),
    );
    Ok((report, code))
}

/// Where the status lines go: nowhere under `--quiet`, standard error when
/// standard output carries the report, else standard output (the journal).
fn status_out(args: &PlantArgs) -> StatusOut {
    if args.quiet {
        StatusOut::Off
    } else if args.stats_out.as_deref() == Some(std::path::Path::new("-")) {
        StatusOut::Stderr(STATUS_LABEL)
    } else {
        StatusOut::Stdout(STATUS_LABEL)
    }
}

/// What the journal shows before each status line.
const STATUS_LABEL: &str = "plant: status: ";

/// Capacity of the ring of per-trial status records (the health thread
/// drains it every 50 ms; a trial lasts seconds).
const STATUS_RING: usize = 64;

/// What the real-time thread hands the health thread at each trial's end.
#[derive(Debug, Clone, Copy)]
pub struct TrialStatus {
    /// The trial that completed.
    pub trial: u32,
    /// Largest |q_d − q| over the trial's states and joints (rad).
    pub max_abs_e: f64,
    /// Misses by cause since the start of the run.
    pub causes: MissCauses,
    /// Worst wake latency since the previous status (ns).
    pub worst_wake_ns: u64,
    /// Lowest slack of an answered tick since the previous status (ns).
    pub lowest_slack_ns: Option<u64>,
    /// Trial restarts since the start of the run.
    pub restarts: u32,
}

/// The status line source of the health thread: one line per completed
/// trial, with the misses by cause since the previous line.
fn status_lines(mut rx: spsc::Consumer<TrialStatus>) -> impl FnMut() -> Option<String> + Send {
    let mut before = MissCauses::default();
    move || {
        let st = rx.pop()?;
        let line = format_status(&st, &before);
        before = st.causes;
        Some(line)
    }
}

/// One status line: trial, max |e|, misses by cause since `before`, the
/// worst wake latency and the lowest slack.
pub fn format_status(st: &TrialStatus, before: &MissCauses) -> String {
    let (c, b) = (&st.causes, before);
    let parts = [
        ("plant-woke-late", c.plant_woke_late - b.plant_woke_late),
        (
            "controller-woke-late",
            c.controller_woke_late - b.controller_woke_late,
        ),
        (
            "controller-computed-late",
            c.controller_computed_late - b.controller_computed_late,
        ),
        ("delivery-late", c.delivery_late - b.delivery_late),
        ("unanswered", c.unanswered - b.unanswered),
        ("rejected-torque", c.rejected_torque - b.rejected_torque),
    ];
    let total: u64 = parts.iter().map(|p| p.1).sum();
    let by_cause: Vec<String> = parts
        .iter()
        .filter(|p| p.1 > 0)
        .map(|(k, n)| format!("{k} {n}"))
        .collect();
    let slack = st.lowest_slack_ns.map_or("none answered".to_string(), |s| {
        format!("{:.1} us", s as f64 / 1e3)
    });
    format!(
        "trial {} done: max|e| {:.3e} rad; misses {}{}; worst wake {:.1} us; lowest slack {}; restarts {}",
        st.trial,
        st.max_abs_e,
        total,
        if by_cause.is_empty() {
            String::new()
        } else {
            format!(" ({})", by_cause.join(", "))
        },
        st.worst_wake_ns as f64 / 1e3,
        slack,
        st.restarts
    )
}

/// What the real-time loop shares with the health thread: a heartbeat per
/// tick and a status record per completed trial (wait-free, no allocation).
struct Telemetry {
    heartbeat: Heartbeat,
    status: spsc::Producer<TrialStatus>,
    ticks: spsc::Producer<PlantTick>,
}

/// Waits until a controller has a torque publisher and a state subscriber.
fn wait_for_controller(
    s: &LoopServices,
    timeout_s: f64,
    heartbeat: &Heartbeat,
) -> Result<(), ProcessError> {
    let start = std::time::Instant::now();
    loop {
        heartbeat.beat();
        let (torque_pubs, _) = ipc::connected(&s.torque);
        let (_, state_subs) = ipc::connected(&s.state);
        if torque_pubs >= 1 && state_subs >= 1 {
            return Ok(());
        }
        if common::signals::stop_requested() {
            return Err(ProcessError::Ipc(ipc::IpcError::Interrupted));
        }
        if start.elapsed().as_secs_f64() > timeout_s {
            return Err(ProcessError::PeerLost(format!(
                "no controller connected within {timeout_s} s"
            )));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Injected faults (none in normal runs), as given on the command line,
/// and the trace break of `--break-us`.
struct Faults {
    /// `--fault-wake-late-us`.
    wake_late_us: u64,
    /// `--fault-stall`.
    stall: Option<Stall>,
    /// `--break-us`, when the trace could be opened.
    trace_break: Option<TraceBreak>,
}

/// The real-time loop: the shell around [`PlantCycle`], which holds every
/// rule of the protocol. Each tick: sleep to it, ask the cycle what to
/// publish, publish, wait for the answer (`wait::answer`), integrate the
/// cycle's torque, record, and let the cycle say what follows. Everything
/// it touches is allocated before the first tick.
fn run_loop(
    cfg: &Config,
    ports: &mut PlantPorts,
    hold_limit_ticks: u64,
    mut faults: Faults,
    mut telemetry: Telemetry,
) -> Result<PlantReport, ProcessError> {
    let wake_late_ns = faults.wake_late_us * 1000;
    // Taken (once) when it fires; the report records `faults` as given.
    let mut pending_stall = faults.stall;
    let period_ns = cfg.period_ns();
    let period_s = cfg.period_s();
    let deadline_ns = cfg.plant.deadline_us * 1000;
    let poll_ns = cfg.plant_poll_ns();
    let traj = Trajectory::new(&cfg.trajectory);
    let start = traj.at(0.0);
    let mut plant = Arm::new(&cfg.model);
    plant.reset(start.q, start.qd);
    // q_d of every tick of a trial, for the status line's max |e|.
    let reference: Vec<[f64; 3]> = (0..cfg.ticks_per_trial())
        .map(|n| traj.at_tick(n, period_s).q)
        .collect();
    let mut cycle = PlantCycle::new(CycleRules::of(cfg, hold_limit_ticks));
    let mut window = StatusWindow::new();
    let mut stats = CycleStats::new();
    let mut waiter = AnswerWait::new(ports, poll_ns)?;
    let mut exit = PlantExit::Completed;

    // Drop anything a previous controller instance left in the buffer.
    while let Ok(Some(_)) = ports.torque_sub.receive() {}
    ipc::drain_listener(&ports.torque_listener);

    let mut meter = HygieneMeter::new(common::thread_counters::DEFAULT_WARMUP_CYCLES);
    // From here to the loop's end this thread's allocations (iceoryx2's
    // per-loan handles) come from the real-time pool, none from the system.
    let pool = common::rt_pool::install()
        .map_err(|e| ProcessError::Other(format!("real-time pool: {e}")))?;
    let alloc_start = alloc_count::thread_stats();
    let ipc_start = alloc_count::thread_ipc_stats();
    let system_start = alloc_count::thread_system_count();
    let armed = alloc_count::ArmedScope::new();
    // Start on a period boundary a few periods from now, so setup jitter is
    // gone: after the meter's setup, which opens a perf counter and reads
    // tracefs (milliseconds; a trace of `--break-us` showed the first tick
    // 9 ms late when the clock started before it).
    let ticker = clock::Ticker::start(period_ns);
    // The torque wait's deadline, armed for each tick at the end of the one before.
    waiter.arm_next(ticker.at(0) + deadline_ns);
    let mut seq = 0u64;
    loop {
        let t_sched = ticker.at(seq);
        // 1. Absolute sleep to the tick (retry after a signal unless stopping).
        let mut late_ns = wake_late_ns;
        if let Some(st) = pending_stall.filter(|st| cycle.upcoming() == Some(st.at)) {
            late_ns += st.ms * 1_000_000;
            pending_stall = None;
        }
        let _ = ticker.sleep_to(seq, late_ns); // a stop is handled just below
        if common::signals::stop_requested() {
            exit = PlantExit::StoppedBySignal;
            break;
        }
        let t_wake = clock::now_ns();
        telemetry.heartbeat.beat();
        window.worst_wake_ns = window.worst_wake_ns.max(t_wake.saturating_sub(t_sched));
        stats.wake.record_diff(t_wake, t_sched);
        stats.wake_tail.record_diff(t_wake, t_sched);
        if let Some(b) = faults.trace_break.as_mut() {
            b.check(BreakKind::WakeLatency, seq, t_wake.saturating_sub(t_sched));
        }
        // 2. What to publish; a new attempt starts from the trajectory's start.
        let kind = cycle.begin_tick(seq);
        if let StateKind::Tick { start: true, .. } = kind {
            plant.reset(start.q, start.qd);
            window.max_abs_e = 0.0;
        }
        let s = *plant.state();
        let tick = kind.tick();
        let tick_abs_e = tick.map_or(0.0, |t| {
            window.track_error(&reference[t.index as usize], &s.q)
        });
        let t_publish = clock::now_ns();
        let misses = cycle.misses().missed.min(u32::MAX as u64) as u32;
        let stamped = StateTimes {
            sched_ns: t_sched,
            wake_ns: t_wake,
            publish_ns: t_publish,
        };
        let state = protocol::state(kind, seq, stamped, s.q.into(), s.qd.into(), misses);
        ipc::send(&ports.state_pub, &ports.state_notifier, state)?;
        let t_published = clock::now_ns();
        let deadline = t_sched + deadline_ns;
        let times = PublishTimes {
            publish_ns: t_publish,
            sent_ns: t_published,
            deadline_ns: deadline,
        };
        // 3. Wait for the answer to this seq until the deadline (no wait
        // when the plant itself woke past it).
        let answer = match cycle.published(times) {
            true => waiter.answer(&mut cycle, ports, t_published, deadline),
            false => None,
        };
        let t_resume = clock::now_ns();
        // 4. The cycle's torque (answer, fallback or brake); integrate it.
        let applied = cycle.torque(answer, &s.qd);
        let (mut s2t_ns, mut slack_ns) = (NONE, NONE);
        if let Some(arrival) = applied.answered_at {
            stats.latency.record_diff(arrival, t_publish);
            stats.slack.record(deadline - arrival);
            (s2t_ns, slack_ns) = (arrival.saturating_sub(t_publish), deadline - arrival);
            if let Some(b) = faults.trace_break.as_mut() {
                b.check(BreakKind::StateToTorque, seq, s2t_ns);
            }
            window.lowest_slack_ns = window.lowest_slack_ns.min(slack_ns);
        }
        if let Err(e) = plant.step(&applied.tau, period_s) {
            drop(armed);
            return Err(ProcessError::Other(format!(
                "integration refused at seq {seq}: {e}"
            )));
        }
        let t_end = clock::now_ns();
        let exec_ns = (t_published - t_wake) + (t_end - t_resume);
        stats.exec.record(exec_ns);
        // Wait-free, never blocks: a full ring drops the record and counts it.
        telemetry.ticks.push(PlantTick {
            t_sched_ns: t_sched,
            values: [t_wake.saturating_sub(t_sched), exec_ns, s2t_ns, slack_ns],
            trial: state.trial,
            index: state.index,
            running: tick.is_some(),
            trial_end: matches!(kind, StateKind::Tick { end: true, .. }),
            abs_e: tick_abs_e,
            causes: cycle.misses().causes,
        });
        seq += 1;
        meter.at_cycle(seq);
        // The next tick's deadline, armed now: after this tick's answer and
        // before the sleep, so that moving the timer (a trap on a VM) delays
        // neither the next state nor its round trip (docs/latency.md).
        waiter.arm_next(ticker.at(seq) + deadline_ns);
        // 5. What next.
        match cycle.advance() {
            Advance::Next | Advance::Abandoned => {}
            Advance::TrialComplete { trial, last } => {
                // Its status line (dropped, never waited for, if the health
                // thread fell behind).
                let causes = cycle.misses().causes;
                let restarts = cycle.counts().restarts;
                telemetry.status.push(window.close(trial, causes, restarts));
                if last {
                    break; // every trial done
                }
            }
            Advance::Exit(e) => {
                exit = e;
                break;
            }
        }
    }
    let allocations = CycleAllocations::since(seq, alloc_start, ipc_start, system_start);
    drop(armed);
    drop(pool);
    let hygiene = meter.finish(seq);
    cycle.finish();
    say_goodbye(ports, exit, seq, cycle.misses().missed);
    Ok(plant_report(
        exit,
        seq,
        cycle,
        stats,
        faults,
        telemetry,
        allocations,
        hygiene,
    ))
}

/// Tells the peer the run is complete, or that the plant is shutting down,
/// and gives it a moment to read that before the ports go away.
fn say_goodbye(ports: &PlantPorts, exit: PlantExit, seq: u64, missed: u64) {
    let kind = match exit {
        PlantExit::Completed => StateKind::RunComplete,
        _ => StateKind::Shutdown,
    };
    let now = clock::now_ns();
    let misses = missed.min(u32::MAX as u64) as u32;
    let goodbye = protocol::state(kind, seq, StateTimes::all(now), [0.0; 3], [0.0; 3], misses);
    let _ = ipc::send(&ports.state_pub, &ports.state_notifier, goodbye);
    std::thread::sleep(Duration::from_millis(20));
}

/// The report of a finished loop.
#[allow(clippy::too_many_arguments)]
fn plant_report(
    exit: PlantExit,
    ticks: u64,
    cycle: PlantCycle,
    stats: CycleStats,
    faults: Faults,
    telemetry: Telemetry,
    allocations: CycleAllocations,
    hygiene: CycleHygiene,
) -> PlantReport {
    let counts = cycle.counts();
    let rejected_answers = cycle.rejects();
    let m = cycle.misses().clone();
    PlantReport {
        exit,
        rt: RtReport::default(),
        dead_nodes_cleaned: 0,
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
        rejected_answers,
        first_miss: m.first_miss,
        missed_ticks: m.missed_ticks,
        missed_ticks_truncated: m.truncated,
        missed_in_abandoned_attempts: m.missed_in_abandoned_attempts,
        allocations,
        hygiene,
        histograms: vec![
            StoredHistogram::of(Series::PlantWakeLatency, &stats.wake),
            StoredHistogram::of(Series::PlantCycleExec, &stats.exec),
            StoredHistogram::of(Series::StateToTorque, &stats.latency),
            StoredHistogram::of(Series::Slack, &stats.slack),
        ],
        wake_latency_tails: stats.wake_tail.report(),
        fault_wake_late_us: faults.wake_late_us,
        fault_stall: faults.stall,
        status_records_dropped: telemetry.status.dropped(),
        telemetry_records_dropped: telemetry.ticks.dropped(),
        telemetry: TelemetryCounts::default(),
        break_trace: faults.trace_break.as_ref().map(|b| BreakReport {
            limit_us: b.limit_us(),
            hit: b.hit,
            problem: None,
        }),
        health: HealthCounts::default(),
    }
}

/// The status figures gathered between two status lines.
struct StatusWindow {
    max_abs_e: f64,
    worst_wake_ns: u64,
    lowest_slack_ns: u64,
}

impl StatusWindow {
    fn new() -> Self {
        StatusWindow {
            max_abs_e: 0.0,
            worst_wake_ns: 0,
            lowest_slack_ns: u64::MAX,
        }
    }

    /// Tracks the trial's max |e|; returns this tick's, over the joints.
    #[inline]
    fn track_error(&mut self, desired: &[f64; 3], q: &Vector3<f64>) -> f64 {
        let mut tick = 0.0f64;
        for i in 0..3 {
            tick = tick.max((desired[i] - q[i]).abs());
        }
        self.max_abs_e = self.max_abs_e.max(tick);
        tick
    }

    /// The record of the trial that just completed; starts a new window.
    fn close(&mut self, trial: u32, causes: MissCauses, restarts: u32) -> TrialStatus {
        let st = TrialStatus {
            trial,
            max_abs_e: self.max_abs_e,
            causes,
            worst_wake_ns: self.worst_wake_ns,
            lowest_slack_ns: (self.lowest_slack_ns != u64::MAX).then_some(self.lowest_slack_ns),
            restarts,
        };
        *self = StatusWindow::new();
        st
    }
}

/// Exits the process with the outcome of [`run`], printing errors.
pub fn main_with(args: &PlantArgs) -> std::process::ExitCode {
    match run(args) {
        Ok((_, code)) => std::process::ExitCode::from(code),
        Err(e) => {
            eprintln!("plant: error: {e}");
            std::process::ExitCode::from(e.exit_code())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_status_line_counts_misses_by_cause_since_the_previous_line() {
        let before = MissCauses {
            plant_woke_late: 3,
            unanswered: 1,
            ..Default::default()
        };
        let st = TrialStatus {
            trial: 12,
            max_abs_e: 2.443e-1,
            causes: MissCauses {
                plant_woke_late: 4,
                unanswered: 3,
                ..before
            },
            worst_wake_ns: 1_319_700,
            lowest_slack_ns: Some(543_400),
            restarts: 0,
        };
        assert_eq!(
            format_status(&st, &before),
            "trial 12 done: max|e| 2.443e-1 rad; misses 3 (plant-woke-late 1, unanswered 2); worst wake 1319.7 us; lowest slack 543.4 us; restarts 0"
        );
        let quiet = TrialStatus {
            lowest_slack_ns: None,
            ..st
        };
        assert!(format_status(&quiet, &st.causes)
            .contains("misses 0; worst wake 1319.7 us; lowest slack none answered"));
    }
}
