//! The bench harness: the offline experiment, reports and plots.
#![deny(missing_docs)]

pub mod ab;
pub mod breaktrace;
pub mod child;
pub mod ci;
pub mod cli;
pub mod compare;
pub mod cyclictest;
pub mod doctor;
pub mod floors;
pub mod fuzz_peer;
pub mod gate;
pub mod gate_output;
pub mod gate_stats;
pub mod icount;
pub mod input;
pub mod jitter;
pub mod load;
pub mod minimal;
pub mod observer;
pub mod offline;
pub mod plots;
pub mod progress;
pub mod provenance;
pub mod recording;
pub mod report;
pub mod run;
pub mod scale;
pub mod scale_output;
pub mod steps;
pub mod study;
pub mod trend;
pub mod unitrun;
pub mod watch;
pub mod watch_tui;
