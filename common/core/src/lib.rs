//! The loop's core, with no transport and no operating system: the
//! configuration, the wire layout, the cycle protocol with its two pure
//! state machines ([`cycle::PlantCycle`], [`cycle::ControllerCycle`]), the
//! trial schedule and the desired trajectory.
//!
//! Everything here is deterministic and allocation-free after
//! construction, so the real-time processes and the offline lockstep
//! experiment run the same rules. Another transport needs only this crate
//! and `arm`; iceoryx2's zero-copy marker is the `zero-copy` feature.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod bridge_config;
pub mod config;
pub mod cycle;
pub mod digest;
pub mod miss_fallback;
pub mod protocol;
pub mod robot;
pub mod schedule;
pub mod serde_array;
pub mod trajectory;
pub mod wire;
pub mod wire_bytes;

pub use config::{Config, ConfigError};
pub use schedule::{TickId, TickPlace, TrialSchedule};
pub use trajectory::{DesiredSample, Trajectory};
