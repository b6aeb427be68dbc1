//! `bench run`: the product's main job. Starts the plant and the controller
//! as two child processes (this same executable, subcommands `plant` and
//! `controller`), watches them, logs both streams, and reports.

use crate::cli::TrialsArgs;
use crate::product::observer::{self, ObserverResult, Progress};
use crate::product::recording::{self, RecordFormat};
use anyhow::Context;
use arm::any_arm::{ClosedFormPuma3, LawModel};
use arm::{Arm, SimulatedArm};
use bench_report::files as report;
use bench_report::run::{
    histograms, latency_histograms, replay_blocker, timing_summary, ChildExits, ReplayCheck,
    RunReport,
};
use controller_report::ControllerReport;
use ilc::{Resume, TrialMetrics, TrialTrace};
use loop_core::robot::{on_arm, OnArm};
use loop_core::Config;
use loop_stats::StoredHistogram;
use plant_report::PlantReport;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Arguments of `bench run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    /// The configuration, the trial shape, the output folder.
    pub trials: TrialsArgs,
    /// Controller wait strategy (overrides controller.wait).
    #[arg(long, value_enum)]
    pub wait: Option<loop_core::config::WaitStrategy>,
    /// Do not subscribe to the streams nor log them (to measure the observer's cost).
    #[arg(long)]
    pub no_observer: bool,
    /// How the observer records both streams: mcap (samples.mcap, for
    /// Foxglove and PlotJuggler), csv, both (`mcap,csv`) or none.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "mcap")]
    pub record: Vec<RecordFormat>,
    /// Skip the PNG plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Fail if any real-time setting is refused.
    #[arg(long)]
    pub strict: bool,
    /// Background load for the whole run (at the normal policy).
    #[arg(long, value_enum, default_value = "none")]
    pub load: bench_report::load::LoadKind,
    /// Cores the load runs on (default: every core).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub load_cpus: Vec<usize>,
    /// Trace a late tick: when a tick's wake or state-to-torque latency
    /// passes N us, the plant marks ftrace and stops it; the trace and a
    /// summary of what ran before it are saved in the run folder.
    #[arg(long, value_name = "N")]
    pub break_us: Option<u64>,
    /// FAULT INJECTION (tests): the plant stalls MS ms before tick INDEX of trial TRIAL.
    #[arg(long, hide = true, value_name = "TRIAL:INDEX:MS")]
    pub fault_stall: Option<String>,
    /// FAULT INJECTION (tests): the plant's driver misbehaves once (`plant --fault-driver`).
    #[arg(long, hide = true, value_name = "FAULT")]
    pub fault_driver: Option<String>,
    /// Start the controller through this command prefix (space-separated,
    /// e.g. `nsenter -t PID -n -m --`): the cross-host tests put it on
    /// another network namespace, behind the bridges (docs/cross-host.md).
    #[arg(long, hide = true, value_name = "COMMAND", value_delimiter = ' ')]
    pub controller_via: Vec<String>,
}

/// Unix time (ms) of the moment `ago` before now.
fn started_unix_ms(ago: std::time::Duration) -> u64 {
    std::time::SystemTime::now()
        .checked_sub(ago)
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_millis() as u64)
}

/// A run's replay offline, on the simulated arm the run's hardware has.
struct Replay<'a, const N: usize, M> {
    cfg: &'a Config,
    model: M,
    fresh: Resume<N>,
    faults: &'a ilc::FaultPattern,
}

impl<const N: usize, M: LawModel<N>> plant_hardware::OnSimulated<N> for Replay<'_, N, M> {
    type Out = Result<ilc::LockstepResult<N>, ilc::LockstepError<N>>;
    fn on<S: SimulatedArm<N>>(self, arm: S) -> Self::Out {
        let r = self;
        ilc::run_lockstep_of(r.cfg, arm, r.model, r.fresh, r.faults, |_| {})
    }
}

/// Replays a completed run offline with its faults and compares the trial
/// metrics bit for bit. None when the run cannot be replayed (it did not
/// complete, or recorded more faults than it could list). `arm` and
/// `model` are the run's robot, as its processes built it. With the check,
/// the replay's first and last trial.
pub fn replay_check<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
    cfg: &Config,
    r: &RunReport<N>,
    arm: A,
    model: M,
) -> Option<(ReplayCheck, [TrialTrace<N>; 2])> {
    if replay_blocker(cfg, r).is_some() {
        return None;
    }
    let (p, c) = (r.plant.as_ref()?, r.controller.as_ref()?);
    let until_stopped =
        cfg.task.trials == 0 && p.exit == loop_core::cycle::PlantExit::StoppedBySignal;
    let faults = ilc::FaultPattern {
        missed: p.missed_ticks.iter().copied().collect(),
        skipped: c.skipped_ticks.iter().copied().collect(),
    };
    let mut replay_cfg = cfg.clone();
    if until_stopped {
        replay_cfg.task.trials = r.trials.len() as u32;
    }
    let fresh = Resume::<N>::fresh(&replay_cfg);
    let setup = plant_hardware::HardwareSetup {
        simulator: arm,
        config: &replay_cfg,
    };
    let visit = Replay {
        cfg: &replay_cfg,
        model,
        fresh,
        faults: &faults,
    };
    let offline = plant_hardware::with_replay_arm(setup, visit).ok()??.ok()?;
    let mut first_difference = None;
    for (a, b) in r.trials.iter().zip(&offline.metrics) {
        let same = a.bits() == b.bits() && a.learning == b.learning;
        if !same && first_difference.is_none() {
            first_difference = Some(format!("trial {}: run {:?} vs replay {:?}", a.trial, a, b));
        }
    }
    if first_difference.is_none() && c.saturated != offline.saturated {
        first_difference = Some(format!(
            "torques saturated at plant.torque-limit: run {}, replay {}",
            c.saturated, offline.saturated
        ));
    }
    let trials_compared = r.trials.len().min(offline.metrics.len());
    let identical = first_difference.is_none() && r.trials.len() == offline.metrics.len();
    if first_difference.is_none() && !identical {
        first_difference = Some(format!(
            "run has {} trials, replay {}",
            r.trials.len(),
            offline.metrics.len()
        ));
    }
    let check = ReplayCheck {
        misses_replayed: faults.missed.len(),
        skips_replayed: faults.skipped.len(),
        trials_compared,
        identical,
        first_difference,
    };
    Some((check, [offline.first, offline.last]))
}

/// What `run_loop_processes` gives back, for a robot of `N` joints.
pub struct LoopRun<const N: usize = 3> {
    /// The report (also written as report.json).
    pub report: RunReport<N>,
    /// Folder of the run.
    pub dir: PathBuf,
    /// What the observer saw (None with --no-observer, or when it failed).
    pub observed: Option<ObserverResult<N>>,
    /// The first and last trial of the offline replay, when it equals the
    /// run to the last bit: then they are the run's own trajectory, every
    /// tick of it (a tick dropped in a stall is never published, so the
    /// observer cannot see it).
    pub replayed: Option<[TrialTrace<N>; 2]>,
    /// Files of the run that could not be written, and why.
    pub problems: Vec<String>,
}

/// The file in a run's folder that holds its resolved configuration.
pub const CONFIG_FILE: &str = "config.toml";

/// Writes `cfg` (every key, resolved) to `<dir>/config.toml` and returns
/// the arguments that make a child process load exactly it: the children
/// of a run get one file, never override strings.
pub fn child_config(dir: &Path, cfg: &Config) -> anyhow::Result<Vec<String>> {
    let path = dir.join(CONFIG_FILE);
    let text = format!(
        "# The resolved configuration of this run (every key), as bench handed it to its processes.\n{}",
        cfg.to_toml_string()
    );
    loop_platform::fsutil::write_atomic(&path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(vec!["--config".into(), path.display().to_string()])
}

/// A child process whose report (`--stats-out -`) arrives through a pipe on
/// its standard output, so that a full output disk cannot lose it; its
/// standard error goes to `<role>.log`.
struct ReportingChild {
    role: &'static str,
    child: Child,
    report: std::thread::JoinHandle<std::io::Result<Vec<u8>>>,
}

fn spawn_child(
    role: &'static str,
    via: &[String],
    cfg_args: &[String],
    extra: &[String],
    dir: &Path,
) -> anyhow::Result<ReportingChild> {
    let exe = std::env::current_exe().context("locating the bench executable")?;
    let log = std::fs::File::create(dir.join(format!("{role}.log")))
        .with_context(|| format!("creating {role}.log"))?;
    let mut cmd = match via.split_first() {
        Some((first, rest)) => {
            let mut c = Command::new(first);
            c.args(rest).arg(exe);
            c
        }
        None => Command::new(exe),
    };
    let mut child = crate::child::tie_to_this_process(&mut cmd)
        .arg(role)
        .args(cfg_args)
        .args(["--stats-out", "-"])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::from(log))
        .spawn()
        .with_context(|| format!("starting the {role} process"))?;
    let mut out = child.stdout.take().expect("stdout is piped");
    let report = std::thread::spawn(move || {
        let mut buf = Vec::new();
        std::io::Read::read_to_end(&mut out, &mut buf).map(|_| buf)
    });
    Ok(ReportingChild {
        role,
        child,
        report,
    })
}

impl ReportingChild {
    /// After the child exited: its report (None if it wrote none, e.g. it
    /// was killed), also saved as `<role>.json` in `dir`; a file that cannot
    /// be written is added to `problems`.
    fn collect<T: serde::de::DeserializeOwned>(
        self,
        dir: &Path,
        problems: &mut Vec<String>,
    ) -> Option<T> {
        let bytes = self.report.join().ok()?.ok()?;
        let report = serde_json::from_slice(&bytes).ok()?;
        let name = format!("{}.json", self.role);
        if let Err(e) = loop_platform::fsutil::write_atomic(&dir.join(&name), &bytes) {
            problems.push(format!("could not write {name}: {e}"));
        }
        Some(report)
    }
}

/// Lines of `trials.jsonl` written so far (progress).
fn trials_so_far<const N: usize>(path: &Path) -> Vec<TrialMetrics<N>> {
    std::fs::read_to_string(path)
        .map(|t| {
            t.lines()
                .filter_map(|l| serde_json::from_str(l).ok())
                .collect()
        })
        .unwrap_or_default()
}

/// Bytes the observer's sample logs take per tick in `format` (both
/// streams: CSV about 265 B measured, MCAP about 100 B; rounded up).
pub fn sample_bytes_per_tick(format: RecordFormat) -> u64 {
    match format {
        RecordFormat::Csv => 300,
        RecordFormat::Mcap => 250,
        RecordFormat::None => 0,
    }
}
/// Bytes a run writes besides the sample logs and the checkpoint: plots,
/// reports and logs (about 2 MB measured, doubled).
pub const REPORT_BYTES: u64 = 4 << 20;

/// Bytes the interval log takes per second (six histograms, about 300 B
/// each, rounded up).
pub const HLOG_BYTES_PER_SECOND: u64 = 4096;

/// What a run will write into its output folder, about (bytes).
pub fn bytes_needed(cfg: &Config, recording: &[RecordFormat]) -> u64 {
    let per_trial = cfg.ticks_per_trial() as u64;
    let per_tick: u64 = recording.iter().map(|f| sample_bytes_per_tick(*f)).sum();
    let logs = (cfg.task.trials as u64)
        .saturating_mul(per_trial)
        .saturating_mul(per_tick);
    // The checkpoint is about 60 B per tick of a trial; a new one is written
    // beside the old one before it replaces it, and one backup is kept.
    // The interval log: six histograms a second, about 300 B each.
    let seconds = (cfg.task.trials as u64).saturating_mul(cfg.task.trial_seconds.ceil() as u64 + 1);
    logs.saturating_add(REPORT_BYTES)
        .saturating_add(seconds.saturating_mul(HLOG_BYTES_PER_SECOND))
        .saturating_add(per_trial.saturating_mul(3 * 60))
}

/// Bytes in decimal units with one decimal: `4.2 MB`.
pub fn human_bytes(b: u64) -> String {
    let mut v = b as f64;
    for unit in ["B", "kB", "MB", "GB", "TB"] {
        if v < 1000.0 {
            return format!("{v:.1} {unit}");
        }
        v /= 1000.0;
    }
    format!("{v:.1} PB")
}

/// Refuses to start a run whose output cannot fit in the folder's free space.
pub fn check_free_space(
    dir: &Path,
    cfg: &Config,
    recording: &[RecordFormat],
) -> anyhow::Result<()> {
    let need = bytes_needed(cfg, recording);
    let per_tick: u64 = recording.iter().map(|f| sample_bytes_per_tick(*f)).sum();
    let free = loop_platform::fsutil::free_bytes(dir)
        .map_err(|e| anyhow::anyhow!("cannot read the free space of {}: {e}", dir.display()))?;
    if free < need {
        let logs = if per_tick > 0 {
            format!(
                " (sample logs {} at {per_tick} B per tick)",
                human_bytes(need - bytes_needed(cfg, &[]))
            )
        } else {
            String::new()
        };
        anyhow::bail!(
            "output folder {} has {} free, but this run writes about {}{logs}: free some space or choose another --out{}",
            dir.display(),
            human_bytes(free),
            human_bytes(need),
            if per_tick > 0 {
                ", or leave out the sample logs with --record none"
            } else {
                ""
            }
        );
    }
    Ok(())
}

/// Extra command-line arguments for the children (fault injection).
#[derive(Debug, Clone, Default)]
pub struct ChildExtras {
    /// Appended to the plant's arguments.
    pub plant: Vec<String>,
    /// Appended to the controller's arguments.
    pub controller: Vec<String>,
    /// The command prefix the controller is started through (empty: none).
    pub controller_via: Vec<String>,
}

/// Starts plant and controller of the closed-form PUMA-3 with one
/// configuration, watches them to the end, and collects everything. Shared
/// by `bench jitter`, `scale` and the A/B sides.
pub fn run_loop_processes(
    cfg: &Config,
    dir: &Path,
    observer: Option<&[RecordFormat]>,
    show_progress: bool,
    extras: &ChildExtras,
) -> anyhow::Result<LoopRun> {
    let robot = (Arm::new(&cfg.model), ClosedFormPuma3);
    run_loop_processes_of(cfg, dir, observer, show_progress, extras, robot)
}

/// [`run_loop_processes`] for any robot of `N` joints: `robot` is its
/// simulated arm and the law's model, for the replay.
pub fn run_loop_processes_of<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
    cfg: &Config,
    dir: &Path,
    observer: Option<&[RecordFormat]>,
    show_progress: bool,
    extras: &ChildExtras,
    robot: (A, M),
) -> anyhow::Result<LoopRun<N>> {
    check_free_space(dir, cfg, observer.unwrap_or(&[]))?;
    let t_start = Instant::now();
    let mut children = spawn_loop::<N>(cfg, dir, observer, extras)?;
    let exits = watch_loop(&mut children, cfg, dir, show_progress)?;
    Ok(collect_loop(cfg, dir, children, exits, t_start, robot))
}

/// The processes of one loop, and the observer beside them.
struct LoopChildren<const N: usize> {
    plant: ReportingChild,
    controller: ReportingChild,
    observer: Option<std::thread::JoinHandle<anyhow::Result<ObserverResult<N>>>>,
    /// Tells the observer to stop.
    stop: Arc<AtomicBool>,
    progress: Arc<Progress>,
}

/// Starts the plant, the observer (when asked) and the controller, all
/// with the run's `config.toml`. The controller starts the trials, so it
/// comes last: the observer then sees the first trial from its first tick.
fn spawn_loop<const N: usize>(
    cfg: &Config,
    dir: &Path,
    observer: Option<&[RecordFormat]>,
    extras: &ChildExtras,
) -> anyhow::Result<LoopChildren<N>> {
    let cfg_args = &child_config(dir, cfg)?;
    // Files of an earlier run in the same folder must not be mistaken for this one's.
    for f in ["plant.json", "controller.json", "trials.jsonl"] {
        let _ = std::fs::remove_file(dir.join(f));
    }
    let hlog = |f: &str| ["--hlog".to_string(), dir.join(f).display().to_string()];
    let plant_extra: Vec<String> = hlog(PLANT_HLOG)
        .into_iter()
        .chain(extras.plant.iter().cloned())
        .collect();
    let plant = spawn_child("plant", &[], cfg_args, &plant_extra, dir)?;
    let stop = Arc::new(AtomicBool::new(false));
    let progress = Arc::new(Progress::default());
    let observer = match observer {
        Some(formats) => Some(start_observer(cfg, dir, formats, &stop, &progress)?),
        None => None,
    };
    let t_wait = Instant::now();
    while observer.as_ref().is_some_and(|t| !t.is_finished())
        && !progress.subscribed.load(Ordering::SeqCst)
        && t_wait.elapsed() < Duration::from_secs(30)
    {
        std::thread::sleep(Duration::from_millis(2));
    }
    let path = |f: &str| dir.join(f).display().to_string();
    let controller_extra: Vec<String> = [
        "--metrics-out".into(),
        path("trials.jsonl"),
        "--checkpoint".into(),
        path("checkpoint.json"),
    ]
    .into_iter()
    .chain(hlog(CONTROLLER_HLOG))
    .chain(extras.controller.iter().cloned())
    .collect();
    let controller = spawn_child(
        "controller",
        &extras.controller_via,
        cfg_args,
        &controller_extra,
        dir,
    )?;
    Ok(LoopChildren {
        plant,
        controller,
        observer,
        stop,
        progress,
    })
}

/// The observer thread: it subscribes to both streams and records them.
fn start_observer<const N: usize>(
    cfg: &Config,
    dir: &Path,
    formats: &[RecordFormat],
    stop: &Arc<AtomicBool>,
    progress: &Arc<Progress>,
) -> anyhow::Result<std::thread::JoinHandle<anyhow::Result<ObserverResult<N>>>> {
    let sinks =
        recording::open_sinks::<N>(formats, dir, cfg).context("creating the sample recordings")?;
    let cfg = cfg.clone();
    let (stop, progress) = (stop.clone(), progress.clone());
    Ok(std::thread::spawn(move || {
        let (node, _) = loop_transport::create_node(&cfg.services, "bench-observer")?;
        let services =
            loop_transport::LoopServices::<N>::open(&node, &cfg, Duration::from_secs(30), false)?;
        let trials = cfg.task.trials;
        Ok(observer::observe(&services, sinks, trials, stop, progress)?)
    }))
}

/// Waits for both processes to exit, showing the progress (trials done,
/// misses) and passing a SIGINT/SIGTERM on to them once.
fn watch_loop<const N: usize>(
    children: &mut LoopChildren<N>,
    cfg: &Config,
    dir: &Path,
    show_progress: bool,
) -> anyhow::Result<ChildExits> {
    let mut bar =
        show_progress.then(|| crate::product::progress::RunProgress::new(cfg.task.trials));
    let mut exits = ChildExits {
        plant: None,
        controller: None,
    };
    let (mut plant_done, mut ctrl_done, mut forwarded) = (false, false, false);
    while !(plant_done && ctrl_done) {
        if loop_platform::signals::stop_requested() && !forwarded {
            for c in [&children.plant, &children.controller] {
                let _ = loop_platform::sys::send_signal(c.child.id(), libc::SIGTERM);
            }
            forwarded = true;
        }
        if !plant_done {
            if let Some(s) = children.plant.child.try_wait()? {
                (exits.plant, plant_done) = (s.code(), true);
            }
        }
        if !ctrl_done {
            if let Some(s) = children.controller.child.try_wait()? {
                (exits.controller, ctrl_done) = (s.code(), true);
            }
        }
        if let Some(b) = bar.as_mut() {
            let done = trials_so_far::<N>(&dir.join("trials.jsonl"));
            b.update(&done, children.progress.misses.load(Ordering::Relaxed));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    if let Some(b) = bar {
        b.finish();
    }
    Ok(exits)
}

/// Collects the reports of the exited processes and the observer, and
/// assembles the run's report (with its offline replay).
fn collect_loop<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
    cfg: &Config,
    dir: &Path,
    children: LoopChildren<N>,
    exit_codes: ChildExits,
    t_start: Instant,
    (arm, model): (A, M),
) -> LoopRun<N> {
    children.stop.store(true, Ordering::SeqCst);
    let mut problems = Vec::new();
    let mut observed = match children.observer.map(|t| t.join()) {
        Some(Ok(Ok(r))) => Some(r),
        Some(Ok(Err(e))) => {
            eprintln!("warning: the observer failed: {e:#}");
            problems.push(format!("the sample logs are incomplete: {e:#}"));
            None
        }
        Some(Err(_)) => {
            problems.push("the sample logs are incomplete: the observer panicked".into());
            None
        }
        None => None,
    };
    let plant_report: Option<PlantReport> = children.plant.collect(dir, &mut problems);
    let ctrl_report: Option<ControllerReport<N>> = children.controller.collect(dir, &mut problems);
    let trials = ctrl_report
        .as_ref()
        .map(|c| c.trials.clone())
        .unwrap_or_else(|| trials_so_far(&dir.join("trials.jsonl")));
    if let Some(o) = observed.as_mut() {
        // Lost = what the processes say they sent minus what the observer logged
        // (the controller sends no torque for a state it skipped: not a loss).
        if let Some(p) = &plant_report {
            o.stats.states_lost = p.trial_ticks.saturating_sub(o.stats.states_logged);
        }
        if let Some(c) = &ctrl_report {
            o.stats.torques_lost = c.answered.saturating_sub(o.stats.torques_logged);
        }
    }
    let started = started_unix_ms(t_start.elapsed());
    let mut report = RunReport {
        command: "run".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        build: bench_report::provenance::GIT_DESCRIBE.into(),
        started_unix_ms: started,
        config: cfg.clone(),
        exit_codes,
        trials,
        plant: plant_report,
        controller: ctrl_report,
        observer: observed.as_ref().map(|o| o.stats.clone()),
        wall_s: t_start.elapsed().as_secs_f64(),
        load: None,
        replay: None,
        trace: None,
        provenance: Some(crate::product::doctor::provenance(
            Path::new("/"),
            cfg,
            started / 1000,
        )),
    };
    let replay = replay_check(cfg, &report, arm, model);
    let replayed = replay
        .as_ref()
        .filter(|(check, _)| check.identical)
        .map(|(_, traces)| traces.clone());
    report.replay = replay.map(|(check, _)| check);
    write_histogram_files(dir, &report, &mut problems);
    LoopRun {
        report,
        dir: dir.to_path_buf(),
        observed,
        replayed,
        problems,
    }
}

/// The part logs the processes write (merged into [`RUN_HLOG`]).
pub const PLANT_HLOG: &str = "plant.hlog";
/// The controller's part log.
pub const CONTROLLER_HLOG: &str = "controller.hlog";
/// The run's interval log: both processes, one interval per second per histogram.
pub const RUN_HLOG: &str = "latency.hlog";

/// Writes the run's interval log (the part logs merged, times relative to
/// the first interval) and one `.hgrm` percentile distribution per histogram.
fn write_histogram_files<const N: usize>(dir: &Path, r: &RunReport<N>, problems: &mut Vec<String>) {
    let parts: Vec<String> = [PLANT_HLOG, CONTROLLER_HLOG]
        .iter()
        .filter_map(|f| std::fs::read_to_string(dir.join(f)).ok())
        .collect();
    let parts: Vec<&str> = parts.iter().map(String::as_str).collect();
    if let Some(text) = loop_stats::intervals::merge_hlogs(
        &parts,
        "bench run: one interval per second per histogram, values in ns",
    ) {
        match loop_platform::fsutil::write_atomic(&dir.join(RUN_HLOG), text.as_bytes()) {
            Ok(()) => {
                for f in [PLANT_HLOG, CONTROLLER_HLOG] {
                    let _ = std::fs::remove_file(dir.join(f));
                }
            }
            Err(e) => problems.push(format!("could not write {RUN_HLOG}: {e}")),
        }
    }
    write_hgrms(dir, &histograms(r), problems);
}

/// Writes `<name>.hgrm`, the percentile distribution, of each histogram.
pub fn write_hgrms(dir: &Path, hists: &[StoredHistogram], problems: &mut Vec<String>) {
    for h in hists {
        let name = format!("{}.hgrm", h.name);
        let text = match h.decode() {
            Ok(d) => d.percentile_distribution(),
            Err(e) => {
                problems.push(format!("could not decode {}: {e}", h.name));
                continue;
            }
        };
        if let Err(e) = loop_platform::fsutil::write_atomic(&dir.join(&name), text.as_bytes()) {
            problems.push(format!("could not write {name}: {e}"));
        }
    }
}

/// Runs `bench run`; returns the process exit code.
pub fn run(args: &RunArgs) -> anyhow::Result<u8> {
    let mut cfg = args.trials.load(&[])?;
    if let Some(w) = args.wait {
        cfg.controller.wait = w;
    }
    if args.strict {
        cfg.rt.strict = true;
    }
    cfg.validate()?;
    ilc::laws::check(&cfg)?;
    plant_hardware::check(&cfg)?;
    let dir = args.trials.out_dir("run")?;
    loop_platform::signals::install_stop_handlers()?;
    let trials = match cfg.task.trials {
        0 => "trials until stopped (SIGINT/SIGTERM),".to_string(),
        n => format!("{n} trials x"),
    };
    println!(
        "bench run: {} {} s at {} us, wait {}, learning {}, prefix `{}`, output {}",
        trials,
        cfg.task.trial_seconds,
        cfg.task.period_us,
        cfg.controller.wait.name(),
        cfg.controller.learning.name(),
        cfg.services.prefix,
        dir.display()
    );
    let per_tick: u64 = args.record.iter().map(|f| sample_bytes_per_tick(*f)).sum();
    if cfg.task.trials == 0 && !args.no_observer && per_tick > 0 {
        eprintln!(
            "note: a run until stopped logs every sample (about {} per hour); --record none leaves them out",
            human_bytes(3_600_000_000 / cfg.task.period_us.max(1) * per_tick)
        );
    }
    let load_cpus: Vec<usize> = if args.load_cpus.is_empty() {
        (0..loop_platform::cpus::available()).collect()
    } else {
        args.load_cpus.clone()
    };
    let load = (args.load != bench_report::load::LoadKind::None)
        .then(|| crate::load::RunningLoad::start(args.load, &load_cpus));
    let brk = args
        .break_us
        .map(crate::product::breaktrace::PreparedBreak::start);
    let mut extras = ChildExtras::default();
    if let Some(b) = &brk {
        extras.plant.extend(b.plant_args());
    }
    if let Some(st) = &args.fault_stall {
        extras
            .plant
            .extend(["--fault-stall".to_string(), st.clone()]);
    }
    if let Some(f) = &args.fault_driver {
        extras
            .plant
            .extend(["--fault-driver".to_string(), f.clone()]);
    }
    extras.controller_via = args.controller_via.clone();
    let work = RunWork {
        args,
        cfg: &cfg,
        dir: &dir,
        extras,
        load,
        brk,
    };
    on_arm(&cfg, work).with_context(|| format!("robot.urdf {:?}", cfg.robot.urdf))?
}

/// The real-time run of one robot and its outputs.
struct RunWork<'a> {
    args: &'a RunArgs,
    cfg: &'a Config,
    dir: &'a Path,
    extras: ChildExtras,
    load: Option<crate::load::RunningLoad>,
    brk: Option<crate::product::breaktrace::PreparedBreak>,
}

impl OnArm for RunWork<'_> {
    type Output = anyhow::Result<u8>;

    fn run<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
        self,
        arm: A,
        model: M,
    ) -> anyhow::Result<u8> {
        let RunWork {
            args,
            cfg,
            dir,
            extras,
            load,
            brk,
        } = self;
        let lr = run_loop_processes_of(
            cfg,
            dir,
            (!args.no_observer).then_some(args.record.as_slice()),
            true,
            &extras,
            (arm, model),
        );
        let load = load.map(|l| l.stop());
        let mut lr = lr?;
        lr.report.load = load;
        lr.report.trace = brk.map(|b| b.finish(lr.report.plant.as_ref(), dir));
        let r = &lr.report;
        println!("{}", report::trial_header(N));
        for m in &r.trials {
            println!("{}", report::trial_row(m));
        }
        if let Some(line) = report::learning_summary(&r.trials) {
            println!("{line}");
        }
        if let Some(l) = &r.load {
            println!(
                "background load: {} on cores {:?}{}",
                l.kind.name(),
                l.cpus,
                if l.ran {
                    String::new()
                } else {
                    format!(" (did not run: {})", l.detail)
                }
            );
        }
        print!("{}", timing_summary(r));
        if let Some(t) = &r.trace {
            print!("{}", crate::product::breaktrace::summary_text(t));
        }
        let mut problems = lr.problems.clone();
        let write = |name: &str, bytes: &[u8], problems: &mut Vec<String>| {
            if let Err(e) = loop_platform::fsutil::write_atomic(&dir.join(name), bytes) {
                problems.push(format!("could not write {name}: {e}"));
            }
        };
        write(
            "metrics.csv",
            report::metrics_csv(&r.trials).as_bytes(),
            &mut problems,
        );
        write(
            "report.json",
            serde_json::to_string_pretty(r)?.as_bytes(),
            &mut problems,
        );
        if !args.no_plots {
            if let Err(e) = bench_report::plots::write_latency_histograms(
                &dir.join("latency.png"),
                &latency_histograms(r),
                None,
            ) {
                problems.push(e.to_string());
            }
            if let Err(e) = paper_figures(&lr, cfg, dir) {
                problems.push(e);
            }
        }
        for p in &problems {
            eprintln!("warning: {p}");
        }
        println!("report: {}", dir.display());
        let code = match (r.exit_codes.plant, r.exit_codes.controller) {
            (Some(0), Some(0)) if problems.is_empty() => loop_transport::process::OK,
            (Some(0), Some(0)) => {
                eprintln!(
                    "error: the run completed, but its report in {} is incomplete ({} file(s) above)",
                    dir.display(),
                    problems.len()
                );
                loop_transport::process::FAILURE
            }
            (Some(0), other) | (other, _) => {
                let c = other.unwrap_or(loop_transport::process::FAILURE as i32);
                eprintln!(
                    "error: plant exited {:?}, controller exited {:?} (see plant.log and controller.log in {})",
                    r.exit_codes.plant,
                    r.exit_codes.controller,
                    dir.display()
                );
                u8::try_from(c)
                    .unwrap_or(loop_transport::process::FAILURE)
                    .max(loop_transport::process::FAILURE)
            }
        };
        Ok(code)
    }
}

/// The paper's figures of a run's first and last trial: from what the
/// observer saw, or, when a stall dropped ticks it could not see, from the
/// replay that equals the run.
fn paper_figures<const N: usize>(lr: &LoopRun<N>, cfg: &Config, dir: &Path) -> Result<(), String> {
    let r = &lr.report;
    let whole = |[f, l]: &[TrialTrace<N>; 2]| complete(f, cfg) && complete(l, cfg);
    let observed = lr
        .observed
        .as_ref()
        .map(|o| [o.first.clone(), o.last.clone()]);
    let traces = match (&observed, &lr.replayed) {
        _ if lr.observed.is_none() => return Ok(()),
        _ if cfg.task.trials == 0 => {
            println!("note: the paper's figures need a fixed task.trials (a run until stopped has no last trial)");
            return Ok(());
        }
        (Some(o), _) if whole(o) && !r.trials.is_empty() => o,
        (_, Some(replayed)) if whole(replayed) && !r.trials.is_empty() => {
            println!("note: the paper's figures are drawn from the offline replay, identical to the run: the observer did not see every state of the first and last trial (a tick dropped in a stall is never published)");
            replayed
        }
        _ => return Err("paper figures skipped: the observer did not see every state of the first and last trial, and no identical replay has them".into()),
    };
    let [first, last] = traces;
    bench_report::plots::write_experiment_figures(dir, cfg, &r.trials, first, last)
        .map(|_| ())
        .map_err(|e| e.to_string())
}

fn complete<const N: usize>(t: &ilc::TrialTrace<N>, cfg: &Config) -> bool {
    t.q.len() == cfg.ticks_per_trial()
}
