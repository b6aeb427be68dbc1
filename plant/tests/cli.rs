//! The standalone `plant` binary: same arguments as `bench plant`, config
//! errors exit 2 naming the key.
#![forbid(unsafe_code)]

use std::process::Command;

#[test]
fn help_and_config_errors() {
    let out = Command::new(env!("CARGO_BIN_EXE_plant"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    for flag in [
        "--config",
        "--set",
        "--stats-out",
        "--strict",
        "--wait-for-controller",
    ] {
        assert!(help.contains(flag), "{flag} in: {help}");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_plant"))
        .args(["--set", "plant.fallback=coast"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("plant.fallback"));
}
