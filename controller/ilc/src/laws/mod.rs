//! The seam between the controller's shell and its control law
//! (docs/new-law.md): the [`Law`] a shell runs tick by tick, how a law is
//! configured, and the registry that maps `controller.law` to a law.
//!
//! The shell (the controller process, the offline lockstep and its replay)
//! is generic over [`Law`] and picks the law once, at start-up, through
//! [`with_law`]: each law is compiled into its own copy of the loop, so a
//! tick calls the law directly, with no dynamic dispatch.

pub use noilc::NormOptimal;
pub use pd::ComputedTorquePd;

use crate::law::{LawOutput, LearningMemory};
use crate::learning::{Sums, SupervisorState};
use crate::metrics::{ErrorTrace, TrialMetrics, TrialVerdict};
use arm::any_arm::LawModel;
use loop_core::config::ConfigError;
use loop_core::Config;
use nalgebra::SVector;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// A control law of `N` joints, as the controller's shell runs it.
///
/// [`Law::update`] and [`Law::learn`] run on the real-time thread, once per
/// answered tick: they allocate nothing, take no lock and do no I/O (the
/// controller's allocation, lock and copy counters prove it for every law
/// the registry holds). What a law keeps from trial to trial is its
/// [`LearningMemory`]: the shell owns the copy that crosses threads, shadows
/// it on its reporter thread, filters it between trials (robust learning)
/// and checkpoints it, and swaps it into the law with [`Law::swap_memory`].
/// A law that does not learn returns z = 0, so that memory stays zero.
///
/// Its other half, [`Law::BetweenTrials`], runs once per trial off the
/// real-time thread and decides the memory the next trial starts from.
pub trait Law<const N: usize> {
    /// The law's between-trials half.
    type BetweenTrials: BetweenTrials<N>;

    /// True when the between-trials half computes the next trial's memory,
    /// so the plant must hold the arm after each trial until it is ready
    /// (`loop_core::config::LAWS_THAT_HOLD` names these laws for the plant).
    /// False: the next trial starts at once from what the real-time half
    /// learned.
    const HOLDS_BETWEEN_TRIALS: bool = false;

    /// The between-trials half for a run of `config`, made once before the
    /// first trial (it may allocate); the shell moves it to its reporter
    /// thread, or runs it in line offline.
    fn between_trials_half(&self, config: &Config) -> Self::BetweenTrials;

    /// Clears what the law keeps within one trial attempt (a filter's
    /// state, a count of ticks). The shell calls it on the real-time thread
    /// before the first tick it computes in every attempt, a trial run again
    /// after an abandon included. The learning memory is the shell's, not
    /// the law's to clear.
    fn reset(&mut self);

    /// The command for tick `n` of the trial from the measured state, with
    /// the errors and the z the learning adds (real-time).
    fn update(&mut self, n: usize, q: &[f64; N], qd: &[f64; N]) -> LawOutput<N>;

    /// Takes tick `n`'s z into the learning, after the command is out
    /// (real-time).
    fn learn(&mut self, n: usize, z: &SVector<f64, N>);

    /// The learning memory the law reads.
    fn memory(&self) -> &LearningMemory<N>;

    /// Exchanges the law's memory with `other`, of the same length: O(1),
    /// no copy, no allocation.
    fn swap_memory(&mut self, other: &mut LearningMemory<N>);
}

/// What the shell hands a law's between-trials half when a trial ends.
#[derive(Debug, Clone, Copy)]
pub struct TrialEnd<'a, const N: usize> {
    /// The trial's metrics.
    pub metrics: &'a TrialMetrics<N>,
    /// The plant's deadline misses in the trial.
    pub misses: u64,
    /// The memory the trial ran with.
    pub start: &'a Sums<N>,
    /// That memory plus every z the trial learned, in tick order.
    pub learned: &'a Sums<N>,
    /// The trial's errors, tick by tick.
    pub errors: &'a ErrorTrace<N>,
}

/// A law's between-trials half: what it computes from a whole trial, off
/// the real-time thread (the controller's reporter thread, or in line in the
/// offline lockstep and the replay, which give it the same inputs).
///
/// The shell times every call against `controller.between-trials-budget-ms`
/// and reports the time ([`BetweenTrialsTime`]). With
/// `controller.learning = "robust"` the plant holds the arm (braked) after
/// each trial until the controller has the next memory, so the real-time
/// thread starts the next trial from `next`; otherwise the next trial starts
/// at once from what the real-time thread learned, and `next` must equal
/// `end.learned` (the paper's law).
pub trait BetweenTrials<const N: usize>: Send + 'static {
    /// Writes the memory the next trial starts from into `next` (as long as
    /// `end.start`) and says what was done. It may take time, but allocates
    /// nothing after it was made.
    fn between_trials(&mut self, end: &TrialEnd<'_, N>, next: &mut Sums<N>) -> TrialVerdict;

    /// What the checkpoint keeps of this half, so that a resumed run goes on
    /// as an uninterrupted one: the supervisor's state and, once it has a
    /// best trial, that trial's memory.
    fn saved(&self) -> (SupervisorState<N>, Option<&Sums<N>>) {
        (SupervisorState::default(), None)
    }

    /// Takes back what [`BetweenTrials::saved`] gave, from a checkpoint.
    fn restore(&mut self, _state: SupervisorState<N>, _best: Option<&Sums<N>>) {}
}

/// The between-trials half of a law that learns nothing between trials: the
/// next trial starts from what this one learned on the real-time thread.
#[derive(Debug, Clone, Copy, Default)]
pub struct KeepLearned;

impl<const N: usize> BetweenTrials<N> for KeepLearned {
    fn between_trials(&mut self, end: &TrialEnd<'_, N>, next: &mut Sums<N>) -> TrialVerdict {
        next.copy_from_slice(end.learned);
        TrialVerdict::Learned
    }
}

/// What the shell measured of a law's between-trials half over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct BetweenTrialsTime {
    /// `controller.between-trials-budget-ms`, in ns.
    pub budget_ns: u64,
    /// Calls made (one per trial closed).
    pub calls: u64,
    /// Their total time (ns).
    pub total_ns: u64,
    /// The longest call (ns).
    pub max_ns: u64,
    /// Calls that took longer than the budget.
    pub over_budget: u64,
    /// The last call (ns); not part of a report.
    #[serde(skip)]
    pub last_ns: u64,
}

impl BetweenTrialsTime {
    /// No call yet, against the budget of `config`.
    pub fn of(config: &Config) -> Self {
        BetweenTrialsTime {
            budget_ns: (config.controller.between_trials_budget_ms * 1e6) as u64,
            ..Default::default()
        }
    }

    /// Runs `half` on `end`, timed; the verdict, and the call's time when it
    /// was past the budget.
    pub fn run<const N: usize, B: BetweenTrials<N>>(
        &mut self,
        half: &mut B,
        end: &TrialEnd<'_, N>,
        next: &mut Sums<N>,
    ) -> (TrialVerdict, Option<u64>) {
        let t0 = Instant::now();
        let verdict = half.between_trials(end, next);
        let ns = u64::try_from(t0.elapsed().as_nanos()).unwrap_or(u64::MAX);
        self.calls += 1;
        self.last_ns = ns;
        self.total_ns = self.total_ns.saturating_add(ns);
        self.max_ns = self.max_ns.max(ns);
        let past = ns > self.budget_ns;
        self.over_budget += u64::from(past);
        (verdict, past.then_some(ns))
    }

    /// The log line for a call of `ns` past the budget, in trial `trial`.
    pub fn past_budget_line(&self, trial: u32, ns: u64) -> String {
        format!(
            "the law's between-trials step after trial {trial} took {:.3} ms, past controller.between-trials-budget-ms = {}",
            ns as f64 / 1e6,
            self.budget_ns as f64 / 1e6
        )
    }
}

/// What a law is configured from, off the real-time path.
#[derive(Debug)]
pub struct LawSetup<'a, const N: usize, M> {
    /// The law's model of the arm (the robot the configuration names).
    pub model: M,
    /// The validated configuration.
    pub config: &'a Config,
    /// The learning memory to start from: zero, or a checkpoint's.
    pub memory: LearningMemory<N>,
}

/// A law that can be built from a [`LawSetup`]: every registered law.
pub trait ConfigureLaw<const N: usize, M>: Law<N> + Sized {
    /// The law for `setup`. It may allocate; an error is a configuration
    /// error that names the key, the value and the rule.
    fn configure(setup: LawSetup<'_, N, M>) -> Result<Self, ConfigError>;
}

/// What to do with the law the configuration names, whatever its type:
/// [`with_law`] builds the law and hands it to [`OnLaw::on`].
pub trait OnLaw<const N: usize> {
    /// What the visit returns.
    type Out;
    /// Runs with `law`.
    fn on<L: Law<N>>(self, law: L) -> Self::Out;
}

/// The registry: each line maps a `controller.law` name to a law type,
/// generic over the joint count and the arm model (`Type<N, M>`), in a
/// module of this folder: `"name" => module::Type,`. It declares the
/// modules and defines [`KNOWN`] and [`with_law`].
macro_rules! registry {
    ($($name:literal => $module:ident :: $law:ident,)*) => {
        $(mod $module;)*
        registry!(@table $($name => $module::$law,)*);
    };
    (@table $($name:literal => $module:ident :: $law:ident,)*) => {
        /// The names `controller.law` may take, in the registry's order.
        pub const KNOWN: &[&str] = &[$($name),*];

        /// Configures the law `setup.config` names and runs `visit` with it.
        /// An unknown name is a configuration error listing [`KNOWN`].
        pub fn with_law<const N: usize, M: LawModel<N>, V: OnLaw<N>>(
            setup: LawSetup<'_, N, M>,
            visit: V,
        ) -> Result<V::Out, ConfigError> {
            match setup.config.controller.law.as_str() {
                $($name => Ok(visit.on(
                    <$module::$law<N, M> as ConfigureLaw<N, M>>::configure(setup)?,
                )),)*
                other => Err(unknown_law(other, KNOWN)),
            }
        }
    };
}

registry! {
    "do-ilc" => do_ilc::DoIlc,
    "pd" => pd::ComputedTorquePd,
    "noilc" => noilc::NormOptimal,
}

/// Refuses a configuration whose `controller.law` is not registered:
/// the error names the key, the value and the laws there are.
pub fn check(config: &Config) -> Result<(), ConfigError> {
    let name = config.controller.law.as_str();
    match KNOWN.contains(&name) {
        true => Ok(()),
        false => Err(unknown_law(name, KNOWN)),
    }
}

fn unknown_law(name: &str, known: &[&str]) -> ConfigError {
    ConfigError::Invalid {
        key: "controller.law".into(),
        value: format!("{name:?}"),
        rule: format!(
            "is not a law this build knows; the known laws: {} (docs/new-law.md adds one)",
            known.join(", ")
        ),
    }
}

#[cfg(test)]
mod tests;
