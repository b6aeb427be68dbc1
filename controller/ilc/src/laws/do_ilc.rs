//! The paper's DO-ILC (`crate::law::DoIlc`) behind the [`Law`] seam.

use super::{BetweenTrials, ConfigureLaw, Law, LawSetup, TrialEnd};
pub use crate::law::DoIlc;
use crate::law::{LawOutput, LawTask, LearningMemory};
use crate::learning::{LearningPolicy, Sums, SupervisorState};
use crate::metrics::TrialVerdict;
use arm::any_arm::LawModel;
use loop_core::config::ConfigError;
use loop_core::Config;
use nalgebra::SVector;

impl<const N: usize, M: LawModel<N>> Law<N> for DoIlc<N, M> {
    /// The paper's learning, or the robust mode's Q-filter, forgetting and
    /// supervisor (`controller.learning`).
    type BetweenTrials = LearningPolicy<N>;

    fn between_trials_half(&self, config: &Config) -> LearningPolicy<N> {
        LearningPolicy::for_config(config)
    }

    /// DO-ILC keeps nothing within a trial but its memory.
    #[inline]
    fn reset(&mut self) {}

    #[inline]
    fn update(&mut self, n: usize, q: &[f64; N], qd: &[f64; N]) -> LawOutput<N> {
        self.compute(n, q, qd)
    }

    #[inline]
    fn learn(&mut self, n: usize, z: &SVector<f64, N>) {
        DoIlc::learn(self, n, z)
    }

    fn memory(&self) -> &LearningMemory<N> {
        DoIlc::memory(self)
    }

    #[inline]
    fn swap_memory(&mut self, other: &mut LearningMemory<N>) {
        DoIlc::swap_memory(self, other)
    }
}

impl<const N: usize, M: LawModel<N>> ConfigureLaw<N, M> for DoIlc<N, M> {
    fn configure(setup: LawSetup<'_, N, M>) -> Result<Self, ConfigError> {
        let task = LawTask::of(setup.config);
        Ok(DoIlc::with_model(setup.model, task, setup.memory))
    }
}

impl<const N: usize> BetweenTrials<N> for LearningPolicy<N> {
    fn between_trials(&mut self, end: &TrialEnd<'_, N>, next: &mut Sums<N>) -> TrialVerdict {
        self.end_trial(end.metrics, end.misses, end.start, end.learned, next)
    }

    fn saved(&self) -> (SupervisorState<N>, Option<&Sums<N>>) {
        let state = self.state();
        (state, state.best.map(|_| self.best_memory()))
    }

    fn restore(&mut self, state: SupervisorState<N>, best: Option<&Sums<N>>) {
        LearningPolicy::restore(self, state, best);
    }
}
