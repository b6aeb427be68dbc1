//! The arm's physical parameters: gravity on or off, the revised friction
//! model's coefficients per joint, and the integrator's sub-steps. They are
//! the `[model]` section of the loop's configuration; the defaults are the
//! paper's.

use serde::{Deserialize, Serialize};

/// Number of joints simulated and controlled.
pub const JOINTS: usize = 3;

/// One value per joint.
pub type JointVec = [f64; JOINTS];

/// `[model]`: the simulated arm's physics (the controller never sees gravity or friction).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct ModelConfig {
    /// Whether the plant includes gravity G(q).
    pub gravity: bool,
    /// Coulomb friction c1 per joint (N m).
    pub coulomb: JointVec,
    /// Viscous friction c2 per joint (N m s/rad).
    pub viscous: JointVec,
    /// Stiction velocity width l (rad/s).
    pub stiction_velocity: f64,
    /// Sticking torque saturation K per joint (N m).
    pub stiction_limit: JointVec,
    /// RK4 sub-steps per control period.
    pub substeps: u32,
}

impl Default for ModelConfig {
    /// The paper's arm: gravity, c1 = 100 N m, c2 = 30 N m s/rad,
    /// l = 0.1 rad/s, K = 100 N m on every joint, 10 RK4 sub-steps.
    fn default() -> Self {
        ModelConfig {
            gravity: true,
            coulomb: [100.0; 3],
            viscous: [30.0; 3],
            stiction_velocity: 0.1,
            stiction_limit: [100.0; 3],
            substeps: 10,
        }
    }
}
