//! The plant process: owns the clock and closes the loop over iceoryx2
//! (design §3). One cycle, at tick n:
//!
//! 1. sleep until t_n = t_0 + n·T (absolute `clock_nanosleep`), stamp the wake;
//! 2. publish the state x_n (stamped t_sched / t_wake / t_publish) and notify;
//! 3. wait for the torque answering seq n until the deadline t_n + D;
//! 4. integrate x_{n+1} with that torque, or with the fallback on a miss.
//!
//! The cycle allocates nothing, takes no lock, does no I/O: figures go into
//! preallocated histograms and counters and are reported after the run.

use crate::telemetry::{PlantTelemetry, PlantTick, TelemetryCounts};
use arm::Plant;
use common::alloc_count::{self, CycleAllocations};
use common::cli::ConfigArgs;
use common::clock::{self, Wake};
use common::config::{Fallback, LearningMode, OnControllerLoss};
use common::exit::ProcessError;
use common::ftrace::{BreakHit, BreakKind, TraceBreak};
use common::health::{HealthCounts, HealthThread, Heartbeat, StatusOut};
use common::hygiene::{CycleHygiene, HygieneMeter};
use common::intervals::{DrainThread, NONE};
use common::ipc::{self, LoopServices, PlantPorts};
use common::replay::{fallback_torque, MissFallback, MAX_RECORDED_TICKS};
use common::rt::{self, RtReport, RtRequest};
use common::spsc;
use common::stats::{LatencyHistogram, StoredHistogram, WindowTails, WindowedTail};
use common::wire::*;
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

/// Deadline misses, by cause (design §3).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MissCauses {
    /// The plant itself woke so late that the deadline had passed.
    pub plant_woke_late: u64,
    /// The controller woke late (t_receive − t_publish was the largest share).
    pub controller_woke_late: u64,
    /// The controller computed late (t_send − t_receive was the largest share).
    pub controller_computed_late: u64,
    /// Delivery was late (arrival − t_send was the largest share).
    pub delivery_late: u64,
    /// No answer ever arrived for that tick (controller absent, hung or skipping).
    pub unanswered: u64,
    /// An answer arrived in time but was rejected (NaN, infinite or over the torque limit).
    pub rejected_torque: u64,
}

impl MissCauses {
    /// Sum over causes.
    pub fn total(&self) -> u64 {
        self.plant_woke_late
            + self.controller_woke_late
            + self.controller_computed_late
            + self.delivery_late
            + self.unanswered
            + self.rejected_torque
    }
}

/// How the plant's run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantExit {
    /// Every trial ran.
    Completed,
    /// SIGINT/SIGTERM: finished the tick and stopped.
    StoppedBySignal,
    /// The controller was lost (too many consecutive misses) under the `stop` policy.
    ControllerLost,
    /// The controller announced its shutdown before the run was complete.
    ControllerLeft,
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
    /// First missed tick, if any.
    pub first_miss: Option<TickId>,
    /// Every tick at which the fallback was applied (up to [`MAX_RECORDED_TICKS`]),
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

/// Names of the plant's histograms in its report.
pub mod hist {
    /// t_wake − t_sched.
    pub const WAKE_LATENCY: &str = "plant_wake_latency";
    /// Time spent computing in a cycle (publish part + integration), excluding waits.
    pub const CYCLE_EXEC: &str = "plant_cycle_exec";
    /// Torque arrival − t_publish.
    pub const STATE_TO_TORQUE: &str = "state_to_torque_latency";
    /// Deadline − torque arrival (answered ticks only).
    pub const SLACK: &str = "slack";
}

/// A miss whose cause is known only if (and when) the late answer arrives.
#[derive(Debug, Clone, Copy)]
struct PendingMiss {
    seq: u64,
    t_publish: u64,
}

/// Per-run counters and histograms of the cycle (preallocated).
struct CycleStats {
    wake: LatencyHistogram,
    wake_tail: WindowedTail,
    exec: LatencyHistogram,
    latency: LatencyHistogram,
    slack: LatencyHistogram,
    answered: u64,
    missed: u64,
    causes: MissCauses,
    stale: u64,
    rejected: u64,
    first_miss: Option<TickId>,
    pending: Option<PendingMiss>,
    missed_ticks: Vec<TickId>,
    truncated: bool,
}

impl CycleStats {
    fn new() -> Self {
        CycleStats {
            wake: LatencyHistogram::new(),
            wake_tail: WindowedTail::new(),
            exec: LatencyHistogram::new(),
            latency: LatencyHistogram::new(),
            slack: LatencyHistogram::new(),
            answered: 0,
            missed: 0,
            causes: MissCauses::default(),
            stale: 0,
            rejected: 0,
            first_miss: None,
            pending: None,
            missed_ticks: Vec::with_capacity(MAX_RECORDED_TICKS),
            truncated: false,
        }
    }

    fn miss(&mut self, tick: TickId) {
        self.missed += 1;
        self.first_miss.get_or_insert(tick);
        // Preallocated: push never reallocates below capacity.
        if self.missed_ticks.len() < self.missed_ticks.capacity() {
            self.missed_ticks.push(tick);
        } else {
            self.truncated = true;
        }
    }

    /// A late answer arrived: attribute the pending miss it belongs to.
    fn late_answer(&mut self, cmd: &TorqueCommand, arrival: u64) {
        self.stale += 1;
        if let Some(p) = self.pending {
            if p.seq == cmd.seq {
                let ctrl_wake = cmd.t_receive_ns.saturating_sub(p.t_publish);
                let compute = cmd.t_send_ns.saturating_sub(cmd.t_receive_ns);
                let delivery = arrival.saturating_sub(cmd.t_send_ns);
                if ctrl_wake >= compute && ctrl_wake >= delivery {
                    self.causes.controller_woke_late += 1;
                } else if compute >= delivery {
                    self.causes.controller_computed_late += 1;
                } else {
                    self.causes.delivery_late += 1;
                }
                self.pending = None;
            }
        }
    }

    /// A pending miss that will never be answered.
    fn settle_pending(&mut self) {
        if self.pending.take().is_some() {
            self.causes.unanswered += 1;
        }
    }
}

/// True when the torque may be integrated: finite and within the limit.
#[inline]
pub fn torque_acceptable(tau: &[f64; 3], limit: &[f64; 3]) -> bool {
    tau.iter()
        .zip(limit)
        .all(|(t, l)| t.is_finite() && t.abs() <= *l)
}

fn log(quiet: bool, msg: impl AsRef<str>) {
    if !quiet {
        eprintln!("plant: {}", msg.as_ref());
    }
}

/// Runs the plant process to the end of the run. Returns its report (also
/// written to `--stats-out`) and the exit code.
pub fn run(args: &PlantArgs) -> Result<(PlantReport, u8), ProcessError> {
    let mut overrides = Vec::new();
    if args.strict {
        overrides.push("rt.strict=true".to_string());
    }
    if args.wait_for_controller {
        overrides.push("plant.on-controller-loss=\"wait\"".to_string());
    }
    let cfg = args.config.load(&overrides)?;
    common::signals::install_stop_handlers()
        .map_err(|e| ProcessError::Other(format!("cannot install signal handlers: {e}")))?;
    for w in cfg.rt.affinity_warnings() {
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
            "{:?}: {} ticks in trials, {} answered, {} missed ({} unanswered, {} rejected), {} held, {} restarts",
            report.exit,
            report.trial_ticks,
            report.answered,
            report.missed,
            report.misses_by_cause.unanswered,
            report.rejected_torques,
            report.hold_ticks,
            report.restarts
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

/// What the plant is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// Holding the safe state (brake), waiting for a controller's READY;
    /// `after` is the trial just completed when the hold is the robust
    /// law's wait between trials (not a restart).
    Hold { after: Option<u32> },
    /// Running a trial.
    Run { trial: u32, index: u32 },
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

/// The real-time loop. Everything it touches is allocated before the first tick.
///
/// The plant starts in `Hold`: it publishes hold states each tick until a
/// controller answers READY(k); it then runs trial k from its start. When
/// the controller is lost (or leaves) mid-trial, the `stop` policy ends the
/// run; the `wait` policy returns to `Hold`, and the next READY restarts a
/// trial from its start. A READY received mid-trial while answers are
/// missing (a replacement controller) restarts at once.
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
    let ticks_per_trial = cfg.ticks_per_trial() as u32;
    let trials = cfg.task.trials;
    // Robust learning filters the memory between trials: the plant holds
    // after each trial until the controller is READY for the next one.
    let hold_between_trials = cfg.controller.learning == LearningMode::Robust;
    let period_ns = cfg.period_ns();
    let period_s = cfg.period_s();
    let deadline_ns = cfg.plant.deadline_us * 1000;
    let poll_ns = cfg.plant_poll_ns();
    let traj = Trajectory::new(&cfg.trajectory);
    let start = traj.at(0.0);
    let mut plant = Plant::new(&cfg.model);
    plant.reset(&start);
    // q_d of every tick of a trial, for the status line's max |e|.
    let reference: Vec<[f64; 3]> = (0..ticks_per_trial as usize)
        .map(|n| traj.at_tick(n, period_s).q)
        .collect();
    let mut window = StatusWindow::new();
    let mut stats = CycleStats::new();
    let torque_fd = ipc::listener_fd(&ports.torque_listener);
    let mut deadline_timer = common::deadline::DeadlineTimer::new()
        .map_err(|e| ProcessError::Other(format!("creating the deadline timer (timerfd): {e}")))?;
    let limit = cfg.plant.torque_limit;
    let brake = cfg.plant.brake_gain;
    let wait_policy = cfg.plant.on_controller_loss == OnControllerLoss::Wait;
    let mut last_tau = Vector3::zeros();
    let mut miss_fallback = MissFallback::default();
    let mut consecutive_misses = 0u32;
    let mut exit = PlantExit::Completed;
    let mut mode = Mode::Hold { after: None };
    let mut start_next: Option<u32> = None;
    let (mut trial_ticks, mut hold_ticks, mut held_in_a_row) = (0u64, 0u64, 0u64);
    let (mut restarts, mut losses) = (0u32, 0u32);
    let mut ran_before = false;
    // Length of the missed list when the trial attempt in progress began.
    let mut attempt_start_len = 0usize;
    let mut missed_abandoned = 0u64;

    // Drop anything a previous controller instance left in the buffer.
    while let Ok(Some(_)) = ports.torque_sub.receive() {}
    ipc::drain_listener(&ports.torque_listener);

    let mut meter = HygieneMeter::new(common::hygiene::DEFAULT_WARMUP_CYCLES);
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
    let t0 = (clock::now_ns() / period_ns + 5) * period_ns;
    // The torque wait's deadline (common::deadline), armed for each tick at
    // the end of the one before.
    deadline_timer.arm_at(t0 + deadline_ns);
    let mut seq = 0u64;
    'ticks: loop {
        let t_sched = t0 + seq * period_ns;
        // 1. Absolute sleep to the tick (retry after a signal unless stopping).
        let mut t_target = t_sched + wake_late_ns;
        if let (Some(st), Mode::Run { trial, index }) = (pending_stall, mode) {
            if st.at == (TickId { trial, index }) && start_next.is_none() {
                t_target += st.ms * 1_000_000;
                pending_stall = None;
            }
        }
        let _ = clock::sleep_to_tick(t_target); // a stop is handled just below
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
        if let Some(k) = start_next.take() {
            if let Mode::Run { index, .. } = mode {
                if index > 0 {
                    // A replacement controller restarts the attempt in progress.
                    missed_abandoned += (stats.missed_ticks.len() - attempt_start_len) as u64;
                    stats.missed_ticks.truncate(attempt_start_len);
                }
            }
            let goes_on = mode == Mode::Hold { after: Some(k - 1) };
            if ran_before && !goes_on {
                restarts += 1;
                // `hold-last` holds this attempt's last torque: the abandoned
                // attempt's must not carry over (as in a replay from a checkpoint).
                last_tau = Vector3::zeros();
            }
            ran_before = true;
            mode = Mode::Run { trial: k, index: 0 };
            consecutive_misses = 0;
            held_in_a_row = 0;
        }
        let (trial, index, flags) = match mode {
            Mode::Hold { after: None } => (0, 0, FLAG_HOLD),
            Mode::Hold { after: Some(k) } => (k, 0, FLAG_HOLD | FLAG_BETWEEN_TRIALS),
            Mode::Run { trial, index } => {
                let mut f = 0;
                if index == 0 {
                    attempt_start_len = stats.missed_ticks.len();
                    plant.reset(&start);
                    miss_fallback.clear();
                    window.max_abs_e = 0.0;
                    f |= FLAG_TRIAL_START | FLAG_RESET;
                }
                if index + 1 == ticks_per_trial {
                    f |= FLAG_TRIAL_END;
                }
                (trial, index, f)
            }
        };
        let s = *plant.state();
        let tick_abs_e = match mode {
            Mode::Run { index, .. } => window.track_error(&reference[index as usize], &s.q),
            Mode::Hold { .. } => 0.0,
        };
        let t_publish = clock::now_ns();
        let state = JointState {
            seq,
            trial,
            index,
            t_sched_ns: t_sched,
            t_wake_ns: t_wake,
            t_publish_ns: t_publish,
            q: s.q.into(),
            qd: s.qd.into(),
            flags,
            misses: stats.missed.min(u32::MAX as u64) as u32,
        };
        // 2. Publish and notify.
        ipc::send(&ports.state_pub, &ports.state_notifier, state)?;
        let t_published = clock::now_ns();
        let deadline = t_sched + deadline_ns;
        let poll_until = t_published + poll_ns;

        // 3. Wait for the answer to this seq until the deadline.
        let mut accepted: Option<(TorqueCommand, u64)> = None;
        let mut peer_left = false;
        let mut classified = false;
        let late_wake = t_published >= deadline;
        if !late_wake {
            'wait: loop {
                while let Some(cmd) = alloc_count::in_ipc(|| ports.torque_sub.receive())
                    .ok()
                    .flatten()
                    .map(|s| *s)
                {
                    let arrival = clock::now_ns();
                    if cmd.flags & FLAG_SHUTDOWN != 0 {
                        peer_left = true;
                        continue;
                    }
                    if cmd.flags & FLAG_READY != 0 {
                        // A controller ready to run trial k from its start: taken in a
                        // hold, or mid-trial when the current controller is not answering.
                        let valid = cmd.trial >= 1 && (trials == 0 || cmd.trial <= trials);
                        let holding = matches!(mode, Mode::Hold { .. });
                        if valid && (holding || consecutive_misses > 0 || peer_left) {
                            start_next = Some(cmd.trial);
                        }
                        continue;
                    }
                    if matches!(mode, Mode::Hold { .. }) {
                        continue;
                    }
                    if cmd.seq == seq {
                        if arrival <= deadline {
                            accepted = Some((cmd, arrival));
                            break 'wait;
                        }
                        // This tick's answer, just too late: its cause is known now.
                        stats.settle_pending();
                        stats.pending = Some(PendingMiss { seq, t_publish });
                        stats.late_answer(&cmd, arrival);
                        classified = true;
                    } else if cmd.seq < seq {
                        stats.late_answer(&cmd, arrival);
                    }
                    // cmd.seq > seq cannot answer a state not yet published: ignored.
                }
                let now = clock::now_ns();
                let holding = matches!(mode, Mode::Hold { .. });
                if now >= deadline || peer_left || (holding && start_next.is_some()) {
                    break;
                }
                if now < poll_until {
                    // plant.poll-us: the answer may come before a wake-up would.
                    std::hint::spin_loop();
                    continue;
                }
                deadline_timer.arm_at(deadline); // armed last tick: no system call
                match deadline_timer.wait_readable(torque_fd) {
                    Wake::Ready => {
                        alloc_count::in_ipc(|| ipc::drain_listener(&ports.torque_listener))
                    }
                    // Expired before the deadline it was armed for cannot
                    // be; re-arm rather than spin if it ever is.
                    Wake::TimedOut if clock::now_ns() < deadline => {
                        deadline_timer.rearm_at(deadline)
                    }
                    Wake::TimedOut | Wake::Interrupted => {}
                }
            }
        }
        let t_resume = clock::now_ns();
        let (mut s2t_ns, mut slack_ns) = (NONE, NONE);
        // 4. Accept or fall back, then integrate.
        let tau = match mode {
            Mode::Hold { .. } => {
                hold_ticks += 1;
                held_in_a_row += 1;
                fallback_torque(Fallback::Brake, &last_tau, &s.qd, &brake)
            }
            Mode::Run { trial, index } => {
                trial_ticks += 1;
                match accepted {
                    Some((cmd, arrival)) if torque_acceptable(&cmd.tau, &limit) => {
                        stats.answered += 1;
                        stats.latency.record_diff(arrival, t_publish);
                        stats.slack.record(deadline - arrival);
                        (s2t_ns, slack_ns) =
                            (arrival.saturating_sub(t_publish), deadline - arrival);
                        if let Some(b) = faults.trace_break.as_mut() {
                            b.check(BreakKind::StateToTorque, seq, s2t_ns);
                        }
                        window.lowest_slack_ns = window.lowest_slack_ns.min(deadline - arrival);
                        consecutive_misses = 0;
                        stats.settle_pending();
                        last_tau = Vector3::from(cmd.tau);
                        miss_fallback.clear();
                        last_tau
                    }
                    other => {
                        if other.is_some() {
                            stats.rejected += 1;
                            stats.causes.rejected_torque += 1;
                        } else if late_wake {
                            stats.causes.plant_woke_late += 1;
                        } else if !classified {
                            // Cause decided later if the answer turns up; else unanswered.
                            stats.settle_pending();
                            stats.pending = Some(PendingMiss { seq, t_publish });
                        }
                        stats.miss(TickId { trial, index });
                        // Only a tick the plant waited on without an answer counts
                        // against the controller; the plant's own late wake-ups do not.
                        if !late_wake {
                            consecutive_misses += 1;
                        }
                        miss_fallback.torque(&cfg.plant, &last_tau, &s.qd)
                    }
                }
            }
        };
        if let Err(e) = plant.step(&tau, period_s) {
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
            trial,
            index,
            running: matches!(mode, Mode::Run { .. }),
            trial_end: matches!(mode, Mode::Run { .. }) && index + 1 == ticks_per_trial,
            abs_e: tick_abs_e,
            causes: stats.causes,
        });
        seq += 1;
        meter.at_cycle(seq);
        // The next tick's deadline, armed now: after this tick's answer and
        // before the sleep, so that moving the timer (a trap on a VM) delays
        // neither the next state nor its round trip (docs/latency.md).
        deadline_timer.arm_at(t0 + seq * period_ns + deadline_ns);
        // 5. What next.
        match mode {
            Mode::Hold { .. } => {
                if start_next.is_none() && !wait_policy && held_in_a_row >= hold_limit_ticks {
                    exit = PlantExit::ControllerLost;
                    break 'ticks;
                }
            }
            Mode::Run { trial, index } => {
                let lost = peer_left || consecutive_misses >= cfg.plant.peer_lost_misses;
                if lost && start_next.is_none() {
                    losses += 1;
                    stats.settle_pending();
                    if wait_policy {
                        // The attempt is abandoned; it will be run again from its start.
                        missed_abandoned += (stats.missed_ticks.len() - attempt_start_len) as u64;
                        stats.missed_ticks.truncate(attempt_start_len);
                        mode = Mode::Hold { after: None };
                        held_in_a_row = 0;
                        continue 'ticks;
                    }
                    exit = if peer_left {
                        PlantExit::ControllerLeft
                    } else {
                        PlantExit::ControllerLost
                    };
                    break 'ticks;
                }
                if start_next.is_some() {
                    continue 'ticks; // restart at the next tick
                }
                if index + 1 < ticks_per_trial {
                    mode = Mode::Run {
                        trial,
                        index: index + 1,
                    };
                    continue 'ticks;
                }
                // The trial is complete: its status line (dropped, never
                // waited for, if the health thread fell behind).
                telemetry
                    .status
                    .push(window.close(trial, stats.causes, restarts));
                if trials != 0 && trial >= trials {
                    break 'ticks; // every trial done
                } else if hold_between_trials {
                    mode = Mode::Hold { after: Some(trial) };
                    held_in_a_row = 0;
                } else {
                    mode = Mode::Run {
                        trial: trial + 1,
                        index: 0,
                    };
                }
            }
        }
    }
    let allocations = CycleAllocations::since(seq, alloc_start, ipc_start, system_start);
    drop(armed);
    drop(pool);
    let hygiene = meter.finish(seq);
    stats.settle_pending();
    // Tell the peer: run complete, or shutting down.
    let last_flags = if exit == PlantExit::Completed {
        FLAG_RUN_COMPLETE
    } else {
        FLAG_SHUTDOWN
    };
    let now = clock::now_ns();
    let goodbye = JointState {
        seq,
        trial: 0,
        index: 0,
        t_sched_ns: now,
        t_wake_ns: now,
        t_publish_ns: now,
        flags: last_flags,
        misses: stats.missed.min(u32::MAX as u64) as u32,
        ..Default::default()
    };
    let _ = ipc::send(&ports.state_pub, &ports.state_notifier, goodbye);
    // Give the controller a moment to read it before the ports go away.
    std::thread::sleep(Duration::from_millis(20));
    Ok(PlantReport {
        exit,
        rt: RtReport::default(),
        dead_nodes_cleaned: 0,
        ticks: seq,
        trial_ticks,
        hold_ticks,
        restarts,
        controller_losses: losses,
        answered: stats.answered,
        missed: stats.missed,
        misses_by_cause: stats.causes,
        stale_torques: stats.stale,
        rejected_torques: stats.rejected,
        first_miss: stats.first_miss,
        missed_ticks: stats.missed_ticks,
        missed_ticks_truncated: stats.truncated,
        missed_in_abandoned_attempts: missed_abandoned,
        allocations,
        hygiene,
        histograms: vec![
            StoredHistogram::new(hist::WAKE_LATENCY, &stats.wake),
            StoredHistogram::new(hist::CYCLE_EXEC, &stats.exec),
            StoredHistogram::new(hist::STATE_TO_TORQUE, &stats.latency),
            StoredHistogram::new(hist::SLACK, &stats.slack),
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
    })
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
