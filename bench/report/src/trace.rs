//! What `--break-us` left in a run's report.

use loop_platform::ftrace::TraceSummary;
use serde::{Deserialize, Serialize};

/// What `--break-us` left in the report.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TraceOutcome {
    /// The limit (us).
    pub limit_us: u64,
    /// The saved trace (`trace.txt`), when a tick passed the limit.
    pub file: Option<String>,
    /// What the trace says about that tick.
    pub summary: Option<TraceSummary>,
    /// Why there is no trace, when there is none.
    pub note: Option<String>,
}
