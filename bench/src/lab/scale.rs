//! `bench scale`: how the loop's cost grows. It runs the real loop over a
//! sweep of rates × wait strategies × placements and a sweep of concurrent
//! loops, reports the cost per tick and the latency of each cell, finds the
//! headroom of each row, and checks the learning offline at each rate.
//!
//! A cell at rate R runs the configuration resampled to R
//! ([`Config::resampled_to_rate`]): 3000 ticks a trial, the same trajectory
//! in time, the deadline a fixed share of the period.

use crate::product::run;
use anyhow::Context;
use bench_report::files as report;
use bench_report::jitter::Placement;
use bench_report::run::RunReport;
use bench_report::scale::{
    CellFigures, CpuPerTick, FloorFigures, LoopSeat, OfflineAtRate, ScaleCell, ScaleReport, Sweep,
    Verdict,
};
use loop_core::config::{LearningMode, WaitStrategy};
use loop_core::Config;
use loop_platform::cli::ConfigArgs;
use loop_platform::thread_counters::ThreadCounterReport;
use loop_stats::{LatencyHistogram, Series};
use std::path::{Path, PathBuf};

pub use crate::lab::scale_output::{markdown, write_plots};

/// Arguments of `bench scale`.
#[derive(Debug, Clone, clap::Args)]
pub struct ScaleArgs {
    #[command(flatten)]
    /// Configuration (its own rate is the reference of the offline check).
    pub config: ConfigArgs,
    /// Loop rates of the rate sweep (Hz; each must divide 1 000 000).
    #[arg(long, value_delimiter = ',', default_value = "1000,2000,4000,8000")]
    pub rates: Vec<u64>,
    /// Wait strategies of the rate sweep.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "event,hybrid"
    )]
    pub waits: Vec<WaitStrategy>,
    /// Placements of both sweeps.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "same-core,split"
    )]
    pub placements: Vec<Placement>,
    /// Numbers of concurrent loops of the loop sweep (0 values: no loop sweep).
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    pub loops: Vec<u32>,
    /// Rate of the loop sweep (Hz).
    #[arg(long, default_value_t = 1000, value_name = "HZ")]
    pub loops_rate: u64,
    /// Wait strategy of the loop sweep.
    #[arg(long, value_enum, default_value = "event")]
    pub loops_wait: WaitStrategy,
    /// Trials each loop runs per cell (3000 ticks each).
    #[arg(long, default_value_t = 5)]
    pub trials: u32,
    /// Length of each cell's floor, an empty timed loop at the cell's rate
    /// on the plant's core, measured before the loop (s; 0: none).
    #[arg(long, default_value_t = 2.0, value_name = "S")]
    pub floor_seconds: f64,
    /// Paper-mode trials of the offline learning check at each rate (0: skip it).
    #[arg(long, default_value_t = 40)]
    pub offline_trials: u32,
    /// Skip the plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Output folder (default: out/scale-<UTC time>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The robot sweep instead (names under `robots/` or folders, as
    /// `--robot`): forward dynamics beside Pinocchio's, plant step, law
    /// tick and state-to-torque latency per robot, `--trials` trials each.
    #[arg(long, value_delimiter = ',', value_name = "NAMES")]
    pub robots: Vec<String>,
}

/// The figures of a floor measured with `cfg`.
pub fn floor_figures(f: &crate::lab::floors::Floor, cfg: &Config) -> anyhow::Result<FloorFigures> {
    let h = f.hist.decode().map_err(anyhow::Error::msg)?;
    let mut cpu = ThreadTotals::default();
    cpu.add(&f.hygiene);
    Ok(FloorFigures {
        ticks: h.len(),
        cpu: cpu.cpu(),
        wake_p99_ns: f.hist.summary.p99_ns,
        wakes_past_deadline: h.count_over(cfg.plant.deadline_us * 1000),
    })
}

/// Sums of one role's hygiene over the loops of a cell.
#[derive(Debug, Clone, Copy, Default)]
struct ThreadTotals {
    cycles: u64,
    user_ns: u64,
    system_ns: u64,
    switches: u64,
    syscalls: Option<u64>,
}

impl ThreadTotals {
    fn add(&mut self, h: &ThreadCounterReport) {
        let first = self.cycles == 0;
        self.cycles += h.cycles;
        self.user_ns += h.counts.user_cpu_ns;
        self.system_ns += h.counts.system_cpu_ns;
        self.switches += h.counts.voluntary_switches + h.counts.involuntary_switches;
        self.syscalls = match (first, self.syscalls, h.counts.syscalls) {
            (true, _, s) => s,
            (false, Some(a), Some(b)) => Some(a + b),
            _ => None,
        };
    }

    fn per_tick(&self, n: u64) -> f64 {
        n as f64 / self.cycles.max(1) as f64
    }

    fn cpu(&self) -> CpuPerTick {
        CpuPerTick {
            user_ns: self.per_tick(self.user_ns),
            system_ns: self.per_tick(self.system_ns),
        }
    }
}

/// What a cell takes from one loop's run report, of any joint count: the
/// parts that have none.
#[derive(Debug, Clone)]
pub struct LoopOutcome {
    /// Plant and controller both exited 0.
    pub completed: bool,
    /// The run equals its offline replay.
    pub replay_identical: bool,
    /// The plant's report.
    pub plant: Option<plant_report::PlantReport>,
    /// The controller's real-time thread's counters.
    pub controller_hygiene: Option<ThreadCounterReport>,
    /// Every histogram of the run.
    pub histograms: Vec<loop_stats::StoredHistogram>,
}

impl LoopOutcome {
    /// The outcome of the run `r`.
    pub fn of<const N: usize>(r: &RunReport<N>) -> Self {
        LoopOutcome {
            completed: r.exit_codes.plant == Some(0) && r.exit_codes.controller == Some(0),
            replay_identical: r.replay.as_ref().is_some_and(|c| c.identical),
            plant: r.plant.clone(),
            controller_hygiene: r.controller.as_ref().map(|c| c.hygiene.clone()),
            histograms: bench_report::run::histograms(r),
        }
    }
}

/// Folds the outcomes of a cell's loops into its figures.
pub fn cell_figures(runs: &[LoopOutcome]) -> CellFigures {
    let (mut plant, mut ctrl) = (ThreadTotals::default(), ThreadTotals::default());
    let mut merged: [LatencyHistogram; 3] = Default::default();
    let series = [
        Series::StateToTorque,
        Series::PlantWakeLatency,
        Series::Slack,
    ];
    let mut f = CellFigures {
        replay_identical: !runs.is_empty(),
        ..CellFigures::default()
    };
    for r in runs {
        f.loops_completed += u32::from(r.completed);
        f.replay_identical &= r.replay_identical;
        if let Some(p) = &r.plant {
            f.ticks += p.trial_ticks;
            f.misses.add(&p.misses_by_cause);
            plant.add(&p.hygiene);
        }
        if let Some(h) = &r.controller_hygiene {
            ctrl.add(h);
        }
        for (m, s) in merged.iter_mut().zip(series) {
            if let Some(h) = loop_stats::find(&r.histograms, s).and_then(|h| h.decode().ok()) {
                m.merge(&h);
            }
        }
    }
    let q = |h: &LatencyHistogram, x: f64| {
        if h.is_empty() {
            0
        } else {
            h.inner().value_at_quantile(x)
        }
    };
    f.s2t_p50_ns = q(&merged[0], 0.5);
    f.s2t_p99_ns = q(&merged[0], 0.99);
    f.s2t_p999_ns = q(&merged[0], 0.999);
    f.plant_wake_p99_ns = q(&merged[1], 0.99);
    f.slack_p001_ns = q(&merged[2], 0.001);
    f.loop_caused_misses = f.misses.beyond_the_plant();
    f.plant_cpu = plant.cpu();
    f.controller_cpu = ctrl.cpu();
    f.plant_syscalls_per_tick = plant.syscalls.map(|n| plant.per_tick(n));
    f.controller_syscalls_per_tick = ctrl.syscalls.map(|n| ctrl.per_tick(n));
    f.plant_switches_per_tick = plant.per_tick(plant.switches);
    f.controller_switches_per_tick = ctrl.per_tick(ctrl.switches);
    f
}

/// One verdict per row of cells (same sweep, wait and placement), in the
/// cells' order.
pub fn verdicts(cells: &[ScaleCell]) -> Vec<Verdict> {
    let mut rows: Vec<(Sweep, WaitStrategy, Placement)> = Vec::new();
    for c in cells {
        let key = (c.sweep, c.wait, c.placement);
        if !rows.contains(&key) {
            rows.push(key);
        }
    }
    rows.into_iter()
        .map(|(sweep, wait, placement)| {
            let mut row: Vec<&ScaleCell> = cells
                .iter()
                .filter(|c| (c.sweep, c.wait, c.placement) == (sweep, wait, placement))
                .collect();
            row.sort_by_key(|c| c.axis_value());
            verdict_of(sweep, wait, placement, &row)
        })
        .collect()
}

fn verdict_of(
    sweep: Sweep,
    wait: WaitStrategy,
    placement: Placement,
    row: &[&ScaleCell],
) -> Verdict {
    let first_failure = row.iter().find(|c| !c.passes()).map(|c| c.axis_value());
    let headroom = row
        .iter()
        .take_while(|c| c.passes())
        .last()
        .map(|c| c.axis_value());
    let plant_late_wakes = row.iter().map(|c| c.figures.misses.plant_woke_late).sum();
    let floor_wakes_past_deadline = row
        .iter()
        .filter_map(|c| c.floor.map(|f| f.wakes_past_deadline))
        .sum();
    let unit = |v: u64| match sweep {
        Sweep::Rate => format!("{} kHz", v as f64 / 1000.0),
        Sweep::Loops => format!("{v} loop{}", if v == 1 { "" } else { "s" }),
    };
    let head = match headroom {
        Some(v) => format!("{} with 0 controller- or transport-caused misses", unit(v)),
        None => "no value without a controller- or transport-caused miss".into(),
    };
    let fail = match first_failure.and_then(|v| row.iter().find(|c| c.axis_value() == v)) {
        Some(c) if c.figures.loops_completed < c.loops => {
            format!("; {} did not complete", unit(c.axis_value()))
        }
        Some(c) => format!(
            "; {} had {} such misses",
            unit(c.axis_value()),
            c.figures.loop_caused_misses
        ),
        None => String::new(),
    };
    Verdict {
        sweep,
        wait,
        placement,
        headroom,
        first_failure,
        plant_late_wakes,
        floor_wakes_past_deadline,
        text: format!(
            "{}, {}: {head}{fail} (plant late wakes, VM stalls: {plant_late_wakes}; floor wakes past the deadline: {floor_wakes_past_deadline})",
            wait.name(),
            placement.name()
        ),
    }
}

/// Runs the paper's law offline at each rate (the configuration's own rate
/// first, as the reference).
pub fn offline_at_rates(
    base: &Config,
    rates: &[u64],
    trials: u32,
) -> anyhow::Result<Vec<OfflineAtRate>> {
    let own = 1_000_000 / base.task.period_us;
    let mut all = vec![own];
    all.extend(rates.iter().copied().filter(|&r| r != own));
    let mut out: Vec<OfflineAtRate> = Vec::new();
    for rate in all {
        let mut cfg = base.resampled_to_rate(rate)?;
        cfg.controller.learning = LearningMode::Paper;
        cfg.task.trials = trials;
        cfg.validate()?;
        let result = ilc::run_lockstep(&cfg, |_| {})
            .with_context(|| format!("offline at {rate} Hz: the plant refused to integrate"))?;
        let (Some(first), Some(last)) = (result.metrics.first(), result.metrics.last()) else {
            anyhow::bail!("offline at {rate} Hz ran no trial");
        };
        let reference = out.first().map_or(last.max_abs_e, |r| r.last_max_abs_e);
        let cond = ilc::conditions::conditions_report(&cfg)
            .with_context(|| format!("the theorem's conditions at {rate} Hz"))?;
        out.push(OfflineAtRate {
            rate_hz: rate,
            trials,
            first_max_abs_e: first.max_abs_e,
            last_max_abs_e: last.max_abs_e,
            last_over_reference: std::array::from_fn(|j| last.max_abs_e[j] / reference[j]),
            converged: (0..3).all(|j| last.max_abs_e[j] < first.max_abs_e[j] / 5.0),
            condition1_holds: cond.condition1_model.holds,
            condition2_holds: cond.condition2_holds,
            paper_peak_gain: cond.frequency.paper_peak.gain,
            paper_peak_hz: cond.frequency.paper_peak.hz,
            paper_at_nyquist: cond.frequency.paper_at_nyquist,
        });
    }
    Ok(out)
}

/// One cell to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellPlan {
    /// The sweep.
    pub sweep: Sweep,
    /// Rate (Hz).
    pub rate_hz: u64,
    /// Wait strategy.
    pub wait: WaitStrategy,
    /// Placement.
    pub placement: Placement,
    /// Loops side by side.
    pub loops: u32,
}

impl CellPlan {
    /// The cell's folder name.
    pub fn dir_name(&self) -> String {
        format!(
            "{}-{}hz-{}-{}-{}loops",
            match self.sweep {
                Sweep::Rate => "rate",
                Sweep::Loops => "loops",
            },
            self.rate_hz,
            self.wait.name(),
            self.placement.name(),
            self.loops
        )
    }
}

/// The cells the arguments ask for: rate sweep, then loop sweep.
pub fn plan(args: &ScaleArgs) -> Vec<CellPlan> {
    let mut cells = Vec::new();
    for &wait in &args.waits {
        for &placement in &args.placements {
            for &rate_hz in &args.rates {
                cells.push(CellPlan {
                    sweep: Sweep::Rate,
                    rate_hz,
                    wait,
                    placement,
                    loops: 1,
                });
            }
        }
    }
    for &placement in &args.placements {
        for &loops in args.loops.iter().filter(|&&n| n > 0) {
            cells.push(CellPlan {
                sweep: Sweep::Loops,
                rate_hz: args.loops_rate,
                wait: args.loops_wait,
                placement,
                loops,
            });
        }
    }
    cells
}

/// The cores of loop `k`'s plant and controller: the plant on core
/// (plant-cpu + k) mod n; split puts the controller on the next core.
fn seat(base: &Config, placement: Placement, k: u32) -> (i32, i32) {
    let ncpu = loop_platform::cpus::available().max(1) as i32;
    let plant = (base.rt.plant_cpu.max(0) + k as i32) % ncpu;
    match placement {
        Placement::Split if ncpu >= 2 => (plant, (plant + 1) % ncpu),
        _ => (plant, plant),
    }
}

/// The configuration of loop `k` of a cell: its rate, wait, trials, its
/// own prefix and its cores. The plant polls for its answer only on a core
/// that runs no controller, of any loop: the rule of `plant.poll-us`, for
/// several loops (a spinning plant would hold another loop's controller off
/// its core).
pub fn loop_config(base: &Config, p: &CellPlan, k: u32, trials: u32) -> anyhow::Result<Config> {
    let mut cfg = base.resampled_to_rate(p.rate_hz)?;
    cfg.controller.wait = p.wait;
    cfg.task.trials = trials;
    let (plant_cpu, controller_cpu) = seat(base, p.placement, k);
    (cfg.rt.plant_cpu, cfg.rt.controller_cpu) = (plant_cpu, controller_cpu);
    if (0..p.loops).any(|j| seat(base, p.placement, j).1 == plant_cpu) {
        cfg.plant.poll_us = 0;
    }
    let suffix = format!("-s{}-{k}", std::process::id());
    let keep = 64usize
        .saturating_sub(suffix.len())
        .min(base.services.prefix.len());
    cfg.services.prefix = format!("{}{suffix}", &base.services.prefix[..keep]);
    cfg.validate()?;
    Ok(cfg)
}

/// Runs one cell: its floor, then its loops side by side, each with its own
/// prefix and folder.
pub fn run_cell(
    base: &Config,
    p: &CellPlan,
    trials: u32,
    floor_s: f64,
    dir: &Path,
) -> anyhow::Result<ScaleCell> {
    let cfgs = (0..p.loops)
        .map(|k| loop_config(base, p, k, trials))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let floor = if floor_s > 0.0 {
        let f = crate::lab::floors::measure_floor(&cfgs[0], floor_s)?;
        Some(floor_figures(&f, &cfgs[0])?)
    } else {
        None
    };
    let mut seats = Vec::new();
    let mut handles = Vec::new();
    for (k, cfg) in cfgs.iter().enumerate() {
        let name = format!("loop-{k}");
        let loop_dir = dir.join(&name);
        std::fs::create_dir_all(&loop_dir)
            .with_context(|| format!("creating {}", loop_dir.display()))?;
        seats.push(LoopSeat {
            prefix: cfg.services.prefix.clone(),
            plant_cpu: cfg.rt.plant_cpu,
            controller_cpu: cfg.rt.controller_cpu,
            dir: format!(
                "{}/{name}",
                dir.file_name().unwrap_or_default().to_string_lossy()
            ),
        });
        let cfg = cfg.clone();
        handles.push(std::thread::spawn(move || {
            loop_core::robot::on_arm(
                &cfg,
                CellLoop {
                    cfg: &cfg,
                    dir: &loop_dir,
                },
            )?
        }));
    }
    let mut runs = Vec::new();
    let mut problems = Vec::new();
    for (k, h) in handles.into_iter().enumerate() {
        match h.join() {
            Ok(Ok((outcome, more))) => {
                problems.extend(more.into_iter().map(|m| format!("loop {k}: {m}")));
                runs.push(outcome);
            }
            Ok(Err(e)) => problems.push(format!("loop {k}: {e:#}")),
            Err(_) => problems.push(format!("loop {k}: its thread panicked")),
        }
    }
    let cfg = &cfgs[0];
    Ok(ScaleCell {
        sweep: p.sweep,
        rate_hz: p.rate_hz,
        wait: p.wait,
        placement: p.placement,
        loops: p.loops,
        period_us: cfg.task.period_us,
        deadline_us: cfg.plant.deadline_us,
        hybrid_early_us: cfg.controller.hybrid_early_us,
        trials,
        seats,
        floor,
        figures: cell_figures(&runs),
        problems,
    })
}

/// One loop of a cell, on the configuration's robot at its joint count:
/// run, its report written beside it, its outcome and problems kept.
struct CellLoop<'a> {
    cfg: &'a Config,
    dir: &'a Path,
}

impl loop_core::robot::OnArm for CellLoop<'_> {
    type Output = anyhow::Result<(LoopOutcome, Vec<String>)>;

    fn run<const N: usize, A: arm::SimulatedArm<N>, M: arm::any_arm::LawModel<N>>(
        self,
        arm: A,
        model: M,
    ) -> Self::Output {
        let lr = run::run_loop_processes_of(
            self.cfg,
            self.dir,
            None,
            false,
            &Default::default(),
            (arm, model),
        )?;
        let mut problems = lr.problems;
        let json = serde_json::to_string_pretty(&lr.report)?;
        if let Err(e) =
            loop_platform::fsutil::write_atomic(&lr.dir.join("report.json"), json.as_bytes())
        {
            problems.push(format!("could not write report.json: {e}"));
        }
        Ok((LoopOutcome::of(&lr.report), problems))
    }
}

/// The one-line result of a cell, for progress.
pub fn cell_line(c: &ScaleCell) -> String {
    let f = &c.figures;
    let floor = c.floor.map_or(String::new(), |fl| {
        format!(
            " (floor {:.1} us, {} wakes past the deadline)",
            fl.cpu.total_ns() / 1000.0,
            fl.wakes_past_deadline
        )
    });
    format!(
        "cpu/tick plant {:.1} us, controller {:.1} us{floor}; s2t p50 {} p99 {} us; misses {} ({} beyond the plant)",
        f.plant_cpu.total_ns() / 1000.0,
        f.controller_cpu.total_ns() / 1000.0,
        loop_stats::us(f.s2t_p50_ns),
        loop_stats::us(f.s2t_p99_ns),
        f.misses.total(),
        f.loop_caused_misses
    )
}

/// Runs `bench scale`; returns the exit code (1 when a loop failed or a file is missing).
pub fn run(args: &ScaleArgs) -> anyhow::Result<u8> {
    if args.trials == 0 {
        anyhow::bail!("--trials must be at least 1 (each cell runs whole trials)");
    }
    if !args.robots.is_empty() {
        let dir = report::out_dir(args.out.as_deref(), "scale-robots")?;
        loop_platform::signals::install_stop_handlers()?;
        return crate::lab::scale_robots::run(&args.robots, args.trials, !args.no_plots, &dir);
    }
    let base = args.config.load(&[])?;
    let closed_form = base.robot.urdf.is_empty();
    let cells = plan(args);
    // Every cell's configuration is checked before the first one runs.
    for p in &cells {
        loop_config(&base, p, 0, args.trials).with_context(|| format!("cell {}", p.dir_name()))?;
    }
    let dir = report::out_dir(args.out.as_deref(), "scale")?;
    loop_platform::signals::install_stop_handlers()?;
    let t0 = std::time::Instant::now();
    if !closed_form && args.offline_trials > 0 {
        eprintln!(
            "offline: skipped: the check at each rate compares the theorem's conditions, which \
             are the closed-form PUMA-3's; `bench offline --robot NAME` runs this robot's learning"
        );
    }
    let offline = if closed_form && args.offline_trials > 0 {
        eprintln!(
            "offline: paper law, {} trials at each rate",
            args.offline_trials
        );
        offline_at_rates(&base, &args.rates, args.offline_trials)?
    } else {
        Vec::new()
    };
    let mut done = Vec::new();
    for (i, p) in cells.iter().enumerate() {
        if loop_platform::signals::stop_requested() {
            eprintln!("stopped: {} of {} cells ran", done.len(), cells.len());
            break;
        }
        eprintln!("[{}/{}] {}", i + 1, cells.len(), p.dir_name());
        let cell_dir = dir.join(p.dir_name());
        std::fs::create_dir_all(&cell_dir)?;
        let cell = run_cell(&base, p, args.trials, args.floor_seconds, &cell_dir)?;
        eprintln!("        {}", cell_line(&cell));
        for m in &cell.problems {
            eprintln!("warning: {}: {m}", p.dir_name());
        }
        done.push(cell);
    }
    let started = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
        .saturating_sub(t0.elapsed().as_secs());
    let rep = ScaleReport {
        command: "scale".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        build: bench_report::provenance::GIT_DESCRIBE.into(),
        provenance: Some(crate::product::doctor::provenance(
            Path::new("/"),
            &base,
            started,
        )),
        config: base.clone(),
        verdicts: verdicts(&done),
        cells: done,
        offline,
        wall_s: t0.elapsed().as_secs_f64(),
    };
    write_outputs(&dir, &rep, !args.no_plots)
}

/// Writes report.json, scale.md and the plots; prints the tables.
fn write_outputs(dir: &Path, rep: &ScaleReport, plots: bool) -> anyhow::Result<u8> {
    let md = markdown(rep);
    print!("{md}");
    loop_platform::fsutil::write_atomic(
        &dir.join("report.json"),
        serde_json::to_string_pretty(rep)?.as_bytes(),
    )
    .context("writing report.json")?;
    loop_platform::fsutil::write_atomic(&dir.join("scale.md"), md.as_bytes())
        .context("writing scale.md")?;
    if plots {
        for f in write_plots(dir, rep)? {
            println!("plot: {}", f.display());
        }
    }
    println!("report: {}", dir.display());
    let failed = rep
        .cells
        .iter()
        .any(|c| !c.problems.is_empty() || c.figures.loops_completed < c.loops);
    Ok(u8::from(failed))
}

#[cfg(test)]
mod tests {
    use super::*;
    use loop_core::cycle::MissCauses;

    fn cell(sweep: Sweep, value: u64, loop_caused: u64, plant_late: u64) -> ScaleCell {
        ScaleCell {
            sweep,
            rate_hz: if sweep == Sweep::Rate { value } else { 1000 },
            wait: WaitStrategy::Event,
            placement: Placement::Split,
            loops: if sweep == Sweep::Loops {
                value as u32
            } else {
                1
            },
            period_us: 1000,
            deadline_us: 1000,
            hybrid_early_us: 150,
            trials: 1,
            seats: Vec::new(),
            floor: None,
            figures: CellFigures {
                loops_completed: if sweep == Sweep::Loops {
                    value as u32
                } else {
                    1
                },
                loop_caused_misses: loop_caused,
                misses: MissCauses {
                    plant_woke_late: plant_late,
                    delivery_late: loop_caused,
                    ..MissCauses::default()
                },
                ..CellFigures::default()
            },
            problems: Vec::new(),
        }
    }

    #[test]
    fn the_headroom_is_the_last_value_before_the_first_failure() {
        // Given out of order; the plant's own late wakes do not fail a cell.
        let cells = [
            cell(Sweep::Rate, 8000, 0, 0),
            cell(Sweep::Rate, 1000, 0, 3),
            cell(Sweep::Rate, 4000, 2, 0),
            cell(Sweep::Rate, 2000, 0, 1),
        ];
        let v = verdicts(&cells);
        assert_eq!(v.len(), 1);
        assert_eq!(
            (v[0].headroom, v[0].first_failure),
            (Some(2000), Some(4000))
        );
        assert_eq!(v[0].plant_late_wakes, 4);
        assert_eq!(
            v[0].text,
            "event, split: 2 kHz with 0 controller- or transport-caused misses; 4 kHz had 2 such misses (plant late wakes, VM stalls: 4; floor wakes past the deadline: 0)"
        );
    }

    #[test]
    fn a_row_that_fails_at_once_has_no_headroom_and_loops_count_apart() {
        let mut incomplete = cell(Sweep::Loops, 4, 0, 0);
        incomplete.figures.loops_completed = 3;
        let cells = [
            cell(Sweep::Rate, 1000, 1, 0),
            cell(Sweep::Loops, 2, 0, 0),
            incomplete,
        ];
        let v = verdicts(&cells);
        assert_eq!(v.len(), 2);
        assert_eq!((v[0].headroom, v[0].first_failure), (None, Some(1000)));
        assert_eq!((v[1].headroom, v[1].first_failure), (Some(2), Some(4)));
        assert!(
            v[1].text.contains("2 loops with 0") && v[1].text.contains("4 loops did not complete"),
            "{}",
            v[1].text
        );
    }

    #[test]
    fn loops_get_their_own_prefix_and_spread_over_the_cores() {
        let base = Config::default();
        let p = CellPlan {
            sweep: Sweep::Loops,
            rate_hz: 4000,
            wait: WaitStrategy::Hybrid,
            placement: Placement::Split,
            loops: 2,
        };
        let (a, b) = (
            loop_config(&base, &p, 0, 3).unwrap(),
            loop_config(&base, &p, 1, 3).unwrap(),
        );
        assert_ne!(a.services.prefix, b.services.prefix);
        assert_eq!(
            (a.task.period_us, a.task.trials, a.ticks_per_trial()),
            (250, 3, 3000)
        );
        assert_eq!(a.controller.wait, WaitStrategy::Hybrid);
        if loop_platform::cpus::available() >= 2 {
            assert_ne!(a.rt.plant_cpu, a.rt.controller_cpu);
            assert_ne!(a.rt.plant_cpu, b.rt.plant_cpu);
            // Each plant's core runs the other loop's controller: no poll.
            assert_eq!((a.plant.poll_us, b.plant.poll_us), (0, 0));
            let one = CellPlan { loops: 1, ..p };
            assert_eq!(loop_config(&base, &one, 0, 3).unwrap().plant.poll_us, 25);
        }
        let mut long = base.clone();
        long.services.prefix = "p".repeat(64);
        assert!(loop_config(&long, &p, 3, 1).unwrap().services.prefix.len() <= 64);
    }
}
