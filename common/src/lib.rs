//! Shared by the plant, the controller and the bench: the iceoryx2
//! plumbing and service names, real-time setup, clocks and signals,
//! statistics and the counting allocator. The transport-free core
//! (configuration, wire layout, protocol, cycle machines, schedule,
//! trajectory) is the `loop-core` crate.
#![deny(missing_docs)]
// The one crate with `unsafe`: raw calls live in `sys`; the allocator, the
// real-time pool and the ring are unsafe by what they are.
#![deny(unsafe_code)]

#[allow(unsafe_code)]
pub mod alloc_count;
pub mod bridge_report;
pub mod cli;
pub mod clock;
pub mod deadline;
pub mod fsutil;
pub mod ftrace;
pub mod health;
pub mod intervals;
pub mod ipc;
pub mod process;
pub mod rt;
#[allow(unsafe_code)]
pub mod rt_pool;
pub mod sdnotify;
pub mod signals;
#[allow(unsafe_code)]
pub mod spsc;
pub mod stats;
#[allow(unsafe_code)]
pub mod sys;
pub mod thread_counters;
