//! The operating system under the loop, in one place: real-time set-up
//! (policy, affinity, memory locking), clocks and the deadline timer,
//! signals, the machine's cores, files written atomically, systemd's
//! notifications, per-thread counters and ftrace, the health thread, and
//! the real-time pool, counting allocator and wait-free ring. Shared by the
//! plant, the controller, the bridge and the bench; the transport
//! (`loop-transport`) and the statistics (`loop-stats`) sit on it.
#![deny(missing_docs)]
// The one crate with `unsafe`: raw calls live in `sys`; the allocator, the
// real-time pool and the ring are unsafe by what they are.
#![deny(unsafe_code)]

#[allow(unsafe_code)]
pub mod alloc_count;
pub mod cli;
pub mod clock;
pub mod cpus;
pub mod deadline;
pub mod fsutil;
pub mod ftrace;
pub mod health;
pub mod rt;
#[allow(unsafe_code)]
pub mod rt_pool;
pub mod sdnotify;
pub mod signals;
#[allow(unsafe_code)]
pub mod spsc;
#[allow(unsafe_code)]
pub mod sys;
pub mod thread_counters;
