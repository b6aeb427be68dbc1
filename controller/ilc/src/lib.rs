//! The DO-ILC controller's mathematics, with no transport: the law and its
//! learning memory, the learning policy between trials, per-trial metrics,
//! the theorem's conditions, and the offline lockstep experiment that runs
//! the plant's and the controller's cycle machines over an in-memory
//! transport.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

// Lets a law's file name this crate `ilc` from inside it as from outside
// (docs/new-law.md).
extern crate self as ilc;

pub mod conditions;
pub mod frequency;
pub mod law;
pub mod laws;
pub mod learning;
pub mod lockstep;
pub mod metrics;
pub mod noilc;
pub mod numeric;

pub use law::{DoIlc, Gains, LawOutput, LawTask, LearningMemory};
pub use learning::{LearningPolicy, QFilter, SupervisorState};
pub use lockstep::{
    run_lockstep, run_lockstep_from, run_lockstep_of, run_lockstep_with_faults,
    run_lockstep_with_law, FaultPattern, LockstepError, LockstepResult, Resume, TrialTrace,
};
pub use metrics::{MetricsAccumulator, TrialMetrics, TrialVerdict};
