//! The paper's DO-ILC (`crate::law::DoIlc`) behind the [`Law`] seam.

use super::{ConfigureLaw, Law, LawSetup};
pub use crate::law::DoIlc;
use crate::law::{LawOutput, LawTask, LearningMemory};
use arm::any_arm::LawModel;
use loop_core::config::ConfigError;
use nalgebra::SVector;

impl<const N: usize, M: LawModel<N>> Law<N> for DoIlc<N, M> {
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
