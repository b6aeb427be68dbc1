//! The paper's experiment with the default configuration (spec §5 anchor).

use common::Config;
use controller::run_lockstep;
use controller::TrialMetrics;

fn run() -> Vec<TrialMetrics> {
    run_lockstep(&Config::default(), |_| {})
        .expect("experiment runs")
        .metrics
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
    let mut law = controller::DoIlc::new(&cfg);
    let fresh = controller::DoIlc::new(&cfg);
    for (n, (q, qd)) in r.first.q.iter().zip(&r.first.qd).enumerate() {
        let out = fresh.compute(n, q, qd);
        law.learn(n, &out.z);
    }
    // Re-run the lockstep law alone on the same states, learning as it goes:
    let mut replay = controller::DoIlc::new(&cfg);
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
/// swings joint 1 far off its path and asks for torques beyond the limit.
/// With the default policy (hold the last torque for 10 misses, then brake)
/// the arm stays near its path and every torque within the limit.
#[test]
fn long_outage_brakes_after_the_configured_misses() {
    use common::TickId;
    use controller::lockstep::{run_lockstep_with_faults, FaultPattern};
    let outage = |trial: u32| {
        let mut f = FaultPattern::default();
        for index in 2647..2647 + 152 {
            f.missed.insert(TickId { trial, index });
            f.skipped.insert(TickId { trial, index });
        }
        f
    };
    let run = |max_misses: &str| {
        let cfg = Config::load(
            None,
            &[
                "task.trials=16".to_string(),
                format!("plant.fallback-max-misses={max_misses}"),
            ],
        )
        .unwrap();
        let r = run_lockstep_with_faults(&cfg, &outage(16), |_| {}).unwrap();
        let limit = cfg.plant.torque_limit;
        let within = r.max_abs_tau.iter().zip(&limit).all(|(t, l)| t <= l);
        (r.metrics.last().unwrap().max_abs_e[0], within)
    };
    let (e_default, within_default) = run("10");
    let (e_held, within_held) = run("4294967295");
    assert!(
        e_default < 0.1,
        "joint 1 max |e| {e_default} rad with the brake"
    );
    assert!(within_default, "every torque within plant.torque-limit");
    assert!(
        e_held > 0.3,
        "joint 1 max |e| {e_held} rad with the torque held"
    );
    assert!(
        !within_held,
        "held through the outage, it asks for more than the limit"
    );
}
