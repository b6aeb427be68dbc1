//! What a run applies and records so that its offline replay reproduces
//! it to the last bit: the torque of a missed tick, and the capacity of the
//! lists of faulted ticks. The plant process and the offline lockstep
//! (`controller::lockstep`) both use these, so a replayed miss gets the
//! same torque at the same tick.

use crate::config::{Fallback, PlantConfig};
use nalgebra::SVector;

/// Capacity of the preallocated lists of faulted ticks (plant misses, controller skips).
pub const MAX_RECORDED_TICKS: usize = 65_536;

/// What a miss of an arm of `N` joints gets: `plant.fallback` for the first
/// `plant.fallback-max-misses` in a row, then the brake of gains
/// `plant.brake-gain`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FallbackRules<const N: usize = 3> {
    /// The torque of the first misses in a row.
    pub fallback: Fallback,
    /// Misses in a row that get `fallback`; the next ones brake.
    pub max_misses: u32,
    /// The brake's gain per joint (N m s/rad): τ = −gain · q̇.
    pub brake_gain: [f64; N],
}

impl<const N: usize> FallbackRules<N> {
    /// The rules of a validated `plant` section.
    pub fn of(cfg: &PlantConfig) -> Self {
        FallbackRules {
            fallback: cfg.fallback,
            max_misses: cfg.fallback_max_misses,
            brake_gain: cfg.brake_gain.array(),
        }
    }
}

/// The torque of one fallback kind (see [`MissFallback`] for which kind a miss gets).
#[inline]
pub fn fallback_torque<const N: usize>(
    kind: Fallback,
    last: &SVector<f64, N>,
    qd: &SVector<f64, N>,
    brake: &[f64; N],
) -> SVector<f64, N> {
    match kind {
        Fallback::HoldLast => *last,
        Fallback::Zero => SVector::zeros(),
        Fallback::Brake => SVector::from_fn(|i, _| -brake[i] * qd[i]),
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
    pub fn torque<const N: usize>(
        &mut self,
        rules: &FallbackRules<N>,
        last: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> SVector<f64, N> {
        self.in_a_row = self.in_a_row.saturating_add(1);
        let kind = if self.in_a_row > rules.max_misses {
            Fallback::Brake
        } else {
            rules.fallback
        };
        fallback_torque(kind, last, qd, &rules.brake_gain)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn fallback_holds_for_the_configured_misses_then_brakes_until_an_answer() {
        let mut cfg = FallbackRules::of(&crate::Config::load(None, &[]).unwrap().plant);
        cfg.fallback = Fallback::HoldLast;
        cfg.max_misses = 3;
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
        cfg.max_misses = 0;
        let mut f = MissFallback::default();
        assert_eq!(f.torque(&cfg, &last, &qd), brake);
    }

    #[test]
    fn a_seven_joint_brake_opposes_each_joint_by_its_gain() {
        let rules = FallbackRules::<7> {
            fallback: Fallback::Zero,
            max_misses: 1,
            brake_gain: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0],
        };
        let qd = SVector::<f64, 7>::from_fn(|i, _| if i % 2 == 0 { 1.0 } else { -0.5 });
        let last = SVector::<f64, 7>::repeat(9.0);
        let mut f = MissFallback::default();
        assert_eq!(f.torque(&rules, &last, &qd), SVector::<f64, 7>::zeros());
        let brake = f.torque(&rules, &last, &qd);
        for i in 0..7 {
            assert_eq!(brake[i], -rules.brake_gain[i] * qd[i], "joint {i}");
        }
    }
}
