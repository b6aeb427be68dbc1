//! The DO-ILC law (docs/model.md, "The controller" and "The discrete scheme"): computed torque without gravity
//! compensation plus the learned disturbance term, and the learning memory.

use arm::any_arm::{ChainModel, ClosedFormPuma3, LawModel};
use loop_core::config::ControllerConfig;
use loop_core::{Config, Trajectory};
use nalgebra::{SMatrix, SVector};

/// Gains of the law for `N` joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains<const N: usize = 3> {
    /// Learning gain η (diagonal).
    pub eta: SVector<f64, N>,
    /// Velocity gain Kv (diagonal).
    pub kv: SVector<f64, N>,
    /// Position gain Kp (diagonal).
    pub kp: SVector<f64, N>,
    /// α in z = e' + α e.
    pub alpha: f64,
}

impl<const N: usize> Gains<N> {
    /// From the (validated) controller configuration.
    pub fn new(cfg: &ControllerConfig) -> Self {
        Gains {
            eta: cfg.eta.array().into(),
            kv: cfg.kv.array().into(),
            kp: cfg.kp.array().into(),
            alpha: cfg.alpha,
        }
    }
}

/// What the law computed at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput<const N: usize = 3> {
    /// Torque to apply, held over the period (N m).
    pub tau: SVector<f64, N>,
    /// z = e' + α e, to be added to the learning memory at this tick.
    pub z: SVector<f64, N>,
    /// Position error e = q_d − q.
    pub e: SVector<f64, N>,
    /// Velocity error e' = q'_d − q'.
    pub ed: SVector<f64, N>,
    /// True when the law asked for more than `plant.torque-limit` on some
    /// joint and `tau` was saturated there.
    pub saturated: bool,
}

/// The learning memory S(t): one N-vector per tick, the sum of z over past
/// trials. Allocated once, for the trial length; never grows.
#[derive(Debug, Clone, PartialEq)]
pub struct LearningMemory<const N: usize = 3> {
    sums: Vec<[f64; N]>,
}

impl<const N: usize> LearningMemory<N> {
    /// Zeroed memory for `ticks` ticks (S_0 = 0).
    pub fn new(ticks: usize) -> Self {
        LearningMemory {
            sums: vec![[0.0; N]; ticks],
        }
    }

    /// A memory from stored sums (e.g. a checkpoint).
    pub fn from_sums(sums: Vec<[f64; N]>) -> Self {
        LearningMemory { sums }
    }

    /// Number of ticks it covers.
    pub fn len(&self) -> usize {
        self.sums.len()
    }

    /// True when it covers no tick.
    pub fn is_empty(&self) -> bool {
        self.sums.is_empty()
    }

    /// S[n].
    #[inline]
    pub fn get(&self, n: usize) -> SVector<f64, N> {
        self.sums[n].into()
    }

    /// S[n] += z.
    #[inline]
    pub fn add(&mut self, n: usize, z: &SVector<f64, N>) {
        let s = &mut self.sums[n];
        for i in 0..N {
            s[i] += z[i];
        }
    }

    /// All sums, tick by tick.
    pub fn sums(&self) -> &[[f64; N]] {
        &self.sums
    }

    /// All sums, to be written (between trials, off the real-time thread).
    pub fn sums_mut(&mut self) -> &mut [[f64; N]] {
        &mut self.sums
    }

    /// Copies another memory of the same length into this one (no
    /// allocation). Counted per thread ([`memory_copies_on_this_thread`]):
    /// the real-time thread must make none.
    pub fn copy_from(&mut self, other: &LearningMemory<N>) {
        COPIES.with(|c| c.set(c.get() + 1));
        self.sums.copy_from_slice(&other.sums);
    }
}

thread_local! {
    static COPIES: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

/// How many whole memories this thread has copied ([`LearningMemory::copy_from`]).
pub fn memory_copies_on_this_thread() -> u64 {
    COPIES.with(|c| c.get())
}

/// The controller for `N` joints: its computed-torque feedback (the model
/// of the arm, gains, desired trajectory and actuator limits) and its
/// learning memory. The paper's PUMA-3 (`N = 3`, the closed form) is the
/// default.
#[derive(Debug, Clone)]
pub struct DoIlc<const N: usize = 3, M = ClosedFormPuma3> {
    feedback: Feedback<N, M>,
    memory: LearningMemory<N>,
}

impl DoIlc {
    /// A fresh controller (trial 1 runs on feedback alone).
    pub fn new(cfg: &Config) -> Self {
        Self::with_memory(cfg, LearningMemory::new(cfg.ticks_per_trial()))
    }

    /// A controller resuming from stored memory (length must match the trial).
    pub fn with_memory(cfg: &Config, memory: LearningMemory) -> Self {
        assert_eq!(
            memory.len(),
            cfg.ticks_per_trial(),
            "memory length must equal the trial length"
        );
        DoIlc::with_model(ClosedFormPuma3, LawTask::of(cfg), memory)
    }

    /// One tick of the closed-form PUMA-3 law: [`DoIlc::compute`], then
    /// [`DoIlc::learn`]; the torque. The instruction-count gate counts this
    /// function (`bench icount`). Not generic and never inlined, it is
    /// compiled here, in the law's crate, so its count moves when the law's
    /// code does, and not when a caller's crate is laid out anew.
    #[inline(never)]
    pub fn counted_tick(&mut self, n: usize, q: &[f64; 3], qd: &[f64; 3]) -> SVector<f64, 3> {
        let out = self.compute(n, q, qd);
        self.learn(n, &out.z);
        out.tau
    }
}

/// One law tick as the instruction-count gate counts it (`bench icount`):
/// [`DoIlc::compute`], then [`DoIlc::learn`]; the torque. Each
/// implementation is for one concrete law and is never inlined, so it is
/// compiled here, in the law's crate, as [`DoIlc::counted_tick`] is.
pub trait CountedTick<const N: usize> {
    /// One tick, counted.
    fn counted_tick(&mut self, n: usize, q: &[f64; N], qd: &[f64; N]) -> SVector<f64, N>;
}

impl CountedTick<3> for DoIlc {
    fn counted_tick(&mut self, n: usize, q: &[f64; 3], qd: &[f64; 3]) -> SVector<f64, 3> {
        DoIlc::counted_tick(self, n, q, qd)
    }
}

/// [`CountedTick`] for `$law` over each `$n => $model`: `$tick` (the law's
/// torque at a tick), then `learn`; never inlined, so compiled in this
/// crate whichever crate calls it.
macro_rules! counted_ticks {
    ($law:ident, $tick:ident: $($n:literal => $model:ty),*) => {$(
        impl $crate::law::CountedTick<$n> for $law<$n, $model> {
            #[inline(never)]
            fn counted_tick(
                &mut self,
                n: usize,
                q: &[f64; $n],
                qd: &[f64; $n],
            ) -> nalgebra::SVector<f64, $n> {
                let out = self.$tick(n, q, qd);
                self.learn(n, &out.z);
                out.tau
            }
        }
    )*};
}
pub(crate) use counted_ticks;

// A URDF chain's law at each joint count the loop is built for.
counted_ticks!(DoIlc, compute:
    1 => ChainModel<1>,
    2 => ChainModel<2>,
    3 => ChainModel<3>,
    4 => ChainModel<4>,
    5 => ChainModel<5>,
    6 => ChainModel<6>,
    7 => ChainModel<7>
);

/// What a law of `N` joints is given besides its model and memory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawTask<const N: usize> {
    /// The gains.
    pub gains: Gains<N>,
    /// The desired trajectory.
    pub trajectory: Trajectory<N>,
    /// The control period (s).
    pub period_s: f64,
    /// Each joint's actuator limit (N m): the law saturates there.
    pub torque_limit: [f64; N],
}

impl<const N: usize> LawTask<N> {
    /// The task of a validated configuration: its gains, trajectory,
    /// period and torque limits.
    pub fn of(cfg: &Config) -> Self {
        LawTask {
            gains: Gains::new(&cfg.controller),
            trajectory: Trajectory::new(&cfg.trajectory),
            period_s: cfg.period_s(),
            torque_limit: cfg.plant.torque_limit.array(),
        }
    }
}

impl<const N: usize, M: LawModel<N>> DoIlc<N, M> {
    /// A controller of `model` for `task`, resuming from `memory`.
    pub fn with_model(model: M, task: LawTask<N>, memory: LearningMemory<N>) -> Self {
        DoIlc {
            feedback: Feedback::new(model, task),
            memory,
        }
    }

    /// Computes the torque for tick `n` of the trial from the measured state:
    /// tau = M(q)[q''_d + Kv e' + Kp e] + C(q, q') q' + M(q) η S[n],
    /// saturated per joint at `plant.torque-limit` (the actuator's limit).
    ///
    /// The paper's experiment never reaches the limit (the default run peaks
    /// well below it), so there the saturation changes nothing. It matters
    /// after an outage: an arm pushed off its path asks for more than the
    /// actuators give, and an unsaturated command would be rejected by the
    /// plant tick after tick while the arm drifts further. Saturated, it is
    /// accepted and pulls the arm back. The learning uses z alone, so it is
    /// unaffected. A NaN stays NaN, for the plant to reject.
    #[inline]
    pub fn compute(&mut self, n: usize, q: &[f64; N], qd: &[f64; N]) -> LawOutput<N> {
        let ct = self.feedback.at(n, q, qd);
        let g = &self.feedback.gains;
        let dhat = ct.m * g.eta.component_mul(&self.memory.get(n));
        let (tau, saturated) = self.feedback.saturate(ct.demand + dhat);
        LawOutput {
            tau,
            z: ct.ed + ct.e * g.alpha,
            e: ct.e,
            ed: ct.ed,
            saturated,
        }
    }

    /// Same-sample learning update: S[n] += z_k[n] (after the torque is sent).
    #[inline]
    pub fn learn(&mut self, n: usize, z: &SVector<f64, N>) {
        self.memory.add(n, z);
    }

    /// The learning memory.
    pub fn memory(&self) -> &LearningMemory<N> {
        &self.memory
    }

    /// Exchanges the memory with another of the same length: O(1), no
    /// copy and no allocation (how a new memory reaches the real-time thread).
    #[inline]
    pub fn swap_memory(&mut self, other: &mut LearningMemory<N>) {
        assert_eq!(
            self.memory.len(),
            other.len(),
            "memories of one trial length"
        );
        std::mem::swap(&mut self.memory, other);
    }
}

/// Computed-torque feedback of `N` joints: the law's model of the arm, the
/// gains, the desired trajectory, the period and the actuator limits. DO-ILC
/// adds its learned term to it; the `pd` law is it alone.
#[derive(Debug, Clone)]
pub struct Feedback<const N: usize, M> {
    model: M,
    gains: Gains<N>,
    trajectory: Trajectory<N>,
    period_s: f64,
    torque_limit: SVector<f64, N>,
}

impl<const N: usize, M: LawModel<N>> Feedback<N, M> {
    /// The feedback of `model` for `task`.
    pub fn new(model: M, task: LawTask<N>) -> Self {
        Feedback {
            model,
            gains: task.gains,
            trajectory: task.trajectory,
            period_s: task.period_s,
            torque_limit: task.torque_limit.into(),
        }
    }

    /// [`ComputedTorque`] at tick `n` and state (`q`, `qd`).
    #[inline]
    pub fn at(&mut self, n: usize, q: &[f64; N], qd: &[f64; N]) -> ComputedTorque<N> {
        computed_torque(
            &mut self.model,
            &self.gains,
            &self.trajectory,
            self.period_s,
            n,
            q,
            qd,
        )
    }

    /// `demand` clamped to the actuator limits ([`saturate`]).
    #[inline]
    pub fn saturate(&self, demand: SVector<f64, N>) -> (SVector<f64, N>, bool) {
        saturate(demand, &self.torque_limit)
    }

    /// The output of a law that learns nothing within a trial (z = 0):
    /// `demand` saturated, with `ct`'s errors.
    #[inline]
    pub fn unlearned(&self, ct: &ComputedTorque<N>, demand: SVector<f64, N>) -> LawOutput<N> {
        let (tau, saturated) = self.saturate(demand);
        LawOutput {
            tau,
            z: SVector::zeros(),
            e: ct.e,
            ed: ct.ed,
            saturated,
        }
    }
}

/// Computed torque at tick `n`: the errors, M(q), and the demand
/// M(q)[q''_d + Kv e' + Kp e] + C(q, q') q' before saturation.
#[derive(Debug, Clone, Copy)]
pub struct ComputedTorque<const N: usize> {
    /// e = q_d − q.
    pub e: SVector<f64, N>,
    /// e' = q'_d − q'.
    pub ed: SVector<f64, N>,
    /// M(q).
    pub m: SMatrix<f64, N, N>,
    /// The feedback demand (N m).
    pub demand: SVector<f64, N>,
}

/// [`ComputedTorque`] of `model` with gains `g` against `trajectory`
/// (sampled every `period_s`) at tick `n` and state (`q`, `qd`).
#[inline]
fn computed_torque<const N: usize, M: LawModel<N>>(
    model: &mut M,
    g: &Gains<N>,
    trajectory: &Trajectory<N>,
    period_s: f64,
    n: usize,
    q: &[f64; N],
    qd: &[f64; N],
) -> ComputedTorque<N> {
    let q = SVector::from(*q);
    let qd = SVector::from(*qd);
    let d = trajectory.at_tick(n, period_s);
    let e = SVector::from(d.q) - q;
    let ed = SVector::from(d.qd) - qd;
    let (m, cqd) = model.inertia_and_coriolis(&q, &qd);
    let feedback = SVector::from(d.qdd) + g.kv.component_mul(&ed) + g.kp.component_mul(&e);
    ComputedTorque {
        e,
        ed,
        m,
        demand: m * feedback + cqd,
    }
}

/// `demand` clamped per joint to ±`limit`, and whether any joint was.
/// A NaN stays NaN, for the plant to reject.
#[inline]
pub fn saturate<const N: usize>(
    demand: SVector<f64, N>,
    limit: &SVector<f64, N>,
) -> (SVector<f64, N>, bool) {
    let tau = demand.zip_map(limit, |t, l| t.clamp(-l, l));
    let saturated = demand.iter().zip(limit.iter()).any(|(t, l)| t.abs() > *l);
    (tau, saturated)
}

#[cfg(test)]
mod tests {
    use super::*;
    use arm::model::{mass_matrix, Trig};
    use nalgebra::Vector3;

    #[test]
    fn torque_at_a_fixed_state_equals_hand_computation() {
        // Hand computation at t = 0 (tick 0), q = (π, 1, π) + (0.01, -0.02, 0.03),
        // q' = q'_d(0) - (0.1, 0.2, -0.1), S = 0: the errors, the gains'
        // v and z written out longhand.
        let cfg = Config::default();
        let mut c = DoIlc::new(&cfg);
        let pi = std::f64::consts::PI;
        let q = [pi + 0.01, 1.0 - 0.02, pi + 0.03];
        let qd = [4.0 * pi - 0.1, 0.4 * pi - 0.2, pi * pi / 2.0 + 0.1];
        let out = c.compute(0, &q, &qd);
        // e = (-0.01, 0.02, -0.03), e' = (0.1, 0.2, -0.1), q''_d(0) = 0.
        // v = Kv e' + Kp e = 27 e' + 675 e.
        let v = [
            27.0 * 0.1 - 675.0 * 0.01,
            27.0 * 0.2 + 675.0 * 0.02,
            -27.0 * 0.1 - 675.0 * 0.03,
        ];
        // M(q) and C(q, q') are the arm's (arm::model, checked against the
        // spec's coefficients and by energy in arm's own tests); what this
        // test holds is the law's composition of them: M v + C q'.
        let t = arm::model::Trig::new(&nalgebra::Vector3::from(q));
        let w = nalgebra::Vector3::from(qd);
        let tau = arm::model::mass_matrix(&t) * nalgebra::Vector3::from(v)
            + arm::model::coriolis(&t, &w) * w;
        let expect = [tau[0], tau[1], tau[2]];
        for i in 0..3 {
            assert!(
                (out.tau[i] - expect[i]).abs() < 1e-9 * (1.0 + expect[i].abs()),
                "joint {i}: {} vs {}",
                out.tau[i],
                expect[i]
            );
        }
        let z_expect = [0.1 - 0.25, 0.2 + 0.5, -0.1 - 0.75];
        for i in 0..3 {
            assert!((out.z[i] - z_expect[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn learned_term_is_m_eta_s() {
        let cfg = Config::default();
        let mut c = DoIlc::new(&cfg);
        // Near the path, so that nothing saturates.
        let d = Trajectory::<3>::new(&cfg.trajectory).at_tick(7, cfg.period_s());
        let q = [d.q[0] + 0.01, d.q[1] - 0.02, d.q[2] + 0.03];
        let qd = [d.qd[0] + 0.3, d.qd[1] - 0.2, d.qd[2] + 0.1];
        let before = c.compute(7, &q, &qd);
        assert!(!before.saturated, "{:?}", before.tau);
        let before = before.tau;
        let s = Vector3::new(0.5, -1.0, 2.0);
        c.learn(7, &s);
        let after = c.compute(7, &q, &qd).tau;
        let m = mass_matrix(&Trig::new(&Vector3::from(q)));
        let expect = m * (Vector3::new(4.0, 4.0, 4.0).component_mul(&s));
        assert!((after - before - expect).abs().max() < 1e-9);
        // Other ticks are untouched.
        assert_eq!(
            c.compute(8, &q, &qd).tau,
            DoIlc::new(&cfg).compute(8, &q, &qd).tau
        );
    }

    #[test]
    fn torque_saturates_at_the_limit_and_nan_stays_nan() {
        let cfg = Config::load(None, &["plant.torque-limit=[100, 200, 300]".into()]).unwrap();
        let mut c = DoIlc::new(&cfg);
        let d = Trajectory::<3>::new(&cfg.trajectory).at_tick(0, cfg.period_s());
        // Far off the path, each joint on the other side: the demand is
        // thousands of N m, in both directions.
        for sign in [1.0, -1.0] {
            let q = [d.q[0] + sign, d.q[1] - sign, d.q[2] + sign];
            let out = c.compute(0, &q, &d.qd);
            assert!(out.saturated);
            let unsat = DoIlc::new(&Config::default()).compute(0, &q, &d.qd).tau;
            for (i, l) in [100.0, 200.0, 300.0].iter().enumerate() {
                assert!(unsat[i].abs() > *l, "joint {i}: demand {}", unsat[i]);
                assert_eq!(out.tau[i], l * unsat[i].signum());
            }
        }
        // Near the path: no saturation, the torque untouched.
        let out = c.compute(0, &d.q, &d.qd);
        assert!(!out.saturated);
        assert_eq!(
            out.tau,
            DoIlc::new(&Config::default()).compute(0, &d.q, &d.qd).tau
        );
        // A NaN state gives a NaN torque, for the plant to reject; it is not
        // saturated into a plausible value.
        let out = c.compute(0, &[f64::NAN, 0.0, 0.0], &d.qd);
        assert!(out.tau.iter().any(|t| t.is_nan()));
        assert!(!out.saturated);
    }
}
