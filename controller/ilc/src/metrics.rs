//! Per-trial tracking metrics (docs/model.md, "The discrete scheme"): max |e|, RMS e and max |e'| per joint.

use nalgebra::SVector;
use serde::{Deserialize, Serialize};

/// What the policy did with a trial's update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "verdict")]
pub enum TrialVerdict {
    /// The update was kept (paper: added; robust: added, then filtered).
    Learned,
    /// The trial had more misses than `controller.learn-max-misses`: its
    /// update was discarded and the next trial starts from this trial's memory.
    Discarded {
        /// The plant's misses in the trial.
        misses: u64,
    },
    /// The error grew past `supervisor-factor` × the best trial's for
    /// `supervisor-trials` trials: the best trial's memory was restored.
    RestoredBest {
        /// The trial whose memory now runs again.
        best_trial: u32,
    },
}

/// Metrics of one trial of `N` joints.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrialMetrics<const N: usize = 3> {
    /// Trial number k, from 1.
    pub trial: u32,
    /// max |e| per joint (rad).
    #[serde(with = "loop_core::serde_array")]
    pub max_abs_e: [f64; N],
    /// RMS e per joint (rad).
    #[serde(with = "loop_core::serde_array")]
    pub rms_e: [f64; N],
    /// max |e'| per joint (rad/s).
    #[serde(with = "loop_core::serde_array")]
    pub max_abs_ed: [f64; N],
    /// Number of states the metrics cover.
    pub samples: u32,
    /// What the learning policy did with this trial's update (robust mode;
    /// absent in paper mode, where every trial is learned from).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learning: Option<TrialVerdict>,
}

impl<const N: usize> TrialMetrics<N> {
    /// Every field as raw bits (trial, samples, then max |e|, RMS e and
    /// max |e'| of each joint): equal only when the metrics are identical to
    /// the last bit, which `==` on floats does not promise (NaN, -0.0).
    pub fn bits(&self) -> Vec<u64> {
        let mut v = vec![u64::from(self.trial), u64::from(self.samples)];
        for j in 0..N {
            v.push(self.max_abs_e[j].to_bits());
            v.push(self.rms_e[j].to_bits());
            v.push(self.max_abs_ed[j].to_bits());
        }
        v
    }
}

/// Accumulates the errors of one trial of `N` joints; fixed size, no allocation.
#[derive(Debug, Clone, Copy)]
pub struct MetricsAccumulator<const N: usize = 3> {
    max_e: [f64; N],
    sum_sq: [f64; N],
    max_ed: [f64; N],
    n: u32,
}

impl<const N: usize> Default for MetricsAccumulator<N> {
    fn default() -> Self {
        MetricsAccumulator {
            max_e: [0.0; N],
            sum_sq: [0.0; N],
            max_ed: [0.0; N],
            n: 0,
        }
    }
}

impl<const N: usize> MetricsAccumulator<N> {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds the errors of one state.
    #[inline]
    pub fn push(&mut self, e: &SVector<f64, N>, ed: &SVector<f64, N>) {
        for i in 0..N {
            self.max_e[i] = self.max_e[i].max(e[i].abs());
            self.sum_sq[i] += e[i] * e[i];
            self.max_ed[i] = self.max_ed[i].max(ed[i].abs());
        }
        self.n += 1;
    }

    /// The metrics so far, labelled as trial `trial`; resets the accumulator.
    pub fn finish(&mut self, trial: u32) -> TrialMetrics<N> {
        let n = self.n.max(1) as f64;
        let out = TrialMetrics {
            trial,
            max_abs_e: self.max_e,
            rms_e: self.sum_sq.map(|s| (s / n).sqrt()),
            max_abs_ed: self.max_ed,
            samples: self.n,
            learning: None,
        };
        *self = Self::default();
        out
    }
}

/// A trial's errors tick by tick, for a law's between-trials half: e and ė
/// of each tick the controller computed, zero at a tick it did not. Its
/// buffers are allocated once, for a whole trial; recording allocates
/// nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorTrace<const N: usize = 3> {
    e: Vec<[f64; N]>,
    ed: Vec<[f64; N]>,
}

impl<const N: usize> ErrorTrace<N> {
    /// A trace of `ticks` ticks, all zero.
    pub fn new(ticks: usize) -> Self {
        ErrorTrace {
            e: vec![[0.0; N]; ticks],
            ed: vec![[0.0; N]; ticks],
        }
    }

    /// Records tick `index`'s errors (an index past the trial is ignored).
    #[inline]
    pub fn record(&mut self, index: usize, e: &SVector<f64, N>, ed: &SVector<f64, N>) {
        if let (Some(a), Some(b)) = (self.e.get_mut(index), self.ed.get_mut(index)) {
            *a = (*e).into();
            *b = (*ed).into();
        }
    }

    /// Zeroes every tick, for the next trial.
    pub fn clear(&mut self) {
        self.e.fill([0.0; N]);
        self.ed.fill([0.0; N]);
    }

    /// The position errors, by tick.
    pub fn e(&self) -> &[[f64; N]] {
        &self.e
    }

    /// The velocity errors, by tick.
    pub fn ed(&self) -> &[[f64; N]] {
        &self.ed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn known_values() {
        let mut a = MetricsAccumulator::new();
        a.push(&Vector3::new(3.0, -1.0, 0.0), &Vector3::new(-2.0, 0.0, 1.0));
        a.push(&Vector3::new(-4.0, 1.0, 0.0), &Vector3::new(1.0, 0.5, -3.0));
        let m = a.finish(1);
        assert_eq!(m.max_abs_e, [4.0, 1.0, 0.0]);
        assert_eq!(m.rms_e, [(12.5f64).sqrt(), 1.0, 0.0]);
        assert_eq!(m.max_abs_ed, [2.0, 0.5, 3.0]);
        assert_eq!(m.samples, 2);
        assert_eq!(a.finish(2).samples, 0);
    }
}
