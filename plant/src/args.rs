//! The plant process's command line.

use loop_core::{Config, TickId};
use loop_platform::cli::ConfigArgs;
use plant_report::Stall;
use std::path::PathBuf;

/// Arguments of the plant process.
#[derive(Debug, Clone, clap::Args)]
pub struct PlantArgs {
    #[command(flatten)]
    /// Configuration.
    pub config: ConfigArgs,
    /// Write the statistics report (JSON) here at exit (`-`: standard output).
    #[arg(long, value_name = "FILE")]
    pub stats_out: Option<PathBuf>,
    /// Fail if any real-time setting is refused (overrides rt.strict).
    #[arg(long)]
    pub strict: bool,
    /// When the controller is lost, hold the safe state and wait for a new
    /// one (overrides plant.on-controller-loss).
    #[arg(long)]
    pub wait_for_controller: bool,
    /// How long to wait for a controller before the clock starts (s).
    #[arg(long, default_value_t = 30.0, value_name = "S")]
    pub connect_timeout: f64,
    /// Write one-second interval histograms here (HdrHistogram interval
    /// log, `.hlog`), from the housekeeping thread.
    #[arg(long, value_name = "FILE")]
    pub hlog: Option<PathBuf>,
    /// Print nothing but errors.
    #[arg(long)]
    pub quiet: bool,
    /// FAULT INJECTION, for testing the CI latency gate: wake this long (us)
    /// after each tick's scheduled time (a mis-programmed timer).
    #[arg(long, hide = true, default_value_t = 0, value_name = "US")]
    pub fault_wake_late_us: u64,
    /// FAULT INJECTION, for testing recovery from a host stall: at tick
    /// INDEX of trial TRIAL (first attempt only), sleep MS ms past the tick,
    /// as a hypervisor that deschedules the plant's vCPU would.
    #[arg(long, hide = true, value_name = "TRIAL:INDEX:MS", value_parser = parse_stall)]
    pub fault_stall: Option<Stall>,
    /// FAULT INJECTION, for testing the hardware seam's safety: the driver
    /// misbehaves once (`activate`, `read-error:N`, `nan-state:N` or
    /// `write-block:N:PERIODS`, N counting that call from 1).
    #[arg(long, hide = true, value_name = "FAULT")]
    pub fault_driver: Option<plant_hardware::InjectedDriverFault>,
    /// When a tick's wake latency or state-to-torque latency passes N us,
    /// write a mark to ftrace's trace_marker and stop tracing (as
    /// cyclictest -b), so the trace ends with what delayed that tick.
    #[arg(long, value_name = "N")]
    pub break_us: Option<u64>,
    /// The ftrace instance for --break-us (default: tracefs's top level).
    #[arg(long, value_name = "DIR", requires = "break_us")]
    pub trace_instance: Option<PathBuf>,
}

impl PlantArgs {
    /// The configuration file with this command line's overrides.
    pub fn load_config(&self) -> Result<Config, loop_core::ConfigError> {
        let mut cfg = self.config.load(&[])?;
        if self.strict {
            cfg.rt.strict = true;
        }
        if self.wait_for_controller {
            cfg.plant.on_controller_loss = loop_core::config::OnControllerLoss::Wait;
        }
        plant_hardware::check(&cfg)?;
        Ok(cfg)
    }
}

/// Parses `--fault-stall TRIAL:INDEX:MS`.
fn parse_stall(s: &str) -> Result<Stall, String> {
    let rule = "expected TRIAL:INDEX:MS, e.g. 3:1200:130";
    let parts: Vec<&str> = s.split(':').collect();
    let [trial, index, ms] = parts[..] else {
        return Err(rule.into());
    };
    let num = |v: &str| {
        v.trim()
            .parse::<u64>()
            .map_err(|_| format!("`{v}`: {rule}"))
    };
    let (trial, index, ms) = (num(trial)?, num(index)?, num(ms)?);
    Ok(Stall {
        at: TickId {
            trial: u32::try_from(trial).map_err(|_| rule.to_string())?,
            index: u32::try_from(index).map_err(|_| rule.to_string())?,
        },
        ms,
    })
}
