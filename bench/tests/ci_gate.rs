//! The CI gate on short real runs: it passes on the committed baseline and
//! fails, naming the check, on each regression it guards against: 10 us of
//! busy wait in every controller cycle, a late wake on every tick, one
//! allocation, one write(2), one contended lock or one fresh page per
//! cycle, and 5 % more arithmetic per step. Also: JUnit and Markdown
//! output, exit code 2 when it cannot judge, a jitter report round-trips
//! through report.json, and `bench compare` flags the regression.

use bench::gate::Check;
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

/// `bench ci` against the committed baseline (unless `args` names
/// another), on its own service prefix.
fn ci_run(name: &str, args: &[&str]) -> (std::process::Output, PathBuf) {
    let dir = tmp(name);
    let committed = concat!(env!("CARGO_MANIFEST_DIR"), "/ci-baseline.json");
    let baseline = if args.contains(&"--baseline") {
        vec![]
    } else {
        vec!["--baseline", committed]
    };
    let out = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(["ci", "--out", dir.to_str().unwrap()])
        .args(baseline)
        .args([
            "--set",
            &format!("services.prefix=ci-{}-{name}", std::process::id()),
        ])
        .args(args)
        .output()
        .unwrap();
    (out, dir)
}

/// The gate exited 0 and said PASS; returns its stdout.
fn assert_gate_passed(out: &std::process::Output, on: &str) -> String {
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert_eq!(
        out.status.code(),
        Some(0),
        "gate failed on {on}:\n{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("bench ci: PASS"), "{text}");
    text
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
fn gate_passes_on_baseline_and_fails_with_10_us_of_busy_wait() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let ok_dir = tmp("ok-files");
    std::fs::create_dir_all(&ok_dir).unwrap();
    let (junit, md) = (ok_dir.join("junit.xml"), ok_dir.join("summary.md"));
    let (ok, ok_dir) = ci(
        "ok",
        &[
            "--junit",
            junit.to_str().unwrap(),
            "--summary-md",
            md.to_str().unwrap(),
        ],
    );
    assert_gate_passed(&ok, "the baseline");
    let checks = gate_checks(&ok_dir);
    assert_junit_shape(&std::fs::read_to_string(&junit).unwrap(), &checks);
    let md = std::fs::read_to_string(&md).unwrap();
    assert!(md.starts_with("### bench ci: PASS"), "{md}");
    assert_eq!(
        md.lines()
            .filter(|l| l.starts_with("| ") && !l.starts_with("| ---"))
            .count(),
        checks.len() + 1,
        "{md}"
    );
    // The clean run counted what the gate judges, and every judged check passed.
    for what in [
        "controller_step instructions per step",
        "plant_step instructions per step",
        "controller system calls per cycle",
        "plant page faults",
    ] {
        assert!(checks.iter().any(|c| c.what == what), "no {what}");
    }

    let (bad, bad_dir) = ci("fault", &["--fault-busy-us", "10", "--no-icount"]);
    assert_gate_failed_on(&bad, "controller_compute p50", "10 us injected");

    // The faulted run's report records the injection.
    let r: JitterReport =
        serde_json::from_slice(&std::fs::read(bad_dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(r.run.controller.as_ref().unwrap().fault_busy_us, 10);
    let compute = bench::run::histograms(&r.run)
        .into_iter()
        .find(|h| h.name == "controller_compute")
        .unwrap();
    assert!(compute.summary.p50_ns >= 10_000, "{:?}", compute.summary);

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

    let checks = gate_checks(&dir);
    let check = |what: &str| {
        checks
            .iter()
            .find(|c| c.what == what)
            .unwrap_or_else(|| panic!("no check {what}: {checks:?}"))
            .clone()
    };
    let window = check("plant wake p99 / floor p99, median 1000-tick window");
    assert_eq!(window.pass, window.value <= window.limit, "{window:?}");
    let floor_window = r.floor_tails.median_ns().unwrap();
    // Every plant window is at least 600 us: the ratio passes the limit
    // for sure only when the floor's window is below 600 us / limit.
    if floor_window < 600_000.0 / window.limit {
        assert!(!window.pass, "floor window {floor_window} ns: {window:?}");
    }
    // The compute checks are unaffected by a late wake.
    assert!(check("controller_compute p50").pass);
}

/// The deciding attempt's checks, from gate.json.
fn gate_checks(dir: &std::path::Path) -> Vec<Check> {
    let attempts: Vec<bench::ci::Attempt> =
        serde_json::from_slice(&std::fs::read(dir.join("gate.json")).unwrap()).unwrap();
    attempts.last().unwrap().checks.clone()
}

/// JUnit XML as CI systems read it: testsuites > testsuite > one testcase
/// per check, with a failure carrying a message for each failed check.
fn assert_junit_shape(xml: &str, checks: &[Check]) {
    let doc = roxmltree::Document::parse(xml).expect("well-formed XML");
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "testsuites");
    let suites: Vec<_> = root
        .children()
        .filter(|n| n.has_tag_name("testsuite"))
        .collect();
    assert_eq!(suites.len(), 1);
    let cases: Vec<_> = suites[0]
        .children()
        .filter(|n| n.has_tag_name("testcase"))
        .collect();
    assert_eq!(cases.len(), checks.len());
    assert_eq!(
        suites[0].attribute("tests"),
        Some(checks.len().to_string().as_str())
    );
    for (case, check) in cases.iter().zip(checks) {
        assert_eq!(case.attribute("name"), Some(check.what.as_str()));
        assert!(case
            .attribute("classname")
            .unwrap()
            .starts_with("bench.ci."));
        let failure = case.children().find(|n| n.has_tag_name("failure"));
        assert_eq!(failure.is_some(), check.failed(), "{check:?}");
        if let Some(f) = failure {
            assert!(f.attribute("message").unwrap().contains("exceeds"));
        }
    }
    let failures = checks.iter().filter(|c| c.failed()).count();
    assert_eq!(
        suites[0].attribute("failures"),
        Some(failures.to_string().as_str())
    );
}

#[test]
fn each_hygiene_fault_fails_the_gate_and_names_its_check() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for (fault, check) in [
        ("alloc", "controller allocations by project code"),
        ("write", "controller system calls per cycle"),
        ("lock", "controller voluntary switches per cycle"),
        ("page", "controller page faults"),
    ] {
        let xml = tmp(&format!("junit-{fault}.xml"));
        let (bad, dir) = ci(
            &format!("hygiene-{fault}"),
            &[
                "--fault-hygiene",
                fault,
                "--no-icount",
                "--attempts",
                "1",
                "--junit",
                xml.to_str().unwrap(),
            ],
        );
        assert_gate_failed_on(&bad, check, fault);
        let checks = gate_checks(&dir);
        // The plant's own counters stay clean: the fault is the controller's.
        for c in checks
            .iter()
            .filter(|c| c.what.starts_with("plant ") && c.what.contains("allocations by project"))
        {
            assert!(c.pass, "{c:?}");
        }
        assert_junit_shape(&std::fs::read_to_string(&xml).unwrap(), &checks);
        let r: JitterReport =
            serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap();
        assert_eq!(
            r.run.controller.unwrap().fault_hygiene.map(|k| k.name()),
            Some(fault)
        );
    }
}

#[test]
fn five_percent_more_arithmetic_fails_the_instruction_gate() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (bad, dir) = ci(
        "extra-arith",
        &["--fault-extra-percent", "5", "--attempts", "1"],
    );
    assert_gate_failed_on(
        &bad,
        "controller_step instructions per step",
        "5 % more arithmetic",
    );
    assert_gate_failed_on(
        &bad,
        "plant_step instructions per step",
        "5 % more arithmetic",
    );
    let checks = gate_checks(&dir);
    let c = checks
        .iter()
        .find(|c| c.what == "controller_step instructions per step")
        .unwrap();
    assert!(c.value > c.limit && !c.noise_sensitive, "{c:?}");
}

#[test]
fn exit_code_is_2_when_the_gate_cannot_judge() {
    let dir = tmp("baselines");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("damaged.json"), "{\"note\": \"cut short").unwrap();
    for (baseline, says) in [
        (dir.join("missing.json"), "cannot read the baseline"),
        (dir.join("damaged.json"), "is damaged"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_bench"))
            .args(["ci", "--baseline", baseline.to_str().unwrap()])
            .args(["--out", dir.join("out").to_str().unwrap()])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(says), "{err}");
    }
    // valgrind missing: a tool error, not a regression.
    let baseline = concat!(env!("CARGO_MANIFEST_DIR"), "/ci-baseline.json");
    let out = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args([
            "ci",
            "--baseline",
            baseline,
            "--out",
            dir.join("out2").to_str().unwrap(),
        ])
        .env("PATH", dir.to_str().unwrap())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("valgrind is not installed"), "{err}");
    // A usage error is 2 as well (clap).
    let out = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(["ci", "--attempts", "0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn trend_reads_three_stored_reports_in_time_order() {
    let data = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/trend"));
    let png = tmp("trend.png");
    let dirs = ["c", "a", "b"].map(|d| data.join(d));
    let out = Command::new(env!("CARGO_BIN_EXE_bench"))
        .arg("trend")
        .args(&dirs)
        .args(["--png", png.to_str().unwrap()])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let points = bench::trend::trend(&dirs, bench::trend::Per::Run).unwrap();
    assert_eq!(points.len(), 3);
    assert!(points
        .windows(2)
        .all(|w| w[0].started_unix_ms <= w[1].started_unix_ms));
    let builds: Vec<&str> = points.iter().map(|p| p.build.as_str()).collect();
    for b in &builds {
        assert!(text.contains(b), "{b} missing from\n{text}");
    }
    // Every point carries the figures of its report.
    for p in &points {
        assert!(
            p.latency_us.iter().all(|(a, b)| a.is_finite() && b >= a),
            "{p:?}"
        );
        assert!(
            p.syscalls_per_cycle.0 > 0.0 && p.voluntary_per_cycle.0 > 0.0,
            "{p:?}"
        );
    }
    let png = std::fs::read(&png).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let commits = bench::trend::trend(&dirs, bench::trend::Per::Commit).unwrap();
    let mut distinct = builds.clone();
    distinct.dedup();
    assert_eq!(commits.len(), distinct.len());
    assert_eq!(commits.iter().map(|p| p.runs).sum::<usize>(), 3);
}

#[test]
fn on_another_machine_only_the_deterministic_checks_are_judged() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("other-machine");
    std::fs::create_dir_all(&dir).unwrap();
    let mut b = bench::ci::read_baseline(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/ci-baseline.json"
    )))
    .unwrap();
    b.fingerprint.kernel = "0.0.0-another-kernel".into();
    let other = dir.join("baseline.json");
    std::fs::write(&other, serde_json::to_string(&b).unwrap()).unwrap();
    let run = |name: &str, extra: &[&str]| {
        let mut args = vec![
            "--baseline",
            other.to_str().unwrap(),
            "--fault-busy-us",
            "10",
            "--no-icount",
            "--attempts",
            "1",
        ];
        args.extend_from_slice(extra);
        ci(name, &args)
    };
    // 10 us of busy wait is a timing regression: reported, not judged here.
    let (out, out_dir) = run("other-machine-run", &[]);
    let text = assert_gate_passed(&out, "another machine (timing not judged)");
    assert!(
        text.contains("note: other machine than the baseline's (kernel:"),
        "{text}"
    );
    let checks = gate_checks(&out_dir);
    let compute = checks
        .iter()
        .find(|c| c.what == "controller_compute p50")
        .unwrap();
    assert!(!compute.gated && !compute.pass, "{compute:?}");
    assert!(checks
        .iter()
        .filter(|c| c.kind == bench::gate::CheckKind::Deterministic)
        .all(|c| c.gated));
    // --any-machine judges them.
    let (out, _) = run("other-machine-any", &["--any-machine"]);
    assert_gate_failed_on(
        &out,
        "controller_compute p50",
        "10 us on another machine with --any-machine",
    );
}
