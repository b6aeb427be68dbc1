//! `loop-bridge` as a user meets it: bad configuration and bad flags are
//! refused with the key (or flag), the value and the rule; an insecure
//! bridge says so before anything else. The bridge across real hosts is
//! tested in bench's integration binary (`cross_host::`).
#![forbid(unsafe_code)]

use std::process::Command;

fn bridge(args: &[&str]) -> (i32, String) {
    let prefix = format!("services.prefix=bridge-cli-{}", std::process::id());
    let out = Command::new(env!("CARGO_BIN_EXE_loop-bridge"))
        .args(args)
        .args(["--set", &prefix])
        .output()
        .expect("loop-bridge starts");
    let code = out.status.code().unwrap_or(-1);
    (code, String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn a_plain_tcp_endpoint_needs_insecure_said_explicitly() {
    let (code, err) = bridge(&[
        "plant-side",
        "--set",
        "bridge.connect=[\"tcp/127.0.0.1:7447\"]",
    ]);
    assert_eq!(code, 2, "{err}");
    for needle in [
        "bridge.connect",
        "tcp/127.0.0.1:7447",
        "bridge.insecure = true",
    ] {
        assert!(err.contains(needle), "{needle:?} missing: {err}");
    }
}

#[test]
fn an_insecure_bridge_warns_at_start_then_waits_for_its_plant() {
    let (code, err) = bridge(&[
        "plant-side",
        "--set",
        "bridge.insecure=true",
        "--set",
        "bridge.listen=[\"tcp/127.0.0.1:0\"]",
        "--wait-s",
        "0.3",
    ]);
    let warning = err.find("WARNING: bridge.insecure = true").expect(&err);
    let no_plant = err.find("no plant on service prefix").expect(&err);
    assert!(warning < no_plant, "the warning comes first: {err}");
    assert!(err.contains("no authentication and no encryption"), "{err}");
    assert_eq!(code, 3, "the peer never came: {err}");
}

#[test]
fn a_bridge_without_an_endpoint_or_with_a_bad_fault_is_refused() {
    let (code, err) = bridge(&["controller-side"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("bridge.connect") && err.contains("at least one endpoint"),
        "{err}"
    );
    let (code, err) = bridge(&[
        "controller-side",
        "--set",
        "bridge.insecure=true",
        "--set",
        "bridge.connect=[\"tcp/127.0.0.1:7447\"]",
        "--inject-loss",
        "1.5",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--inject-loss 1.5") && err.contains("[0, 1)"),
        "{err}"
    );
}
