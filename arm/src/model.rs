//! Rigid-body model of the first three joints of a PUMA 560 (docs/model.md, "The plant"):
//! inertia M(q), its partial derivatives, the Christoffel-symbol Coriolis
//! matrix C(q, q') and gravity G(q). Nothing depends on q1.
//!
//! Both the plant and the controller use these functions, so the
//! controller's M and C are the plant's by construction.

use nalgebra::{Matrix3, Vector3};

/// Sines and cosines of one configuration, computed once and shared by
/// M, dM/dq and G.
#[derive(Debug, Clone, Copy)]
pub struct Trig {
    s2: f64,
    c2: f64,
    s3: f64,
    c3: f64,
    s23: f64,
    c23: f64,
}

impl Trig {
    /// Evaluates the trigonometric terms at `q`: two `sin_cos`, and the sum
    /// angle q2 + q3 from them by the addition formulas.
    #[inline]
    pub fn new(q: &Vector3<f64>) -> Self {
        let (s2, c2) = q[1].sin_cos();
        let (s3, c3) = q[2].sin_cos();
        Self::from_sin_cos(s2, c2, s3, c3)
    }

    #[inline]
    fn from_sin_cos(s2: f64, c2: f64, s3: f64, c3: f64) -> Self {
        Trig {
            s2,
            c2,
            s3,
            c3,
            s23: s2 * c3 + c2 * s3,
            c23: c2 * c3 - s2 * s3,
        }
    }

    /// The terms at q + (·, d2, d3), rotated from these ones. The RK4
    /// stages lie within one sub-step of the state they start from, so the
    /// offsets are tiny: sin and cos of an offset below [`Trig::SMALL`]
    /// come from their Taylor series (to x^5 and x^6: truncation below
    /// 2e-18), with no library call; a larger offset (never in a sane run)
    /// takes `sin_cos`.
    #[inline]
    pub fn rotated(&self, d2: f64, d3: f64) -> Self {
        let (sd2, cd2) = small_sin_cos(d2);
        let (sd3, cd3) = small_sin_cos(d3);
        Self::from_sin_cos(
            self.s2 * cd2 + self.c2 * sd2,
            self.c2 * cd2 - self.s2 * sd2,
            self.s3 * cd3 + self.c3 * sd3,
            self.c3 * cd3 - self.s3 * sd3,
        )
    }

    /// Largest offset [`Trig::rotated`] expands in series (rad).
    pub const SMALL: f64 = 0.01;
}

/// (sin x, cos x): Taylor series for |x| < [`Trig::SMALL`], else `sin_cos`.
#[inline]
fn small_sin_cos(x: f64) -> (f64, f64) {
    if x.abs() >= Trig::SMALL {
        return x.sin_cos();
    }
    // Horner form with the coefficients 1/n! as constants (no division),
    // to the last term that can move an f64 result: for |x| < 0.01 the
    // first omitted ones, x^7/7! and x^8/8!, are below 2e-18 and 3e-21.
    const S: [f64; 2] = [-1.0 / 6.0, 1.0 / 120.0];
    const C: [f64; 3] = [-1.0 / 2.0, 1.0 / 24.0, -1.0 / 720.0];
    let x2 = x * x;
    let s = x * (1.0 + x2 * (S[0] + x2 * S[1]));
    let c = 1.0 + x2 * (C[0] + x2 * (C[1] + x2 * C[2]));
    (s, c)
}

/// Inertia matrix M(q) (symmetric, positive definite).
#[inline]
pub fn mass_matrix(t: &Trig) -> Matrix3<f64> {
    let Trig {
        s2,
        c2,
        s3,
        c3,
        s23,
        c23,
    } = *t;
    let m11 = 2.57 + 1.38 * c2 * c2 + 0.30 * s23 * s23 + 0.744 * c2 * s23
        - 0.0213 * s23 * c23
        - 0.022 * c2 * c23;
    let m12 = 0.69 * s2 - 0.134 * c23 + 0.0238 * c2 - 0.00379 * s23;
    let m13 = -0.134 * c23 - 0.00379 * s23;
    let m22 = 6.79 + 0.744 * s3 - 0.022 * c3;
    let m23 = 0.333 + 0.372 * s3 - 0.011 * c3;
    let m33 = 1.16;
    Matrix3::new(m11, m12, m13, m12, m22, m23, m13, m23, m33)
}

/// Partial derivatives [dM/dq1, dM/dq2, dM/dq3] (dM/dq1 = 0).
#[inline]
pub fn mass_matrix_partials(t: &Trig) -> [Matrix3<f64>; 3] {
    let Trig {
        s2,
        c2,
        s3,
        c3,
        s23,
        c23,
    } = *t;
    let cos2_23 = c23 * c23 - s23 * s23;
    let d11_2 = -2.76 * s2 * c2 + 0.60 * s23 * c23 + 0.744 * (c2 * c23 - s2 * s23)
        - 0.0213 * cos2_23
        + 0.022 * (s2 * c23 + c2 * s23);
    let d11_3 = 0.60 * s23 * c23 + 0.744 * c2 * c23 - 0.0213 * cos2_23 + 0.022 * c2 * s23;
    let d12_2 = 0.69 * c2 + 0.134 * s23 - 0.0238 * s2 - 0.00379 * c23;
    let d12_3 = 0.134 * s23 - 0.00379 * c23;
    let d13 = 0.134 * s23 - 0.00379 * c23;
    let d22_3 = 0.744 * c3 + 0.022 * s3;
    let d23_3 = 0.372 * c3 + 0.011 * s3;
    let dq2 = Matrix3::new(d11_2, d12_2, d13, d12_2, 0.0, 0.0, d13, 0.0, 0.0);
    let dq3 = Matrix3::new(d11_3, d12_3, d13, d12_3, d22_3, d23_3, d13, d23_3, 0.0);
    [Matrix3::zeros(), dq2, dq3]
}

/// Coriolis and centrifugal matrix from the Christoffel symbols of M:
/// C_ij = Σ_k ½ (∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i) q'_k.
#[inline]
pub fn coriolis(t: &Trig, qd: &Vector3<f64>) -> Matrix3<f64> {
    let d = mass_matrix_partials(t);
    let mut c = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            let mut acc = 0.0;
            for k in 0..3 {
                acc += 0.5 * (d[k][(i, j)] + d[j][(i, k)] - d[i][(j, k)]) * qd[k];
            }
            c[(i, j)] = acc;
        }
    }
    c
}

/// Gravity torques G(q).
#[inline]
pub fn gravity(t: &Trig) -> Vector3<f64> {
    let Trig {
        s2, c2, s23, c23, ..
    } = *t;
    Vector3::new(
        0.0,
        -37.2 * c2 - 8.4 * s23 + 1.02 * s2,
        -8.4 * s23 + 0.25 * c23,
    )
}

/// The Coriolis and centrifugal torque C(q, q') q', without forming C:
/// Σ_jk Γ_ijk q'_j q'_k = (Ṁ q')_i − ½ q'ᵀ (∂M/∂q_i) q', with
/// Ṁ = Σ_k ∂M/∂q_k q'_k (∂M/∂q1 = 0). Equal to `coriolis(t, qd) * qd`
/// up to rounding, for a quarter of the work.
#[inline]
pub fn coriolis_torque(t: &Trig, qd: &Vector3<f64>) -> Vector3<f64> {
    let [_, d2, d3] = mass_matrix_partials(t);
    let (v1, v2, v3) = (qd[0], qd[1], qd[2]);
    // Ṁ, symmetric: entries of d2 and d3 weighted by q'2 and q'3.
    let md = |i: usize, j: usize| d2[(i, j)] * v2 + d3[(i, j)] * v3;
    let quad = |d: &Matrix3<f64>| {
        d[(0, 0)] * v1 * v1
            + d[(1, 1)] * v2 * v2
            + d[(2, 2)] * v3 * v3
            + 2.0 * (d[(0, 1)] * v1 * v2 + d[(0, 2)] * v1 * v3 + d[(1, 2)] * v2 * v3)
    };
    Vector3::new(
        md(0, 0) * v1 + md(0, 1) * v2 + md(0, 2) * v3,
        md(1, 0) * v1 + md(1, 1) * v2 + md(1, 2) * v3 - 0.5 * quad(&d2),
        md(2, 0) * v1 + md(2, 1) * v2 + md(2, 2) * v3 - 0.5 * quad(&d3),
    )
}

/// Solves M x = b for a symmetric positive definite 3×3 M by its adjugate
/// (one division, and independent products instead of a chain of pivots);
/// `None` unless M passes Sylvester's test (positive leading minors). M of
/// this arm has a condition number below 8, so the adjugate loses nothing
/// measurable against a factorisation (the test compares with Cholesky).
#[inline]
pub fn solve_spd3(m: &Matrix3<f64>, b: &Vector3<f64>) -> Option<Vector3<f64>> {
    let (a, b_, c) = (m[(0, 0)], m[(0, 1)], m[(0, 2)]);
    let (d, e, f) = (m[(1, 1)], m[(1, 2)], m[(2, 2)]);
    // Cofactors of the symmetric matrix [a b c; b d e; c e f].
    let c11 = d * f - e * e;
    let c12 = c * e - b_ * f;
    let c13 = b_ * e - c * d;
    let c22 = a * f - c * c;
    let c23 = b_ * c - a * e;
    let c33 = a * d - b_ * b_;
    let det = a * c11 + b_ * c12 + c * c13;
    if !(a > 0.0 && c33 > 0.0 && det > 0.0) {
        return None;
    }
    let inv = 1.0 / det;
    Some(Vector3::new(
        (c11 * b[0] + c12 * b[1] + c13 * b[2]) * inv,
        (c12 * b[0] + c22 * b[1] + c23 * b[2]) * inv,
        (c13 * b[0] + c23 * b[1] + c33 * b[2]) * inv,
    ))
}

/// Jacobian ∂G/∂q (used to bound the gravity term in the stability report).
pub fn gravity_jacobian(t: &Trig) -> Matrix3<f64> {
    let Trig {
        s2, c2, s23, c23, ..
    } = *t;
    let g2_2 = 37.2 * s2 - 8.4 * c23 + 1.02 * c2;
    let g2_3 = -8.4 * c23;
    let g3_23 = -8.4 * c23 - 0.25 * s23;
    Matrix3::new(0.0, 0.0, 0.0, 0.0, g2_2, g2_3, 0.0, g3_23, g3_23)
}

/// Kinetic energy ½ q'ᵀ M(q) q'.
pub fn kinetic_energy(q: &Vector3<f64>, qd: &Vector3<f64>) -> f64 {
    0.5 * qd.dot(&(mass_matrix(&Trig::new(q)) * qd))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn grid() -> impl Iterator<Item = Vector3<f64>> {
        let n = 37;
        (0..n).flat_map(move |a| {
            (0..n).map(move |b| {
                let q2 = -PI + 2.0 * PI * a as f64 / (n - 1) as f64;
                let q3 = -PI + 2.0 * PI * b as f64 / (n - 1) as f64;
                Vector3::new(0.3, q2, q3)
            })
        })
    }

    #[test]
    fn mass_matrix_symmetric_positive_definite_on_grid() {
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for q in grid() {
            let m = mass_matrix(&Trig::new(&q));
            assert_eq!(m, m.transpose());
            assert!(m.cholesky().is_some(), "not PD at {q:?}");
            let ev = m.symmetric_eigenvalues();
            lo = lo.min(ev.min());
            hi = hi.max(ev.max());
        }
        // Spec: eigenvalues in about [1.08, 7.75].
        assert!(lo > 1.0 && lo < 1.15, "lambda_min {lo}");
        assert!(hi > 7.6 && hi < 7.9, "lambda_max {hi}");
    }

    #[test]
    fn partials_equal_central_differences() {
        let h = 1e-6;
        for q in grid().step_by(7) {
            let d = mass_matrix_partials(&Trig::new(&q));
            for k in 0..3 {
                let mut qp = q;
                let mut qm = q;
                qp[k] += h;
                qm[k] -= h;
                let num = (mass_matrix(&Trig::new(&qp)) - mass_matrix(&Trig::new(&qm))) / (2.0 * h);
                let err = (num - d[k]).abs().max();
                assert!(err < 1e-8, "dM/dq{} at {q:?}: err {err}", k + 1);
            }
        }
    }

    #[test]
    fn gravity_jacobian_equals_central_differences() {
        let h = 1e-6;
        for q in grid().step_by(11) {
            let j = gravity_jacobian(&Trig::new(&q));
            for k in 0..3 {
                let mut qp = q;
                let mut qm = q;
                qp[k] += h;
                qm[k] -= h;
                let num = (gravity(&Trig::new(&qp)) - gravity(&Trig::new(&qm))) / (2.0 * h);
                assert!((num - j.column(k)).abs().max() < 1e-7);
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn prop_m_spd_and_mdot_minus_2c_skew(
            q in proptest::array::uniform3(-10.0f64..10.0),
            qd in proptest::array::uniform3(-20.0f64..20.0),
        ) {
            let (q, qd) = (Vector3::from(q), Vector3::from(qd));
            let t = Trig::new(&q);
            let m = mass_matrix(&t);
            proptest::prop_assert_eq!(m, m.transpose());
            proptest::prop_assert!(m.symmetric_eigenvalues().min() > 1.0);
            let d = mass_matrix_partials(&t);
            let n = (d[0] * qd[0] + d[1] * qd[1] + d[2] * qd[2]) - 2.0 * coriolis(&t, &qd);
            proptest::prop_assert!((n + n.transpose()).abs().max() < 1e-11);
        }
    }

    #[test]
    fn coriolis_torque_equals_the_matrix_times_the_velocity() {
        let vels = [
            Vector3::new(1.0, -2.0, 0.5),
            Vector3::new(-3.0, 0.7, 4.0),
            Vector3::new(12.0, 1.2, 4.9),
        ];
        for q in grid().step_by(3) {
            let t = Trig::new(&q);
            for qd in &vels {
                let want = coriolis(&t, qd) * qd;
                let got = coriolis_torque(&t, qd);
                let err = (got - want).abs().max() / want.abs().max().max(1.0);
                assert!(err < 1e-13, "C q' at {q:?}, {qd:?}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn direct_solve_equals_cholesky_and_refuses_an_indefinite_matrix() {
        let b = Vector3::new(3.0, -1.0, 7.5);
        for q in grid().step_by(5) {
            let m = mass_matrix(&Trig::new(&q));
            let want = m.cholesky().unwrap().solve(&b);
            let got = solve_spd3(&m, &b).unwrap();
            assert!(
                (got - want).abs().max() < 1e-13 * want.abs().max(),
                "{got} vs {want}"
            );
        }
        let mut m = mass_matrix(&Trig::new(&Vector3::new(0.0, 0.3, 0.2)));
        m[(2, 2)] = -1.0;
        assert_eq!(solve_spd3(&m, &b), None);
        m[(0, 0)] = f64::NAN;
        assert_eq!(solve_spd3(&m, &b), None);
    }

    #[test]
    fn rotated_trig_equals_direct_evaluation() {
        for q in grid().step_by(4) {
            let base = Trig::new(&q);
            for (d2, d3) in [(1e-4, -3e-4), (-0.009, 0.0099), (0.0, 0.0), (0.5, -2.0)] {
                let got = base.rotated(d2, d3);
                let want = Trig::new(&Vector3::new(q[0], q[1] + d2, q[2] + d3));
                let pairs = [
                    (got.s2, want.s2),
                    (got.c2, want.c2),
                    (got.s3, want.s3),
                    (got.c3, want.c3),
                    (got.s23, want.s23),
                    (got.c23, want.c23),
                ];
                for (g, w) in pairs {
                    assert!((g - w).abs() < 1e-15, "{g} vs {w} at {q:?} + ({d2}, {d3})");
                }
            }
        }
    }

    #[test]
    fn mdot_minus_2c_is_skew_symmetric() {
        let vels = [
            Vector3::new(1.0, -2.0, 0.5),
            Vector3::new(-3.0, 0.7, 4.0),
            Vector3::new(12.0, 1.2, 4.9),
        ];
        for q in grid().step_by(5) {
            let t = Trig::new(&q);
            let d = mass_matrix_partials(&t);
            for qd in &vels {
                let mdot = d[0] * qd[0] + d[1] * qd[1] + d[2] * qd[2];
                let n = mdot - 2.0 * coriolis(&t, qd);
                let asym = (n + n.transpose()).abs().max();
                assert!(asym < 1e-12, "N + N^T = {asym} at {q:?}");
            }
        }
    }

    /// One term of an entry of M or G: its trigonometric factor, and the
    /// paper's coefficient (0 for a term the paper drops).
    struct Term {
        name: &'static str,
        factor: fn(&Trig) -> f64,
        paper: f64,
    }

    /// An entry of M or G: its name, its value at state k, and its terms.
    type Entry<'a> = (&'static str, Box<dyn Fn(usize) -> f64 + 'a>, Vec<Term>);

    fn term(name: &'static str, factor: fn(&Trig) -> f64, paper: f64) -> Term {
        Term {
            name,
            factor,
            paper,
        }
    }

    /// The least-squares coefficients of `y` on the columns of `a`, and the
    /// largest residual.
    fn fit(a: &nalgebra::DMatrix<f64>, y: &[f64]) -> (Vec<f64>, f64) {
        let b = nalgebra::DVector::from_column_slice(y);
        let x = a.clone().svd(true, true).solve(&b, 1e-12).unwrap();
        let residual = (a * &x - &b).amax();
        (x.iter().copied().collect(), residual)
    }

    /// The PUMA-3 URDF (robots/puma560-3: Armstrong, Khatib and Burdick's
    /// link data, the motor inertias as armature) through the generic
    /// dynamics, against the paper's abbreviated closed form, term by term
    /// (docs/model.md, "The PUMA-3 URDF and the closed form"). Each entry
    /// of M and G is fitted on the paper's trigonometric terms plus the
    /// ones it drops: the fit is exact, so those are all the terms there
    /// are; each of the paper's coefficients is within 6 % (one, m11's c2²,
    /// within 20 %: 1.60 from the link data, 1.38 lumped); each dropped
    /// term is under 1 % of its entry's largest.
    #[test]
    fn the_akb_urdf_has_the_closed_forms_terms_within_a_few_percent() {
        let urdf = include_str!("../../robots/puma560-3/puma560-3.urdf");
        let chain = crate::chain::Chain::from_urdf(urdf, None, None).unwrap();
        // Jm G² per joint, as Corke's puma560akb gives Jm and G.
        let armature = [
            291e-6 * 62.6111f64.powi(2),
            409e-6 * 107.815f64.powi(2),
            299e-6 * 53.7063f64.powi(2),
        ];
        let mut dynamics = crate::dynamics::Dynamics::new(chain, &armature);
        let (states, mut m, mut g) = (grid().collect::<Vec<_>>(), Vec::new(), Vec::new());
        for q in &states {
            m.push(dynamics.mass_matrix(q.as_slice()).clone());
            let mut gq = [0.0; 3];
            dynamics.gravity(q.as_slice(), &mut gq);
            g.push(gq);
        }
        let entries: [Entry; 8] = [
            (
                "m11",
                Box::new(|s| m[s][(0, 0)]),
                vec![
                    term("1", |_| 1.0, 2.57),
                    term("c2²", |t| t.c2 * t.c2, 1.38),
                    term("s23²", |t| t.s23 * t.s23, 0.30),
                    term("c2 s23", |t| t.c2 * t.s23, 0.744),
                    term("s23 c23", |t| t.s23 * t.c23, -0.0213),
                    term("c2 c23", |t| t.c2 * t.c23, -0.022),
                    term("s2 c2", |t| t.s2 * t.c2, 0.0),
                ],
            ),
            (
                "m12",
                Box::new(|s| m[s][(0, 1)]),
                vec![
                    term("s2", |t| t.s2, 0.69),
                    term("c23", |t| t.c23, -0.134),
                    term("c2", |t| t.c2, 0.0238),
                    term("s23", |t| t.s23, -0.00379),
                ],
            ),
            (
                "m13",
                Box::new(|s| m[s][(0, 2)]),
                vec![
                    term("c23", |t| t.c23, -0.134),
                    term("s23", |t| t.s23, -0.00379),
                ],
            ),
            (
                "m22",
                Box::new(|s| m[s][(1, 1)]),
                vec![
                    term("1", |_| 1.0, 6.79),
                    term("s3", |t| t.s3, 0.744),
                    term("c3", |t| t.c3, -0.022),
                ],
            ),
            (
                "m23",
                Box::new(|s| m[s][(1, 2)]),
                vec![
                    term("1", |_| 1.0, 0.333),
                    term("s3", |t| t.s3, 0.372),
                    term("c3", |t| t.c3, -0.011),
                ],
            ),
            (
                "m33",
                Box::new(|s| m[s][(2, 2)]),
                vec![term("1", |_| 1.0, 1.16)],
            ),
            (
                "g2",
                Box::new(|s| g[s][1]),
                vec![
                    term("c2", |t| t.c2, -37.2),
                    term("s23", |t| t.s23, -8.4),
                    term("s2", |t| t.s2, 1.02),
                    term("c23", |t| t.c23, 0.0),
                ],
            ),
            (
                "g3",
                Box::new(|s| g[s][2]),
                vec![term("s23", |t| t.s23, -8.4), term("c23", |t| t.c23, 0.25)],
            ),
        ];
        for (entry, value, terms) in &entries {
            let trig: Vec<Trig> = states.iter().map(Trig::new).collect();
            let a = nalgebra::DMatrix::from_fn(states.len(), terms.len(), |r, c| {
                (terms[c].factor)(&trig[r])
            });
            let y: Vec<f64> = (0..states.len()).map(value).collect();
            let (coef, residual) = fit(&a, &y);
            let largest = coef.iter().fold(0.0f64, |x, c| x.max(c.abs()));
            assert!(
                residual < 1e-9 * largest,
                "{entry}: residual {residual}: a term is missing"
            );
            for (t, c) in terms.iter().zip(&coef) {
                eprintln!("{entry} {:>8}: {c:>9.5} (paper {})", t.name, t.paper);
                let ok = if t.paper == 0.0 {
                    c.abs() < 0.01 * largest
                } else {
                    let tolerance = if (*entry, t.name) == ("m11", "c2²") {
                        0.20
                    } else {
                        0.06
                    };
                    ((c - t.paper) / t.paper).abs() < tolerance
                };
                assert!(
                    ok,
                    "{entry}, term {}: {c:.5} from the URDF, {} in the paper",
                    t.name, t.paper
                );
            }
        }
        // G1 is zero: the waist axis is vertical.
        assert!(g.iter().all(|x| x[0].abs() < 1e-12));
    }
}
