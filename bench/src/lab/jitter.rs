//! `bench jitter`: latency testing of the real loop beside the platform's
//! floor measured in the same session, under a chosen load and placement;
//! and the matrix mode that sweeps strategy × placement × load.

use crate::lab::cyclictest;
use crate::lab::floors::{self, FLOOR_WAKE};
use crate::load::RunningLoad;
use crate::product::run;
use arm::any_arm::{ClosedFormPuma3, LawModel};
use arm::{Arm, SimulatedArm};
use bench_report::files as report;
use bench_report::jitter::{window_ratio, JitterReport, OverThresholds, Placement, Ratios};
use bench_report::load::LoadKind;
use loop_core::config::WaitStrategy;
use loop_core::robot::OnArm;
use loop_core::Config;
use loop_platform::cli::ConfigArgs;
use loop_stats::{us, Series, StoredHistogram, WindowTails};
use std::path::{Path, PathBuf};

/// Arguments of `bench jitter`.
#[derive(Debug, Clone, clap::Args)]
pub struct JitterArgs {
    #[command(flatten)]
    /// Configuration.
    pub config: ConfigArgs,
    /// How long the loop runs (s); trials wrap around.
    #[arg(long, default_value_t = 60.0, value_name = "S")]
    pub duration: f64,
    /// Control period (us; overrides task.period-us).
    #[arg(long, value_name = "US")]
    pub period: Option<u64>,
    /// Deadline after the tick (us; overrides plant.deadline-us).
    #[arg(long, value_name = "US")]
    pub deadline: Option<u64>,
    /// Controller wait strategy.
    #[arg(long, value_enum)]
    pub strategy: Option<WaitStrategy>,
    /// Plant and controller on one core or on two.
    #[arg(long, value_enum, default_value = "same-core")]
    pub placement: Placement,
    /// Background load during the floors and the loop.
    #[arg(long, value_enum, default_value = "none")]
    pub load: LoadKind,
    /// Cores the load runs on (default: every core).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub load_cpus: Vec<usize>,
    /// Length of each floor measurement, before and after the loop (s).
    #[arg(long, default_value_t = 10.0, value_name = "S")]
    pub floor_seconds: f64,
    /// Also run the real cyclictest (rt-tests) when installed, and report it beside our floor.
    #[arg(long)]
    pub cyclictest: bool,
    /// Sweep strategy × placement × load and print one table.
    #[arg(long)]
    pub matrix: bool,
    /// Matrix mode: loop time per cell (s).
    #[arg(long, default_value_t = 10.0, value_name = "S")]
    pub cell_seconds: f64,
    /// Leave out the observer (measures its cost).
    #[arg(long)]
    pub no_observer: bool,
    /// Output folder (default: out/jitter-<UTC time>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// One cell's measurement settings.
#[derive(Debug, Clone)]
pub struct JitterSettings {
    /// Loop time (s).
    pub duration_s: f64,
    /// Each floor's length (s).
    pub floor_s: f64,
    /// Strategy.
    pub strategy: WaitStrategy,
    /// Placement.
    pub placement: Placement,
    /// Load.
    pub load: LoadKind,
    /// Load cores.
    pub load_cpus: Vec<usize>,
    /// Run cyclictest too.
    pub cyclictest: bool,
    /// Observer on.
    pub observer: bool,
    /// Extra child arguments (fault injection).
    pub extras: run::ChildExtras,
    /// Show progress.
    pub progress: bool,
}

/// One line on the per-window tails: how many windows, the median and the
/// worst, for the plant and the floor.
fn window_tails_line<const N: usize>(r: &JitterReport<N>) -> String {
    let describe = |t: &WindowTails| match t.median_ns() {
        Some(m) => format!(
            "median {:.1} us, worst {} us over {} windows",
            m / 1000.0,
            us(t.tails_ns.iter().copied().max().unwrap_or(0)),
            t.tails_ns.len()
        ),
        None => "no complete window".into(),
    };
    let plant = r
        .run
        .plant
        .as_ref()
        .map(|p| describe(&p.wake_latency_tails))
        .unwrap_or_else(|| "no plant report".into());
    format!(
        "wake-latency p99 per window of {} samples: plant {}; floor {}\n",
        r.floor_tails.window_samples,
        plant,
        describe(&r.floor_tails)
    )
}

/// Applies strategy, placement and duration to a configuration.
pub fn cell_config(base: &Config, s: &JitterSettings) -> Config {
    let mut cfg = base.clone();
    cfg.controller.wait = s.strategy;
    let ncpu = loop_platform::cpus::available();
    let plant_cpu = cfg.rt.plant_cpu.max(0);
    cfg.rt.controller_cpu = match s.placement {
        Placement::SameCore => plant_cpu,
        Placement::Split if ncpu >= 2 => {
            if plant_cpu == 0 {
                1
            } else {
                0
            }
        }
        Placement::Split => plant_cpu,
    };
    cfg.task.trials = (s.duration_s / cfg.task.trial_seconds).ceil().max(1.0) as u32;
    cfg
}

/// Measures one cell of the closed-form PUMA-3 loop: floor, ping-pong,
/// (cyclictest), loop, floor again, all under the same load.
pub fn measure(base: &Config, s: &JitterSettings, dir: &Path) -> anyhow::Result<JitterReport> {
    measure_of(base, s, dir, (Arm::new(&base.model), ClosedFormPuma3))
}

/// [`measure`] for any robot of `N` joints: `robot` is its simulated arm
/// and the law's model, for the replay.
pub fn measure_of<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
    base: &Config,
    s: &JitterSettings,
    dir: &Path,
    robot: (A, M),
) -> anyhow::Result<JitterReport<N>> {
    let cfg = cell_config(base, s);
    cfg.validate()?;
    // The floors' peers and the loop's processes load the cell's file.
    let cfg_args = run::child_config(dir, &cfg)?;
    let load_cpus = if s.load_cpus.is_empty() {
        (0..loop_platform::cpus::available()).collect()
    } else {
        s.load_cpus.clone()
    };
    let load = RunningLoad::start(s.load, &load_cpus);
    let say = |m: &str| {
        if s.progress {
            eprintln!("{m}");
        }
    };
    say(&format!("floor (before): {:.0} s", s.floor_s));
    let before = floors::measure_floor(&cfg, s.floor_s)?;
    say(&format!("ping-pong: {:.0} s", s.floor_s));
    let pingpong = floors::measure_pingpong(&cfg, &cfg_args, s.floor_s)?;
    say(&format!("minimal ping-pong: {:.0} s", s.floor_s));
    let minimal = crate::lab::minimal::measure_minimal(
        &cfg,
        &cfg_args,
        s.floor_s,
        crate::lab::minimal::MinimalWait::TimedWait,
        false,
    )?
    .0;
    let (cyclictest, cyclictest_note) = if s.cyclictest {
        say(&format!("cyclictest: {:.0} s", s.floor_s));
        match cyclictest::run_cyclictest(&cfg, s.floor_s) {
            Ok(h) => (Some(h), None),
            Err(why) => (None, Some(why)),
        }
    } else {
        (None, None)
    };
    say(&format!(
        "loop: {:.0} s ({} trials), wait {}, {}, load {}",
        s.duration_s,
        cfg.task.trials,
        s.strategy.name(),
        s.placement.name(),
        s.load.name()
    ));
    // The jitter figures were measured with the CSV observer: kept, so that
    // figures stay comparable across versions.
    let record = [crate::product::recording::RecordFormat::Csv];
    let lr = run::run_loop_processes_of(
        &cfg,
        dir,
        s.observer.then_some(record.as_slice()),
        s.progress,
        &s.extras,
        robot,
    )?;
    say(&format!("floor (after): {:.0} s", s.floor_s));
    let after = floors::measure_floor(&cfg, s.floor_s)?;
    let load = load.stop();
    let (floor_before, floor_after) = (before.hist, after.hist);
    let mut floor_tails = before.tails;
    floor_tails.extend(&after.tails);
    let mut merged = floor_before.decode().map_err(anyhow::Error::msg)?;
    merged.merge(&floor_after.decode().map_err(anyhow::Error::msg)?);
    let floor = StoredHistogram::new(FLOOR_WAKE, &merged);
    let hists = bench_report::run::histograms(&lr.report);
    let wake = find(&hists, Series::PlantWakeLatency)
        .map(|h| h.summary)
        .unwrap_or_default();
    let s2t = find(&hists, Series::StateToTorque)
        .map(|h| h.summary)
        .unwrap_or_default();
    let ratios = Ratios {
        plant_wake_p50_over_floor: ratio(wake.p50_ns, floor.summary.p50_ns),
        plant_wake_p99_over_floor: ratio(wake.p99_ns, floor.summary.p99_ns),
        plant_wake_window_p99_over_floor: window_ratio(&lr.report, &floor_tails),
        state_to_torque_p50_over_pingpong: ratio(s2t.p50_ns, pingpong.summary.p50_ns),
        state_to_torque_p99_over_pingpong: ratio(s2t.p99_ns, pingpong.summary.p99_ns),
        state_to_torque_p999_over_pingpong: ratio(s2t.p999_ns, pingpong.summary.p999_ns),
        state_to_torque_p50_over_minimal: ratio(s2t.p50_ns, minimal.summary.p50_ns),
        state_to_torque_p99_over_minimal: ratio(s2t.p99_ns, minimal.summary.p99_ns),
        state_to_torque_p999_over_minimal: ratio(s2t.p999_ns, minimal.summary.p999_ns),
    };
    let deadline_ns = cfg.plant.deadline_us * 1000;
    let mut all = vec![floor.clone(), pingpong.clone(), minimal.clone()];
    all.extend(cyclictest.clone());
    all.extend(hists.iter().cloned());
    let thresholds = all
        .iter()
        .filter(|h| !h.is(Series::Slack))
        .map(|h| {
            let d = h.decode().unwrap_or_default();
            OverThresholds {
                name: h.name.clone(),
                over_100us: d.count_over(100_000),
                over_500us: d.count_over(500_000),
                over_deadline: d.count_over(deadline_ns),
            }
        })
        .collect();
    Ok(JitterReport {
        command: "jitter".into(),
        strategy: s.strategy,
        placement: s.placement,
        load,
        floor_before,
        floor_after,
        floor,
        floor_tails,
        pingpong,
        minimal_pingpong: Some(minimal),
        cyclictest,
        cyclictest_note,
        run: lr.report,
        ratios,
        thresholds,
        problems: lr.problems,
    })
}

/// The human summary of one cell.
pub fn summary_text<const N: usize>(r: &JitterReport<N>) -> String {
    let mut s = String::new();
    s.push_str(&format!(
        "wait {}, placement {}, load {} ({})\n",
        r.strategy.name(),
        r.placement.name(),
        r.load.kind.name(),
        r.load.detail
    ));
    let mut rows = vec![r.pingpong.clone()];
    rows.extend(r.minimal_pingpong.clone());
    rows.extend(r.cyclictest.clone());
    rows.extend(bench_report::run::histograms(&r.run));
    s.push_str(&report::histogram_table(&rows, Some(&r.floor)));
    if let Some(n) = &r.cyclictest_note {
        s.push_str(&format!("cyclictest: {n}\n"));
    }
    s.push_str(&window_tails_line(r));
    s.push_str(&format!(
        "ratios: plant wake p50 {:.2}x, p99 {:.2}x and median-window p99 {:.2}x the floor; state-to-torque p50 {:.2}x and p99 {:.2}x the iceoryx2 ping-pong\n",
        r.ratios.plant_wake_p50_over_floor,
        r.ratios.plant_wake_p99_over_floor,
        r.ratios.plant_wake_window_p99_over_floor,
        r.ratios.state_to_torque_p50_over_pingpong,
        r.ratios.state_to_torque_p99_over_pingpong
    ));
    if r.minimal_pingpong.is_some() {
        s.push_str(&format!(
            "state-to-torque p50 {:.2}x, p99 {:.2}x, p99.9 {:.2}x the minimal iceoryx2 ping-pong (p99.9 {:.2}x the project's)\n",
            r.ratios.state_to_torque_p50_over_minimal,
            r.ratios.state_to_torque_p99_over_minimal,
            r.ratios.state_to_torque_p999_over_minimal,
            r.ratios.state_to_torque_p999_over_pingpong,
        ));
    }
    s.push_str(&format!(
        "{:<26} {:>8} {:>8} {:>10}\n",
        "over thresholds", ">100us", ">500us", ">deadline"
    ));
    for t in &r.thresholds {
        s.push_str(&format!(
            "{:<26} {:>8} {:>8} {:>10}\n",
            t.name, t.over_100us, t.over_500us, t.over_deadline
        ));
    }
    s.push_str(&bench_report::run::counts_summary(&r.run));
    s
}

/// Writes a cell's files: report.json, histogram.txt (cyclictest format),
/// the floors' `.hgrm` files, latency.png. Returns every file of the cell that could not be written
/// (the loop run's too).
pub fn write_cell<const N: usize>(dir: &Path, r: &JitterReport<N>) -> Vec<String> {
    let mut problems = r.problems.clone();
    let mut put = |name: &str, bytes: &[u8]| {
        if let Err(e) = loop_platform::fsutil::write_atomic(&dir.join(name), bytes) {
            problems.push(format!("could not write {name}: {e}"));
        }
    };
    let json =
        serde_json::to_string_pretty(r).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"));
    put("report.json", json.as_bytes());
    let mut cols = vec![r.floor.clone(), r.pingpong.clone()];
    cols.extend(r.minimal_pingpong.clone());
    cols.extend(
        bench_report::run::histograms(&r.run)
            .into_iter()
            .filter(|h| !h.is(Series::Slack)),
    );
    put(
        "histogram.txt",
        cyclictest::to_cyclictest_text(&cols, 2000).as_bytes(),
    );
    // The floors' percentile distributions beside the loop's (`floor.hgrm`, ...).
    let floors: Vec<_> = [&r.floor, &r.pingpong]
        .into_iter()
        .chain(r.minimal_pingpong.as_ref())
        .chain(r.cyclictest.as_ref())
        .cloned()
        .collect();
    run::write_hgrms(dir, &floors, &mut problems);
    let loop_hists = bench_report::run::latency_histograms(&r.run);
    if let Err(e) = bench_report::plots::write_latency_histograms(
        &dir.join("latency.png"),
        &loop_hists,
        Some(&r.floor),
    ) {
        problems.push(e.to_string());
    }
    problems
}

/// Runs `bench jitter` (or the matrix); returns the exit code.
pub fn run(args: &JitterArgs) -> anyhow::Result<u8> {
    let mut cfg = args.config.load(&[])?;
    if let Some(p) = args.period {
        cfg.task.period_us = p;
        cfg.plant.deadline_us = p;
    }
    if let Some(d) = args.deadline {
        cfg.plant.deadline_us = d;
    }
    cfg.validate()?;
    let dir = report::out_dir(args.out.as_deref(), "jitter")?;
    loop_platform::signals::install_stop_handlers()?;
    let strategy = args.strategy.unwrap_or(cfg.controller.wait);
    if !args.matrix {
        let s = JitterSettings {
            duration_s: args.duration,
            floor_s: args.floor_seconds,
            strategy,
            placement: args.placement,
            load: args.load,
            load_cpus: args.load_cpus.clone(),
            cyclictest: args.cyclictest,
            observer: !args.no_observer,
            extras: Default::default(),
            progress: true,
        };
        let c = measure_cell(&cfg, &s, &dir)?;
        print!("{}", c.summary);
        for p in &c.problems {
            eprintln!("warning: {p}");
        }
        println!("report: {}", dir.display());
        return Ok(if c.completed && c.problems.is_empty() {
            0
        } else {
            1
        });
    }
    // Matrix.
    let loads: Vec<LoadKind> = LoadKind::ALL
        .into_iter()
        .filter(|l| match l {
            LoadKind::StressNg => crate::load::which("stress-ng").is_some(),
            LoadKind::Hackbench => crate::load::which("hackbench").is_some(),
            _ => true,
        })
        .collect();
    let placements = if loop_platform::cpus::available() >= 2 {
        vec![Placement::SameCore, Placement::Split]
    } else {
        vec![Placement::SameCore]
    };
    let mut cells: Vec<(WaitStrategy, Placement, LoadKind)> = Vec::new();
    for w in WaitStrategy::ALL {
        for &p in &placements {
            for &l in &loads {
                cells.push((w, p, l));
            }
        }
    }
    let per_cell = args.cell_seconds + 3.0 * args.floor_seconds.min(3.0) + 1.0;
    eprintln!(
        "matrix: {} cells, about {:.0} s each, {:.1} min in all",
        cells.len(),
        per_cell,
        cells.len() as f64 * per_cell / 60.0
    );
    let mut rows = Vec::new();
    let mut incomplete = 0usize;
    for (i, (w, p, l)) in cells.iter().enumerate() {
        if loop_platform::signals::stop_requested() {
            break;
        }
        eprintln!(
            "[{}/{}] wait {} {} load {}",
            i + 1,
            cells.len(),
            w.name(),
            p.name(),
            l.name()
        );
        let cell_dir = dir.join(format!("{}-{}-{}", w.name(), p.name(), l.name()));
        std::fs::create_dir_all(&cell_dir)?;
        let s = JitterSettings {
            duration_s: args.cell_seconds,
            floor_s: args.floor_seconds.min(3.0),
            strategy: *w,
            placement: *p,
            load: *l,
            load_cpus: args.load_cpus.clone(),
            cyclictest: false,
            observer: !args.no_observer,
            extras: Default::default(),
            progress: false,
        };
        let c = measure_cell(&cfg, &s, &cell_dir)?;
        for p in &c.problems {
            eprintln!("warning: {}: {p}", cell_dir.display());
            incomplete += 1;
        }
        rows.push(c.matrix_row);
    }
    let table = matrix_table(&rows);
    print!("{table}");
    loop_platform::fsutil::write_atomic(&dir.join("matrix.txt"), table.as_bytes())?;
    println!("report: {}", dir.display());
    if incomplete > 0 {
        eprintln!("error: {incomplete} file(s) of the cells could not be written (above)");
        return Ok(1);
    }
    Ok(0)
}

/// What one cell of `bench jitter` leaves, of any joint count.
pub struct CellOutcome {
    /// Its human summary.
    pub summary: String,
    /// Its files that could not be written.
    pub problems: Vec<String>,
    /// Plant and controller both exited 0.
    pub completed: bool,
    /// Its row of the matrix table ([`matrix_row`]).
    pub matrix_row: String,
}

/// Measures one cell on the configuration's robot at its joint count, and
/// writes its files.
pub fn measure_cell(base: &Config, s: &JitterSettings, dir: &Path) -> anyhow::Result<CellOutcome> {
    loop_core::robot::on_arm(base, Cell { base, s, dir })?
}

/// One cell, as [`measure_cell`] runs it.
struct Cell<'a> {
    base: &'a Config,
    s: &'a JitterSettings,
    dir: &'a Path,
}

impl OnArm for Cell<'_> {
    type Output = anyhow::Result<CellOutcome>;

    fn run<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
        self,
        arm: A,
        model: M,
    ) -> Self::Output {
        let r = measure_of(self.base, self.s, self.dir, (arm, model))?;
        Ok(CellOutcome {
            summary: summary_text(&r),
            problems: write_cell(self.dir, &r),
            completed: r.run.exit_codes.plant == Some(0) && r.run.exit_codes.controller == Some(0),
            matrix_row: matrix_row(&r),
        })
    }
}

/// The matrix: one row per cell ([`matrix_row`]), the figures that choose
/// a layout.
pub fn matrix_table(rows: &[String]) -> String {
    let mut s = format!(
        "{:<7} {:<10} {:<10} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9} {:>7} {:>8}\n",
        "wait",
        "placement",
        "load",
        "floor p99",
        "wake p99",
        "wake/flr",
        "s2t p50",
        "s2t p99",
        "s2t max",
        "misses",
        "compute"
    );
    for r in rows {
        s.push_str(r);
    }
    s.push_str(
        "(us; s2t = state-to-torque latency; compute = misses caused by controller compute time)\n",
    );
    s
}

/// One cell's row of [`matrix_table`].
pub fn matrix_row<const N: usize>(r: &JitterReport<N>) -> String {
    {
        let h = bench_report::run::histograms(&r.run);
        let wake = find(&h, Series::PlantWakeLatency)
            .map(|h| h.summary)
            .unwrap_or_default();
        let s2t = find(&h, Series::StateToTorque)
            .map(|h| h.summary)
            .unwrap_or_default();
        format!(
            "{:<7} {:<10} {:<10} {:>9} {:>9} {:>8.2} {:>9} {:>9} {:>9} {:>7} {:>8}\n",
            r.strategy.name(),
            r.placement.name(),
            if r.load.ran {
                r.load.kind.name().to_string()
            } else {
                format!("{}(absent)", r.load.kind.name())
            },
            us(r.floor.summary.p99_ns),
            us(wake.p99_ns),
            r.ratios.plant_wake_p99_over_floor,
            us(s2t.p50_ns),
            us(s2t.p99_ns),
            us(s2t.max_ns),
            r.misses(),
            r.compute_misses()
        )
    }
}

fn find(hists: &[StoredHistogram], series: Series) -> Option<&StoredHistogram> {
    loop_stats::find(hists, series)
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 {
        f64::NAN
    } else {
        a as f64 / b as f64
    }
}
