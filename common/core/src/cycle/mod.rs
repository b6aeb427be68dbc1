//! The cycle protocol's two sides as pure state machines: [`PlantCycle`]
//! and [`ControllerCycle`]. No clock, no IPC, no allocation after
//! construction: times are plain nanoseconds handed in, samples are the
//! wire types, decisions are enums the caller acts on.
//!
//! The real-time processes (`plant::process`, `controller::process`) are
//! thin shells around them, and the offline lockstep experiment
//! (`controller::lockstep`) drives the same two machines over an in-memory
//! transport, so a real-time run and its replay follow the same rules by
//! construction. The sequence itself is in `loop_core::protocol` and
//! `docs/protocol.md`.

pub mod controller_cycle;
pub mod plant_cycle;

pub use controller_cycle::{Close, ControllerCycle, ControllerExit, SkipLedger, Step};
pub use plant_cycle::{
    torque_acceptable, Advance, CycleRules, MissCauses, MissLedger, PlantCycle, PlantExit,
    PublishTimes, TickTorque,
};
