//! The controller process's command line.

use controller_report::HygieneFault;
use loop_core::config::WaitStrategy;
use loop_core::Config;
use loop_platform::cli::ConfigArgs;
use std::path::PathBuf;

/// Arguments of the controller process.
#[derive(Debug, Clone, clap::Args)]
pub struct ControllerArgs {
    #[command(flatten)]
    /// Configuration.
    pub config: ConfigArgs,
    /// Write the statistics report (JSON) here at exit (`-`: standard
    /// output; the trial rows then go to standard error).
    #[arg(long, value_name = "FILE")]
    pub stats_out: Option<PathBuf>,
    /// Append one JSON line of metrics per completed trial to this file.
    #[arg(long, value_name = "FILE")]
    pub metrics_out: Option<PathBuf>,
    /// Rotate `--metrics-out` to `<file>.1` every N trials (0: never), so a
    /// run until stopped keeps at most 2 × N trial lines on disk; the report
    /// (`--stats-out`) then keeps the last N trials.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub metrics_keep: u64,
    /// Learning checkpoint, written atomically after every completed trial
    /// (default: `<services.prefix>-checkpoint.json` in the working folder).
    #[arg(long, value_name = "FILE")]
    pub checkpoint: Option<PathBuf>,
    /// Resume learning from the checkpoint (refused, with the reason, if it
    /// is damaged or was learned under another configuration).
    #[arg(long)]
    pub resume: bool,
    /// Resume when the checkpoint exists, start fresh when it does not (for
    /// service managers; a damaged checkpoint is still refused).
    #[arg(long, conflicts_with = "resume")]
    pub resume_if_present: bool,
    /// Wait strategy (overrides controller.wait).
    #[arg(long, value_enum)]
    pub wait: Option<WaitStrategy>,
    /// Fail if any real-time setting is refused (overrides rt.strict).
    #[arg(long)]
    pub strict: bool,
    /// Write one-second interval histograms here (HdrHistogram interval
    /// log, `.hlog`), from the reporter thread.
    #[arg(long, value_name = "FILE")]
    pub hlog: Option<PathBuf>,
    /// How long to wait for the plant to appear and start its clock (s).
    #[arg(long, default_value_t = 30.0, value_name = "S")]
    pub connect_timeout: f64,
    /// Print nothing but errors and trial rows.
    #[arg(long)]
    pub quiet: bool,
    /// FAULT INJECTION, for testing the CI gate: busy-wait this long (us) in
    /// every cycle between receiving the state and sending the torque.
    #[arg(long, hide = true, default_value_t = 0, value_name = "US")]
    pub fault_busy_us: u64,
    /// FAULT INJECTION, for testing the plant's torque checks: every Nth
    /// answer carries a bad torque (NaN, +inf, then 1e9 N m, in turn).
    #[arg(long, hide = true, default_value_t = 0, value_name = "N")]
    pub fault_bad_torque_every: u64,
    /// FAULT INJECTION, for testing the CI gate's hygiene checks: one
    /// allocation, file write, contended lock or fresh page in every cycle.
    #[arg(long, hide = true, value_enum, value_name = "KIND")]
    pub fault_hygiene: Option<HygieneFault>,
}

impl ControllerArgs {
    /// The configuration file with this command line's overrides.
    pub fn load_config(&self) -> Result<Config, loop_core::ConfigError> {
        let mut cfg = self.config.load(&[])?;
        if self.strict {
            cfg.rt.strict = true;
        }
        if let Some(w) = self.wait {
            cfg.controller.wait = w;
        }
        ilc::laws::check(&cfg)?;
        Ok(cfg)
    }

    /// The checkpoint path of a run: `--checkpoint`, else one named after
    /// the service prefix.
    pub fn checkpoint_path(&self, cfg: &Config) -> PathBuf {
        self.checkpoint
            .clone()
            .unwrap_or_else(|| PathBuf::from(format!("{}-checkpoint.json", cfg.services.prefix)))
    }

    /// Where the reporter prints its row per trial: nowhere under
    /// `--quiet`, standard error when standard output carries the report.
    pub(crate) fn trial_rows(&self) -> TrialRows {
        if self.quiet {
            TrialRows::Off
        } else if self.stats_out.as_deref() == Some(std::path::Path::new("-")) {
            TrialRows::Stderr
        } else {
            TrialRows::Stdout
        }
    }
}

/// Where the reporter prints a row per completed trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum TrialRows {
    /// Nowhere (`--quiet`).
    Off,
    /// Standard output.
    Stdout,
    /// Standard error (standard output carries the report: `--stats-out -`).
    Stderr,
}
