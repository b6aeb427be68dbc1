//! bench's integration tests, one binary: real processes over real shared
//! memory, real signals and real files. Tests that start a real-time loop
//! hold [`support::exclusive`]; the rest hold [`support::shared`].
//!
//! Select a group by its module: `cargo test -p bench --test integration e2e::`.
#![forbid(unsafe_code)]

mod support;

mod ci_gate;
mod config_errors;
mod cross_host;
mod deploy;
mod docs_symbols;
mod e2e;
mod faults;
mod fuzzed_inputs;
mod hardware;
mod model;
mod outputs;
mod robots;
mod service;
