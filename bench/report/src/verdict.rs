//! One verdict of `bench doctor`: what a check found on this machine.

use serde::{Deserialize, Serialize};

/// A verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Fine for real time.
    Pass,
    /// Works, with worse latency than it could.
    Warn,
    /// The configured loop cannot get what it asks for.
    Fail,
    /// The check has nothing to read on this architecture (an x86-only
    /// file on an ARM board, say).
    #[serde(rename = "n/a")]
    NotApplicable,
}

/// One check's outcome.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Verdict {
    /// Short name.
    pub check: String,
    /// Pass, warn or fail.
    pub status: Status,
    /// What was found.
    pub found: String,
    /// One-line fix (empty on pass).
    pub fix: String,
}
