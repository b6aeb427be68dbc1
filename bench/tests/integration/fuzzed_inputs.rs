//! Every file the loop and the harness read from disk, fuzzed: arbitrary
//! bytes, and structure-aware mutations of a valid file (a value replaced
//! by one of another type or out of range, a key dropped or renamed, the
//! text cut short, bytes flipped). None may panic. Each refusal names the
//! file and the reason; as a process, each exits with its documented code
//! (2 for a configuration or an input file, 6 for a checkpoint).
//!
//! The files: the TOML configuration, the controller's checkpoint, a stored
//! `report.json` (`bench compare`, `bench trend`, `bench gate-stats`), a
//! gate's `gate.json`, the CI baseline, and a process's interval log.
//! Cases per file kind: `FUZZ_INPUT_CASES` (default 1000).

use bench_report::input::BadInput;
use loop_core::Config;
use proptest::prelude::*;
use proptest::test_runner::{Config as RunnerConfig, TestRunner};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn cases() -> u32 {
    std::env::var("FUZZ_INPUT_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000)
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("puma-fuzz-in-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A JSON value a careless writer might leave where another was expected.
fn wild_json() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        Just(Value::from(u64::MAX)),
        prop_oneof![Just(1e308), Just(-1e308), Just(0.5), Just(-0.0)].prop_map(Value::from),
        "[a-z0-9 ]{0,8}".prop_map(Value::from),
        Just(Value::Array(vec![])),
        Just(serde_json::json!({})),
        Just(serde_json::json!([[1, 2], {"a": null}])),
    ]
}

/// One structure-aware edit of a JSON document.
#[derive(Debug, Clone)]
enum JsonEdit {
    /// Replace the value at the `n`-th path (modulo their number).
    Replace(usize, Value),
    /// Remove the `n`-th key of an object.
    Remove(usize),
    /// Rename the `n`-th key.
    Rename(usize),
}

fn json_edit() -> impl Strategy<Value = JsonEdit> {
    prop_oneof![
        4 => (any::<usize>(), wild_json()).prop_map(|(n, v)| JsonEdit::Replace(n, v)),
        1 => any::<usize>().prop_map(JsonEdit::Remove),
        1 => any::<usize>().prop_map(JsonEdit::Rename),
    ]
}

/// Every JSON pointer of `v` (objects' members and arrays' elements).
fn pointers(v: &Value, at: String, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => m.iter().for_each(|(k, x)| {
            let p = format!("{at}/{}", k.replace('~', "~0").replace('/', "~1"));
            out.push(p.clone());
            pointers(x, p, out);
        }),
        Value::Array(a) => a.iter().enumerate().take(16).for_each(|(i, x)| {
            let p = format!("{at}/{i}");
            out.push(p.clone());
            pointers(x, p, out);
        }),
        _ => {}
    }
}

fn apply_json(doc: &Value, edits: &[JsonEdit]) -> Vec<u8> {
    let mut v = doc.clone();
    for e in edits {
        let mut all = Vec::new();
        pointers(&v, String::new(), &mut all);
        if all.is_empty() {
            break;
        }
        let pick = |n: usize| all[n % all.len()].clone();
        match e {
            JsonEdit::Replace(n, x) => *v.pointer_mut(&pick(*n)).unwrap() = x.clone(),
            JsonEdit::Remove(n) | JsonEdit::Rename(n) => {
                let p = pick(*n);
                let (parent, key) = p.rsplit_once('/').unwrap();
                let key = key.replace("~1", "/").replace("~0", "~");
                if let Some(Value::Object(m)) = v.pointer_mut(parent) {
                    if let Some(x) = m.remove(&key) {
                        if matches!(e, JsonEdit::Rename(_)) {
                            m.insert(format!("{key}_x"), x);
                        }
                    }
                }
            }
        }
    }
    serde_json::to_vec(&v).unwrap()
}

/// One byte-level edit.
#[derive(Debug, Clone)]
enum ByteEdit {
    Truncate(usize),
    Flip(usize, u8),
    Insert(usize, Vec<u8>),
}

fn byte_edit() -> impl Strategy<Value = ByteEdit> {
    prop_oneof![
        any::<usize>().prop_map(ByteEdit::Truncate),
        (any::<usize>(), 0u8..8).prop_map(|(i, b)| ByteEdit::Flip(i, b)),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..8))
            .prop_map(|(i, b)| ByteEdit::Insert(i, b)),
    ]
}

fn apply_bytes(valid: &[u8], edits: &[ByteEdit]) -> Vec<u8> {
    let mut b = valid.to_vec();
    for e in edits {
        let n = b.len().max(1);
        match e {
            ByteEdit::Truncate(i) => b.truncate(i % n),
            ByteEdit::Flip(i, bit) if !b.is_empty() => b[i % n] ^= 1 << bit,
            ByteEdit::Flip(..) => {}
            ByteEdit::Insert(i, x) => {
                let at = i % (b.len() + 1);
                b.splice(at..at, x.iter().copied());
            }
        }
    }
    b
}

/// A file's content as the fuzzer makes it from a valid one: arbitrary
/// bytes, byte edits, or (for JSON) structure-aware edits.
fn fuzzed(valid: Vec<u8>, json: bool) -> BoxedStrategy<Vec<u8>> {
    let doc: Option<Value> = json.then(|| serde_json::from_slice(&valid).unwrap());
    let raw = prop::collection::vec(any::<u8>(), 0..512);
    let v2 = valid.clone();
    let bytes = prop::collection::vec(byte_edit(), 1..4).prop_map(move |e| apply_bytes(&v2, &e));
    match doc {
        Some(d) => {
            let structured =
                prop::collection::vec(json_edit(), 1..4).prop_map(move |e| apply_json(&d, &e));
            prop_oneof![1 => raw, 2 => bytes, 4 => structured].boxed()
        }
        None => prop_oneof![1 => raw, 3 => bytes].boxed(),
    }
}

/// Runs `check` on `cases()` fuzzed versions of `valid`, each written to
/// `file` first; a panic anywhere fails the test with the shrunk input.
fn fuzz_file(file: &Path, valid: Vec<u8>, json: bool, check: impl Fn(&Path) -> Result<(), String>) {
    let mut runner = TestRunner::new(RunnerConfig {
        cases: cases(),
        failure_persistence: None,
        ..RunnerConfig::default()
    });
    let result = runner.run(&fuzzed(valid, json), |bytes| {
        std::fs::write(file, &bytes).unwrap();
        check(file).map_err(TestCaseError::fail)
    });
    if let Err(e) = result {
        panic!("{}: {e}", file.display());
    }
}

/// An error that names the file, or no error.
fn names_the_file<E: std::fmt::Display>(
    r: Result<impl Sized, E>,
    file: &Path,
) -> Result<(), String> {
    match r {
        Ok(_) => Ok(()),
        Err(e) if e.to_string().contains(&file.display().to_string()) => Ok(()),
        Err(e) => Err(format!("the error does not name the file: {e}")),
    }
}

/// An error that is a [`BadInput`] naming the file, or no error.
fn bad_input_naming(r: anyhow::Result<impl Sized>, file: &Path) -> Result<(), String> {
    match r {
        Ok(_) => Ok(()),
        Err(e) => match e.downcast_ref::<BadInput>() {
            Some(b) if b.path == file => Ok(()),
            _ => Err(format!(
                "not a bad-input error naming {}: {e:#}",
                file.display()
            )),
        },
    }
}

fn valid_config() -> Vec<u8> {
    std::fs::read(repo().join("deploy/config/two-core-box.toml")).unwrap()
}

/// A TOML edit: a value replaced by a token of another type or out of
/// range, a line dropped, or a key renamed.
fn toml_edits() -> impl Strategy<Value = Vec<u8>> {
    let text = String::from_utf8(valid_config()).unwrap();
    let token = prop_oneof![
        Just("\"x\""),
        Just("-1"),
        Just("0"),
        Just("1e400"),
        Just("nan"),
        Just("inf"),
        Just("-inf"),
        Just("[]"),
        Just("{}"),
        Just("true"),
        Just("99999999999999999999"),
        Just("\"\""),
        Just("[1, \"a\"]"),
        Just("1979-05-27"),
    ];
    (prop::collection::vec((any::<usize>(), token, 0u8..3), 1..4)).prop_map(move |edits| {
        let mut lines: Vec<String> = text.lines().map(String::from).collect();
        for (n, tok, how) in edits {
            let keyed: Vec<usize> = (0..lines.len())
                .filter(|&i| lines[i].contains('='))
                .collect();
            let Some(&i) = keyed.get(n % keyed.len().max(1)) else {
                break;
            };
            let (k, _) = lines[i].split_once('=').unwrap();
            lines[i] = match how {
                0 => format!("{k}= {tok}"),
                1 => String::new(),
                _ => format!("{}x ={}", k.trim_end(), lines[i].split_once('=').unwrap().1),
            };
        }
        lines.join("\n").into_bytes()
    })
}

#[test]
fn a_fuzzed_configuration_never_panics_and_names_its_file() {
    let _serial = crate::support::shared();
    let dir = scratch("config");
    let file = dir.join("loop.toml");
    // The file names its iceoryx2 configuration beside it.
    let ice = repo().join("deploy/config/iceoryx2.toml");
    std::fs::copy(ice, dir.join("iceoryx2.toml")).unwrap();
    std::fs::write(&file, valid_config()).unwrap();
    Config::load(Some(&file), &[]).expect("the unmutated file loads");
    fuzz_file(&file, valid_config(), false, |f| {
        names_the_file(Config::load(Some(f), &[]), f)
    });
    let mut runner = TestRunner::new(RunnerConfig {
        cases: cases(),
        ..RunnerConfig::default()
    });
    runner
        .run(&toml_edits(), |bytes| {
            std::fs::write(&file, &bytes).unwrap();
            names_the_file(Config::load(Some(&file), &[]), &file).map_err(TestCaseError::fail)
        })
        .unwrap();
}

fn valid_checkpoint(dir: &Path, cfg: &Config) -> Vec<u8> {
    let n = cfg.ticks_per_trial();
    let sums: Vec<[f64; 3]> = (0..n).map(|i| [i as f64 * 1e-3, -0.5, 2.0]).collect();
    let p = dir.join("valid.json");
    controller::checkpoint::save(&p, &controller::checkpoint::payload(cfg, 3, &sums)).unwrap();
    std::fs::read(p).unwrap()
}

#[test]
fn a_fuzzed_checkpoint_never_panics_and_names_its_file() {
    let _serial = crate::support::shared();
    let dir = scratch("checkpoint");
    let cfg = Config::load(None, &["task.trial-seconds=0.05".into()]).unwrap();
    let valid = valid_checkpoint(&dir, &cfg);
    let file = dir.join("checkpoint.json");
    fuzz_file(&file, valid, true, |f| {
        names_the_file(controller::checkpoint::load::<3>(f, &cfg), f)?;
        // What loads is what a controller may learn on from: finite.
        match controller::checkpoint::load::<3>(f, &cfg) {
            Ok(p) if !p.sums.iter().flatten().all(|x| x.is_finite()) => {
                Err(format!("a checkpoint with non-finite sums loaded: {f:?}"))
            }
            _ => Ok(()),
        }
    });
}

fn trend_sample() -> PathBuf {
    repo().join("bench/tests/data/trend/a")
}

#[test]
fn a_fuzzed_report_never_panics_compare_trend_or_gate_stats() {
    let _serial = crate::support::shared();
    let dir = scratch("report");
    let valid = std::fs::read(trend_sample().join("report.json")).unwrap();
    let file = dir.join("report.json");
    let good = trend_sample().join("report.json");
    fuzz_file(&file, valid, true, |f| {
        let args = bench_gate::compare::CompareArgs {
            a: f.to_path_buf(),
            b: good.clone(),
            tolerance: 0.25,
            slack_us: 5.0,
        };
        bad_input_naming(bench_gate::compare::run(&args), f)?;
        bad_input_naming(bench_gate::trend::read_point(f), f)
    });
}

#[test]
fn a_fuzzed_baseline_or_gate_json_never_panics_and_names_its_file() {
    let _serial = crate::support::shared();
    let dir = scratch("baseline");
    let (path, _) = bench_gate::baselines::committed_baselines().remove(0);
    let file = dir.join("baseline.json");
    fuzz_file(&file, std::fs::read(path).unwrap(), true, |f| {
        bad_input_naming(bench_gate::baselines::read_baseline(f), f)
    });
    // A gate.json as `bench gate-stats` reads it.
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    let gate = serde_json::json!([{"attempt": 1, "checks": [], "verdict": "pass"}]);
    let gate_file = run.join("gate.json");
    fuzz_file(&gate_file, serde_json::to_vec(&gate).unwrap(), true, |f| {
        bad_input_naming(bench_gate::stats::read_run(f.parent().unwrap()), f)
    });
}

#[test]
fn a_fuzzed_interval_log_never_panics_and_merges_only_interval_lines() {
    let _serial = crate::support::shared();
    let valid = "#[StartTime: 1.000 (seconds since epoch)]\n\"StartTimestamp\",\"Interval_Length\",\"Interval_Max\",\"Interval_Compressed_Histogram\"\nTag=plant_wake_latency,1.000,1.000,12.500,HISTFAAAACB4nJNpmSzMwMDAxgABzFCaEUoz2X+AsQEAOHgDOA==\n";
    let mut runner = TestRunner::new(RunnerConfig {
        cases: cases(),
        ..RunnerConfig::default()
    });
    // Structure-aware: a field of the interval line replaced by a token.
    let token = prop_oneof![
        Just("nan"),
        Just("inf"),
        Just("-1"),
        Just("1e999"),
        Just(""),
        Just("x"),
        Just("0"),
        Just("HIST\u{0}"),
        Just("a,b"),
    ];
    let fields = (0usize..5, token).prop_map(move |(i, tok)| {
        let (head, line) = valid.trim_end().rsplit_once('\n').unwrap();
        let mut f: Vec<&str> = line.strip_prefix("Tag=").unwrap().splitn(5, ',').collect();
        f[i] = tok;
        format!("{head}\nTag={}\n", f.join(",")).into_bytes()
    });
    let inputs = prop_oneof![fuzzed(valid.as_bytes().to_vec(), false), fields];
    runner
        .run(&inputs, |bytes| {
            let text = String::from_utf8_lossy(&bytes);
            if let Some(out) = loop_stats::intervals::merge_hlogs(&[&text], "fuzz") {
                for line in out.lines().filter(|l| l.starts_with("Tag=")) {
                    let l = loop_stats::intervals::HlogLine::parse(line);
                    prop_assert!(l.is_some(), "merged a line that does not parse: {line}");
                    let l = l.unwrap();
                    prop_assert!(
                        l.start_s.is_finite() && l.len_s.is_finite() && l.max_us.is_finite(),
                        "{line}"
                    );
                }
            }
            Ok(())
        })
        .unwrap();
}

/// Damaged copies of `valid` that no reader can take: cut short at
/// several points, or behind a garbage prefix.
fn damaged(valid: &[u8]) -> Vec<Vec<u8>> {
    let mut v: Vec<Vec<u8>> = [0.1, 0.37, 0.5, 0.93]
        .iter()
        .map(|f| valid[..(valid.len() as f64 * f) as usize].to_vec())
        .collect();
    v.push([b"\x00\xff garbage ".as_slice(), valid].concat());
    v
}

#[track_caller]
fn refused(args: &[&str], file: &Path, code: i32) {
    let (c, err) = crate::support::bench_status(args);
    assert_eq!(c, code, "{args:?}: {err}");
    assert!(
        err.contains(&file.display().to_string()),
        "{args:?}: the message names the file: {err}"
    );
}

#[test]
fn damaged_files_exit_with_their_documented_code_and_name_the_file() {
    let _serial = crate::support::shared();
    let dir = scratch("exit");
    let f = |n: &str| dir.join(n);
    std::fs::copy(
        repo().join("deploy/config/iceoryx2.toml"),
        f("iceoryx2.toml"),
    )
    .unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let out = s(&f("out"));
    // The configuration: exit 2.
    for bytes in damaged(&valid_config()) {
        std::fs::write(f("loop.toml"), bytes).unwrap();
        if Config::load(Some(&f("loop.toml")), &[]).is_ok() {
            continue; // a cut at a line end can leave a valid file
        }
        refused(
            &[
                "offline",
                "--no-plots",
                "--out",
                &out,
                "--config",
                &s(&f("loop.toml")),
            ],
            &f("loop.toml"),
            2,
        );
    }
    // The checkpoint: exit 6, before the controller connects anywhere.
    let cfg = Config::load(None, &[]).unwrap();
    let prefix = format!("fuzz-in-{}", std::process::id());
    for bytes in damaged(&valid_checkpoint(&dir, &cfg)) {
        std::fs::write(f("checkpoint.json"), bytes).unwrap();
        let ck = s(&f("checkpoint.json"));
        let set = format!("services.prefix={prefix}");
        refused(
            &["controller", "--resume", "--checkpoint", &ck, "--set", &set],
            &f("checkpoint.json"),
            6,
        );
    }
    // A report for compare, trend and gate-stats; a baseline: exit 2.
    let good = s(&trend_sample().join("report.json"));
    let report = std::fs::read(trend_sample().join("report.json")).unwrap();
    let run = f("run");
    std::fs::create_dir_all(&run).unwrap();
    for bytes in damaged(&report) {
        std::fs::write(run.join("report.json"), &bytes).unwrap();
        std::fs::write(run.join("gate.json"), &bytes).unwrap();
        let r = s(&run.join("report.json"));
        refused(&["compare", &r, &good], &run.join("report.json"), 2);
        refused(
            &["trend", &r, "--png", &s(&f("t.png"))],
            &run.join("report.json"),
            2,
        );
        refused(&["gate-stats", &s(&run)], &run.join("gate.json"), 2);
    }
    std::fs::write(run.join("report.json"), &report).unwrap();
    let _ = std::fs::remove_file(run.join("gate.json"));
    let (base, _) = bench_gate::baselines::committed_baselines().remove(0);
    for bytes in damaged(&std::fs::read(base).unwrap()) {
        std::fs::write(f("baseline.json"), bytes).unwrap();
        let b = s(&f("baseline.json"));
        refused(
            &["gate-stats", &s(&run), "--baseline", &b],
            &f("baseline.json"),
            2,
        );
    }
}

/// Every numeric key of the default configuration, with its length when
/// it is an array (of one value per joint).
fn numeric_keys() -> Vec<(String, Option<usize>)> {
    let mut keys = Vec::new();
    let mut section = "";
    for line in loop_core::config::DEFAULT_TOML.lines().map(str::trim) {
        if let Some(s) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = s;
            continue;
        }
        let Some((key, value)) = line.split_once('=') else {
            continue;
        };
        if line.starts_with('#') {
            continue;
        }
        let (key, value) = (key.trim(), value.trim());
        let number = |v: &str| v.starts_with(|c: char| c.is_ascii_digit() || c == '-');
        if number(value) {
            keys.push((format!("{section}.{key}"), None));
        } else if value
            .strip_prefix('[')
            .is_some_and(|v| number(v.trim_start()))
        {
            keys.push((format!("{section}.{key}"), Some(value.split(',').count())));
        }
    }
    keys
}

/// Extreme numbers in every numeric key, one at a time: each is refused
/// with an error that names the key, or loads, and then what runs on a
/// configuration (the theorem's conditions, one short offline trial) ends
/// within a time limit, with a result or an error. A hang fails the case.
#[test]
fn extreme_numbers_in_every_numeric_key_are_refused_or_run_to_an_end() {
    let _serial = crate::support::shared();
    let keys = numeric_keys();
    assert!(keys.len() >= 30, "{keys:?}");
    let extremes = [
        "1e308",
        "-1e308",
        "1e-320",
        "-0.0",
        "9223372036854775807",
        "-9223372036854775808",
    ];
    let limit = std::time::Duration::from_secs(60);
    let (mut refused, mut ran) = (0, 0);
    for (key, len) in &keys {
        for x in extremes {
            let set = match len {
                None => format!("{key}={x}"),
                Some(n) => format!("{key}=[{}]", vec![x; *n].join(", ")),
            };
            let loaded = Config::load(None, std::slice::from_ref(&set));
            let cfg = match loaded {
                Err(e) => {
                    assert!(
                        e.to_string().contains(key.as_str()),
                        "`{set}`: the error names no key: {e}"
                    );
                    refused += 1;
                    continue;
                }
                Ok(c) => c,
            };
            // A short trial of its own, unless the key is the trial's length
            // or count (then as loaded, one trial).
            let mut cfg = cfg;
            cfg.task.trials = 1;
            if !key.starts_with("task.") {
                cfg.task.trial_seconds = 0.2;
            }
            let (tx, rx) = std::sync::mpsc::channel();
            std::thread::spawn(move || {
                let conditions = ilc::conditions::conditions_report(&cfg).map(|_| ());
                let offline = ilc::run_lockstep(&cfg, |_| {}).map(|_| ());
                let _ = tx.send((conditions.is_ok(), offline.is_ok()));
            });
            match rx.recv_timeout(limit) {
                Ok(_) => ran += 1,
                Err(_) => panic!(
                    "`{set}` loads, and its conditions or offline trial ran {limit:?}: a hang"
                ),
            }
        }
    }
    eprintln!(
        "{} keys x {} extremes: {refused} refused with the key named, {ran} loaded and ran to an end",
        keys.len(),
        extremes.len()
    );
}
