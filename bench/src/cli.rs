//! Command-line arguments shared by the subcommands.

use clap::Args;
pub use common::cli::ConfigArgs;

/// Trial-shaping flags (shorthands for `task.*` overrides).
#[derive(Debug, Clone, Args, Default)]
pub struct TaskArgs {
    /// Number of trials (overrides task.trials).
    #[arg(long)]
    pub trials: Option<u32>,
    /// Trial length in seconds (overrides task.trial-seconds).
    #[arg(long, value_name = "S")]
    pub trial_seconds: Option<f64>,
}

impl TaskArgs {
    /// Sets the flags given into `cfg` (validate it afterwards).
    pub fn apply(&self, cfg: &mut common::Config) {
        if let Some(n) = self.trials {
            cfg.task.trials = n;
        }
        if let Some(s) = self.trial_seconds {
            cfg.task.trial_seconds = s;
        }
    }
}
