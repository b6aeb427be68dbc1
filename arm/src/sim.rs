//! The simulated arm: state, forward dynamics and the RK4 integrator of
//! docs/model.md, "The discrete scheme" (classical RK4, sub-steps, torque
//! held over the period, friction evaluated at each stage's velocity).

use crate::friction::Friction;
use crate::model::{coriolis_torque, gravity, mass_matrix, solve_spd3, Trig};
use crate::params::ModelConfig;
use nalgebra::{SVector, Vector3};

/// Why an arm of `N` joints refused to integrate a step.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ArmError<const N: usize = 3> {
    /// M(q) failed its Cholesky factorisation (should never happen for this arm).
    #[error("inertia matrix is not positive definite at q = {q:?}")]
    MassMatrixNotPositiveDefinite {
        /// The configuration at which it failed.
        q: [f64; N],
    },
    /// The torque handed to the integrator is NaN or infinite.
    #[error("torque is not finite: {tau:?}")]
    NonFiniteTorque {
        /// The torque.
        tau: [f64; N],
    },
    /// The state became NaN or infinite.
    #[error("plant state is not finite: q = {q:?}, q' = {qd:?}")]
    NonFiniteState {
        /// Positions.
        q: [f64; N],
        /// Velocities.
        qd: [f64; N],
    },
}

/// Positions and velocities of `N` joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState<const N: usize = 3> {
    /// q (rad, or m for a prismatic joint)
    pub q: SVector<f64, N>,
    /// q' (rad/s, or m/s)
    pub qd: SVector<f64, N>,
}

/// An arm of `N` joints that the plant integrates one control period at
/// a time: the paper's closed-form PUMA-3 ([`Arm`]) or any chain
/// ([`crate::any_arm::ChainArm`]). A step allocates nothing.
pub trait SimulatedArm<const N: usize> {
    /// Puts the arm at `q`, `qd` (the resetting condition of a trial).
    fn reset(&mut self, q: [f64; N], qd: [f64; N]);
    /// The current state.
    fn state(&self) -> &ArmState<N>;
    /// Advances one period `period_s` with `tau` held; on error the state
    /// is left unchanged.
    fn step(&mut self, tau: &SVector<f64, N>, period_s: f64) -> Result<(), ArmError<N>>;
}

impl SimulatedArm<3> for Arm {
    #[inline]
    fn reset(&mut self, q: [f64; 3], qd: [f64; 3]) {
        Arm::reset(self, q, qd)
    }
    #[inline]
    fn state(&self) -> &ArmState {
        Arm::state(self)
    }
    #[inline]
    fn step(&mut self, tau: &Vector3<f64>, period_s: f64) -> Result<(), ArmError> {
        Arm::step(self, tau, period_s)
    }
}

/// Forward dynamics of the arm with friction and optional gravity.
#[derive(Debug, Clone, Copy)]
pub struct ArmDynamics {
    /// The friction over `model.body-scale`.
    friction: Friction,
    gravity: bool,
    /// 1 / `model.body-scale`, which multiplies the torque.
    inv_body_scale: f64,
}

impl ArmDynamics {
    /// From the model configuration.
    pub fn new(cfg: &ModelConfig) -> Self {
        // With every body s times as heavy, M, C and G scale by s:
        // s M q'' = tau − s C q' − G s − F(q', tau). Divided by s, that is
        // the unscaled arm under tau / s, with every friction coefficient
        // (Coulomb, viscous, sticking limit) over s.
        ArmDynamics {
            friction: Friction::new(cfg).over(cfg.body_scale),
            gravity: cfg.gravity,
            inv_body_scale: 1.0 / cfg.body_scale,
        }
    }

    /// Frictionless, gravity-free arm (energy checks).
    pub fn conservative() -> Self {
        ArmDynamics {
            friction: Friction::none(),
            gravity: false,
            inv_body_scale: 1.0,
        }
    }

    /// q'' = M⁻¹ (tau − C q' − G − d_r(q', tau)), M, C and G scaled by
    /// `model.body-scale`.
    #[inline]
    pub fn acceleration(&self, s: &ArmState, tau: &Vector3<f64>) -> Result<Vector3<f64>, ArmError> {
        self.acceleration_at(&Trig::new(&s.q), s, &(tau * self.inv_body_scale))
    }

    /// [`ArmDynamics::acceleration`] under `tau` already over the body
    /// scale, with the trigonometry of `s.q` given:
    /// M, C q' and G all read the one `Trig`, and the 3×3 system is solved
    /// directly ([`solve_spd3`]).
    #[inline]
    fn acceleration_at(
        &self,
        t: &Trig,
        s: &ArmState,
        tau: &Vector3<f64>,
    ) -> Result<Vector3<f64>, ArmError> {
        if !(s.q.iter().all(|x| x.is_finite()) && s.qd.iter().all(|x| x.is_finite())) {
            return Err(ArmError::NonFiniteState {
                q: s.q.into(),
                qd: s.qd.into(),
            });
        }
        let mut rhs = tau - coriolis_torque(t, &s.qd) - self.friction.revised(&s.qd, tau);
        if self.gravity {
            rhs -= gravity(t);
        }
        solve_spd3(&mass_matrix(t), &rhs)
            .ok_or(ArmError::MassMatrixNotPositiveDefinite { q: s.q.into() })
    }

    /// One classical RK4 step of length `h` with the torque held (`tau`
    /// over `model.body-scale`, as [`Arm::step`] gives it). The
    /// trigonometry is evaluated once, at the step's start; each later
    /// stage rotates it by its small offset ([`Trig::rotated`]).
    #[inline]
    pub fn rk4_step(&self, s: &ArmState, tau: &Vector3<f64>, h: f64) -> Result<ArmState, ArmError> {
        let t1 = Trig::new(&s.q);
        let stage = |dq: Vector3<f64>, dqd: Vector3<f64>| {
            let st = ArmState {
                q: s.q + dq,
                qd: s.qd + dqd,
            };
            (t1.rotated(dq[1], dq[2]), st)
        };
        let k1v = s.qd;
        let k1a = self.acceleration_at(&t1, s, tau)?;
        let (t2, s2) = stage(k1v * (h / 2.0), k1a * (h / 2.0));
        let k2v = s2.qd;
        let k2a = self.acceleration_at(&t2, &s2, tau)?;
        let (t3, s3) = stage(k2v * (h / 2.0), k2a * (h / 2.0));
        let k3v = s3.qd;
        let k3a = self.acceleration_at(&t3, &s3, tau)?;
        let (t4, s4) = stage(k3v * h, k3a * h);
        let k4v = s4.qd;
        let k4a = self.acceleration_at(&t4, &s4, tau)?;
        Ok(ArmState {
            q: s.q + (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (h / 6.0),
            qd: s.qd + (k1a + k2a * 2.0 + k3a * 2.0 + k4a) * (h / 6.0),
        })
    }
}

/// The simulated arm: its state advanced one control period at a time.
#[derive(Debug, Clone)]
pub struct Arm {
    dynamics: ArmDynamics,
    substeps: u32,
    state: ArmState,
}

impl Arm {
    /// An arm at rest at q = 0 (call [`Arm::reset`] before use).
    pub fn new(cfg: &ModelConfig) -> Self {
        Self::with_dynamics(ArmDynamics::new(cfg), cfg.substeps)
    }

    /// An arm with explicit dynamics and sub-step count.
    pub fn with_dynamics(dynamics: ArmDynamics, substeps: u32) -> Self {
        Arm {
            dynamics,
            substeps: substeps.max(1),
            state: ArmState {
                q: Vector3::zeros(),
                qd: Vector3::zeros(),
            },
        }
    }

    /// The resetting condition: put the arm exactly on the desired trajectory.
    pub fn reset(&mut self, q: [f64; 3], qd: [f64; 3]) {
        self.state = ArmState {
            q: q.into(),
            qd: qd.into(),
        };
    }

    /// Sets the state directly.
    pub fn set_state(&mut self, state: ArmState) {
        self.state = state;
    }

    /// Current state.
    pub fn state(&self) -> &ArmState {
        &self.state
    }

    /// [`Arm::step`], as the instruction-count gate counts it (`bench
    /// icount`): never inlined, so it is compiled here, in the arm's crate,
    /// and its count moves when the arm's code does, and not when a
    /// caller's crate is laid out anew.
    #[inline(never)]
    pub fn counted_step(&mut self, tau: &Vector3<f64>, period_s: f64) -> Result<(), ArmError> {
        self.step(tau, period_s)
    }

    /// Advances one control period `period_s` with `tau` held constant.
    /// On error the state is left unchanged.
    #[inline]
    pub fn step(&mut self, tau: &Vector3<f64>, period_s: f64) -> Result<(), ArmError> {
        if !tau.iter().all(|x| x.is_finite()) {
            return Err(ArmError::NonFiniteTorque { tau: (*tau).into() });
        }
        let h = period_s / self.substeps as f64;
        let mut s = self.state;
        let tau = tau * self.dynamics.inv_body_scale;
        for _ in 0..self.substeps {
            s = self.dynamics.rk4_step(&s, &tau, h)?;
        }
        if !(s.q.iter().all(|x| x.is_finite()) && s.qd.iter().all(|x| x.is_finite())) {
            return Err(ArmError::NonFiniteState {
                q: s.q.into(),
                qd: s.qd.into(),
            });
        }
        self.state = s;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::kinetic_energy;

    #[test]
    fn unforced_conservative_arm_conserves_kinetic_energy() {
        let mut p = Arm::with_dynamics(ArmDynamics::conservative(), 1);
        p.set_state(ArmState {
            q: Vector3::new(0.2, 1.0, -0.4),
            qd: Vector3::new(1.5, -0.8, 2.0),
        });
        let e0 = kinetic_energy(&p.state().q, &p.state().qd);
        let h = 1e-4;
        let mut worst = 0.0f64;
        for _ in 0..100_000 {
            p.step(&Vector3::zeros(), h).unwrap();
            let e = kinetic_energy(&p.state().q, &p.state().qd);
            worst = worst.max(((e - e0) / e0).abs());
        }
        assert!(worst < 1e-9, "relative energy drift {worst}");
        // The arm really moved (the test is not vacuous).
        assert!(p.state().q[1] != 1.0 && p.state().q[2] != -0.4);
    }

    #[test]
    fn joint_at_rest_under_small_torque_stays_at_rest() {
        let cfg = ModelConfig {
            gravity: false,
            ..ModelConfig::default()
        };
        let mut p = Arm::new(&cfg);
        let start = ArmState {
            q: Vector3::new(1.0, 0.5, -0.3),
            qd: Vector3::zeros(),
        };
        p.set_state(start);
        let tau = Vector3::new(60.0, -99.0, 30.0); // |tau| < K = 100 on every joint
        for _ in 0..1000 {
            p.step(&tau, 1e-3).unwrap();
        }
        assert_eq!(p.state().qd, Vector3::zeros());
        assert_eq!(p.state().q, start.q);
        // Beyond the limit it breaks away.
        p.step(&Vector3::new(300.0, 0.0, 0.0), 1e-3).unwrap();
        assert!(p.state().qd[0] > 0.0);
    }

    #[test]
    fn failed_step_leaves_state_unchanged() {
        let mut p = Arm::new(&ModelConfig::default());
        let before = ArmState {
            q: Vector3::new(0.0, 1.0, 3.0),
            qd: Vector3::zeros(),
        };
        p.set_state(before);
        let err = p.step(&Vector3::new(f64::NAN, 0.0, 0.0), 1e-3).unwrap_err();
        assert!(matches!(err, ArmError::NonFiniteTorque { .. }));
        // A state that diverges is refused too.
        let err = p.step(&Vector3::new(1e300, 0.0, 0.0), 1e-3).unwrap_err();
        assert!(matches!(err, ArmError::NonFiniteState { .. }), "{err}");
        assert_eq!(*p.state(), before);
    }
}
