//! The desired trajectory q_d(t) of docs/model.md ("Gains and task") and its derivatives.

use crate::config::TrajectoryConfig;

/// Desired position, velocity and acceleration of `N` joints at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesiredSample<const N: usize = 3> {
    /// q_d (rad)
    pub q: [f64; N],
    /// q'_d (rad/s)
    pub qd: [f64; N],
    /// q''_d (rad/s²)
    pub qdd: [f64; N],
}

/// q_d,i(t) = a_i sin(ω t) + o_i with ω = 2π f, for `N` joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trajectory<const N: usize = 3> {
    amplitude: [f64; N],
    offset: [f64; N],
    omega: f64,
}

impl<const N: usize> Trajectory<N> {
    /// Builds the trajectory from its (validated) configuration.
    pub fn new(cfg: &TrajectoryConfig) -> Self {
        let (amplitude, offset) = (cfg.amplitude.array(), cfg.offset.array());
        Trajectory::sinusoid(amplitude, offset, cfg.frequency_hz)
    }

    /// a_i sin(2π f t) + o_i on every joint i.
    pub fn sinusoid(amplitude: [f64; N], offset: [f64; N], frequency_hz: f64) -> Self {
        Trajectory {
            amplitude,
            offset,
            omega: 2.0 * std::f64::consts::PI * frequency_hz,
        }
    }

    /// The desired sample at time `t` seconds from the trial start.
    #[inline]
    pub fn at(&self, t: f64) -> DesiredSample<N> {
        let (s, c) = (self.omega * t).sin_cos();
        let w = self.omega;
        let mut out = DesiredSample {
            q: [0.0; N],
            qd: [0.0; N],
            qdd: [0.0; N],
        };
        for i in 0..N {
            let a = self.amplitude[i];
            out.q[i] = a * s + self.offset[i];
            out.qd[i] = a * w * c;
            out.qdd[i] = -a * w * w * s;
        }
        out
    }

    /// The desired sample at tick `n` of a trial with period `period_s`.
    #[inline]
    pub fn at_tick(&self, n: usize, period_s: f64) -> DesiredSample<N> {
        self.at(n as f64 * period_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn start_matches_the_resetting_condition() {
        let t = Trajectory::<3>::new(&TrajectoryConfig::default());
        let d = t.at(0.0);
        assert_eq!(d.q, [PI, 1.0, PI]);
        let expect = [4.0 * PI, 0.4 * PI, PI * PI / 2.0];
        for i in 0..3 {
            assert!(
                (d.qd[i] - expect[i]).abs() < 1e-12,
                "{i}: {} vs {}",
                d.qd[i],
                expect[i]
            );
        }
        assert_eq!(d.qdd, [0.0, 0.0, 0.0].map(|x: f64| -x));
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let t = Trajectory::<3>::new(&TrajectoryConfig::default());
        let h = 1e-6;
        for &x in &[0.1, 0.77, 2.3] {
            let (a, b, m) = (t.at(x - h), t.at(x + h), t.at(x));
            for i in 0..3 {
                assert!(((b.q[i] - a.q[i]) / (2.0 * h) - m.qd[i]).abs() < 1e-6);
                assert!(((b.qd[i] - a.qd[i]) / (2.0 * h) - m.qdd[i]).abs() < 1e-5);
            }
        }
    }
}
