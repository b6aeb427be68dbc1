//! The revised Coulomb + viscous friction of docs/model.md ("The plant"; the disturbance d_r).

use crate::params::ModelConfig;
use nalgebra::SVector;

/// (q' / v_s)² past which the stiction term exp(−(q'/v_s)²) is negligible.
const STICTION_NEGLIGIBLE_X2: f64 = 50.0;

/// Friction parameters of each of `N` joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Friction<const N: usize = 3> {
    coulomb: [f64; N],
    viscous: [f64; N],
    /// 1 / stiction_velocity, so that each evaluation multiplies.
    inv_stiction_velocity: f64,
    stiction_limit: [f64; N],
}

impl Friction<3> {
    /// From the model configuration.
    pub fn new(cfg: &ModelConfig) -> Self {
        Friction::per_joint(
            cfg.coulomb.array(),
            cfg.viscous.array(),
            cfg.stiction_velocity,
            cfg.stiction_limit.array(),
        )
    }
}

impl<const N: usize> Friction<N> {
    /// Coulomb level c1 (N m), viscous coefficient c2 (N m s/rad) and
    /// sticking limit K (N m) per joint, and the stiction velocity l (rad/s).
    pub fn per_joint(
        coulomb: [f64; N],
        viscous: [f64; N],
        stiction_velocity: f64,
        stiction_limit: [f64; N],
    ) -> Self {
        Friction {
            coulomb,
            viscous,
            inv_stiction_velocity: 1.0 / stiction_velocity,
            stiction_limit,
        }
    }

    /// This friction with every coefficient (Coulomb, viscous, sticking
    /// limit) divided by `s`; the stiction velocity is kept.
    pub fn over(self, s: f64) -> Self {
        Friction {
            coulomb: self.coulomb.map(|c| c / s),
            viscous: self.viscous.map(|c| c / s),
            stiction_limit: self.stiction_limit.map(|c| c / s),
            ..self
        }
    }

    /// No friction at all (for the energy-conservation checks).
    pub fn none() -> Self {
        Friction {
            coulomb: [0.0; N],
            viscous: [0.0; N],
            inv_stiction_velocity: 10.0,
            stiction_limit: [0.0; N],
        }
    }

    /// Classical friction d_i = c1 sign(q'_i) + c2 q'_i, with sign(0) = 0.
    #[inline]
    pub fn classical(&self, i: usize, v: f64) -> f64 {
        let sign = if v > 0.0 {
            1.0
        } else if v < 0.0 {
            -1.0
        } else {
            0.0
        };
        self.coulomb[i] * sign + self.viscous[i] * v
    }

    /// Revised friction d_r,i = d_i + (T_s,i − d_i) exp(−(q'_i/l)²), with
    /// T_s,i = clamp(tau_i, −K_i, K_i). Opposes motion; near rest it equals
    /// the saturated applied torque (sticking).
    #[inline]
    pub fn revised(&self, qd: &SVector<f64, N>, tau: &SVector<f64, N>) -> SVector<f64, N> {
        let mut out = SVector::zeros();
        for i in 0..N {
            let v = qd[i];
            let d = self.classical(i, v);
            let k = self.stiction_limit[i];
            let ts = tau[i].clamp(-k, k);
            let x = v * self.inv_stiction_velocity;
            let x2 = x * x;
            // Beyond x² = 50 the stiction term is below 2e-22 (ts − d): it
            // vanishes in the sum with d (|d| ≥ Coulomb level), so skip exp.
            out[i] = if x2 > STICTION_NEGLIGIBLE_X2 {
                d
            } else {
                d + (ts - d) * (-x2).exp()
            };
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn f() -> Friction {
        Friction::new(&ModelConfig::default())
    }

    #[test]
    fn at_rest_equals_saturated_torque() {
        let fr = f();
        let tau = Vector3::new(42.0, -99.0, 250.0);
        let d = fr.revised(&Vector3::zeros(), &tau);
        assert_eq!(d, Vector3::new(42.0, -99.0, 100.0));
    }

    #[test]
    fn far_from_rest_equals_classical() {
        let fr = f();
        let tau = Vector3::new(500.0, -500.0, 0.0);
        for v in [2.0, -3.0, 10.0] {
            let d = fr.revised(&Vector3::new(v, v, v), &tau);
            for i in 0..3 {
                let expect = 100.0 * v.signum() + 30.0 * v;
                assert!(
                    (d[i] - expect).abs() <= 1e-9 * expect.abs(),
                    "{v}: {} vs {expect}",
                    d[i]
                );
            }
        }
    }

    #[test]
    fn continuous_through_zero_velocity() {
        let fr = f();
        for tau in [-150.0, -30.0, 0.0, 55.0, 180.0] {
            let t = Vector3::new(tau, tau, tau);
            let at0 = fr.revised(&Vector3::zeros(), &t)[0];
            for eps in [1e-6, 1e-9, 1e-12] {
                let plus = fr.revised(&Vector3::new(eps, 0.0, 0.0), &t)[0];
                let minus = fr.revised(&Vector3::new(-eps, 0.0, 0.0), &t)[0];
                // The jump of the Coulomb term is weighted by 1 - exp(-(v/l)^2) ~ (v/l)^2.
                let bound = 200.0 * (eps / 0.1) * (eps / 0.1) + 60.0 * eps + 1e-12;
                assert!(
                    (plus - at0).abs() <= bound,
                    "tau {tau} eps {eps}: {plus} vs {at0}"
                );
                assert!(
                    (minus - at0).abs() <= bound,
                    "tau {tau} eps {eps}: {minus} vs {at0}"
                );
            }
        }
    }
}
