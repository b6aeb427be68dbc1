//! The arm's physical parameters: gravity on or off, the revised friction
//! model's coefficients per joint, and the integrator's sub-steps. They are
//! the `[model]` section of the loop's configuration; the defaults are the
//! paper's.

use serde::{Deserialize, Serialize};

/// Joints of the default robot, the paper's PUMA-3.
pub const JOINTS: usize = 3;

/// One value per joint of the robot, as the configuration gives it (a
/// TOML array). Its length is the robot's joint count, which validating
/// the configuration checks; the loop reads it as an array of its
/// compile-time joint count ([`JointVec::array`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct JointVec(Vec<f64>);

impl JointVec {
    /// `value` on each of `joints` joints.
    pub fn splat(value: f64, joints: usize) -> Self {
        JointVec(vec![value; joints])
    }

    /// The values as an array of `N`, the loop's joint count.
    ///
    /// # Panics
    /// When the length is not `N`: a validated configuration gives one
    /// value per joint, so only an unvalidated one can.
    #[track_caller]
    pub fn array<const N: usize>(&self) -> [f64; N] {
        match <[f64; N]>::try_from(self.0.as_slice()) {
            Ok(a) => a,
            Err(_) => panic!(
                "{} values for {N} joints: the configuration was not validated",
                self.0.len()
            ),
        }
    }
}

impl std::ops::Deref for JointVec {
    type Target = [f64];
    fn deref(&self) -> &[f64] {
        &self.0
    }
}

impl std::ops::DerefMut for JointVec {
    fn deref_mut(&mut self) -> &mut [f64] {
        &mut self.0
    }
}

impl<'a> IntoIterator for &'a JointVec {
    type Item = &'a f64;
    type IntoIter = std::slice::Iter<'a, f64>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.iter()
    }
}

impl From<Vec<f64>> for JointVec {
    fn from(values: Vec<f64>) -> Self {
        JointVec(values)
    }
}

impl<const N: usize> From<[f64; N]> for JointVec {
    fn from(values: [f64; N]) -> Self {
        JointVec(values.to_vec())
    }
}

impl<const N: usize> PartialEq<[f64; N]> for JointVec {
    fn eq(&self, other: &[f64; N]) -> bool {
        self.0.as_slice() == other.as_slice()
    }
}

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
    /// Each body's mass and rotational inertia in the plant, as a multiple
    /// of the URDF's or the closed form's: a model error the controller
    /// does not know of (its model keeps the unscaled arm's).
    pub body_scale: f64,
}

impl Default for ModelConfig {
    /// The paper's arm: gravity, c1 = 100 N m, c2 = 30 N m s/rad,
    /// l = 0.1 rad/s, K = 100 N m on every joint, 10 RK4 sub-steps.
    fn default() -> Self {
        ModelConfig {
            gravity: true,
            coulomb: JointVec::splat(100.0, JOINTS),
            viscous: JointVec::splat(30.0, JOINTS),
            stiction_velocity: 0.1,
            stiction_limit: JointVec::splat(100.0, JOINTS),
            substeps: 10,
            body_scale: 1.0,
        }
    }
}
