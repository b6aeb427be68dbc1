//! The latency lab: the loop beside its floors (`jitter`), the sweep of
//! rates and loops (`scale`), the floors and ping-pongs, cyclictest, the
//! per-step micro-benchmarks and instruction counts,
//! the Q-filter study, and the loop
//! across two namespace hosts, directly or through a router (`cross-host`).

pub mod cross_host;
pub mod cross_loops;
pub mod cross_router;
pub mod cyclictest;
pub mod floors;
pub mod icount;
pub mod jitter;
pub mod learn_compare;
pub mod minimal;
pub mod netns;
pub mod scale;
pub mod scale_output;
pub mod scale_robots;
pub mod steps;
pub mod study;
