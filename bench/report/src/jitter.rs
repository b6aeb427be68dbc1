//! The report of one latency cell (`bench jitter`, and each `bench ci`
//! attempt): the loop beside its floors, and the ratios between them.

use crate::load::LoadReport;
use crate::run::{self, RunReport};
use loop_core::config::WaitStrategy;
use loop_stats::{StoredHistogram, WindowTails};
use serde::{Deserialize, Serialize};

/// Where plant and controller run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Placement {
    /// Both on the plant's core.
    SameCore,
    /// The controller on another core.
    Split,
}

impl Placement {
    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Placement::SameCore => "same-core",
            Placement::Split => "split",
        }
    }
}

/// Ratios of loop figures to the floors of the same session. A ratio that
/// cannot be formed is NaN, written as `null` and read back as NaN.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Ratios {
    /// plant wake latency p50 / floor p50.
    #[serde(deserialize_with = "crate::nan_when_null")]
    pub plant_wake_p50_over_floor: f64,
    /// plant wake latency p99 / floor p99 (whole run; moved by any VM stall).
    #[serde(deserialize_with = "crate::nan_when_null")]
    pub plant_wake_p99_over_floor: f64,
    /// Median window's wake-latency tail, plant / floor (1 % tail of each
    /// window of 1000 samples; a minority of bad seconds cannot move it).
    #[serde(default, deserialize_with = "crate::nan_when_null")]
    pub plant_wake_window_p99_over_floor: f64,
    /// state-to-torque p50 / ping-pong p50.
    #[serde(deserialize_with = "crate::nan_when_null")]
    pub state_to_torque_p50_over_pingpong: f64,
    /// state-to-torque p99 / ping-pong p99.
    #[serde(deserialize_with = "crate::nan_when_null")]
    pub state_to_torque_p99_over_pingpong: f64,
    /// state-to-torque p99.9 / ping-pong p99.9.
    #[serde(default, deserialize_with = "crate::nan_when_null")]
    pub state_to_torque_p999_over_pingpong: f64,
    /// state-to-torque p50 / minimal ping-pong p50 (`bench pingpong --minimal`).
    #[serde(default, deserialize_with = "crate::nan_when_null")]
    pub state_to_torque_p50_over_minimal: f64,
    /// state-to-torque p99 / minimal ping-pong p99.
    #[serde(default, deserialize_with = "crate::nan_when_null")]
    pub state_to_torque_p99_over_minimal: f64,
    /// state-to-torque p99.9 / minimal ping-pong p99.9.
    #[serde(default, deserialize_with = "crate::nan_when_null")]
    pub state_to_torque_p999_over_minimal: f64,
}

/// Counts over thresholds, per histogram.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OverThresholds {
    /// Histogram.
    pub name: String,
    /// Samples over 100 us.
    pub over_100us: u64,
    /// Samples over 500 us.
    pub over_500us: u64,
    /// Samples over the deadline.
    pub over_deadline: u64,
}

/// `report.json` of `bench jitter`, of a robot of `N` joints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JitterReport<const N: usize = 3> {
    /// What produced it.
    pub command: String,
    /// Strategy.
    pub strategy: WaitStrategy,
    /// Placement.
    pub placement: Placement,
    /// Load that ran.
    pub load: LoadReport,
    /// Floor before the loop.
    pub floor_before: StoredHistogram,
    /// Floor after the loop.
    pub floor_after: StoredHistogram,
    /// Both floors merged: the reference of every ratio.
    pub floor: StoredHistogram,
    /// Both floors' wake-latency tails per window (before, then after).
    #[serde(default)]
    pub floor_tails: WindowTails,
    /// iceoryx2 ping-pong round trip through the project's services, ports and wait.
    pub pingpong: StoredHistogram,
    /// The minimal raw iceoryx2 ping-pong's round trip (`bench pingpong
    /// --minimal`): the honest transport floor. Absent from reports made
    /// before it existed.
    #[serde(default)]
    pub minimal_pingpong: Option<StoredHistogram>,
    /// The real cyclictest, when asked for and installed.
    pub cyclictest: Option<StoredHistogram>,
    /// Why cyclictest did not run, when asked for.
    pub cyclictest_note: Option<String>,
    /// The loop run (config, both processes' reports, replay check).
    pub run: RunReport<N>,
    /// Ratios to the floors.
    pub ratios: Ratios,
    /// Counts over thresholds.
    pub thresholds: Vec<OverThresholds>,
    /// Files of the loop run that could not be written (disk full), and why.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub problems: Vec<String>,
}

impl<const N: usize> JitterReport<N> {
    /// Every histogram of the report (floors first).
    pub fn histograms(&self) -> Vec<StoredHistogram> {
        let mut v = vec![self.floor.clone(), self.pingpong.clone()];
        v.extend(self.minimal_pingpong.clone());
        v.extend(self.cyclictest.clone());
        v.extend(run::histograms(&self.run));
        v
    }

    /// Misses whose cause was the controller's compute time.
    pub fn compute_misses(&self) -> u64 {
        self.run
            .plant
            .as_ref()
            .map(|p| p.misses_by_cause.controller_computed_late)
            .unwrap_or(0)
    }

    /// Total misses.
    pub fn misses(&self) -> u64 {
        self.run.plant.as_ref().map(|p| p.missed).unwrap_or(0)
    }
}

/// Median window tail of the plant's wake latency over the floor's (NaN
/// when either has no complete window).
pub fn window_ratio<const N: usize>(run: &RunReport<N>, floor: &WindowTails) -> f64 {
    let plant = run
        .plant
        .as_ref()
        .and_then(|p| p.wake_latency_tails.median_ns());
    match (plant, floor.median_ns()) {
        (Some(p), Some(f)) if f > 0.0 => p / f,
        _ => f64::NAN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ratio_that_cannot_be_formed_reads_back_as_nan() {
        let r = Ratios {
            plant_wake_window_p99_over_floor: f64::NAN,
            state_to_torque_p50_over_pingpong: 1.5,
            ..Ratios::default()
        };
        let text = serde_json::to_string(&r).unwrap();
        assert!(
            text.contains("\"plant_wake_window_p99_over_floor\":null"),
            "{text}"
        );
        let back: Ratios = serde_json::from_str(&text).unwrap();
        assert!(back.plant_wake_window_p99_over_floor.is_nan());
        assert_eq!(back.state_to_torque_p50_over_pingpong, 1.5);
        // A report from before a ratio existed still reads, as 0.
        let old: Ratios = serde_json::from_str(
            r#"{"plant_wake_p50_over_floor":1,"plant_wake_p99_over_floor":1,
                "state_to_torque_p50_over_pingpong":1,"state_to_torque_p99_over_pingpong":1}"#,
        )
        .unwrap();
        assert_eq!(old.state_to_torque_p999_over_minimal, 0.0);
    }
}
