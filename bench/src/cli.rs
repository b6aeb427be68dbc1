//! Command-line arguments shared by the subcommands.

use clap::Args;
use common::Config;
use std::path::PathBuf;

/// How to build the configuration: file, overrides, shorthand flags.
#[derive(Debug, Clone, Args, Default)]
pub struct ConfigArgs {
    /// TOML configuration file (keys missing from it take the embedded defaults).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. `--set task.trials=5` (repeatable; applied after the file).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl ConfigArgs {
    /// Loads and validates the configuration, with extra overrides appended.
    pub fn load(&self, extra: &[String]) -> Result<Config, common::ConfigError> {
        let mut all = self.set.clone();
        all.extend_from_slice(extra);
        Config::load(self.config.as_deref(), &all)
    }

    /// The arguments to hand to a child process so that it loads the same configuration.
    pub fn to_args(&self, extra: &[String]) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(c) = &self.config {
            v.push("--config".into());
            v.push(c.display().to_string());
        }
        for s in self.set.iter().chain(extra) {
            v.push("--set".into());
            v.push(s.clone());
        }
        v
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
}

impl TaskArgs {
    /// The flags as `--set` overrides.
    pub fn overrides(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(n) = self.trials {
            v.push(format!("task.trials={n}"));
        }
        if let Some(s) = self.trial_seconds {
            v.push(format!("task.trial-seconds={s:?}"));
        }
        v
    }
}
