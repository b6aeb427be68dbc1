//! The trial-to-trial gain per frequency: the check a control engineer uses
//! for monotone convergence of a learning law (docs/learning.md).
//!
//! The computed-torque law makes the error dynamics nearly linear:
//! ë = −Kv ė − Kp e − η S + w(e, ė), with w = M⁻¹(q) (G(q) + d(q̇)) what the
//! controller does not model. Linearised along the desired trajectory at a
//! frozen time t (gravity's Jacobian and viscous friction in ∂w; Coulomb
//! friction held at its sign on the path, stiction left out: both act only
//! at isolated instants), the map from the learned term S to z = ė + α e is
//! a linear system; sampled with the torque held over the period it becomes
//! P(ζ) = C (ζI − Φ)⁻¹ Γ, strictly causal. The same-sample update
//! S_k = Q[γ (S_{k−1} + z_k)] then changes an error component at frequency f
//! by the largest singular value of γ Q(f) (I + P(e^{j2πfT})): below 1 at
//! every frequency, the learning converges monotonically there; above 1, it
//! grows, however slowly. The figure reported per frequency is the worst over
//! the frozen times.

use crate::learning::QFilter;
use crate::numeric::NumericError;
use arm::model::{gravity, mass_matrix, Trig};
use loop_core::config::LearningMode;
use loop_core::{Config, Trajectory};
use nalgebra::{Complex, Matrix3, Matrix6, SMatrix, Vector3};
use serde::{Deserialize, Serialize};

type C64 = Complex<f64>;

/// The gain at one frequency, worst over the frozen times.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GainPoint {
    /// Frequency (Hz).
    pub hz: f64,
    /// The paper's law: σmax(I + P).
    pub paper: f64,
    /// The robust law with the configured filter: σmax(γ Q (I + P)).
    pub robust: f64,
}

/// The largest gain of one law over frequency.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GainPeak {
    /// Where (Hz).
    pub hz: f64,
    /// The gain there.
    pub gain: f64,
}

/// The whole frequency-domain condition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrequencyCondition {
    /// Frozen times along one trial at which the system was linearised.
    pub frozen_times: usize,
    /// The robust law's filter, as configured.
    pub q_filter: String,
    /// Gain per frequency, from 0.1 Hz to the Nyquist frequency.
    pub points: Vec<GainPoint>,
    /// The paper's law's largest gain.
    pub paper_peak: GainPeak,
    /// The robust law's largest gain.
    pub robust_peak: GainPeak,
    /// The gain at the Nyquist frequency, paper's law.
    pub paper_at_nyquist: f64,
}

impl FrequencyCondition {
    /// Whether the given law's gain stays below 1 at every frequency.
    pub fn monotone(&self, mode: LearningMode) -> bool {
        match mode {
            LearningMode::Paper => self.paper_peak.gain < 1.0,
            LearningMode::Robust => self.robust_peak.gain < 1.0,
        }
    }

    /// Human-readable lines for stdout.
    pub fn lines(&self) -> Vec<String> {
        let verdict = |b: bool| {
            if b {
                "below 1 everywhere: monotone convergence"
            } else {
                "ABOVE 1: those components grow from trial to trial"
            }
        };
        vec![
            format!(
                "trial-to-trial gain, paper: peak {:.6} at {:.1} Hz ({:.6} at Nyquist): {}",
                self.paper_peak.gain,
                self.paper_peak.hz,
                self.paper_at_nyquist,
                verdict(self.monotone(LearningMode::Paper))
            ),
            format!(
                "trial-to-trial gain, robust ({}): peak {:.6} at {:.1} Hz: {}",
                self.q_filter,
                self.robust_peak.gain,
                self.robust_peak.hz,
                verdict(self.monotone(LearningMode::Robust))
            ),
        ]
    }
}

/// w(e, ė) = M⁻¹(q)(G(q) + d(q̇)) at q = q_d − e, q̇ = q̇_d − ė.
fn unmodelled(
    cfg: &Config,
    qd: &Vector3<f64>,
    vd: &Vector3<f64>,
    e: &Vector3<f64>,
    ed: &Vector3<f64>,
) -> Vector3<f64> {
    let q = qd - e;
    let v = vd - ed;
    let t = Trig::new(&q);
    let m = &cfg.model;
    let mut rhs = Vector3::zeros();
    for i in 0..3 {
        // Coulomb friction keeps its sign on the path (its derivative is 0
        // away from the isolated instants where the path's velocity crosses 0).
        let coulomb = if vd[i] == 0.0 {
            0.0
        } else {
            m.coulomb[i] * vd[i].signum()
        };
        rhs[i] = coulomb + m.viscous[i] * v[i];
    }
    if m.gravity {
        rhs += gravity(&t);
    }
    mass_matrix(&t)
        .cholesky()
        .map(|c| c.solve(&rhs))
        .unwrap_or_else(Vector3::zeros)
}

/// (Φ, Γ): the sampled error dynamics at one frozen point of the path.
fn sampled_system(
    cfg: &Config,
    qd: &Vector3<f64>,
    vd: &Vector3<f64>,
) -> (Matrix6<f64>, SMatrix<f64, 6, 3>) {
    let c = &cfg.controller;
    let h = 1e-6;
    let mut a = SMatrix::<f64, 9, 9>::zeros();
    for i in 0..3 {
        a[(i, 3 + i)] = 1.0;
        a[(3 + i, i)] -= c.kp[i];
        a[(3 + i, 3 + i)] -= c.kv[i];
        a[(3 + i, 6 + i)] = -c.eta[i];
    }
    let zero = Vector3::zeros();
    for k in 0..3 {
        let mut dk = Vector3::zeros();
        dk[k] = h;
        let de = (unmodelled(cfg, qd, vd, &dk, &zero) - unmodelled(cfg, qd, vd, &-dk, &zero))
            / (2.0 * h);
        let dv = (unmodelled(cfg, qd, vd, &zero, &dk) - unmodelled(cfg, qd, vd, &zero, &-dk))
            / (2.0 * h);
        for i in 0..3 {
            a[(3 + i, k)] += de[i];
            a[(3 + i, 3 + k)] += dv[i];
        }
    }
    let ad = (a * cfg.period_s()).exp();
    (
        ad.fixed_view::<6, 6>(0, 0).into_owned(),
        ad.fixed_view::<6, 3>(0, 6).into_owned(),
    )
}

/// σmax(I + P(ζ)) for one sampled system.
fn loop_gain(
    phi: &Matrix6<f64>,
    gamma: &SMatrix<f64, 6, 3>,
    zeta: C64,
    alpha: f64,
) -> Result<f64, NumericError> {
    let mut lhs = Matrix6::<C64>::identity() * zeta;
    lhs -= phi.map(|x| C64::new(x, 0.0));
    let g = gamma.map(|x| C64::new(x, 0.0));
    let Some(x) = lhs.lu().solve(&g) else {
        return Ok(f64::INFINITY);
    };
    let mut p = Matrix3::<C64>::identity();
    for i in 0..3 {
        for j in 0..3 {
            p[(i, j)] += x[(i, j)] * alpha + x[(3 + i, j)];
        }
    }
    crate::numeric::largest_singular_value(p, "the trial-to-trial gain σmax(I + P(ζ))")
}

/// The trial-to-trial gain of both laws for a configuration.
pub fn frequency_condition(cfg: &Config) -> Result<FrequencyCondition, NumericError> {
    let ticks = cfg.ticks_per_trial();
    let fs = 1.0 / cfg.period_s();
    let nyquist = fs / 2.0;
    let c = &cfg.controller;
    let filter = QFilter::new(
        c.q_filter_order,
        c.q_filter_cutoff_hz.min(nyquist * 0.999),
        fs,
        8,
    );
    let traj = Trajectory::new(&cfg.trajectory);
    let frozen = 60.min(ticks).max(1);
    let systems: Vec<_> = (0..frozen)
        .map(|i| {
            let d = traj.at_tick(i * ticks / frozen, cfg.period_s());
            sampled_system(cfg, &d.q.into(), &d.qd.into())
        })
        .collect();
    let n = 160;
    let mut hz: Vec<f64> = (0..n)
        .map(|i| 0.1 * (nyquist / 0.1).powf(i as f64 / (n - 1) as f64))
        .collect();
    *hz.last_mut().expect("points") = nyquist;
    let points: Vec<GainPoint> = hz
        .iter()
        .map(|&f| {
            let zeta = C64::from_polar(1.0, 2.0 * std::f64::consts::PI * f / fs);
            let mut paper = 0.0f64;
            for (phi, g) in &systems {
                paper = paper.max(loop_gain(phi, g, zeta, c.alpha)?);
            }
            Ok(GainPoint {
                hz: f,
                paper,
                robust: paper * c.forgetting * filter.gain(f),
            })
        })
        .collect::<Result<_, NumericError>>()?;
    let peak = |g: fn(&GainPoint) -> f64| {
        points
            .iter()
            .map(|p| GainPeak {
                hz: p.hz,
                gain: g(p),
            })
            .max_by(|a, b| a.gain.total_cmp(&b.gain))
            .expect("points")
    };
    Ok(FrequencyCondition {
        frozen_times: frozen,
        q_filter: format!(
            "order {} at {} Hz, forgetting {}",
            c.q_filter_order, c.q_filter_cutoff_hz, c.forgetting
        ),
        paper_peak: peak(|p| p.paper),
        robust_peak: peak(|p| p.robust),
        paper_at_nyquist: points.last().expect("points").paper,
        points,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_law_is_not_contractive_near_nyquist_and_the_filter_fixes_it() {
        let cfg = Config::load(None, &["controller.learning=robust".into()]).unwrap();
        let f = frequency_condition(&cfg).unwrap();
        // The spec's figure: about 1.002 at the Nyquist frequency.
        assert!(
            (f.paper_at_nyquist - 1.002).abs() < 0.001,
            "paper gain at Nyquist {}",
            f.paper_at_nyquist
        );
        assert!(!f.monotone(LearningMode::Paper));
        // At low frequency the paper's law contracts.
        assert!(f.points[0].paper < 1.0, "{:?}", f.points[0]);
        assert!(f.monotone(LearningMode::Robust), "{:?}", f.robust_peak);
        // A filter that passes everything up to Nyquist does not help.
        let open = Config::load(
            None,
            &[
                "controller.learning=robust".into(),
                "controller.q-filter-cutoff-hz=499".into(),
            ],
        )
        .unwrap();
        assert!(!frequency_condition(&open)
            .unwrap()
            .monotone(LearningMode::Robust));
    }

    #[test]
    fn a_gain_past_its_range_is_an_error_within_seconds_not_a_hang() {
        // Validation refuses kp = 1e308 (Config::validate); the routine
        // behind it must end on its own too. Before its iteration cap,
        // nalgebra's SVD of the non-finite loop matrix never returned.
        let mut cfg = Config::default();
        cfg.controller.kp[0] = 1e308;
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || tx.send(frequency_condition(&cfg).map(|_| ())));
        let got = rx
            .recv_timeout(std::time::Duration::from_secs(60))
            .expect("frequency_condition ran 60 s on kp = 1e308: it hangs");
        let e = got.unwrap_err();
        assert!(e.to_string().contains("σmax"), "{e}");
    }
}
