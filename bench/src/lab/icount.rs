//! `bench icount`: instructions per controller step (DO-ILC, and the
//! norm-optimal law's real-time tick) and per plant step,
//! counted by valgrind's callgrind. Deterministic where time is not: the
//! same binary on the same machine gives the same count in every run, on
//! a busy runner as on an idle one, so the CI gate can hold it to a few
//! percent.
//!
//! How: `bench icount` runs itself under
//! `valgrind --tool=callgrind --collect-atstart=no --toggle-collect=<step fn>`
//! with the hidden `--probe`. The probe drives the real law and the real
//! plant along the real trajectory for a warm-up trial, then counts only
//! inside one `#[inline(never)]` function per step kind, and callgrind's
//! `totals:` line divided by the steps is the figure.
//!
//! Why callgrind driven from `bench` and not gungraun (iai-callgrind): the
//! gate needs one number per step inside a long-lived, stateful run (the
//! learning memory, the plant state), not a micro-benchmark of a function
//! on fixed inputs; and gungraun needs its runner binary installed at the
//! matching version, which a fresh clone does not have.

use anyhow::Context;
use arm::any_arm::{ClosedFormPuma3, CountedStep, LawModel};
use arm::Arm;
use arm::SimulatedArm;
use bench_report::icount::{StepInstructions, StepKind};
use ilc::law::{CountedTick, LawTask};
use ilc::laws::{ConfigureLaw, LawSetup, NormOptimal};
use ilc::DoIlc;
use ilc::LearningMemory;
use loop_core::robot::Robot;
use nalgebra::{SVector, Vector3};
use std::path::Path;
use std::process::Command;

/// Steps counted by default (after one warm-up trial).
pub const DEFAULT_STEPS: u64 = 2000;

/// Arguments of `bench icount`.
#[derive(Debug, Clone, clap::Args)]
pub struct IcountArgs {
    /// Steps of each kind to count (after one warm-up trial).
    #[arg(long, default_value_t = DEFAULT_STEPS, value_name = "N")]
    pub steps: u64,
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
    /// Count the steps of this robot (as `--robot`: a name under `robots/`
    /// or a folder) along its own trajectory, instead of the gate's PUMA-3.
    #[arg(long, value_name = "NAME")]
    pub robot: Option<String>,
    /// Internal: run the probe itself (what valgrind runs).
    #[arg(long, hide = true, value_enum, value_name = "KIND")]
    pub probe: Option<StepKind>,
    /// FAULT INJECTION (to show the gate works): this many percent more
    /// steps' worth of arithmetic in each counted step (a shadow law or
    /// plant steps again every 100/P steps).
    #[arg(long, hide = true, default_value_t = 0, value_name = "P")]
    pub fault_extra_percent: u32,
}

/// Why the count could not be made (a tool error, never a regression).
#[derive(Debug, thiserror::Error)]
pub enum IcountError {
    /// valgrind is not installed.
    #[error("valgrind is not installed (apt-get install valgrind), and the instruction-count gate needs it; pass --no-icount to skip that gate")]
    ValgrindMissing,
    /// valgrind ran but failed.
    #[error("valgrind failed on the {kind} probe ({status}): {stderr}")]
    ValgrindFailed {
        /// Which probe.
        kind: &'static str,
        /// Its exit status.
        status: String,
        /// The end of its stderr.
        stderr: String,
    },
    /// The callgrind output had no totals.
    #[error("{0}: no `totals:` line in callgrind's output")]
    NoTotals(String),
    /// Anything else (I/O).
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// Counts `kind` under callgrind; `scratch` holds callgrind's output file.
pub fn measure(
    kind: StepKind,
    steps: u64,
    fault_extra_percent: u32,
    scratch: &Path,
) -> Result<StepInstructions, IcountError> {
    measure_robot(kind, steps, fault_extra_percent, None, scratch)
}

/// [`measure`] for `robot` (as `--robot`; None: the gate's PUMA-3).
pub fn measure_robot(
    kind: StepKind,
    steps: u64,
    fault_extra_percent: u32,
    robot: Option<&str>,
    scratch: &Path,
) -> Result<StepInstructions, IcountError> {
    let out_file = scratch.join(format!("callgrind.{}.out", kind.name()));
    let exe = std::env::current_exe()?;
    let result = Command::new("valgrind")
        .arg("--tool=callgrind")
        .arg(format!("--callgrind-out-file={}", out_file.display()))
        .arg("--collect-atstart=no")
        .arg(format!("--toggle-collect={}", kind.symbol()))
        .arg(&exe)
        .args(["icount", "--steps", &steps.to_string(), "--probe"])
        .arg(
            clap::ValueEnum::to_possible_value(&kind)
                .map_or(String::new(), |v| v.get_name().to_string()),
        )
        .args(["--fault-extra-percent", &fault_extra_percent.to_string()])
        .args(robot.map(|r| ["--robot", r]).into_iter().flatten())
        .output();
    let out = match result {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(IcountError::ValgrindMissing)
        }
        r => r?,
    };
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(8).collect();
        return Err(IcountError::ValgrindFailed {
            kind: kind.name(),
            status: out.status.to_string(),
            stderr: tail.into_iter().rev().collect::<Vec<_>>().join("\n"),
        });
    }
    let text = std::fs::read_to_string(&out_file)?;
    let instructions =
        totals(&text).ok_or_else(|| IcountError::NoTotals(out_file.display().to_string()))?;
    Ok(StepInstructions {
        kind,
        steps,
        instructions,
        per_step: instructions as f64 / steps.max(1) as f64,
    })
}

/// The instruction total of a callgrind output file.
pub fn totals(callgrind_out: &str) -> Option<u64> {
    callgrind_out
        .lines()
        .find_map(|l| {
            l.strip_prefix("totals:")
                .or_else(|| l.strip_prefix("summary:"))
        })
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
}

/// The probe: one warm-up trial, then `steps` counted steps of `kind`.
pub fn probe(kind: StepKind, steps: u64, fault_extra_percent: u32) -> anyhow::Result<()> {
    if kind == StepKind::NoilcController {
        let cfg = loop_core::Config::default();
        let arm = Arm::new(&cfg.model);
        return probe_noilc(&cfg, steps, fault_extra_percent, arm, ClosedFormPuma3);
    }
    let crate::lab::steps::StepRig {
        mut law,
        mut plant,
        traj,
        ticks,
        period,
        ..
    } = crate::lab::steps::StepRig::new();
    let every = match fault_extra_percent {
        0 => 0,
        p => (100 / u64::from(p)).max(1),
    };
    let (mut shadow_law, mut shadow_plant) = (law.clone(), plant.clone());
    let start = traj.at(0.0);
    plant.reset(start.q, start.qd);
    for i in 0..ticks + steps {
        let n = (i % ticks) as usize;
        if n == 0 {
            let start = traj.at(0.0);
            plant.reset(start.q, start.qd);
        }
        let counted = i >= ticks;
        let extra = counted && every > 0 && (i - ticks).is_multiple_of(every);
        let s = *plant.state();
        let (q, qd) = (s.q.into(), s.qd.into());
        let tau = if counted && kind == StepKind::Controller {
            icount_controller_step(&mut law, extra.then_some(&mut shadow_law), n, &q, &qd)
        } else {
            controller_step(&mut law, n, &q, &qd)
        };
        if counted && kind == StepKind::Plant {
            icount_plant_step(&mut plant, extra.then_some(&mut shadow_plant), &tau, period)
        } else {
            plant.step(&tau, period)
        }
        .context("the plant refused a step")?;
    }
    Ok(())
}

/// One controller step, compiled in the law's crate
/// ([`ilc::DoIlc::counted_tick`]): code laid out anew in bench
/// cannot move its count.
#[inline(always)]
fn controller_step(law: &mut DoIlc, n: usize, q: &[f64; 3], qd: &[f64; 3]) -> Vector3<f64> {
    law.counted_tick(n, q, qd)
}

/// Counted by callgrind: one controller step (and the shadow's, under the fault).
#[inline(never)]
fn icount_controller_step(
    law: &mut DoIlc,
    shadow: Option<&mut DoIlc>,
    n: usize,
    q: &[f64; 3],
    qd: &[f64; 3],
) -> Vector3<f64> {
    if let Some(s) = shadow {
        std::hint::black_box(controller_step(s, n, q, qd));
    }
    controller_step(law, n, q, qd)
}

/// Counted by callgrind: one plant step (and the shadow's, under the fault).
#[inline(never)]
fn icount_plant_step(
    plant: &mut Arm,
    shadow: Option<&mut Arm>,
    tau: &Vector3<f64>,
    period: f64,
) -> Result<(), arm::ArmError> {
    if let Some(s) = shadow {
        *s = plant.clone();
        std::hint::black_box(s.counted_step(tau, period))?;
    }
    plant.counted_step(tau, period)
}

/// The probe on a robot's own arm and law: one warm-up trial of its
/// trajectory, then `steps` counted steps of `kind`. The counted steps are
/// the arm's and the law's own ([`CountedStep`], [`CountedTick`]), compiled
/// in their crates, so bench's layout cannot move the count.
fn probe_robot(cfg: &loop_core::Config, kind: StepKind, steps: u64) -> anyhow::Result<()> {
    let noilc = kind == StepKind::NoilcController;
    let urdf = match cfg.robot.read()? {
        Robot::ClosedFormPuma3 if noilc => {
            return probe_noilc(cfg, steps, 0, Arm::new(&cfg.model), ClosedFormPuma3)
        }
        Robot::ClosedFormPuma3 => {
            return probe_on(cfg, kind, steps, Arm::new(&cfg.model), ClosedFormPuma3)
        }
        Robot::Urdf(urdf) => urdf,
    };
    let joints = urdf.chain.len();
    loop_core::with_joint_count!(joints, N => {
        let (plant, model) = (urdf.arm::<N>(&cfg.model)?, urdf.law_model::<N>()?);
        match noilc {
            true => probe_noilc::<N, _, _>(cfg, steps, 0, plant, model),
            false => probe_on::<N, _, _>(cfg, kind, steps, plant, model),
        }
    }, _ => Err(loop_core::robot::RobotError::TooManyJoints(joints).into()))
}

/// [`probe_robot`] on `plant` and a law over `model`, of `N` joints.
fn probe_on<const N: usize, A, M>(
    cfg: &loop_core::Config,
    kind: StepKind,
    steps: u64,
    mut plant: A,
    model: M,
) -> anyhow::Result<()>
where
    A: SimulatedArm<N> + CountedStep<N>,
    M: LawModel<N>,
    DoIlc<N, M>: CountedTick<N>,
{
    let ticks = cfg.ticks_per_trial() as u64;
    let task = LawTask::<N>::of(cfg);
    let mut law = DoIlc::with_model(model, task, LearningMemory::new(ticks as usize));
    let period = cfg.period_s();
    for i in 0..ticks + steps {
        let n = (i % ticks) as usize;
        if n == 0 {
            let start = task.trajectory.at(0.0);
            plant.reset(start.q, start.qd);
        }
        let counted = i >= ticks;
        let s = *plant.state();
        let (q, qd) = (s.q.into(), s.qd.into());
        let tau = match counted && kind == StepKind::Controller {
            true => icount_controller_step_of(&mut law, n, &q, &qd),
            false => std::hint::black_box(law_step(&mut law, n, &q, &qd)),
        };
        match counted && kind == StepKind::Plant {
            true => icount_plant_step_of(&mut plant, &tau, period),
            false => plant.step(&tau, period),
        }
        .map_err(|e| anyhow::anyhow!("the plant refused a step: {e:?}"))?;
    }
    Ok(())
}

/// The probe of the norm-optimal law's real-time tick on `plant`: one
/// warm-up trial, then `steps` counted ticks ([`CountedTick`], compiled in
/// the law's crate), with a shadow law's tick every 100/P under the fault.
/// The feedforward stays zero: the tick's arithmetic does not depend on
/// its value.
fn probe_noilc<const N: usize, A, M>(
    cfg: &loop_core::Config,
    steps: u64,
    fault_extra_percent: u32,
    mut plant: A,
    model: M,
) -> anyhow::Result<()>
where
    A: SimulatedArm<N>,
    M: LawModel<N> + Clone,
    NormOptimal<N, M>: CountedTick<N>,
{
    let ticks = cfg.ticks_per_trial() as u64;
    let memory = LearningMemory::new(ticks as usize);
    let setup = LawSetup {
        model,
        config: cfg,
        memory,
    };
    let mut law = NormOptimal::<N, M>::configure(setup)?;
    let mut shadow = law.clone();
    let every = match fault_extra_percent {
        0 => 0,
        p => (100 / u64::from(p)).max(1),
    };
    let start = LawTask::<N>::of(cfg).trajectory.at(0.0);
    let period = cfg.period_s();
    for i in 0..ticks + steps {
        let n = (i % ticks) as usize;
        if n == 0 {
            plant.reset(start.q, start.qd);
        }
        let s = *plant.state();
        let (q, qd) = (s.q.into(), s.qd.into());
        let extra = i >= ticks && every > 0 && (i - ticks).is_multiple_of(every);
        let tau = match i >= ticks {
            true => icount_noilc_step(&mut law, extra.then_some(&mut shadow), n, &q, &qd),
            false => std::hint::black_box(law.counted_tick(n, &q, &qd)),
        };
        plant
            .step(&tau, period)
            .map_err(|e| anyhow::anyhow!("the plant refused a step: {e:?}"))?;
    }
    Ok(())
}

/// Counted by callgrind: one real-time tick of the norm-optimal law (and
/// the shadow's, under the fault).
#[inline(never)]
fn icount_noilc_step<const N: usize, L: CountedTick<N>>(
    law: &mut L,
    shadow: Option<&mut L>,
    n: usize,
    q: &[f64; N],
    qd: &[f64; N],
) -> SVector<f64, N> {
    if let Some(s) = shadow {
        std::hint::black_box(s.counted_tick(n, q, qd));
    }
    law.counted_tick(n, q, qd)
}

#[inline(always)]
fn law_step<const N: usize, M: LawModel<N>>(
    law: &mut DoIlc<N, M>,
    n: usize,
    q: &[f64; N],
    qd: &[f64; N],
) -> SVector<f64, N> {
    let out = law.compute(n, q, qd);
    law.learn(n, &out.z);
    out.tau
}

/// Counted by callgrind: one controller step of a robot's law.
#[inline(never)]
fn icount_controller_step_of<const N: usize, L: CountedTick<N>>(
    law: &mut L,
    n: usize,
    q: &[f64; N],
    qd: &[f64; N],
) -> SVector<f64, N> {
    law.counted_tick(n, q, qd)
}

/// Counted by callgrind: one plant step of a robot's arm.
#[inline(never)]
fn icount_plant_step_of<const N: usize, A: CountedStep<N>>(
    plant: &mut A,
    tau: &SVector<f64, N>,
    period: f64,
) -> Result<(), arm::ArmError<N>> {
    plant.counted_step(tau, period)
}

/// Runs `bench icount`: the probe, or both counts and a table.
pub fn run(args: &IcountArgs) -> anyhow::Result<u8> {
    match (args.probe, &args.robot) {
        (Some(kind), None) => {
            probe(kind, args.steps, args.fault_extra_percent)?;
            return Ok(0);
        }
        (Some(kind), Some(robot)) => {
            let cfg =
                loop_core::Config::load(Some(&loop_platform::cli::robot_config(robot)?), &[])?;
            probe_robot(&cfg, kind, args.steps)?;
            return Ok(0);
        }
        (None, _) => {}
    }
    let scratch = std::env::temp_dir().join(format!("bench-icount-{}", std::process::id()));
    std::fs::create_dir_all(&scratch)?;
    let counts: Result<Vec<_>, _> = StepKind::ALL
        .iter()
        .map(|&k| {
            let robot = args.robot.as_deref();
            measure_robot(k, args.steps, args.fault_extra_percent, robot, &scratch)
        })
        .collect();
    let _ = std::fs::remove_dir_all(&scratch);
    let counts = counts?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&counts)?);
    } else {
        println!("{:<22} {:>8} {:>16}", "step", "steps", "instructions/step");
        for c in &counts {
            println!("{:<22} {:>8} {:>16.1}", c.kind.name(), c.steps, c.per_step);
        }
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_callgrind_totals() {
        let text = "version: 1\ncreator: callgrind-3.19.0\nevents: Ir\nsummary: 1234\n\nfn=x\n1 1234\ntotals: 1234\n";
        assert_eq!(totals(text), Some(1234));
        assert_eq!(totals("events: Ir\n"), None);
    }
}
