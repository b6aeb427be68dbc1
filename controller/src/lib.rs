//! The DO-ILC controller: law and learning memory, per-trial metrics, the
//! theorem's conditions, and the offline lockstep experiment.
#![deny(missing_docs)]
// Only the hygiene fault injector (`hygiene_fault`) needs unsafe (libc).
#![deny(unsafe_code)]

pub mod checkpoint;
pub mod conditions;
pub mod frequency;
pub mod hygiene_fault;
pub mod law;
pub mod learning;
pub mod lockstep;
pub mod metrics;
pub mod process;
mod reporter;
mod wait;

pub use law::{DoIlc, Gains, LawOutput, LearningMemory};
pub use learning::{LearningPolicy, QFilter, SupervisorState, TrialVerdict};
pub use lockstep::{
    run_lockstep, run_lockstep_from, run_lockstep_with_faults, FaultPattern, LockstepResult,
    Resume, TrialTrace,
};
pub use metrics::{MetricsAccumulator, TrialMetrics};
