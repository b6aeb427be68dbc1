//! The paper's experiment with the default configuration (the anchor
//! figures of docs/model.md), and the same law learning on other arms.
#![forbid(unsafe_code)]

use ilc::{run_lockstep, run_lockstep_with_faults, FaultPattern, TrialMetrics};
use loop_core::config::LearningMode;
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
    let mut fresh = ilc::DoIlc::new(&cfg);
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

/// Where example-robot-data keeps its robots (`.ci/run` installs it with
/// pip), if it is installed.
fn example_robot_data() -> Option<std::path::PathBuf> {
    let out = std::process::Command::new("python3")
        .args([
            "-c",
            "import site, pathlib\n\
             for p in site.getsitepackages():\n\
             \x20   d = pathlib.Path(p) / 'cmeel.prefix/share/example-robot-data/robots'\n\
             \x20   if d.is_dir(): print(d)",
        ])
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout);
    let dir = text.lines().next()?.trim();
    (!dir.is_empty()).then(|| dir.into())
}

/// Max |e| per joint of each of `trials` trials of the paper's law (its
/// gains on every joint, paper learning) on the chain `urdf` from its root
/// to `tip`. The plant is the chain with the revised friction: Coulomb and
/// sticking at 5 % of each joint's effort limit, viscous 2 % per rad/s; a
/// URDF that gives no effort (0, as the double pendulum's) gets no torque
/// limit, and friction at half of the arm's largest gravity torque. URDF
/// has no motor inertia: each joint gets an armature of effort / 500 kg m²
/// (a drive that alone would reach 500 rad/s² at full effort). The law's
/// model is the same chain and armature without friction. Each joint
/// swings 0.2 rad about its range's middle at 1 Hz, one trial 1 s.
fn learn_on<const N: usize>(
    urdf: &str,
    tip: Option<&str>,
    trials: usize,
    mode: LearningMode,
) -> Vec<[f64; N]> {
    learn_with_error::<N>(urdf, tip, trials, mode, 1.0)
}

/// [`learn_on`] with every body of the plant `inertia` times as heavy as
/// in the law's model (mass and rotational inertia; the armature is known).
/// Between trials the learning policy of `mode` (the default
/// configuration's Q-filter and supervisor in robust mode) makes the next
/// trial's memory, as the lockstep experiment and the controller do.
fn learn_with_error<const N: usize>(
    urdf: &str,
    tip: Option<&str>,
    trials: usize,
    mode: LearningMode,
    inertia: f64,
) -> Vec<[f64; N]> {
    use arm::any_arm::{ChainArm, ChainModel};
    use arm::{chain::Chain, dynamics::Dynamics, Friction};
    use ilc::{DoIlc, Gains, LawTask, LearningMemory, LearningPolicy, MetricsAccumulator};
    use loop_core::Trajectory;
    let chain = Chain::from_urdf(urdf, None, tip).expect("the URDF reads");
    let joints = chain.joints.clone();
    let per_joint = |f: &dyn Fn(&arm::chain::ChainJoint) -> f64| -> [f64; N] {
        std::array::from_fn(|i| f(&joints[i]))
    };
    let given = |e: f64| e.is_finite() && e > 0.0;
    let middle = per_joint(&|j| match (j.lower.is_finite(), j.upper.is_finite()) {
        (true, true) => 0.5 * (j.lower + j.upper),
        _ => 0.0,
    });
    let effort = per_joint(&|j| {
        if given(j.effort) {
            j.effort
        } else {
            f64::INFINITY
        }
    });
    let armature = effort.map(|e| if given(e) { e / 500.0 } else { 0.0 });
    let dynamics = || Dynamics::new(chain.clone(), &armature);
    let mut g = [0.0; N];
    dynamics().gravity(&middle, &mut g);
    let g_max = g.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let coulomb = effort.map(|e| if given(e) { 0.05 * e } else { 0.5 * g_max });
    let friction = Friction::per_joint(coulomb, coulomb.map(|c| 0.4 * c), 0.1, coulomb);
    let mut heavier = chain.clone();
    for k in 0..N {
        heavier.scale_body(k, inertia);
    }
    let plant_dynamics = Dynamics::new(heavier, &armature);
    let mut plant = ChainArm::<N>::new(plant_dynamics, friction, 10).unwrap();
    let mut cfg = Config::default();
    cfg.controller.learning = mode;
    let c = &cfg.controller;
    let gains = Gains {
        eta: [c.eta[0]; N].into(),
        kv: [c.kv[0]; N].into(),
        kp: [c.kp[0]; N].into(),
        alpha: c.alpha,
    };
    let period = cfg.period_s();
    let ticks = (1.0 / period).round() as usize;
    let task = LawTask {
        gains,
        trajectory: Trajectory::sinusoid([0.2; N], middle, 1.0),
        period_s: period,
        torque_limit: effort,
    };
    let model = ChainModel::<N>::new(dynamics()).unwrap();
    let mut law = DoIlc::with_model(model, task, LearningMemory::new(ticks));
    let mut policy = LearningPolicy::<N>::new(c, 1.0 / period, ticks);
    let (mut at_start, mut next) = (LearningMemory::new(ticks), LearningMemory::new(ticks));
    let mut acc = MetricsAccumulator::<N>::new();
    let mut worst = Vec::with_capacity(trials);
    for k in 1..=trials as u32 {
        let start = task.trajectory.at(0.0);
        plant.reset(start.q, start.qd);
        for n in 0..ticks {
            let s = *plant.state();
            let out = law.compute(n, &s.q.into(), &s.qd.into());
            law.learn(n, &out.z);
            acc.push(&out.e, &out.ed);
            plant.step(&out.tau, period).expect("the arm integrates");
        }
        let m = acc.finish(k);
        let (from, learned) = (at_start.sums(), law.memory().sums());
        policy.end_trial(&m, 0, from, learned, next.sums_mut());
        law.swap_memory(&mut next);
        at_start.copy_from(law.memory());
        worst.push(m.max_abs_e);
    }
    worst
}

/// example-robot-data's robots folder; a loud skip, or a failure in CI,
/// where it is missing.
fn robots_or_skip() -> Option<std::path::PathBuf> {
    let dir = example_robot_data();
    if dir.is_none() {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must run this: pip install example-robot-data"
        );
        eprintln!("SKIPPED: example-robot-data is not installed (pip install example-robot-data)");
    }
    dir
}

/// Asserts that every joint's max |e| at the last trial is at most a
/// tenth of trial 1's, and prints both.
fn assert_learned(robot: &str, trials: &[Vec<f64>]) {
    let (first, last) = (&trials[0], &trials[trials.len() - 1]);
    let show = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.2e}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    eprintln!(
        "{robot}: max|e| trial 1 {}, trial {} {} rad",
        show(first),
        trials.len(),
        show(last)
    );
    for (j, (a, b)) in first.iter().zip(last).enumerate() {
        assert!(
            *b <= 0.1 * a,
            "{robot}, joint {}: max|e| {a:.3e} at trial 1, {b:.3e} at trial {}",
            j + 1,
            trials.len()
        );
    }
}

/// Each trial's max |e| as vectors (any joint count).
fn rows<const N: usize>(t: Vec<[f64; N]>) -> Vec<Vec<f64>> {
    t.iter().map(|r| r.to_vec()).collect()
}

const DOUBLE_PENDULUM: &str = "double_pendulum_description/urdf/double_pendulum.urdf";
const UR5: &str = "ur_description/urdf/ur5_robot.urdf";
const PANDA: (&str, Option<&str>) = ("panda_description/urdf/panda.urdf", Some("panda_link8"));

/// The paper's law, with the paper's gains on every joint and a model of
/// the arm from its URDF, learns on real arms of 2, 6 and 7 joints, in
/// both learning modes: in 40 trials every joint's max |e| falls to a
/// tenth of trial 1's or less. The wrists learn slowest (their friction is
/// largest against their inertia): with half the armature, the Panda's
/// joint 7 ends at 0.105 of trial 1 (paper learning).
#[test]
fn the_law_learns_on_a_double_pendulum_a_ur5_and_a_panda_from_their_urdfs() {
    let Some(dir) = robots_or_skip() else { return };
    let read = |p: &str| std::fs::read_to_string(dir.join(p)).expect("the robot's URDF");
    for mode in [LearningMode::Paper, LearningMode::Robust] {
        let dp = learn_on::<2>(&read(DOUBLE_PENDULUM), None, 40, mode);
        assert_learned(&format!("double pendulum, {mode:?}"), &rows(dp));
        let ur5 = learn_on::<6>(&read(UR5), None, 40, mode);
        assert_learned(&format!("ur5, {mode:?}"), &rows(ur5));
        let panda = learn_on::<7>(&read(PANDA.0), PANDA.1, 40, mode);
        assert_learned(&format!("panda, {mode:?}"), &rows(panda));
    }
}

/// No controller has the exact model: with every body of the plant 10 %
/// and 20 % heavier than in the law's model, the law still learns the
/// difference, as it learns friction (it repeats from trial to trial).
#[test]
fn the_law_learns_with_10_and_20_percent_more_inertia_in_the_plant_than_in_its_model() {
    let Some(dir) = robots_or_skip() else { return };
    let read = |p: &str| std::fs::read_to_string(dir.join(p)).expect("the robot's URDF");
    for (error, mode) in [1.1, 1.2]
        .into_iter()
        .flat_map(|e| [LearningMode::Paper, LearningMode::Robust].map(|m| (e, m)))
    {
        let ur5 = learn_with_error::<6>(&read(UR5), None, 40, mode, error);
        assert_learned(
            &format!("ur5, {mode:?}, plant inertia x{error}"),
            &rows(ur5),
        );
        let panda = learn_with_error::<7>(&read(PANDA.0), PANDA.1, 40, mode, error);
        assert_learned(
            &format!("panda, {mode:?}, plant inertia x{error}"),
            &rows(panda),
        );
    }
}
