//! One side of an A/B round: `bench gate-side` (hidden) runs the real loop
//! once on the cores it is given and writes `side.json`, a small summary
//! that is the contract between two revisions of this program. The
//! candidate's `bench ci --against` starts the base's `gate-side` and its
//! own, and reads both files; nothing else of either build's reports has
//! to agree across revisions.

use crate::product::run;
use anyhow::Context;
use bench_report::side::{SideReport, SIDE_FILE};
use controller_report::HygieneFault;
use loop_platform::cli::ConfigArgs;
use std::path::PathBuf;

/// Faults injected into one side (the candidate's, to show each check failing).
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct SideFaults {
    /// FAULT INJECTION (to show the gate works): busy-wait this long (us) in every controller cycle.
    #[arg(long, hide = true, default_value_t = 0, value_name = "US")]
    pub fault_busy_us: u64,
    /// FAULT INJECTION (to show the latency gate works): the plant wakes this long (us) after each tick.
    #[arg(long, hide = true, default_value_t = 0, value_name = "US")]
    pub fault_wake_late_us: u64,
    /// FAULT INJECTION (to show the hygiene gate works): one allocation, write, contended lock or fresh page per controller cycle.
    #[arg(long, hide = true, value_enum, value_name = "KIND")]
    pub fault_hygiene: Option<HygieneFault>,
}

impl SideFaults {
    /// The children's extra arguments that inject these faults.
    pub fn child_extras(&self) -> run::ChildExtras {
        let mut extras = run::ChildExtras::default();
        if self.fault_busy_us > 0 {
            extras.controller = vec!["--fault-busy-us".into(), self.fault_busy_us.to_string()];
        }
        if let Some(k) = self.fault_hygiene {
            extras
                .controller
                .extend(["--fault-hygiene".to_string(), k.name().to_string()]);
        }
        if self.fault_wake_late_us > 0 {
            extras.plant = vec![
                "--fault-wake-late-us".into(),
                self.fault_wake_late_us.to_string(),
            ];
        }
        extras
    }

    /// The same faults as `bench gate-side` arguments.
    pub fn to_args(&self) -> Vec<String> {
        let mut v = Vec::new();
        if self.fault_busy_us > 0 {
            v.extend(["--fault-busy-us".into(), self.fault_busy_us.to_string()]);
        }
        if self.fault_wake_late_us > 0 {
            v.extend([
                "--fault-wake-late-us".into(),
                self.fault_wake_late_us.to_string(),
            ]);
        }
        if let Some(k) = self.fault_hygiene {
            v.extend(["--fault-hygiene".into(), k.name().into()]);
        }
        v
    }

    /// One line per injected fault, for the log.
    pub fn describe(&self) -> Vec<String> {
        let mut v = Vec::new();
        if self.fault_busy_us > 0 {
            v.push(format!(
                "{} us busy wait in every controller cycle",
                self.fault_busy_us
            ));
        }
        if let Some(k) = self.fault_hygiene {
            v.push(format!(
                "one {} regression in every controller cycle",
                k.name()
            ));
        }
        if self.fault_wake_late_us > 0 {
            v.push(format!(
                "the plant wakes {} us after each tick",
                self.fault_wake_late_us
            ));
        }
        v
    }
}

/// Arguments of `bench gate-side`.
#[derive(Debug, Clone, clap::Args)]
pub struct GateSideArgs {
    #[command(flatten)]
    /// Configuration (the service prefix among it).
    pub config: ConfigArgs,
    /// Output folder (side.json and the run's files).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Loop time (s), rounded up to whole trials.
    #[arg(long, default_value_t = 3.0, value_name = "S")]
    pub seconds: f64,
    /// The plant's core.
    #[arg(long, value_name = "CPU")]
    pub plant_cpu: usize,
    /// The controller's core.
    #[arg(long, value_name = "CPU")]
    pub controller_cpu: usize,
    #[command(flatten)]
    /// Faults (the candidate's side only).
    pub faults: SideFaults,
}

/// Runs `bench gate-side`: one loop on the given cores, then side.json.
pub fn run(args: &GateSideArgs) -> anyhow::Result<u8> {
    let mut cfg = args.config.load(&[])?;
    cfg.rt.plant_cpu = i32::try_from(args.plant_cpu).context("--plant-cpu")?;
    cfg.rt.controller_cpu = i32::try_from(args.controller_cpu).context("--controller-cpu")?;
    cfg.task.trials = (args.seconds / cfg.task.trial_seconds).ceil().max(1.0) as u32;
    cfg.validate()?;
    let dir = bench_report::files::prepare_out_dir(&args.out)?;
    loop_platform::signals::install_stop_handlers()?;
    let work = Side {
        cfg: &cfg,
        dir: &dir,
        args,
    };
    let side = loop_core::robot::on_arm(&cfg, work)??;
    loop_platform::fsutil::write_atomic(
        &dir.join(SIDE_FILE),
        serde_json::to_string_pretty(&side)?.as_bytes(),
    )?;
    Ok(0)
}

/// One side's loop on the configuration's robot, at its joint count.
struct Side<'a> {
    cfg: &'a loop_core::Config,
    dir: &'a std::path::Path,
    args: &'a GateSideArgs,
}

impl loop_core::robot::OnArm for Side<'_> {
    type Output = anyhow::Result<SideReport>;

    fn run<const N: usize, A: arm::SimulatedArm<N>, M: arm::any_arm::LawModel<N>>(
        self,
        arm: A,
        model: M,
    ) -> Self::Output {
        let extras = self.args.faults.child_extras();
        let lr =
            run::run_loop_processes_of(self.cfg, self.dir, None, false, &extras, (arm, model))?;
        Ok(SideReport::of(
            &lr.report,
            self.args.plant_cpu,
            self.args.controller_cpu,
        ))
    }
}
