//! End to end with the real processes: `bench run` starts the plant and the
//! controller as two OS processes that talk over iceoryx2 shared memory.
//!
//! Every assertion holds on any machine, however noisy: counts (answered +
//! missed = ticks), equalities (the run equals its offline replay to the
//! last bit; with zero misses it equals `bench offline`), exit codes and
//! resource cleanup. The tests of this file run one at a time (a noisy
//! neighbour would only add misses, but one loop per core is the honest setup).

use bench_report::run::RunReport;
use loop_stats::{Series, StoredHistogram};
use std::path::PathBuf;

use crate::support::bench;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("puma-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn prefix(name: &str) -> String {
    format!("e2e-{}-{name}", std::process::id())
}

const SHORT: [&str; 4] = ["--trials", "2", "--trial-seconds", "0.5"];

fn run_loop(name: &str, extra: &[&str]) -> (PathBuf, RunReport, std::process::Output) {
    let dir = tmp(name);
    let pfx = prefix(name);
    let out = bench()
        .arg("run")
        .args(SHORT)
        .args([
            "--no-plots",
            "--record",
            "mcap,csv",
            "--out",
            dir.to_str().unwrap(),
            "--set",
            &format!("services.prefix={pfx}"),
        ])
        .args(extra)
        .output()
        .expect("bench run starts");
    let Some(report) = std::fs::read(dir.join("report.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<RunReport>(&b).ok())
    else {
        panic!(
            "no readable report.json in {}: {}",
            dir.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    };
    (dir, report, out)
}

fn offline_metrics(name: &str) -> String {
    let dir = tmp(&format!("{name}-offline"));
    let st = bench()
        .arg("offline")
        .args(SHORT)
        .args(["--no-plots", "--out", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(st.status.success());
    std::fs::read_to_string(dir.join("metrics.csv")).unwrap()
}

/// The sample count of the histogram of `series`.
fn count(hists: &[StoredHistogram], series: Series) -> u64 {
    let h = loop_stats::find(hists, series);
    h.unwrap_or_else(|| panic!("no histogram {series}"))
        .summary
        .count
}

fn check_run(name: &str, strategy: &str) {
    let (dir, r, out) = run_loop(name, &["--wait", strategy]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "bench run failed: {stdout}\n{stderr}\nplant.log: {}\ncontroller.log: {}",
        std::fs::read_to_string(dir.join("plant.log")).unwrap_or_default(),
        std::fs::read_to_string(dir.join("controller.log")).unwrap_or_default()
    );
    assert_eq!(r.exit_codes.plant, Some(0));
    assert_eq!(r.exit_codes.controller, Some(0));
    // The processes loaded the run's resolved configuration, written beside it.
    let written = loop_core::Config::load(Some(&dir.join("config.toml")), &[]).unwrap();
    assert_eq!(
        written, r.config,
        "config.toml is the configuration of the run"
    );
    let p = r.plant.as_ref().expect("plant report");
    let c = r.controller.as_ref().expect("controller report");
    assert_eq!(c.wait.name(), strategy);
    // Every trial tick is answered or counted as a miss.
    let ticks = p.trial_ticks;
    assert_eq!(ticks, 1000);
    assert_eq!(p.answered + p.missed, ticks);
    assert_eq!(p.restarts, 0);
    // Every miss has exactly one cause.
    assert_eq!(p.misses_by_cause.total(), p.missed);
    // The controller answered every trial state it did not skip.
    assert_eq!(
        c.answered + c.skipped,
        ticks,
        "controller answered + skipped = trial ticks"
    );
    assert!(
        c.ready_answers >= 1,
        "the plant started on the controller's READY"
    );
    assert_eq!(c.checkpoints_written, 2, "a checkpoint after each trial");
    // The run equals its offline replay, faults included, to the last bit.
    let replay = r.replay.as_ref().expect("the run was replayed");
    assert!(replay.identical, "replay: {replay:?}");
    assert_eq!(replay.trials_compared, 2);
    // metrics.csv equals, file for file, the offline experiment replayed
    // with the run's own misses and skips; with none, the plain one.
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert!(!p.missed_ticks_truncated && !c.skipped_ticks_truncated);
    let faults = ilc::FaultPattern {
        missed: p.missed_ticks.iter().copied().collect(),
        skipped: c.skipped_ticks.iter().copied().collect(),
    };
    let faulted = ilc::run_lockstep_with_faults(&r.config, &faults, |_| {}).unwrap();
    assert_eq!(
        metrics,
        bench_report::files::metrics_csv(&faulted.metrics),
        "metrics.csv must equal the offline replay with the run's {} misses and {} skips",
        p.missed,
        c.skipped
    );
    if p.missed == 0 && c.skipped == 0 {
        assert_eq!(
            metrics,
            offline_metrics(name),
            "zero misses: metrics.csv must equal bench offline's"
        );
    }
    // Histograms hold one sample per answered tick.
    assert_eq!(
        count(&p.histograms, Series::PlantWakeLatency),
        p.ticks,
        "one wake sample per tick, holds included"
    );
    assert_eq!(count(&p.histograms, Series::StateToTorque), p.answered);
    assert_eq!(count(&c.histograms, Series::ControllerCompute), c.answered);
    // The observer logged both streams and counted what it lost.
    let o = r.observer.as_ref().expect("observer counts");
    assert_eq!(o.states_logged + o.states_lost, ticks);
    let lines = std::fs::read_to_string(dir.join("samples-state.csv"))
        .unwrap()
        .lines()
        .count() as u64;
    assert_eq!(lines, 1 + o.states_logged);
    // No iceoryx2 node of the run is left.
    let left = loop_transport::nodes_with_prefix(&prefix(name));
    assert!(left.is_empty(), "nodes left behind: {left:?}");
}

#[test]
fn event_strategy_closes_the_loop() {
    let _serial = crate::support::exclusive();
    check_run("event", "event");
}

#[test]
fn spin_strategy_closes_the_loop() {
    let _serial = crate::support::exclusive();
    check_run("spin", "spin");
}

#[test]
fn hybrid_strategy_closes_the_loop() {
    let _serial = crate::support::exclusive();
    check_run("hybrid", "hybrid");
}

#[test]
fn no_allocation_by_project_code_in_real_time_cycles() {
    let _serial = crate::support::exclusive();
    let (dir, r, out) = run_loop("alloc", &[]);
    crate::support::assert_succeeded(&out);
    let (p, c) = (r.plant.as_ref().unwrap(), r.controller.as_ref().unwrap());
    for (role, a, cycles) in [
        ("plant", &p.allocations, p.ticks),
        ("controller", &c.allocations, c.answered),
    ] {
        assert!(
            a.counter_installed,
            "{role}: counting allocator must be installed"
        );
        assert_eq!(a.cycles, cycles, "{role}: every cycle counted {a:?}");
        assert_eq!(
            a.project_count, 0,
            "{role}: the project's code allocated in the real-time cycle: {a:?}"
        );
        // iceoryx2's own allocations are measured, and served by the
        // real-time pool: none reaches the system allocator.
        assert!(
            a.ipc_count >= cycles,
            "{role}: iceoryx2 loans a handle per sample: {a:?}"
        );
        assert_eq!(
            a.system_count, 0,
            "{role}: allocations of the real-time cycles reached the system allocator: {a:?}"
        );
        assert!(
            a.pool.served >= a.ipc_count,
            "{role}: the pool served them: {a:?}"
        );
        assert!(a.pool.high_water_bytes > 0, "{role}: {a:?}");
        assert_eq!(a.pool.exhausted, 0, "{role}: {a:?}");
    }
    let summary = String::from_utf8_lossy(&out.stdout);
    assert!(
        summary.contains("inside iceoryx2"),
        "the summary reports iceoryx2's allocations"
    );
    assert!(
        summary.contains("0 allocations reached the system allocator on real-time threads"),
        "{summary}"
    );
    let _ = dir;
}

#[test]
fn the_pd_law_closes_the_loop_learns_nothing_and_equals_its_replay() {
    let _serial = crate::support::exclusive();
    let (dir, r, out) = run_loop("pd", &["--set", "controller.law=pd"]);
    crate::support::assert_succeeded(&out);
    assert_eq!(r.config.controller.law.as_str(), "pd");
    let replay = r.replay.as_ref().expect("the run was replayed");
    assert!(replay.identical, "{replay:?}");
    assert_eq!(replay.trials_compared, 2);
    let c = r.controller.as_ref().unwrap();
    assert_eq!(c.allocations.project_count, 0, "{:?}", c.allocations);
    assert_eq!(c.allocations.system_count, 0, "{:?}", c.allocations);
    assert_eq!(c.memory_copies_on_rt_thread, 0);
    // The shell ran the law's between-trials half once per trial, timed.
    let b = c.between_trials;
    assert_eq!((b.calls, b.budget_ns), (2, 50_000_000), "{b:?}");
    assert!(b.max_ns > 0 && b.max_ns <= b.total_ns, "{b:?}");
    // With no miss, a law that learns nothing runs trial 2 as trial 1.
    let p = r.plant.as_ref().unwrap();
    if p.missed == 0 && c.skipped == 0 {
        assert_eq!(r.trials[0].max_abs_e, r.trials[1].max_abs_e);
    }
    let _ = dir;
}

#[test]
fn the_noilc_law_learns_between_trials_in_real_time_and_equals_its_replay() {
    let _serial = crate::support::exclusive();
    let (dir, r, out) = run_loop("noilc", &["--set", "controller.law=noilc"]);
    crate::support::assert_succeeded(&out);
    let replay = r.replay.as_ref().expect("the run was replayed");
    assert!(replay.identical, "{replay:?}");
    assert_eq!(replay.trials_compared, 2);
    let c = r.controller.as_ref().unwrap();
    assert_eq!(c.allocations.project_count, 0, "{:?}", c.allocations);
    assert_eq!(c.allocations.system_count, 0, "{:?}", c.allocations);
    assert_eq!(c.memory_copies_on_rt_thread, 0);
    // The plant held after trial 1 while the reporter computed trial 2's
    // feedforward, which the real-time thread received.
    let b = c.between_trials;
    assert_eq!(b.calls, 2, "{b:?}");
    let p = r.plant.as_ref().unwrap();
    assert!(p.hold_ticks > 0, "the plant never held");
    if p.missed <= u64::from(r.config.controller.learn_max_misses) {
        let (one, two) = (r.trials[0].max_abs_e, r.trials[1].max_abs_e);
        assert!(
            (0..one.len()).all(|j| two[j] < 0.5 * one[j]),
            "{one:?} -> {two:?}"
        );
    }
    let _ = dir;
}

#[test]
fn an_unknown_law_is_refused_before_the_loop_starts() {
    let (code, err) =
        crate::support::bench_status(&["run", "--no-plots", "--set", "controller.law=nope"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("config key `controller.law` = \"nope\"") && err.contains("do-ilc, pd, noilc"),
        "{err}"
    );
    assert!(!err.contains("plant:"), "no process was started: {err}");
}

#[test]
fn minimal_pingpong_measures_the_raw_iceoryx2_round_trip() {
    let _serial = crate::support::exclusive();
    // A short run of the honest floor: two processes, raw iceoryx2.
    let out = bench()
        .args(["pingpong", "--minimal", "--duration", "1"])
        .output()
        .unwrap();
    crate::support::assert_succeeded(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    let row = text
        .lines()
        .find(|l| l.starts_with("minimal_pingpong_round_trip"))
        .unwrap_or_else(|| panic!("no minimal row in:\n{text}"));
    let count: u64 = row.split_whitespace().nth(1).unwrap().parse().unwrap();
    // 1 s at 1 kHz: nearly every ping answered (a VM stall may cost a few).
    assert!((900..=1000).contains(&count), "{row}");
}

#[test]
fn controller_with_another_config_is_refused() {
    let _serial = crate::support::exclusive();
    let pfx = prefix("mismatch");
    let set = format!("services.prefix={pfx}");
    let mut plant = bench()
        .args([
            "plant",
            "--set",
            "task.trials=2",
            "--set",
            "task.trial-seconds=0.5",
            "--set",
            &set,
            "--connect-timeout",
            "10",
        ])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let out = bench()
        .args([
            "controller",
            "--set",
            "task.trials=2",
            "--set",
            "task.trial-seconds=0.25",
            "--set",
            &set,
            "--connect-timeout",
            "10",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(loop_transport::process::REFUSED_AT_CONNECT as i32),
        "{err}"
    );
    assert!(
        err.contains("ticks-per-trial: plant has 500, controller has 250"),
        "{err}"
    );
    // Another period too.
    let out = bench()
        .args([
            "controller",
            "--set",
            "task.trials=2",
            "--set",
            "task.trial-seconds=0.5",
            "--set",
            "task.period-us=500",
            "--set",
            "plant.deadline-us=500",
            "--set",
            &set,
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(loop_transport::process::REFUSED_AT_CONNECT as i32),
        "{err}"
    );
    assert!(
        err.contains("period-ns: plant has 1000000, controller has 500000"),
        "{err}"
    );
    loop_platform::sys::send_signal(plant.id(), libc::SIGTERM).unwrap();
    let st = plant.wait().unwrap();
    assert!(
        st.code().is_some(),
        "plant ended by the signal handler, not killed"
    );
    assert!(loop_transport::nodes_with_prefix(&pfx).is_empty());
}

fn spawn_pair(name: &str) -> (std::process::Child, std::process::Child, String) {
    let pfx = prefix(name);
    let set = format!("services.prefix={pfx}");
    let common = [
        "--set",
        "task.trials=100",
        "--set",
        "task.trial-seconds=1.0",
        "--set",
    ];
    let plant = bench()
        .arg("plant")
        .args(common)
        .arg(&set)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let ck = tmp(&format!("{name}-ck"));
    std::fs::create_dir_all(&ck).unwrap();
    let ctrl = bench()
        .arg("controller")
        .args(["--checkpoint", ck.join("checkpoint.json").to_str().unwrap()])
        .args(common)
        .arg(&set)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    (plant, ctrl, pfx)
}

fn signal(child: &std::process::Child, sig: i32) {
    let _ = loop_platform::sys::send_signal(child.id(), sig);
}

#[test]
fn sigterm_to_the_plant_stops_both_cleanly() {
    let _serial = crate::support::exclusive();
    let (plant, ctrl, pfx) = spawn_pair("sigterm");
    // Mid-trial, whatever the machine's speed.
    let watch = crate::support::StateWatch::open(&pfx);
    watch.until_tick(1, 500);
    drop(watch);
    signal(&plant, libc::SIGTERM);
    let p = plant.wait_with_output().unwrap();
    let c = ctrl.wait_with_output().unwrap();
    let (pe, ce) = (
        String::from_utf8_lossy(&p.stderr),
        String::from_utf8_lossy(&c.stderr),
    );
    assert_eq!(p.status.code(), Some(0), "plant: {pe}");
    assert!(pe.contains("StoppedBySignal"), "{pe}");
    // The controller was told, and stopped cleanly too.
    assert_eq!(c.status.code(), Some(0), "controller: {ce}");
    assert!(ce.contains("PlantStopped"), "{ce}");
    assert!(
        loop_transport::nodes_with_prefix(&pfx).is_empty(),
        "no iceoryx2 node left"
    );
}

#[test]
fn sigint_to_the_controller_is_reported_by_the_plant() {
    let _serial = crate::support::exclusive();
    let (plant, ctrl, pfx) = spawn_pair("sigint");
    let watch = crate::support::StateWatch::open(&pfx);
    watch.until_tick(1, 500);
    drop(watch);
    signal(&ctrl, libc::SIGINT);
    let c = ctrl.wait_with_output().unwrap();
    let p = plant.wait_with_output().unwrap();
    let (pe, ce) = (
        String::from_utf8_lossy(&p.stderr),
        String::from_utf8_lossy(&c.stderr),
    );
    assert_eq!(c.status.code(), Some(0), "controller: {ce}");
    // The plant saw its peer leave mid-run: a documented non-zero code.
    assert_eq!(
        p.status.code(),
        Some(loop_transport::process::PEER_LOST as i32),
        "plant: {pe}"
    );
    assert!(pe.contains("ControllerLeft"), "{pe}");
    assert!(
        loop_transport::nodes_with_prefix(&pfx).is_empty(),
        "no iceoryx2 node left"
    );
}

/// `bench scale` runs the real loop at each rate and side by side; its
/// figures are the fold of the loops' own reports, each trial keeps its
/// 3000 ticks, and the offline check's discrete law moves with the period.
#[test]
fn scale_sweeps_rates_and_loops_with_true_counts() {
    let _serial = crate::support::exclusive();
    use bench::lab::scale::{cell_figures, verdicts, LoopOutcome};
    use bench_report::scale::{ScaleReport, Sweep};
    let dir = tmp("scale");
    let out = bench()
        .args(["scale", "--rates", "1000,4000", "--waits", "event"])
        .args(["--placements", "split", "--loops", "2", "--trials", "1"])
        .args(["--offline-trials", "3", "--floor-seconds", "0.5"])
        .args(["--out", dir.to_str().unwrap()])
        .args(["--set", &format!("services.prefix={}", prefix("scale"))])
        .output()
        .expect("bench scale starts");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let text = std::fs::read_to_string(dir.join("report.json")).expect("report.json");
    let r: ScaleReport = serde_json::from_str(&text).expect("a scale report");
    let sweeps: Vec<(Sweep, u64, u32)> = r
        .cells
        .iter()
        .map(|c| (c.sweep, c.rate_hz, c.loops))
        .collect();
    assert_eq!(
        sweeps,
        [
            (Sweep::Rate, 1000, 1),
            (Sweep::Rate, 4000, 1),
            (Sweep::Loops, 1000, 2)
        ]
    );
    for c in &r.cells {
        assert_eq!(c.period_us, 1_000_000 / c.rate_hz);
        assert_eq!(
            c.deadline_us, c.period_us,
            "the default deadline is the period"
        );
        assert_eq!(
            c.figures.ticks,
            3000 * c.loops as u64,
            "{}: 3000 ticks a trial",
            c.rate_hz
        );
        assert!(c.figures.replay_identical, "{c:?}");
        let floor = c.floor.expect("each cell measures its floor");
        assert_eq!(
            floor.ticks,
            c.rate_hz / 2,
            "0.5 s of ticks at the cell's rate"
        );
        assert!(floor.cpu.total_ns() > 0.0, "{floor:?}");
        assert_eq!(c.seats.len(), c.loops as usize);
        let runs: Vec<bench_report::run::RunReport> = c
            .seats
            .iter()
            .map(|s| {
                let t = std::fs::read_to_string(dir.join(&s.dir).join("report.json")).unwrap();
                serde_json::from_str(&t).unwrap()
            })
            .collect();
        let outcomes: Vec<_> = runs.iter().map(LoopOutcome::of).collect();
        assert_eq!(
            cell_figures(&outcomes),
            c.figures,
            "the cell is the fold of its loops"
        );
        for (run, seat) in runs.iter().zip(&c.seats) {
            assert_eq!(run.config.services.prefix, seat.prefix);
            assert_eq!(run.config.ticks_per_trial(), 3000);
            let h = &run.plant.as_ref().unwrap().hygiene.counts;
            let cpu_ns = h.user_cpu_ns + h.system_cpu_ns;
            // The plant integrates every tick: it burns CPU, and one thread
            // cannot burn more than the wall time its run took.
            assert!(
                cpu_ns > 0 && (cpu_ns as f64) < run.wall_s * 1e9,
                "{h:?} in {} s",
                run.wall_s
            );
        }
        match c.figures.plant_syscalls_per_tick {
            Some(n) => assert!(n >= 1.0, "the plant sleeps every tick: {n}"),
            None => {
                eprintln!("NOTE: SKIPPED the system-call count (no tracepoint counter)");
                assert!(
                    std::env::var_os("CI").is_none(),
                    "CI runs as root with tracefs"
                );
            }
        }
    }
    let loops = &r.cells[2];
    assert_ne!(loops.seats[0].prefix, loops.seats[1].prefix);
    assert_eq!(r.verdicts, verdicts(&r.cells));
    assert_eq!(r.verdicts.len(), 2);
    let rates: Vec<u64> = r.offline.iter().map(|o| o.rate_hz).collect();
    assert_eq!(rates, [1000, 4000]);
    assert!(r.offline.iter().all(|o| o.trials == 3));
    // The discrete law moves with T: the paper gain at Nyquist is 1 + 2T
    // to first order (1.002 at 1 kHz, 1.0005 at 4 kHz).
    assert!(
        (r.offline[0].paper_at_nyquist - 1.002).abs() < 1e-6,
        "{:?}",
        r.offline[0]
    );
    assert!(
        (r.offline[1].paper_at_nyquist - 1.0005).abs() < 1e-6,
        "{:?}",
        r.offline[1]
    );
    let md = std::fs::read_to_string(dir.join("scale.md")).unwrap();
    assert!(
        md.contains("## Rate sweep") && md.contains("## Loop sweep"),
        "{md}"
    );
    assert!(md.contains("## Learning offline"), "{md}");
    for png in ["scale_rate.png", "scale_loops.png"] {
        let b = std::fs::read(dir.join(png)).unwrap();
        assert_eq!(&b[..4], b"\x89PNG", "{png}");
    }
}
