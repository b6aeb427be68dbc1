//! The paper's experiment with the default configuration (the anchor figures of docs/model.md).
#![forbid(unsafe_code)]

use ilc::{run_lockstep, run_lockstep_with_faults, FaultPattern, TrialMetrics};
use loop_core::{Config, TickId};

fn run() -> Vec<TrialMetrics> {
    let r = run_lockstep(&Config::default(), |_| {}).expect("experiment runs");
    // The law saturates at plant.torque-limit; the paper's experiment never
    // reaches it, so the saturation changes none of its numbers.
    assert_eq!(r.saturated, 0, "peak torques {:?}", r.max_abs_tau);
    r.metrics
}

#[test]
fn default_experiment_matches_the_spec_and_is_deterministic() {
    let a = run();
    assert_eq!(a.len(), 40);
    for m in &a {
        assert_eq!(m.samples, 3000);
    }
    // Trial 1 (feedback only): max |e| = 0.243, 0.0192, 0.298 rad within 1 %.
    let expect = [0.243, 0.0192, 0.298];
    for j in 0..3 {
        let got = a[0].max_abs_e[j];
        assert!(
            (got - expect[j]).abs() <= 0.01 * expect[j],
            "joint {}: trial 1 max|e| = {got}, spec {}",
            j + 1,
            expect[j]
        );
    }
    // Learning: max |e| strictly decreasing on every joint.
    for w in a.windows(2) {
        for j in 0..3 {
            assert!(
                w[1].max_abs_e[j] < w[0].max_abs_e[j],
                "joint {}: trial {} max|e| {} is not below trial {} {}",
                j + 1,
                w[1].trial,
                w[1].max_abs_e[j],
                w[0].trial,
                w[0].max_abs_e[j]
            );
        }
    }
    // Joint 1 at trial 40 more than 20 times better than trial 1.
    assert!(
        a[39].max_abs_e[0] < a[0].max_abs_e[0] / 20.0,
        "{} vs {}",
        a[39].max_abs_e[0],
        a[0].max_abs_e[0]
    );
    // Bit-identical second run.
    let b = run();
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.bits(), y.bits(), "trial {}", x.trial);
    }
}

#[test]
fn memory_after_one_trial_is_the_sum_of_z() {
    // With one trial, S[n] must equal z_1[n] recomputed from the recorded states.
    let mut cfg = Config::default();
    cfg.task.trials = 1;
    cfg.task.trial_seconds = 0.5;
    let r = run_lockstep(&cfg, |_| {}).unwrap();
    let mut law = ilc::DoIlc::new(&cfg);
    let fresh = ilc::DoIlc::new(&cfg);
    for (n, (q, qd)) in r.first.q.iter().zip(&r.first.qd).enumerate() {
        let out = fresh.compute(n, q, qd);
        law.learn(n, &out.z);
    }
    // Re-run the lockstep law alone on the same states, learning as it goes:
    let mut replay = ilc::DoIlc::new(&cfg);
    for (n, (q, qd)) in r.first.q.iter().zip(&r.first.qd).enumerate() {
        let out = replay.compute(n, q, qd);
        assert_eq!(
            out.tau.as_slice(),
            &r.first.tau[n][..],
            "torque at tick {n} replays exactly"
        );
        replay.learn(n, &out.z);
    }
    assert_eq!(replay.memory(), law.memory());
    // And the memory really is Σz (not zero).
    assert!(law
        .memory()
        .sums()
        .iter()
        .any(|s| s.iter().any(|x| *x != 0.0)));
}

/// The soak's finding, replayed offline: a 152 ms stall near the end of a
/// trial (the arm decelerating to rest) with the torque held throughout
/// swings joint 1 far off its path, and bringing it back asks for more than
/// `plant.torque-limit`. With the default policy (hold the last torque for
/// 10 misses, then brake) the arm stays near its path and the law never
/// needs to saturate.
#[test]
fn long_outage_brakes_after_the_configured_misses() {
    let run = |max_misses: &str| {
        let cfg = Config::load(
            None,
            &[
                "task.trials=16".to_string(),
                format!("plant.fallback-max-misses={max_misses}"),
            ],
        )
        .unwrap();
        let r = run_lockstep_with_faults(&cfg, &outage(16, 2647, 152), |_| {}).unwrap();
        (r.metrics.last().unwrap().max_abs_e[0], r.saturated)
    };
    let (e_default, saturated_default) = run("10");
    let (e_held, saturated_held) = run("4294967295");
    assert!(
        e_default < 0.1,
        "joint 1 max |e| {e_default} rad with the brake"
    );
    assert_eq!(saturated_default, 0, "with the brake, no torque saturated");
    assert!(
        e_held > 0.3,
        "joint 1 max |e| {e_held} rad with the torque held"
    );
    assert!(
        saturated_held > 0,
        "held through the outage, the law asks for more than the limit"
    );
}

/// The fault that failed CI, replayed offline: a 132 ms outage in mid-motion
/// (joint 1 near full speed). Braked, the arm falls far behind its path and
/// the law asks for more than the limit on the way back; saturated, every
/// torque is within the limit and the arm is pulled back. The outage's large
/// errors stay in the learning memory (the law has no forgetting), so later
/// trials stay somewhat worse than undisturbed ones, but they keep learning.
#[test]
fn outage_in_mid_motion_is_recovered_with_saturated_torques() {
    let cfg = Config::load(None, &["task.trials=6".to_string()]).unwrap();
    let undisturbed = run_lockstep(&cfg, |_| {}).unwrap();
    let r = run_lockstep_with_faults(&cfg, &outage(3, 900, 132), |_| {}).unwrap();
    assert!(r.saturated > 0, "the law had to saturate");
    for (t, l) in r.max_abs_tau.iter().zip(&cfg.plant.torque_limit) {
        assert!(t <= l, "applied {t} N m beyond the limit {l}");
    }
    let e = |m: &TrialMetrics| m.max_abs_e;
    // Trial 3 is far off (the outage); trials 4-6 are back near the path ...
    assert!(e(&r.metrics[2])[0] > 1.0, "{:?}", e(&r.metrics[2]));
    for t in 3..6 {
        for j in 0..3 {
            let ratio = e(&r.metrics[t])[j] / e(&undisturbed.metrics[t])[j];
            assert!(
                ratio < 1.3,
                "trial {} joint {}: {ratio:.3} x the undisturbed error",
                t + 1,
                j + 1
            );
        }
    }
    // ... and still learning.
    for j in 0..3 {
        assert!(e(&r.metrics[5])[j] < e(&r.metrics[3])[j], "joint {}", j + 1);
    }
}

/// A late answer (a miss the controller did not skip): the plant applies
/// the fallback at that tick, and the controller still computed and learned
/// from the state. A skipped state is neither.
#[test]
fn a_late_answer_is_learned_from_but_never_applied() {
    let cfg = Config::load(None, &["task.trials=2".to_string()]).unwrap();
    let clean = run_lockstep(&cfg, |_| {}).unwrap().metrics;
    let mut late = FaultPattern::default();
    late.missed
        .extend((900..910).map(|index| TickId { trial: 1, index }));
    let late = run_lockstep_with_faults(&cfg, &late, |_| {})
        .unwrap()
        .metrics;
    let lost = run_lockstep_with_faults(&cfg, &outage(1, 900, 10), |_| {})
        .unwrap()
        .metrics;
    // Applied: the fallback moved the arm off the clean run's path.
    assert_ne!(
        late[0].rms_e, clean[0].rms_e,
        "the late torques were applied"
    );
    // Learned from: the late states count in the trial, the lost ones do not.
    assert_eq!((late[0].samples, lost[0].samples), (3000, 2990));
    assert_ne!(
        late[1].rms_e, lost[1].rms_e,
        "trial 2 learned from the late states"
    );
}

/// Ticks `start..start + len` of `trial` missed by the plant and never seen
/// by the controller: an outage.
fn outage(trial: u32, start: u32, len: u32) -> FaultPattern {
    let mut f = FaultPattern::default();
    for index in start..start + len {
        f.missed.insert(TickId { trial, index });
        f.skipped.insert(TickId { trial, index });
    }
    f
}
