//! The theorem's sufficient conditions (docs/model.md, "The paper's stability conditions"), computed from the model
//! and the configuration, and reported in two readings: with the paper's
//! printed constants, and with bounds computed honestly from this model.
//! The scheme is never made to depend on them.

use crate::frequency::{frequency_condition, FrequencyCondition};
use crate::numeric::{symmetric_eigenvalues, NumericError};
use arm::model::{gravity, gravity_jacobian, mass_matrix, mass_matrix_partials, Trig};
use arm::Friction;
use loop_core::{Config, Trajectory};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Bounds of the model over q2, q3 in [-π, π] (q1 does not enter).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelBounds {
    /// min over q of λmin(M(q)).
    pub lambda_min_m: f64,
    /// max over q of λmax(M(q)).
    pub lambda_max_m: f64,
    /// g_m: max over q of ‖∂G/∂q‖₂.
    pub g_m: f64,
    /// l_m: Lipschitz constant of M, max over q and unit v of ‖Σ v_k ∂M/∂q_k‖₂.
    pub l_m: f64,
    /// l_g: max over q of ‖G(q)‖.
    pub l_g: f64,
    /// l_d: max over the desired trajectory of ‖d(q'_d(t))‖ (classical friction).
    pub l_d: f64,
}

/// Condition 1, α² ≥ 2γ with γ = g_m/β1 + l_m (l_g + l_d)/β1², in one reading.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Condition1 {
    /// Where the constants come from.
    pub reading: String,
    /// β1 used (a lower bound of λmin(M)).
    pub beta1: f64,
    /// g_m used.
    pub g_m: f64,
    /// l_m used.
    pub l_m: f64,
    /// l_g used.
    pub l_g: f64,
    /// l_d used.
    pub l_d: f64,
    /// γ.
    pub gamma: f64,
    /// α².
    pub alpha_squared: f64,
    /// Whether α² ≥ 2γ.
    pub holds: bool,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConditionsReport {
    /// Bounds computed from the model.
    pub bounds: ModelBounds,
    /// Condition 1 with the paper's printed constants (l_m computed: the paper gives none).
    pub condition1_paper: Condition1,
    /// Condition 1 with the computed bounds.
    pub condition1_model: Condition1,
    /// λmin(Kv − αI).
    pub condition2_lhs: f64,
    /// ½ λmax(η).
    pub condition2_rhs: f64,
    /// Whether λmin(Kv − αI) ≥ ½ λmax(η).
    pub condition2_holds: bool,
    /// Whether Kp = α Kv (the paper's choice).
    pub kp_equals_alpha_kv: bool,
    /// The trial-to-trial gain per frequency, both learning laws.
    pub frequency: FrequencyCondition,
}

impl ConditionsReport {
    /// Human-readable lines for stdout.
    pub fn lines(&self) -> Vec<String> {
        let verdict = |b: bool| if b { "holds" } else { "FAILS" };
        let c1 = |c: &Condition1| {
            format!(
                "condition 1 ({}): alpha^2 = {:.1} vs 2*gamma = {:.1} (beta1 {:.3}, g_m {:.2}, l_m {:.3}, l_g {:.2}, l_d {:.1}): {}",
                c.reading,
                c.alpha_squared,
                2.0 * c.gamma,
                c.beta1,
                c.g_m,
                c.l_m,
                c.l_g,
                c.l_d,
                verdict(c.holds)
            )
        };
        let mut lines = vec![
            format!(
                "model: lambda(M) in [{:.4}, {:.4}]",
                self.bounds.lambda_min_m, self.bounds.lambda_max_m
            ),
            c1(&self.condition1_paper),
            c1(&self.condition1_model),
            format!(
                "condition 2: lambda_min(Kv - alpha I) = {} vs lambda_max(eta)/2 = {}: {}",
                self.condition2_lhs,
                self.condition2_rhs,
                verdict(self.condition2_holds)
            ),
            "(the conditions are sufficient, not necessary: the scheme may converge where they fail)".into(),
        ];
        lines.extend(self.frequency.lines());
        lines
    }

    /// True when every condition holds in the model reading.
    pub fn all_hold(&self) -> bool {
        self.condition1_model.holds && self.condition2_holds
    }
}

/// Computes the model bounds on a grid of `n × n` points over q2, q3.
pub fn model_bounds(cfg: &Config, n: usize) -> Result<ModelBounds, NumericError> {
    let pi = std::f64::consts::PI;
    let mut b = ModelBounds {
        lambda_min_m: f64::INFINITY,
        lambda_max_m: 0.0,
        g_m: 0.0,
        l_m: 0.0,
        l_g: 0.0,
        l_d: 0.0,
    };
    let dirs = 48;
    for a in 0..n {
        for c in 0..n {
            let q = Vector3::new(
                0.0,
                -pi + 2.0 * pi * a as f64 / (n - 1) as f64,
                -pi + 2.0 * pi * c as f64 / (n - 1) as f64,
            );
            let t = Trig::new(&q);
            let ev = symmetric_eigenvalues(mass_matrix(&t), "M(q)")?;
            b.lambda_min_m = b.lambda_min_m.min(ev.min());
            b.lambda_max_m = b.lambda_max_m.max(ev.max());
            let j = gravity_jacobian(&t);
            b.g_m = b.g_m.max(
                symmetric_eigenvalues(j.transpose() * j, "∂G/∂qᵀ ∂G/∂q")?
                    .max()
                    .sqrt(),
            );
            b.l_g = b.l_g.max(gravity(&t).norm());
            let d = mass_matrix_partials(&t);
            for k in 0..dirs {
                let th = pi * k as f64 / dirs as f64;
                let dm = d[1] * th.cos() + d[2] * th.sin();
                let ev = symmetric_eigenvalues(dm, "∂M/∂q")?;
                b.l_m = b.l_m.max(ev.max().abs().max(ev.min().abs()));
            }
        }
    }
    let fr = Friction::new(&cfg.model);
    let traj = Trajectory::<3>::new(&cfg.trajectory);
    for n in 0..cfg.ticks_per_trial() {
        let d = traj.at_tick(n, cfg.period_s());
        let v = Vector3::new(
            fr.classical(0, d.qd[0]),
            fr.classical(1, d.qd[1]),
            fr.classical(2, d.qd[2]),
        );
        b.l_d = b.l_d.max(v.norm());
    }
    Ok(b)
}

fn condition1(
    reading: &str,
    alpha: f64,
    beta1: f64,
    g_m: f64,
    l_m: f64,
    l_g: f64,
    l_d: f64,
) -> Condition1 {
    let gamma = g_m / beta1 + l_m * (l_g + l_d) / (beta1 * beta1);
    Condition1 {
        reading: reading.into(),
        beta1,
        g_m,
        l_m,
        l_g,
        l_d,
        gamma,
        alpha_squared: alpha * alpha,
        holds: alpha * alpha >= 2.0 * gamma,
    }
}

/// The report for a configuration.
pub fn conditions_report(cfg: &Config) -> Result<ConditionsReport, NumericError> {
    let bounds = model_bounds(cfg, 73)?;
    let c = &cfg.controller;
    let alpha = c.alpha;
    let lhs = c.kv.iter().map(|k| k - alpha).fold(f64::INFINITY, f64::min);
    let rhs = 0.5 * c.eta.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    Ok(ConditionsReport {
        bounds,
        condition1_paper: condition1(
            "paper's constants",
            alpha,
            1.5,
            89.5,
            bounds.l_m,
            45.6,
            400.0,
        ),
        condition1_model: condition1(
            "computed from the model",
            alpha,
            bounds.lambda_min_m,
            bounds.g_m,
            bounds.l_m,
            bounds.l_g,
            bounds.l_d,
        ),
        condition2_lhs: lhs,
        condition2_rhs: rhs,
        condition2_holds: lhs >= rhs,
        kp_equals_alpha_kv: c
            .kp
            .iter()
            .zip(c.kv.iter())
            .all(|(p, v)| (p - alpha * v).abs() <= 1e-12 * p.abs()),
        frequency: frequency_condition(cfg)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_condition2_holds_with_equality_and_model_condition1_fails() {
        let r = conditions_report(&Config::default()).unwrap();
        assert_eq!(r.condition2_lhs, 2.0);
        assert_eq!(r.condition2_rhs, 2.0);
        assert!(r.condition2_holds);
        assert!(r.kp_equals_alpha_kv);
        assert!(
            (r.bounds.lambda_min_m - 1.08).abs() < 0.02,
            "{:?}",
            r.bounds
        );
        assert!(!r.condition1_model.holds, "{:?}", r.condition1_model);
        assert!(!r.all_hold());
    }

    #[test]
    fn condition2_fails_when_kv_is_too_small() {
        let mut cfg = Config::default();
        cfg.controller.kv = [26.0; 3].into();
        assert!(!conditions_report(&cfg).unwrap().condition2_holds);
    }
}
