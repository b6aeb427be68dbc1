//! `bench trend DIR...`: the main figures of a set of reports in time
//! order, per run or per commit (`git describe` of the build that measured
//! each), as a table and a PNG.
//!
//! Each DIR is a run folder of `bench run`, `bench jitter` or `bench ci`
//! (its `report.json`, and `icount.json` when the gate counted
//! instructions), or a `report.json` itself.

use bench_report::icount::StepInstructions;
use bench_report::jitter::JitterReport;
use bench_report::plots::{self, Panel, Series, PALETTE};
use bench_report::run::RunReport;
use std::path::{Path, PathBuf};

/// The latency histograms a trend shows.
pub const HISTOGRAMS: [loop_stats::Series; 3] = [
    loop_stats::Series::PlantWakeLatency,
    loop_stats::Series::StateToTorque,
    loop_stats::Series::ControllerCompute,
];

/// Arguments of `bench trend`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrendArgs {
    /// Run folders (or report.json files), in any order.
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
    /// One point per run, or per commit (the median of its runs).
    #[arg(long, value_enum, default_value_t = Per::Run)]
    pub per: Per,
    /// Where to draw the PNG.
    #[arg(long, default_value = "trend.png", value_name = "FILE")]
    pub png: PathBuf,
}

/// What one point of the trend is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Per {
    /// Every report on its own.
    Run,
    /// Reports of the same build merged (medians).
    Commit,
}

/// The figures of one report (or of one commit's reports).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrendPoint {
    /// `git describe` of the build ("unknown" for reports that predate it).
    pub build: String,
    /// When it started (Unix ms).
    pub started_unix_ms: u64,
    /// Reports merged into this point.
    pub runs: usize,
    /// p50 and p99 (us) of each of [`HISTOGRAMS`] (NaN: not in the report).
    pub latency_us: Vec<(f64, f64)>,
    /// Plant and controller system calls per cycle.
    pub syscalls_per_cycle: (f64, f64),
    /// Plant and controller voluntary switches per cycle.
    pub voluntary_per_cycle: (f64, f64),
    /// Page faults after warm-up, plant + controller.
    pub page_faults: f64,
    /// Controller and plant instructions per step (NaN without icount.json).
    pub instructions_per_step: (f64, f64),
}

/// Reads one run folder or report.json into a point.
pub fn read_point(path: &Path) -> anyhow::Result<TrendPoint> {
    let (file, dir) = if path.is_dir() {
        (path.join("report.json"), path.to_path_buf())
    } else {
        (
            path.to_path_buf(),
            path.parent().unwrap_or(Path::new(".")).to_path_buf(),
        )
    };
    let bytes = std::fs::read(&file)
        .map_err(|e| bench_report::input::BadInput::new(&file, format!("cannot read it: {e}")))?;
    let run: RunReport = match serde_json::from_slice::<JitterReport>(&bytes) {
        Ok(j) => j.run,
        Err(_) => bench_report::input::parse_json(&file, &bytes, "a run or a jitter report")?,
    };
    let icount: Vec<StepInstructions> = std::fs::read(dir.join("icount.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    Ok(point_of(&run, &icount))
}

fn point_of(run: &RunReport, icount: &[StepInstructions]) -> TrendPoint {
    let hists = bench_report::run::histograms(run);
    let latency_us = HISTOGRAMS
        .iter()
        .map(|&series| {
            loop_stats::find(&hists, series).map_or((f64::NAN, f64::NAN), |h| {
                (
                    h.summary.p50_ns as f64 / 1000.0,
                    h.summary.p99_ns as f64 / 1000.0,
                )
            })
        })
        .collect();
    let nan = f64::NAN;
    let ph = run.plant.as_ref().map(|p| &p.hygiene);
    let ch = run.controller.as_ref().map(|c| &c.hygiene);
    let rate =
        |h: Option<&loop_platform::thread_counters::ThreadCounterReport>,
         f: fn(&loop_platform::thread_counters::ThreadCounterReport) -> Option<u64>| {
            h.filter(|h| h.cycles > 0)
                .and_then(|h| Some(h.per_cycle(f(h)?)))
                .unwrap_or(nan)
        };
    let step = |k| {
        icount
            .iter()
            .find(|c| c.kind == k)
            .map_or(nan, |c| c.per_step)
    };
    TrendPoint {
        build: if run.build.is_empty() {
            "unknown".into()
        } else {
            run.build.clone()
        },
        started_unix_ms: run.started_unix_ms,
        runs: 1,
        latency_us,
        syscalls_per_cycle: (
            rate(ph, |h| h.counts.syscalls),
            rate(ch, |h| h.counts.syscalls),
        ),
        voluntary_per_cycle: (
            rate(ph, |h| Some(h.counts.voluntary_switches)),
            rate(ch, |h| Some(h.counts.voluntary_switches)),
        ),
        page_faults: [ph, ch]
            .iter()
            .map(|h| {
                h.map_or(nan, |h| {
                    (h.counts.minor_faults + h.counts.major_faults) as f64
                })
            })
            .sum(),
        instructions_per_step: (
            step(bench_report::icount::StepKind::Controller),
            step(bench_report::icount::StepKind::Plant),
        ),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| !x.is_nan());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// Merges the points of each build into one (medians), keeping the order
/// of each build's first run.
pub fn per_commit(points: &[TrendPoint]) -> Vec<TrendPoint> {
    let mut builds: Vec<&str> = Vec::new();
    for p in points {
        if !builds.contains(&p.build.as_str()) {
            builds.push(&p.build);
        }
    }
    builds
        .iter()
        .map(|b| {
            let group: Vec<&TrendPoint> = points.iter().filter(|p| p.build == *b).collect();
            let m = |f: &dyn Fn(&TrendPoint) -> f64| median(group.iter().map(|p| f(p)).collect());
            TrendPoint {
                build: b.to_string(),
                started_unix_ms: group[0].started_unix_ms,
                runs: group.len(),
                latency_us: (0..HISTOGRAMS.len())
                    .map(|i| (m(&|p| p.latency_us[i].0), m(&|p| p.latency_us[i].1)))
                    .collect(),
                syscalls_per_cycle: (
                    m(&|p| p.syscalls_per_cycle.0),
                    m(&|p| p.syscalls_per_cycle.1),
                ),
                voluntary_per_cycle: (
                    m(&|p| p.voluntary_per_cycle.0),
                    m(&|p| p.voluntary_per_cycle.1),
                ),
                page_faults: m(&|p| p.page_faults),
                instructions_per_step: (
                    m(&|p| p.instructions_per_step.0),
                    m(&|p| p.instructions_per_step.1),
                ),
            }
        })
        .collect()
}

/// Reads, orders and merges the reports.
pub fn trend(dirs: &[PathBuf], per: Per) -> anyhow::Result<Vec<TrendPoint>> {
    let mut points = dirs
        .iter()
        .map(|d| read_point(d))
        .collect::<anyhow::Result<Vec<_>>>()?;
    points.sort_by_key(|p| p.started_unix_ms);
    Ok(match per {
        Per::Run => points,
        Per::Commit => per_commit(&points),
    })
}

/// The table `bench trend` prints.
pub fn table(points: &[TrendPoint]) -> String {
    let f = |v: f64| {
        if v.is_nan() {
            "-".to_string()
        } else {
            format!("{v:.2}")
        }
    };
    let mut t = format!("{:<4} {:<24} {:>4}", "#", "build", "runs");
    for h in HISTOGRAMS {
        t.push_str(&format!(" {:>22}", format!("{h} p50/p99 us")));
    }
    t.push_str(&format!(
        " {:>15} {:>15} {:>6} {:>15}\n",
        "syscalls/cycle", "voluntary/cycle", "faults", "instr/step"
    ));
    for (i, p) in points.iter().enumerate() {
        t.push_str(&format!("{:<4} {:<24} {:>4}", i + 1, p.build, p.runs));
        for &(a, b) in &p.latency_us {
            t.push_str(&format!(" {:>22}", format!("{} / {}", f(a), f(b))));
        }
        let pair = |(a, b): (f64, f64)| format!("{} / {}", f(a), f(b));
        let g = |v: f64| {
            if v.is_nan() {
                "-".to_string()
            } else {
                format!("{v:.0}")
            }
        };
        t.push_str(&format!(
            " {:>15} {:>15} {:>6} {:>15}\n",
            pair(p.syscalls_per_cycle),
            pair(p.voluntary_per_cycle),
            f(p.page_faults),
            format!(
                "{} / {}",
                g(p.instructions_per_step.0),
                g(p.instructions_per_step.1)
            )
        ));
    }
    t
}

/// Draws latency p50/p99 and the counters against the point's index.
pub fn write_png(path: &Path, points: &[TrendPoint]) -> Result<(), plots::PlotError> {
    let xs = |f: &dyn Fn(&TrendPoint) -> f64| -> Vec<(f64, f64)> {
        points
            .iter()
            .enumerate()
            .map(|(i, p)| ((i + 1) as f64, f(p)))
            .filter(|(_, y)| y.is_finite())
            .collect()
    };
    let lat: Vec<(String, plots::Points, bool)> = HISTOGRAMS
        .iter()
        .enumerate()
        .flat_map(|(i, h)| {
            [
                (format!("{h} p50"), xs(&|p| p.latency_us[i].0), false),
                (format!("{h} p99"), xs(&|p| p.latency_us[i].1), true),
            ]
        })
        .collect();
    let counters = [
        ("plant syscalls/cycle", xs(&|p| p.syscalls_per_cycle.0)),
        ("controller syscalls/cycle", xs(&|p| p.syscalls_per_cycle.1)),
        ("plant voluntary/cycle", xs(&|p| p.voluntary_per_cycle.0)),
        (
            "controller voluntary/cycle",
            xs(&|p| p.voluntary_per_cycle.1),
        ),
        ("page faults", xs(&|p| p.page_faults)),
    ];
    let instr = [
        (
            "controller instr/step / 1000",
            xs(&|p| p.instructions_per_step.0 / 1000.0),
        ),
        (
            "plant instr/step / 1000",
            xs(&|p| p.instructions_per_step.1 / 1000.0),
        ),
    ];
    let x_label = "report, in time order (table: bench trend)";
    let panels = [
        Panel {
            title: "latency p50 (solid) and p99 (dashed)",
            x_label,
            y_label: "us",
            log_y: true,
            log_x: false,
            series: lat
                .iter()
                .enumerate()
                .map(|(i, (l, pts, dashed))| Series {
                    label: l,
                    color: PALETTE[(i / 2) % PALETTE.len()],
                    points: pts,
                    dashed: *dashed,
                })
                .collect(),
        },
        Panel {
            title: "real-time hygiene (per cycle after warm-up)",
            x_label,
            y_label: "count",
            log_y: false,
            log_x: false,
            series: series_of(&counters),
        },
        Panel {
            title: "instructions per step (valgrind)",
            x_label,
            y_label: "thousand instructions",
            log_y: false,
            log_x: false,
            series: series_of(&instr),
        },
    ];
    plots::draw_grid(path, (1000, 1100), 3, 1, &panels)
}

fn series_of<'a>(v: &'a [(&'a str, Vec<(f64, f64)>)]) -> Vec<Series<'a>> {
    v.iter()
        .enumerate()
        .map(|(i, (l, pts))| Series {
            label: l,
            color: PALETTE[i % PALETTE.len()],
            points: pts,
            dashed: false,
        })
        .collect()
}

/// Runs `bench trend`.
pub fn run(args: &TrendArgs) -> anyhow::Result<u8> {
    let points = trend(&args.dirs, args.per)?;
    print!("{}", table(&points));
    write_png(&args.png, &points)?;
    println!("plot: {}", args.png.display());
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(build: &str, t: u64, p50: f64) -> TrendPoint {
        TrendPoint {
            build: build.into(),
            started_unix_ms: t,
            runs: 1,
            latency_us: vec![(p50, p50 * 2.0); HISTOGRAMS.len()],
            syscalls_per_cycle: (5.0, 3.0),
            voluntary_per_cycle: (2.0, 1.0),
            page_faults: 0.0,
            instructions_per_step: (f64::NAN, 1.0),
        }
    }

    #[test]
    fn per_commit_takes_medians_in_first_run_order() {
        let pts = [
            p("b", 1, 10.0),
            p("a", 2, 1.0),
            p("b", 3, 30.0),
            p("b", 4, 20.0),
        ];
        let m = per_commit(&pts);
        assert_eq!(m.len(), 2);
        assert_eq!((m[0].build.as_str(), m[0].runs), ("b", 3));
        assert_eq!(m[0].latency_us[0], (20.0, 40.0));
        assert!(m[0].instructions_per_step.0.is_nan());
        assert_eq!(m[1].build, "a");
    }
}
