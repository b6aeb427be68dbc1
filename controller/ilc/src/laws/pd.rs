//! `controller.law = "pd"`: computed-torque PD with no learning, the
//! baseline beside which DO-ILC's learning is judged.

use super::{ConfigureLaw, KeepLearned, Law, LawSetup};
use crate::law::{Feedback, LawOutput, LawTask, LearningMemory};
use arm::any_arm::LawModel;
use loop_core::config::ConfigError;
use loop_core::Config;
use nalgebra::SVector;

/// tau = M(q)[q''_d + Kv e' + Kp e] + C(q, q') q', saturated per joint at
/// `plant.torque-limit`: DO-ILC's feedback part, the same every trial.
/// Gravity and friction are left to the gains, as in DO-ILC's first trial
/// (its model has no gravity: the learning is what compensates it). It
/// learns nothing: z = 0, so the memory the shell keeps for it stays zero.
#[derive(Debug, Clone)]
pub struct ComputedTorquePd<const N: usize, M> {
    feedback: Feedback<N, M>,
    memory: LearningMemory<N>,
}

impl<const N: usize, M: LawModel<N>> Law<N> for ComputedTorquePd<N, M> {
    type BetweenTrials = KeepLearned;

    fn between_trials_half(&self, _config: &Config) -> KeepLearned {
        KeepLearned
    }

    #[inline]
    fn reset(&mut self) {}

    #[inline]
    fn update(&mut self, n: usize, q: &[f64; N], qd: &[f64; N]) -> LawOutput<N> {
        let ct = self.feedback.at(n, q, qd);
        self.feedback.unlearned(&ct, ct.demand)
    }

    #[inline]
    fn learn(&mut self, _n: usize, _z: &SVector<f64, N>) {}

    fn memory(&self) -> &LearningMemory<N> {
        &self.memory
    }

    #[inline]
    fn swap_memory(&mut self, other: &mut LearningMemory<N>) {
        assert_eq!(
            self.memory.len(),
            other.len(),
            "memories of one trial length"
        );
        std::mem::swap(&mut self.memory, other);
    }
}

impl<const N: usize, M: LawModel<N>> ConfigureLaw<N, M> for ComputedTorquePd<N, M> {
    fn configure(setup: LawSetup<'_, N, M>) -> Result<Self, ConfigError> {
        Ok(ComputedTorquePd {
            feedback: Feedback::new(setup.model, LawTask::<N>::of(setup.config)),
            memory: setup.memory,
        })
    }
}
