//! Shared by the plant, the controller and the bench: the configuration, the
//! desired trajectory and the wire types with their service names.
#![deny(missing_docs)]

pub mod alloc_count;
pub mod config;
pub mod schedule;
pub mod trajectory;
pub mod wire;

pub use config::{Config, ConfigError, JointVec, JOINTS};
pub use schedule::{TickPlace, TrialSchedule};
pub use trajectory::{DesiredSample, Trajectory};
