//! `bench offline`: the paper's experiment in lockstep, in one process.

use crate::cli::{ConfigArgs, TaskArgs};
use anyhow::Context;
use bench_report::files::{self as report, OfflineReport, OfflineTimings};
use bench_report::plots::write_experiment_figures;
use controller::conditions::conditions_report;
use std::path::PathBuf;

/// Arguments of `bench offline`.
#[derive(Debug, Clone, clap::Args)]
pub struct OfflineArgs {
    #[command(flatten)]
    /// Configuration.
    pub config: ConfigArgs,
    #[command(flatten)]
    /// Trial shape.
    pub task: TaskArgs,
    /// Output folder (default: out/offline-<UTC time>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Skip the PNG plots.
    #[arg(long)]
    pub no_plots: bool,
}

/// Runs `bench offline`.
pub fn run(args: &OfflineArgs) -> anyhow::Result<()> {
    let mut cfg = crate::cli::load_puma3(&args.config, &[])?;
    args.task.apply(&mut cfg)?;
    cfg.validate()?;
    if cfg.task.trials == 0 {
        anyhow::bail!(
            "bench offline needs a finite task.trials (0 means run until stopped, which only a real-time run can do): give --trials N"
        );
    }
    let out = report::out_dir(args.out.as_deref(), "offline")?;
    let conditions =
        conditions_report(&cfg).context("the theorem's conditions for this configuration")?;
    for line in conditions.lines() {
        println!("{line}");
    }
    println!(
        "offline lockstep: {} trials x {} ticks ({} s at {} us)",
        cfg.task.trials,
        cfg.ticks_per_trial(),
        cfg.task.trial_seconds,
        cfg.task.period_us
    );
    println!("{}", report::trial_header());
    let result = controller::run_lockstep(&cfg, |m| println!("{}", report::trial_row(m)))
        .context("the plant refused to integrate")?;
    let wall = result.wall.as_secs_f64();
    if let Some(line) = report::learning_summary(&result.metrics) {
        println!("{line}");
    }
    println!(
        "wall time {:.3} s for {} ticks ({:.2} us per tick); max |tau| = [{:.1}, {:.1}, {:.1}] N m",
        wall,
        result.ticks,
        wall * 1e6 / result.ticks as f64,
        result.max_abs_tau[0],
        result.max_abs_tau[1],
        result.max_abs_tau[2]
    );
    let rep = OfflineReport {
        command: "offline".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        build: bench_report::provenance::GIT_DESCRIBE.into(),
        provenance: Some(crate::product::doctor::provenance(
            std::path::Path::new("/"),
            &cfg,
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs())
                .saturating_sub(wall as u64),
        )),
        config: cfg.clone(),
        conditions,
        trials: result.metrics.clone(),
        max_abs_tau: result.max_abs_tau,
        timings: OfflineTimings {
            wall_s: wall,
            ticks: result.ticks,
            mean_tick_us: wall * 1e6 / result.ticks as f64,
        },
    };
    report::write_atomic(
        &out.join("metrics.csv"),
        report::metrics_csv(&result.metrics).as_bytes(),
    )
    .context("writing metrics.csv")?;
    report::write_atomic(
        &out.join("report.json"),
        serde_json::to_string_pretty(&rep)?.as_bytes(),
    )
    .context("writing report.json")?;
    let mut files = vec![out.join("metrics.csv"), out.join("report.json")];
    if !args.no_plots {
        let gain = out.join("trial_to_trial_gain.png");
        bench_report::plots::write_gain_plot(&gain, &rep.conditions.frequency)?;
        files.push(gain);
        files.extend(write_experiment_figures(
            &out,
            &cfg,
            &result.metrics,
            &result.first,
            &result.last,
        )?);
    }
    println!(
        "wrote {}",
        files
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}
