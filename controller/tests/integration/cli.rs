//! The standalone `controller` binary: same arguments as `bench controller`,
//! config errors exit 2 naming the key, a missing checkpoint under --resume exits 6.

use std::process::Command;

#[test]
fn help_config_errors_and_resume_without_checkpoint() {
    let out = Command::new(env!("CARGO_BIN_EXE_controller"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    for flag in [
        "--checkpoint",
        "--resume",
        "--resume-if-present",
        "--wait",
        "--metrics-out",
    ] {
        assert!(help.contains(flag), "{flag} in: {help}");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_controller"))
        .args(["--set", "controller.kv=[1,2]"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("controller.kv"));
    let ck = std::env::temp_dir().join(format!("no-such-checkpoint-{}.json", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_controller"))
        .args(["--resume", "--checkpoint", ck.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(6));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read it"));
}
