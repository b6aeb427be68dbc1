//! `controller.law = "pd"`: computed-torque PD with no learning, the
//! baseline beside which DO-ILC's learning is judged.

use super::{ConfigureLaw, Law, LawSetup};
use crate::law::{computed_torque, saturate, Gains, LawOutput, LawTask, LearningMemory, TaskRef};
use arm::any_arm::LawModel;
use loop_core::config::ConfigError;
use loop_core::Trajectory;
use nalgebra::SVector;

/// tau = M(q)[q''_d + Kv e' + Kp e] + C(q, q') q', saturated per joint at
/// `plant.torque-limit`: DO-ILC's feedback part, the same every trial.
/// Gravity and friction are left to the gains, as in DO-ILC's first trial
/// (its model has no gravity: the learning is what compensates it). It
/// learns nothing: z = 0, so the memory the shell keeps for it stays zero.
#[derive(Debug, Clone)]
pub struct ComputedTorquePd<const N: usize, M> {
    model: M,
    gains: Gains<N>,
    trajectory: Trajectory<N>,
    period_s: f64,
    torque_limit: SVector<f64, N>,
    memory: LearningMemory<N>,
}

impl<const N: usize, M: LawModel<N>> Law<N> for ComputedTorquePd<N, M> {
    #[inline]
    fn update(&mut self, n: usize, q: &[f64; N], qd: &[f64; N]) -> LawOutput<N> {
        let task = TaskRef {
            gains: &self.gains,
            trajectory: &self.trajectory,
            period_s: self.period_s,
        };
        let ct = computed_torque(&mut self.model, task, n, q, qd);
        let (tau, saturated) = saturate(ct.demand, &self.torque_limit);
        LawOutput {
            tau,
            z: SVector::zeros(),
            e: ct.e,
            ed: ct.ed,
            saturated,
        }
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
        let task = LawTask::<N>::of(setup.config);
        Ok(ComputedTorquePd {
            model: setup.model,
            gains: task.gains,
            trajectory: task.trajectory,
            period_s: task.period_s,
            torque_limit: task.torque_limit.into(),
            memory: setup.memory,
        })
    }
}
