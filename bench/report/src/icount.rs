//! Instructions per step, as `bench icount` counts them under valgrind.

/// Which step to count.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum StepKind {
    /// One controller step: the law's torque and its learning update.
    Controller,
    /// One plant step: all RK4 sub-steps of one period, with friction.
    Plant,
    /// One real-time tick of the norm-optimal law (`controller.law =
    /// "noilc"`): its torque; it learns between trials.
    NoilcController,
}

impl StepKind {
    /// Every kind, in report order.
    pub const ALL: [StepKind; 3] = [Self::Controller, Self::Plant, Self::NoilcController];

    /// The name in reports and the baseline.
    pub fn name(self) -> &'static str {
        match self {
            Self::Controller => "controller_step",
            Self::Plant => "plant_step",
            Self::NoilcController => "noilc_controller_step",
        }
    }

    /// The function callgrind counts in.
    pub fn symbol(self) -> &'static str {
        match self {
            Self::Controller => "*icount_controller_step*",
            Self::Plant => "*icount_plant_step*",
            Self::NoilcController => "*icount_noilc_step*",
        }
    }
}

/// Instructions counted for one step kind.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct StepInstructions {
    /// Which step.
    pub kind: StepKind,
    /// Steps counted.
    pub steps: u64,
    /// Instructions executed inside them.
    pub instructions: u64,
    /// Instructions per step.
    pub per_step: f64,
}
