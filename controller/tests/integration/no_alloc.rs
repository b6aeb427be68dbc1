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
