//! The plant process: it owns the 1 ms clock, integrates the arm (crate
//! `arm`) one control period at a time, publishes the state and applies the
//! controller's torque, over iceoryx2.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod args;
pub mod faults;
mod housekeeping;
mod overrun;
mod peer;
pub mod process;
pub mod report;
pub mod status;
pub mod telemetry;
pub mod wait;
