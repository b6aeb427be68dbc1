//! One trial of the learning loop in lockstep, through the public API: the
//! arm integrates one control period at a time, and the DO-ILC law answers
//! each state and learns from it. It checks itself against the offline
//! experiment, which must give the same errors to the last bit.
//!
//! `cargo run --release -p controller --example one_trial`
#![forbid(unsafe_code)]

use arm::Arm;
use ilc::{law::DoIlc, lockstep::run_lockstep};
use loop_core::{Config, Trajectory};

fn main() {
    let mut cfg = Config::default();
    cfg.task.trials = 1;
    let trajectory = Trajectory::new(&cfg.trajectory);
    let mut plant = Arm::new(&cfg.model);
    let start = trajectory.at(0.0);
    plant.reset(start.q, start.qd);
    let mut law = DoIlc::new(&cfg);
    let mut max_abs_e = [0.0f64; 3];
    for n in 0..cfg.ticks_per_trial() {
        let s = *plant.state();
        let out = law.compute(n, &s.q.into(), &s.qd.into());
        law.learn(n, &out.z);
        for (m, e) in max_abs_e.iter_mut().zip(out.e.iter()) {
            *m = m.max(e.abs());
        }
        plant
            .step(&out.tau, cfg.period_s())
            .expect("the arm integrates");
    }
    let offline = run_lockstep(&cfg, |_| {}).expect("the offline experiment runs");
    assert_eq!(
        max_abs_e, offline.metrics[0].max_abs_e,
        "differs from the offline experiment"
    );
    let [e1, e2, e3] = max_abs_e;
    let n = cfg.ticks_per_trial();
    println!("trial 1: {n} ticks, max |e| per joint {e1:.3e} {e2:.3e} {e3:.3e} rad, as offline");
}
