//! Every invalid configuration gets its own clear error and exit code 2.

use crate::support::bench_status as bench;

fn offline_with(set: &str) -> (i32, String) {
    let dir = std::env::temp_dir().join(format!("bench-cfg-{}", std::process::id()));
    bench(&[
        "offline",
        "--no-plots",
        "--out",
        dir.to_str().unwrap(),
        "--set",
        set,
    ])
}

#[track_caller]
fn expect_error(set: &str, needles: &[&str]) {
    let (code, err) = offline_with(set);
    assert_eq!(code, 2, "`{set}` should exit 2, stderr: {err}");
    for n in needles {
        assert!(err.contains(n), "`{set}`: stderr lacks {n:?}: {err}");
    }
}

#[test]
fn unknown_key() {
    let _serial = crate::support::shared();
    expect_error("task.trails=3", &["task.trails", "unknown field"]);
}

#[test]
fn wrong_type() {
    let _serial = crate::support::shared();
    expect_error(
        "task.period-us=\"fast\"",
        &["task.period-us", "invalid type"],
    );
}

#[test]
fn nan_gain() {
    let _serial = crate::support::shared();
    expect_error(
        "controller.kp=[675, nan, 675]",
        &["controller.kp[1]", "NaN", "finite"],
    );
}

#[test]
fn negative_gain() {
    let _serial = crate::support::shared();
    expect_error(
        "controller.eta=[4, 4, -4]",
        &["controller.eta[2]", "-4", "in [0, 1000000]"],
    );
}

/// Every per-joint key, given one value too few, one too many or none:
/// the error names the key, the values and the joint count.
#[test]
fn a_per_joint_vector_of_another_length_is_refused_by_name() {
    let _serial = crate::support::shared();
    let keys = [
        "trajectory.amplitude",
        "trajectory.offset",
        "model.coulomb",
        "model.viscous",
        "model.stiction-limit",
        "controller.eta",
        "controller.kv",
        "controller.kp",
        "plant.brake-gain",
        "plant.torque-limit",
    ];
    for key in keys {
        for (values, given) in [
            ("[1, 2]", "not 2"),
            ("[1, 2, 3, 4]", "not 4"),
            ("[]", "not 0"),
        ] {
            expect_error(
                &format!("{key}={values}"),
                &[
                    &format!("`{key}` = {values}"),
                    "one value per joint: 3",
                    given,
                ],
            );
        }
    }
}

#[test]
fn zero_period() {
    let _serial = crate::support::shared();
    expect_error("task.period-us=0", &["task.period-us", "= 0", "at least 1"]);
}

#[test]
fn trial_not_whole_number_of_periods() {
    let _serial = crate::support::shared();
    expect_error(
        "task.trial-seconds=0.0015",
        &["task.trial-seconds", "0.0015", "whole number of periods"],
    );
}

#[test]
fn zero_substeps() {
    let _serial = crate::support::shared();
    expect_error("model.substeps=0", &["model.substeps", "at least 1"]);
}

#[test]
fn deadline_longer_than_period() {
    let _serial = crate::support::shared();
    expect_error(
        "plant.deadline-us=1500",
        &[
            "plant.deadline-us",
            "1500",
            "must not exceed task.period-us",
        ],
    );
}

#[test]
fn missing_file() {
    let _serial = crate::support::shared();
    let (code, err) = bench(&["offline", "--config", "/nonexistent/puma.toml"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("/nonexistent/puma.toml") && err.contains("cannot read"),
        "{err}"
    );
}

#[test]
fn invalid_toml_file() {
    let _serial = crate::support::shared();
    let path = std::env::temp_dir().join(format!("bad-{}.toml", std::process::id()));
    std::fs::write(&path, "[task\nperiod-us = 1").unwrap();
    let (code, err) = bench(&["offline", "--config", path.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("not valid TOML"), "{err}");
}

#[test]
fn malformed_override() {
    let _serial = crate::support::shared();
    let (code, err) = offline_with("trials");
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("section.key=value"), "{err}");
}

#[test]
fn a_valid_short_run_exits_zero_and_writes_its_files() {
    let _serial = crate::support::shared();
    let dir = std::env::temp_dir().join(format!("bench-offline-ok-{}", std::process::id()));
    let (code, err) = bench(&[
        "offline",
        "--trials",
        "2",
        "--trial-seconds",
        "0.2",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 3);
    assert!(csv.starts_with("trial,joint,max_abs_e,rms_e,max_abs_ed\n"));
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["trials"].as_array().unwrap().len(), 2);
    assert_eq!(json["config"]["task"]["trials"], 2);
    for png in [
        "max_error_per_trial.png",
        "position.png",
        "velocity.png",
        "position_error.png",
    ] {
        let bytes = std::fs::read(dir.join(png)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{png}");
    }
}

#[test]
fn a_rate_with_no_whole_period_is_refused_before_anything_runs() {
    let _serial = crate::support::shared();
    let dir = std::env::temp_dir().join(format!("bench-rate-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_str().unwrap();
    for args in [
        vec!["offline", "--no-plots", "--rate", "3000", "--out", out],
        vec!["scale", "--rates", "1000,3000", "--out", out],
    ] {
        let (code, err) = bench(&args);
        assert_eq!(code, 2, "{args:?} should exit 2, stderr: {err}");
        for n in ["rate", "3000 Hz", "must divide 1 000 000"] {
            assert!(err.contains(n), "{args:?}: stderr lacks {n:?}: {err}");
        }
        assert!(
            !dir.exists(),
            "{args:?} wrote {} before refusing",
            dir.display()
        );
    }
}

/// `--set`s naming a URDF robot of `joints` joints, with every per-joint
/// key given `joints` values (the trajectory at rest at 0).
fn urdf_sets(urdf: &str, joints: usize) -> Vec<String> {
    let all = |key: &str, x: f64| format!("{key}=[{}]", vec![format!("{x:?}"); joints].join(", "));
    vec![
        format!("robot.urdf={urdf:?}"),
        all("trajectory.amplitude", 0.0),
        all("trajectory.offset", 0.0),
        all("model.coulomb", 1.0),
        all("model.viscous", 1.0),
        all("model.stiction-limit", 1.0),
        all("controller.eta", 4.0),
        all("controller.kv", 27.0),
        all("controller.kp", 675.0),
        all("plant.brake-gain", 10.0),
        all("plant.torque-limit", 100.0),
    ]
}

/// The controller with these `--set`s: it validates its configuration
/// before it looks for a plant, so a bad one exits 2 at once.
fn controller_with_all(sets: &[String]) -> (i32, String) {
    let mut args = vec!["controller", "--connect-timeout", "0.1"];
    for s in sets {
        args.extend(["--set", s.as_str()]);
    }
    bench(&args)
}

/// A robot whose URDF cannot be used is refused by the key that names
/// it: a missing file, an unknown tip, more than seven joints, per-joint
/// keys of the PUMA-3's length for a 4-joint rig, an armature of the
/// wrong length, gravity off, and a trajectory outside the URDF's
/// position and velocity limits (each naming the joint).
#[test]
fn a_urdf_robot_is_checked_against_its_chain_by_name() {
    let _serial = crate::support::shared();
    let rig = crate::support::repo().join("arm/tests/oracle/rig.urdf");
    let rig = rig.to_str().unwrap();
    let expect = |sets: Vec<String>, needles: &[&str]| {
        let (code, err) = controller_with_all(&sets);
        assert_eq!(code, 2, "{sets:?}: {err}");
        for n in needles {
            assert!(err.contains(n), "{sets:?}: stderr lacks {n:?}: {err}");
        }
    };
    expect(
        vec!["robot.urdf=\"/no/such/robot.urdf\"".into()],
        &["`robot.urdf` = \"/no/such/robot.urdf\"", "cannot read it"],
    );
    let rig_with = |extra: &str| {
        let mut sets = urdf_sets(rig, 4);
        sets.push(extra.into());
        sets
    };
    expect(
        rig_with("robot.tip=\"gripper\""),
        &["`robot.tip` = \"gripper\"", "no link `gripper`"],
    );
    let long = std::env::temp_dir().join(format!("eight-joints-{}.urdf", std::process::id()));
    std::fs::write(&long, chain_urdf(8)).unwrap();
    expect(
        urdf_sets(long.to_str().unwrap(), 8),
        &["8 moving joints; the loop is built for 1 to 7"],
    );
    expect(
        vec![format!("robot.urdf={rig:?}")],
        &[
            "`controller.kv` = [27, 27, 27]",
            "needs one value per joint: 4 for the robot (`rig` of robot.urdf), not 3",
        ],
    );
    expect(
        rig_with("robot.armature=[1, 2]"),
        &[
            "`robot.armature` = [1, 2]",
            "one value per joint (4) or none",
        ],
    );
    expect(
        rig_with("model.gravity=false"),
        &["`model.gravity` = false", "always has gravity"],
    );
    expect(
        rig_with("model.body-scale=0"),
        &["`model.body-scale` = 0", "from 0.1 to 10"],
    );
    expect(
        rig_with("trajectory.amplitude=[2.0, 0.5, 0.0, 0.0]"),
        &[
            "`trajectory.offset[1]` = 0 with amplitude 0.5",
            "joint `slide` in [-0.5, 0.5], outside its URDF limits [-0.2, 0.3]",
            "`trajectory.amplitude[0]` = 2",
            "moves joint `swivel` at up to 12.566",
            "over its URDF velocity limit 2",
        ],
    );
    std::fs::remove_file(&long).ok();
    // The robust-learning study is the closed-form PUMA-3's: it says so, by key.
    let mut args = vec!["study".to_string()];
    for s in urdf_sets(rig, 4) {
        args.extend(["--set".to_string(), s]);
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, err) = bench(&args);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("`robot.urdf`") && err.contains("measures the closed-form PUMA-3 loop"),
        "{err}"
    );
}

/// A chain of `n` revolute joints, each moving a 1 kg link.
fn chain_urdf(n: usize) -> String {
    let mut s = String::from("<robot name=\"long\"><link name=\"l0\"/>");
    for i in 1..=n {
        s += &format!(
            "<link name=\"l{i}\"><inertial><mass value=\"1\"/><inertia ixx=\"0.01\" ixy=\"0\" ixz=\"0\" iyy=\"0.01\" iyz=\"0\" izz=\"0.01\"/></inertial></link>\
             <joint name=\"j{i}\" type=\"continuous\"><parent link=\"l{}\"/><child link=\"l{i}\"/><origin xyz=\"0 0 0.1\"/><axis xyz=\"0 1 0\"/></joint>",
            i - 1
        );
    }
    s + "</robot>"
}
