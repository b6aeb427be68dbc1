//! `bench scale --robots`: what the loop costs as the joint count grows.
//! For each robot: one forward-dynamics call (ours, and Pinocchio's `aba`
//! on the same URDF when `pin` is installed), the plant's step and the
//! law's tick offline along the robot's own trajectory (time, and
//! instructions under callgrind), and a short
//! real-time run's state-to-torque latency and plant step.

use crate::product::run::run_loop_processes_of;
use anyhow::Context;
use arm::any_arm::LawModel;
use arm::SimulatedArm;
use bench_report::files as report;
use bench_report::icount::StepKind;
use bench_report::plots::{draw_grid, Panel, Series, PALETTE};
use ilc::law::LawTask;
use ilc::{DoIlc, LearningMemory};
use loop_core::robot::{on_arm, OnArm, Robot};
use loop_core::Config;
use loop_stats::Summary;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// One robot's figures.
#[derive(Debug, Clone, Serialize)]
pub struct RobotCost {
    /// The robot's folder name.
    pub robot: String,
    /// Its moving joints.
    pub joints: usize,
    /// Our forward dynamics, one call (ns; URDF robots).
    pub forward_ns: Option<f64>,
    /// Pinocchio's `aba` through Python, one call less a trivial call (ns).
    pub pinocchio_aba_ns: Option<f64>,
    /// The plant's step offline, median (ns).
    pub plant_step_ns: f64,
    /// The law's tick offline (compute and learn), median (ns).
    pub controller_tick_ns: f64,
    /// Instructions of one plant step, under callgrind (`bench icount
    /// --robot`; None without valgrind).
    pub plant_step_instructions: Option<f64>,
    /// Instructions of one law tick, the same way.
    pub controller_tick_instructions: Option<f64>,
    /// State-to-torque latency of the real-time run, p50 (ns).
    pub state_to_torque_p50_ns: u64,
    /// The real-time plant step, p50 and p99 (ns).
    pub plant_exec_p50_ns: u64,
    /// p99 of the same.
    pub plant_exec_p99_ns: u64,
    /// Ticks of the real-time run that missed their deadline.
    pub misses: u64,
}

/// Runs the robot sweep of `bench scale` into `dir`; returns the exit code.
pub fn run(robots: &[String], trials: u32, plots: bool, dir: &Path) -> anyhow::Result<u8> {
    let mut costs = Vec::new();
    for (k, name) in robots.iter().enumerate() {
        eprintln!("robot {}/{}: {name}", k + 1, robots.len());
        let file = loop_platform::cli::robot_config(name)?;
        let sets = [
            format!("task.trials={trials}"),
            format!("services.prefix=scale-robots-{}-{k}", std::process::id()),
        ];
        let cfg = Config::load(Some(&file), &sets)?;
        costs.push(measure(name, &cfg, &dir.join(name)).with_context(|| name.clone())?);
    }
    print!("{}", table(&costs));
    loop_platform::fsutil::write_atomic(
        &dir.join("robots.json"),
        serde_json::to_string_pretty(&costs)?.as_bytes(),
    )?;
    if plots {
        plot(&dir.join("robots.png"), &costs)?;
    }
    println!("report: {}", dir.display());
    Ok(loop_transport::process::OK)
}

/// One robot's figures, offline and in real time.
fn measure(name: &str, cfg: &Config, dir: &Path) -> anyhow::Result<RobotCost> {
    let robot = cfg.robot.read()?;
    let (forward_ns, pinocchio_aba_ns) = match &robot {
        Robot::Urdf(u) => (Some(forward_ns(u)), pinocchio_aba_ns(cfg)),
        Robot::ClosedFormPuma3 => (None, None),
    };
    let (plant_step_ns, controller_tick_ns) = on_arm(cfg, Offline { cfg })??;
    let count = |kind| instructions(kind, name, dir);
    let (plant_step_instructions, controller_tick_instructions) =
        (count(StepKind::Plant), count(StepKind::Controller));
    report::prepare_out_dir(dir)?;
    let (latency, exec, misses) = on_arm(cfg, RealTime { cfg, dir })??;
    Ok(RobotCost {
        robot: name.into(),
        joints: robot.joints(),
        forward_ns,
        pinocchio_aba_ns,
        plant_step_ns,
        controller_tick_ns,
        plant_step_instructions,
        controller_tick_instructions,
        state_to_torque_p50_ns: latency.p50_ns,
        plant_exec_p50_ns: exec.p50_ns,
        plant_exec_p99_ns: exec.p99_ns,
        misses,
    })
}

/// Our forward dynamics, one call (ns): the best of 5 rounds of 20 000
/// calls over 64 states within the joint limits.
fn forward_ns(u: &loop_core::robot::UrdfRobot) -> f64 {
    let mut d = u.dynamics();
    let n = u.chain.len();
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut uniform = |lo: f64, hi: f64| {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((seed >> 11) as f64 / (1u64 << 53) as f64)
    };
    let states: Vec<[Vec<f64>; 3]> =
        (0..64)
            .map(|_| {
                let q = u.chain.joints.iter().map(|j| {
                    match j.lower.is_finite() && j.upper.is_finite() {
                        true => uniform(j.lower, j.upper),
                        false => uniform(-std::f64::consts::PI, std::f64::consts::PI),
                    }
                });
                let q: Vec<f64> = q.collect();
                let qd: Vec<f64> = (0..n).map(|_| uniform(-2.0, 2.0)).collect();
                let tau: Vec<f64> = (0..n).map(|_| uniform(-20.0, 20.0)).collect();
                [q, qd, tau]
            })
            .collect();
    let mut qdd = vec![0.0; n];
    let calls = 20_000;
    (0..5)
        .map(|_| {
            let t0 = Instant::now();
            for k in 0..calls {
                let [q, qd, tau] = &states[k % states.len()];
                d.forward(q, qd, tau, &mut qdd);
                std::hint::black_box(&qdd);
            }
            t0.elapsed().as_nanos() as f64 / calls as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// Instructions per step of `kind` on the robot `name`, 200 steps after a
/// warm-up trial (`bench icount --robot`); None, said on standard error,
/// when valgrind cannot count.
fn instructions(kind: StepKind, name: &str, dir: &Path) -> Option<f64> {
    let scratch = dir.with_extension("icount");
    let _ = std::fs::create_dir_all(&scratch);
    let counted = crate::lab::icount::measure_robot(kind, 200, 0, Some(name), &scratch);
    let _ = std::fs::remove_dir_all(&scratch);
    match counted {
        Ok(c) => Some(c.per_step),
        Err(e) => {
            eprintln!("note: {} instructions not counted: {e}", kind.name());
            None
        }
    }
}

/// Pinocchio's `aba` on the robot's URDF chain, less a trivial call (ns),
/// through `arm/tests/oracle/pinocchio_oracle.py --time-aba`; None (said
/// on standard error) when Python or `pin` is missing.
fn pinocchio_aba_ns(cfg: &Config) -> Option<f64> {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../arm/tests/oracle/pinocchio_oracle.py"
    );
    let mut cmd = std::process::Command::new("python3");
    cmd.arg(script)
        .arg(&cfg.robot.urdf)
        .args(["--time-aba", "20000"]);
    if !cfg.robot.tip.is_empty() {
        cmd.args(["--tip", &cfg.robot.tip]);
    }
    let out = cmd.output().ok().filter(|o| o.status.success());
    let value = out
        .and_then(|o| serde_json::from_slice::<serde_json::Value>(&o.stdout).ok())
        .and_then(|v| v["aba_minus_call_ns"].as_f64());
    if value.is_none() {
        eprintln!(
            "note: Pinocchio's aba not timed (python3 with pin is needed: pip install pin==4.1.0)"
        );
    }
    value
}

/// The plant's step and the law's tick offline, medians (ns), over one
/// trial of the robot's trajectory.
struct Offline<'a> {
    cfg: &'a Config,
}

impl OnArm for Offline<'_> {
    type Output = anyhow::Result<(f64, f64)>;

    fn run<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
        self,
        mut arm: A,
        model: M,
    ) -> anyhow::Result<(f64, f64)> {
        let (cfg, ticks) = (self.cfg, self.cfg.ticks_per_trial());
        let task = LawTask::<N>::of(cfg);
        let start = task.trajectory.at(0.0);
        let mut law = DoIlc::with_model(model, task, LearningMemory::new(ticks));
        arm.reset(start.q, start.qd);
        let (mut plant, mut ctrl) = (Vec::with_capacity(ticks), Vec::with_capacity(ticks));
        for n in 0..ticks {
            let s = *arm.state();
            let t0 = Instant::now();
            let out = law.compute(n, &s.q.into(), &s.qd.into());
            law.learn(n, &out.z);
            let t1 = Instant::now();
            arm.step(&out.tau, cfg.period_s())
                .map_err(|e| anyhow::anyhow!("the plant refused to integrate: {e:?}"))?;
            plant.push(t1.elapsed().as_nanos() as f64);
            ctrl.push((t1 - t0).as_nanos() as f64);
        }
        Ok((median(&mut plant), median(&mut ctrl)))
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// A short real-time run of the robot, both processes.
struct RealTime<'a> {
    cfg: &'a Config,
    dir: &'a Path,
}

impl OnArm for RealTime<'_> {
    type Output = anyhow::Result<(Summary, Summary, u64)>;

    /// The run's state-to-torque and plant-step summaries, and its misses.
    fn run<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
        self,
        arm: A,
        model: M,
    ) -> Self::Output {
        let extras = Default::default();
        let lr = run_loop_processes_of(self.cfg, self.dir, None, false, &extras, (arm, model))?;
        let r = &lr.report;
        let hist = |n: &str| {
            bench_report::run::histograms(r)
                .into_iter()
                .find(|h| h.name == n)
                .map(|h| h.summary)
                .with_context(|| format!("the run in {} has no {n} histogram", self.dir.display()))
        };
        let misses = r.plant.as_ref().map_or(0, |p| p.missed);
        Ok((
            hist("state_to_torque_latency")?,
            hist("plant_cycle_exec")?,
            misses,
        ))
    }
}

/// The figures as a table.
fn table(costs: &[RobotCost]) -> String {
    let us = |ns: f64| format!("{:.2}", ns / 1e3);
    let opt = |ns: Option<f64>| ns.map_or("-".into(), us);
    let instr = |i: Option<f64>| i.map_or("-".into(), |v| format!("{v:.0}"));
    let row = |cells: [String; 11]| {
        let [a, b, c, d, e, f, g, h, i, j, k] = cells;
        format!(
            "{a:<16} {b:>6} {c:>10} {d:>10} {e:>9} {f:>11} {g:>7} {h:>9} {i:>12} {j:>10} {k:>6}\n"
        )
    };
    let header = [
        "robot",
        "joints",
        "forward us",
        "pin aba us",
        "plant us",
        "plant instr",
        "law us",
        "law instr",
        "rt plant p99",
        "s2t p50 us",
        "misses",
    ];
    let mut s = row(header.map(String::from));
    for c in costs {
        s += &row([
            c.robot.clone(),
            c.joints.to_string(),
            opt(c.forward_ns),
            opt(c.pinocchio_aba_ns),
            us(c.plant_step_ns),
            instr(c.plant_step_instructions),
            us(c.controller_tick_ns),
            instr(c.controller_tick_instructions),
            us(c.plant_exec_p99_ns as f64),
            us(c.state_to_torque_p50_ns as f64),
            c.misses.to_string(),
        ]);
    }
    s
}

/// `robots.png`: each figure against the joint count.
fn plot(path: &Path, costs: &[RobotCost]) -> anyhow::Result<()> {
    let mut sorted = costs.to_vec();
    sorted.sort_by_key(|c| c.joints);
    let line = |f: &dyn Fn(&RobotCost) -> Option<f64>| -> Vec<(f64, f64)> {
        sorted
            .iter()
            .filter_map(|c| f(c).map(|v| (c.joints as f64, v / 1e3)))
            .collect()
    };
    let offline = [
        ("our forward dynamics", line(&|c| c.forward_ns)),
        ("Pinocchio aba (less a call)", line(&|c| c.pinocchio_aba_ns)),
        ("law tick", line(&|c| Some(c.controller_tick_ns))),
    ];
    let rt = [
        ("plant step, offline", line(&|c| Some(c.plant_step_ns))),
        (
            "plant step p99, real time",
            line(&|c| Some(c.plant_exec_p99_ns as f64)),
        ),
        (
            "state-to-torque p50",
            line(&|c| Some(c.state_to_torque_p50_ns as f64)),
        ),
    ];
    fn series<'a>(lines: &'a [(&'static str, Vec<(f64, f64)>)]) -> Vec<Series<'a>> {
        lines
            .iter()
            .enumerate()
            .map(|(k, (label, points))| Series {
                label,
                color: PALETTE[k],
                points,
                dashed: false,
            })
            .collect()
    }
    let panels = [
        Panel {
            title:
                "one call, offline (the closed-form PUMA-3 has no forward-dynamics call of its own)",
            x_label: "joints",
            y_label: "us",
            log_y: false,
            log_x: false,
            series: series(&offline),
        },
        Panel {
            title: "per tick (at 3 joints: the closed-form PUMA-3, when it is swept)",
            x_label: "joints",
            y_label: "us",
            log_y: false,
            log_x: false,
            series: series(&rt),
        },
    ];
    draw_grid(path, (1000, 1100), 2, 1, &panels)?;
    Ok(())
}
