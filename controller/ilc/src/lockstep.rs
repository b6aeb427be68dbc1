//! The offline experiment: plant and controller in one process, in lockstep,
//! as fast as the CPU allows. It is the reference every real-time run is
//! compared with: a real-time run with no deadline miss must give the same
//! numbers to the last bit.

use crate::law::LearningMemory;
use crate::laws::{self, Law, LawSetup, OnLaw};
use crate::laws::{BetweenTrials, BetweenTrialsTime, TrialEnd};
use crate::learning::SupervisorState;
use crate::metrics::{ErrorTrace, MetricsAccumulator, TrialMetrics};
use arm::any_arm::{ClosedFormPuma3, LawModel};
use arm::{Arm, ArmError, SimulatedArm};
use loop_core::config::ConfigError;
use loop_core::cycle::{Advance, ControllerCycle, CycleRules, PlantCycle, PublishTimes, Step};
use loop_core::protocol::{self, ReplyKind, ReplyTimes, StateKind, StateTimes};
use loop_core::wire::{JointState, TorqueCommand};
use loop_core::{Config, DesiredSample, TickId, Trajectory};
use nalgebra::SVector;
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

/// Every state and torque of one trial of `N` joints, for the paper's figures.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrialTrace<const N: usize = 3> {
    /// Trial number.
    pub trial: u32,
    /// Measured positions, one per tick.
    pub q: Vec<[f64; N]>,
    /// Measured velocities, one per tick.
    pub qd: Vec<[f64; N]>,
    /// Applied torques, one per tick.
    pub tau: Vec<[f64; N]>,
}

impl<const N: usize> TrialTrace<N> {
    fn with_capacity(trial: u32, n: usize) -> Self {
        TrialTrace {
            trial,
            q: Vec::with_capacity(n),
            qd: Vec::with_capacity(n),
            tau: Vec::with_capacity(n),
        }
    }
}

/// Result of an offline run of `N` joints.
#[derive(Debug, Clone)]
pub struct LockstepResult<const N: usize = 3> {
    /// Metrics of every trial, in order.
    pub metrics: Vec<TrialMetrics<N>>,
    /// Trace of the first trial.
    pub first: TrialTrace<N>,
    /// Trace of the last trial.
    pub last: TrialTrace<N>,
    /// Largest |tau| per joint over the run.
    pub max_abs_tau: [f64; N],
    /// Ticks at which the law asked for more than `plant.torque-limit` and
    /// its torque was saturated.
    pub saturated: u64,
    /// Wall time of the simulation loop (excludes reporting).
    pub wall: Duration,
    /// Ticks simulated.
    pub ticks: u64,
    /// What the law's between-trials half took over the run.
    pub between_trials: BetweenTrialsTime,
    /// Each call's time (ns), in trial order.
    pub between_trials_ns: Vec<u64>,
    /// The learning state the next trial would start from: what a
    /// checkpoint after the last trial holds.
    pub next: Resume<N>,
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
    /// Plant misses in trial `k` (what the law's between-trials half is told).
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
pub struct Resume<const N: usize = 3> {
    /// The first trial to run.
    pub first_trial: u32,
    /// The memory it runs with.
    pub memory: LearningMemory<N>,
    /// The supervisor's state (robust mode).
    pub supervisor: SupervisorState<N>,
    /// The memory of the supervisor's best trial, if any.
    pub best_memory: Option<Vec<[f64; N]>>,
}

impl<const N: usize> Resume<N> {
    /// Trial 1, zero memory.
    pub fn fresh(cfg: &Config) -> Self {
        Self::at(1, LearningMemory::new(cfg.ticks_per_trial()))
    }

    /// Trial `first_trial` with `memory` and no supervisor history.
    pub fn at(first_trial: u32, memory: LearningMemory<N>) -> Self {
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
) -> Result<LockstepResult, LockstepError> {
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
) -> Result<LockstepResult, LockstepError> {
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
    on_trial: impl FnMut(&TrialMetrics),
) -> Result<LockstepResult, LockstepError> {
    let arm = Arm::new(&cfg.model);
    run_lockstep_of(cfg, arm, ClosedFormPuma3, resume, faults, on_trial)
}

/// Why an offline run could not complete.
#[derive(Debug, thiserror::Error)]
pub enum LockstepError<const N: usize = 3> {
    /// The configuration names a law this build does not know.
    #[error(transparent)]
    Law(#[from] ConfigError),
    /// The simulated arm failed.
    #[error(transparent)]
    Arm(#[from] ArmError<N>),
}

/// [`run_lockstep_from`] for any arm of `N` joints: `arm` is the plant's
/// simulation and `model` the law's model of it (they may differ, as a
/// real controller's model differs from its robot). The law is the one
/// `controller.law` names ([`laws::with_law`]).
pub fn run_lockstep_of<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
    cfg: &Config,
    arm: A,
    model: M,
    resume: Resume<N>,
    faults: &FaultPattern,
    on_trial: impl FnMut(&TrialMetrics<N>),
) -> Result<LockstepResult<N>, LockstepError<N>> {
    let setup = LawSetup {
        model,
        config: cfg,
        memory: resume.memory.clone(),
    };
    let visit = WithLaw {
        cfg,
        arm,
        resume,
        faults,
        on_trial,
    };
    Ok(laws::with_law(setup, visit)??)
}

/// [`run_lockstep_with_law`]'s arguments but the law, to be run with the
/// law the registry builds.
struct WithLaw<'a, A, F, const N: usize> {
    cfg: &'a Config,
    arm: A,
    resume: Resume<N>,
    faults: &'a FaultPattern,
    on_trial: F,
}

impl<const N: usize, A: SimulatedArm<N>, F: FnMut(&TrialMetrics<N>)> OnLaw<N>
    for WithLaw<'_, A, F, N>
{
    type Out = Result<LockstepResult<N>, ArmError<N>>;
    fn on<L: Law<N>>(self, law: L) -> Self::Out {
        let w = self;
        run_lockstep_with_law(w.cfg, w.arm, law, w.resume, w.faults, w.on_trial)
    }
}

/// [`run_lockstep_of`] with a law already built: `law` starts from
/// `resume.memory`, and the law's between-trials half decides each next
/// memory.
pub fn run_lockstep_with_law<const N: usize, A: SimulatedArm<N>, L: Law<N>>(
    cfg: &Config,
    arm: A,
    law: L,
    resume: Resume<N>,
    faults: &FaultPattern,
    on_trial: impl FnMut(&TrialMetrics<N>),
) -> Result<LockstepResult<N>, ArmError<N>> {
    let first_trial = resume.first_trial;
    let last_trial = cfg.task.trials;
    let trials = u64::from((last_trial + 1).saturating_sub(first_trial));
    let mut run = Lockstep::new(cfg, arm, law, resume, faults, on_trial);
    let t0 = Instant::now();
    let seq = run.all_trials(trials, cfg.ticks_per_trial() as u64)?;
    run.finish(seq);
    let wall = t0.elapsed();
    let (supervisor, best) = run.learner.half.saved();
    let next = Resume {
        first_trial: last_trial + 1,
        memory: run.law.memory().clone(),
        supervisor,
        best_memory: best.map(<[_]>::to_vec),
    };
    Ok(LockstepResult {
        next,
        between_trials: run.learner.time,
        between_trials_ns: run.learner.call_ns,
        metrics: run.learner.metrics,
        first: run.first,
        last: run.last,
        max_abs_tau: run.max_abs_tau,
        saturated: run.saturated,
        wall,
        ticks: run.plant_cycle.counts().trial_ticks,
    })
}

/// One lockstep run: the arm, the two cycles, the law and what is recorded.
struct Lockstep<'a, const N: usize, A, L: Law<N>, F> {
    faults: &'a FaultPattern,
    start: DesiredSample<N>,
    period: f64,
    plant: A,
    plant_cycle: PlantCycle<N>,
    controller_cycle: ControllerCycle,
    law: L,
    learner: Learner<N, L::BetweenTrials, F>,
    first: TrialTrace<N>,
    last: TrialTrace<N>,
    max_abs_tau: [f64; N],
    saturated: u64,
}

impl<'a, const N: usize, A, L, F> Lockstep<'a, N, A, L, F>
where
    A: SimulatedArm<N>,
    L: Law<N>,
    F: FnMut(&TrialMetrics<N>),
{
    fn new(
        cfg: &Config,
        plant: A,
        law: L,
        resume: Resume<N>,
        faults: &'a FaultPattern,
        on_trial: F,
    ) -> Self {
        let (first_trial, n) = (resume.first_trial, cfg.ticks_per_trial());
        // The plant never declares its controller lost: a replayed outage is
        // applied as recorded, and a real-time run's abandoned attempts are
        // not in its fault lists.
        let mut rules = CycleRules::of(cfg, u64::MAX);
        rules.peer_lost_misses = u32::MAX;
        assert_eq!(
            resume.memory.len(),
            n,
            "memory length must equal the trial length"
        );
        Lockstep {
            faults,
            start: Trajectory::<N>::new(&cfg.trajectory).at(0.0),
            period: cfg.period_s(),
            plant,
            plant_cycle: PlantCycle::new(rules),
            controller_cycle: ControllerCycle::new(
                cfg.run_shape(),
                cfg.holds_between_trials(),
                first_trial,
            ),
            learner: Learner::new(cfg, law.between_trials_half(cfg), resume, on_trial),
            law,
            first: TrialTrace::with_capacity(first_trial, n),
            last: TrialTrace::with_capacity(cfg.task.trials, n),
            max_abs_tau: [0.0; N],
            saturated: 0,
        }
    }

    /// Runs ticks until the last of `trials` trials is complete; returns
    /// the number of ticks (holds included).
    fn all_trials(&mut self, trials: u64, ticks_per_trial: u64) -> Result<u64, ArmError<N>> {
        if trials == 0 {
            return Ok(0);
        }
        // Every trial, and one hold before each: a bound no correct run reaches.
        let max_ticks = trials * (ticks_per_trial + 2) + 2;
        for seq in 0..max_ticks {
            match self.tick(seq)? {
                Advance::TrialComplete { last: true, .. } => return Ok(seq + 1),
                Advance::Exit(e) => unreachable!("the lockstep plant never gives up: {e:?}"),
                Advance::Next | Advance::Abandoned | Advance::TrialComplete { .. } => {}
            }
        }
        panic!("lockstep: the cycles made no progress in {max_ticks} ticks")
    }

    /// Tick `seq`: the plant publishes, the transport delivers (or drops),
    /// the controller answers, the plant integrates the cycle's torque.
    fn tick(&mut self, seq: u64) -> Result<Advance, ArmError<N>> {
        let kind = self.plant_cycle.begin_tick(seq);
        if let StateKind::Tick { start: true, .. } = kind {
            self.plant.reset(self.start.q, self.start.qd);
        }
        let s = *self.plant.state();
        let (q, qd): ([f64; N], [f64; N]) = (s.q.into(), s.qd.into());
        let state = protocol::state(kind, seq, StateTimes::all(seq), q, qd, self.misses());
        // Every answer arrives at `seq`, before the deadline `seq + 1`.
        self.plant_cycle.published(PublishTimes {
            publish_ns: seq,
            sent_ns: seq,
            deadline_ns: seq + 1,
        });
        // A skipped state never reaches the controller.
        let tick = kind.tick();
        let reply = match tick.is_some_and(|t| self.faults.skipped.contains(&t)) {
            true => None,
            false => self.controller(&state),
        };
        let pc = &mut self.plant_cycle;
        let answer = reply.and_then(|r| pc.on_reply(&r, seq).map(|tau| (tau, seq)));
        let tau = pc.torque(answer, &s.qd).tau;
        if let Some(t) = tick {
            self.record(t.trial, q, qd, &tau);
        }
        self.plant.step(&tau, self.period)?;
        Ok(self.plant_cycle.advance())
    }

    /// The controller's side of one delivered state: its answer, if any.
    /// The torque of a missed tick is computed and learned from, but
    /// reaches the plant too late.
    fn controller(&mut self, state: &JointState<N>) -> Option<TorqueCommand<N>> {
        let cc = &mut self.controller_cycle;
        let mut latest = None;
        cc.offer(&mut latest, *state);
        if let Some(c) = cc.trial_over(state) {
            self.learner.close(c.trial, c.misses, &mut self.law);
        }
        let (index, end, first) = match self.controller_cycle.step(state, || true) {
            Step::SendReady { trial } => {
                let ready = ReplyKind::Ready { trial };
                return Some(protocol::reply(
                    ready,
                    state.seq,
                    [0.0; N],
                    ReplyTimes::all(state.seq),
                ));
            }
            Step::Compute { index, end, first } => (index, end, first),
            _ => return None,
        };
        if first {
            self.law.reset();
        }
        let out = self.law.update(index as usize, &state.q, &state.qd);
        self.law.learn(index as usize, &out.z);
        self.learner.acc.push(&out.e, &out.ed);
        self.learner.errors.record(index as usize, &out.e, &out.ed);
        self.saturated += u64::from(out.saturated);
        self.controller_cycle.answered(state);
        if end && !self.learner.robust() {
            self.learner.close(state.trial, 0, &mut self.law);
        }
        let tick = TickId {
            trial: state.trial,
            index,
        };
        let torque = ReplyKind::Torque {
            seq: state.seq,
            trial: state.trial,
        };
        let times = ReplyTimes::all(state.seq);
        (!self.faults.missed.contains(&tick))
            .then(|| protocol::reply(torque, state.seq, out.tau.into(), times))
    }

    /// Records a trial tick's applied torque and, for the traced trials, all.
    fn record(&mut self, trial: u32, q: [f64; N], qd: [f64; N], tau: &SVector<f64, N>) {
        for i in 0..N {
            self.max_abs_tau[i] = self.max_abs_tau[i].max(tau[i].abs());
        }
        for trace in [&mut self.first, &mut self.last] {
            if trace.trial == trial {
                trace.q.push(q);
                trace.qd.push(qd);
                trace.tau.push((*tau).into());
            }
        }
    }

    /// The plant's last state closes the trial robust learning holds open.
    fn finish(&mut self, seq: u64) {
        let complete = StateKind::RunComplete;
        let end = protocol::state(
            complete,
            seq,
            StateTimes::all(seq),
            [0.0; N],
            [0.0; N],
            self.misses(),
        );
        if let Some(c) = self.controller_cycle.trial_over(&end) {
            self.learner.close(c.trial, c.misses, &mut self.law);
        }
    }

    /// The plant's miss counter, as its states carry it.
    fn misses(&self) -> u32 {
        self.plant_cycle.misses().missed.min(u32::MAX as u64) as u32
    }
}

/// What the reporter does in a real-time run, in line: each trial's
/// metrics, and the law's between-trials half deciding the next memory.
struct Learner<const N: usize, B, F> {
    half: B,
    time: BetweenTrialsTime,
    robust: bool,
    /// The memory the trial in progress started from.
    at_start: LearningMemory<N>,
    /// The buffer the next memory is written into.
    next: LearningMemory<N>,
    acc: MetricsAccumulator<N>,
    /// The trial's errors, tick by tick, for the between-trials half.
    errors: ErrorTrace<N>,
    /// Each between-trials call's time (ns).
    call_ns: Vec<u64>,
    metrics: Vec<TrialMetrics<N>>,
    on_trial: F,
}

impl<const N: usize, B: BetweenTrials<N>, F: FnMut(&TrialMetrics<N>)> Learner<N, B, F> {
    fn new(cfg: &Config, mut half: B, resume: Resume<N>, on_trial: F) -> Self {
        half.restore(resume.supervisor, resume.best_memory.as_deref());
        Learner {
            half,
            time: BetweenTrialsTime::of(cfg),
            robust: cfg.holds_between_trials(),
            next: resume.memory.clone(),
            at_start: resume.memory,
            acc: MetricsAccumulator::new(),
            errors: ErrorTrace::new(cfg.ticks_per_trial()),
            call_ns: Vec::with_capacity(cfg.task.trials as usize),
            metrics: Vec::with_capacity(cfg.task.trials as usize),
            on_trial,
        }
    }

    fn robust(&self) -> bool {
        self.robust
    }

    /// Closes `trial` (with the plant's `misses` in it): its metrics, the
    /// between-trials half's verdict, the next memory swapped into the law.
    fn close<L: Law<N>>(&mut self, trial: u32, misses: u32, law: &mut L) {
        let mut m = self.acc.finish(trial);
        let end = TrialEnd {
            metrics: &m,
            misses: u64::from(misses),
            start: self.at_start.sums(),
            learned: law.memory().sums(),
            errors: &self.errors,
        };
        let (verdict, _) = self.time.run(&mut self.half, &end, self.next.sums_mut());
        self.call_ns.push(self.time.last_ns);
        self.errors.clear();
        law.swap_memory(&mut self.next);
        self.at_start.copy_from(law.memory());
        if self.robust() {
            m.learning = Some(verdict);
        }
        (self.on_trial)(&m);
        self.metrics.push(m);
    }
}

/// Convenience: the error vectors of a trace against the desired trajectory.
pub fn trace_errors<const N: usize>(
    cfg: &Config,
    trace: &TrialTrace<N>,
) -> Vec<([f64; N], [f64; N])> {
    let traj = Trajectory::<N>::new(&cfg.trajectory);
    let period = cfg.period_s();
    trace
        .q
        .iter()
        .zip(&trace.qd)
        .enumerate()
        .map(|(n, (q, qd))| {
            let d = traj.at_tick(n, period);
            let e = SVector::from(d.q) - SVector::from(*q);
            let ed = SVector::from(d.qd) - SVector::from(*qd);
            (e.into(), ed.into())
        })
        .collect()
}
