//! Faults injected for real: signals to real processes, real files.
//! Each case must end in a safe, reported state with nothing lost.

use loop_core::Config;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::support::bench;
use crate::support::StateWatch;

struct Case {
    dir: PathBuf,
    prefix: String,
    sets: Vec<String>,
}

impl Case {
    fn new(name: &str, trials: u32, trial_seconds: f64) -> Case {
        let dir = std::env::temp_dir().join(format!("puma-faults-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let prefix = format!("flt-{}-{name}", std::process::id());
        let sets = vec![
            format!("services.prefix={prefix}"),
            format!("task.trials={trials}"),
            format!("task.trial-seconds={trial_seconds:?}"),
        ];
        Case { dir, prefix, sets }
    }

    /// A case that SIGSTOPs the controller for 100 ms: a VM stall on top must
    /// not reach the loss limit (such a test is about riding the stop out,
    /// not about the limit), so the limit is raised to 2000 misses.
    fn riding_out_a_stop(name: &str, trials: u32, trial_seconds: f64) -> Case {
        Case::new(name, trials, trial_seconds).with_set("plant.peer-lost-misses=2000")
    }

    /// The same case with one more `--set`.
    fn with_set(mut self, set: &str) -> Case {
        self.sets.push(set.into());
        self
    }

    fn cfg(&self) -> Config {
        Config::load(None, &self.sets).unwrap()
    }

    fn set_args(&self) -> Vec<String> {
        self.sets
            .iter()
            .flat_map(|s| ["--set".to_string(), s.clone()])
            .collect()
    }

    fn plant(&self, extra: &[&str]) -> Child {
        bench()
            .arg("plant")
            .args(self.set_args())
            .args(["--stats-out", self.path("plant.json").to_str().unwrap()])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    fn controller(&self, tag: &str, extra: &[&str]) -> Child {
        bench()
            .arg("controller")
            .args(self.set_args())
            .args([
                "--checkpoint",
                self.path("checkpoint.json").to_str().unwrap(),
            ])
            .args([
                "--stats-out",
                self.path(&format!("controller-{tag}.json"))
                    .to_str()
                    .unwrap(),
            ])
            .args([
                "--metrics-out",
                self.path(&format!("trials-{tag}.jsonl")).to_str().unwrap(),
            ])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    fn path(&self, f: &str) -> PathBuf {
        self.dir.join(f)
    }

    fn json(&self, f: &str) -> Value {
        serde_json::from_slice(&std::fs::read(self.path(f)).unwrap_or_else(|e| panic!("{f}: {e}")))
            .unwrap()
    }

    fn trials(&self, tag: &str) -> Vec<ilc::TrialMetrics> {
        std::fs::read_to_string(self.path(&format!("trials-{tag}.jsonl")))
            .unwrap_or_default()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    /// Waits for both; asserts that both exited 0 (the loop recovered by
    /// itself) and returns the plant's and controller `a`'s reports.
    fn recovered(&self, plant: Child, ctrl: Child) -> (Value, Value) {
        let (cc, cerr) = finish(ctrl);
        let (pc, perr) = finish(plant);
        assert_eq!(pc, Some(0), "the loop recovered by itself: {perr}");
        assert_eq!(cc, Some(0), "{cerr}");
        (self.json("plant.json"), self.json("controller-a.json"))
    }

    fn wait_trials(&self, tag: &str, n: usize, limit: Duration) {
        let t = Instant::now();
        while self.trials(tag).len() < n {
            assert!(
                t.elapsed() < limit,
                "{n} trials not reported within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

fn signal(c: &Child, sig: i32) {
    let _ = loop_platform::sys::send_signal(c.id(), sig);
}

fn finish(c: Child) -> (Option<i32>, String) {
    let o: Output = c.wait_with_output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn u(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

/// A run's trials equal its replay's: as many, and every metric to the last bit.
fn assert_same_bits(run: &[ilc::TrialMetrics], replay: &[ilc::TrialMetrics]) {
    assert_eq!(
        run.len(),
        replay.len(),
        "trials in the run and in its replay"
    );
    for (a, b) in run.iter().zip(replay) {
        assert_eq!(a.bits(), b.bits(), "trial {}", a.trial);
    }
}

fn replay(cfg: &Config, plant: &Value, ctrl: &Value) -> Vec<ilc::TrialMetrics> {
    replay_run(cfg, plant, ctrl).metrics
}

fn replay_run(cfg: &Config, plant: &Value, ctrl: &Value) -> ilc::LockstepResult {
    let ticks = |v: &Value| -> std::collections::BTreeSet<loop_core::TickId> {
        serde_json::from_value(v.clone()).unwrap()
    };
    let faults = ilc::FaultPattern {
        missed: ticks(&plant["missed_ticks"]),
        skipped: ticks(&ctrl["skipped_ticks"]),
    };
    ilc::run_lockstep_with_faults(cfg, &faults, |_| {}).unwrap()
}

/// The learning state the resumed controller started from: the checkpoint
/// of trial 2 (memory, supervisor, best memory), kept aside by the test
/// before the resumed run overwrote it.
fn resumed_state(c: &Case) -> ilc::Resume {
    let cfg = c.cfg();
    let p = controller::checkpoint::load::<3>(&c.path("checkpoint-after-2.json"), &cfg).unwrap();
    ilc::Resume {
        first_trial: p.completed_trials + 1,
        memory: ilc::LearningMemory::from_sums(p.sums),
        supervisor: p.supervisor,
        best_memory: p.best_sums,
    }
}

fn no_nodes_left(prefix: &str) {
    let left = loop_transport::nodes_with_prefix(prefix);
    assert!(left.is_empty(), "iceoryx2 nodes left: {left:?}");
}

#[test]
fn controller_killed_plant_applies_fallback_and_stops_with_peer_lost() {
    let _serial = crate::support::exclusive();
    let c = Case::new("kill-ctrl", 10, 1.0);
    let plant = c.plant(&[]);
    let watch = StateWatch::open(&c.prefix);
    let ctrl = c.controller("a", &[]);
    watch.until_tick(2, 300);
    signal(&ctrl, libc::SIGKILL);
    let killed_at = Instant::now();
    let (code, err) = finish(plant);
    let took = killed_at.elapsed();
    let _ = finish(ctrl);
    assert_eq!(
        code,
        Some(loop_transport::process::PEER_LOST as i32),
        "documented exit code 3: {err}"
    );
    assert!(err.contains("ControllerLost"), "{err}");
    let p = c.json("plant.json");
    assert_eq!(p["exit"], "controller-lost");
    assert_eq!(u(&p["controller_losses"]), 1);
    // Fallback from the first missed deadline until the loss limit.
    assert!(
        u(&p["misses_by_cause"]["unanswered"]) >= 250,
        "{}",
        p["misses_by_cause"]
    );
    assert_eq!(u(&p["answered"]) + u(&p["missed"]), u(&p["trial_ticks"]));
    assert!(
        took < Duration::from_secs(5),
        "the plant reported the loss in {took:?}"
    );
    // The killed controller's learning survives: one checkpoint per completed trial.
    let ck = controller::checkpoint::load::<3>(&c.path("checkpoint.json"), &c.cfg()).unwrap();
    assert!(ck.completed_trials >= 1);
    // The dead controller's node is cleaned by the next start on the prefix.
    drop(watch);
    let plant2 = c.plant(&["--connect-timeout", "5"]);
    let watch = StateWatch::open(&c.prefix);
    let ctrl2 = c.controller("b", &[]);
    // The new pair runs trials: the dead node did not stand in its way.
    watch.until("of a trial", Duration::from_secs(20), |s| {
        loop_core::protocol::StateKind::of(s).tick().is_some()
    });
    drop(watch);
    signal(&plant2, libc::SIGTERM);
    let (pc, perr) = finish(plant2);
    let (cc, cerr) = finish(ctrl2);
    assert_eq!(
        pc,
        Some(0),
        "a new plant starts on the dead controller's prefix: {perr}"
    );
    assert_eq!(cc, Some(0), "{cerr}");
    no_nodes_left(&c.prefix);
}

#[test]
fn resumed_controller_continues_bit_identically() {
    let _serial = crate::support::exclusive();
    resume_continues_bit_identically(Case::new("resume", 5, 0.5));
}

/// Robust learning: the checkpoint brings back the last memory and the
/// supervisor's best memory, and the plant's waits between trials do not
/// count as restarts.
#[test]
fn resumed_robust_controller_continues_bit_identically() {
    let _serial = crate::support::exclusive();
    resume_continues_bit_identically(
        Case::new("resume-robust", 5, 0.5).with_set("controller.learning=robust"),
    );
}

fn resume_continues_bit_identically(c: Case) {
    let plant = c.plant(&["--wait-for-controller"]);
    let watch = StateWatch::open(&c.prefix);
    let first = c.controller("a", &[]);
    // Kill it during trial 3 (trials 1 and 2 are checkpointed).
    c.wait_trials("a", 2, Duration::from_secs(20));
    watch.until_tick(3, 200);
    drop(watch);
    signal(&first, libc::SIGKILL);
    let _ = finish(first);
    assert_eq!(c.trials("a").len(), 2, "killed during trial 3");
    std::fs::copy(c.path("checkpoint.json"), c.path("checkpoint-after-2.json")).unwrap();
    assert_eq!(
        controller::checkpoint::load::<3>(&c.path("checkpoint-after-2.json"), &c.cfg())
            .unwrap()
            .completed_trials,
        2
    );
    let second = c.controller("b", &["--resume"]);
    let (cc, cerr) = finish(second);
    let (pc, perr) = finish(plant);
    assert_eq!(cc, Some(0), "{cerr}");
    assert_eq!(pc, Some(0), "{perr}");
    assert!(
        cerr.contains("resuming from") && cerr.contains("next trial 3"),
        "{cerr}"
    );
    let p = c.json("plant.json");
    assert!(
        u(&p["restarts"]) >= 1,
        "the plant restarted the interrupted trial"
    );
    let resumed = c.trials("b");
    assert_eq!(
        resumed.iter().map(|m| m.trial).collect::<Vec<_>>(),
        vec![3, 4, 5]
    );
    // The checkpoint the second controller resumed from holds trials 1-2.
    let cfg = c.cfg();
    let ck = controller::checkpoint::load::<3>(&c.path("checkpoint.json"), &cfg).unwrap();
    assert_eq!(
        ck.completed_trials, 5,
        "checkpoints went on after the resume"
    );
    // Trials 3-5 are, to the last bit, what an uninterrupted run gives from the
    // memory after trial 2 with the same faults (the abandoned attempt of
    // trial 3 leaves no trace): replayed offline from trial 3.
    let ctrl_b = c.json("controller-b.json");
    let ticks = |v: &Value| -> std::collections::BTreeSet<loop_core::TickId> {
        serde_json::from_value(v.clone()).unwrap()
    };
    let missed = ticks(&p["missed_ticks"]);
    let faults = ilc::FaultPattern {
        missed: missed.iter().copied().filter(|t| t.trial >= 3).collect(),
        skipped: ticks(&ctrl_b["skipped_ticks"]),
    };
    // The memory after trial 2, rebuilt offline from trials 1-2 with their faults
    // (controller a's skips are unknown: it was killed; a skip is always a miss,
    // so with no miss in trials 1-2 there was no skip either).
    let clean_12 = missed.iter().all(|t| t.trial >= 3);
    let mut cfg2 = cfg.clone();
    cfg2.task.trials = 2;
    let first_two = ilc::run_lockstep(&cfg2, |_| {}).unwrap();
    if clean_12 {
        for (a, b) in c.trials("a").iter().zip(&first_two.metrics) {
            assert_eq!(a.bits(), b.bits(), "trial {}", a.trial);
        }
    }
    // Replay from the checkpoint's learning state itself: what the resumed controller had.
    let state = resumed_state(&c);
    if cfg.controller.learning == loop_core::config::LearningMode::Robust {
        assert!(
            state.supervisor.best.is_some() && state.best_memory.is_some(),
            "the robust checkpoint keeps the best memory"
        );
        assert!(
            u(&p["restarts"]) >= 1,
            "the interrupted trial was restarted"
        );
        assert!(u(&p["hold_ticks"]) >= 4, "the plant held between trials");
    }
    let from_ck = ilc::run_lockstep_from(&cfg, state, &faults, |_| {}).unwrap();
    assert_eq!(from_ck.metrics.len(), 3);
    for (a, b) in resumed.iter().zip(&from_ck.metrics) {
        assert_eq!(
            a.bits(),
            b.bits(),
            "resumed trial {} equals the replay from its checkpoint",
            a.trial
        );
        assert_eq!(a.learning, b.learning, "trial {}", a.trial);
    }
    // And trials 3-5 equal an uninterrupted offline run of all five trials
    // with the same faults (none at all on a quiet machine). That needs
    // controller a's skips in trials 1-2, lost with it when it was killed;
    // with no miss there, there was no skip either.
    if clean_12 {
        let whole = ilc::run_lockstep_with_faults(&cfg, &faults, |_| {}).unwrap();
        for m in &resumed {
            assert_eq!(
                m.bits(),
                whole.metrics[m.trial as usize - 1].bits(),
                "trial {} of the resumed run against the whole run replayed with its faults",
                m.trial
            );
        }
    } else {
        eprintln!(
            "NOTE: trials 1-2 missed ticks, and the killed controller's skips are unknown: trials 3-5 are compared with the replay from the checkpoint only"
        );
    }
    no_nodes_left(&c.prefix);
}

#[test]
fn controller_hang_is_ridden_out_and_stale_torques_never_integrated() {
    let _serial = crate::support::exclusive();
    let c = Case::riding_out_a_stop("hang", 2, 1.0);
    let plant = c.plant(&[]);
    let watch = StateWatch::open(&c.prefix);
    let ctrl = c.controller("a", &[]);
    watch.until_tick(1, 900);
    signal(&ctrl, libc::SIGSTOP);
    // A hang of 100 periods of the plant's clock.
    watch.periods(100);
    signal(&ctrl, libc::SIGCONT);
    drop(watch);
    let (p, k) = c.recovered(plant, ctrl);
    assert!(
        u(&p["missed"]) >= 50,
        "a 100 ms hang misses about 100 ticks: {}",
        p["missed"]
    );
    assert_eq!(u(&p["restarts"]), 0);
    assert_eq!(u(&p["answered"]) + u(&p["missed"]), u(&p["trial_ticks"]));
    // Never a stale or wrong-seq torque integrated: the run equals its offline
    // replay with exactly these misses and skips, to the last bit.
    let rt = &c.trials("a");
    let off = replay(&c.cfg(), &p, &k);
    assert_eq!(rt.len(), 2);
    assert_same_bits(rt, &off);
    no_nodes_left(&c.prefix);
}

/// What failed CI once: a ~110 ms host stall of the plant in mid-motion. The
/// arm drifts under the fallback, and on the way back the law asks for more
/// than `plant.torque-limit`. Unsaturated, those torques were rejected tick
/// after tick until the plant declared the (healthy) controller lost (exit
/// 3). The law now saturates at the limit: every answer after the stall is
/// accepted and the run completes, equal to its offline replay.
#[test]
fn plant_stalled_in_mid_motion_recovers_and_completes() {
    let _serial = crate::support::exclusive();
    // Tick 900 of trial 2: joint 1 near full speed; the replay below checks
    // that the law did saturate. Only the plant stalls here (on a VM both
    // do), so the controller's watchdog is set past the stall.
    let c = Case::new("stall", 2, 3.0).with_set("controller.watchdog-ms=1000");
    let plant = c.plant(&["--fault-stall", "2:900:130"]);
    let ctrl = c.controller("a", &[]);
    let (p, k) = c.recovered(plant, ctrl);
    assert!(
        u(&p["misses_by_cause"]["plant_woke_late"]) >= 120,
        "a 130 ms stall: {}",
        p["misses_by_cause"]
    );
    assert_eq!(u(&p["rejected_torques"]), 0, "{}", p["misses_by_cause"]);
    assert_eq!(u(&p["restarts"]), 0);
    assert_eq!(u(&p["answered"]) + u(&p["missed"]), u(&p["trial_ticks"]));
    let off = replay_run(&c.cfg(), &p, &k);
    assert!(
        off.saturated > 0,
        "the stall must push the law past the limit for this test to mean anything"
    );
    assert_eq!(u(&k["saturated"]), off.saturated);
    let rt = &c.trials("a");
    assert_eq!(rt.len(), 2);
    assert_same_bits(rt, &off.metrics);
    no_nodes_left(&c.prefix);
}

/// `plant.overrun`: a 25 ms stall of the plant before tick 200 of trial 1.
/// Under `skip` (the default) the ticks the stall covered are dropped, each
/// through the miss fallback, and the grid's phase is kept: no two ticks
/// that ran are closer than half a period. Under `catch-up` the same stall
/// fires its missed ticks back to back, states and all, which the same
/// bound catches. Both runs equal their offline replays.
#[test]
fn a_stall_is_skipped_with_its_phase_kept_and_catch_up_runs_it_back_to_back() {
    let _serial = crate::support::exclusive();
    let half_period = loop_core::Config::default().period_ns() / 2;
    for policy in ["skip", "catch-up"] {
        let c = Case::new(&format!("overrun-{policy}"), 2, 0.5)
            .with_set(&format!("plant.overrun={policy}"))
            .with_set("controller.watchdog-ms=1000");
        let plant = c.plant(&["--fault-stall", "1:200:25"]);
        let ctrl = c.controller("a", &[]);
        let (p, k) = c.recovered(plant, ctrl);
        assert_eq!(p["overrun"], policy);
        let gap = u(&p["min_tick_gap_ns"]);
        let skipped = u(&p["overrun_skipped_ticks"]);
        // A VM stall of a hold drops hold ticks too; those are no misses.
        let skipped_in_trials = skipped - u(&p["overrun_skipped_hold_ticks"]);
        let woke_late = u(&p["misses_by_cause"]["plant_woke_late"]);
        eprintln!("{policy}: {skipped} ticks skipped ({skipped_in_trials} in trials), closest ticks {gap} ns apart, {woke_late} plant-woke-late misses");
        if policy == "skip" {
            assert!(
                skipped >= 24,
                "a 25 ms stall drops about 25 ticks: {skipped}"
            );
            assert!(gap >= half_period, "two ticks {gap} ns apart under skip");
            assert!(
                woke_late >= skipped_in_trials,
                "each dropped trial tick is a miss: {woke_late} < {skipped_in_trials}"
            );
        } else {
            assert_eq!(skipped, 0);
            assert!(
                gap < half_period,
                "catch-up ran the missed ticks back to back: {gap} ns"
            );
        }
        assert_eq!(u(&p["answered"]) + u(&p["missed"]), u(&p["trial_ticks"]));
        let off = replay(&c.cfg(), &p, &k);
        assert_same_bits(&c.trials("a"), &off);
        no_nodes_left(&c.prefix);
    }
}

#[test]
fn plant_killed_controller_exits_within_the_watchdog() {
    let _serial = crate::support::exclusive();
    let c = Case::new("kill-plant", 10, 1.0);
    let plant = c.plant(&[]);
    let watch = StateWatch::open(&c.prefix);
    let ctrl = c.controller("a", &[]);
    watch.until_tick(1, 800);
    drop(watch);
    signal(&plant, libc::SIGKILL);
    let t = Instant::now();
    let (cc, cerr) = finish(ctrl);
    let took = t.elapsed();
    let _ = finish(plant);
    assert_eq!(
        cc,
        Some(loop_transport::process::PEER_LOST as i32),
        "{cerr}"
    );
    assert!(
        cerr.contains("the plant went silent (no state for 50 ms)"),
        "{cerr}"
    );
    // 50 ms watchdog; generous bound for a loaded machine, far below "hung".
    assert!(took < Duration::from_secs(2), "noticed in {took:?}");
    // Either process starting next cleans the dead plant's resources: a new loop runs.
    let c2 = Case {
        dir: c.dir.clone(),
        prefix: c.prefix.clone(),
        sets: c
            .sets
            .iter()
            .map(|s| {
                s.replace("task.trials=10", "task.trials=1")
                    .replace("task.trial-seconds=1.0", "task.trial-seconds=0.2")
            })
            .collect(),
    };
    let plant = c2.plant(&[]);
    let ctrl = c2.controller("b", &[]);
    let (pc, perr) = finish(plant);
    let (cc, cerr) = finish(ctrl);
    assert_eq!(pc, Some(0), "new plant on the dead plant's prefix: {perr}");
    assert_eq!(cc, Some(0), "{cerr}");
    no_nodes_left(&c.prefix);
}

#[test]
fn bad_torques_are_rejected_counted_and_never_integrated() {
    let _serial = crate::support::exclusive();
    let c = Case::new("bad-torque", 2, 0.5);
    let plant = c.plant(&[]);
    let ctrl = c.controller("a", &["--fault-bad-torque-every", "40"]);
    let (cc, cerr) = finish(ctrl);
    let (pc, perr) = finish(plant);
    assert_eq!(pc, Some(0), "{perr}");
    assert_eq!(cc, Some(0), "{cerr}");
    assert!(
        cerr.contains("FAULT INJECTION"),
        "the injection is announced"
    );
    let p = c.json("plant.json");
    let k = c.json("controller-a.json");
    let injected = u(&k["answered"]) / 40;
    assert_eq!(
        u(&p["rejected_torques"]),
        injected,
        "every bad torque rejected and counted"
    );
    assert_eq!(u(&p["misses_by_cause"]["rejected_torque"]), injected);
    // Every logged... every state stayed finite: the run equals its replay, in which
    // the fallback replaced each rejected torque.
    let off = replay(&c.cfg(), &p, &k);
    let rt = c.trials("a");
    assert_same_bits(&rt, &off);
    assert!(rt.iter().all(|a| a.max_abs_e.iter().all(|x| x.is_finite())));
}

#[test]
fn second_plant_and_second_controller_are_refused_and_the_loop_is_unaffected() {
    let _serial = crate::support::exclusive();
    let c = Case::new("second", 2, 1.0);
    let plant = c.plant(&[]);
    let watch = StateWatch::open(&c.prefix);
    let ctrl = c.controller("a", &[]);
    watch.until_tick(1, 500);
    drop(watch);
    let o = bench().arg("plant").args(c.set_args()).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(loop_transport::process::REFUSED_AT_CONNECT as i32),
        "{err}"
    );
    assert!(
        err.contains("a plant is already running on service prefix"),
        "{err}"
    );
    let o = bench()
        .arg("controller")
        .args(c.set_args())
        .args(["--checkpoint", c.path("other.json").to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(loop_transport::process::REFUSED_AT_CONNECT as i32),
        "{err}"
    );
    assert!(err.contains("a controller is already connected"), "{err}");
    let (cc, cerr) = finish(ctrl);
    let (pc, perr) = finish(plant);
    assert_eq!((pc, cc), (Some(0), Some(0)), "{perr}\n{cerr}");
    let p = c.json("plant.json");
    assert_eq!(u(&p["restarts"]), 0);
    assert_eq!(
        u(&p["controller_losses"]),
        0,
        "the running loop was not disturbed"
    );
    assert_eq!(c.trials("a").len(), 2);
    no_nodes_left(&c.prefix);
}

#[test]
fn plant_with_another_wire_layout_is_named_at_connect() {
    let _serial = crate::support::exclusive();
    use iceoryx2::prelude::*;
    let c = Case::new("wire", 1, 0.5);
    // A fake plant of a future layout: its state service under /v999/.
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name = format!("{}/v999/state", c.prefix);
    let _svc = node
        .service_builder(&name.as_str().try_into().unwrap())
        .publish_subscribe::<u64>()
        .create()
        .unwrap();
    let o = bench()
        .arg("controller")
        .args(c.set_args())
        .args([
            "--connect-timeout",
            "2",
            "--checkpoint",
            c.path("ck.json").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(loop_transport::process::REFUSED_AT_CONNECT as i32),
        "{err}"
    );
    assert!(
        err.contains(&format!(
            "speaks wire layout version 999, this build speaks version {}",
            loop_core::wire::WIRE_LAYOUT_VERSION
        )),
        "{err}"
    );
}

#[test]
fn damaged_checkpoint_is_refused_with_how_to_start_fresh() {
    let _serial = crate::support::exclusive();
    let c = Case::new("bad-ck", 2, 0.5);
    let ck = c.path("checkpoint.json");
    let cfg = c.cfg();
    controller::checkpoint::save(
        &ck,
        &controller::checkpoint::payload(&cfg, 1, &vec![[0.5; 3]; cfg.ticks_per_trial()]),
    )
    .unwrap();
    let bytes = std::fs::read(&ck).unwrap();
    std::fs::write(&ck, &bytes[..bytes.len() - 10]).unwrap();
    let o = bench()
        .arg("controller")
        .args(c.set_args())
        .args(["--resume", "--checkpoint", ck.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(loop_transport::process::CHECKPOINT_REFUSED as i32),
        "{err}"
    );
    assert!(
        err.contains("truncated or corrupted") && err.contains("To start fresh"),
        "{err}"
    );
    // The damaged file is left as it was: never used, never overwritten.
    assert_eq!(std::fs::read(&ck).unwrap(), &bytes[..bytes.len() - 10]);
    // Starting fresh moves it aside rather than destroying it.
    let plant = c.plant(&[]);
    let ctrl = c.controller("a", &[]);
    let (cc, cerr) = finish(ctrl);
    let _ = finish(plant);
    assert_eq!(cc, Some(0), "{cerr}");
    assert!(cerr.contains("previous checkpoint was moved to"), "{cerr}");
    let baks = std::fs::read_dir(&c.dir)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".bak")
        })
        .count();
    assert_eq!(baks, 1);
}

#[test]
fn unusable_output_folder_is_an_error_before_the_run() {
    let _serial = crate::support::exclusive();
    let file = std::env::temp_dir().join(format!("puma-not-a-dir-{}", std::process::id()));
    std::fs::write(&file, b"x").unwrap();
    let out = file.join("run");
    let t = Instant::now();
    let o = bench()
        .args(["run", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("cannot create output folder"), "{err}");
    assert!(
        t.elapsed() < Duration::from_secs(5),
        "refused before any run started"
    );
    let _ = Path::new(&file);
}

#[test]
fn controller_stalled_across_a_trial_boundary_goes_straight_on() {
    let _serial = crate::support::exclusive();
    stalled_across_a_trial_boundary(Case::riding_out_a_stop("boundary", 3, 0.5));
}

/// Robust learning: the plant holds after trial 2 (between trials); the
/// controller, back from its stop, closes trial 2 from that hold, though it
/// never saw its last states, and goes on with the memory the reporter made.
#[test]
fn robust_controller_stalled_across_a_trial_boundary_closes_the_trial_at_the_hold() {
    let _serial = crate::support::exclusive();
    stalled_across_a_trial_boundary(
        Case::riding_out_a_stop("boundary-robust", 3, 0.5).with_set("controller.learning=robust"),
    );
}

fn stalled_across_a_trial_boundary(c: Case) {
    let plant = c.plant(&[]);
    let watch = StateWatch::open(&c.prefix);
    let ctrl = c.controller("a", &[]);
    // Stop the controller 50 ticks before the end of trial 2 (500 ticks),
    // for 100 periods, so trial 2's last states never reach it.
    watch.until_tick(2, 450);
    signal(&ctrl, libc::SIGSTOP);
    watch.periods(100);
    signal(&ctrl, libc::SIGCONT);
    drop(watch);
    let (cc, cerr) = finish(ctrl);
    let (pc, perr) = finish(plant);
    assert_eq!((pc, cc), (Some(0), Some(0)), "{perr}\n{cerr}");
    let p = c.json("plant.json");
    let k = c.json("controller-a.json");
    assert_eq!(
        u(&p["restarts"]),
        0,
        "no restart: the controller went straight on into trial 3"
    );
    assert_eq!(u(&k["trials_abandoned"]), 0);
    assert_eq!(
        u(&k["checkpoints_written"]),
        3,
        "trial 2 was closed and checkpointed though its end went unseen"
    );
    let rt = c.trials("a");
    assert_eq!(
        rt.iter().map(|m| m.trial).collect::<Vec<_>>(),
        vec![1, 2, 3]
    );
    assert!(u(&k["skipped"]) > 0, "the stall skipped states");
    let off = replay(&c.cfg(), &p, &k);
    assert_same_bits(&rt, &off);
    for (a, b) in rt.iter().zip(&off) {
        assert_eq!(a.learning, b.learning, "trial {}", a.trial);
    }
    no_nodes_left(&c.prefix);
}

#[test]
fn output_that_cannot_fit_is_refused_before_the_run() {
    let _serial = crate::support::exclusive();
    // 4e9 trials of 3 s record about 3 PB of samples (MCAP): no disk holds that.
    let dir = std::env::temp_dir().join(format!("puma-too-big-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let t = Instant::now();
    let o = bench()
        .args([
            "run",
            "--trials",
            "4000000000",
            "--out",
            dir.to_str().unwrap(),
        ])
        .args([
            "--set",
            &format!("services.prefix=big-{}", std::process::id()),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains(
            "free, but this run writes about 3.1 PB (sample logs 3.0 PB at 250 B per tick)"
        ),
        "{err}"
    );
    assert!(err.contains("--record none"), "says what to do: {err}");
    assert!(
        t.elapsed() < Duration::from_secs(10),
        "refused before the run"
    );
    assert!(!dir.join("plant.log").exists(), "no process was started");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A small tmpfs to fill up for real (needs root, as CI runs; skipped
/// loudly otherwise, and never in CI). Unmounted when dropped.
struct SmallFs(PathBuf);

impl SmallFs {
    fn mount(name: &str, size: &str) -> Option<SmallFs> {
        let dir = std::env::temp_dir().join(format!("puma-smallfs-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).ok()?;
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .stderr(Stdio::null())
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        if ok {
            Some(SmallFs(dir))
        } else {
            let _ = std::fs::remove_dir(&dir);
            None
        }
    }
}

impl Drop for SmallFs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

#[test]
fn disk_full_during_the_run_loses_no_report_and_no_checkpoint() {
    let _serial = crate::support::exclusive();
    let Some(fs) = SmallFs::mount("full", "8m") else {
        crate::support::skip("disk_full_during_the_run: mounting a small tmpfs needs root");
        return;
    };
    let c = Case::new("diskfull", 3, 1.0);
    let out = fs.0.join("run");
    let run = bench()
        .arg("run")
        .args(c.set_args())
        .args(["--out", out.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Once trial 1 is reported, fill the disk to the last byte.
    let t = Instant::now();
    while std::fs::read_to_string(out.join("trials.jsonl"))
        .map(|s| s.lines().count())
        .unwrap_or(0)
        < 1
    {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "trial 1 never reported"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    {
        use std::io::Write;
        let mut filler = std::fs::File::create(fs.0.join("filler")).unwrap();
        let block = vec![0u8; 64 << 10];
        while filler.write_all(&block).is_ok() {}
        while filler.write_all(&block[..512]).is_ok() {}
    }
    let o = run.wait_with_output().unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    // The run finished, said what it could not write, and failed.
    assert_eq!(o.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("could not write report.json: No space left on device"),
        "{stderr}"
    );
    assert!(
        stderr.contains("the run completed, but its report"),
        "{stderr}"
    );
    // Nothing was lost on the way to the terminal: every trial, the timing
    // summary (the processes' reports came through pipes), and the replay.
    for k in 1..=3 {
        assert!(
            stdout
                .lines()
                .any(|l| l.trim_start().starts_with(&format!("{k} "))),
            "trial {k} row: {stdout}"
        );
    }
    assert!(stdout.contains("plant_wake_latency"), "{stdout}");
    // The replay, unless a stall under load made the plant restart a trial
    // (a restarted run cannot be replayed, and the summary says so).
    assert!(
        stdout.contains("identical to the last bit over 3 trials")
            || stdout.contains("offline replay: not possible (the plant restarted a trial"),
        "{stdout}"
    );
    // The checkpoint is a whole one (checksum verified), never half-written,
    // and no temporary is left behind.
    let ck = controller::checkpoint::load::<3>(&out.join("checkpoint.json"), &c.cfg())
        .expect("the checkpoint on the full disk is whole");
    assert!(
        (1..=3).contains(&ck.completed_trials),
        "{}",
        ck.completed_trials
    );
    for e in std::fs::read_dir(&out).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.contains(".tmp"), "temporary left behind: {name}");
    }
    let _ = std::fs::remove_dir_all(&c.dir);
}

/// Robust learning: a trial hit by a 130 ms plant stall (over 100 misses,
/// more than `controller.learn-max-misses`) is not learned from; the run
/// still equals its replay, verdicts included; the real-time thread never
/// copies a memory (each next memory arrives by an O(1) swap).
#[test]
fn robust_stall_is_not_learned_from_and_the_run_replays() {
    let _serial = crate::support::exclusive();
    let c = Case::new("robust-stall", 4, 1.0)
        .with_set("controller.learning=robust")
        .with_set("controller.watchdog-ms=1000");
    let plant = c.plant(&["--fault-stall", "2:500:130"]);
    let ctrl = c.controller("a", &[]);
    let (p, k) = c.recovered(plant, ctrl);
    assert!(
        u(&p["misses_by_cause"]["plant_woke_late"]) >= 120,
        "{}",
        p["misses_by_cause"]
    );
    assert_eq!(u(&p["restarts"]), 0);
    assert!(u(&p["hold_ticks"]) >= 3, "the plant held between trials");
    let rt = c.trials("a");
    assert_eq!(rt.len(), 4);
    let Some(ilc::TrialVerdict::Discarded { misses }) = rt[1].learning else {
        panic!("trial 2 was learned from: {:?}", rt[1].learning)
    };
    assert!(misses >= 120, "{misses}");
    let off = replay_run(&c.cfg(), &p, &k);
    assert_same_bits(&rt, &off.metrics);
    for (a, b) in rt.iter().zip(&off.metrics) {
        assert_eq!(a.learning, b.learning, "trial {}", a.trial);
    }
    assert_eq!(u(&k["memory_copies_on_rt_thread"]), 0);
    assert_eq!(u(&k["memories_received"]), 3, "one per trial boundary");
    assert_eq!(u(&k["between_trials"]["calls"]), 4, "one per trial closed");
    no_nodes_left(&c.prefix);
}

/// `task.trials = 0` runs until SIGTERM, then stops cleanly: both exit 0,
/// every completed trial equals its replay.
#[test]
fn run_until_stopped_ends_on_sigterm_and_replays() {
    let _serial = crate::support::exclusive();
    let c = Case::new("forever", 0, 0.2).with_set("controller.learning=robust");
    let run = bench()
        .arg("run")
        .args(c.set_args())
        .args(["--no-plots", "--out", c.path("run").to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !c.path("run/trials.jsonl").exists()
        || std::fs::read_to_string(c.path("run/trials.jsonl"))
            .unwrap()
            .lines()
            .count()
            < 6
    {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "6 trials within 30 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    signal(&run, libc::SIGTERM);
    let o = run.wait_with_output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let r = serde_json::from_slice::<Value>(&std::fs::read(c.path("run/report.json")).unwrap())
        .unwrap();
    assert_eq!(r["plant"]["exit"], "stopped-by-signal");
    // Both got the SIGTERM; the controller may see the plant's goodbye first.
    let ce = r["controller"]["exit"].as_str().unwrap();
    assert!(["stopped-by-signal", "plant-stopped"].contains(&ce), "{ce}");
    assert!(r["trials"].as_array().unwrap().len() >= 6);
    assert_eq!(r["replay"]["identical"], true, "{}", r["replay"]);
    assert_eq!(u(&r["controller"]["memory_copies_on_rt_thread"]), 0);
    assert!(out.contains("learning between trials:"), "{out}");
    no_nodes_left(&c.prefix);
}

/// The paper's law left to learn destroys the arm: `task.trials = 0` is
/// refused with exit 2, naming the key and why.
#[test]
fn run_until_stopped_in_paper_mode_is_refused() {
    let _serial = crate::support::exclusive();
    for role in ["run", "plant", "controller"] {
        let o = bench()
            .arg(role)
            .args(["--set", "task.trials=0"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{role}: {err}");
        assert!(
            err.contains("task.trials") && err.contains("robust") && err.contains("diverges"),
            "{role}: {err}"
        );
    }
}

impl Case {
    /// `bench fuzz-peer --role ROLE` on this case's loop for `seconds`;
    /// returns its summary.
    fn fuzz_peer(&self, role: &str, seed: u64, seconds: f64) -> Value {
        let out = self.path(&format!("fuzz-{role}.json"));
        let o = bench()
            .args(["fuzz-peer", "--role", role, "--seed", &seed.to_string()])
            .args(["--seconds", &seconds.to_string()])
            .args(["--out", out.to_str().unwrap()])
            .args(self.set_args())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(0), "fuzz-peer: {err}");
        eprintln!("{}", err.trim_end());
        serde_json::from_slice(&std::fs::read(out).unwrap()).unwrap()
    }
}

/// Every cause the fuzzing peer sent is booked by the process under test,
/// never more often than sent (fewer only if samples were lost on the way);
/// the causes it did not send are not booked at all.
/// Every cause in `causes` was sent at least 20 times and booked at least
/// once, never more often than sent; every other cause was neither sent
/// nor booked, except those of `at_most`, booked no more than their bound.
fn every_cause_booked(sent: &Value, booked: &Value, causes: &[&str], at_most: &[(&str, u64)]) {
    for (cause, n) in sent.as_object().unwrap() {
        let (n, got) = (u(n), u(&booked[cause]));
        let bound = at_most.iter().find(|(c, _)| c == cause).map(|b| b.1);
        if causes.contains(&cause.as_str()) {
            assert!(n >= 20, "{cause}: the fuzzing peer sent only {n}");
            assert!(got > 0 && got <= n, "{cause}: {got} booked of {n} sent");
        } else if let Some(bound) = bound {
            assert!(
                n == 0 && got <= bound,
                "{cause}: {got} booked, at most {bound}"
            );
        } else {
            assert_eq!((n, got), (0, 0), "{cause}: not a cause of this side");
        }
    }
}

#[test]
fn a_plant_with_bugs_is_refused_sample_by_sample_and_a_sane_run_follows() {
    let _serial = crate::support::exclusive();
    let c = Case::new("fuzz-plant", 3, 0.5);
    let ctrl = c.controller("a", &[]);
    let fuzz = c.fuzz_peer("plant", 7, 3.0);
    let (cc, cerr) = finish(ctrl);
    // The fuzzing plant leaves with a shutdown state: a documented exit.
    assert_eq!(cc, Some(0), "{cerr}");
    let k = c.json("controller-a.json");
    assert_eq!(k["exit"], "plant-stopped", "{cerr}");
    let causes = [
        "unknown-flags",
        "flags-disagree",
        "trial-out-of-range",
        "index-past-end",
        "non-finite-state",
    ];
    every_cause_booked(&fuzz["must_reject"], &k["rejected_states"], &causes, &[]);
    assert!(
        u(&k["answered"]) > 100,
        "the sane states in between were answered: {k}"
    );
    // What it learned from the sane states is a checkpoint that loads, finite.
    if c.path("checkpoint.json").exists() {
        let p = controller::checkpoint::load::<3>(&c.path("checkpoint.json"), &c.cfg()).unwrap();
        assert!(
            p.sums.iter().flatten().all(|x| x.is_finite()),
            "learned data stayed finite"
        );
    }
    // A sane plant on the same prefix: the loop runs and replays to the bit.
    let plant = c.plant(&[]);
    let ctrl = c.controller("b", &[]);
    let (cc, cerr) = finish(ctrl);
    let (pc, perr) = finish(plant);
    assert_eq!((pc, cc), (Some(0), Some(0)), "{perr}\n{cerr}");
    let (p, k) = (c.json("plant.json"), c.json("controller-b.json"));
    assert_same_bits(&c.trials("b"), &replay(&c.cfg(), &p, &k));
    no_nodes_left(&c.prefix);
}

#[test]
fn a_controller_with_bugs_is_refused_and_a_sane_one_takes_over() {
    let _serial = crate::support::exclusive();
    let c = Case::new("fuzz-ctl", 4, 0.25).with_set("plant.on-controller-loss=wait");
    let plant = c.plant(&[]);
    let fuzz = c.fuzz_peer("controller", 5, 3.0);
    // The plant went on through all of it, holding when the peer left.
    let ctrl = c.controller("b", &[]);
    let (cc, cerr) = finish(ctrl);
    let (pc, perr) = finish(plant);
    assert_eq!(
        (pc, cc),
        (Some(0), Some(0)),
        "a sane controller completes the run: {perr}\n{cerr}"
    );
    let p = c.json("plant.json");
    assert_eq!(p["exit"], "completed");
    let causes = [
        "unknown-flags",
        "flags-disagree",
        "trial-out-of-range",
        "wrong-trial",
        "future-seq",
    ];
    // A burst read after its tick's deadline books its later answers as
    // duplicates (loop_core::cycle's test of that): at most one per repeat.
    let repeats = [("duplicate", u(&fuzz["repeated_answers"]))];
    every_cause_booked(
        &fuzz["must_reject"],
        &p["rejected_answers"],
        &causes,
        &repeats,
    );
    let bad = u(&fuzz["bad_torques"]);
    let rejected = u(&p["rejected_torques"]);
    assert!(
        rejected > 0 && rejected <= bad,
        "{rejected} torques rejected of {bad} bad ones sent"
    );
    assert!(
        u(&p["controller_losses"]) > 0,
        "the peer's leaving was seen"
    );
    // The sane controller's trials equal their replay, to the bit.
    let k = c.json("controller-b.json");
    assert_eq!(c.trials("b").len(), 4);
    assert_same_bits(&c.trials("b"), &replay(&c.cfg(), &p, &k));
    no_nodes_left(&c.prefix);
}
