//! The CI jitter gate on short real runs: it passes on the committed
//! baseline and fails, saying why, when 300 us of busy wait are injected
//! into every controller cycle, and when the plant wakes 600 us late on
//! every tick. Also: a jitter report round-trips through report.json, and
//! `bench compare` flags the regression.

use bench::jitter::JitterReport;
use std::path::PathBuf;
use std::process::Command;
use std::sync::Mutex;

static SERIAL: Mutex<()> = Mutex::new(());

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("puma-ci-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A 3 s run with 1 s floors.
fn ci(name: &str, extra: &[&str]) -> (std::process::Output, PathBuf) {
    let args: Vec<&str> = ["--duration", "3", "--floor-seconds", "1"]
        .into_iter()
        .chain(extra.iter().copied())
        .collect();
    ci_run(name, &args)
}

/// `bench ci` against the committed baseline, on its own service prefix.
fn ci_run(name: &str, args: &[&str]) -> (std::process::Output, PathBuf) {
    let dir = tmp(name);
    let baseline = concat!(env!("CARGO_MANIFEST_DIR"), "/ci-baseline.json");
    let out = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(["ci", "--baseline", baseline, "--out", dir.to_str().unwrap()])
        .args([
            "--set",
            &format!("services.prefix=ci-{}-{name}", std::process::id()),
        ])
        .args(args)
        .output()
        .unwrap();
    (out, dir)
}

/// The gate exited 1 and named `check` among its failures.
fn assert_gate_failed_on(out: &std::process::Output, check: &str, fault: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(1),
        "gate must fail with {fault}:\n{}\n{err}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(
        err.contains(&format!("bench ci: FAIL: {check}")),
        "says why: {err}"
    );
}

#[test]
fn gate_passes_on_baseline_and_fails_with_injected_busy_wait() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (ok, ok_dir) = ci("ok", &[]);
    let text = String::from_utf8_lossy(&ok.stdout);
    assert_eq!(
        ok.status.code(),
        Some(0),
        "gate failed on the baseline:\n{text}\n{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(text.contains("bench ci: PASS"), "{text}");

    let (bad, bad_dir) = ci("fault", &["--fault-busy-us", "300"]);
    assert_gate_failed_on(&bad, "controller_compute p50", "300 us injected");

    // The faulted run's report records the injection.
    let r: JitterReport =
        serde_json::from_slice(&std::fs::read(bad_dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(r.run.controller.as_ref().unwrap().fault_busy_us, 300);
    let compute = bench::run::histograms(&r.run)
        .into_iter()
        .find(|h| h.name == "controller_compute")
        .unwrap();
    assert!(compute.summary.p50_ns >= 300_000, "{:?}", compute.summary);

    // report.json round-trips exactly.
    let good: JitterReport =
        serde_json::from_slice(&std::fs::read(ok_dir.join("report.json")).unwrap()).unwrap();
    let again: JitterReport = serde_json::from_str(&serde_json::to_string(&good).unwrap()).unwrap();
    assert_eq!(good, again);
    // Histograms decode to their own summaries.
    for h in good.histograms() {
        assert_eq!(h.decode().unwrap().summary(), h.summary, "{}", h.name);
    }
    // The cyclictest-format histogram parses back.
    let text = std::fs::read_to_string(ok_dir.join("histogram.txt")).unwrap();
    let parsed = bench::cyclictest::parse_histogram(&text).unwrap();
    assert_eq!(parsed.threads[0].len(), good.floor.summary.count);

    // bench compare sees the regression and exits non-zero; a report against itself passes.
    let cmp = |a: &PathBuf, b: &PathBuf| {
        Command::new(env!("CARGO_BIN_EXE_bench"))
            .args([
                "compare",
                a.join("report.json").to_str().unwrap(),
                b.join("report.json").to_str().unwrap(),
            ])
            .output()
            .unwrap()
    };
    let same = cmp(&ok_dir, &ok_dir);
    assert_eq!(
        same.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&same.stdout)
    );
    let worse = cmp(&ok_dir, &bad_dir);
    assert_eq!(worse.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&worse.stderr).contains("regression: controller_compute p50"));
}

#[test]
fn latency_gate_fails_when_every_wake_is_late() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // 600 us late on every tick. The median check fails unless the floor's
    // p50 is over 200 us (600 / 3): VM stalls cannot move a median, and the
    // worst floor p50 seen here, under a stall generator, was 37 us. The tail
    // check is noisier by nature (CI once measured a 205 us median floor
    // window, which hid the 600 us): it must fail whenever the floor's median
    // window is under 150 us (600 / 4), and agree with its figures always.
    // One attempt: this is a regression, not noise.
    let (bad, dir) = ci_run(
        "late-wake",
        &[
            "--duration",
            "3",
            "--floor-seconds",
            "3",
            "--fault-wake-late-us",
            "600",
            "--attempts",
            "1",
        ],
    );
    assert_gate_failed_on(
        &bad,
        "plant wake p50 / floor p50 (same run)",
        "every wake 600 us late",
    );
    let r: JitterReport =
        serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap();
    let plant = r.run.plant.as_ref().unwrap();
    assert_eq!(plant.fault_wake_late_us, 600);
    let tails = &plant.wake_latency_tails;
    assert!(tails.tails_ns.len() >= 3, "{tails:?}");
    assert!(tails.tails_ns.iter().all(|&t| t >= 600_000), "{tails:?}");

    let gate: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("gate.json")).unwrap()).unwrap();
    let checks = gate[0]["checks"].as_array().unwrap();
    let check = |what: &str| {
        checks
            .iter()
            .find(|c| c["what"] == what)
            .unwrap_or_else(|| panic!("no check {what}: {checks:?}"))
            .clone()
    };
    let num = |v: &serde_json::Value| v.as_str().unwrap().parse::<f64>().unwrap();
    let window = check("plant wake p99 / floor p99, median 1000-tick window");
    assert_eq!(
        window["pass"].as_bool().unwrap(),
        num(&window["value"]) <= num(&window["limit"]),
        "{window}"
    );
    let floor_window = r.floor_tails.median_ns().unwrap();
    if floor_window < 150_000.0 {
        assert_eq!(
            window["pass"], false,
            "floor window {floor_window} ns: {window}"
        );
    }
    // The compute checks are unaffected by a late wake.
    assert_eq!(check("controller_compute p50")["pass"], true);
}
