//! `bench steps`'s figures: the time of one controller step and one plant step.

/// Percentiles of one timed step, in nanoseconds.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct StepFigures {
    /// Median.
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// Maximum.
    pub max_ns: u64,
}
