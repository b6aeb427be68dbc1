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
        let _ = loop_platform::sys::send_signal(plant.id(), libc::SIGTERM);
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

/// The robots shipped in `robots/` with a `robot.toml`, by folder name.
fn shipped_robots() -> Vec<String> {
    let robots = crate::support::repo().join("robots");
    let mut shipped: Vec<String> = std::fs::read_dir(&robots)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("robot.toml").exists())
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    shipped.sort();
    assert!(shipped.len() >= 4, "robots/ ships {shipped:?}");
    shipped
}

/// max|e| by trial and joint in a `metrics.csv`.
fn max_e_by_trial(csv: &Path) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(csv).unwrap_or_else(|e| panic!("{}: {e}", csv.display()));
    let mut by_trial: Vec<Vec<f64>> = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let (trial, joint): (usize, usize) = (f[0].parse().unwrap(), f[1].parse().unwrap());
        if by_trial.len() < trial {
            by_trial.push(Vec::new());
        }
        assert_eq!(
            by_trial[trial - 1].len(),
            joint - 1,
            "{}: {line}",
            csv.display()
        );
        by_trial[trial - 1].push(f[2].parse().unwrap());
    }
    by_trial
}

/// Every joint's max|e| at the last trial is at most `fraction` of trial 1's.
#[track_caller]
fn learned_to(what: &str, by_trial: &[Vec<f64>], fraction: f64) {
    let (first, last) = (&by_trial[0], &by_trial[by_trial.len() - 1]);
    for (j, (a, b)) in first.iter().zip(last).enumerate() {
        assert!(
            *b <= fraction * a,
            "{what}: joint {} went from {a:.3e} to {b:.3e} in {} trials, more than {fraction} of trial 1's",
            j + 1,
            by_trial.len()
        );
    }
}

/// Every robot shipped in `robots/`, as a user runs it: `bench run
/// --robot NAME`. Each runs 3 trials in real time: both processes exit 0,
/// neither real-time thread allocates, the run equals its offline replay
/// to the last bit, the samples are recorded with one column per joint,
/// and every joint learns ([`learned`]).
#[test]
fn every_shipped_robot_runs_in_real_time_with_bench_run_and_replays_identically() {
    let _serial = crate::support::exclusive();
    for name in shipped_robots() {
        let dir =
            std::env::temp_dir().join(format!("puma-robots-{}-run-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let out = bench()
            .args([
                "run",
                "--robot",
                &name,
                "--trials",
                "3",
                "--trial-seconds",
                "1",
            ])
            .args(["--record", "csv", "--no-plots", "--out"])
            .arg(&dir)
            .args([
                "--set",
                &format!("services.prefix=rob-{}-{name}", std::process::id()),
            ])
            .args([
                "--set",
                "controller.watchdog-ms=1000",
                "--set",
                "plant.peer-lost-misses=2000",
            ])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{name}: {text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let r = read_json(&dir.join("report.json"));
        no_allocations(&name, &r["plant"], &r["controller"]);
        assert_eq!(r["replay"]["identical"], true, "{name}: {}", r["replay"]);
        assert_eq!(r["replay"]["trials_compared"], 3, "{name}");
        let max_e = max_e_by_trial(&dir.join("metrics.csv"));
        let joints = max_e[0].len();
        let header = std::fs::read_to_string(dir.join("samples-state.csv")).unwrap();
        let header = header.lines().next().unwrap();
        assert!(
            header.contains(&format!(",q{joints},qd1,"))
                && !header.contains(&format!(",q{},", joints + 1)),
            "{name}: {joints} joints, header {header}"
        );
        for j in 0..joints {
            let by_trial: Vec<f64> = max_e.iter().map(|e| e[j]).collect();
            assert!(
                learned(&by_trial, 1.0),
                "{name}: joint {j}'s max|e| never fell below trial 1's: {by_trial:?}"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// Every shipped robot, offline over 40 trials in both learning modes
/// (`bench offline --robot NAME`): every joint's max|e| at trial 40 is at
/// most a tenth of trial 1's. The PUMA-3 is the paper's experiment as
/// published (3 s trials of its trajectory, kept to the bit): its joint 2
/// ends at 0.124 of trial 1's, so its bound is 0.15.
#[test]
fn every_shipped_robot_learns_offline_to_a_tenth_in_40_trials_in_both_modes() {
    let _shared = crate::support::shared();
    for name in shipped_robots() {
        for mode in ["paper", "robust"] {
            let dir = std::env::temp_dir().join(format!(
                "puma-robots-{}-off-{name}-{mode}",
                std::process::id()
            ));
            let out = bench()
                .args([
                    "offline",
                    "--robot",
                    &name,
                    "--trials",
                    "40",
                    "--no-plots",
                    "--out",
                ])
                .arg(&dir)
                .args(["--set", &format!("controller.learning={mode}")])
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{name} {mode}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            let by_trial = max_e_by_trial(&dir.join("metrics.csv"));
            assert_eq!(by_trial.len(), 40, "{name} {mode}");
            let fraction = if name == "puma560-3" { 0.15 } else { 0.1 };
            learned_to(&format!("{name} ({mode})"), &by_trial, fraction);
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
}

/// `--robot` with a name that is no robot is a usage error (exit 2) that
/// names the flag and lists the robots there are.
#[test]
fn an_unknown_robot_is_refused_with_the_robots_there_are() {
    let (code, err) =
        crate::support::bench_status(&["offline", "--robot", "no-such-arm", "--trials", "1"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--robot") && err.contains("no-such-arm"),
        "{err}"
    );
    for name in shipped_robots() {
        assert!(err.contains(&name), "{name} not listed: {err}");
    }
}

/// docs/new-robot.md, followed literally: every `sh` block, in order, as
/// one script in an empty folder, with the binaries of this build on the
/// `PATH`. It adds the Unitree Z1 of example-robot-data (not in
/// `robots/`). Its offline run brings every joint to a tenth of trial 1's
/// max|e| in 40 trials, and its real-time run equals its replay.
#[test]
fn docs_new_robot_md_adds_a_fourth_robot_as_written() {
    let _serial = crate::support::exclusive();
    let has_data = std::process::Command::new("python3")
        .args(["-c", "import site, pathlib, sys; sys.exit(not (pathlib.Path(site.getsitepackages()[0]) / 'cmeel.prefix/share/example-robot-data/robots/z1_description').is_dir())"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_data {
        return crate::support::skip(
            "docs/new-robot.md needs example-robot-data (pip install example-robot-data==6.0.0)",
        );
    }
    let doc = std::fs::read_to_string(crate::support::repo().join("docs/new-robot.md")).unwrap();
    let blocks: Vec<&str> = doc
        .split("```sh\n")
        .skip(1)
        .map(|b| b.split("```").next().unwrap())
        .collect();
    assert!(
        blocks.len() >= 5,
        "docs/new-robot.md has {} sh blocks",
        blocks.len()
    );
    let dir = std::env::temp_dir().join(format!("puma-new-robot-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("steps.sh"), blocks.concat()).unwrap();
    let bins = crate::support::bins();
    for exe in ["bench", "plant", "controller"] {
        assert!(
            bins.join(exe).exists(),
            "{exe} is not built in {} (cargo build --release --workspace)",
            bins.display()
        );
    }
    let path = format!(
        "{}:{}",
        bins.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let out = std::process::Command::new("bash")
        .args(["-euo", "pipefail", "steps.sh"])
        .current_dir(&dir)
        .env("PATH", path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "docs/new-robot.md failed as written:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let by_trial = max_e_by_trial(&dir.join("out/z1-offline/metrics.csv"));
    assert_eq!((by_trial.len(), by_trial[0].len()), (40, 6));
    learned_to("the Z1 of docs/new-robot.md", &by_trial, 0.1);
    let r = read_json(&dir.join("out/z1-run/report.json"));
    assert_eq!(r["replay"]["identical"], true, "{}", r["replay"]);
    no_allocations("the Z1 of docs/new-robot.md", &r["plant"], &r["controller"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `bench scale --robots`: one row per robot with its joint count, each
/// figure measured (finite and positive): Pinocchio's `aba` beside ours
/// (CI has `pin`), the instruction counts (CI has valgrind), and the plot.
#[test]
fn bench_scale_sweeps_robots_beside_pinocchio() {
    let _serial = crate::support::exclusive();
    let dir = std::env::temp_dir().join(format!("puma-scale-robots-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = bench()
        .args([
            "scale",
            "--robots",
            "double-pendulum,ur5",
            "--trials",
            "1",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows = read_json(&dir.join("robots.json"));
    let rows = rows.as_array().unwrap();
    let joints: Vec<u64> = rows.iter().map(|r| r["joints"].as_u64().unwrap()).collect();
    assert_eq!(joints, [2, 6]);
    let has_pin = std::process::Command::new("python3")
        .args(["-c", "import pinocchio"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_pin {
        crate::support::skip("Pinocchio's column of bench scale --robots (pip install pin==4.1.0)");
    }
    let has_valgrind = std::process::Command::new("valgrind")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_valgrind {
        crate::support::skip(
            "the instruction counts of bench scale --robots (apt-get install valgrind)",
        );
    }
    for r in rows {
        let mut keys = vec![
            "forward_ns",
            "plant_step_ns",
            "controller_tick_ns",
            "state_to_torque_p50_ns",
            "plant_exec_p99_ns",
        ];
        if has_pin {
            keys.push("pinocchio_aba_ns");
        }
        if has_valgrind {
            keys.extend(["plant_step_instructions", "controller_tick_instructions"]);
        }
        for k in keys {
            let v = r[k].as_f64().unwrap_or(f64::NAN);
            assert!(v.is_finite() && v > 0.0, "{k} = {} in {r}", r[k]);
        }
    }
    assert!(dir.join("robots.png").metadata().unwrap().len() > 10_000);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `bench scale --robot NAME`: the rate and loop sweeps run the robot's
/// loop at its joint count. Each cell keeps the trial's ticks at its rate,
/// equals its replay, and is the fold of its loops' own reports; the
/// offline check, which is the closed form's theorem, says it is skipped.
#[test]
fn bench_scale_runs_a_urdf_robots_rate_and_loop_sweeps() {
    use bench::lab::scale::{cell_figures, LoopOutcome};
    use bench_report::scale::{ScaleReport, Sweep};
    let _serial = crate::support::exclusive();
    let dir = std::env::temp_dir().join(format!("puma-scale-robot-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = bench()
        .args([
            "scale",
            "--robot",
            "double-pendulum",
            "--rates",
            "1000,2000",
        ])
        .args(["--waits", "event", "--placements", "split", "--loops", "2"])
        .args(["--trials", "1", "--floor-seconds", "0.2", "--out"])
        .arg(&dir)
        .args([
            "--set",
            &format!("services.prefix=scr-{}", std::process::id()),
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(stderr.contains("offline: skipped"), "{stderr}");
    let r: ScaleReport =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    assert!(r.offline.is_empty());
    let ticks_per_trial = r.config.ticks_per_trial() as u64;
    let cells: Vec<(Sweep, u64, u32)> = r
        .cells
        .iter()
        .map(|c| (c.sweep, c.rate_hz, c.loops))
        .collect();
    assert_eq!(
        cells,
        [
            (Sweep::Rate, 1000, 1),
            (Sweep::Rate, 2000, 1),
            (Sweep::Loops, 1000, 2)
        ]
    );
    for c in &r.cells {
        assert_eq!(
            c.figures.ticks,
            ticks_per_trial * u64::from(c.loops),
            "{c:?}"
        );
        assert!(c.figures.replay_identical, "{c:?}");
        assert_eq!(c.figures.loops_completed, c.loops);
        let outcomes: Vec<LoopOutcome> = c
            .seats
            .iter()
            .map(|s| {
                let t = std::fs::read_to_string(dir.join(&s.dir).join("report.json")).unwrap();
                let run: bench_report::run::RunReport<2> = serde_json::from_str(&t).unwrap();
                assert_eq!(run.trials[0].max_abs_e.len(), 2);
                LoopOutcome::of(&run)
            })
            .collect();
        assert_eq!(
            cell_figures(&outcomes),
            c.figures,
            "the cell is the fold of its loops"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `bench jitter --robot NAME`: the robot's loop beside the floors measured
/// in the same run, its report of the robot's joint count, its replay
/// identical; and the gate's side (`bench gate-side`, what `bench ci
/// --against` runs on each build) on a 6-joint arm. `bench ci` without
/// `--against` has only the PUMA-3's baselines, and says so.
#[test]
fn bench_jitter_and_the_gates_side_run_a_urdf_robot() {
    use bench_report::jitter::JitterReport;
    use bench_report::side::SideReport;
    let _serial = crate::support::exclusive();
    let base = std::env::temp_dir().join(format!("puma-jitter-robot-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let prefix = format!("services.prefix=jr-{}", std::process::id());
    let jitter = base.join("jitter");
    let out = bench()
        .args(["jitter", "--robot", "double-pendulum", "--duration", "2"])
        .args([
            "--floor-seconds",
            "0.5",
            "--placement",
            "split",
            "--set",
            &prefix,
        ])
        .arg("--out")
        .arg(&jitter)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let r: JitterReport<2> =
        serde_json::from_str(&std::fs::read_to_string(jitter.join("report.json")).unwrap())
            .expect("a jitter report of 2 joints");
    assert!(
        r.run.replay.as_ref().is_some_and(|x| x.identical),
        "{:?}",
        r.run.replay
    );
    assert_eq!(r.run.trials.len(), 2, "2 s of 1 s trials");
    assert!(r.pingpong.summary.count > 0 && r.floor.summary.count > 0);
    assert!(r.ratios.state_to_torque_p50_over_pingpong.is_finite());
    assert!(r.ratios.plant_wake_p99_over_floor.is_finite());
    let side = base.join("side");
    let out = bench()
        .args(["gate-side", "--robot", "ur5", "--seconds", "3"])
        .args([
            "--plant-cpu",
            "1",
            "--controller-cpu",
            "0",
            "--set",
            &prefix,
        ])
        .arg("--out")
        .arg(&side)
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: SideReport =
        serde_json::from_str(&std::fs::read_to_string(side.join("side.json")).unwrap()).unwrap();
    assert_eq!(s.outcome.replay_identical, Some(true), "{:?}", s.outcome);
    assert_eq!(s.outcome.exit_codes.plant, Some(0));
    assert!(!s.figures.is_empty());
    // The first of the UR5's three 1 s trials warms up; the rest are counted.
    for h in &s.hygiene {
        assert!(h.cycles >= 1000, "{h:?}");
        assert_eq!(h.project_allocations, 0, "{h:?}");
    }
    let out = bench()
        .args(["ci", "--robot", "ur5", "--no-icount"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("the committed baselines are the closed-form PUMA-3 loop's"),
        "{err}"
    );
    assert!(err.contains("--against REV"), "{err}");
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn the_pd_law_runs_a_urdf_arm_every_trial_as_do_ilcs_first() {
    let dir = std::env::temp_dir().join(format!("puma-robots-pd-{}", std::process::id()));
    let trials = |law: &str, n: &str| -> Vec<Value> {
        let out = dir.join(law);
        let o = bench()
            .args([
                "offline",
                "--robot",
                "ur5",
                "--trials",
                n,
                "--trial-seconds",
                "1",
            ])
            .args(["--no-plots", "--set", &format!("controller.law={law}")])
            .args(["--out", out.to_str().unwrap()])
            .output()
            .expect("bench offline starts");
        crate::support::assert_succeeded(&o);
        let r: Value =
            serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
        r["trials"].as_array().unwrap().clone()
    };
    let (pd, doilc) = (trials("pd", "3"), trials("do-ilc", "2"));
    for t in &pd {
        for key in ["max_abs_e", "rms_e", "max_abs_ed"] {
            assert_eq!(t[key], doilc[0][key], "trial {}: {key}", t["trial"]);
        }
    }
    assert_eq!(pd[0]["max_abs_e"].as_array().unwrap().len(), 6);
    assert_ne!(
        doilc[1]["max_abs_e"], pd[1]["max_abs_e"],
        "DO-ILC learns, pd does not"
    );
    let _ = std::fs::remove_dir_all(dir);
}
