//! `bench steps`: micro-benchmark of one controller step and one plant step.

use arm::Arm;
use bench_report::steps::StepFigures;
use hdrhistogram::Histogram;
use ilc::DoIlc;
use loop_core::{Config, Trajectory};
use std::time::Instant;

/// Arguments of `bench steps`.
#[derive(Debug, Clone, clap::Args)]
pub struct StepsArgs {
    /// Number of timed steps of each kind.
    #[arg(long, default_value_t = 120_000)]
    pub iterations: u64,
}

fn figures(h: &Histogram<u64>) -> StepFigures {
    StepFigures {
        p50_ns: h.value_at_quantile(0.5),
        p99_ns: h.value_at_quantile(0.99),
        max_ns: h.max(),
    }
}

/// The real law and the real plant on the real trajectory, under the
/// default configuration: what `bench steps` times and `bench icount` counts.
#[derive(Debug, Clone)]
pub struct StepRig {
    /// The configuration (defaults).
    pub cfg: Config,
    /// The controller's law.
    pub law: DoIlc,
    /// The plant.
    pub plant: Arm,
    /// The desired trajectory.
    pub traj: Trajectory,
    /// Ticks per trial.
    pub ticks: u64,
    /// Control period (s).
    pub period: f64,
}

impl StepRig {
    /// Law and plant under the default configuration, the plant at rest.
    pub fn new() -> Self {
        let cfg = Config::default();
        StepRig {
            law: DoIlc::new(&cfg),
            plant: Arm::new(&cfg.model),
            traj: Trajectory::new(&cfg.trajectory),
            ticks: cfg.ticks_per_trial() as u64,
            period: cfg.period_s(),
            cfg,
        }
    }
}

impl Default for StepRig {
    fn default() -> Self {
        Self::new()
    }
}

/// Times the controller step (law + learning update) and the plant step
/// (all RK4 sub-steps) on the real trajectory, each call on its own.
pub fn run(args: &StepsArgs) -> anyhow::Result<(StepFigures, StepFigures)> {
    let StepRig {
        cfg,
        mut law,
        mut plant,
        traj,
        ticks,
        period,
    } = StepRig::new();
    let mut hc = Histogram::<u64>::new_with_bounds(1, 1_000_000_000, 3)?;
    let mut hp = hc.clone();
    for i in 0..args.iterations {
        let n = (i % ticks) as usize;
        if n == 0 {
            let start = traj.at(0.0);
            plant.reset(start.q, start.qd);
        }
        let s = *plant.state();
        let (q, qd) = (s.q.into(), s.qd.into());
        let t0 = Instant::now();
        let out = law.compute(n, &q, &qd);
        law.learn(n, &out.z);
        let t1 = Instant::now();
        plant.step(&std::hint::black_box(out.tau), period)?;
        let t2 = Instant::now();
        hc.saturating_record((t1 - t0).as_nanos() as u64);
        hp.saturating_record((t2 - t1).as_nanos() as u64);
    }
    let (c, p) = (figures(&hc), figures(&hp));
    println!(
        "{:<42} {:>9} {:>9} {:>9}",
        "step (timed one by one)", "p50 ns", "p99 ns", "max ns"
    );
    println!(
        "{:<42} {:>9} {:>9} {:>9}",
        "controller: law + learning update", c.p50_ns, c.p99_ns, c.max_ns
    );
    println!(
        "{:<42} {:>9} {:>9} {:>9}",
        format!("plant: {} RK4 sub-steps with friction", cfg.model.substeps),
        p.p50_ns,
        p.p99_ns,
        p.max_ns
    );
    Ok((c, p))
}
