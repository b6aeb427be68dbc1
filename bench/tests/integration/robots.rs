//! A robot from its URDF in the real-time loop: the `plant` and
//! `controller` processes of any joint count, learning, allocating nothing
//! on their real-time threads, and refusing a peer of another robot.

use crate::support::bench;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};

/// The PUMA-3 URDF shipped in `robots/`.
fn puma_urdf() -> String {
    crate::support::repo()
        .join("robots/puma560-3/puma560-3.urdf")
        .display()
        .to_string()
}

/// The `--set`s of a robot: the URDF PUMA-3, whole or cut at `tip`, with
/// every per-joint key given for its joint count.
fn robot_sets(joints: usize, tip: &str) -> Vec<String> {
    let armature = [1.1408, 4.7543, 0.8624];
    let per_joint = |key: &str, values: &[f64]| {
        let v: Vec<String> = values[..joints].iter().map(|x| format!("{x:?}")).collect();
        format!("{key}=[{}]", v.join(", "))
    };
    let pi = std::f64::consts::PI;
    vec![
        format!("robot.urdf={:?}", puma_urdf()),
        format!("robot.tip={tip:?}"),
        per_joint("robot.armature", &armature),
        per_joint("trajectory.amplitude", &[2.0, 0.2, pi / 4.0]),
        per_joint("trajectory.offset", &[pi, 1.0, pi]),
        per_joint("model.coulomb", &[100.0; 3]),
        per_joint("model.viscous", &[30.0; 3]),
        per_joint("model.stiction-limit", &[100.0; 3]),
        per_joint("controller.eta", &[4.0; 3]),
        per_joint("controller.kv", &[27.0; 3]),
        per_joint("controller.kp", &[675.0; 3]),
        per_joint("plant.brake-gain", &[50.0; 3]),
        per_joint("plant.torque-limit", &[2000.0; 3]),
    ]
}

/// One loop's processes, in a folder of their own.
struct Run {
    dir: PathBuf,
    sets: Vec<String>,
    /// `--config`, when the robot comes from a file.
    config: Option<PathBuf>,
}

impl Run {
    fn new(name: &str, trials: u32, robot: Vec<String>) -> Run {
        let dir = std::env::temp_dir().join(format!("puma-robots-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut sets = vec![
            format!("services.prefix=rob-{}-{name}", std::process::id()),
            format!("task.trials={trials}"),
            "task.trial-seconds=1.0".into(),
            // A VM stall of either process is ridden out, not a lost peer.
            "controller.watchdog-ms=1000".into(),
            "plant.peer-lost-misses=2000".into(),
        ];
        sets.extend(robot);
        Run {
            dir,
            sets,
            config: None,
        }
    }

    fn spawn(&self, role: &str, sets: &[String]) -> Child {
        let report = self.dir.join(format!("{role}.json"));
        let mut cmd = bench();
        cmd.arg(role);
        if let Some(c) = &self.config {
            cmd.arg("--config").arg(c);
        }
        for s in sets {
            cmd.args(["--set", s]);
        }
        if role == "controller" {
            cmd.arg("--checkpoint")
                .arg(self.dir.join("checkpoint.json"));
        }
        cmd.arg("--stats-out")
            .arg(&report)
            .args(["--connect-timeout", "20"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    /// Runs plant and controller to the end of the run: both exit 0 and
    /// neither real-time thread allocated. Their reports.
    #[track_caller]
    fn to_the_end(&self, what: &str) -> (Value, Value) {
        let plant = self.spawn("plant", &self.sets);
        let (cc, cerr) = finish(self.spawn("controller", &self.sets));
        let (pc, perr) = finish(plant);
        let codes = (pc, cc);
        assert_eq!(
            codes,
            (Some(0), Some(0)),
            "{what}: plant: {perr}\ncontroller: {cerr}"
        );
        let (p, c) = (self.json("plant"), self.json("controller"));
        no_allocations(what, &p, &c);
        (p, c)
    }

    fn json(&self, role: &str) -> Value {
        read_json(&self.dir.join(format!("{role}.json")))
    }
}

fn read_json(path: &Path) -> Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap()
}

fn finish(child: Child) -> (Option<i32>, String) {
    let out = child.wait_with_output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Neither real-time thread of a run (the plant's report `p`, the
/// controller's `c`) allocated, by project code or from the system.
#[track_caller]
fn no_allocations(run: &str, p: &Value, c: &Value) {
    for (side, r) in [("plant", p), ("controller", c)] {
        let a = &r["allocations"];
        assert_eq!(a["project_count"], 0, "{run}: {side} allocated: {a}");
        assert_eq!(
            a["system_count"], 0,
            "{run}: {side} reached the allocator: {a}"
        );
    }
}

/// A joint's max|e| by trial shows learning: some later trial is below
/// `factor` times trial 1. (Not every trial: a VM stall in a trial, booked
/// as misses, raises that trial's error.) A law that does not learn
/// repeats trial 1's error and fails this.
fn learned(by_trial: &[f64], factor: f64) -> bool {
    let best_later = by_trial[1..].iter().fold(f64::INFINITY, |m, &x| m.min(x));
    best_later < factor * by_trial[0]
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The PUMA-3's URDF, whole (3 joints, the generic dynamics) and cut at
/// link 2 (2 joints): each runs 5 trials in real time, answers every tick
/// it can, allocates nothing on either real-time thread, and its learning
/// brings every joint's max|e| below 0.8 of trial 1's ([`learned`]).
#[test]
fn a_urdf_arm_of_two_or_three_joints_closes_the_loop_and_learns() {
    let _serial = crate::support::exclusive();
    for (joints, tip) in [(3, ""), (2, "link2")] {
        let run = Run::new(&format!("learn{joints}"), 5, robot_sets(joints, tip));
        let (p, c) = run.to_the_end(&format!("{joints} joints"));
        let u = |v: &Value| v.as_u64().unwrap();
        assert_eq!(u(&p["answered"]) + u(&p["missed"]), u(&p["trial_ticks"]));
        assert_eq!(u(&p["trial_ticks"]), 5 * 1000);
        let trials = c["trials"].as_array().unwrap();
        assert_eq!(trials.len(), 5);
        let max_e: Vec<Vec<f64>> = trials.iter().map(|t| numbers(&t["max_abs_e"])).collect();
        for (k, e) in max_e.iter().enumerate() {
            assert_eq!(e.len(), joints, "trial {}: {e:?}", k + 1);
        }
        for j in 0..joints {
            let by_trial: Vec<f64> = max_e.iter().map(|e| e[j]).collect();
            assert!(
                learned(&by_trial, 0.8),
                "{joints} joints: joint {j} learned too little: {by_trial:?}"
            );
        }
    }
}

/// A controller of the closed-form PUMA-3 meets a plant of the URDF
/// PUMA-3 (same joint count, another model), then one of its 2-joint cut
/// (another sample size): both times it exits 5 at connect, naming both
/// robots and, for the cut, both joint counts.
#[test]
fn a_controller_of_another_robot_is_refused_at_connect_naming_both() {
    let _serial = crate::support::exclusive();
    for (joints, tip) in [(3, ""), (2, "link2")] {
        let run = Run::new(&format!("refuse{joints}"), 2, robot_sets(joints, tip));
        let plant = run.spawn("plant", &run.sets);
        let closed_form = run.sets[..3].to_vec();
        let (cc, cerr) = finish(run.spawn("controller", &closed_form));
        let _ = common::sys::send_signal(plant.id(), libc::SIGTERM);
        let _ = finish(plant);
        assert_eq!(cc, Some(5), "{cerr}");
        assert!(
            cerr.contains("robot: plant has puma560-3 urdf fnv1a64:")
                && cerr.contains("controller has puma560-3 closed form"),
            "{cerr}"
        );
        let counts = format!("joints: plant has {joints}, controller has 3");
        assert_eq!(cerr.contains(&counts), joints != 3, "{cerr}");
    }
}

/// Every robot shipped in `robots/` with its `robot.toml` (the double
/// pendulum, the UR5, the Panda), as a user starts it: the `plant` and
/// `controller` binaries with `--config` the robot's file. Each runs 3
/// trials in real time with no allocation on either real-time thread,
/// reports every joint, and learns on every joint ([`learned`]).
#[test]
fn every_shipped_robot_runs_in_real_time_from_its_config_and_learns() {
    let _serial = crate::support::exclusive();
    let robots = crate::support::repo().join("robots");
    let mut shipped: Vec<PathBuf> = std::fs::read_dir(&robots)
        .unwrap()
        .map(|e| e.unwrap().path().join("robot.toml"))
        .filter(|p| p.exists())
        .collect();
    shipped.sort();
    assert!(shipped.len() >= 3, "robots/ ships {shipped:?}");
    for config in shipped {
        let name = config
            .parent()
            .unwrap()
            .file_name()
            .unwrap()
            .to_str()
            .unwrap();
        let mut run = Run::new(&format!("ship-{name}"), 3, Vec::new());
        run.config = Some(config.clone());
        let (_, c) = run.to_the_end(name);
        let trials = c["trials"].as_array().unwrap();
        assert_eq!(trials.len(), 3, "{name}");
        let max_e: Vec<Vec<f64>> = trials.iter().map(|t| numbers(&t["max_abs_e"])).collect();
        let joints = max_e[0].len();
        assert!(joints >= 2, "{name}: {joints} joints");
        for j in 0..joints {
            let by_trial: Vec<f64> = max_e.iter().map(|e| e[j]).collect();
            assert!(
                learned(&by_trial, 1.0),
                "{name}: joint {j}'s max|e| never fell below trial 1's: {by_trial:?}"
            );
        }
    }
}
