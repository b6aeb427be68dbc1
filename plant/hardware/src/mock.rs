//! `plant.hardware = "mock"`, in the manner of ros2_control's
//! `mock_components/GenericSystem`: no physics, so that the loop and its
//! timing can be tested at no dynamics cost, on any joint count.

use crate::sim::Simulated;
use crate::{ConfigureHardware, Hardware, HardwareError, HardwareSetup, OnSimulated};
use arm::{ArmError, ArmState, SimulatedArm};
use loop_core::config::{ConfigError, MockFollow, PlantConfig};
use loop_core::DesiredSample;
use nalgebra::SVector;
use std::marker::PhantomData;

/// A mock arm of `N` joints: the state follows the command
/// (`plant.mock-follow`), read with `plant.mock-offset` added to every
/// position. It implements [`SimulatedArm`], so a run on it is replayed
/// offline as a run on the simulator is.
#[derive(Debug, Clone, PartialEq)]
pub struct MockArm<const N: usize> {
    follow: MockFollow,
    offset: f64,
    /// The state the command made.
    truth: ArmState<N>,
    /// What is read: `truth` with the offset on every position.
    read: ArmState<N>,
}

impl<const N: usize> MockArm<N> {
    /// A mock at rest at zero, with the plant configuration's mode and offset.
    pub fn new(plant: &PlantConfig) -> Self {
        let zero = ArmState {
            q: SVector::zeros(),
            qd: SVector::zeros(),
        };
        let mut m = MockArm {
            follow: plant.mock_follow,
            offset: plant.mock_offset,
            truth: zero,
            read: zero,
        };
        m.publish();
        m
    }

    fn publish(&mut self) {
        self.read = ArmState {
            q: self.truth.q.add_scalar(self.offset),
            qd: self.truth.qd,
        };
    }
}

impl<const N: usize> SimulatedArm<N> for MockArm<N> {
    fn reset(&mut self, q: [f64; N], qd: [f64; N]) {
        self.truth = ArmState {
            q: q.into(),
            qd: qd.into(),
        };
        self.publish();
    }

    #[inline]
    fn state(&self) -> &ArmState<N> {
        &self.read
    }

    /// `command`: q = tau and q' = 0, the command taken as the position
    /// (GenericSystem's copy of command to state). `double-integrator`:
    /// q'' = tau per joint (unit inertia, no coupling, no gravity),
    /// integrated by semi-implicit Euler over the period.
    #[inline]
    fn step(&mut self, tau: &SVector<f64, N>, period_s: f64) -> Result<(), ArmError<N>> {
        if tau.iter().any(|t| !t.is_finite()) {
            return Err(ArmError::NonFiniteTorque { tau: (*tau).into() });
        }
        match self.follow {
            MockFollow::Command => {
                self.truth.q = *tau;
                self.truth.qd = SVector::zeros();
            }
            MockFollow::DoubleIntegrator => {
                self.truth.qd += tau * period_s;
                self.truth.q += self.truth.qd * period_s;
            }
        }
        self.publish();
        Ok(())
    }
}

/// [`MockArm`] behind the seam, whatever the robot's simulator `A`.
#[derive(Debug, Clone)]
pub struct MockDriver<const N: usize, A> {
    inner: Simulated<N, MockArm<N>>,
    _robot: PhantomData<fn() -> A>,
}

impl<const N: usize, A> Hardware<N> for MockDriver<N, A> {
    fn activate(&mut self, start: &DesiredSample<N>) -> Result<(), HardwareError> {
        self.inner.activate(start)
    }

    #[inline]
    fn begin_trial(&mut self, start: &DesiredSample<N>) -> Result<(), HardwareError> {
        self.inner.begin_trial(start)
    }

    #[inline]
    fn read(&mut self, t_ns: u64) -> Result<ArmState<N>, HardwareError> {
        self.inner.read(t_ns)
    }

    #[inline]
    fn write(&mut self, tau: &SVector<f64, N>, period_s: f64) -> Result<(), HardwareError> {
        self.inner.write(tau, period_s)
    }

    fn deactivate(&mut self) {
        self.inner.deactivate()
    }

    fn call_limit_periods(&self) -> Option<u64> {
        self.inner.call_limit_periods()
    }
}

impl<const N: usize, A> ConfigureHardware<N, A> for MockDriver<N, A> {
    fn configure(setup: HardwareSetup<'_, A>) -> Result<Self, ConfigError> {
        Ok(MockDriver {
            inner: Simulated::new(MockArm::new(&setup.config.plant)),
            _robot: PhantomData,
        })
    }

    fn replay<V: OnSimulated<N>>(setup: HardwareSetup<'_, A>, visit: V) -> Option<V::Out> {
        Some(visit.on(MockArm::<N>::new(&setup.config.plant)))
    }
}
