//! Command-line arguments shared by the subcommands.

use clap::Args;
use loop_platform::cli::ConfigArgs;
use std::path::PathBuf;

/// What a command that runs trials is given: the configuration, the trial
/// shape and the output folder (`bench run`, `offline`, `cross-host`).
#[derive(Debug, Clone, Args)]
pub struct TrialsArgs {
    #[command(flatten)]
    /// Configuration.
    pub config: ConfigArgs,
    #[command(flatten)]
    /// Trial shape.
    pub task: TaskArgs,
    /// Output folder (default: out/<command>-<UTC time>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

impl TrialsArgs {
    /// The configuration with the `extra` overrides, then the trial shape,
    /// applied (validate it afterwards).
    pub fn load(&self, extra: &[String]) -> Result<loop_core::Config, loop_core::ConfigError> {
        let mut cfg = self.config.load(extra)?;
        self.task.apply(&mut cfg)?;
        Ok(cfg)
    }

    /// The output folder, made: `--out`, or out/`command`-<UTC time>.
    pub fn out_dir(&self, command: &str) -> anyhow::Result<PathBuf> {
        bench_report::files::out_dir(self.out.as_deref(), command)
    }
}

/// Trial-shaping flags (shorthands for `task.*` overrides).
#[derive(Debug, Clone, Args, Default)]
pub struct TaskArgs {
    /// Number of trials (overrides task.trials).
    #[arg(long)]
    pub trials: Option<u32>,
    /// Trial length in seconds (overrides task.trial-seconds).
    #[arg(long, value_name = "S")]
    pub trial_seconds: Option<f64>,
    /// Loop rate (Hz): the trial keeps its ticks and the trajectory is
    /// resampled; the deadline, poll and hybrid lead scale with the period.
    #[arg(long, value_name = "HZ")]
    pub rate: Option<u64>,
}

impl TaskArgs {
    /// Sets the flags given into `cfg` (validate it afterwards). The rate
    /// applies last, to the trial the other flags shaped.
    pub fn apply(&self, cfg: &mut loop_core::Config) -> Result<(), loop_core::ConfigError> {
        if let Some(n) = self.trials {
            cfg.task.trials = n;
        }
        if let Some(s) = self.trial_seconds {
            cfg.task.trial_seconds = s;
        }
        if let Some(hz) = self.rate {
            *cfg = cfg.resampled_to_rate(hz)?;
        }
        Ok(())
    }
}

/// Loads the configuration of a bench command that measures the paper's
/// PUMA-3 loop (3 joints): a URDF robot (`robot.urdf`) is a config error
/// that says so and which commands run it.
pub fn load_puma3(
    args: &ConfigArgs,
    extra: &[String],
) -> Result<loop_core::Config, loop_core::ConfigError> {
    let cfg = args.load(extra)?;
    if !cfg.robot.urdf.is_empty() {
        return Err(loop_core::ConfigError::Invalid {
            key: "robot.urdf".into(),
            value: format!("{:?}", cfg.robot.urdf),
            rule: "names a URDF robot: this command measures the closed-form PUMA-3 loop; `bench run`, `offline`, `jitter`, `scale`, `cross-host` and `ci --against` run any robot (docs/new-robot.md)".into(),
        });
    }
    Ok(cfg)
}
