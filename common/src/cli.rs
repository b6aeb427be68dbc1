//! Command-line arguments shared by every executable.

use crate::Config;
use clap::Args;
use std::path::PathBuf;

/// How to build the configuration: file, then overrides.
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
    pub fn load(&self, extra: &[String]) -> Result<Config, crate::ConfigError> {
        let mut all = self.set.clone();
        all.extend_from_slice(extra);
        Config::load(self.config.as_deref(), &all)
    }

    /// Arguments that make a child process load the same configuration.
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
