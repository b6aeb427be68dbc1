//! The outputs other tools read, read by those tools: the HDR histograms and
//! the interval log by HdrHistogram's Python package (`hdrh`), the MCAP
//! recording by the `mcap` package, the live view by a script, the trace
//! of a late tick by a reader of ftrace's text.
//!
//! The Python packages come from PyPI (`.ci/run` installs them). Without
//! them a test says SKIP loudly; under CI (`CI` set) it fails instead.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::support::bench;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("puma-out-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn prefix(name: &str) -> String {
    format!("out-{}-{name}", std::process::id())
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/py")
        .join(name)
}

/// True when `python3` can import `module`; otherwise SKIP (CI: fail).
fn python_with(module: &str, package: &str) -> bool {
    let ok = Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "python3 cannot import {module}: CI must install it (pip install {package}, as .ci/run does)"
        );
        eprintln!("SKIP: python3 cannot import {module} (pip install {package}); not checked");
    }
    ok
}

/// Runs a reader script of `tests/py` on a run folder, when python3 has
/// `module` (else SKIP, or in CI a failure); the script's FAIL fails the test.
fn check_with_python(module: &str, package: &str, script_name: &str, dir: &Path) {
    if !python_with(module, package) {
        return;
    }
    let o = Command::new("python3")
        .arg(script(script_name))
        .arg(dir)
        .output()
        .expect("python3 starts");
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{script_name}:\n{text}");
    eprintln!("{text}");
}

/// A short real run (2 trials of 0.5 s) into `dir`, recorded both ways.
fn short_run(name: &str, extra: &[&str]) -> (PathBuf, Value) {
    let dir = tmp(name);
    let o = crate::support::short_bench_run(&dir, &prefix(name))
        .args(["--record", "mcap,csv"])
        .args(extra)
        .output()
        .expect("bench run starts");
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let report = serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap();
    (dir, report)
}

#[test]
fn hdr_histograms_and_the_interval_log_read_in_hdrh_with_the_reports_percentiles() {
    let _serial = crate::support::exclusive();
    let (dir, report) = short_run("hdr", &[]);
    // Every histogram has its percentile distribution beside the report.
    for side in ["plant", "controller"] {
        for h in report[side]["histograms"].as_array().unwrap() {
            let name = h["name"].as_str().unwrap();
            let text = std::fs::read_to_string(dir.join(format!("{name}.hgrm"))).unwrap();
            let count = h["summary"]["count"].as_u64().unwrap();
            let total = format!("Total count    = {count:>12}]");
            assert!(text.contains(&total), "{name}.hgrm: {text}");
            // The last row is the maximum (us), at percentile 1, with every value counted.
            let last: Vec<&str> = text
                .lines()
                .rev()
                .find(|l| !l.starts_with('#') && !l.trim().is_empty())
                .unwrap()
                .split_whitespace()
                .collect();
            let max_us = h["summary"]["max_ns"].as_u64().unwrap() as f64 / 1e3;
            assert_eq!(last[0], format!("{max_us:.3}"), "{name}.hgrm: {text}");
            assert_eq!(last[1], "1.000000000000", "{name}.hgrm: {text}");
            assert_eq!(last[2], count.to_string(), "{name}.hgrm: {text}");
        }
    }
    assert!(dir.join("latency.hlog").exists());
    assert!(
        !dir.join("plant.hlog").exists(),
        "part logs are merged, then removed"
    );
    check_with_python("hdrh", "hdrhistogram", "hdr_interop.py", &dir);
}

#[test]
fn the_mcap_recording_reads_back_with_the_observers_counts_and_the_csvs_samples() {
    let _serial = crate::support::exclusive();
    let (dir, report) = short_run("mcap", &[]);
    assert!(report["observer"]["states_logged"].as_u64().unwrap() > 0);
    check_with_python("mcap", "mcap", "mcap_readback.py", &dir);
}

#[test]
fn every_report_says_where_and_by_what_it_was_measured() {
    let _serial = crate::support::exclusive();
    let (_, report) = short_run("provenance", &[]);
    let p = &report["provenance"];
    for key in [
        "host",
        "kernel_release",
        "kernel_version",
        "kernel_cmdline",
        "cpu_model",
        "preemption",
        "build",
        "started_utc",
    ] {
        let v = p[key].as_str().unwrap_or_default();
        assert!(!v.is_empty(), "provenance.{key} is empty: {p}");
    }
    assert!(p["cpus"].as_u64().unwrap() >= 1);
    let cmd: Vec<&str> = p["command_line"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(cmd.contains(&"run") && cmd.contains(&"--record"), "{cmd:?}");
    assert!(!p["doctor"].as_array().unwrap().is_empty());
    // isolated and nohz_full are present (empty when the kernel has none).
    assert!(p["isolated_cpus"].is_string() && p["nohz_full_cpus"].is_string());
    let offline = tmp("provenance-offline");
    let o = bench()
        .args([
            "offline",
            "--trials",
            "1",
            "--trial-seconds",
            "0.2",
            "--no-plots",
        ])
        .args(["--out", offline.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success());
    let r: Value =
        serde_json::from_slice(&std::fs::read(offline.join("report.json")).unwrap()).unwrap();
    assert!(!r["provenance"]["host"].as_str().unwrap().is_empty());
}

/// A run of 3 trials of 1 s into `dir`, started in the background.
fn spawn_run(name: &str, dir: &Path) -> std::process::Child {
    bench()
        .args(["run", "--trials", "3", "--trial-seconds", "1", "--no-plots"])
        .args(["--record", "none", "--out", dir.to_str().unwrap()])
        .args(["--set", &format!("services.prefix={}", prefix(name))])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("bench run starts")
}

fn read_report(dir: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn watch_once_json_reads_a_running_loop_without_changing_its_results() {
    let _serial = crate::support::exclusive();
    let dir = tmp("watched");
    let mut run = spawn_run("watched", &dir);
    let mut views = Vec::new();
    // Attach, read one snapshot, detach: three times over the run.
    for _ in 0..3 {
        let o = bench()
            .args(["watch", "--prefix", &prefix("watched"), "--once", "--json"])
            .args(["--timeout", "20"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        views.push(serde_json::from_slice::<Value>(&o.stdout).unwrap());
        std::thread::sleep(std::time::Duration::from_millis(700));
    }
    assert!(run.wait().unwrap().success());
    let watched = read_report(&dir);
    let misses_at_end = watched["plant"]["missed"].as_u64().unwrap();
    // The report's histograms hold every value the snapshots summarized.
    let summary = |name: &str| {
        watched["plant"]["histograms"]
            .as_array()
            .unwrap()
            .iter()
            .find(|h| h["name"] == name)
            .unwrap()["summary"]
            .clone()
    };
    let (wake_all, s2t_all) = (
        summary("plant_wake_latency"),
        summary("state_to_torque_latency"),
    );
    for v in &views {
        let n = |k: &str| v[k].as_u64().unwrap();
        assert!(n("snapshot") >= 1, "{v}");
        // One second of a 1 kHz loop: at most 1000 ticks, at most as many answered.
        assert!((1..=1000).contains(&n("ticks")), "{v}");
        assert!(n("answered") <= n("ticks"), "{v}");
        for l in ["wake", "state_to_torque"] {
            let f = |k: &str| v[l][k].as_f64().unwrap();
            assert!(
                f("p50_us") <= f("p99_us") && f("p99_us") <= f("max_us"),
                "{v}"
            );
        }
        assert!(v["wake"]["p50_us"].as_f64().unwrap() > 0.0, "{v}");
        for (l, all) in [("wake", &wake_all), ("state_to_torque", &s2t_all)] {
            let ns = |k: &str| (v[l][k].as_f64().unwrap() * 1e3).round() as u64;
            let (min, max) = (
                all["min_ns"].as_u64().unwrap(),
                all["max_ns"].as_u64().unwrap(),
            );
            assert!(
                ns("max_us") <= max && ns("p50_us") >= min,
                "{l}: {v} vs the run's {all}"
            );
        }
        assert!(n("misses") <= misses_at_end, "{v}");
        assert!(n("trial") <= 3, "{v}");
    }
    // The same run without a watcher.
    let alone_dir = tmp("alone");
    assert!(spawn_run("alone", &alone_dir).wait().unwrap().success());
    let alone = read_report(&alone_dir);
    for r in [&watched, &alone] {
        assert_eq!(r["replay"]["identical"], true, "{}", r["replay"]);
    }
    let csv = |d: &Path| std::fs::read_to_string(d.join("metrics.csv")).unwrap();
    if misses_at_end == 0 && alone["plant"]["missed"] == 0 {
        assert_eq!(
            csv(&dir),
            csv(&alone_dir),
            "same results with and without a watcher"
        );
    } else {
        eprintln!(
            "note: misses ({misses_at_end} watched, {} alone) make the two runs' metrics differ by design; each equals its own replay",
            alone["plant"]["missed"]
        );
    }
}

#[test]
fn break_us_traces_an_injected_late_wake_and_names_what_ran_before() {
    let _serial = crate::support::exclusive();
    if let Err(why) = loop_platform::ftrace::tracefs_root() {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI runs as root, where tracefs is available: {why}"
        );
        eprintln!("SKIP: --break-us not checked: {why}");
        return;
    }
    // A 5 ms stall before tick 200 of trial 1: at least that tick passes 2 ms.
    let (dir, report) = short_run("break", &["--break-us", "2000", "--fault-stall", "1:200:5"]);
    let t = &report["trace"];
    assert_eq!(t["limit_us"], 2000, "{t}");
    let hit = &report["plant"]["break_trace"]["hit"];
    assert!(hit["value_ns"].as_u64().unwrap() > 2_000_000, "{hit}");
    let trace = std::fs::read_to_string(dir.join("trace.txt")).unwrap();
    let mark = format!("puma-ilc break: seq {} ", hit["seq"]);
    assert!(trace.contains(&mark), "the mark {mark:?} is in the trace");
    assert!(trace.contains("sched_switch:"), "scheduler events were on");
    let s = &t["summary"];
    assert!(s["mark"].as_str().unwrap().contains(&mark), "{s}");
    assert!(!s["last_switches"].as_array().unwrap().is_empty(), "{s}");
    let text = std::fs::read_to_string(dir.join("trace-summary.txt")).unwrap();
    assert!(text.contains("the task that had the core before"), "{text}");
    // The private ftrace instance is gone.
    let instances = loop_platform::ftrace::tracefs_root()
        .unwrap()
        .join("instances");
    let left: Vec<_> = std::fs::read_dir(instances)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("puma-ilc-"))
        .collect();
    assert!(left.is_empty(), "instances left: {left:?}");
}

/// A stall in trial 1 drops ticks the plant never publishes, so the
/// observer cannot see all of trial 1. The run still exits 0 with the
/// paper's figures, drawn from its replay (identical to the run), and says so.
#[test]
fn a_stall_in_the_first_trial_still_gives_the_paper_figures_from_the_replay() {
    let _serial = crate::support::exclusive();
    let name = "stall-figures";
    let dir = tmp(name);
    let o = bench()
        .args(["run", "--trials", "2", "--trial-seconds", "0.5"])
        .args(["--record", "none", "--fault-stall", "1:200:25", "--out"])
        .arg(&dir)
        .args(["--set", &format!("services.prefix={}", prefix(name))])
        .args(["--set", "controller.watchdog-ms=1000"])
        .output()
        .expect("bench run starts");
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        out.contains("drawn from the offline replay, identical to the run"),
        "{out}"
    );
    let report: Value =
        serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["replay"]["identical"], true, "{}", report["replay"]);
    assert!(report["plant"]["overrun_skipped_ticks"].as_u64().unwrap() > 0);
    for png in ["position.png", "velocity.png", "position_error.png"] {
        assert!(
            dir.join(png).metadata().is_ok_and(|m| m.len() > 10_000),
            "{png}"
        );
    }
}
