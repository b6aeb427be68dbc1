//! One controller step and one plant step allocate nothing.

use arm::Arm;
use ilc::{DoIlc, MetricsAccumulator};
use loop_core::{Config, Trajectory};
use loop_platform::alloc_count::count_allocations;

#[test]
fn counter_sees_allocations() {
    // The counter is live: a Vec allocation is seen (so zero below means zero).
    let (_, s) = count_allocations(|| std::hint::black_box(vec![1u8; 64]));
    assert_eq!(s.count, 1);
    assert!(s.bytes >= 64);
}

#[test]
fn controller_and_plant_steps_allocate_nothing() {
    let cfg = Config::default();
    let mut law = DoIlc::new(&cfg);
    let mut plant = Arm::new(&cfg.model);
    let traj = Trajectory::new(&cfg.trajectory);
    let start = traj.at(0.0);
    plant.reset(start.q, start.qd);
    let mut acc = MetricsAccumulator::new();
    let period = cfg.period_s();
    // A whole trial, tick by tick, each tick measured on its own.
    for n in 0..cfg.ticks_per_trial() {
        let s = *plant.state();
        let (q, qd) = (s.q.into(), s.qd.into());
        let (out, c) = count_allocations(|| {
            let out = law.compute(n, &q, &qd);
            law.learn(n, &out.z);
            acc.push(&out.e, &out.ed);
            out
        });
        assert_eq!(c.count, 0, "controller step {n} allocated {c:?}");
        let (r, p) = count_allocations(|| plant.step(&out.tau, period));
        r.unwrap();
        assert_eq!(p.count, 0, "plant step {n} allocated {p:?}");
    }
    assert_eq!(acc.finish(1).samples, 3000);
}

#[test]
fn generic_dynamics_calls_allocate_nothing() {
    use arm::chain::Chain;
    use arm::dynamics::Dynamics;
    // Every joint kind the chain takes, with fixed links merged.
    let urdf = include_str!("../../../arm/tests/oracle/rig.urdf");
    let chain = Chain::from_urdf(urdf, None, None).unwrap();
    let n = chain.len();
    let mut d = Dynamics::new(chain, &vec![0.01; n]);
    let (q, qd, tau) = (vec![0.3; n], vec![-0.5; n], vec![2.0; n]);
    let (mut out, mut qdd, accel) = (vec![0.0; n], vec![0.0; n], vec![1.5; n]);
    for k in 0..100 {
        let (_, c) = count_allocations(|| {
            d.inverse(&q, &qd, &accel, &mut out);
            d.bias(&q, &qd, &mut out);
            d.gravity(&q, &mut out);
            std::hint::black_box(d.mass_matrix(&q)[(0, 0)]);
            d.forward(&q, &qd, &tau, &mut qdd);
        });
        assert_eq!(c.count, 0, "call {k}: {c:?}");
    }
    assert!(qdd.iter().all(|a| a.is_finite()) && qdd.iter().any(|a| *a != 0.0));
}

/// Runs two trials of the law `with_law` built, counting what each real-time
/// tick and each between-trials call allocates.
struct CountTrials<'a>(&'a Config);

impl ilc::laws::OnLaw<3> for CountTrials<'_> {
    type Out = (u64, u64, f64);
    fn on<L: ilc::laws::Law<3>>(self, mut law: L) -> (u64, u64, f64) {
        use ilc::laws::{BetweenTrials, TrialEnd};
        let cfg = self.0;
        let mut half = law.between_trials_half(cfg);
        let mut plant = Arm::new(&cfg.model);
        let traj = Trajectory::new(&cfg.trajectory);
        let ticks = cfg.ticks_per_trial();
        let mut errors = ilc::metrics::ErrorTrace::new(ticks);
        let mut next = ilc::LearningMemory::new(ticks);
        let (mut rt, mut between, mut last_max) = (0, 0, 0.0);
        for _trial in 1..=2 {
            let start = traj.at(0.0);
            plant.reset(start.q, start.qd);
            let mut acc = MetricsAccumulator::new();
            law.reset();
            for n in 0..ticks {
                let s = *plant.state();
                let (q, qd) = (s.q.into(), s.qd.into());
                let (out, c) = count_allocations(|| {
                    let out = law.update(n, &q, &qd);
                    law.learn(n, &out.z);
                    out
                });
                rt += c.count;
                acc.push(&out.e, &out.ed);
                errors.record(n, &out.e, &out.ed);
                plant.step(&out.tau, cfg.period_s()).unwrap();
            }
            let m = acc.finish(1);
            last_max = m.max_abs_e[0];
            let start_memory = law.memory().clone();
            let end = TrialEnd {
                metrics: &m,
                misses: 0,
                start: start_memory.sums(),
                learned: start_memory.sums(),
                errors: &errors,
            };
            let (_, c) = count_allocations(|| half.between_trials(&end, next.sums_mut()));
            between += c.count;
            law.swap_memory(&mut next);
        }
        (rt, between, last_max)
    }
}

#[test]
fn noilc_allocates_nothing_on_the_real_time_path_or_between_trials() {
    let cfg = Config::load(None, &["controller.law=noilc".into()]).unwrap();
    let ticks = cfg.ticks_per_trial();
    let setup = ilc::laws::LawSetup {
        model: arm::any_arm::ClosedFormPuma3,
        config: &cfg,
        memory: ilc::LearningMemory::new(ticks),
    };
    let (rt, between, trial_2) = ilc::laws::with_law(setup, CountTrials(&cfg)).unwrap();
    assert_eq!(rt, 0, "the real-time half allocated");
    assert_eq!(between, 0, "the between-trials half allocated");
    // It learned: trial 2's joint-1 error is far below trial 1's 0.243 rad.
    assert!(trial_2 < 0.05, "{trial_2}");
}
