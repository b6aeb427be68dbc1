//! What a run applies and records so that its offline replay reproduces
//! it to the last bit: the torque of a missed tick, and the capacity of the
//! lists of faulted ticks. The plant process and the offline lockstep
//! (`controller::lockstep`) both use these, so a replayed miss gets the
//! same torque at the same tick.

use crate::config::{Fallback, PlantConfig};
use nalgebra::Vector3;

/// Capacity of the preallocated lists of faulted ticks (plant misses, controller skips).
pub const MAX_RECORDED_TICKS: usize = 65_536;

/// The torque of one fallback kind (see [`MissFallback`] for which kind a miss gets).
#[inline]
pub fn fallback_torque(
    kind: Fallback,
    last: &Vector3<f64>,
    qd: &Vector3<f64>,
    brake: &[f64; 3],
) -> Vector3<f64> {
    match kind {
        Fallback::HoldLast => *last,
        Fallback::Zero => Vector3::zeros(),
        Fallback::Brake => Vector3::new(-brake[0] * qd[0], -brake[1] * qd[1], -brake[2] * qd[2]),
    }
}

/// The torque of each missed tick: `plant.fallback` for the first
/// `plant.fallback-max-misses` misses in a row, then the brake until an
/// answer is accepted again. Shared by the plant and the offline replay, so
/// both apply the same torque at the same tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct MissFallback {
    in_a_row: u32,
}

impl MissFallback {
    /// An answer was accepted (or a trial starts from reset).
    #[inline]
    pub fn clear(&mut self) {
        self.in_a_row = 0;
    }

    /// The torque for one more missed tick.
    #[inline]
    pub fn torque(
        &mut self,
        cfg: &PlantConfig,
        last: &Vector3<f64>,
        qd: &Vector3<f64>,
    ) -> Vector3<f64> {
        self.in_a_row = self.in_a_row.saturating_add(1);
        let kind = if self.in_a_row > cfg.fallback_max_misses {
            Fallback::Brake
        } else {
            cfg.fallback
        };
        fallback_torque(kind, last, qd, &cfg.brake_gain)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fallback_holds_for_the_configured_misses_then_brakes_until_an_answer() {
        let mut cfg = crate::Config::load(None, &[]).unwrap().plant;
        cfg.fallback = Fallback::HoldLast;
        cfg.fallback_max_misses = 3;
        cfg.brake_gain = [10.0, 20.0, 30.0];
        let last = Vector3::new(100.0, -50.0, 25.0);
        let qd = Vector3::new(1.0, 2.0, -1.0);
        let brake = Vector3::new(-10.0, -40.0, 30.0);
        let mut f = MissFallback::default();
        for _ in 0..3 {
            assert_eq!(f.torque(&cfg, &last, &qd), last);
        }
        for _ in 0..5 {
            assert_eq!(f.torque(&cfg, &last, &qd), brake);
        }
        f.clear();
        assert_eq!(f.torque(&cfg, &last, &qd), last);
        cfg.fallback_max_misses = 0;
        let mut f = MissFallback::default();
        assert_eq!(f.torque(&cfg, &last, &qd), brake);
    }
}
