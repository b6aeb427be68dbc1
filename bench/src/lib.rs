//! The bench harness: the offline experiment, reports and plots.
#![deny(missing_docs)]

pub mod cli;
pub mod floor;
pub mod observer;
pub mod offline;
pub mod plots;
pub mod report;
pub mod run;
pub mod steps;
