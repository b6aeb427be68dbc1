//! The arm: the first three joints of a PUMA 560 as rigid bodies, with the
//! revised Coulomb and viscous friction, integrated one control period at a
//! time by classical RK4 (docs/model.md).
//!
//! Physics only, no clock and no I/O. The plant process integrates it; the
//! controller's law takes its nominal M, C and G from the same functions,
//! so both sides agree on the model by construction.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod any_arm;
pub mod chain;
pub mod dynamics;
pub mod friction;
pub mod model;
pub mod params;
pub mod sim;

pub use friction::Friction;
pub use params::ModelConfig;
pub use sim::{Arm, ArmDynamics, ArmError, ArmState, SimulatedArm};
