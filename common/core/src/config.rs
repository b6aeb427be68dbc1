//! The one configuration of a loop: parsed from TOML, overridden with
//! `key=value` pairs, validated once, shared by plant, controller and bench.
//!
//! The default file (`common/core/default.toml`) is embedded in every binary, so a
//! bare run needs no file. A user's file only needs the keys it changes.
//! Every error names the key, the offending value and the rule it breaks.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The embedded default configuration (reproduces the paper's experiment).
pub const DEFAULT_TOML: &str = include_str!("../default.toml");

pub use crate::bridge_config::{BridgeConfig, BridgeMode};
pub use crate::robot::RobotConfig;
use crate::robot::{Robot, RobotError};
use arm::chain::{Chain, ChainError};
use arm::params::JointVec;

/// A configuration problem. Every variant names what is wrong and where.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Io {
        /// The file that was asked for.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The text is not valid TOML.
    #[error("config {origin} is not valid TOML: {message}")]
    Syntax {
        /// Where the text came from (a path, or `--set ...`).
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A `--set` argument is not of the form `section.key=value`.
    #[error("override `{arg}` is malformed: {rule}")]
    Override {
        /// The argument as given.
        arg: String,
        /// What form is expected.
        rule: String,
    },
    /// A key is unknown or has the wrong type.
    #[error("config key `{key}`: {message}")]
    Schema {
        /// Dotted path of the key (`section.key`).
        key: String,
        /// What the deserializer said (unknown field, wrong type, ...).
        message: String,
    },
    /// A value has the right type but breaks a rule.
    #[error("config key `{key}` = {value}: {rule}")]
    Invalid {
        /// Dotted path of the key.
        key: String,
        /// The value as given.
        value: String,
        /// The rule it breaks.
        rule: String,
    },
    /// A key of a configuration file is unknown, of the wrong type or
    /// breaks a rule (`--set` overrides are applied to the file's keys).
    #[error("config file {path}: {problem}")]
    InFile {
        /// The file.
        path: PathBuf,
        /// What is wrong in it.
        problem: Box<ConfigError>,
    },
    /// Several rule violations, all reported at once.
    #[error("{}", .0.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("\n"))]
    Many(Vec<ConfigError>),
}

impl ConfigError {
    /// The process exit code for a configuration error (documented in the README).
    pub const EXIT_CODE: i32 = 2;
}

/// `[task]`: period, trial length, number of trials.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct TaskConfig {
    /// Control period T in microseconds.
    pub period_us: u64,
    /// Trial length in seconds (a whole number of periods).
    pub trial_seconds: f64,
    /// Number of trials.
    pub trials: u32,
}

/// `[trajectory]`: q_d,i(t) = amplitude_i sin(2 pi f t) + offset_i.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct TrajectoryConfig {
    /// Sine amplitude per joint (rad).
    pub amplitude: JointVec,
    /// Offset per joint (rad).
    pub offset: JointVec,
    /// Frequency of the sine (Hz).
    pub frequency_hz: f64,
}

use arm::ModelConfig;

/// How the controller waits for the next state: the one type of the
/// config key `controller.wait`, the `--wait`/`--strategy` flags and the
/// reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum WaitStrategy {
    /// Block on the iceoryx2 event listener (no core burnt).
    Event,
    /// Busy-poll the subscriber.
    Spin,
    /// Sleep until shortly before the expected tick, then poll.
    Hybrid,
}

impl WaitStrategy {
    /// All strategies, in documentation order.
    pub const ALL: [WaitStrategy; 3] = [Self::Event, Self::Spin, Self::Hybrid];

    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Event => "event",
            Self::Spin => "spin",
            Self::Hybrid => "hybrid",
        }
    }
}

/// Which learning law the controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LearningMode {
    /// The paper's law exactly: S_k = S_{k-1} + z_k, no filter, no supervisor.
    /// Reproduces the paper's experiment; diverges after some hundreds of trials.
    Paper,
    /// S_k = Q[γ (S_{k-1} + z_k)] with a zero-phase low-pass Q-filter applied
    /// once per trial, plus the learning supervisor. For loops that learn
    /// for as long as they run.
    Robust,
}

impl LearningMode {
    /// The name used in configs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Robust => "robust",
        }
    }
}

/// The name of the control law `controller.law` picks: one of the laws
/// registered in the law's crate (`ilc::laws`), which refuses any other
/// name when it configures the law, listing the names it knows.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct LawName(pub String);

impl LawName {
    /// The name as configured.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// True for a law whose between-trials half computes the next trial's
    /// memory, so the plant must hold the arm after each trial until the
    /// controller has it: a name in [`LAWS_THAT_HOLD`].
    pub fn holds_between_trials(&self) -> bool {
        LAWS_THAT_HOLD.contains(&self.as_str())
    }
}

/// The registered laws whose between-trials half computes the next memory
/// (`ilc::laws::Law::HOLDS_BETWEEN_TRIALS`). The plant reads it here, as it
/// does not link the laws; the law registry's test holds the two equal.
pub const LAWS_THAT_HOLD: &[&str] = &["noilc"];

/// `[controller]`: gains, learning and waiting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct ControllerConfig {
    /// The control law (`ilc::laws`): `do-ilc`, the paper's, by default.
    pub law: LawName,
    /// Learning gain eta (diagonal).
    pub eta: JointVec,
    /// Velocity gain Kv (diagonal).
    pub kv: JointVec,
    /// Position gain Kp (diagonal).
    pub kp: JointVec,
    /// alpha in z = e' + alpha e.
    pub alpha: f64,
    /// Learning law: the paper's, or the robust one for indefinite learning.
    pub learning: LearningMode,
    /// Robust mode: order of the Butterworth Q-filter (run forwards and
    /// backwards, so the zero-phase filter has twice this order).
    pub q_filter_order: u32,
    /// Robust mode: cutoff of the Q-filter (Hz), below the Nyquist frequency.
    pub q_filter_cutoff_hz: f64,
    /// Robust mode: forgetting factor γ in (0, 1] (1 = no forgetting).
    pub forgetting: f64,
    /// Robust mode: the supervisor acts when a trial's max |e| exceeds this
    /// factor times the best trial's.
    pub supervisor_factor: f64,
    /// Robust mode: ... for this many learned trials in a row.
    pub supervisor_trials: u32,
    /// Robust mode: a trial with more plant misses than this is not learned from.
    pub learn_max_misses: u32,
    /// Wait strategy.
    pub wait: WaitStrategy,
    /// Hybrid strategy: stop sleeping this long before the expected tick (us).
    pub hybrid_early_us: u64,
    /// Give up when no state arrives for this long (ms).
    pub watchdog_ms: u64,
    /// The time the law's between-trials half may take per trial (ms): the
    /// shell measures every call against it and reports the ones past it.
    pub between_trials_budget_ms: f64,
    /// `noilc`: the weight on each joint's position error in the cost
    /// (1/rad²); [] = [`NOILC_DEFAULT.q_position`] on every joint.
    pub noilc_q_position: JointVec,
    /// `noilc`: the weight on each joint's velocity error (s²/rad²); [] =
    /// [`NOILC_DEFAULT.q_velocity`] on every joint.
    pub noilc_q_velocity: JointVec,
    /// `noilc`: the weight on each joint's change of feedforward from one
    /// trial to the next (s⁴/rad²); [] = [`NOILC_DEFAULT.r`] on every joint.
    pub noilc_r: JointVec,
    /// `noilc`: the friction its model assumes, as a multiple of
    /// `[model]`'s (Coulomb, viscous and sticking alike).
    pub noilc_friction_scale: f64,
}

/// The `noilc` weights a key left empty (`[]`) takes on every joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoilcWeights<const N: usize> {
    /// Position error weight (1/rad²).
    pub q_position: [f64; N],
    /// Velocity error weight (s²/rad²).
    pub q_velocity: [f64; N],
    /// Feedforward change weight (s⁴/rad²).
    pub r: [f64; N],
}

/// The `noilc` weights of an empty key, the same on every joint: the error
/// model is per unit of acceleration, so one set serves any arm
/// (docs/learning.md, "Choosing Q and R").
pub const NOILC_DEFAULT: NoilcWeights<1> = NoilcWeights {
    q_position: [625.0],
    q_velocity: [1.0],
    r: [1e-6],
};

impl ControllerConfig {
    /// The per-joint keys that may also be empty (`[]`, a default).
    pub fn optional_per_joint_keys(&self) -> [(&'static str, &JointVec); 3] {
        [
            ("controller.noilc-q-position", &self.noilc_q_position),
            ("controller.noilc-q-velocity", &self.noilc_q_velocity),
            ("controller.noilc-r", &self.noilc_r),
        ]
    }

    /// The `noilc` weights per joint, an empty key taking [`NOILC_DEFAULT`].
    pub fn noilc_weights<const N: usize>(&self) -> NoilcWeights<N> {
        let pick = |v: &JointVec, d: [f64; 1]| match v.is_empty() {
            true => [d[0]; N],
            false => v.array(),
        };
        NoilcWeights {
            q_position: pick(&self.noilc_q_position, NOILC_DEFAULT.q_position),
            q_velocity: pick(&self.noilc_q_velocity, NOILC_DEFAULT.q_velocity),
            r: pick(&self.noilc_r, NOILC_DEFAULT.r),
        }
    }
}

/// Torque applied by the plant when the command misses its deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Fallback {
    /// Keep applying the last accepted torque.
    HoldLast,
    /// Apply zero torque.
    Zero,
    /// Apply a damping brake, -brake_gain * q'.
    Brake,
}

/// What the plant does once the controller is considered lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OnControllerLoss {
    /// End the run (non-zero exit code).
    Stop,
    /// Hold the safe state and wait for a new controller.
    Wait,
}

/// `[plant]`: deadline, fallback and safety limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct PlantConfig {
    /// Deadline D after the tick (us), at most the period.
    pub deadline_us: u64,
    /// Polls for the torque this long after publishing before blocking (us,
    /// below the deadline), when plant and controller are pinned to
    /// different cores ([`Config::plant_poll_ns`]).
    pub poll_us: u64,
    /// Fallback torque on a miss.
    pub fallback: Fallback,
    /// Misses in a row that get `fallback`; after them the brake takes over
    /// until an answer is accepted again (0: brake from the first miss).
    pub fallback_max_misses: u32,
    /// Damping of the brake fallback per joint (N m s/rad).
    pub brake_gain: JointVec,
    /// Torques beyond this magnitude are rejected (N m); the law saturates at it.
    pub torque_limit: JointVec,
    /// Consecutive misses after which the controller is declared lost.
    pub peer_lost_misses: u32,
    /// Behaviour once the controller is lost.
    pub on_controller_loss: OnControllerLoss,
    /// What the plant does with ticks a stall of its own made it miss.
    pub overrun: Overrun,
    /// What sits behind the plant's cycle (`plant_hardware`): `sim`, the
    /// robot's simulator, by default.
    pub hardware: HardwareName,
    /// `mock` hardware: how its state follows the command.
    pub mock_follow: MockFollow,
    /// `mock` hardware: added to every position it reads (rad).
    pub mock_offset: f64,
}

/// The name of the driver `plant.hardware` picks: one of those registered
/// in `plant_hardware`, which refuses any other, listing the names it knows.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct HardwareName(pub String);

impl HardwareName {
    /// The name as configured.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// How the `mock` hardware's state follows the command (docs/new-hardware.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MockFollow {
    /// The command is the position: q = tau, q' = 0 (timing only).
    Command,
    /// q'' = tau per joint: unit inertia, no coupling, no gravity.
    DoubleIntegrator,
}

/// What the plant does with the ticks it woke for half a period or more
/// late (docs/faults.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Overrun {
    /// Drop them and keep the phase: each dropped tick gets the miss
    /// fallback without a state, and is counted.
    Skip,
    /// Run them back to back, publishing a state for each.
    CatchUp,
}

/// `[rt]`: real-time setup requests.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct RtConfig {
    /// Core of the plant (-1: do not pin).
    pub plant_cpu: i32,
    /// Core of the controller (-1: do not pin).
    pub controller_cpu: i32,
    /// SCHED_FIFO priority of the plant (0: default policy).
    pub plant_priority: i32,
    /// SCHED_FIFO priority of the controller (0: default policy).
    pub controller_priority: i32,
    /// mlockall after mapping shared memory.
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at 0.
    pub dma_latency: bool,
    /// Turn any refusal into an error.
    pub strict: bool,
    /// Cores of every non-real-time thread (empty: see [`RtConfig::housekeeping`]).
    pub housekeeping_cpus: Vec<usize>,
}

impl RtConfig {
    /// The real-time cores in use (pinned ones only).
    pub fn realtime_cpus(&self) -> Vec<usize> {
        let mut v: Vec<usize> = [self.plant_cpu, self.controller_cpu]
            .into_iter()
            .filter_map(|c| usize::try_from(c).ok())
            .collect();
        v.dedup();
        v
    }

    /// The cores of the non-real-time threads among the `online` ones:
    /// `housekeeping-cpus`, or when it is empty, every online core except
    /// the real-time ones (every online core when that leaves none).
    pub fn housekeeping_among(&self, online: &[usize]) -> Vec<usize> {
        if !self.housekeeping_cpus.is_empty() {
            return self.housekeeping_cpus.clone();
        }
        let rt = self.realtime_cpus();
        let rest: Vec<usize> = online.iter().copied().filter(|c| !rt.contains(c)).collect();
        if rest.is_empty() {
            online.to_vec()
        } else {
            rest
        }
    }

    /// The rules that need the machine: every configured core is one of
    /// the `online` ones (the machine's, not the ones this process may use:
    /// a unit's CPUAffinity= or a taskset narrows those, a warning). All
    /// violations at once.
    pub fn check_cores(&self, online: &[usize]) -> Result<(), ConfigError> {
        let rule = format!(
            "names a core that does not exist or is offline (online cores: {})",
            cpu_list(online)
        );
        let mut errs = Vec::new();
        let mut bad = |key: &str, value: String, rule: String| {
            errs.push(ConfigError::Invalid {
                key: key.to_string(),
                value,
                rule,
            })
        };
        for (key, cpu) in [
            ("rt.plant-cpu", self.plant_cpu),
            ("rt.controller-cpu", self.controller_cpu),
        ] {
            if usize::try_from(cpu).is_ok_and(|c| !online.contains(&c)) {
                bad(key, cpu.to_string(), rule.clone());
            }
        }
        for c in self
            .housekeeping_cpus
            .iter()
            .filter(|c| !online.contains(c))
        {
            let value = format!("{:?}", self.housekeeping_cpus);
            bad("rt.housekeeping-cpus", value, format!("core {c} {rule}"));
        }
        match errs.len() {
            0 => Ok(()),
            1 => Err(errs.pop().expect("one error")),
            _ => Err(ConfigError::Many(errs)),
        }
    }

    /// Configured cores outside `mask`, the CPU mask this process inherited
    /// (a `taskset` or a unit's `CPUAffinity=`): one warning each, naming both.
    pub fn affinity_warnings(&self, mask: &[usize]) -> Vec<String> {
        let named = [
            ("rt.plant-cpu", usize::try_from(self.plant_cpu).ok()),
            (
                "rt.controller-cpu",
                usize::try_from(self.controller_cpu).ok(),
            ),
        ];
        let mut out = Vec::new();
        for (key, cpu) in named {
            if let Some(c) = cpu.filter(|c| !mask.contains(c)) {
                out.push(format!(
                    "{key} = {c} is outside the CPUs this process was started on ({}); its real-time thread moves there anyway",
                    cpu_list(mask)
                ));
            }
        }
        for c in self.housekeeping_cpus.iter().filter(|c| !mask.contains(c)) {
            out.push(format!(
                "rt.housekeeping-cpus names core {c}, outside the CPUs this process was started on ({}); its housekeeping threads move there anyway",
                cpu_list(mask)
            ));
        }
        out
    }
}

/// `[services]`: iceoryx2 naming.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct ServicesConfig {
    /// Prefix of every service name.
    pub prefix: String,
    /// iceoryx2 configuration file ("" = iceoryx2's own lookup and defaults).
    pub iceoryx2_config: String,
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct Config {
    /// `[robot]`
    pub robot: RobotConfig,
    /// `[task]`
    pub task: TaskConfig,
    /// `[trajectory]`
    pub trajectory: TrajectoryConfig,
    /// `[model]`
    pub model: ModelConfig,
    /// `[controller]`
    pub controller: ControllerConfig,
    /// `[plant]`
    pub plant: PlantConfig,
    /// `[rt]`
    pub rt: RtConfig,
    /// `[services]`
    pub services: ServicesConfig,
    /// `[bridge]` (read by the cross-host bridge only)
    pub bridge: BridgeConfig,
}

/// The embedded default with every key required: parsing it proves the file
/// is complete. (`Default` cannot parse through the `serde(default)` types,
/// which would recurse.)
#[derive(Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct RawConfig {
    robot: RawRobot,
    task: RawTask,
    trajectory: RawTrajectory,
    model: RawModel,
    controller: RawController,
    plant: RawPlant,
    rt: RawRt,
    services: RawServices,
    bridge: RawBridge,
}

macro_rules! raw_mirror {
    ($raw:ident => $ty:ident { $($f:ident : $t:ty),* $(,)? }) => {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields, rename_all = "kebab-case")]
        struct $raw { $($f: $t),* }
        impl From<$raw> for $ty {
            fn from(r: $raw) -> Self { $ty { $($f: r.$f),* } }
        }
    };
}

raw_mirror!(RawRobot => RobotConfig { urdf: String, base: String, tip: String, armature: JointVec });
raw_mirror!(RawTask => TaskConfig { period_us: u64, trial_seconds: f64, trials: u32 });
raw_mirror!(RawTrajectory => TrajectoryConfig { amplitude: JointVec, offset: JointVec, frequency_hz: f64 });
raw_mirror!(RawModel => ModelConfig {
    gravity: bool, coulomb: JointVec, viscous: JointVec, stiction_velocity: f64,
    stiction_limit: JointVec, substeps: u32, body_scale: f64,
});
raw_mirror!(RawController => ControllerConfig {
    law: LawName, eta: JointVec, kv: JointVec, kp: JointVec, alpha: f64, learning: LearningMode,
    q_filter_order: u32, q_filter_cutoff_hz: f64, forgetting: f64, supervisor_factor: f64,
    supervisor_trials: u32, learn_max_misses: u32, wait: WaitStrategy,
    hybrid_early_us: u64, watchdog_ms: u64, between_trials_budget_ms: f64,
    noilc_q_position: JointVec, noilc_q_velocity: JointVec, noilc_r: JointVec,
    noilc_friction_scale: f64,
});
raw_mirror!(RawPlant => PlantConfig {
    deadline_us: u64, poll_us: u64, fallback: Fallback, fallback_max_misses: u32, brake_gain: JointVec,
    torque_limit: JointVec, peer_lost_misses: u32, on_controller_loss: OnControllerLoss,
    overrun: Overrun, hardware: HardwareName, mock_follow: MockFollow, mock_offset: f64,
});
raw_mirror!(RawRt => RtConfig {
    plant_cpu: i32, controller_cpu: i32, plant_priority: i32, controller_priority: i32,
    lock_memory: bool, dma_latency: bool, strict: bool, housekeeping_cpus: Vec<usize>,
});
raw_mirror!(RawServices => ServicesConfig { prefix: String, iceoryx2_config: String });
raw_mirror!(RawBridge => BridgeConfig {
    mode: BridgeMode, listen: Vec<String>, connect: Vec<String>, key_prefix: String,
    scouting: bool, insecure: bool, tls_ca: String, tls_cert: String, tls_key: String,
    lease_ms: u32, cpu: i32, priority: i32,
});

impl From<RawConfig> for Config {
    fn from(r: RawConfig) -> Self {
        Config {
            robot: r.robot.into(),
            task: r.task.into(),
            trajectory: r.trajectory.into(),
            model: r.model.into(),
            controller: r.controller.into(),
            plant: r.plant.into(),
            rt: r.rt.into(),
            services: r.services.into(),
            bridge: r.bridge.into(),
        }
    }
}

/// The embedded default, parsed once per process.
fn embedded_default() -> &'static Config {
    static DEFAULT: std::sync::OnceLock<Config> = std::sync::OnceLock::new();
    DEFAULT.get_or_init(|| {
        let raw: RawConfig =
            toml::from_str(DEFAULT_TOML).expect("embedded default.toml is complete and valid");
        raw.into()
    })
}

macro_rules! default_from_embedded {
    ($($ty:ident => $field:ident),* $(,)?) => {
        $(impl Default for $ty {
            fn default() -> Self { embedded_default().$field.clone() }
        })*
    };
}

default_from_embedded!(
    TaskConfig => task,
    TrajectoryConfig => trajectory,
        ControllerConfig => controller,
    PlantConfig => plant,
    RtConfig => rt,
    ServicesConfig => services,
    BridgeConfig => bridge,
);

impl Default for Config {
    fn default() -> Self {
        embedded_default().clone()
    }
}

impl Config {
    /// Loads the embedded default, then `file` (if any), then each
    /// `section.key=value` override in order, and validates the result.
    pub fn load(file: Option<&Path>, overrides: &[String]) -> Result<Config, ConfigError> {
        let mut table: toml::Table = toml::Table::new();
        if let Some(path) = file {
            let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
                path: path.to_path_buf(),
                source,
            })?;
            table = text
                .parse()
                .map_err(|e: toml::de::Error| ConfigError::Syntax {
                    origin: path.display().to_string(),
                    message: e.message().to_string(),
                })?;
        }
        for arg in overrides {
            apply_override(&mut table, arg)?;
        }
        let in_file = |e: ConfigError| match file {
            Some(path) => ConfigError::InFile {
                path: path.to_path_buf(),
                problem: Box::new(e),
            },
            None => e,
        };
        let mut cfg = Self::from_table(table).map_err(in_file)?;
        // A relative iceoryx2 configuration sits beside the loop's own file.
        let ice = &mut cfg.services.iceoryx2_config;
        if let Some(dir) = file.and_then(Path::parent) {
            if !ice.is_empty() && Path::new(ice.as_str()).is_relative() {
                *ice = dir.join(ice.as_str()).display().to_string();
            }
        }
        if let Some(dir) = file.and_then(Path::parent) {
            cfg.bridge.resolve_paths(dir);
            cfg.robot.resolve_paths(dir);
        }
        cfg.take_limits_from_robot();
        cfg.validate().map_err(in_file)?;
        Ok(cfg)
    }

    /// `plant.torque-limit = []` on a URDF robot: each joint's URDF
    /// `effort`, when every joint gives one (otherwise it stays empty, and
    /// validation names the key).
    fn take_limits_from_robot(&mut self) {
        if !self.plant.torque_limit.is_empty() {
            return;
        }
        let Ok(Robot::Urdf(urdf)) = self.robot.read() else {
            return;
        };
        let effort: Vec<f64> = urdf.chain.joints.iter().map(|j| j.effort).collect();
        if effort.iter().all(|e| e.is_finite() && *e > 0.0) {
            self.plant.torque_limit = JointVec::from(effort);
        }
    }

    /// Parses a TOML text (keys missing from it take their defaults) and validates it.
    pub fn from_toml_str(text: &str) -> Result<Config, ConfigError> {
        let table: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| ConfigError::Syntax {
                    origin: "<text>".into(),
                    message: e.message().to_string(),
                })?;
        let mut cfg = Self::from_table(table)?;
        cfg.take_limits_from_robot();
        cfg.validate()?;
        Ok(cfg)
    }

    fn from_table(table: toml::Table) -> Result<Config, ConfigError> {
        serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
            let key = e.path().to_string();
            // toml appends "in `key`" on a second line; the key is given already.
            let message = e
                .inner()
                .to_string()
                .lines()
                .next()
                .unwrap_or_default()
                .to_string();
            ConfigError::Schema {
                key: if key == "." { "<root>".into() } else { key },
                message: message.trim().to_string(),
            }
        })
    }

    /// The configuration as TOML text (every key), e.g. for a report.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("config serializes")
    }

    /// True when the plant holds the arm after each trial until the
    /// controller is ready for the next (docs/protocol.md): under robust
    /// learning, and for a law that computes its next memory between trials.
    pub fn holds_between_trials(&self) -> bool {
        self.controller.learning == LearningMode::Robust
            || self.controller.law.holds_between_trials()
    }

    /// Number of ticks in one trial.
    pub fn ticks_per_trial(&self) -> usize {
        (self.task.trial_seconds * 1e6 / self.task.period_us as f64).round() as usize
    }

    /// The run's shape: ticks per trial and trials, as samples carry them.
    pub fn run_shape(&self) -> crate::protocol::RunShape {
        crate::protocol::RunShape {
            ticks_per_trial: self.ticks_per_trial() as u32,
            trials: self.task.trials,
        }
    }

    /// Control period in seconds.
    pub fn period_s(&self) -> f64 {
        self.task.period_us as f64 * 1e-6
    }

    /// Control period in nanoseconds.
    pub fn period_ns(&self) -> u64 {
        self.task.period_us * 1000
    }

    /// This configuration run at `rate_hz` instead of its own rate: the
    /// trial keeps its number of ticks and the trajectory stays the same
    /// function of time, sampled on the new grid (resampled, not stretched),
    /// so a trial lasts ticks × the new period. Every time that is a share
    /// of the period scales with it: the deadline, the plant's poll and the
    /// hybrid wait's lead (capped at half the period). Counts of ticks
    /// (fallback, peer loss) stay counts. The error names the rate and the
    /// rule; the result is validated.
    pub fn resampled_to_rate(&self, rate_hz: u64) -> Result<Config, ConfigError> {
        let bad = |rule: &str| ConfigError::Invalid {
            key: "rate".into(),
            value: format!("{rate_hz} Hz"),
            rule: rule.into(),
        };
        if rate_hz == 0 || rate_hz > 1_000_000 || 1_000_000 % rate_hz != 0 {
            return Err(bad(
                "must divide 1 000 000 (a whole period in microseconds), e.g. 1000, 2000, 4000 or 8000",
            ));
        }
        let ticks = self.ticks_per_trial() as u64;
        let (old, new) = (self.task.period_us, 1_000_000 / rate_hz);
        let share = |us: u64| ((us as u128 * new as u128) / old as u128) as u64;
        let mut cfg = self.clone();
        cfg.task.period_us = new;
        cfg.task.trial_seconds = (ticks * new) as f64 / 1e6;
        cfg.plant.deadline_us = share(self.plant.deadline_us).max(1);
        cfg.plant.poll_us = share(self.plant.poll_us).min(cfg.plant.deadline_us - 1);
        cfg.controller.hybrid_early_us = self.controller.hybrid_early_us.min(new / 2);
        cfg.validate()?;
        Ok(cfg)
    }

    /// How long the plant polls for the torque before it blocks (ns):
    /// `plant.poll-us`, but only when plant and controller are pinned to
    /// different cores. On a shared core the plant, at the higher priority,
    /// would spin while the controller waits for the core.
    pub fn plant_poll_ns(&self) -> u64 {
        let (p, c) = (self.rt.plant_cpu, self.rt.controller_cpu);
        if p >= 0 && c >= 0 && p != c {
            self.plant.poll_us * 1000
        } else {
            0
        }
    }

    /// The per-joint keys, by name: each holds one value per joint of the robot.
    pub fn per_joint_keys(&self) -> [(&'static str, &JointVec); 10] {
        [
            ("trajectory.amplitude", &self.trajectory.amplitude),
            ("trajectory.offset", &self.trajectory.offset),
            ("model.coulomb", &self.model.coulomb),
            ("model.viscous", &self.model.viscous),
            ("model.stiction-limit", &self.model.stiction_limit),
            ("controller.eta", &self.controller.eta),
            ("controller.kv", &self.controller.kv),
            ("controller.kp", &self.controller.kp),
            ("plant.brake-gain", &self.plant.brake_gain),
            ("plant.torque-limit", &self.plant.torque_limit),
        ]
    }

    /// The `robot` rules: a robot that can be read, and one value per
    /// joint of it in every per-joint key; a URDF robot's trajectory within
    /// its joints' limits.
    fn validate_robot(&self, bad: &mut impl FnMut(&str, String, &str)) {
        let robot = match self.robot.read() {
            Ok(robot) => robot,
            Err(e) => {
                let r = &self.robot;
                let key = match &e {
                    RobotError::Chain(ChainError::UnknownLink(l)) if *l == r.base => "robot.base",
                    RobotError::Chain(ChainError::UnknownLink(l)) if *l == r.tip => "robot.tip",
                    _ => "robot.urdf",
                };
                let value = match key {
                    "robot.base" => &r.base,
                    "robot.tip" => &r.tip,
                    _ => &r.urdf,
                };
                return bad(key, format!("{value:?}"), &e.to_string());
            }
        };
        let n = robot.joints();
        let label = match &robot {
            Robot::ClosedFormPuma3 => "the PUMA-3".to_string(),
            Robot::Urdf(u) => format!("`{}` of robot.urdf", u.name),
        };
        for (key, v) in self.per_joint_keys() {
            if v.len() != n {
                let effort = match (key, &robot) {
                    ("plant.torque-limit", Robot::Urdf(_)) if v.is_empty() => {
                        " ([] takes each joint's URDF effort, which this URDF does not give for every joint)"
                    }
                    _ => "",
                };
                let rule = format!(
                    "needs one value per joint: {n} for the robot ({label}), not {}{effort}",
                    v.len()
                );
                bad(key, fmt_vec(v), &rule);
            }
        }
        for (key, v) in self.controller.optional_per_joint_keys() {
            if !v.is_empty() && v.len() != n {
                let rule = format!(
                    "needs one value per joint ({n} for the robot, {label}) or none ([], the default), not {}",
                    v.len()
                );
                bad(key, fmt_vec(v), &rule);
            }
        }
        let Robot::Urdf(urdf) = robot else {
            let rule = "is for a URDF robot (robot.urdf); the closed-form PUMA-3 takes none";
            if !self.robot.armature.is_empty() {
                bad("robot.armature", fmt_vec(&self.robot.armature), rule);
            }
            for (key, link) in [
                ("robot.base", &self.robot.base),
                ("robot.tip", &self.robot.tip),
            ] {
                if !link.is_empty() {
                    bad(key, format!("{link:?}"), rule);
                }
            }
            return;
        };
        let armature = &self.robot.armature;
        if !armature.is_empty() && armature.len() != n {
            let rule = format!("needs one value per joint ({n}) or none");
            bad("robot.armature", fmt_vec(armature), &rule);
        }
        in_range_vec(bad, "robot.armature", armature, RANGE.armature);
        if !self.model.gravity {
            let rule = "must be true for a URDF robot: its simulator always has gravity";
            bad("model.gravity", "false".into(), rule);
        }
        self.trajectory.within_limits(&urdf.chain, bad);
    }

    /// Checks every rule; returns all violations at once. Each section
    /// checks its own keys; rules that tie a key to the period get the
    /// period only once the period itself is valid.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut errs = Vec::new();
        let mut bad = |key: &str, value: String, rule: &str| {
            errs.push(ConfigError::Invalid {
                key: key.to_string(),
                value,
                rule: rule.to_string(),
            })
        };
        self.validate_robot(&mut bad);
        let period = self.task.validate(self.controller.learning, &mut bad);
        self.trajectory.validate(&mut bad);
        validate_model(&self.model, &mut bad);
        self.controller.validate(period, &mut bad);
        self.plant.validate(period, &mut bad);
        self.rt.validate(&mut bad);
        self.services.validate(&mut bad);
        self.bridge.validate(&mut bad);
        match errs.len() {
            0 => Ok(()),
            1 => Err(errs.pop().expect("one error")),
            _ => Err(ConfigError::Many(errs)),
        }
    }
}

impl TaskConfig {
    /// The `task` rules; returns the period when it is valid. Running
    /// until stopped needs the robust `learning`.
    fn validate(
        &self,
        learning: LearningMode,
        bad: &mut impl FnMut(&str, String, &str),
    ) -> Option<u64> {
        let t = self;
        // Cross-key rules against the period only once the period itself is valid.
        let period_ok = (1..=1_000_000).contains(&t.period_us);
        if t.period_us == 0 {
            bad(
                "task.period-us",
                t.period_us.to_string(),
                "must be at least 1",
            );
        } else if t.period_us > 1_000_000 {
            bad(
                "task.period-us",
                t.period_us.to_string(),
                "must be at most 1000000 (1 s)",
            );
        }
        if in_range(
            bad,
            "task.trial-seconds",
            t.trial_seconds,
            RANGE.trial_seconds,
        ) && period_ok
        {
            let ticks = t.trial_seconds * 1e6 / t.period_us as f64;
            if (ticks - ticks.round()).abs() > 1e-6 || ticks.round() < 1.0 {
                bad(
                    "task.trial-seconds",
                    fmt_f(t.trial_seconds),
                    &format!(
                        "must be a whole number of periods (period {} us gives {ticks} ticks)",
                        t.period_us
                    ),
                );
            } else if ticks.round() > MAX_TICKS_PER_TRIAL as f64 {
                bad(
                    "task.trial-seconds",
                    fmt_f(t.trial_seconds),
                    &format!(
                        "is {ticks} ticks at task.period-us = {}: at most {MAX_TICKS_PER_TRIAL} per trial (the learning memory holds every tick)",
                        t.period_us
                    ),
                );
            }
        }
        if t.trials == 0 && learning == LearningMode::Paper {
            bad(
            "task.trials",
            "0".into(),
            "0 (run until stopped) needs controller.learning = \"robust\": the paper's law diverges after about 600 trials (docs/learning.md)",
        );
        }
        period_ok.then_some(t.period_us)
    }
}

impl TrajectoryConfig {
    /// A URDF chain's rules for the trajectory: each joint's q_d within its
    /// position limits and its peak q'_d within its velocity limit.
    fn within_limits(&self, chain: &Chain, bad: &mut impl FnMut(&str, String, &str)) {
        let omega = 2.0 * std::f64::consts::PI * self.frequency_hz;
        let pairs = self.amplitude.iter().zip(self.offset.iter());
        for (i, (j, (a, o))) in chain.joints.iter().zip(pairs).enumerate() {
            let (lo, hi) = (o - a.abs(), o + a.abs());
            if lo < j.lower || hi > j.upper {
                bad(
                    &format!("trajectory.offset[{i}]"),
                    format!("{} with amplitude {}", fmt_f(*o), fmt_f(*a)),
                    &format!(
                        "puts joint `{}` in [{}, {}], outside its URDF limits [{}, {}]",
                        j.name,
                        fmt_f(lo),
                        fmt_f(hi),
                        fmt_f(j.lower),
                        fmt_f(j.upper)
                    ),
                );
            }
            // A URDF that writes velocity="0" gives no velocity limit.
            let peak = a.abs() * omega;
            if j.velocity > 0.0 && peak > j.velocity {
                bad(
                    &format!("trajectory.amplitude[{i}]"),
                    fmt_f(*a),
                    &format!(
                        "moves joint `{}` at up to {} /s at trajectory.frequency-hz = {}, over its URDF velocity limit {}",
                        j.name,
                        fmt_f(peak),
                        fmt_f(self.frequency_hz),
                        fmt_f(j.velocity)
                    ),
                );
            }
        }
    }

    /// The `trajectory` rules.
    fn validate(&self, bad: &mut impl FnMut(&str, String, &str)) {
        let tr = self;
        in_range_vec(bad, "trajectory.amplitude", &tr.amplitude, RANGE.position);
        in_range_vec(bad, "trajectory.offset", &tr.offset, RANGE.position);
        in_range(
            bad,
            "trajectory.frequency-hz",
            tr.frequency_hz,
            RANGE.frequency,
        );
    }
}

/// The `model` rules.
fn validate_model(m: &ModelConfig, bad: &mut impl FnMut(&str, String, &str)) {
    in_range_vec(bad, "model.coulomb", &m.coulomb, RANGE.torque);
    in_range_vec(bad, "model.viscous", &m.viscous, RANGE.damping);
    in_range_vec(bad, "model.stiction-limit", &m.stiction_limit, RANGE.torque);
    in_range(
        bad,
        "model.stiction-velocity",
        m.stiction_velocity,
        RANGE.stiction_velocity,
    );
    if !(m.body_scale.is_finite() && (0.1..=10.0).contains(&m.body_scale)) {
        let rule = "must be a number from 0.1 to 10 (1: the plant's bodies are the URDF's)";
        bad("model.body-scale", fmt_f(m.body_scale), rule);
    }
    if m.substeps == 0 {
        bad("model.substeps", "0".into(), "must be at least 1");
    } else if m.substeps > 10_000 {
        bad(
            "model.substeps",
            m.substeps.to_string(),
            "must be at most 10000",
        );
    }
}

impl ControllerConfig {
    /// The `controller` rules, against the period when it is valid.
    fn validate(&self, period_us: Option<u64>, bad: &mut impl FnMut(&str, String, &str)) {
        let c = self;
        if !is_name(c.law.as_str()) {
            bad(
                "controller.law",
                format!("{:?}", c.law.as_str()),
                "must be a law's name: lower-case letters, digits and '-' (docs/new-law.md)",
            );
        }
        in_range_vec(bad, "controller.eta", &c.eta, RANGE.eta);
        in_range_vec(bad, "controller.kv", &c.kv, RANGE.kv);
        in_range_vec(bad, "controller.kp", &c.kp, RANGE.kp);
        in_range(bad, "controller.alpha", c.alpha, RANGE.alpha);
        validate_learning(bad, c, period_us);
        if let Some(period) = period_us.filter(|&p| c.hybrid_early_us >= p) {
            bad(
                "controller.hybrid-early-us",
                c.hybrid_early_us.to_string(),
                &format!("must be less than task.period-us ({period})"),
            );
        }
        if c.watchdog_ms == 0 {
            bad("controller.watchdog-ms", "0".into(), "must be at least 1");
        } else if c.watchdog_ms > 3_600_000 {
            bad(
                "controller.watchdog-ms",
                c.watchdog_ms.to_string(),
                "must be at most 3600000 (1 h)",
            );
        } else if let Some(period) = period_us.filter(|&p| c.watchdog_ms * 1000 <= p) {
            bad(
                "controller.watchdog-ms",
                c.watchdog_ms.to_string(),
                &format!("must be longer than task.period-us ({period} us)"),
            );
        }
        in_range_vec(
            bad,
            "controller.noilc-q-position",
            &c.noilc_q_position,
            RANGE.weight,
        );
        in_range_vec(
            bad,
            "controller.noilc-q-velocity",
            &c.noilc_q_velocity,
            RANGE.weight,
        );
        in_range_vec(bad, "controller.noilc-r", &c.noilc_r, RANGE.noilc_r);
        in_range(
            bad,
            "controller.noilc-friction-scale",
            c.noilc_friction_scale,
            RANGE.friction_scale,
        );
        let budget = c.between_trials_budget_ms;
        if !(budget.is_finite() && budget > 0.0 && budget <= 3_600_000.0) {
            bad(
                "controller.between-trials-budget-ms",
                fmt_f(budget),
                "must be above 0 and at most 3600000 (1 h)",
            );
        }
    }
}

impl PlantConfig {
    /// The `plant` rules, against the period when it is valid.
    fn validate(&self, period_us: Option<u64>, bad: &mut impl FnMut(&str, String, &str)) {
        let p = self;
        if !is_name(p.hardware.as_str()) {
            bad(
                "plant.hardware",
                format!("{:?}", p.hardware.as_str()),
                "must be a driver's name: lower-case letters, digits and '-' (docs/new-hardware.md)",
            );
        }
        in_range(bad, "plant.mock-offset", p.mock_offset, RANGE.position);
        if p.deadline_us == 0 {
            bad("plant.deadline-us", "0".into(), "must be at least 1");
        } else if let Some(period) = period_us.filter(|&t| p.deadline_us > t) {
            bad(
                "plant.deadline-us",
                p.deadline_us.to_string(),
                &format!("must not exceed task.period-us ({period})"),
            );
        }
        if p.deadline_us > 0 && p.poll_us > 0 && p.poll_us >= p.deadline_us {
            bad(
                "plant.poll-us",
                p.poll_us.to_string(),
                &format!("must be below plant.deadline-us ({})", p.deadline_us),
            );
        }
        in_range_vec(bad, "plant.brake-gain", &p.brake_gain, RANGE.damping);
        in_range_vec(
            bad,
            "plant.torque-limit",
            &p.torque_limit,
            RANGE.torque_limit,
        );
        if p.peer_lost_misses == 0 {
            bad("plant.peer-lost-misses", "0".into(), "must be at least 1");
        }
    }
}

impl RtConfig {
    /// The `rt` rules the machine does not decide: core numbers, cores kept
    /// apart, priorities ([`RtConfig::check_cores`] checks the cores
    /// against the machine).
    fn validate(&self, bad: &mut impl FnMut(&str, String, &str)) {
        let r = self;
        for (key, cpu) in [
            ("rt.plant-cpu", r.plant_cpu),
            ("rt.controller-cpu", r.controller_cpu),
        ] {
            if cpu < -1 {
                bad(
                    key,
                    cpu.to_string(),
                    "must be -1 (do not pin) or a core number",
                );
            }
        }
        for c in &r.housekeeping_cpus {
            if r.realtime_cpus().contains(c) {
                bad(
                "rt.housekeeping-cpus",
                format!("{:?}", r.housekeeping_cpus),
                &format!("core {c} is a real-time core (rt.plant-cpu / rt.controller-cpu): housekeeping threads must stay off it"),
            );
            }
        }
        for (key, prio) in [
            ("rt.plant-priority", r.plant_priority),
            ("rt.controller-priority", r.controller_priority),
        ] {
            if !(0..=99).contains(&prio) {
                bad(
                    key,
                    prio.to_string(),
                    "must be 0 (default policy) or a SCHED_FIFO priority 1..99",
                );
            }
        }
    }
}

impl ServicesConfig {
    /// The `services` rules.
    fn validate(&self, bad: &mut impl FnMut(&str, String, &str)) {
        let s = self;
        let ice = &s.iceoryx2_config;
        if !ice.is_empty() && !Path::new(ice).is_file() {
            bad(
            "services.iceoryx2-config",
            format!("{ice:?}"),
            "must name an existing iceoryx2 configuration file (a relative path is read beside this configuration file)",
        );
        }
        if s.prefix.is_empty()
            || s.prefix.len() > 64
            || !s
                .prefix
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_')
        {
            bad(
                "services.prefix",
                format!("{:?}", s.prefix),
                "must be 1..64 characters of [A-Za-z0-9_-]",
            );
        }
    }
}

/// The robust-learning keys (checked in every mode, so a file switched to
/// `robust` later is already valid).
fn validate_learning(
    bad: &mut impl FnMut(&str, String, &str),
    c: &ControllerConfig,
    period_us: Option<u64>,
) {
    if c.q_filter_order == 0 {
        bad(
            "controller.q-filter-order",
            "0".into(),
            "must be at least 1",
        );
    } else if c.q_filter_order > 8 {
        bad(
            "controller.q-filter-order",
            c.q_filter_order.to_string(),
            "must be at most 8",
        );
    }
    let f = c.q_filter_cutoff_hz;
    let nyquist_check = in_range(bad, "controller.q-filter-cutoff-hz", f, RANGE.cutoff);
    if let Some(p) = period_us.filter(|_| nyquist_check) {
        let nyquist = 0.5e6 / p as f64;
        if f >= nyquist {
            bad(
                "controller.q-filter-cutoff-hz",
                fmt_f(f),
                &format!(
                    "must be below the Nyquist frequency, {nyquist} Hz at task.period-us = {p}"
                ),
            );
        }
    }
    if !(c.forgetting.is_finite() && c.forgetting >= 1e-6 && c.forgetting <= 1.0) {
        bad(
            "controller.forgetting",
            fmt_f(c.forgetting),
            "must be in [1e-6, 1] (1 = no forgetting)",
        );
    }
    if !(c.supervisor_factor.is_finite()
        && c.supervisor_factor > 1.0
        && c.supervisor_factor <= 1e12)
    {
        bad(
            "controller.supervisor-factor",
            fmt_f(c.supervisor_factor),
            "must be a finite number in (1, 1e12] (1e12: never, in practice)",
        );
    }
    if c.supervisor_trials == 0 {
        bad(
            "controller.supervisor-trials",
            "0".into(),
            "must be at least 1",
        );
    }
}

/// The most ticks a trial may hold: the learning memory and the plant's
/// reference keep one entry per tick.
pub const MAX_TICKS_PER_TRIAL: u64 = 10_000_000;

/// A closed range of a numeric key, with its unit for the message.
#[derive(Debug, Clone, Copy)]
pub struct KeyRange {
    /// Smallest allowed value.
    pub lo: f64,
    /// Largest allowed value.
    pub hi: f64,
    /// Unit, for the message ("" for none).
    pub unit: &'static str,
}

/// The allowed range of every real-valued key (docs/configuration.md,
/// "Ranges"): wide enough for any serial arm from a bench rig to an
/// industrial robot, narrow enough that the law, the integrator and the
/// checks run on the configuration stay finite.
pub struct Ranges {
    /// Joint positions of the trajectory (rad, or m for a prismatic joint).
    pub position: KeyRange,
    /// Frequency of the trajectory (Hz).
    pub frequency: KeyRange,
    /// Friction and stiction torques (N m).
    pub torque: KeyRange,
    /// Viscous friction and the brake's damping (N m s/rad).
    pub damping: KeyRange,
    /// Stiction velocity width (rad/s).
    pub stiction_velocity: KeyRange,
    /// The torque limit (N m).
    pub torque_limit: KeyRange,
    /// A joint's armature, its reflected rotor inertia (kg m²).
    pub armature: KeyRange,
    /// Learning gain η.
    pub eta: KeyRange,
    /// Velocity gain Kv (1/s).
    pub kv: KeyRange,
    /// Position gain Kp (1/s²).
    pub kp: KeyRange,
    /// α of z = ė + α e (1/s).
    pub alpha: KeyRange,
    /// The Q-filter's cutoff (Hz; also below the Nyquist frequency).
    pub cutoff: KeyRange,
    /// One trial (s).
    pub trial_seconds: KeyRange,
    /// A `noilc` error weight, Q (1/rad², s²/rad²).
    pub weight: KeyRange,
    /// The `noilc` weight on the feedforward's change, R (s⁴/rad²): above 0.
    pub noilc_r: KeyRange,
    /// The `noilc` model's friction over `[model]`'s.
    pub friction_scale: KeyRange,
}

const fn range(lo: f64, hi: f64, unit: &'static str) -> KeyRange {
    KeyRange { lo, hi, unit }
}

/// The ranges [`Config::validate`] enforces.
pub const RANGE: Ranges = Ranges {
    position: range(-100.0, 100.0, "rad"),
    frequency: range(0.0, 1000.0, "Hz"),
    torque: range(0.0, 1e5, "N m"),
    damping: range(0.0, 1e5, "N m s/rad"),
    stiction_velocity: range(1e-6, 100.0, "rad/s"),
    torque_limit: range(1e-3, 1e6, "N m"),
    armature: range(0.0, 1e4, "kg m^2"),
    eta: range(0.0, 1e6, ""),
    kv: range(0.0, 1e6, "1/s"),
    kp: range(0.0, 1e8, "1/s^2"),
    alpha: range(0.0, 1e4, "1/s"),
    cutoff: range(1e-3, 1e6, "Hz"),
    trial_seconds: range(1e-6, 86_400.0, "s"),
    weight: range(0.0, 1e12, ""),
    noilc_r: range(1e-15, 1e6, ""),
    friction_scale: range(0.0, 100.0, ""),
};

/// True for a registered component's name: lower-case letters, digits, '-'.
fn is_name(name: &str) -> bool {
    !name.is_empty()
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-')
}

/// Reports `key` unless `x` is finite and within `r`; true when it is.
fn in_range(bad: &mut impl FnMut(&str, String, &str), key: &str, x: f64, r: KeyRange) -> bool {
    let ok = x.is_finite() && x >= r.lo && x <= r.hi;
    if !ok {
        let unit = if r.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", r.unit)
        };
        bad(
            key,
            fmt_f(x),
            &format!("must be a finite number in [{}, {}]{unit}", r.lo, r.hi),
        );
    }
    ok
}

/// Each joint's value [`in_range`], as `key[i]` (the count is
/// [`Config::validate_robot`]'s).
fn in_range_vec(bad: &mut impl FnMut(&str, String, &str), key: &str, v: &JointVec, r: KeyRange) {
    for (i, x) in v.iter().enumerate() {
        in_range(bad, &format!("{key}[{i}]"), *x, r);
    }
}

/// Values as an error names them: `[1, 2.5]`.
fn fmt_vec(v: &[f64]) -> String {
    let values: Vec<String> = v.iter().map(|x| fmt_f(*x)).collect();
    format!("[{}]", values.join(", "))
}

/// A value as an error names it: plain, or in exponent form when plain
/// would run to dozens of digits (1e308, 1e-320).
fn fmt_f(x: f64) -> String {
    let a = x.abs();
    if a != 0.0 && a.is_finite() && !(1e-6..1e15).contains(&a) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// Parses a kernel CPU list (`0-3,5,7-8`; the stride suffix of an
/// `isolcpus=` range, `1-7:2`, is ignored); None when malformed.
pub fn parse_cpu_list(text: &str) -> Option<Vec<usize>> {
    let mut out = Vec::new();
    for part in text
        .trim()
        .split(',')
        .map(str::trim)
        .filter(|p| !p.is_empty())
    {
        let part = part.split(':').next().unwrap_or(part);
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.trim().parse().ok()?, b.trim().parse().ok()?);
                if b < a {
                    return None;
                }
                out.extend(a..=b);
            }
            None => out.push(part.trim().parse().ok()?),
        }
    }
    out.sort_unstable();
    out.dedup();
    Some(out)
}

/// Writes a CPU list the kernel's way (`0-3,5`).
pub fn cpu_list(cpus: &[usize]) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < cpus.len() {
        let mut j = i;
        while j + 1 < cpus.len() && cpus[j + 1] == cpus[j] + 1 {
            j += 1;
        }
        parts.push(if j > i {
            format!("{}-{}", cpus[i], cpus[j])
        } else {
            cpus[i].to_string()
        });
        i = j + 1;
    }
    parts.join(",")
}

/// Applies one `section.key=value` override to a TOML table. The value is
/// parsed as TOML (`3`, `2.5`, `true`, `[1, 2, 3]`, `"text"`); a bare word
/// that is not valid TOML is taken as a string (`controller.wait=spin`).
pub fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ConfigError> {
    let malformed = |rule: &str| ConfigError::Override {
        arg: arg.to_string(),
        rule: rule.to_string(),
    };
    let (key, raw) = arg
        .split_once('=')
        .ok_or_else(|| malformed("expected section.key=value"))?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if parts.len() < 2 || parts.iter().any(|p| p.is_empty()) {
        return Err(malformed("the key must be section.key, e.g. task.trials=5"));
    }
    let raw = raw.trim();
    let value: toml::Value = match format!("v = {raw}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").expect("parsed v"),
        Err(_) if !raw.is_empty() => toml::Value::String(raw.to_string()),
        Err(_) => return Err(malformed("the value is empty")),
    };
    let mut cur = table;
    for part in &parts[..parts.len() - 1] {
        let entry = cur
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = match entry {
            toml::Value::Table(t) => t,
            _ => return Err(malformed(&format!("`{part}` is not a section"))),
        };
    }
    cur.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(overrides: &[&str]) -> String {
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        Config::load(None, &o).unwrap_err().to_string()
    }

    #[test]
    fn a_resampled_config_keeps_its_ticks_and_scales_its_times() {
        let base = Config::default();
        assert_eq!(base.resampled_to_rate(1000).unwrap(), base);
        for (rate, period, deadline, poll, early) in [
            (2000, 500, 500, 50, 150),
            (4000, 250, 250, 25, 125),
            (8000, 125, 125, 12, 62),
        ] {
            let cfg = base.resampled_to_rate(rate).unwrap();
            assert_eq!(cfg.ticks_per_trial(), 3000, "{rate} Hz");
            assert_eq!(cfg.task.period_us, period);
            assert_eq!(cfg.plant.deadline_us, deadline);
            assert_eq!(cfg.plant.poll_us, poll);
            assert_eq!(cfg.controller.hybrid_early_us, early);
            assert_eq!(cfg.task.trial_seconds, 3000.0 * period as f64 / 1e6);
            // The same q_d(t), on the finer grid: tick n lands at n T.
            assert_eq!(cfg.trajectory, base.trajectory);
            assert_eq!(
                (cfg.task.trials, cfg.model.substeps),
                (base.task.trials, 10)
            );
        }
        let mut short = base.clone();
        short.plant.deadline_us = 600;
        assert_eq!(
            short.resampled_to_rate(4000).unwrap().plant.deadline_us,
            150
        );
    }

    #[test]
    fn a_rate_that_gives_no_whole_period_is_refused_by_name() {
        for rate in [0, 3000, 7000, 2_000_000] {
            let e = Config::default()
                .resampled_to_rate(rate)
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("rate") && e.contains(&format!("{rate} Hz")),
                "{e}"
            );
            assert!(e.contains("must divide 1 000 000"), "{e}");
        }
    }

    #[test]
    fn the_embedded_model_section_is_the_arms_own_default() {
        // `arm` owns the parameters and their defaults; the embedded file
        // states the same values for the user to read and copy.
        assert_eq!(Config::default().model, ModelConfig::default());
    }

    #[test]
    fn embedded_default_is_complete_and_valid() {
        let cfg = Config::default();
        cfg.validate().unwrap();
        // Parsing the file through the defaulting types gives the same thing.
        assert_eq!(Config::from_toml_str(DEFAULT_TOML).unwrap(), cfg);
        assert_eq!(cfg.ticks_per_trial(), 3000);
        assert_eq!(cfg.task.trials, 40);
        assert_eq!(cfg.trajectory.amplitude[2], std::f64::consts::FRAC_PI_4);
        assert_eq!(cfg.trajectory.offset[0], std::f64::consts::PI);
    }

    #[test]
    fn empty_file_gives_default_and_roundtrips() {
        let cfg = Config::from_toml_str("").unwrap();
        assert_eq!(cfg, Config::default());
        let again = Config::from_toml_str(&cfg.to_toml_string()).unwrap();
        assert_eq!(again, cfg);
    }

    #[test]
    fn overrides_apply() {
        let cfg = Config::load(
            None,
            &[
                "task.trials=5".into(),
                "controller.wait=spin".into(),
                "model.coulomb=[1,2,3]".into(),
            ],
        )
        .unwrap();
        assert_eq!(cfg.task.trials, 5);
        assert_eq!(cfg.controller.wait, WaitStrategy::Spin);
        assert_eq!(cfg.model.coulomb, [1.0, 2.0, 3.0]);
    }

    #[test]
    fn unknown_key_is_named() {
        let e = err(&["task.trails=5"]);
        assert!(e.contains("trails"), "{e}");
        assert!(e.contains("unknown field"), "{e}");
        let e = err(&["nosuch.key=1"]);
        assert!(e.contains("nosuch"), "{e}");
    }

    #[test]
    fn wrong_type_names_key() {
        let e = err(&["task.trials=\"many\""]);
        assert!(e.contains("task.trials"), "{e}");
        let e = err(&["controller.wait=sometimes"]);
        assert!(e.contains("controller.wait"), "{e}");
    }

    #[test]
    fn rules_name_key_value_and_rule() {
        let e = err(&["task.period-us=0"]);
        assert!(
            e.contains("task.period-us") && e.contains("= 0") && e.contains("at least 1"),
            "{e}"
        );
        let e = err(&["task.trial-seconds=0.0005"]);
        assert!(e.contains("whole number of periods"), "{e}");
        let e = err(&["model.substeps=0"]);
        assert!(e.contains("model.substeps"), "{e}");
        let e = err(&["controller.kv=[27, -1, 27]"]);
        assert!(
            e.contains("controller.kv[1]") && e.contains("-1") && e.contains("[0, 1000000] 1/s"),
            "{e}"
        );
        let e = err(&["controller.alpha=nan"]);
        assert!(e.contains("controller.alpha") && e.contains("NaN"), "{e}");
        let e = err(&["plant.deadline-us=2000"]);
        assert!(e.contains("must not exceed task.period-us"), "{e}");
        let e = err(&["services.prefix=a/b"]);
        assert!(e.contains("services.prefix"), "{e}");
    }

    #[test]
    fn several_errors_are_all_reported() {
        let e = err(&["task.trials=0", "model.substeps=0"]);
        assert!(
            e.contains("task.trials") && e.contains("model.substeps"),
            "{e}"
        );
    }

    #[test]
    fn malformed_override() {
        assert!(err(&["trials"]).contains("section.key=value"));
        assert!(err(&["trials=3"]).contains("section.key"));
    }

    #[test]
    fn missing_file() {
        let e = Config::load(Some(Path::new("/nonexistent/x.toml")), &[]).unwrap_err();
        assert!(matches!(e, ConfigError::Io { .. }));
        assert!(e.to_string().contains("/nonexistent/x.toml"));
    }

    /// One invalid value per key (and the cross-key rules), each with words
    /// its error must contain. `every_key_has_a_bad_value_case` checks that
    /// this table covers every key of the default file.
    const BAD: &[(&str, &[&str])] = &[
        ("task.period-us=0", &["task.period-us", "at least 1"]),
        (
            "robot.urdf=\"/no/such.urdf\"",
            &["robot.urdf", "/no/such.urdf", "cannot read it"],
        ),
        (
            "robot.base=\"plinth\"",
            &["robot.base", "for a URDF robot (robot.urdf)"],
        ),
        (
            "robot.tip=\"gripper\"",
            &["robot.tip", "for a URDF robot (robot.urdf)"],
        ),
        (
            "robot.armature=[1, 1, 1]",
            &["robot.armature", "for a URDF robot (robot.urdf)"],
        ),
        (
            "task.period-us=2000000",
            &["task.period-us", "at most 1000000"],
        ),
        (
            "task.trial-seconds=-1.0",
            &["task.trial-seconds", "finite number in ["],
        ),
        (
            "task.trial-seconds=0.0015",
            &["task.trial-seconds", "whole number of periods"],
        ),
        (
            "task.trials=0",
            &[
                "task.trials",
                "= 0",
                "robust",
                "diverges after about 600 trials",
            ],
        ),
        (
            "controller.learning=\"sometimes\"",
            &["controller.learning", "unknown variant"],
        ),
        (
            "controller.law=\"Do ILC\"",
            &[
                "controller.law",
                "\"Do ILC\"",
                "lower-case letters",
                "new-law.md",
            ],
        ),
        (
            "controller.q-filter-cutoff-hz=500",
            &[
                "controller.q-filter-cutoff-hz",
                "= 500",
                "below the Nyquist frequency, 500 Hz",
            ],
        ),
        (
            "controller.q-filter-cutoff-hz=0",
            &["controller.q-filter-cutoff-hz", "finite number in ["],
        ),
        (
            "controller.q-filter-order=0",
            &["controller.q-filter-order", "at least 1"],
        ),
        (
            "controller.q-filter-order=9",
            &["controller.q-filter-order", "at most 8"],
        ),
        (
            "controller.forgetting=0",
            &["controller.forgetting", "[1e-6, 1]"],
        ),
        (
            "controller.forgetting=1.5",
            &["controller.forgetting", "[1e-6, 1]"],
        ),
        (
            "controller.supervisor-factor=1",
            &["controller.supervisor-factor", "in (1, 1e12]"],
        ),
        (
            "controller.supervisor-trials=0",
            &["controller.supervisor-trials", "at least 1"],
        ),
        (
            "controller.learn-max-misses=-1",
            &["controller.learn-max-misses", "invalid value"],
        ),
        (
            "trajectory.amplitude=[2.0, nan, 0.5]",
            &["trajectory.amplitude[1]", "finite"],
        ),
        (
            "trajectory.offset=[inf, 1.0, 3.0]",
            &["trajectory.offset[0]", "finite"],
        ),
        (
            "trajectory.frequency-hz=-1.0",
            &["trajectory.frequency-hz", "finite number in ["],
        ),
        ("model.gravity=\"yes\"", &["model.gravity", "invalid type"]),
        (
            "model.coulomb=[100, -1, 100]",
            &["model.coulomb[1]", "finite number in ["],
        ),
        (
            "model.viscous=[30, 30, -30]",
            &["model.viscous[2]", "finite number in ["],
        ),
        (
            "model.stiction-velocity=0.0",
            &["model.stiction-velocity", "finite number in ["],
        ),
        (
            "model.stiction-limit=[-5, 100, 100]",
            &["model.stiction-limit[0]", "finite number in ["],
        ),
        ("model.substeps=0", &["model.substeps", "at least 1"]),
        (
            "model.body-scale=20",
            &["model.body-scale", "from 0.1 to 10"],
        ),
        ("model.substeps=20000", &["model.substeps", "at most 10000"]),
        (
            "controller.eta=[4, -4, 4]",
            &["controller.eta[1]", "finite number in ["],
        ),
        (
            "controller.kv=[nan, 27, 27]",
            &["controller.kv[0]", "finite"],
        ),
        (
            "controller.kp=[675, 675, -1]",
            &["controller.kp[2]", "finite number in ["],
        ),
        (
            "controller.alpha=-25.0",
            &["controller.alpha", "finite number in ["],
        ),
        (
            "controller.wait=sometimes",
            &["controller.wait", "unknown variant"],
        ),
        (
            "controller.hybrid-early-us=1000",
            &["controller.hybrid-early-us", "less than task.period-us"],
        ),
        (
            "controller.watchdog-ms=0",
            &["controller.watchdog-ms", "at least 1"],
        ),
        (
            "controller.watchdog-ms=1",
            &["controller.watchdog-ms", "longer than task.period-us"],
        ),
        (
            "controller.between-trials-budget-ms=0",
            &["controller.between-trials-budget-ms", "= 0:", "above 0"],
        ),
        (
            "controller.between-trials-budget-ms=nan",
            &["controller.between-trials-budget-ms", "NaN", "above 0"],
        ),
        (
            "controller.noilc-r=[1e-6, 0, 1e-6]",
            &[
                "controller.noilc-r[1]",
                "= 0:",
                "in [0.000000000000001, 1000000]",
            ],
        ),
        (
            "controller.noilc-q-position=[1, 2]",
            &[
                "controller.noilc-q-position",
                "one value per joint (3",
                "or none ([], the default), not 2",
            ],
        ),
        (
            "controller.noilc-q-velocity=[1, -1, 1]",
            &["controller.noilc-q-velocity[1]", "= -1:"],
        ),
        (
            "controller.noilc-friction-scale=-1",
            &["controller.noilc-friction-scale", "= -1:", "in [0, 100]"],
        ),
        ("plant.deadline-us=0", &["plant.deadline-us", "at least 1"]),
        (
            "plant.poll-us=1000",
            &[
                "plant.poll-us",
                "1000",
                "must be below plant.deadline-us (1000)",
            ],
        ),
        (
            "plant.deadline-us=1500",
            &["plant.deadline-us", "must not exceed task.period-us (1000)"],
        ),
        (
            "plant.fallback=coast",
            &["plant.fallback", "unknown variant"],
        ),
        (
            "plant.fallback-max-misses=-1",
            &["plant.fallback-max-misses", "-1"],
        ),
        (
            "plant.brake-gain=[50, -50, 50]",
            &["plant.brake-gain[1]", "finite number in ["],
        ),
        (
            "plant.torque-limit=[2000, 0, 2000]",
            &["plant.torque-limit[1]", "finite number in ["],
        ),
        (
            "plant.peer-lost-misses=0",
            &["plant.peer-lost-misses", "at least 1"],
        ),
        (
            "plant.on-controller-loss=panic",
            &["plant.on-controller-loss", "unknown variant"],
        ),
        (
            "plant.overrun=drop",
            &["plant.overrun", "unknown variant", "skip", "catch-up"],
        ),
        (
            "plant.hardware=\"\"",
            &[
                "plant.hardware",
                "\"\"",
                "a driver's name",
                "new-hardware.md",
            ],
        ),
        (
            "plant.mock-follow=\"position\"",
            &[
                "plant.mock-follow",
                "unknown variant",
                "command",
                "double-integrator",
            ],
        ),
        (
            "plant.mock-offset=1e9",
            &["plant.mock-offset", "[-100, 100] rad"],
        ),
        ("rt.plant-cpu=-2", &["rt.plant-cpu", "-1 (do not pin)"]),
        (
            "rt.controller-cpu=-5",
            &["rt.controller-cpu", "-1 (do not pin)"],
        ),
        ("rt.plant-priority=100", &["rt.plant-priority", "1..99"]),
        (
            "rt.controller-priority=-1",
            &["rt.controller-priority", "1..99"],
        ),
        ("rt.lock-memory=1", &["rt.lock-memory", "invalid type"]),
        ("rt.dma-latency=\"on\"", &["rt.dma-latency", "invalid type"]),
        ("rt.strict=2", &["rt.strict", "invalid type"]),
        ("services.prefix=a/b", &["services.prefix", "[A-Za-z0-9_-]"]),
        ("services.prefix=\"\"", &["services.prefix", "1..64"]),
        (
            "rt.housekeeping-cpus=[1]",
            &["rt.housekeeping-cpus", "[1]", "real-time core"],
        ),
        (
            "services.iceoryx2-config=\"/nonexistent/iceoryx2.toml\"",
            &["services.iceoryx2-config", "/nonexistent", "existing"],
        ),
        ("bridge.mode=router", &["bridge.mode", "unknown variant"]),
        (
            "bridge.listen=[\"udp/1.2.3.4:7447\"]",
            &["bridge.listen", "udp/1.2.3.4:7447", "quic/HOST:PORT"],
        ),
        (
            "bridge.connect=[\"tcp/10.0.0.2:7447\"]",
            &[
                "bridge.connect",
                "tcp/10.0.0.2:7447",
                "bridge.insecure = true",
            ],
        ),
        (
            "bridge.key-prefix=\"a/*\"",
            &["bridge.key-prefix", "wildcards"],
        ),
        ("bridge.scouting=1", &["bridge.scouting", "invalid type"]),
        (
            "bridge.insecure=\"yes\"",
            &["bridge.insecure", "invalid type"],
        ),
        ("bridge.tls-ca=[1]", &["bridge.tls-ca", "invalid type"]),
        ("bridge.tls-cert=1", &["bridge.tls-cert", "invalid type"]),
        ("bridge.tls-key=1", &["bridge.tls-key", "invalid type"]),
        ("bridge.cpu=-3", &["bridge.cpu", "-1 (do not pin)"]),
        ("bridge.priority=100", &["bridge.priority", "1..99"]),
        ("bridge.lease-ms=50", &["bridge.lease-ms", "100..60000"]),
    ];

    #[test]
    fn cpu_lists_parse_and_print_the_kernel_way() {
        assert_eq!(
            parse_cpu_list("0-3,5,7-8\n"),
            Some(vec![0, 1, 2, 3, 5, 7, 8])
        );
        assert_eq!(parse_cpu_list("1-3:2, 6"), Some(vec![1, 2, 3, 6]));
        assert_eq!(parse_cpu_list(""), Some(vec![]));
        assert_eq!(parse_cpu_list("3-1"), None);
        assert_eq!(parse_cpu_list("a"), None);
        assert_eq!(cpu_list(&[0, 1, 2, 3, 5, 7, 8]), "0-3,5,7-8");
        assert_eq!(cpu_list(&[1]), "1");
    }

    #[test]
    fn cores_the_machine_lacks_are_refused_naming_the_key_the_value_and_the_online_ones() {
        let cfg = Config::load(
            None,
            &[
                "rt.plant-cpu=1".into(),
                "rt.controller-cpu=4096".into(),
                "rt.housekeeping-cpus=[0, 9]".into(),
            ],
        )
        .unwrap();
        assert!(cfg.rt.check_cores(&[0, 1, 2, 3]).is_err());
        let e = cfg.rt.check_cores(&[0, 1, 2, 3]).unwrap_err().to_string();
        assert!(
            e.contains("`rt.controller-cpu` = 4096")
                && e.contains(
                    "core 9 names a core that does not exist or is offline (online cores: 0-3)"
                )
                && !e.contains("rt.plant-cpu"),
            "{e}"
        );
        assert!(cfg.rt.check_cores(&(0..4097).collect::<Vec<_>>()).is_ok());
        // Unpinned, nothing to check; housekeeping keeps off the real-time cores.
        let sets = ["rt.plant-cpu=-1".into(), "rt.controller-cpu=-1".into()];
        let open = Config::load(None, &sets).unwrap();
        assert!(open.rt.check_cores(&[0]).is_ok());
        assert_eq!(open.rt.housekeeping_among(&[0, 1]), [0, 1]);
        assert_eq!(cfg.rt.housekeeping_among(&[0, 1, 2]), [0, 9]);
        let pinned = Config::load(None, &[]).unwrap();
        assert_eq!(pinned.rt.housekeeping_among(&[0, 1, 2]), [0, 2]);
        assert_eq!(pinned.rt.housekeeping_among(&[1]), [1]);
    }

    #[test]
    fn a_gain_of_1e308_is_refused_with_its_range_and_printed_as_written() {
        // It passed validation once, and hung the theorem's conditions.
        let e = err(&["controller.kp=[1e308, 675.0, 675.0]"]);
        assert!(
            e.contains(
                "`controller.kp[0]` = 1e308: must be a finite number in [0, 100000000] 1/s^2"
            ),
            "{e}"
        );
        let e = err(&["model.stiction-velocity=1e-320"]);
        assert!(
            e.contains("= 1e-320: must be a finite number in [0.000001, 100] rad/s"),
            "{e}"
        );
        // -0.0 is 0: a gain of zero is allowed.
        assert!(Config::load(None, &["controller.eta=[-0.0, 4, 4]".into()]).is_ok());
    }

    #[test]
    fn every_bad_value_gets_its_own_clear_error() {
        for (set, needles) in BAD {
            let e = err(&[set]);
            for n in *needles {
                assert!(e.contains(n), "`{set}`: error lacks {n:?}: {e}");
            }
            assert!(!e.contains('\n'), "`{set}`: one error only: {e}");
        }
    }

    #[test]
    fn a_quic_endpoint_without_its_files_names_each_file_and_tls_is_refused() {
        let e = err(&["bridge.listen=[\"quic/0.0.0.0:7447\"]"]);
        assert!(err(&["bridge.listen=[\"tls/0.0.0.0:7447\"]"]).contains("use quic/"));
        for key in ["bridge.tls-ca", "bridge.tls-cert", "bridge.tls-key"] {
            assert!(e.contains(key), "{e}");
        }
        let ok = Config::load(
            None,
            &[
                "bridge.insecure=true".into(),
                "bridge.connect=[\"tcp/10.0.0.2:7447\"]".into(),
            ],
        )
        .unwrap();
        assert!(ok.bridge.check_reachable().is_ok());
        let e = Config::default()
            .bridge
            .check_reachable()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bridge.connect") && e.contains("at least one endpoint"),
            "{e}"
        );
    }

    #[test]
    fn every_key_has_a_bad_value_case() {
        let table: toml::Table = DEFAULT_TOML.parse().unwrap();
        for (section, keys) in &table {
            for key in keys.as_table().unwrap().keys() {
                let dotted = format!("{section}.{key}=");
                assert!(
                    BAD.iter().any(|(s, _)| s.starts_with(&dotted)),
                    "no bad-value case for {section}.{key}"
                );
            }
        }
    }
}
