//! The DO-ILC controller process: the real-time shell around the law
//! (`ilc`), its checkpoint of learned data, and the hygiene fault
//! injector. The law, learning, metrics, conditions and the lockstep
//! experiment live in the transport-free `ilc` crate.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod args;
pub mod checkpoint;
mod faults;
pub mod hygiene_fault;
pub mod process;
pub mod report;
mod reporter;
mod resume;
mod wait;

/// A line on standard error, prefixed `controller: `, unless `quiet`.
fn log(quiet: bool, msg: impl AsRef<str>) {
    loop_transport::process::log_line("controller", quiet, msg);
}
