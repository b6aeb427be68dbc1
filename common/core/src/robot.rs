//! `[robot]`: the arm the loop runs. By default the paper's closed-form
//! PUMA-3; with `urdf`, the serial chain of any URDF from `base` to `tip`
//! (docs/model.md, "Any serial arm"), with a per-joint armature.
//!
//! The robot decides the joint count, which every per-joint key of the
//! configuration must match, and its identity is part of the peers'
//! contract: a controller of another robot is refused at connect.

use crate::digest::fnv1a64;
use arm::any_arm::{ChainArm, ChainModel, ClosedFormPuma3, JointCountMismatch, LawModel};
use arm::chain::{Chain, ChainError};
use arm::dynamics::Dynamics;
use arm::params::{JointVec, ModelConfig};
use arm::{Arm, Friction, SimulatedArm};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The largest joint count the loop is built for (one copy of the loop per
/// count from 1 to this, picked when the process starts).
pub const MAX_JOINTS: usize = 7;

/// `[robot]`: which arm (docs/configuration.md).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct RobotConfig {
    /// The robot's URDF file ("": the paper's closed-form PUMA-3). A
    /// relative path is relative to the configuration file's folder.
    pub urdf: String,
    /// The chain's base link ("": the URDF's root link).
    pub base: String,
    /// The chain's tip link ("": the end of the only moving path below the base).
    pub tip: String,
    /// Reflected rotor inertia Jm·G² per joint, added to M's diagonal
    /// (kg m², or kg for a prismatic joint); empty: none.
    pub armature: JointVec,
}

/// Why `[robot]` names no usable arm.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The URDF file could not be read.
    #[error("cannot read it: {0}")]
    Io(#[from] std::io::Error),
    /// The URDF gives no serial chain (names the joint or link).
    #[error("{0}")]
    Chain(#[from] ChainError),
    /// More joints than the loop is built for.
    #[error("the chain has {0} moving joints; the loop is built for 1 to {MAX_JOINTS}")]
    TooManyJoints(usize),
    /// The chain does not have the joint count of the code built for it.
    #[error("{0}")]
    JointCount(#[from] JointCountMismatch),
}

/// A robot read from its URDF.
#[derive(Debug, Clone)]
pub struct UrdfRobot {
    /// The URDF's `<robot name>`.
    pub name: String,
    /// The chain from base to tip.
    pub chain: Chain,
    /// Armature per joint (zeros when the configuration gives none).
    pub armature: Vec<f64>,
    /// FNV-1a of the URDF text, base, tip and armature: two robots with
    /// the same digest have the same model.
    pub digest: u64,
}

/// The robot a configuration names.
#[derive(Debug, Clone)]
pub enum Robot {
    /// The paper's abbreviated closed form of the PUMA 560's first three joints.
    ClosedFormPuma3,
    /// Any serial chain.
    Urdf(UrdfRobot),
}

impl RobotConfig {
    /// Reads the robot: the closed form, or the URDF's chain.
    pub fn read(&self) -> Result<Robot, RobotError> {
        if self.urdf.is_empty() {
            return Ok(Robot::ClosedFormPuma3);
        }
        let text = std::fs::read_to_string(Path::new(&self.urdf))?;
        let some = |s: &str| (!s.is_empty()).then_some(s.to_string());
        let (base, tip) = (some(&self.base), some(&self.tip));
        let chain = Chain::from_urdf(&text, base.as_deref(), tip.as_deref())?;
        if chain.len() > MAX_JOINTS {
            return Err(RobotError::TooManyJoints(chain.len()));
        }
        let armature = match self.armature.is_empty() {
            true => vec![0.0; chain.len()],
            false => self.armature.to_vec(),
        };
        let name = urdf_name(&text).unwrap_or_else(|| "unnamed".into());
        let mut bytes = text.into_bytes();
        for part in [&self.base, &self.tip] {
            bytes.push(0);
            bytes.extend_from_slice(part.as_bytes());
        }
        for a in armature.iter() {
            bytes.extend_from_slice(&a.to_le_bytes());
        }
        Ok(Robot::Urdf(UrdfRobot {
            name,
            chain,
            armature,
            digest: fnv1a64(&bytes),
        }))
    }

    /// A relative `urdf` made relative to `dir` (the configuration's
    /// folder), and absolute: a resolved configuration written elsewhere
    /// (a run's `config.toml`) still names the same file.
    pub fn resolve_paths(&mut self, dir: &Path) {
        if !self.urdf.is_empty() && Path::new(&self.urdf).is_relative() {
            let path = dir.join(&self.urdf);
            let path = std::path::absolute(&path).unwrap_or(path);
            self.urdf = path.display().to_string();
        }
    }
}

impl Robot {
    /// Its moving joints.
    pub fn joints(&self) -> usize {
        match self {
            Robot::ClosedFormPuma3 => arm::params::JOINTS,
            Robot::Urdf(r) => r.chain.len(),
        }
    }

    /// What the contract says of it: `puma560-3 closed form`, or the
    /// URDF's name and digest.
    pub fn identity(&self) -> String {
        match self {
            Robot::ClosedFormPuma3 => "puma560-3 closed form".into(),
            Robot::Urdf(r) => format!("{} urdf fnv1a64:{:016x}", r.name, r.digest),
        }
    }
}

impl UrdfRobot {
    /// The chain's generic dynamics, armature included.
    pub fn dynamics(&self) -> Dynamics {
        Dynamics::new(self.chain.clone(), &self.armature)
    }

    /// The simulated arm of `N` joints: this chain with the friction,
    /// sub-steps and body scale of `model` (the plant's side).
    pub fn arm<const N: usize>(
        &self,
        model: &ModelConfig,
    ) -> Result<ChainArm<N>, JointCountMismatch> {
        let mut chain = self.chain.clone();
        for k in 0..chain.len() {
            chain.scale_body(k, model.body_scale);
        }
        let dynamics = Dynamics::new(chain, &self.armature);
        let friction = Friction::<N>::per_joint(
            model.coulomb.array(),
            model.viscous.array(),
            model.stiction_velocity,
            model.stiction_limit.array(),
        );
        ChainArm::new(dynamics, friction, model.substeps)
    }

    /// The law's model of `N` joints: this chain's M and C q̇ (the
    /// controller's side).
    pub fn law_model<const N: usize>(&self) -> Result<ChainModel<N>, JointCountMismatch> {
        ChainModel::new(self.dynamics())
    }
}

/// Work on the arm a configuration names, at its joint count `N`: the
/// plant's simulated arm and the law's model of it, both known at compile
/// time inside [`OnArm::run`] (one copy per joint count).
pub trait OnArm {
    /// What the work gives.
    type Output;
    /// Does the work on `arm` (the plant's side) with `model` (the law's).
    fn run<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
        self,
        arm: A,
        model: M,
    ) -> Self::Output;
}

/// Reads the robot of `cfg` and runs `work` on it: the closed-form PUMA-3
/// ([`Arm`] and [`ClosedFormPuma3`]), or the URDF's chain at its joint count
/// ([`ChainArm`] and [`ChainModel`]).
pub fn on_arm<W: OnArm>(cfg: &crate::Config, work: W) -> Result<W::Output, RobotError> {
    let urdf = match cfg.robot.read()? {
        Robot::ClosedFormPuma3 => return Ok(work.run(Arm::new(&cfg.model), ClosedFormPuma3)),
        Robot::Urdf(urdf) => urdf,
    };
    let joints = urdf.chain.len();
    crate::with_joint_count!(joints, N => {
        Ok(work.run(urdf.arm::<N>(&cfg.model)?, urdf.law_model::<N>()?))
    }, _ => Err(RobotError::TooManyJoints(joints)))
}

/// The `name` of the URDF's `<robot>` element.
fn urdf_name(text: &str) -> Option<String> {
    let doc = roxmltree::Document::parse(text).ok()?;
    doc.root_element().attribute("name").map(str::to_string)
}

/// Evaluates `$body` with the const `$N` set to the joint count `$n`, for
/// each count from 1 to [`MAX_JOINTS`]; `$other` for any other count. A
/// process picks its loop of `N` joints with it once, when it starts.
#[macro_export]
macro_rules! with_joint_count {
    ($n:expr, $N:ident => $body:expr, _ => $other:expr) => {
        match $n {
            1 => {
                const $N: usize = 1;
                $body
            }
            2 => {
                const $N: usize = 2;
                $body
            }
            3 => {
                const $N: usize = 3;
                $body
            }
            4 => {
                const $N: usize = 4;
                $body
            }
            5 => {
                const $N: usize = 5;
                $body
            }
            6 => {
                const $N: usize = 6;
                $body
            }
            7 => {
                const $N: usize = 7;
                $body
            }
            _ => $other,
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    const PUMA3: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../robots/puma560-3/puma560-3.urdf"
    );

    #[test]
    fn the_macro_gives_each_count_its_const_and_refuses_the_rest() {
        for n in 0..=MAX_JOINTS + 1 {
            let got = with_joint_count!(n, N => Some([0u8; N].len()), _ => None);
            assert_eq!(got, (1..=MAX_JOINTS).contains(&n).then_some(n), "{n}");
        }
    }

    #[test]
    fn a_urdf_robot_has_its_chains_joints_and_a_digest_of_what_shapes_it() {
        let cut = |tip: &str, armature: &[f64]| RobotConfig {
            urdf: PUMA3.into(),
            tip: tip.into(),
            armature: JointVec::from(armature.to_vec()),
            ..RobotConfig::default()
        };
        let three = cut("", &[]).read().unwrap();
        let two = cut("link2", &[]).read().unwrap();
        let heavy = cut("", &[1.0, 1.0, 1.0]).read().unwrap();
        assert_eq!((three.joints(), two.joints()), (3, 2));
        let ids = [three.identity(), two.identity(), heavy.identity()];
        assert!(ids[0].starts_with("puma560-3 urdf fnv1a64:"), "{}", ids[0]);
        assert!(
            ids[0] != ids[1] && ids[0] != ids[2] && ids[1] != ids[2],
            "{ids:?}"
        );
        assert_eq!(cut("", &[]).read().unwrap().identity(), ids[0]);
        assert_eq!(Robot::ClosedFormPuma3.identity(), "puma560-3 closed form");
    }
}
