//! `bench offline`: the paper's experiment in lockstep, in one process, on
//! the robot the configuration names.

use crate::cli::TrialsArgs;
use anyhow::Context;
use arm::any_arm::LawModel;
use arm::SimulatedArm;
use bench_report::files::{self as report, OfflineReport, OfflineTimings};
use bench_report::plots::write_experiment_figures;
use ilc::conditions::{conditions_report, ConditionsReport};
use ilc::{run_lockstep_of, FaultPattern, Resume};
use loop_core::robot::{on_arm, OnArm};
use loop_core::Config;
use std::path::Path;

/// Arguments of `bench offline`.
#[derive(Debug, Clone, clap::Args)]
pub struct OfflineArgs {
    #[command(flatten)]
    /// The configuration, the trial shape, the output folder.
    pub trials: TrialsArgs,
    /// Skip the PNG plots.
    #[arg(long)]
    pub no_plots: bool,
}

/// Runs `bench offline`.
pub fn run(args: &OfflineArgs) -> anyhow::Result<()> {
    let cfg = args.trials.load(&[])?;
    cfg.validate()?;
    ilc::laws::check(&cfg)?;
    if cfg.task.trials == 0 {
        anyhow::bail!(
            "bench offline needs a finite task.trials (0 means run until stopped, which only a real-time run can do): give --trials N"
        );
    }
    let out = args.trials.out_dir("offline")?;
    let law = cfg.controller.law.as_str();
    let conditions = match cfg.robot.urdf.is_empty() && law == "do-ilc" {
        true => Some(
            conditions_report(&cfg).context("the theorem's conditions for this configuration")?,
        ),
        false => None,
    };
    match &conditions {
        Some(c) => c.lines().iter().for_each(|l| println!("{l}")),
        None if law != "do-ilc" => {
            println!("the theorem's conditions are DO-ILC's: not computed for controller.law = {law:?}")
        }
        None => println!(
            "the theorem's conditions are computed for the closed-form PUMA-3 only, not for robot.urdf {:?}",
            cfg.robot.urdf
        ),
    }
    println!(
        "offline lockstep: {} trials x {} ticks ({} s at {} us)",
        cfg.task.trials,
        cfg.ticks_per_trial(),
        cfg.task.trial_seconds,
        cfg.task.period_us
    );
    let work = Offline {
        cfg: &cfg,
        out: &out,
        conditions,
        plots: !args.no_plots,
    };
    on_arm(&cfg, work).with_context(|| format!("robot.urdf {:?}", cfg.robot.urdf))?
}

/// The offline experiment on one arm, and its files.
struct Offline<'a> {
    cfg: &'a Config,
    out: &'a Path,
    conditions: Option<ConditionsReport>,
    plots: bool,
}

impl OnArm for Offline<'_> {
    type Output = anyhow::Result<()>;

    fn run<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
        self,
        arm: A,
        model: M,
    ) -> anyhow::Result<()> {
        let (cfg, out) = (self.cfg, self.out);
        println!("{}", report::trial_header(N));
        let fresh = Resume::<N>::fresh(cfg);
        let faults = FaultPattern::default();
        let result = run_lockstep_of(cfg, arm, model, fresh, &faults, |m| {
            println!("{}", report::trial_row(m))
        })
        .context("the plant refused to integrate")?;
        let wall = result.wall.as_secs_f64();
        if let Some(line) = report::learning_summary(&result.metrics) {
            println!("{line}");
        }
        let tau: Vec<String> = result
            .max_abs_tau
            .iter()
            .map(|t| format!("{t:.1}"))
            .collect();
        println!(
            "wall time {:.3} s for {} ticks ({:.2} us per tick); max |tau| = [{}] N m",
            wall,
            result.ticks,
            wall * 1e6 / result.ticks as f64,
            tau.join(", ")
        );
        let rep = OfflineReport {
            command: "offline".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            build: bench_report::provenance::GIT_DESCRIBE.into(),
            provenance: Some(crate::product::doctor::provenance(
                Path::new("/"),
                cfg,
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_secs())
                    .saturating_sub(wall as u64),
            )),
            config: cfg.clone(),
            conditions: self.conditions,
            trials: result.metrics.clone(),
            max_abs_tau: result.max_abs_tau,
            timings: OfflineTimings {
                wall_s: wall,
                ticks: result.ticks,
                mean_tick_us: wall * 1e6 / result.ticks as f64,
            },
        };
        loop_platform::fsutil::write_atomic(
            &out.join("metrics.csv"),
            report::metrics_csv(&result.metrics).as_bytes(),
        )
        .context("writing metrics.csv")?;
        loop_platform::fsutil::write_atomic(
            &out.join("report.json"),
            serde_json::to_string_pretty(&rep)?.as_bytes(),
        )
        .context("writing report.json")?;
        let mut files = vec![out.join("metrics.csv"), out.join("report.json")];
        if self.plots {
            if let Some(c) = &rep.conditions {
                let gain = out.join("trial_to_trial_gain.png");
                bench_report::plots::write_gain_plot(&gain, &c.frequency)?;
                files.push(gain);
            }
            files.extend(write_experiment_figures(
                out,
                cfg,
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
}
