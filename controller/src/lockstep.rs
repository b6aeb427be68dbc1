//! The offline experiment: plant and controller in one process, in lockstep,
//! as fast as the CPU allows. It is the reference every real-time run is
//! compared with: a real-time run with no deadline miss must give the same
//! numbers to the last bit.

use crate::law::{DoIlc, LearningMemory};
use crate::learning::{LearningPolicy, SupervisorState};
use crate::metrics::{MetricsAccumulator, TrialMetrics};
use arm::{Plant, PlantError};
use common::config::LearningMode;
use common::replay::MissFallback;
use common::{Config, TickId, Trajectory, TrialSchedule};
use nalgebra::Vector3;
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

/// Every state and torque of one trial, for the paper's figures.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrialTrace {
    /// Trial number.
    pub trial: u32,
    /// Measured positions, one per tick.
    pub q: Vec<[f64; 3]>,
    /// Measured velocities, one per tick.
    pub qd: Vec<[f64; 3]>,
    /// Applied torques, one per tick.
    pub tau: Vec<[f64; 3]>,
}

impl TrialTrace {
    fn with_capacity(trial: u32, n: usize) -> Self {
        TrialTrace {
            trial,
            q: Vec::with_capacity(n),
            qd: Vec::with_capacity(n),
            tau: Vec::with_capacity(n),
        }
    }
}

/// Result of an offline run.
#[derive(Debug, Clone)]
pub struct LockstepResult {
    /// Metrics of every trial, in order.
    pub metrics: Vec<TrialMetrics>,
    /// Trace of the first trial.
    pub first: TrialTrace,
    /// Trace of the last trial.
    pub last: TrialTrace,
    /// Largest |tau| per joint over the run.
    pub max_abs_tau: [f64; 3],
    /// Ticks at which the law asked for more than `plant.torque-limit` and
    /// its torque was saturated.
    pub saturated: u64,
    /// Wall time of the simulation loop (excludes reporting).
    pub wall: Duration,
    /// Ticks simulated.
    pub ticks: u64,
    /// The learning state the next trial would start from: what a
    /// checkpoint after the last trial holds.
    pub next: Resume,
}

/// The faults of a real-time run, to replay them offline: ticks whose torque
/// missed its deadline (the plant applied the fallback) and states the
/// controller skipped (it never computed or learned from them).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FaultPattern {
    /// Ticks at which the plant applied the fallback torque.
    pub missed: BTreeSet<TickId>,
    /// Ticks the controller never answered nor learned from.
    pub skipped: BTreeSet<TickId>,
}

impl FaultPattern {
    /// Plant misses in trial `k` (what the controller's learning policy is told).
    pub fn misses_in_trial(&self, k: u32) -> u64 {
        let from = TickId { trial: k, index: 0 };
        let to = TickId {
            trial: k.saturating_add(1),
            index: 0,
        };
        self.missed.range(from..to).count() as u64
    }
}

/// Where learning starts: trial 1 from zero, or a checkpoint's trial with
/// its memory and its supervisor.
#[derive(Debug, Clone)]
pub struct Resume {
    /// The first trial to run.
    pub first_trial: u32,
    /// The memory it runs with.
    pub memory: LearningMemory,
    /// The supervisor's state (robust mode).
    pub supervisor: SupervisorState,
    /// The memory of the supervisor's best trial, if any.
    pub best_memory: Option<Vec<[f64; 3]>>,
}

impl Resume {
    /// Trial 1, zero memory.
    pub fn fresh(cfg: &Config) -> Self {
        Self::at(1, LearningMemory::new(cfg.ticks_per_trial()))
    }

    /// Trial `first_trial` with `memory` and no supervisor history.
    pub fn at(first_trial: u32, memory: LearningMemory) -> Self {
        Resume {
            first_trial,
            memory,
            supervisor: SupervisorState::default(),
            best_memory: None,
        }
    }
}

/// Runs every trial of `cfg` in lockstep. `on_trial` is called after each
/// trial with its metrics (for progress output).
pub fn run_lockstep(
    cfg: &Config,
    on_trial: impl FnMut(&TrialMetrics),
) -> Result<LockstepResult, PlantError> {
    run_lockstep_with_faults(cfg, &FaultPattern::default(), on_trial)
}

/// [`run_lockstep`] with the faults of a real-time run replayed: the plant
/// applies the configured fallback at each missed seq, and the controller
/// does nothing at each skipped seq. A real-time run and its replay give the
/// same numbers to the last bit.
pub fn run_lockstep_with_faults(
    cfg: &Config,
    faults: &FaultPattern,
    on_trial: impl FnMut(&TrialMetrics),
) -> Result<LockstepResult, PlantError> {
    run_lockstep_from(cfg, Resume::fresh(cfg), faults, on_trial)
}

/// [`run_lockstep_with_faults`] for trials `resume.first_trial..=trials`,
/// starting from a checkpoint's learning state: what a resumed controller
/// must reproduce to the last bit. Between trials the same
/// [`LearningPolicy`] as the real-time controller's decides the next memory.
pub fn run_lockstep_from(
    cfg: &Config,
    resume: Resume,
    faults: &FaultPattern,
    mut on_trial: impl FnMut(&TrialMetrics),
) -> Result<LockstepResult, PlantError> {
    let first_trial = resume.first_trial;
    let mut policy = LearningPolicy::for_config(cfg);
    policy.restore(resume.supervisor, resume.best_memory.as_deref());
    let memory = resume.memory;
    let mut at_start = memory.clone();
    let mut next = memory.clone();
    let schedule = TrialSchedule::new(cfg);
    let n = schedule.ticks_per_trial as usize;
    let period = cfg.period_s();
    let trajectory = Trajectory::new(&cfg.trajectory);
    let start = trajectory.at(0.0);
    let mut plant = Plant::new(&cfg.model);
    let mut law = DoIlc::with_memory(cfg, memory);
    let mut acc = MetricsAccumulator::new();
    let mut metrics = Vec::with_capacity(cfg.task.trials as usize);
    let last_trial = cfg.task.trials;
    let mut first = TrialTrace::with_capacity(first_trial, n);
    let mut last = TrialTrace::with_capacity(last_trial, n);
    let mut max_abs_tau = [0.0f64; 3];
    let mut saturated = 0u64;
    let mut last_tau = Vector3::zeros();
    let mut miss_fallback = MissFallback::default();
    let t0 = Instant::now();
    let total = n as u64 * u64::from(last_trial.saturating_sub(first_trial) + 1);
    for seq in 0..total {
        let place = schedule.place(seq, first_trial);
        if place.trial_start {
            plant.reset(&start);
            miss_fallback.clear();
        }
        let s = *plant.state();
        let (q, qd): ([f64; 3], [f64; 3]) = (s.q.into(), s.qd.into());
        let tick = TickId {
            trial: place.trial,
            index: place.index,
        };
        let answer = if faults.skipped.contains(&tick) {
            None
        } else {
            let out = law.compute(place.index as usize, &q, &qd);
            law.learn(place.index as usize, &out.z);
            acc.push(&out.e, &out.ed);
            saturated += u64::from(out.saturated);
            Some(out.tau)
        };
        let tau = match answer {
            Some(t) if !faults.missed.contains(&tick) => {
                last_tau = t;
                miss_fallback.clear();
                t
            }
            _ => miss_fallback.torque(&cfg.plant, &last_tau, &s.qd),
        };
        for i in 0..3 {
            max_abs_tau[i] = max_abs_tau[i].max(tau[i].abs());
        }
        for trace in [&mut first, &mut last] {
            if trace.trial == place.trial {
                trace.q.push(q);
                trace.qd.push(qd);
                trace.tau.push(tau.into());
            }
        }
        plant.step(&tau, period)?;
        if place.trial_end {
            let mut m = acc.finish(place.trial);
            let verdict = policy.end_trial(
                &m,
                faults.misses_in_trial(place.trial),
                at_start.sums(),
                law.memory().sums(),
                next.sums_mut(),
            );
            law.swap_memory(&mut next);
            at_start.copy_from(law.memory());
            if policy.mode() == LearningMode::Robust {
                m.learning = Some(verdict);
            }
            on_trial(&m);
            metrics.push(m);
        }
    }
    let wall = t0.elapsed();
    let state = policy.state();
    let next = Resume {
        first_trial: last_trial + 1,
        memory: law.memory().clone(),
        supervisor: state,
        best_memory: state.best.map(|_| policy.best_memory().to_vec()),
    };
    Ok(LockstepResult {
        next,
        metrics,
        first,
        last,
        max_abs_tau,
        saturated,
        wall,
        ticks: total,
    })
}

/// Convenience: the error vectors of a trace against the desired trajectory.
pub fn trace_errors(cfg: &Config, trace: &TrialTrace) -> Vec<([f64; 3], [f64; 3])> {
    let traj = Trajectory::new(&cfg.trajectory);
    let period = cfg.period_s();
    trace
        .q
        .iter()
        .zip(&trace.qd)
        .enumerate()
        .map(|(n, (q, qd))| {
            let d = traj.at_tick(n, period);
            let e = Vector3::from(d.q) - Vector3::from(*q);
            let ed = Vector3::from(d.qd) - Vector3::from(*qd);
            (e.into(), ed.into())
        })
        .collect()
}
