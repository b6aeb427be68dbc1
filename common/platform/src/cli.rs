//! Command-line arguments shared by every executable.

use clap::Args;
use loop_core::Config;
use std::path::{Path, PathBuf};

/// How to build the configuration: file (or a robot's), then overrides.
#[derive(Debug, Clone, Args, Default)]
pub struct ConfigArgs {
    /// TOML configuration file (keys missing from it take the embedded defaults).
    #[arg(long, value_name = "FILE", conflicts_with = "robot")]
    pub config: Option<PathBuf>,
    /// A robot: a folder under `robots/` (e.g. `ur5`) or a path to one; its
    /// `robot.toml` is the configuration (docs/new-robot.md).
    #[arg(long, value_name = "NAME")]
    pub robot: Option<String>,
    /// Override one key, e.g. `--set task.trials=5` (repeatable; applied after the file).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl ConfigArgs {
    /// Loads and validates the configuration, with extra overrides
    /// appended, and checks its cores against this machine's
    /// ([`crate::cpus::check`]).
    pub fn load(&self, extra: &[String]) -> Result<Config, loop_core::ConfigError> {
        let mut all = self.set.clone();
        all.extend_from_slice(extra);
        let file = self.config_file()?;
        let cfg = Config::load(file.as_deref(), &all)?;
        crate::cpus::check(&cfg).map_err(|e| match file {
            Some(path) => loop_core::ConfigError::InFile {
                path,
                problem: Box::new(e),
            },
            None => e,
        })?;
        Ok(cfg)
    }

    /// The configuration file: `--config`, or the `robot.toml` of `--robot`.
    pub fn config_file(&self) -> Result<Option<PathBuf>, loop_core::ConfigError> {
        match &self.robot {
            Some(name) => robot_config(name).map(Some),
            None => Ok(self.config.clone()),
        }
    }

    /// Arguments that make a child process load the same configuration
    /// (a robot's as its file, which the child reads as `--config`).
    pub fn to_args(&self, extra: &[String]) -> Vec<String> {
        let mut v = Vec::new();
        let file = self.config_file().ok().flatten();
        if let Some(c) = file.or_else(|| self.config.clone()) {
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

/// Where `--robot NAME` looks for robot folders besides a path: `robots/`
/// in the working directory, then the source tree's.
fn robot_roots() -> Vec<PathBuf> {
    vec![
        PathBuf::from("robots"),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../robots"),
    ]
}

/// The `robot.toml` of the robot `name`: a folder path, or a folder under
/// one of [`robot_roots`]. An unknown name is an error that lists the robots.
pub fn robot_config(name: &str) -> Result<PathBuf, loop_core::ConfigError> {
    let roots = robot_roots();
    let candidates = std::iter::once(PathBuf::from(name)).chain(roots.iter().map(|r| r.join(name)));
    for dir in candidates {
        let file = dir.join("robot.toml");
        if !name.is_empty() && file.is_file() {
            return Ok(file);
        }
    }
    let mut known: Vec<String> = roots
        .iter()
        .filter_map(|r| std::fs::read_dir(r).ok())
        .flatten()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("robot.toml").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    known.sort();
    known.dedup();
    Err(loop_core::ConfigError::Invalid {
        key: "--robot".into(),
        value: format!("{name:?}"),
        rule: format!(
            "must be a folder holding a robot.toml, or one of robots/: {}",
            known.join(", ")
        ),
    })
}
