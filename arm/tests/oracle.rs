//! The generic dynamics against an independent oracle: Pinocchio
//! (`tests/oracle/pinocchio_oracle.py`) on real robot descriptions from
//! example-robot-data and the PUMA-3 of `robots/`, at 1000 random states within the joint limits per
//! robot. M, the bias, G and forward dynamics must agree entry by entry
//! within 1e-9 of the largest entry of that quantity at that state; and a
//! 1 % error in one body's inertia must be caught.
//!
//! Needs python3 with `pin` and `example-robot-data` (`.ci/run` installs
//! them). Without them the test says SKIPPED, and fails when `CI` is set.

#![forbid(unsafe_code)]

use arm::chain::Chain;
use arm::dynamics::Dynamics;
use std::path::Path;
use std::process::Command;

const STATES: usize = 1000;
/// A rig with every joint kind the chain takes (tests/oracle/rig.urdf).
const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/oracle/rig.urdf");
/// The PUMA 560's first three links, AKB's data (robots/puma560-3).
const PUMA3: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../robots/puma560-3/puma560-3.urdf"
);
const TOLERANCE: f64 = 1e-9;

fn oracle_available() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import pinocchio, numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "the dynamics oracle needs python3 with pin and example-robot-data, and CI must run it"
        );
        eprintln!(
            "SKIPPED: the dynamics oracle (pip install pin example-robot-data) is not installed"
        );
    }
    ok
}

/// Pinocchio's results for `robot`, and its chain as arm reads it.
fn oracle(robot: &str, tip: Option<&str>) -> (serde_json::Value, Chain) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/oracle/pinocchio_oracle.py");
    let mut cmd = Command::new("python3");
    cmd.arg(script)
        .arg(robot)
        .args(["--states", &STATES.to_string()]);
    if let Some(t) = tip {
        cmd.args(["--tip", t]);
    }
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let urdf = std::fs::read_to_string(v["urdf"].as_str().unwrap()).unwrap();
    let chain = Chain::from_urdf(&urdf, None, tip).unwrap();
    (v, chain)
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .flat_map(|x| match x.as_array() {
            Some(row) => row.iter().map(|y| y.as_f64().unwrap()).collect(),
            None => vec![x.as_f64().unwrap()],
        })
        .collect()
}

/// The worst difference of `ours` from `theirs`, relative to the largest
/// entry of `theirs`.
fn relative(ours: &[f64], theirs: &[f64]) -> f64 {
    let scale = theirs.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-12);
    ours.iter()
        .zip(theirs)
        .map(|(a, b)| (a - b).abs() / scale)
        .fold(0.0, f64::max)
}

/// The worst relative difference per quantity over every state:
/// [mass matrix, bias, gravity, forward dynamics].
fn worst(v: &serde_json::Value, chain: Chain) -> [f64; 4] {
    let n = chain.len();
    let mut d = Dynamics::new(chain, &vec![0.0; n]);
    let (mut bias, mut g, mut qdd) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let mut out = [0.0f64; 4];
    for s in v["states"].as_array().unwrap() {
        let (q, qd, tau) = (floats(&s["q"]), floats(&s["qd"]), floats(&s["tau"]));
        let m: Vec<f64> = d.mass_matrix(&q).transpose().iter().copied().collect();
        d.bias(&q, &qd, &mut bias);
        d.gravity(&q, &mut g);
        d.forward(&q, &qd, &tau, &mut qdd);
        let got = [
            relative(&m, &floats(&s["mass_matrix"])),
            relative(&bias, &floats(&s["bias"])),
            relative(&g, &floats(&s["gravity"])),
            relative(&qdd, &floats(&s["qdd"])),
        ];
        for (o, x) in out.iter_mut().zip(got) {
            *o = o.max(x);
        }
    }
    out
}

#[test]
fn generic_dynamics_equal_pinocchio_on_real_arms_and_catch_a_1_percent_inertia_error() {
    if !oracle_available() {
        return;
    }
    for (robot, tip, joints) in [
        ("ur5", None, 6),
        ("panda", Some("panda_link8"), 7),
        ("double_pendulum", None, 2),
        (RIG, None, 4),
        (PUMA3, None, 3),
    ] {
        let (v, chain) = oracle(robot, tip);
        assert_eq!(v["states"].as_array().unwrap().len(), STATES);
        let names: Vec<&str> = chain.joints.iter().map(|j| j.name.as_str()).collect();
        let theirs: Vec<&str> = v["joints"]
            .as_array()
            .unwrap()
            .iter()
            .map(|j| j.as_str().unwrap())
            .collect();
        assert_eq!((names.len(), &names), (joints, &theirs), "{robot}");
        let w = worst(&v, chain.clone());
        eprintln!(
            "{robot}: worst relative difference M {:.1e}, bias {:.1e}, G {:.1e}, qdd {:.1e}",
            w[0], w[1], w[2], w[3]
        );
        assert!(w.iter().all(|x| *x <= TOLERANCE), "{robot}: {w:?}");
        // The comparison sees a 1 % error in the middle body's inertia.
        let mut wrong = chain;
        wrong.scale_body(joints / 2, 1.01);
        let w = worst(&v, wrong);
        assert!(
            w[0] > 100.0 * TOLERANCE && w[3] > 100.0 * TOLERANCE,
            "{robot}: a 1 % inertia error passed: {w:?}"
        );
    }
}
