//! The DO-ILC controller process: the real-time shell around the law
//! (`ilc`), its checkpoint of learned data, and the hygiene fault
//! injector. The law, learning, metrics, conditions and the lockstep
//! experiment live in the transport-free `ilc` crate, re-exported here.
#![deny(missing_docs)]
// Only the hygiene fault injector (`hygiene_fault`) needs unsafe (libc).
#![deny(unsafe_code)]

pub mod checkpoint;
pub mod hygiene_fault;
pub mod process;
mod reporter;
mod wait;

pub use ilc::{conditions, frequency, law, learning, lockstep, metrics};
pub use ilc::{
    run_lockstep, run_lockstep_from, run_lockstep_with_faults, DoIlc, FaultPattern, Gains,
    LawOutput, LearningMemory, LearningPolicy, LockstepResult, MetricsAccumulator, QFilter, Resume,
    SupervisorState, TrialMetrics, TrialTrace, TrialVerdict,
};
