//! `plant.hardware = "sim"` (the default): the robot's simulator, the
//! closed-form PUMA-3 or a URDF chain, integrated one period per `write`.

use crate::{ConfigureHardware, Hardware, HardwareError, HardwareSetup, OnSimulated};
use arm::{ArmError, ArmState, SimulatedArm};
use loop_core::config::ConfigError;
use loop_core::DesiredSample;
use nalgebra::SVector;

/// A simulated arm of `N` joints behind the seam. `activate` and
/// `begin_trial` put it at the start; `write` integrates the period.
#[derive(Debug, Clone)]
pub struct Simulated<const N: usize, A> {
    arm: A,
}

impl<const N: usize, A: SimulatedArm<N>> Simulated<N, A> {
    /// `arm` behind the seam.
    pub fn new(arm: A) -> Self {
        Simulated { arm }
    }
}

impl<const N: usize, A: SimulatedArm<N>> Hardware<N> for Simulated<N, A> {
    fn activate(&mut self, start: &DesiredSample<N>) -> Result<(), HardwareError> {
        self.arm.reset(start.q, start.qd);
        Ok(())
    }

    #[inline]
    fn begin_trial(&mut self, start: &DesiredSample<N>) -> Result<(), HardwareError> {
        self.arm.reset(start.q, start.qd);
        Ok(())
    }

    #[inline]
    fn read(&mut self, _t_ns: u64) -> Result<ArmState<N>, HardwareError> {
        Ok(*self.arm.state())
    }

    #[inline]
    fn write(&mut self, tau: &SVector<f64, N>, period_s: f64) -> Result<(), HardwareError> {
        self.arm.step(tau, period_s).map_err(|e| {
            HardwareError::Write(match e {
                ArmError::MassMatrixNotPositiveDefinite { .. } => {
                    "the simulation's inertia matrix is not positive definite"
                }
                ArmError::NonFiniteTorque { .. } => "the simulation was handed a non-finite torque",
                ArmError::NonFiniteState { .. } => "the simulation's state became non-finite",
            })
        })
    }

    fn deactivate(&mut self) {}

    /// None: a step is computation; a stalled one is the machine's.
    fn call_limit_periods(&self) -> Option<u64> {
        None
    }
}

impl<const N: usize, A: SimulatedArm<N>> ConfigureHardware<N, A> for Simulated<N, A> {
    fn configure(setup: HardwareSetup<'_, A>) -> Result<Self, ConfigError> {
        Ok(Simulated::new(setup.simulator))
    }

    fn replay<V: OnSimulated<N>>(setup: HardwareSetup<'_, A>, visit: V) -> Option<V::Out> {
        Some(visit.on(setup.simulator))
    }
}
