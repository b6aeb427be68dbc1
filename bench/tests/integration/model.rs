//! `bench model`: a URDF's dynamics at one state, as JSON equal to the
//! library's, as a table, and its refusals with exit 2.

use crate::support::{bench, bench_status, repo};
use arm::chain::Chain;

fn rig() -> String {
    repo()
        .join("arm/tests/oracle/rig.urdf")
        .display()
        .to_string()
}

#[test]
fn model_json_is_the_librarys_dynamics_and_its_qdd_solves_the_equation() {
    let _guard = crate::support::shared();
    let (q, qd, tau) = (
        [0.1, 0.05, -1.0, 0.4],
        [0.5, -0.1, 2.0, 0.0],
        [1.0, 2.0, 3.0, 4.0],
    );
    let list = |v: &[f64]| v.iter().map(f64::to_string).collect::<Vec<_>>().join(",");
    let out = bench()
        .args([
            "model",
            "--urdf",
            &rig(),
            "--json",
            "--q",
            &list(&q),
            "--qd",
            &list(&qd),
        ])
        .args(["--tau", &list(&tau), "--armature", "0.01,0,0,0.002"])
        .output()
        .unwrap();
    crate::support::assert_succeeded(&out);
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let chain = Chain::from_urdf(&std::fs::read_to_string(rig()).unwrap(), None, None).unwrap();
    let want =
        bench::product::model::evaluate(chain, &[0.01, 0.0, 0.0, 0.002], &q, &qd, Some(&tau));
    assert_eq!(got, serde_json::to_value(&want).unwrap());
    assert_eq!(
        got["joints"],
        serde_json::json!(["swivel", "slide", "spin", "wrist"])
    );
    // M q̈ + bias = τ, and M is symmetric.
    let m = &want.mass_matrix;
    let qdd = want.qdd.as_ref().unwrap();
    for i in 0..4 {
        let lhs: f64 = (0..4).map(|k| m[i][k] * qdd[k]).sum::<f64>() + want.bias[i];
        assert!((lhs - tau[i]).abs() < 1e-9, "row {i}: {lhs} != {}", tau[i]);
        for k in 0..4 {
            assert_eq!(m[i][k], m[k][i]);
        }
    }
    // Without --tau there is no qdd; the table names the limits.
    let table = bench()
        .args(["model", "--urdf", &rig(), "--q", "0,0,0,0"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(table.status.success());
    assert!(
        text.contains("chain from `ground` to `hand`: 4 moving joints"),
        "{text}"
    );
    assert!(
        text.contains("[-0.200, 0.300]") && text.contains("continuous"),
        "{text}"
    );
}

#[test]
fn model_refuses_a_wrong_vector_or_chain_with_exit_2_naming_it() {
    let _guard = crate::support::shared();
    let rig = rig();
    let (code, err) = bench_status(&["model", "--urdf", &rig, "--q", "0.1,0.2"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(
            "`--q 0.1,0.2` is malformed: 2 values for 4 joints (swivel, slide, spin, wrist)"
        ),
        "{err}"
    );
    let (code, err) = bench_status(&[
        "model", "--urdf", &rig, "--q", "0,0,0,0", "--tip", "nowhere",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("no link `nowhere` in the URDF"), "{err}");
    let dir = std::env::temp_dir().join(format!("pz-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mimic = dir.join("mimic.urdf");
    let text = std::fs::read_to_string(&rig).unwrap().replace(
        "<axis xyz=\"0 1 0\"/>",
        "<axis xyz=\"0 1 0\"/><mimic joint=\"swivel\"/>",
    );
    std::fs::write(&mimic, text).unwrap();
    let (code, err) = bench_status(&["model", "--urdf", mimic.to_str().unwrap(), "--q", "0,0,0,0"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("joint `wrist` is a mimic joint"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
