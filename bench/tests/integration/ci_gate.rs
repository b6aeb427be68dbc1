//! The CI gate on short real runs: it passes on this machine's baseline
//! and fails, naming the check, on each regression it guards against: 10 us
//! of busy wait in every controller cycle, a late wake on every tick, one
//! allocation, one write(2), one contended lock or one fresh page per
//! cycle, and 5 % more arithmetic per step. With only baselines of other
//! machines it judges what needs no stored figure and says how to get the
//! rest judged. The A/B mode (`--against REV`) passes the same build
//! against itself and fails a busy wait, a commit that allocates per tick,
//! and an unknown or broken revision. Also: JUnit and Markdown output, exit
//! code 2 when it cannot judge, a jitter report round-trips through
//! report.json, and `bench compare` flags the regression.
//!
//! No test here reads a figure measured on another machine: each writes
//! this machine's baseline into a temporary folder first.

use bench_gate::checks::Check;
use bench_report::jitter::JitterReport;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("puma-ci-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// A folder holding this machine's baseline, written once per test run by
/// `bench ci --write-baseline` (a 3 s loop and the instruction counts).
fn this_machine_baselines() -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tmp("own-baselines");
        let out = Command::new(env!("CARGO_BIN_EXE_bench"))
            .args([
                "ci",
                "--write-baseline",
                "--baseline",
                dir.to_str().unwrap(),
            ])
            .args(["--duration", "3", "--floor-seconds", "1"])
            .args(["--out", tmp("own-baselines-run").to_str().unwrap()])
            .args([
                "--set",
                &format!("services.prefix=ci-{}-own", std::process::id()),
            ])
            .output()
            .unwrap();
        assert_eq!(
            out.status.code(),
            Some(0),
            "writing this machine's baseline failed:\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        dir
    })
    .clone()
}

/// A 3 s run with 1 s floors.
fn ci(name: &str, extra: &[&str]) -> (std::process::Output, PathBuf) {
    let args: Vec<&str> = ["--duration", "3", "--floor-seconds", "1"]
        .into_iter()
        .chain(extra.iter().copied())
        .collect();
    ci_run(name, &args)
}

/// `bench ci` against this machine's baseline (unless `args` names
/// another), on its own service prefix.
fn ci_run(name: &str, args: &[&str]) -> (std::process::Output, PathBuf) {
    let dir = tmp(name);
    let own = this_machine_baselines();
    let baseline = if args.contains(&"--baseline") || args.contains(&"--against") {
        vec![]
    } else {
        vec!["--baseline".to_string(), own.display().to_string()]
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
    let _serial = crate::support::exclusive();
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
    let compute = bench_report::run::histograms(&r.run)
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
    let parsed = bench::lab::cyclictest::parse_histogram(&text).unwrap();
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
#[ignore = "tier 2 (docs/tests.md): the gate end to end, 3 s floors"]
fn latency_gate_fails_when_every_wake_is_late() {
    let _serial = crate::support::exclusive();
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
    let attempts: Vec<bench_gate::baselines::Attempt> =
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
    let _serial = crate::support::exclusive();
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
#[ignore = "tier 2 (docs/tests.md): the gate end to end, under valgrind"]
fn five_percent_more_arithmetic_fails_the_instruction_gate() {
    let _serial = crate::support::exclusive();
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
    // The norm-optimal law's real-time tick is counted and gated too.
    assert_gate_failed_on(
        &bad,
        "noilc_controller_step instructions per step",
        "5 % more arithmetic",
    );
}

#[test]
fn exit_code_is_2_when_the_gate_cannot_judge() {
    let _serial = crate::support::exclusive();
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
    let baseline = concat!(env!("CARGO_MANIFEST_DIR"), "/baselines");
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
    let _serial = crate::support::exclusive();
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
    let points = bench_gate::trend::trend(&dirs, bench_gate::trend::Per::Run).unwrap();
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
    let commits = bench_gate::trend::trend(&dirs, bench_gate::trend::Per::Commit).unwrap();
    let mut distinct = builds.clone();
    distinct.dedup();
    assert_eq!(commits.len(), distinct.len());
    assert_eq!(commits.iter().map(|p| p.runs).sum::<usize>(), 3);
}

/// Copies the baselines of `from` into a new folder with every fingerprint
/// rewritten to another CPU vendor and kernel build: what a new runner sees.
fn foreign_copy(from: &Path, name: &str) -> PathBuf {
    let dir = tmp(name);
    std::fs::create_dir_all(&dir).unwrap();
    for (_, mut b) in bench_gate::baselines::read_baselines(from).unwrap() {
        b.fingerprint.cpu_model = format!("Another Vendor {}", b.fingerprint.cpu_model);
        b.fingerprint.kernel = format!("{}-another-build", b.fingerprint.kernel);
        let path = dir.join(b.fingerprint.file_name());
        std::fs::write(path, serde_json::to_string_pretty(&b).unwrap()).unwrap();
    }
    dir
}

#[test]
#[ignore = "tier 2 (docs/tests.md): the gate end to end, two runs"]
fn with_only_other_machines_baselines_the_gate_judges_what_needs_no_stored_figure() {
    let _serial = crate::support::exclusive();
    // The committed baselines, every one made foreign: the gate must pass
    // here whatever machine wrote them.
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("baselines");
    let foreign = foreign_copy(&committed, "foreign-committed");
    let (out, out_dir) = ci("foreign-run", &["--baseline", foreign.to_str().unwrap()]);
    let text = assert_gate_passed(&out, "baselines of other machines only");
    assert!(text.contains("note: no baseline of this machine"), "{text}");
    assert!(
        text.contains("bench ci --against REV") && text.contains("--write-baseline"),
        "says how to get the rest judged: {text}"
    );
    let checks = gate_checks(&out_dir);
    let by = |what: &str| checks.iter().find(|c| c.what == what).unwrap().clone();
    for stored in [
        "controller_compute p50",
        "plant_cycle_exec p99",
        "controller_step instructions per step",
        "controller system calls per cycle",
        "plant iceoryx2 allocations per cycle",
    ] {
        let c = by(stored);
        assert!(!c.gated && c.basis.contains("--against"), "{c:?}");
    }
    for absolute in [
        "controller allocations by project code",
        "plant page faults",
        "controller voluntary switches per cycle",
        "state-to-torque p50 / ping-pong p50 (same run)",
        "misses caused by controller compute",
        "run differs from its offline replay",
    ] {
        assert!(by(absolute).gated, "{absolute} is judged anywhere");
    }

    // --any-machine judges the stored figures of the one baseline given:
    // this machine's own figures under a foreign fingerprint, so that a
    // 10 us busy wait must fail the compute check.
    let own_foreign = foreign_copy(&this_machine_baselines(), "foreign-own");
    let (out, _) = ci(
        "foreign-any",
        &[
            "--baseline",
            own_foreign.to_str().unwrap(),
            "--any-machine",
            "--fault-busy-us",
            "10",
            "--no-icount",
            "--attempts",
            "1",
        ],
    );
    assert_gate_failed_on(&out, "controller_compute p50", "10 us with --any-machine");
}

/// `bench ci --against ...` with the builds cached in the workspace's
/// target folder, run from `cwd`.
fn ab(name: &str, cwd: &Path, args: &[&str]) -> (std::process::Output, PathBuf) {
    ab_in(&repo().join("target/ci-ab"), name, cwd, args)
}

/// `bench ci --against ...` with the builds cached in `build_dir`.
fn ab_in(
    build_dir: &Path,
    name: &str,
    cwd: &Path,
    args: &[&str],
) -> (std::process::Output, PathBuf) {
    let dir = tmp(name);
    // 10 rounds of 2 s unless the test gives its own count (the fewest
    // that let a shift check fail at the family's level are 9).
    let rounds: &[&str] = if args.contains(&"--rounds") {
        &[]
    } else {
        &["--rounds", "10"]
    };
    let out = Command::new(env!("CARGO_BIN_EXE_bench"))
        .current_dir(cwd)
        .args(["ci", "--out", dir.to_str().unwrap()])
        .args(["--build-dir", build_dir.to_str().unwrap()])
        .args(rounds)
        .args(["--round-seconds", "2"])
        .args([
            "--set",
            &format!("services.prefix=ci{}{name}", std::process::id()),
        ])
        .args(args)
        .output()
        .unwrap();
    (out, dir)
}

fn ab_report(dir: &Path) -> bench_gate::ab_report::AbReport {
    serde_json::from_slice(&std::fs::read(dir.join("gate.json")).unwrap()).unwrap()
}

#[test]
#[ignore = "tier 2 (docs/tests.md): builds HEAD, 20 A/B rounds"]
fn ab_gate_passes_the_same_build_and_fails_a_busy_wait_on_controller_compute() {
    let _serial = crate::support::exclusive();
    // Built first and only, as CI does beside its other work: the rounds
    // below find the build in the cache.
    let (built, dir) = ab(
        "aa-build-only",
        &repo(),
        &["--against", "HEAD", "--candidate", "HEAD", "--build-only"],
    );
    let err = String::from_utf8_lossy(&built.stderr);
    assert_eq!(built.status.code(), Some(0), "{err}");
    let head = git_head();
    let cached = format!("{}/bin/{head}/bench", repo().join("target/ci-ab").display());
    assert!(
        err.contains(&format!("base {}: {cached}", &head[..10])),
        "{err}"
    );
    assert!(
        err.contains(&format!("candidate {}: {cached}", &head[..10])),
        "{err}"
    );
    assert!(!dir.join("gate.json").exists(), "no round ran");
    // A/A: HEAD against HEAD, one cached build on both sides.
    let files = tmp("aa-files");
    std::fs::create_dir_all(&files).unwrap();
    let (junit, md) = (files.join("junit.xml"), files.join("summary.md"));
    let (same, dir) = ab(
        "aa",
        &repo(),
        &[
            "--against",
            "HEAD",
            "--candidate",
            "HEAD",
            "--junit",
            junit.to_str().unwrap(),
            "--summary-md",
            md.to_str().unwrap(),
        ],
    );
    let text = assert_gate_passed(&same, "A/A");
    let err = String::from_utf8_lossy(&same.stderr);
    assert!(err.contains(&format!("cached at {cached}")), "{err}");
    let r = ab_report(&dir);
    assert_junit_shape(&std::fs::read_to_string(&junit).unwrap(), &r.checks);
    let md = std::fs::read_to_string(&md).unwrap();
    assert!(md.starts_with("### bench ci: PASS"), "{md}");
    // The Markdown table shows each shift with its interval.
    assert!(
        md.contains("| controller_compute p50 | +") || md.contains("| controller_compute p50 | -"),
        "{md}"
    );
    assert_eq!(r.rounds.len(), 10);
    assert!(r
        .rounds
        .iter()
        .all(|x| x.base.is_some() && x.candidate.is_some()));
    // The instruction counts of one binary are the same on both sides.
    assert_eq!(r.instructions[0], r.instructions[1]);
    assert!(text.contains("controller_compute p50 "), "{text}");
    // Every figure is judged by its shift, with an interval and both medians.
    let compute = r
        .checks
        .iter()
        .find(|c| c.what == "controller_compute p50")
        .unwrap();
    let e = compute.effect.unwrap();
    assert!(compute.gated && e.shift.low <= e.shift.estimate && e.shift.estimate <= e.shift.high);

    // The fault goes to the candidate only.
    let (bad, dir) = ab(
        "aa-busy",
        &repo(),
        &[
            "--against",
            "HEAD",
            "--candidate",
            "HEAD",
            "--fault-busy-us",
            "10",
            "--no-icount",
        ],
    );
    assert_gate_failed_on(&bad, "controller_compute p50", "10 us in the candidate");
    let r = ab_report(&dir);
    let compute = r
        .checks
        .iter()
        .find(|c| c.what == "controller_compute p50")
        .unwrap();
    let e = compute.effect.unwrap();
    // The spin ends 10 us after the state arrived: the candidate's median
    // is 10 us, and the shift is 10 us less the base's own compute, which a
    // loaded machine raises (1.75 us beside CI's background builds, where
    // the interval's low end was 7.95 us).
    assert!(
        e.candidate > 10.0 && e.base < 5.0 && e.shift.low > 0.5 * (10.0 - e.base),
        "{e:?}"
    );
}

#[test]
#[ignore = "tier 2 (docs/tests.md): builds HEAD, 40 A/B rounds"]
fn ab_gate_fails_each_hygiene_fault_and_a_late_wake_in_the_candidate() {
    let _serial = crate::support::exclusive();
    for (fault, value, check) in [
        (
            "--fault-hygiene",
            "write",
            "controller system calls per cycle",
        ),
        (
            "--fault-hygiene",
            "lock",
            "controller voluntary switches per cycle",
        ),
        (
            "--fault-hygiene",
            "page",
            "controller page faults per round",
        ),
        ("--fault-wake-late-us", "600", "plant_wake_latency p50"),
    ] {
        let (bad, dir) = ab(
            &format!("ab-{value}"),
            &repo(),
            &[
                "--against",
                "HEAD",
                "--candidate",
                "HEAD",
                "--no-icount",
                "--rounds",
                "10",
                fault,
                value,
            ],
        );
        assert_gate_failed_on(&bad, check, value);
        // The base side ran clean: its figure is not the candidate's.
        let r = ab_report(&dir);
        let c = r.checks.iter().find(|c| c.what == check).unwrap();
        let e = c.effect.unwrap();
        assert!(
            e.candidate > e.base && e.shift.low > c.limit,
            "{value}: {c:?}"
        );
    }
}

/// This repository's HEAD commit, in full.
fn git_head() -> String {
    let out = Command::new("git")
        .current_dir(repo())
        .args(["rev-parse", "HEAD"])
        .output()
        .unwrap();
    assert!(out.status.success());
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

/// A clone of this repository at HEAD in a temporary folder.
fn clone_head(name: &str) -> PathBuf {
    let dir = tmp(name);
    let st = Command::new("git")
        .args([
            "clone",
            "--quiet",
            "--shared",
            repo().to_str().unwrap(),
            dir.to_str().unwrap(),
        ])
        .status()
        .unwrap();
    assert!(st.success());
    dir
}

/// Commits every change in `dir` with `message`.
fn commit_all(dir: &Path, message: &str) {
    for args in [
        vec!["add", "-A"],
        vec![
            "-c",
            "user.name=test",
            "-c",
            "user.email=test@example.invalid",
            "commit",
            "-q",
            "-m",
            message,
        ],
    ] {
        let st = Command::new("git")
            .current_dir(dir)
            .args(&args)
            .status()
            .unwrap();
        assert!(st.success(), "git {args:?}");
    }
}

/// The commit that allocates once per controller tick, on a clone of HEAD
/// (`bench/scripts/alloc-regression.sh`, which `.ci/ab-builds` also runs:
/// the commit's id depends on HEAD alone, so CI builds it beforehand).
fn alloc_regression(name: &str) -> PathBuf {
    let clone = tmp(name);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/alloc-regression.sh");
    let out = Command::new("bash")
        .arg(&script)
        .arg(&clone)
        .output()
        .unwrap();
    crate::support::assert_succeeded(&out);
    let diff = Command::new("git")
        .current_dir(&clone)
        .args(["diff", "--stat", "HEAD~1", "HEAD", "--", ":!*/tests/*"])
        .output()
        .unwrap();
    let stat = String::from_utf8_lossy(&diff.stdout);
    assert!(stat.contains("1 file changed, 1 insertion(+)"), "{stat}");
    clone
}

#[test]
#[ignore = "tier 2 (docs/tests.md): builds two revisions"]
fn ab_gate_fails_a_commit_that_allocates_once_per_tick_on_allocations_and_instructions() {
    let _serial = crate::support::exclusive();
    let clone = alloc_regression("alloc-clone");
    let (bad, dir) = ab(
        "alloc",
        &clone,
        &[
            "--against",
            "HEAD~1",
            "--candidate",
            "HEAD",
            "--rounds",
            "10",
        ],
    );
    assert_gate_failed_on(
        &bad,
        "controller allocations by project code",
        "an allocation per tick",
    );
    assert_gate_failed_on(
        &bad,
        "controller_step instructions per step",
        "an allocation per tick",
    );
    let r = ab_report(&dir);
    let allocs = r
        .checks
        .iter()
        .find(|c| c.what == "controller allocations by project code")
        .unwrap();
    assert!(
        allocs.value >= 10.0 * 1000.0,
        "one per counted cycle in every round: {allocs:?}"
    );
    // The plant's code is untouched.
    let plant = r
        .checks
        .iter()
        .find(|c| c.what == "plant allocations by project code")
        .unwrap();
    assert!(plant.pass, "{plant:?}");
}

#[test]
fn ab_gate_exits_2_on_an_unknown_or_broken_revision() {
    let _serial = crate::support::exclusive();
    // A build folder of its own: the workspace's may be busy (locked) with
    // a real build, as in CI's background, and nothing here builds a
    // dependency.
    let builds = tmp("exit-2-builds");
    let ab = |name: &str, cwd: &Path, args: &[&str]| ab_in(&builds, name, cwd, args);
    let expect_2 = |out: &std::process::Output, says: &str| {
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(says), "{err}");
    };
    let (out, _) = ab(
        "unknown",
        &repo(),
        &["--against", "no-such-revision-anywhere"],
    );
    expect_2(&out, "unknown revision \"no-such-revision-anywhere\"");
    let (out, _) = ab("tree", &repo(), &["--against", "HEAD^{tree}"]);
    expect_2(&out, "is a tree, not a commit");
    let outside = tmp("not-a-repo");
    std::fs::create_dir_all(&outside).unwrap();
    let (out, _) = ab("no-repo", &outside, &["--against", "HEAD"]);
    expect_2(&out, "needs a git repository");
    // A commit whose workspace manifest is damaged does not build.
    let clone = clone_head("broken-clone");
    std::fs::write(clone.join("Cargo.toml"), "[workspace\nmembers = ").unwrap();
    commit_all(&clone, "A damaged manifest");
    let (out, _) = ab("broken", &clone, &["--against", "HEAD"]);
    expect_2(&out, "does not build");
    // Building only fails the same way, and runs no round.
    let (out, dir) = ab(
        "broken-build-only",
        &clone,
        &["--against", "HEAD", "--build-only"],
    );
    expect_2(&out, "does not build");
    assert!(!dir.join("gate.json").exists());
}
