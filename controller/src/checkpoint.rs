//! The learning checkpoint: the memory S after a completed trial, with a
//! format version, a checksum and the configuration it was learned under.
//!
//! Version 2 adds the learning supervisor's state and the memory of its
//! best trial (robust mode), so a resume restores both memories; version 1
//! files (paper mode, no supervisor) are still read.
//!
//! Written atomically (temporary file, fsync, rename, fsync of the folder),
//! so a crash never leaves a half-written checkpoint. Loading refuses, with
//! the reason and how to start fresh, anything truncated, corrupted, of
//! another format version or learned under another configuration.

use arm::ModelConfig;
use ilc::learning::SupervisorState;
use loop_core::config::{ControllerConfig, LearningMode, TaskConfig, TrajectoryConfig};
use loop_core::digest::fnv1a64;
use loop_core::Config;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Format name in every checkpoint file.
pub const FORMAT: &str = "puma-ilc-checkpoint";
/// Format version; bump on any change of [`Payload`].
pub const VERSION: u32 = 2;

/// The parts of the configuration that learning depends on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnedUnder {
    /// Control period (us).
    pub period_us: u64,
    /// Trial length (s).
    pub trial_seconds: f64,
    /// Desired trajectory.
    pub trajectory: TrajectoryConfig,
    /// Plant physics.
    pub model: ModelConfig,
    /// Gains: eta, kv, kp, alpha.
    pub gains: [Vec<f64>; 4],
    /// The learning law and its filter: `paper`, or `robust order cutoff forgetting`.
    #[serde(default = "paper_law")]
    pub learning: String,
}

fn paper_law() -> String {
    LearningMode::Paper.name().into()
}

/// The learning law's identity (the supervisor's thresholds do not change
/// what a memory means, so they may change across a resume).
fn learning_law(c: &ControllerConfig) -> String {
    match c.learning {
        LearningMode::Paper => paper_law(),
        LearningMode::Robust => format!(
            "robust order {} cutoff {:?} Hz forgetting {:?}",
            c.q_filter_order, c.q_filter_cutoff_hz, c.forgetting
        ),
    }
}

impl LearnedUnder {
    /// From a configuration.
    pub fn of(cfg: &Config) -> Self {
        let c: &ControllerConfig = &cfg.controller;
        let t: &TaskConfig = &cfg.task;
        LearnedUnder {
            period_us: t.period_us,
            trial_seconds: t.trial_seconds,
            trajectory: cfg.trajectory.clone(),
            model: cfg.model.clone(),
            gains: [c.eta.to_vec(), c.kv.to_vec(), c.kp.to_vec(), vec![c.alpha]],
            learning: learning_law(c),
        }
    }

    /// Human list of differences with another (empty when equal).
    pub fn differences(&self, other: &LearnedUnder) -> Vec<String> {
        let mut d = Vec::new();
        let mut cmp = |what: &str, a: String, b: String| {
            if a != b {
                d.push(format!("{what}: checkpoint has {a}, this run has {b}"));
            }
        };
        cmp(
            "task.period-us",
            self.period_us.to_string(),
            other.period_us.to_string(),
        );
        cmp(
            "task.trial-seconds",
            format!("{:?}", self.trial_seconds),
            format!("{:?}", other.trial_seconds),
        );
        cmp(
            "trajectory",
            format!("{:?}", self.trajectory),
            format!("{:?}", other.trajectory),
        );
        cmp(
            "model",
            format!("{:?}", self.model),
            format!("{:?}", other.model),
        );
        let names = [
            "controller.eta",
            "controller.kv",
            "controller.kp",
            "controller.alpha",
        ];
        cmp(
            "controller.learning (and its filter)",
            self.learning.clone(),
            other.learning.clone(),
        );
        for (i, n) in names.iter().enumerate() {
            cmp(
                n,
                format!("{:?}", self.gains[i]),
                format!("{:?}", other.gains[i]),
            );
        }
        d
    }
}

/// What a checkpoint of an arm of `N` joints holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Payload<const N: usize = 3> {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`] when written by this build.
    pub version: u32,
    /// Trials completed; learning resumes at `completed_trials + 1`.
    pub completed_trials: u32,
    /// The configuration it was learned under.
    pub learned_under: LearnedUnder,
    /// S(t): the memory the next trial runs with, one N-vector per tick
    /// (paper mode: the sum of z over the completed trials).
    #[serde(with = "loop_core::serde_array::rows")]
    pub sums: Vec<[f64; N]>,
    /// The learning supervisor's state (robust mode).
    #[serde(default)]
    pub supervisor: SupervisorState<N>,
    /// The memory of the supervisor's best trial (robust mode, once it has one).
    #[serde(default, with = "loop_core::serde_array::rows::optional")]
    pub best_sums: Option<Vec<[f64; N]>>,
}

impl<const N: usize> Payload<N> {
    /// Adds the supervisor's state and, when it has a best trial, its memory.
    pub fn with_supervisor(mut self, state: SupervisorState<N>, best: Option<&[[f64; N]]>) -> Self {
        self.best_sums = state.best.and(best).map(<[_]>::to_vec);
        self.supervisor = state;
        self
    }
}

#[derive(Serialize, Deserialize)]
struct File<const N: usize> {
    checksum: String,
    payload: Payload<N>,
}

/// Version 1's payload, as it was written (its checksum covers exactly this).
#[derive(Serialize, Deserialize)]
struct PayloadV1 {
    format: String,
    version: u32,
    completed_trials: u32,
    learned_under: LearnedUnderV1,
    sums: Vec<[f64; 3]>,
}

#[derive(Serialize, Deserialize)]
struct LearnedUnderV1 {
    period_us: u64,
    trial_seconds: f64,
    trajectory: TrajectoryConfig,
    model: ModelConfig,
    gains: [Vec<f64>; 4],
}

#[derive(Serialize, Deserialize)]
struct FileV1 {
    checksum: String,
    payload: PayloadV1,
}

/// Reads a version 1 file: checks its own checksum, then lifts it to the
/// current payload (paper law, no supervisor). Version 1 held 3 joints.
fn lift_v1<const N: usize>(v: serde_json::Value) -> Result<File<N>, String> {
    let f: FileV1 =
        serde_json::from_value(v).map_err(|e| format!("its content is malformed: {e}"))?;
    let sum = format!(
        "fnv1a64:{:016x}",
        fnv1a64(&serde_json::to_vec(&f.payload).expect("payload serializes"))
    );
    if sum != f.checksum {
        return Err(format!(
            "its checksum does not match (stored {}, computed {sum}): the file is corrupted",
            f.checksum
        ));
    }
    let p = f.payload;
    let sums = p
        .sums
        .iter()
        .map(|r| <[f64; N]>::try_from(&r[..]))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| {
            format!("it is of version 1, which holds 3 joints per tick; this run has {N}")
        })?;
    let payload = Payload {
        format: p.format,
        version: VERSION,
        completed_trials: p.completed_trials,
        learned_under: LearnedUnder {
            period_us: p.learned_under.period_us,
            trial_seconds: p.learned_under.trial_seconds,
            trajectory: p.learned_under.trajectory,
            model: p.learned_under.model,
            gains: p.learned_under.gains,
            learning: paper_law(),
        },
        sums,
        supervisor: SupervisorState::default(),
        best_sums: None,
    };
    Ok(File {
        checksum: checksum(&payload),
        payload,
    })
}

/// Why a checkpoint was refused.
#[derive(Debug, thiserror::Error)]
#[error(
    "checkpoint {path} refused: {why}. To start fresh, delete or move it, or run without --resume"
)]
pub struct CheckpointError {
    /// The file.
    pub path: PathBuf,
    /// The reason.
    pub why: String,
}

fn checksum<const N: usize>(p: &Payload<N>) -> String {
    format!(
        "fnv1a64:{:016x}",
        fnv1a64(&serde_json::to_vec(p).expect("payload serializes"))
    )
}

/// Builds the payload for a memory after `completed_trials` trials.
pub fn payload<const N: usize>(
    cfg: &Config,
    completed_trials: u32,
    sums: &[[f64; N]],
) -> Payload<N> {
    Payload {
        format: FORMAT.into(),
        version: VERSION,
        completed_trials,
        learned_under: LearnedUnder::of(cfg),
        sums: sums.to_vec(),
        supervisor: SupervisorState::default(),
        best_sums: None,
    }
}

/// Writes a checkpoint atomically.
pub fn save<const N: usize>(path: &Path, p: &Payload<N>) -> std::io::Result<()> {
    let file = File {
        checksum: checksum(p),
        payload: p.clone(),
    };
    let bytes = serde_json::to_vec(&file).map_err(std::io::Error::other)?;
    loop_platform::fsutil::write_atomic(path, &bytes)
}

/// Loads and checks a checkpoint against the configuration of this run.
pub fn load<const N: usize>(path: &Path, cfg: &Config) -> Result<Payload<N>, CheckpointError> {
    let refuse = |why: String| CheckpointError {
        path: path.to_path_buf(),
        why,
    };
    let bytes = std::fs::read(path).map_err(|e| {
        refuse(format!(
            "cannot read it: {}",
            loop_platform::fsutil::io_reason(path, &e)
        ))
    })?;
    let v: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| {
        refuse(format!(
            "it is not valid JSON (truncated or corrupted): {e}"
        ))
    })?;
    let format = v
        .pointer("/payload/format")
        .and_then(|x| x.as_str())
        .unwrap_or("");
    if format != FORMAT {
        return Err(refuse(format!(
            "it is not a {FORMAT} file (format {format:?})"
        )));
    }
    let version = v
        .pointer("/payload/version")
        .and_then(|x| x.as_u64())
        .unwrap_or(0);
    let joints = v
        .pointer("/payload/sums/0")
        .and_then(|row| row.as_array())
        .map(|row| row.len());
    if let Some(j) = joints.filter(|&j| version == 2 && j != N) {
        return Err(refuse(format!(
            "it holds {j} joints per tick, this run has {N}: it was learned on another robot"
        )));
    }
    let file: File<N> = match version {
        1 => lift_v1(v).map_err(refuse)?,
        2 => serde_json::from_value(v)
            .map_err(|e| refuse(format!("its content is malformed: {e}")))?,
        _ => {
            return Err(refuse(format!(
                "it has format version {version}, this build reads versions 1 and {VERSION}"
            )))
        }
    };
    if checksum(&file.payload) != file.checksum {
        return Err(refuse(format!(
            "its checksum does not match (stored {}, computed {}): the file is corrupted",
            file.checksum,
            checksum(&file.payload)
        )));
    }
    let mine = LearnedUnder::of(cfg);
    let diffs = file.payload.learned_under.differences(&mine);
    if !diffs.is_empty() {
        return Err(refuse(format!(
            "it was learned under another configuration ({})",
            diffs.join("; ")
        )));
    }
    if file.payload.sums.len() != cfg.ticks_per_trial() {
        return Err(refuse(format!(
            "it holds {} ticks per trial, this run has {}",
            file.payload.sums.len(),
            cfg.ticks_per_trial()
        )));
    }
    let best = file.payload.best_sums.as_deref().unwrap_or_default();
    if !best.is_empty() && best.len() != cfg.ticks_per_trial() {
        return Err(refuse(format!(
            "its best memory holds {} ticks per trial, this run has {}",
            best.len(),
            cfg.ticks_per_trial()
        )));
    }
    if file
        .payload
        .sums
        .iter()
        .chain(best)
        .flatten()
        .any(|x| !x.is_finite())
    {
        return Err(refuse("it holds non-finite values".into()));
    }
    Ok(file.payload)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Config {
        let mut c = Config::default();
        c.task.trial_seconds = 0.01;
        c
    }

    fn tmp(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("ckpt-{}-{name}.json", std::process::id()))
    }

    fn sums(n: usize) -> Vec<[f64; 3]> {
        (0..n)
            .map(|i| [i as f64 * 0.1, -(i as f64) / 3.0, 1e-300])
            .collect()
    }

    /// A seven-joint memory (and its supervisor's best) comes back to the
    /// bit; a seven-joint run refuses a three-joint file, naming both counts.
    #[test]
    fn seven_joints_round_trip_and_another_joint_count_is_refused() {
        let c = cfg();
        let n = c.ticks_per_trial();
        let seven: Vec<[f64; 7]> = (0..n).map(|i| [i as f64 / 7.0; 7]).collect();
        let best = SupervisorState::<7> {
            best: Some(ilc::learning::BestTrial {
                trial: 1,
                max_abs_e: [0.5; 7],
            }),
            worse_in_a_row: 2,
        };
        let p = payload(&c, 2, &seven).with_supervisor(best, Some(&seven));
        let path = tmp("seven");
        save(&path, &p).unwrap();
        assert_eq!(load::<7>(&path, &c).unwrap(), p);
        save(&path, &payload(&c, 2, &sums(n))).unwrap();
        let e = load::<7>(&path, &c).unwrap_err().to_string();
        assert!(
            e.contains("it holds 3 joints per tick, this run has 7"),
            "{e}"
        );
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn roundtrip_is_exact() {
        let c = cfg();
        let p = payload(&c, 2, &sums(c.ticks_per_trial()));
        let path = tmp("ok");
        save(&path, &p).unwrap();
        assert_eq!(load(&path, &c).unwrap(), p);
        assert!(
            !path.with_extension("json.tmp").exists(),
            "no temporary left"
        );
    }

    #[test]
    fn truncated_corrupted_other_version_other_config_are_refused() {
        let c = cfg();
        let p = payload(&c, 2, &sums(c.ticks_per_trial()));
        let path = tmp("bad");
        save(&path, &p).unwrap();
        let good = std::fs::read(&path).unwrap();
        let check = |bytes: &[u8], cfg: &Config, needle: &str| {
            std::fs::write(&path, bytes).unwrap();
            let e = load::<3>(&path, cfg).unwrap_err().to_string();
            assert!(
                e.contains(needle) && e.contains("To start fresh"),
                "{needle}: {e}"
            );
        };
        check(&good[..good.len() / 2], &c, "truncated or corrupted");
        let text = String::from_utf8(good.clone()).unwrap();
        // Flip one digit of the memory: valid JSON, wrong checksum.
        let i = text.find("0.1").unwrap();
        let corrupted = format!("{}0.2{}", &text[..i], &text[i + 3..]);
        check(corrupted.as_bytes(), &c, "checksum does not match");
        check(
            text.replace("\"version\":2", "\"version\":7").as_bytes(),
            &c,
            "format version 7",
        );
        check(br#"{"hello": 1}"#, &c, "not a puma-ilc-checkpoint file");
        let mut other = c.clone();
        other.controller.kv = [30.0; 3].into();
        check(
            &good,
            &other,
            "controller.kv: checkpoint has [27.0, 27.0, 27.0], this run has [30.0, 30.0, 30.0]",
        );
        let mut longer = c.clone();
        longer.task.trial_seconds = 0.02;
        check(&good, &longer, "task.trial-seconds");
        assert!(load::<3>(Path::new("/nonexistent/ck.json"), &c)
            .unwrap_err()
            .to_string()
            .contains("cannot read"));
    }
}
