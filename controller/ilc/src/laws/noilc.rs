//! `controller.law = "noilc"`: norm-optimal ILC (Amann, Owens and Rogers
//! 1996) of an acceleration feedforward, in its causal form
//! ([`crate::noilc`]), behind the computed-torque feedback (docs/learning.md).
//!
//! **The real-time half** applies tau = M(q)[q''_d + Kv e' + Kp e + S[n]] +
//! C(q, q') q', S the feedforward its memory holds (rad/s² per joint). It
//! learns nothing within a trial (z = 0): the memory changes between trials
//! only.
//!
//! **The model.** Under that feedback each joint's error obeys
//! e'' + Kv e' + Kp e = −S + (what the controller's model misses), and
//! what it misses, to first order, is the friction. Linearised on the
//! desired path, under the torque the last trial's feedforward asks for,
//! the revised friction has a slope D by the velocity and Dτ by the torque
//! (the sticking near a reversal), and the error follows a linear model of
//! the whole arm, coupled through M(q_d) and time-varying along the trial:
//! e'' + (G Kv + M⁻¹ D) e' + G Kp e = −G S, with G = I − M⁻¹ Dτ M. Its
//! outputs are e and e'. Gravity, the Coulomb level and what the model gets
//! wrong are the repeating disturbance the learning removes.
//!
//! **Between trials** the half linearises the model anew (the feedforward
//! moves the torque, so the sticking), runs the Riccati recursion for its
//! gains K(t), then minimises, summed over joints,
//! q_e ‖e_{k+1}‖² + q_v ‖e'_{k+1}‖² + r ‖S_{k+1} − S_k‖²: the feedforward
//! k(t) from the trial's errors by the backward recursion, then the change
//! δS(t) = −K(t) δx(t) + k(t) run along the model (the lifted optimum of
//! that cost, computed causally). It allocates nothing after it was made,
//! and costs O(T N³). The plant holds the arm until it is done
//! ([`super::Law::HOLDS_BETWEEN_TRIALS`]).

use super::{BetweenTrials, ConfigureLaw, Law, LawSetup, TrialEnd};
use crate::law::{Feedback, LawOutput, LawTask, LearningMemory};
use crate::learning::Sums;
use crate::metrics::TrialVerdict;
use crate::noilc::{gemm_loops, ModelStep, NoilcError, NoilcGains};
use arm::any_arm::{ChainModel, ClosedFormPuma3, LawModel};
use loop_core::config::ConfigError;
use loop_core::Config;
use nalgebra::{DMatrix, DVector, SMatrix, SVector};

/// The real-time half (see the module docs).
#[derive(Debug, Clone)]
pub struct NormOptimal<const N: usize, M> {
    feedback: Feedback<N, M>,
    memory: LearningMemory<N>,
    /// The controller's model along the desired trajectory, by tick.
    along: Vec<Along<N>>,
}

/// One tick of the desired trajectory, with the controller's model there.
#[derive(Debug, Clone, Copy)]
struct Along<const N: usize> {
    /// M(q_d) and its inverse.
    m: SMatrix<f64, N, N>,
    m_inv: SMatrix<f64, N, N>,
    /// The law's torque on the desired path with no feedforward,
    /// M(q_d) q''_d + C(q_d, q'_d) q'_d.
    tau0: SVector<f64, N>,
    /// q'_d.
    qd: SVector<f64, N>,
}

impl<const N: usize, M: LawModel<N>> Law<N> for NormOptimal<N, M> {
    type BetweenTrials = NormOptimalStep<N>;
    const HOLDS_BETWEEN_TRIALS: bool = true;

    fn between_trials_half(&self, config: &Config) -> NormOptimalStep<N> {
        NormOptimalStep::new(config, self.along.clone())
            .expect("the weights were checked when the law was configured")
    }

    #[inline]
    fn reset(&mut self) {}

    #[inline]
    fn update(&mut self, n: usize, q: &[f64; N], qd: &[f64; N]) -> LawOutput<N> {
        let ct = self.feedback.at(n, q, qd);
        let ff = ct.m * self.memory.get(n);
        self.feedback.unlearned(&ct, ct.demand + ff)
    }

    #[inline]
    fn learn(&mut self, _n: usize, _z: &SVector<f64, N>) {}

    fn memory(&self) -> &LearningMemory<N> {
        &self.memory
    }

    fn swap_memory(&mut self, other: &mut LearningMemory<N>) {
        std::mem::swap(&mut self.memory, other);
    }
}

// The real-time tick as the instruction-count gate counts it (`bench
// icount`, step `noilc_controller_step`), for the closed form and a URDF
// chain of each joint count.
crate::law::counted_ticks!(NormOptimal, update:
    3 => ClosedFormPuma3,
    1 => ChainModel<1>,
    2 => ChainModel<2>,
    3 => ChainModel<3>,
    4 => ChainModel<4>,
    5 => ChainModel<5>,
    6 => ChainModel<6>,
    7 => ChainModel<7>
);

impl<const N: usize, M: LawModel<N>> ConfigureLaw<N, M> for NormOptimal<N, M> {
    fn configure(setup: LawSetup<'_, N, M>) -> Result<Self, ConfigError> {
        let mut model = setup.model;
        let cfg = setup.config;
        let trajectory = loop_core::Trajectory::<N>::new(&cfg.trajectory);
        let mut along = Vec::with_capacity(cfg.ticks_per_trial());
        for n in 0..cfg.ticks_per_trial() {
            let d = trajectory.at_tick(n, cfg.period_s());
            let qd = SVector::from(d.qd);
            let (m, c_qd) = model.inertia_and_coriolis(&SVector::from(d.q), &qd);
            let m_inv = m.try_inverse().ok_or_else(|| ConfigError::Invalid {
                key: "controller.law".into(),
                value: "\"noilc\"".into(),
                rule: format!("needs M(q) invertible along the trajectory; it is singular at tick {n}"),
            })?;
            let tau0 = m * SVector::from(d.qdd) + c_qd;
            along.push(Along { m, m_inv, tau0, qd });
        }
        // Build the half once here, so a weight it refuses is a config error.
        NormOptimalStep::new(cfg, along.clone())?;
        Ok(NormOptimal {
            feedback: Feedback::new(model, LawTask::<N>::of(cfg)),
            memory: setup.memory,
            along,
        })
    }
}

/// The share of sticking's slope by the torque the model keeps (see
/// [`LawFriction::slopes`]): one half, the midpoint of its one-sided
/// slopes. docs/notes/2026-12-25-norm-optimal-ilc.md measures 0 to 1: with
/// none the Panda's wrist learns 6 times slower; every share learns the
/// PUMA-3 monotonically down to about 1e-5 rad, below which the error
/// wobbles by up to 2× from trial to trial with no order in the share.
const STICKING_SLOPE: f64 = 0.5;

/// The friction the law's model assumes: `[model]`'s viscous friction and
/// sticking, times `controller.noilc-friction-scale`.
#[derive(Debug, Clone, Copy)]
struct LawFriction<const N: usize> {
    viscous: [f64; N],
    limit: [f64; N],
    inv_velocity: f64,
}

impl<const N: usize> LawFriction<N> {
    fn of(config: &Config) -> Self {
        let (m, k) = (&config.model, config.controller.noilc_friction_scale);
        let scaled = |v: [f64; N]| v.map(|x| x * k);
        LawFriction {
            viscous: scaled(m.viscous.array()),
            limit: scaled(m.stiction_limit.array()),
            inv_velocity: 1.0 / m.stiction_velocity,
        }
    }

    /// Joint j's friction slopes at velocity `v` and torque `tau`: by the
    /// velocity (N m s/rad), and by the torque (0 to 1).
    ///
    /// - By the velocity, the viscous coefficient. The stiction term's own
    ///   slope by the velocity is left out: it changes sign with the
    ///   torque, and in the model it makes the damping negative at each
    ///   reversal, which a friction model off by half turns into a rising
    ///   error (measured in docs/notes/2026-12-25-norm-optimal-ilc.md).
    /// - By the torque, sticking: the revised friction follows the torque
    ///   clamped at ±K with the weight w = exp(−(v/l)²), so the slope is w
    ///   on the stuck side of the limit and 0 on the sliding side. At a
    ///   reversal the trials cross the limit, and the model takes the
    ///   midpoint of the two ([`STICKING_SLOPE`]).
    fn slopes(&self, j: usize, v: f64, tau: f64) -> (f64, f64) {
        let x2 = (v * self.inv_velocity).powi(2);
        // Past x² = 50 the stiction term is below 2e-22 (arm::friction).
        let w = if x2 > 50.0 { 0.0 } else { (-x2).exp() };
        let by_torque = match tau.abs() < self.limit[j] {
            true => STICKING_SLOPE * w,
            false => 0.0,
        };
        (self.viscous[j], by_torque)
    }
}

/// The between-trials half: the model along the trial, its [`NoilcGains`],
/// and the buffers of the per-trial recursion, all allocated once.
#[derive(Debug, Clone)]
pub struct NormOptimalStep<const N: usize> {
    along: Vec<Along<N>>,
    friction: LawFriction<N>,
    kp: SVector<f64, N>,
    kv: SVector<f64, N>,
    h: f64,
    gains: NoilcGains,
    /// The trial's output errors: (e, e') at tick t + 1 for step t.
    e: Vec<DVector<f64>>,
    /// The feedforward of the recursion, k(t).
    k: Vec<DVector<f64>>,
    /// δx along the model, its next value, and δS (one tick's).
    dx: DVector<f64>,
    dx_next: DVector<f64>,
    ds: DVector<f64>,
    /// The continuous model of one tick, A (2N × 2N) and B (2N × N).
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    /// `controller.learn-max-misses`: a trial with more is not learned from.
    max_misses: u64,
}

impl<const N: usize> NormOptimalStep<N> {
    /// The half for `config`'s weights, period and friction, along
    /// `along`. Allocates; nothing after it does.
    fn new(config: &Config, along: Vec<Along<N>>) -> Result<Self, ConfigError> {
        let c = &config.controller;
        let w = c.noilc_weights::<N>();
        let ticks = along.len();
        let steps = vec![
            ModelStep {
                a: DMatrix::identity(2 * N, 2 * N),
                b: DMatrix::zeros(2 * N, N),
                c: DMatrix::identity(2 * N, 2 * N),
            };
            ticks
        ];
        let q_diag: Vec<f64> = w.q_position.iter().chain(&w.q_velocity).copied().collect();
        let q = DMatrix::from_diagonal(&DVector::from_vec(q_diag));
        let r = DMatrix::from_diagonal(&DVector::from_row_slice(&w.r));
        let refused = |e: crate::noilc::NoilcError| ConfigError::Invalid {
            key: "controller.noilc-r".into(),
            value: format!("{:?}", w.r),
            rule: e.to_string(),
        };
        let gains = NoilcGains::new(steps, q, r).map_err(refused)?;
        let mut half = NormOptimalStep {
            along,
            friction: LawFriction::of(config),
            kp: SVector::from(c.kp.array::<N>()),
            kv: SVector::from(c.kv.array::<N>()),
            h: config.period_s(),
            gains,
            e: vec![DVector::zeros(2 * N); ticks],
            k: vec![DVector::zeros(N); ticks],
            dx: DVector::zeros(2 * N),
            dx_next: DVector::zeros(2 * N),
            ds: DVector::zeros(N),
            a: DMatrix::zeros(2 * N, 2 * N),
            b: DMatrix::zeros(2 * N, N),
            max_misses: u64::from(c.learn_max_misses),
        };
        // The model along the desired trajectory with no feedforward, so a
        // model the recursion refuses is a config error.
        let at_rest = vec![[0.0; N]; ticks];
        for t in 0..ticks {
            half.linearise(t, &at_rest[t]);
        }
        half.gains.recompute().map_err(refused)?;
        Ok(half)
    }

    /// Step t of the error model on the desired path under feedforward `s`
    /// (the last trial's), x = −(e, e'):
    /// x' = [0 I; −G Kp −(G Kv + M⁻¹ D)] x + [0; G] S, with G = I − M⁻¹ Dτ M,
    /// D and Dτ the friction's slopes by velocity and by torque, held over
    /// the period (second order in h).
    fn linearise(&mut self, t: usize, s: &[f64; N]) {
        let at = &self.along[t];
        let tau = at.tau0 + at.m * SVector::from(*s);
        let (mut dv, mut dt) = (SVector::<f64, N>::zeros(), SVector::<f64, N>::zeros());
        for j in 0..N {
            (dv[j], dt[j]) = self.friction.slopes(j, at.qd[j], tau[j]);
        }
        let g = SMatrix::<f64, N, N>::identity() - at.m_inv * SMatrix::from_diagonal(&dt) * at.m;
        let damping = g * SMatrix::from_diagonal(&self.kv) + at.m_inv * SMatrix::from_diagonal(&dv);
        let stiffness = g * SMatrix::from_diagonal(&self.kp);
        let (a, b) = (&mut self.a, &mut self.b);
        a.fill(0.0);
        b.fill(0.0);
        for i in 0..N {
            a[(i, N + i)] = 1.0;
            for j in 0..N {
                a[(N + i, j)] = -stiffness[(i, j)];
                a[(N + i, N + j)] = -damping[(i, j)];
                b[(N + i, j)] = g[(i, j)];
            }
        }
        // Ad = I + A h + A² h²/2, Bd = B h + A B h²/2.
        let h = self.h;
        let step = self.gains.step_mut(t);
        gemm_loops(&mut step.a, 0.5 * h * h, a, false, a, 0.0);
        gemm_loops(&mut step.b, 0.5 * h * h, a, false, b, 0.0);
        for i in 0..2 * N {
            step.a[(i, i)] += 1.0;
            for j in 0..2 * N {
                step.a[(i, j)] += h * a[(i, j)];
            }
            for j in 0..N {
                step.b[(i, j)] += h * b[(i, j)];
            }
        }
    }

    /// The next feedforward, `end.start` plus the optimal change on the
    /// model along this trial, into `next`.
    fn learn(&mut self, end: &TrialEnd<'_, N>, next: &mut Sums<N>) -> Result<(), NoilcError> {
        let ticks = self.e.len();
        let (e, ed) = (end.errors.e(), end.errors.ed());
        for t in 0..ticks {
            self.linearise(t, &end.start[t]);
            let out = &mut self.e[t];
            match t + 1 < ticks {
                true => {
                    for j in 0..N {
                        out[j] = e[t + 1][j];
                        out[N + j] = ed[t + 1][j];
                    }
                }
                false => out.fill(0.0),
            }
        }
        self.gains.recompute()?;
        self.gains.feedforward(&self.e, &mut self.k);
        self.dx.fill(0.0);
        for t in 0..ticks {
            // δS(t) = k(t) − K(t) δx(t); δx(t+1) = A δx(t) + B δS(t).
            self.ds.copy_from(&self.k[t]);
            self.ds.gemv(-1.0, self.gains.feedback(t), &self.dx, 1.0);
            let step = self.gains.step(t);
            self.dx_next.gemv(1.0, &step.a, &self.dx, 0.0);
            self.dx_next.gemv(1.0, &step.b, &self.ds, 1.0);
            std::mem::swap(&mut self.dx, &mut self.dx_next);
            for j in 0..N {
                next[t][j] = end.start[t][j] + self.ds[j];
            }
        }
        Ok(())
    }
}

impl<const N: usize> BetweenTrials<N> for NormOptimalStep<N> {
    fn between_trials(&mut self, end: &TrialEnd<'_, N>, next: &mut Sums<N>) -> TrialVerdict {
        if end.misses > self.max_misses {
            next.copy_from_slice(end.start);
            return TrialVerdict::Discarded { misses: end.misses };
        }
        let learned = self.learn(end, next).is_ok();
        if !learned || next.iter().flatten().any(|x| !x.is_finite()) {
            // The model along this trial was not usable: keep the memory.
            next.copy_from_slice(end.start);
            return TrialVerdict::Discarded { misses: end.misses };
        }
        TrialVerdict::Learned
    }
}
