//! `bench study`: the Q-filter cutoff sweep behind the robust law's
//! defaults (docs/learning.md). Each case is a long offline lockstep run;
//! cases run in parallel, one per core.

use anyhow::Context;
use bench_report::files as report;
use bench_report::plots::{draw_grid, Panel, Series, PALETTE};
use ilc::TrialMetrics;
use loop_core::Config;
use loop_platform::cli::ConfigArgs;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Arguments of `bench study`.
#[derive(Debug, Clone, clap::Args)]
pub struct StudyArgs {
    #[command(flatten)]
    /// Base configuration (the cases override the learning keys).
    pub config: ConfigArgs,
    /// Trials per case.
    #[arg(long, default_value_t = 5000)]
    pub trials: u32,
    /// Q-filter cutoffs to try (Hz), comma-separated; the paper's law is always case 1.
    #[arg(long, value_delimiter = ',', default_value = "20,50,100,150,200,300")]
    pub cutoffs: Vec<f64>,
    /// Q-filter order for every robust case.
    #[arg(long, default_value_t = 2)]
    pub order: u32,
    /// Keep the supervisor on (off by default: the study judges the filter alone).
    #[arg(long)]
    pub with_supervisor: bool,
    /// Cases run at once.
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Output folder (default: out/study-<UTC time>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// One case's outcome.
#[derive(Debug, Clone)]
pub struct CaseResult {
    /// `paper`, or `robust <cutoff> Hz`.
    pub name: String,
    /// Every trial's metrics.
    pub metrics: Vec<TrialMetrics>,
    /// Ticks whose torque saturated.
    pub saturated: u64,
    /// Largest |tau| per joint.
    pub max_abs_tau: [f64; 3],
    /// Wall time (s).
    pub wall_s: f64,
}

/// The figures of one case's row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaseSummary {
    /// The trial with the lowest max |e| (largest over joints).
    pub best_trial: u32,
    /// Its max |e| per joint.
    pub best: [f64; 3],
    /// Trial 40's max |e| per joint (or the last trial's when fewer ran).
    pub trial_40: [f64; 3],
    /// The largest max |e| per joint over the trials after the best one.
    pub worst_after_best: [f64; 3],
    /// Worst after best over best, largest over joints (≤ 2: bounded).
    pub growth: f64,
    /// Learning supervisor restores.
    pub restores: usize,
}

fn score(e: &[f64; 3]) -> f64 {
    e.iter().fold(0.0f64, |a, &b| a.max(b))
}

/// Summarises one case's metrics.
pub fn summarize(metrics: &[TrialMetrics]) -> CaseSummary {
    let best = metrics
        .iter()
        .min_by(|a, b| score(&a.max_abs_e).total_cmp(&score(&b.max_abs_e)))
        .expect("at least one trial");
    let t40 = metrics.get(39).or(metrics.last()).expect("a trial");
    let mut worst = best.max_abs_e;
    for m in metrics.iter().filter(|m| m.trial > best.trial) {
        for j in 0..3 {
            worst[j] = worst[j].max(m.max_abs_e[j]);
        }
    }
    let growth = (0..3)
        .map(|j| worst[j] / best.max_abs_e[j])
        .fold(0.0f64, f64::max);
    let restores = metrics
        .iter()
        .filter(|m| matches!(m.learning, Some(ilc::TrialVerdict::RestoredBest { .. })))
        .count();
    CaseSummary {
        best_trial: best.trial,
        best: best.max_abs_e,
        trial_40: t40.max_abs_e,
        worst_after_best: worst,
        growth,
        restores,
    }
}

fn case_config(args: &StudyArgs, cutoff: Option<f64>) -> anyhow::Result<Config> {
    let mut o = vec![format!("task.trials={}", args.trials)];
    if let Some(fc) = cutoff {
        o.push("controller.learning=robust".into());
        o.push(format!("controller.q-filter-cutoff-hz={fc:?}"));
        o.push(format!("controller.q-filter-order={}", args.order));
        if !args.with_supervisor {
            o.push("controller.supervisor-factor=1e12".into());
        }
    }
    Ok(crate::cli::load_puma3(&args.config, &o)?)
}

fn run_case(name: &str, cfg: &Config) -> anyhow::Result<CaseResult> {
    let total = cfg.task.trials;
    let step = (total / 10).max(1);
    let r = ilc::run_lockstep(cfg, |m| {
        if m.trial % step == 0 {
            eprintln!(
                "study: {name}: trial {}/{total}, max|e| {:.2e} {:.2e} {:.2e}",
                m.trial, m.max_abs_e[0], m.max_abs_e[1], m.max_abs_e[2]
            );
        }
    })
    .with_context(|| format!("case {name}: the plant refused to integrate"))?;
    Ok(CaseResult {
        name: name.into(),
        metrics: r.metrics,
        saturated: r.saturated,
        max_abs_tau: r.max_abs_tau,
        wall_s: r.wall.as_secs_f64(),
    })
}

/// The study's table, in Markdown.
pub fn markdown_table(results: &[CaseResult]) -> String {
    let e3 = |e: &[f64; 3]| format!("{:.2e} / {:.2e} / {:.2e}", e[0], e[1], e[2]);
    let mut t = String::from(
        "| case | best trial | best max abs e (rad) | trial 40 | worst after the best | growth | saturated ticks |\n| --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for r in results {
        let s = summarize(&r.metrics);
        let _ = writeln!(
            t,
            "| {} | {} | {} | {} | {} | {:.2} | {} |",
            r.name,
            s.best_trial,
            e3(&s.best),
            e3(&s.trial_40),
            e3(&s.worst_after_best),
            s.growth,
            r.saturated
        );
    }
    t
}

/// Runs `bench study`.
pub fn run(args: &StudyArgs) -> anyhow::Result<()> {
    let out = report::out_dir(args.out.as_deref(), "study")?;
    let mut cases: Vec<(String, Config)> = vec![("paper".into(), case_config(args, None)?)];
    for &fc in &args.cutoffs {
        cases.push((format!("robust {fc} Hz"), case_config(args, Some(fc))?));
    }
    eprintln!(
        "study: {} cases x {} trials, {} at a time",
        cases.len(),
        args.trials,
        args.jobs.max(1)
    );
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<anyhow::Result<CaseResult>>>> =
        Mutex::new((0..cases.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..args.jobs.max(1) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some((name, cfg)) = cases.get(i) else {
                    break;
                };
                let r = run_case(name, cfg);
                results.lock().expect("results lock")[i] = Some(r);
            });
        }
    });
    let results: Vec<CaseResult> = results
        .into_inner()
        .expect("results lock")
        .into_iter()
        .map(|r| r.expect("every case ran"))
        .collect::<anyhow::Result<_>>()?;
    let table = markdown_table(&results);
    println!("{table}");
    let mut csv = String::from("case,trial,max_abs_e1,max_abs_e2,max_abs_e3\n");
    for r in &results {
        for m in &r.metrics {
            let e = m.max_abs_e;
            let _ = writeln!(
                csv,
                "{},{},{:e},{:e},{:e}",
                r.name, m.trial, e[0], e[1], e[2]
            );
        }
    }
    loop_platform::fsutil::write_atomic(&out.join("study.csv"), csv.as_bytes())?;
    loop_platform::fsutil::write_atomic(&out.join("study.md"), table.as_bytes())?;
    let png = out.join("study.png");
    write_study_plot(&png, &results)?;
    for r in &results {
        eprintln!("study: {} took {:.1} s", r.name, r.wall_s);
    }
    println!(
        "wrote {}, {}, {}",
        out.join("study.md").display(),
        out.join("study.csv").display(),
        png.display()
    );
    Ok(())
}

/// max |e| of each joint per trial, one line per case (log scale).
fn write_study_plot(path: &std::path::Path, results: &[CaseResult]) -> anyhow::Result<()> {
    let points: Vec<Vec<Vec<(f64, f64)>>> = (0..3)
        .map(|j| {
            results
                .iter()
                .map(|r| {
                    r.metrics
                        .iter()
                        .map(|m| (m.trial as f64, m.max_abs_e[j]))
                        .collect()
                })
                .collect()
        })
        .collect();
    let titles = ["joint 1", "joint 2", "joint 3"];
    let panels: Vec<Panel> = (0..3)
        .map(|j| Panel {
            title: titles[j],
            x_label: "trial",
            y_label: "max |e| (rad)",
            log_y: true,
            log_x: false,
            series: results
                .iter()
                .enumerate()
                .map(|(i, r)| Series {
                    label: &r.name,
                    color: PALETTE[i % PALETTE.len()],
                    points: &points[j][i],
                    dashed: i >= PALETTE.len(),
                })
                .collect(),
        })
        .collect();
    draw_grid(path, (1200, 1500), 3, 1, &panels)?;
    Ok(())
}
