//! Shared by the plant, the controller and the bench: the configuration, the
//! trajectory and trial schedule, the wire types and service names, the
//! iceoryx2 plumbing, real-time setup, statistics and the counting allocator.
#![deny(missing_docs)]

pub mod alloc_count;
pub mod cli;
pub mod clock;
pub mod config;
pub mod cycle;
pub mod deadline;
pub mod exit;
pub mod fsutil;
pub mod ftrace;
pub mod health;
pub mod hygiene;
pub mod intervals;
pub mod ipc;
pub mod protocol;
pub mod replay;
pub mod rt;
pub mod rt_pool;
pub mod schedule;
pub mod sdnotify;
pub mod signals;
pub mod spsc;
pub mod stats;
pub mod trajectory;
pub mod wire;

pub use config::{Config, ConfigError, JointVec, JOINTS};
pub use schedule::{TickId, TickPlace, TrialSchedule};
pub use trajectory::{DesiredSample, Trajectory};
