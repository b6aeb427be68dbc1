//! The hardware seam for real: `bench run` with the mock behind the plant,
//! and with a driver that misbehaves in each of the ways docs/new-hardware.md
//! says the shell catches. Each run ends in the safe state, reported.

use crate::support::short_bench_run;
use bench_report::run::RunReport;
use std::path::PathBuf;
use std::process::Output;

fn run(name: &str, extra: &[&str]) -> (PathBuf, RunReport, Output) {
    let dir = std::env::temp_dir().join(format!("puma-hw-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let prefix = format!("hw-{}-{name}", std::process::id());
    let out = short_bench_run(&dir, &prefix)
        .args(extra)
        .output()
        .expect("bench run starts");
    let report = std::fs::read(dir.join("report.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_else(|| panic!("no report: {}", String::from_utf8_lossy(&out.stderr)));
    (dir, report, out)
}

#[test]
fn the_mock_hardware_closes_the_loop_and_equals_its_replay() {
    let _serial = crate::support::exclusive();
    let (_, r, out) = run("mock", &["--set", "plant.hardware=\"mock\""]);
    crate::support::assert_succeeded(&out);
    let p = r.plant.as_ref().unwrap();
    assert_eq!(p.driver.name, "mock");
    assert_eq!(p.driver.failure, None);
    assert_eq!((p.driver.reads, p.driver.writes), (p.ticks, p.ticks));
    assert_eq!(p.allocations.project_count, 0, "{:?}", p.allocations);
    assert_eq!(p.allocations.system_count, 0, "{:?}", p.allocations);
    let replay = r.replay.as_ref().expect("a mock run is replayed");
    assert!(replay.identical, "{replay:?}");
}

#[test]
fn the_command_following_mock_is_replayed_too() {
    let _serial = crate::support::exclusive();
    let (_, r, out) = run(
        "mock-command",
        &[
            "--set",
            "plant.hardware=\"mock\"",
            "--set",
            "plant.mock-follow=\"command\"",
        ],
    );
    crate::support::assert_succeeded(&out);
    let replay = r.replay.as_ref().expect("a mock run is replayed");
    assert!(replay.identical, "{replay:?}");
}

/// Each way a driver can fail, the call the report must name, and its words.
const MISBEHAVIOURS: [(&str, &str, &str); 4] = [
    ("activate", "activate", "activate at seq 0: activate failed"),
    (
        "read-error:300",
        "read",
        "read failed: injected: no answer from the bus",
    ),
    ("nan-state:300", "read", "a NaN or infinite state, refused"),
    ("write-block:300:3", "write", "past the limit of 2 periods"),
];

#[test]
fn a_misbehaving_driver_is_caught_counted_and_the_run_ends_safe_with_exit_7() {
    let _serial = crate::support::exclusive();
    for (fault, call, words) in MISBEHAVIOURS {
        let (dir, r, out) = run(&fault.replace(':', "-"), &["--fault-driver", fault]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(7), "{fault}: {stderr}");
        assert_eq!(r.exit_codes.plant, Some(7), "{fault}");
        // The controller was told, and left cleanly: no watchdog wait.
        assert_eq!(
            r.exit_codes.controller,
            Some(0),
            "{fault}: {:?}",
            r.exit_codes
        );
        let p = r.plant.as_ref().unwrap();
        assert_eq!(
            p.exit,
            loop_core::cycle::PlantExit::HardwareFailed,
            "{fault}"
        );
        let failure = p.driver.failure.as_deref().unwrap_or_default();
        assert!(failure.contains(words), "{fault}: {failure}");
        let named = p.driver.failed_call.map(|c| c.name());
        assert_eq!(named, Some(call), "{fault}");
        // No torque after the failure: the failed tick is the last.
        let tick = fault
            .split(':')
            .nth(1)
            .map_or(0, |n| n.parse::<u64>().unwrap());
        assert!(p.ticks <= tick, "{fault}: {} ticks", p.ticks);
        let log = std::fs::read_to_string(dir.join("plant.log")).unwrap();
        assert!(
            log.contains("plant: error: the hardware `sim` failed") && log.contains("(exit 7)"),
            "{fault}: {log}"
        );
        assert!(r.replay.is_none(), "{fault}: a failed run is not replayed");
    }
}
