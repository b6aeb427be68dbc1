//! The loop across two hosts (docs/cross-host.md): `bench cross-host` makes
//! two network and mount namespaces with private /dev/shm and iceoryx2
//! roots, joined by a veth pair, and runs plant and bridge on one, the
//! controller and bridge on the other, over mutual TLS. Needs root and
//! `loop-bridge` beside `bench` (`cargo test --workspace` builds both).
//!
//! Every assertion is a count, an equality or a bound that holds on any
//! machine: the misses an injected fault must cause are named tick by tick,
//! and noise can only add to them.

use bench_report::cross_host::CrossHostReport;
use bench_report::run::RunReport;
use loop_core::TickId;
use loop_stats::bridge_report::{BridgeReport, BridgeSide};
use std::collections::HashSet;
use std::path::PathBuf;
use std::process::Output;

/// True when this test may run; a test that cannot says so loudly, and
/// fails in CI (which runs as root).
fn can_make_hosts(test: &str) -> bool {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let root = status
        .lines()
        .find(|l| l.starts_with("Uid:"))
        .and_then(|l| l.split_whitespace().nth(2))
        == Some("0");
    let bridge = PathBuf::from(env!("CARGO_BIN_EXE_bench")).with_file_name("loop-bridge");
    if root && bridge.is_file() {
        return true;
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "CI must run the cross-host tests: as root, after cargo test --workspace built loop-bridge"
    );
    eprintln!(
        "SKIPPED {test}: needs root (namespaces) and {} (cargo test --workspace)",
        bridge.display()
    );
    false
}

/// Runs `bench cross-host` with `args` into a fresh folder; its report and
/// the run's, and the process output.
fn cross_host(name: &str, args: &[&str]) -> (PathBuf, CrossHostReport, Option<RunReport>, Output) {
    let dir = std::env::temp_dir().join(format!("puma-xhost-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // A network's room, as the deployment pair gives it: a stall of the
    // link's retransmission does not end the run.
    let room = [
        "--set",
        "controller.watchdog-ms=5000",
        "--set",
        "plant.peer-lost-misses=5000",
    ];
    let out = crate::support::bench()
        .arg("cross-host")
        .args(["--out", dir.to_str().unwrap(), "--floor-count", "500"])
        .args(room)
        .args(args)
        .output()
        .expect("bench cross-host starts");
    let log = |f: &str| std::fs::read_to_string(dir.join(f)).unwrap_or_default();
    let Some(report) = std::fs::read(dir.join("cross-host.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<CrossHostReport>(&b).ok())
    else {
        panic!(
            "{name}: no cross-host.json: {}\nrun.err: {}\nplant-side: {}\ncontroller-side: {}",
            String::from_utf8_lossy(&out.stderr),
            log("run.err"),
            log("bridge-plant-side.log"),
            log("bridge-controller-side.log")
        );
    };
    let run = std::fs::read(dir.join("run/report.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    (dir, report, run, out)
}

fn bridge(r: &CrossHostReport, side: BridgeSide) -> &BridgeReport {
    r.bridges
        .iter()
        .find(|b| b.side == side)
        .unwrap_or_else(|| panic!("no {side:?} bridge report: {r:?}"))
}

/// The longest run of consecutive ticks in `ticks` (one trial's).
fn longest_run(ticks: &[TickId]) -> usize {
    let (mut best, mut run) = (0, 0);
    for (i, t) in ticks.iter().enumerate() {
        let next = i > 0 && ticks[i - 1].trial == t.trial && ticks[i - 1].index + 1 == t.index;
        run = if next { run + 1 } else { 1 };
        best = best.max(run);
    }
    best
}

#[test]
#[ignore = "tier 2 (docs/tests.md): two namespace hosts, 30 s"]
fn a_loop_across_two_hosts_completes_and_equals_its_replay() {
    if !can_make_hosts("a_loop_across_two_hosts_completes_and_equals_its_replay") {
        return;
    }
    let _serial = crate::support::exclusive();
    let (dir, r, run, out) = cross_host("complete", &["--trials", "2", "--trial-seconds", "2"]);
    assert_eq!(
        r.run_exit,
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success());
    assert!(r.tls, "mutual TLS by default");
    assert_eq!(
        r.bridge_exits,
        vec![Some(0), Some(0)],
        "both bridges stopped cleanly"
    );
    let run = run.expect("the run's report");
    let replay = run.replay.as_ref().expect("the run was replayed");
    assert!(replay.identical, "replay: {replay:?}");
    assert_eq!(replay.trials_compared, 2);
    let p = run.plant.as_ref().unwrap();
    assert_eq!(p.trial_ticks, 4000);
    assert_eq!(p.answered + p.missed, p.trial_ticks);
    assert_eq!(
        p.misses_by_cause.total(),
        p.missed,
        "every miss has one cause"
    );
    assert_eq!(
        p.rejected_torques, 0,
        "no torque of another seq or trial applied"
    );
    // The bridges' accounting: the plant's side served the contract, and
    // every answered tick's torque crossed with its round trip measured.
    let ps = bridge(&r, BridgeSide::PlantSide);
    let cs = bridge(&r, BridgeSide::ControllerSide);
    assert!(ps.contract_queries >= 1);
    let torques_in = &ps.streams.iter().find(|s| s.stream == "torque").unwrap();
    assert!(torques_in.forwarded >= p.answered, "{torques_in:?}");
    let rtt = ps.network_round_trip.expect("round trips measured");
    assert!(rtt.count >= p.answered);
    for s in ps.streams.iter().chain(&cs.streams) {
        assert_eq!(s.undecodable, 0, "{s:?}");
        assert!(
            s.pool && s.allocations_per_sample < 64.0,
            "allocations per sample are counted, from a pool: {s:?}"
        );
        if s.stream != "telemetry" {
            assert!(s.steady_samples > 0, "{s:?}");
            assert_eq!(s.steady_system_allocations, 0, "{s:?}");
        }
    }
    let a = r.bridge_allocations_per_sample;
    assert_eq!((a.plant_side, a.controller_side), (Some(0.0), Some(0.0)));
    // The network lies inside state-to-torque: its p50 is at least the bridges' round trip p50.
    let s2t = r.state_to_torque.expect("state-to-torque");
    assert!(s2t.p50_ns >= rtt.p50_ns, "{s2t:?} vs {rtt:?}");
    let floor = r.floor.as_ref().expect("the zenoh floor");
    assert_eq!(floor.sent, 500);
    assert!(floor.round_trip.count + floor.lost == 500);
    assert!(r.p50_over_floor.is_some_and(|x| x > 0.0));
    // bench watch on the controller's host saw telemetry that crossed the bridge.
    let watch = r
        .watch
        .as_ref()
        .expect("bench watch --once --json across the bridge");
    assert!(
        watch["snapshot"].as_u64().is_some_and(|n| n >= 1),
        "{watch}"
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
#[ignore = "tier 2 (docs/tests.md): two namespace hosts, 30 s"]
fn the_link_down_for_200_ms_is_ridden_out_with_its_misses_counted() {
    if !can_make_hosts("the_link_down_for_200_ms_is_ridden_out_with_its_misses_counted") {
        return;
    }
    let _serial = crate::support::exclusive();
    // The controller's watchdog and the plant's loss limit (set for every
    // test) are above the outage and the retransmission after it: the run
    // rides it out.
    let (dir, r, run, out) = cross_host(
        "link-down",
        &[
            "--trials",
            "3",
            "--trial-seconds",
            "2",
            "--link-down-at-s",
            "4",
            "--link-down-ms",
            "200",
        ],
    );
    assert_eq!(
        r.run_exit,
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let outage = r.link_outage.as_ref().expect("the link went down");
    assert!(outage.measured_ms >= 200.0, "{outage:?}");
    assert_eq!(r.bridge_exits, vec![Some(0), Some(0)], "nothing crashed");
    let run = run.expect("the run's report");
    let p = run.plant.as_ref().unwrap();
    assert_eq!(p.answered + p.missed, p.trial_ticks);
    assert!(
        p.missed >= 150,
        "a 200 ms outage at 1 kHz: {} misses",
        p.missed
    );
    assert_eq!(p.misses_by_cause.total(), p.missed);
    assert_eq!(p.rejected_torques, 0);
    // It held the last torque for plant.fallback-max-misses ticks, then
    // braked: the outage is one run of misses longer than that.
    let fallback = run.config.plant.fallback_max_misses as usize;
    assert!(
        longest_run(&p.missed_ticks) > fallback + 100,
        "longest run of misses"
    );
    let replay = run.replay.as_ref().expect("replayed");
    assert!(replay.identical, "{replay:?}");
    let _ = std::fs::remove_dir_all(dir);
}

/// The faulted ticks of the plant-side bridge's fates: dropped, and
/// delayed by `late_ns` or more (trial ticks only).
fn faulted(ps: &BridgeReport, late_ns: u64) -> (Vec<TickId>, Vec<TickId>) {
    let tick = |f: &loop_stats::bridge_report::InjectedFate| TickId {
        trial: f.trial,
        index: f.index,
    };
    let trial = ps.fates.iter().filter(|f| f.trial > 0);
    let dropped = trial.clone().filter(|f| f.delay_ns.is_none()).map(tick);
    let late = trial.filter(|f| f.delay_ns.is_some_and(|d| d >= late_ns));
    (dropped.collect(), late.map(tick).collect())
}

/// Runs the loop with `delay ± jitter` us and `loss` on the torques the
/// plant's host receives; checks what holds whatever the machine: each
/// dropped tick and each tick delayed past the deadline is a miss booked
/// to the network (or to a late wake of the plant), no late torque is
/// applied, every answer carries the smallest delay, and the replay equals
/// the run. Returns the dropped and late counts.
fn faulted_run(name: &str, delay: u64, jitter: u64, loss: &str) -> (usize, usize) {
    let (dir, r, run, out) = cross_host(
        name,
        &[
            "--trials",
            "2",
            "--trial-seconds",
            "2",
            "--inject-delay-us",
            &delay.to_string(),
            "--inject-jitter-us",
            &jitter.to_string(),
            "--inject-loss",
            loss,
            "--inject-seed",
            "7",
        ],
    );
    assert_eq!(
        r.run_exit,
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = run.expect("the run's report");
    let p = run.plant.as_ref().unwrap();
    let ps = bridge(&r, BridgeSide::PlantSide);
    assert!(!ps.fates_truncated && ps.injected.is_some());
    let deadline_ns = run.config.plant.deadline_us * 1000;
    let (dropped, late) = faulted(ps, deadline_ns);
    let missed: HashSet<TickId> = p.missed_ticks.iter().copied().collect();
    for t in dropped.iter().chain(&late) {
        assert!(
            missed.contains(t),
            "tick {t:?} was faulted and must be a miss"
        );
    }
    let c = p.misses_by_cause;
    assert!(
        c.unanswered + c.delivery_late + c.plant_woke_late >= (dropped.len() + late.len()) as u64,
        "faulted ticks are booked to the network (unanswered, delivery late) or to a late plant wake: {c:?}, {} dropped, {} late",
        dropped.len(),
        late.len()
    );
    assert_eq!(p.misses_by_cause.total(), p.missed);
    assert_eq!(
        p.rejected_torques, 0,
        "a late torque is stale, never applied to another tick"
    );
    assert!(
        p.stale_torques >= late.len() as u64 / 2,
        "late torques arrive and are refused as stale"
    );
    let s2t = r.state_to_torque.expect("state-to-torque");
    assert!(
        s2t.min_ns >= (delay - jitter) * 1000,
        "every answer carries the smallest delay: {s2t:?}"
    );
    let replay = run.replay.as_ref().expect("replayed");
    assert!(replay.identical, "{replay:?}");
    eprintln!(
        "{name}: {} dropped, {} past the deadline, causes {c:?}",
        dropped.len(),
        late.len()
    );
    let _ = std::fs::remove_dir_all(dir);
    (dropped.len(), late.len())
}

#[test]
#[ignore = "tier 2 (docs/tests.md): two namespace hosts, 30 s"]
fn a_delay_of_300_us_with_100_us_jitter_and_1_percent_loss_misses_the_lost_ticks() {
    if !can_make_hosts(
        "a_delay_of_300_us_with_100_us_jitter_and_1_percent_loss_misses_the_lost_ticks",
    ) {
        return;
    }
    let _serial = crate::support::exclusive();
    // Within the 1 ms deadline the delay alone misses nothing; each lost
    // torque misses its tick, unanswered.
    let (dropped, late) = faulted_run("netem-like", 300, 100, "0.01");
    assert!(dropped >= 10, "1 % of 4000 trial ticks (seed 7): {dropped}");
    assert_eq!(
        late, 0,
        "no delay of 400 us or less passes a 1000 us deadline"
    );
}

#[test]
#[ignore = "tier 2 (docs/tests.md): two namespace hosts, 30 s"]
fn a_torque_delayed_past_the_deadline_is_a_delivery_miss_and_never_applied() {
    if !can_make_hosts("a_torque_delayed_past_the_deadline_is_a_delivery_miss_and_never_applied") {
        return;
    }
    let _serial = crate::support::exclusive();
    // 700 ± 500 us: a fifth of the torques arrive after the 1 ms deadline.
    let (_, late) = faulted_run("late", 700, 500, "0.005");
    assert!(
        late >= 400,
        "about 20 % of 4000 trial ticks (seed 7): {late}"
    );
}

#[test]
fn a_bridge_with_a_certificate_of_another_authority_is_refused() {
    if !can_make_hosts("a_bridge_with_a_certificate_of_another_authority_is_refused") {
        return;
    }
    let _serial = crate::support::exclusive();
    let (dir, r, _, out) = cross_host("rogue", &["--fault-rogue-certificate"]);
    let f = r.refusal.as_ref().expect("the refusal check ran");
    assert!(out.status.success(), "refused as it must be: {f:?}");
    assert!(matches!(f.exit_code, Some(c) if c != 0), "{f:?}");
    assert!(f.message.contains("cannot open the zenoh session"), "{f:?}");
    assert_eq!(f.contract_queries, 0, "nothing crossed: {f:?}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
#[ignore = "tier 2 (docs/tests.md): two namespace hosts, 45 s"]
fn hosts_of_different_loops_are_refused_with_the_difference_named() {
    if !can_make_hosts("hosts_of_different_loops_are_refused_with_the_difference_named") {
        return;
    }
    let _serial = crate::support::exclusive();
    let (dir, r, _, out) = cross_host(
        "contract",
        &[
            "--set",
            "task.trials=2",
            "--set",
            "task.trial-seconds=1",
            "--controller-set",
            "task.trials=3",
        ],
    );
    assert!(!out.status.success());
    assert_ne!(r.run_exit, Some(0));
    assert_eq!(
        r.bridge_exits.get(1),
        Some(&Some(5)),
        "refused at connect: {r:?}"
    );
    let log = std::fs::read_to_string(dir.join("bridge-controller-side.log")).unwrap();
    assert!(
        log.contains("trials: the plant's side has 2, this side has 3"),
        "{log}"
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
#[ignore = "tier 2 (docs/tests.md): two namespace hosts, 30 s"]
fn a_six_joint_urdf_arm_crosses_the_hosts_in_samples_of_its_size() {
    if !can_make_hosts("a_six_joint_urdf_arm_crosses_the_hosts_in_samples_of_its_size") {
        return;
    }
    let _serial = crate::support::exclusive();
    let (dir, r, _, out) = cross_host(
        "ur5",
        &["--robot", "ur5", "--trials", "2", "--trial-seconds", "2"],
    );
    assert_eq!(
        r.run_exit,
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(r.bridge_exits, vec![Some(0), Some(0)]);
    let run: RunReport<6> = serde_json::from_slice(
        &std::fs::read(dir.join("run/report.json")).expect("the run's report"),
    )
    .expect("a report of 6 joints");
    // Every joint's metrics, trial by trial, have the bits of the offline loop
    // with the run's own misses: a joint's torque or state lost or altered on
    // the way moves that joint off its replay. Whether trial 2 beats trial 1
    // is the misses' to decide on a loaded machine, not the bridge's.
    let replay = run.replay.as_ref().expect("the run was replayed");
    assert!(replay.identical, "replay: {replay:?}");
    assert_eq!(replay.trials_compared, 2);
    let p = run.plant.as_ref().unwrap();
    assert_eq!(p.trial_ticks, 4000);
    assert_eq!(p.answered + p.missed, p.trial_ticks);
    assert_eq!(p.rejected_torques, 0);
    // Every sample crossed at the UR5's size, and the contract says 6 joints.
    let floor = r.floor.as_ref().expect("the zenoh floor");
    assert_eq!(
        (floor.ping_bytes, floor.pong_bytes),
        (
            loop_core::wire::joint_state_size(6),
            loop_core::wire::torque_command_size(6) + 24
        )
    );
    for side in [BridgeSide::PlantSide, BridgeSide::ControllerSide] {
        let b = bridge(&r, side);
        assert!(
            b.contract.iter().any(|l| l == "joints=6"),
            "{:?}",
            b.contract
        );
        for s in &b.streams {
            assert_eq!(s.undecodable, 0, "{s:?}");
            assert!(s.forwarded > 0, "{s:?}");
        }
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// True when Python's zenoh package is there (CI installs it, .ci/run).
fn python_zenoh_or_skip(test: &str) -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import zenoh"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return true;
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "CI must run {test}: python3 -m pip install eclipse-zenoh==1.10.2 (.ci/run)"
    );
    eprintln!("SKIPPED {test}: needs the Python package eclipse-zenoh (pip install eclipse-zenoh)");
    false
}

#[test]
#[ignore = "tier 2 (docs/tests.md): two namespace hosts, 30 s"]
fn an_outside_zenoh_client_reads_the_telemetry_by_the_documented_layout() {
    let _serial = crate::support::exclusive();
    let test = "an_outside_zenoh_client_reads_the_telemetry_by_the_documented_layout";
    if !can_make_hosts(test) || !python_zenoh_or_skip(test) {
        return;
    }
    let script = crate::support::repo().join("bench/scripts/zenoh-telemetry-reader.py");
    let reader = format!("python3 {} --count 8", script.display());
    let (dir, r, _, out) = cross_host("reader", &["--trials", "4", "--reader", &reader]);
    assert_eq!(
        r.run_exit,
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let x = r
        .reader
        .as_ref()
        .expect("cross-host.json reports the reader");
    assert_eq!(x.exit_code, Some(0), "the reader failed: {}", x.stderr);
    let snaps: Vec<serde_json::Value> = std::fs::read_to_string(&x.output)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(snaps.len() >= 8, "{} snapshots", snaps.len());
    let prefix = bridge(&r, BridgeSide::PlantSide)
        .state_key
        .trim_end_matches("/state")
        .to_string();
    let u = |v: &serde_json::Value| v.as_u64().unwrap();
    for (a, b) in snaps.iter().zip(&snaps[1..]) {
        assert_eq!(
            u(&b["number"]),
            u(&a["number"]) + 1,
            "one snapshot a second, none lost"
        );
        assert_eq!(b["key"], format!("{prefix}/telemetry"));
    }
    // The snapshot `bench watch` decoded with the project's own code, field
    // by field, as the outside reader decoded it from the page.
    let w = r.watch.as_ref().expect("the watch ran mid-run");
    let same = snaps
        .iter()
        .find(|s| s["number"] == w["snapshot"])
        .unwrap_or_else(|| panic!("the reader never saw snapshot {}", w["snapshot"]));
    for (ours, theirs) in [
        ("ticks", "ticks"),
        ("answered", "answered"),
        ("trial", "trial"),
        ("index", "index"),
        ("records_dropped", "records_dropped"),
        ("trial_max_abs_e", "trial_max_abs_e"),
    ] {
        assert_eq!(w[ours], same[theirs], "{ours}");
    }
    let causes = bench_report::watch::CAUSES;
    for (i, cause) in causes.iter().enumerate() {
        assert_eq!(
            w["misses_by_cause"][cause], same["misses_by_cause"][i],
            "{cause}"
        );
    }
    for (view, field) in [
        ("wake", "wake_ns"),
        ("state_to_torque", "state_to_torque_ns"),
    ] {
        for (i, q) in ["p50_us", "p99_us", "max_us"].iter().enumerate() {
            let ns = u(&same[field][i]) as f64;
            assert_eq!(w[view][q].as_f64(), Some(ns / 1e3), "{view}.{q}");
        }
    }
    // Each completed trial's largest |e|, as the plant saw every tick, is
    // at least the largest the controller's trial log has (the states it
    // received), and within 1 % of it.
    let logged: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("run/trials.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let last = snaps.last().unwrap();
    let (first, count) = (u(&last["recent_first_trial"]), u(&last["recent_count"]));
    assert!(count >= 2, "the reader saw {count} completed trials");
    for k in 0..count {
        let theirs = last["recent_max_abs_e"][k as usize].as_f64().unwrap();
        let trial = logged
            .iter()
            .find(|t| u(&t["trial"]) == first + k)
            .unwrap_or_else(|| panic!("trial {} is not in trials.jsonl", first + k));
        let ours = trial["max_abs_e"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .fold(0.0, f64::max);
        assert!(
            theirs >= ours && theirs <= ours * 1.01,
            "trial {}: the reader's {theirs} against the log's {ours}",
            first + k
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[ignore = "tier 2 (docs/tests.md): three namespace hosts, 30 s"]
fn through_a_router_killed_and_restarted_the_loop_rides_it_out_and_equals_its_replay() {
    let test = "through_a_router_killed_and_restarted_the_loop_rides_it_out_and_equals_its_replay";
    if !can_make_hosts(test) {
        return;
    }
    let _serial = crate::support::exclusive();
    let (dir, r, run, out) = cross_host(
        "router",
        &[
            "--router",
            "--trials",
            "3",
            "--trial-seconds",
            "2",
            "--router-down-at-s",
            "4",
            "--router-down-ms",
            "300",
        ],
    );
    assert_eq!(
        r.run_exit,
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(r.mode, "client");
    assert!(r.tls, "mutual TLS on both legs");
    let router = r.router.as_ref().expect("the router's report");
    assert_eq!(router.starts, 2, "started, killed, started again");
    assert_eq!(router.exits, vec![None, Some(0)], "killed, then stopped");
    assert_eq!(
        router.endpoints.len(),
        2,
        "one endpoint on each host's link"
    );
    for b in &r.bridges {
        assert!(
            b.listen.is_empty(),
            "a client listens on nothing: {:?}",
            b.listen
        );
        assert_eq!(b.connect.len(), 1);
        assert!(router.endpoints.contains(&b.connect[0]), "{:?}", b.connect);
        assert!(b.tls);
    }
    assert_eq!(
        r.bridge_exits,
        vec![Some(0), Some(0)],
        "both bridges rode it out"
    );
    let outage = r.router_outage.as_ref().expect("the router was killed");
    assert!(outage.measured_ms >= 300.0, "{outage:?}");
    let run = run.expect("the run's report");
    let p = run.plant.as_ref().unwrap();
    assert_eq!(p.trial_ticks, 6000);
    assert_eq!(
        p.answered + p.missed,
        p.trial_ticks,
        "every tick accounted for"
    );
    assert_eq!(p.misses_by_cause.total(), p.missed);
    assert_eq!(p.rejected_torques, 0);
    assert!(
        p.missed >= 250,
        "no router for 300 ms at 1 kHz: {} misses",
        p.missed
    );
    let fallback = run.config.plant.fallback_max_misses as usize;
    assert!(
        longest_run(&p.missed_ticks) > fallback,
        "one run of misses past the fallback: the brake took over"
    );
    let replay = run.replay.as_ref().expect("replayed");
    assert!(replay.identical, "{replay:?}");
    assert_eq!(replay.trials_compared, 3);
    let floor = r.floor.as_ref().expect("the floor, through the router too");
    assert_eq!(floor.round_trip.count + floor.lost, 500);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
#[ignore = "tier 2 (docs/tests.md): three namespace hosts, four loops, 30 s"]
fn four_loops_through_one_router_each_keep_their_own_samples_and_replay() {
    let test = "four_loops_through_one_router_each_keep_their_own_samples_and_replay";
    if !can_make_hosts(test) {
        return;
    }
    let _serial = crate::support::exclusive();
    let (dir, r, _, out) = cross_host(
        "loops",
        &[
            "--router",
            "--loops",
            "4",
            "--trials",
            "2",
            "--trial-seconds",
            "2",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(r.mode, "client");
    assert_eq!(r.loops.len(), 4);
    let keys: HashSet<&str> = r.loops.iter().map(|l| l.state_keys[0].as_str()).collect();
    let services: HashSet<&str> = r.loops.iter().map(|l| l.services_prefix.as_str()).collect();
    assert_eq!(
        (keys.len(), services.len()),
        (4, 4),
        "each loop its own keys and services"
    );
    for l in &r.loops {
        let name = &l.key_prefix;
        assert_eq!(l.run_exit, Some(0), "{name}");
        assert_eq!(l.bridge_exits, vec![Some(0), Some(0)], "{name}");
        assert_eq!(
            l.state_keys[0], l.state_keys[1],
            "{name}: both bridges on one key"
        );
        assert!(
            l.state_keys[0].starts_with(&format!("{name}/")),
            "{name}: {:?}",
            l.state_keys
        );
        assert!(
            l.contract_queries >= 1,
            "{name}: its controller side asked its plant side"
        );
        assert_eq!(l.trial_ticks, 4000, "{name}");
        assert_eq!(l.answered + l.missed, l.trial_ticks, "{name}");
        assert_eq!(
            l.rejected_torques, 0,
            "{name}: no torque of another loop applied"
        );
        // The controller's side delivers no more states than its own plant's
        // side sent: another loop's would come on top.
        assert!(
            l.states_forwarded[1] <= l.states_forwarded[0] && l.states_forwarded[1] > 0,
            "{name}: {:?}",
            l.states_forwarded
        );
        // A torque of another loop would have moved the arm off its replay.
        assert_eq!(l.replay_identical, Some(true), "{name}");
        let c = l.cpu_per_tick;
        assert!(
            c.plant_ns > 0.0 && c.controller_ns > 0.0 && c.plant_side_bridge_ns > 0.0,
            "{name}: {c:?}"
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}
