//! The plant: a PUMA 560's first three joints (rigid-body dynamics with
//! Coulomb and viscous friction), integrated one control period at a time.
#![deny(missing_docs)]

pub mod friction;
pub mod model;
pub mod process;
pub mod sim;

pub use friction::Friction;
pub use sim::{ArmDynamics, ArmState, Plant, PlantError};
