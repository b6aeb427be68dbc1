//! `gate.json` of an A/B gate: both builds, every round's sides, and the
//! verdicts.

use crate::checks::Check;
use bench_report::icount::StepInstructions;
use bench_report::side::SideReport;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// How the two builds share the machine in a round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum AbMode {
    /// Both loops at once, one per core, cores swapped every round.
    Duet,
    /// One loop after the other, ABBA order, cores and placement varied.
    Sequential,
}

/// Which build a side runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Role {
    /// The reference.
    Base,
    /// The build under test (faults apply to it only).
    Candidate,
}

impl Role {
    /// The role's name in file and directory names.
    pub fn name(self) -> &'static str {
        match self {
            Role::Base => "base",
            Role::Candidate => "candidate",
        }
    }
}

/// One side's place in a round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct SlotPlan {
    /// Which build.
    pub role: Role,
    /// The plant's core.
    pub plant_cpu: usize,
    /// The controller's core.
    pub controller_cpu: usize,
}

/// A build taking part.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct BuildUnderTest {
    /// Commit id (None: the running executable, with the working tree's changes).
    pub commit: Option<String>,
    /// Its executable.
    pub bin: PathBuf,
}

/// One round as `gate.json` records it.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct RoundRecord {
    /// From 1.
    pub round: usize,
    /// Its sides, in start order.
    pub plan: [SlotPlan; 2],
    /// The base's side report.
    pub base: Option<SideReport>,
    /// The candidate's.
    pub candidate: Option<SideReport>,
}

/// `gate.json` of an A/B gate.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct AbReport {
    /// The reference build.
    pub base: BuildUnderTest,
    /// The build under test.
    pub candidate: BuildUnderTest,
    /// Duet or sequential.
    pub mode: AbMode,
    /// Loop time per side and round (s).
    pub round_seconds: f64,
    /// Instructions per step of each build (empty with --no-icount).
    pub instructions: [Vec<StepInstructions>; 2],
    /// Every round.
    pub rounds: Vec<RoundRecord>,
    /// The verdicts.
    pub checks: Vec<Check>,
    /// Passed?
    pub pass: bool,
    /// Wall time of the whole gate, builds included (s).
    pub wall_s: f64,
}
