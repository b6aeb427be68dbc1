//! `unit-run` on the command line: a unit it cannot read is refused with
//! exit code 1, naming the file, before anything starts. (The deployment
//! tests in bench run it on a staged installation.)
#![forbid(unsafe_code)]

use std::process::Command;

#[test]
fn a_unit_that_cannot_be_read_is_refused_by_name() {
    let root = std::env::temp_dir().join(format!("unit-run-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_unit-run"))
        .arg("--root")
        .arg(&root)
        .arg("--journal")
        .arg(root.join("journal"))
        .arg("no-such.service")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("no-such.service"), "{err}");
    assert!(err.starts_with("unit-run: error:"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}
