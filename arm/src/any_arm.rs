//! Any serial arm, at a joint count `N` fixed when the code is compiled
//! (docs/design.md, "The joint count"): the terms a computed-torque law
//! reads ([`LawModel`]), for the paper's closed-form PUMA-3 and for any
//! [`Chain`]; and a simulated chain with friction ([`ChainArm`]).
//!
//! The closed form stays what it is: [`ClosedFormPuma3`] computes exactly
//! the expressions the law has always used, so the PUMA-3's runs do not
//! change by a bit.

use crate::dynamics::Dynamics;
use crate::friction::Friction;
use crate::model::{coriolis, mass_matrix, Trig};
use crate::sim::{ArmError, ArmState, SimulatedArm};
use nalgebra::{SMatrix, SVector};

/// What a computed-torque law needs of its model of the arm: M(q) and the
/// velocity product C(q, q̇)q̇ (the law does not compensate gravity).
pub trait LawModel<const N: usize> {
    /// M(q) and C(q, q̇)q̇ at one state. Allocates nothing.
    fn inertia_and_coriolis(
        &mut self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SVector<f64, N>);
}

/// The paper's abbreviated closed form of the PUMA 560's first three
/// joints (docs/model.md): M(q) and C(q, q̇) from one [`Trig`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ClosedFormPuma3;

impl LawModel<3> for ClosedFormPuma3 {
    #[inline]
    fn inertia_and_coriolis(
        &mut self,
        q: &SVector<f64, 3>,
        qd: &SVector<f64, 3>,
    ) -> (SMatrix<f64, 3, 3>, SVector<f64, 3>) {
        let t = Trig::new(q);
        (mass_matrix(&t), coriolis(&t, qd) * qd)
    }
}

/// Why a chain cannot stand for an arm of `N` joints.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the chain has {chain} moving joints, the loop is built for {built}")]
pub struct JointCountMismatch {
    /// Moving joints of the chain.
    pub chain: usize,
    /// The joint count of the code.
    pub built: usize,
}

/// Any chain's M and C q̇, by the generic dynamics ([`Dynamics`]).
#[derive(Debug, Clone)]
pub struct ChainModel<const N: usize> {
    dynamics: Dynamics,
    cq: [f64; N],
}

impl<const N: usize> ChainModel<N> {
    /// The model of `dynamics`, which must have `N` moving joints.
    pub fn new(dynamics: Dynamics) -> Result<Self, JointCountMismatch> {
        check_dof::<N>(&dynamics)?;
        Ok(ChainModel {
            dynamics,
            cq: [0.0; N],
        })
    }
}

impl<const N: usize> LawModel<N> for ChainModel<N> {
    #[inline]
    fn inertia_and_coriolis(
        &mut self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SVector<f64, N>) {
        let (q, qd) = (q.as_slice(), qd.as_slice());
        self.dynamics.velocity_product(q, qd, &mut self.cq);
        let m = SMatrix::<f64, N, N>::from_iterator(self.dynamics.mass_matrix(q).iter().copied());
        (m, SVector::from(self.cq))
    }
}

fn check_dof<const N: usize>(d: &Dynamics) -> Result<(), JointCountMismatch> {
    if d.dof() == N {
        Ok(())
    } else {
        Err(JointCountMismatch {
            chain: d.dof(),
            built: N,
        })
    }
}

/// A simulated chain: q̈ = M⁻¹(τ − C q̇ − G − d_r(q̇, τ)) with the revised
/// friction d_r, integrated by classical RK4 in sub-steps with the torque
/// held, as the PUMA-3's simulator does (docs/model.md, "The discrete
/// scheme"). Gravity is always on.
#[derive(Debug, Clone)]
pub struct ChainArm<const N: usize> {
    dynamics: Dynamics,
    friction: Friction<N>,
    substeps: u32,
    state: ArmState<N>,
    qdd: [f64; N],
}

impl<const N: usize> ChainArm<N> {
    /// A chain at rest at q = 0; `dynamics` must have `N` moving joints.
    pub fn new(
        dynamics: Dynamics,
        friction: Friction<N>,
        substeps: u32,
    ) -> Result<Self, JointCountMismatch> {
        check_dof::<N>(&dynamics)?;
        Ok(ChainArm {
            dynamics,
            friction,
            substeps: substeps.max(1),
            state: ArmState {
                q: SVector::zeros(),
                qd: SVector::zeros(),
            },
            qdd: [0.0; N],
        })
    }

    /// Puts the arm at `q`, `qd`.
    pub fn reset(&mut self, q: [f64; N], qd: [f64; N]) {
        self.state = ArmState {
            q: q.into(),
            qd: qd.into(),
        };
    }

    /// The current state.
    pub fn state(&self) -> &ArmState<N> {
        &self.state
    }

    /// q̈ at `s` under `tau`.
    fn acceleration(
        &mut self,
        s: &ArmState<N>,
        tau: &SVector<f64, N>,
    ) -> Result<SVector<f64, N>, ArmError<N>> {
        let effective = tau - self.friction.revised(&s.qd, tau);
        let (q, qd) = (s.q.as_slice(), s.qd.as_slice());
        self.dynamics
            .forward(q, qd, effective.as_slice(), &mut self.qdd);
        let qdd = SVector::from(self.qdd);
        if qdd.iter().all(|x| x.is_finite()) {
            Ok(qdd)
        } else {
            Err(ArmError::MassMatrixNotPositiveDefinite { q: s.q.into() })
        }
    }

    /// Advances one control period `period_s` with `tau` held. On error the
    /// state is left unchanged.
    pub fn step(&mut self, tau: &SVector<f64, N>, period_s: f64) -> Result<(), ArmError<N>> {
        if !tau.iter().all(|x| x.is_finite()) {
            return Err(ArmError::NonFiniteTorque { tau: (*tau).into() });
        }
        let h = period_s / f64::from(self.substeps);
        let mut s = self.state;
        for _ in 0..self.substeps {
            s = self.rk4(&s, tau, h)?;
        }
        self.state = s;
        Ok(())
    }

    fn rk4(
        &mut self,
        s: &ArmState<N>,
        tau: &SVector<f64, N>,
        h: f64,
    ) -> Result<ArmState<N>, ArmError<N>> {
        let at = |dq: SVector<f64, N>, dqd: SVector<f64, N>| ArmState {
            q: s.q + dq,
            qd: s.qd + dqd,
        };
        let k1a = self.acceleration(s, tau)?;
        let s2 = at(s.qd * (h / 2.0), k1a * (h / 2.0));
        let k2a = self.acceleration(&s2, tau)?;
        let s3 = at(s2.qd * (h / 2.0), k2a * (h / 2.0));
        let k3a = self.acceleration(&s3, tau)?;
        let s4 = at(s3.qd * h, k3a * h);
        let k4a = self.acceleration(&s4, tau)?;
        let next = ArmState {
            q: s.q + (s.qd + s2.qd * 2.0 + s3.qd * 2.0 + s4.qd) * (h / 6.0),
            qd: s.qd + (k1a + k2a * 2.0 + k3a * 2.0 + k4a) * (h / 6.0),
        };
        if next.q.iter().chain(next.qd.iter()).all(|x| x.is_finite()) {
            Ok(next)
        } else {
            Err(ArmError::NonFiniteState {
                q: next.q.into(),
                qd: next.qd.into(),
            })
        }
    }
}

/// One plant step as the instruction-count gate counts it (`bench icount`).
/// Each implementation is for one concrete arm and is never inlined, so it
/// is compiled here, in the arm's crate: its count moves when the arm's
/// code does, and not when a caller's crate is laid out anew.
pub trait CountedStep<const N: usize> {
    /// [`SimulatedArm::step`], counted.
    fn counted_step(&mut self, tau: &SVector<f64, N>, period_s: f64) -> Result<(), ArmError<N>>;
}

impl CountedStep<3> for crate::Arm {
    fn counted_step(&mut self, tau: &SVector<f64, 3>, period_s: f64) -> Result<(), ArmError> {
        crate::Arm::counted_step(self, tau, period_s)
    }
}

/// [`CountedStep`] for the chain of each joint count the loop is built for.
macro_rules! counted_chain_steps {
    ($($n:literal),*) => {$(
        impl CountedStep<$n> for ChainArm<$n> {
            #[inline(never)]
            fn counted_step(
                &mut self,
                tau: &SVector<f64, $n>,
                period_s: f64,
            ) -> Result<(), ArmError<$n>> {
                self.step(tau, period_s)
            }
        }
    )*};
}

counted_chain_steps!(1, 2, 3, 4, 5, 6, 7);

impl<const N: usize> SimulatedArm<N> for ChainArm<N> {
    #[inline]
    fn reset(&mut self, q: [f64; N], qd: [f64; N]) {
        ChainArm::reset(self, q, qd)
    }
    #[inline]
    fn state(&self) -> &ArmState<N> {
        ChainArm::state(self)
    }
    #[inline]
    fn step(&mut self, tau: &SVector<f64, N>, period_s: f64) -> Result<(), ArmError<N>> {
        ChainArm::step(self, tau, period_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chain::Chain;
    use crate::model::coriolis_torque;

    const PUMA3: &str = include_str!("../../robots/puma560-3/puma560-3.urdf");

    fn puma_chain() -> Dynamics {
        let chain = Chain::from_urdf(PUMA3, None, None).unwrap();
        Dynamics::new(chain, &[1.1408, 4.7543, 0.8624])
    }

    #[test]
    fn the_closed_form_model_is_the_laws_expressions() {
        let q = SVector::<f64, 3>::new(0.3, -1.1, 2.0);
        let qd = SVector::<f64, 3>::new(1.5, -0.4, 0.9);
        let (m, cq) = ClosedFormPuma3.inertia_and_coriolis(&q, &qd);
        let t = Trig::new(&q);
        assert_eq!(m, mass_matrix(&t));
        assert_eq!(cq, coriolis(&t, &qd) * qd);
        // C q̇ by the Christoffel form agrees with the matrix product.
        assert!((cq - coriolis_torque(&t, &qd)).amax() < 1e-12 * cq.amax().max(1.0));
    }

    #[test]
    fn a_chain_of_another_joint_count_is_refused_with_both_counts() {
        let e = ChainModel::<6>::new(puma_chain()).unwrap_err();
        assert_eq!(e, JointCountMismatch { chain: 3, built: 6 });
        assert_eq!(
            e.to_string(),
            "the chain has 3 moving joints, the loop is built for 6"
        );
        assert!(ChainArm::<2>::new(puma_chain(), Friction::none(), 1).is_err());
    }

    #[test]
    fn the_chain_model_gives_the_generic_dynamics_m_and_c_qd() {
        let mut model = ChainModel::<3>::new(puma_chain()).unwrap();
        let mut d = puma_chain();
        let q = SVector::<f64, 3>::new(0.3, -1.1, 2.0);
        let qd = SVector::<f64, 3>::new(1.5, -0.4, 0.9);
        let (m, cq) = model.inertia_and_coriolis(&q, &qd);
        let (mut bias, mut g) = ([0.0; 3], [0.0; 3]);
        d.bias(q.as_slice(), qd.as_slice(), &mut bias);
        d.gravity(q.as_slice(), &mut g);
        for i in 0..3 {
            assert!((cq[i] - (bias[i] - g[i])).abs() < 1e-12 * bias[i].abs().max(1.0));
            for j in 0..3 {
                assert_eq!(m[(i, j)], d.mass_matrix(q.as_slice())[(i, j)]);
            }
        }
    }

    /// Held by τ = G(q0) the chain stays where it is; a torque step δ on
    /// top accelerates it by M⁻¹δ, in δ's direction.
    #[test]
    fn the_chain_simulator_holds_under_gravity_compensation_and_obeys_m_inverse() {
        let mut d = puma_chain();
        let q0 = [0.2, 0.5, -0.3];
        let mut g = [0.0; 3];
        d.gravity(&q0, &mut g);
        let mut arm = ChainArm::<3>::new(puma_chain(), Friction::none(), 10).unwrap();
        arm.reset(q0, [0.0; 3]);
        let hold = SVector::from(g);
        for _ in 0..100 {
            arm.step(&hold, 1e-3).unwrap();
        }
        assert_eq!(arm.state().q, SVector::from(q0), "no drift at balance");
        assert_eq!(arm.state().qd, SVector::<f64, 3>::zeros());
        let delta = SVector::<f64, 3>::new(5.0, 0.0, 0.0);
        let expected = d
            .mass_matrix(&q0)
            .clone()
            .cholesky()
            .unwrap()
            .solve(&nalgebra::DVector::from_column_slice(delta.as_slice()));
        arm.step(&(hold + delta), 1e-4).unwrap();
        let qdd = arm.state().qd / 1e-4;
        for i in 0..3 {
            let rel = (qdd[i] - expected[i]).abs() / expected.amax();
            assert!(rel < 0.01, "joint {i}: {} vs {}", qdd[i], expected[i]);
        }
        assert!(arm.state().q[0] > q0[0], "joint 1 moves towards δ");
        assert!(arm
            .step(&SVector::from([f64::NAN, 0.0, 0.0]), 1e-3)
            .is_err());
    }

    /// An error names every joint, at any joint count: a NaN on the rig's
    /// fourth joint is in the torque the error carries.
    #[test]
    fn a_chains_error_carries_all_its_joints() {
        let rig = include_str!("../tests/oracle/rig.urdf");
        let chain = Chain::from_urdf(rig, None, None).unwrap();
        let d = Dynamics::new(chain, &[0.0; 4]);
        let mut arm = ChainArm::<4>::new(d, Friction::none(), 1).unwrap();
        let tau = SVector::<f64, 4>::new(0.0, 0.0, 0.0, f64::NAN);
        match arm.step(&tau, 1e-3) {
            Err(ArmError::NonFiniteTorque { tau }) => assert!(tau[3].is_nan(), "{tau:?}"),
            other => panic!("{other:?}"),
        }
    }
}
