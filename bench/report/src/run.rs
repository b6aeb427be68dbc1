//! The report of one real loop run (`bench run`, and the run inside every
//! lab cell and gate round), and the figures read from it.

use crate::files as report;
use crate::observer::ObserverStats;
use controller_report::ControllerReport;
use ilc::TrialMetrics;
use loop_core::Config;
use loop_platform::alloc_count::CycleAllocations;
use loop_platform::thread_counters::ThreadCounterReport;
use loop_stats::{Series, StoredHistogram};
use plant_report::PlantReport;
use serde::{Deserialize, Serialize};

/// `report.json` of `bench run`, of a robot of `N` joints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport<const N: usize = 3> {
    /// What produced it.
    pub command: String,
    /// Version of this program.
    pub version: String,
    /// `git describe` of the build that measured it.
    #[serde(default)]
    pub build: String,
    /// When the run started (Unix time, ms): `bench trend` orders by it.
    #[serde(default)]
    pub started_unix_ms: u64,
    /// The configuration used (every key).
    pub config: Config,
    /// Exit codes of plant and controller.
    pub exit_codes: ChildExits,
    /// Per-trial metrics (from the controller).
    pub trials: Vec<TrialMetrics<N>>,
    /// The plant's statistics.
    pub plant: Option<PlantReport>,
    /// The controller's statistics.
    pub controller: Option<ControllerReport<N>>,
    /// The observer's counts (None with --no-observer).
    pub observer: Option<ObserverStats>,
    /// Wall time of the run (s).
    pub wall_s: f64,
    /// The background load, when one ran (`--load`).
    #[serde(default)]
    pub load: Option<crate::load::LoadReport>,
    /// The run replayed offline with its own faults: must be identical.
    pub replay: Option<ReplayCheck>,
    /// Where, on what and by what it was measured.
    #[serde(default)]
    pub provenance: Option<crate::provenance::Provenance>,
    /// What `--break-us` traced.
    #[serde(default)]
    pub trace: Option<crate::trace::TraceOutcome>,
}

/// Result of replaying a run offline with the same faults (docs/design.md, "The cycle": the
/// trajectory depends only on the samples, never on when they arrived).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReplayCheck {
    /// Misses replayed (fallback applied at the same seqs).
    pub misses_replayed: usize,
    /// Controller skips replayed.
    pub skips_replayed: usize,
    /// Trials compared.
    pub trials_compared: usize,
    /// Every metric of every compared trial has the same bits.
    pub identical: bool,
    /// First difference, if any.
    pub first_difference: Option<String>,
}

/// Why a run cannot be replayed offline, or None when it can.
pub fn replay_blocker<const N: usize>(cfg: &Config, r: &RunReport<N>) -> Option<String> {
    let (Some(p), Some(c)) = (r.plant.as_ref(), r.controller.as_ref()) else {
        return Some("a process report is missing".into());
    };
    // A run until stopped ends by a signal: its completed trials are replayed.
    let until_stopped =
        cfg.task.trials == 0 && p.exit == loop_core::cycle::PlantExit::StoppedBySignal;
    Some(
        if p.exit != loop_core::cycle::PlantExit::Completed && !until_stopped {
            "the run did not complete".into()
        } else if r.trials.is_empty() {
            "no trial was reported".into()
        } else if p.restarts > 0 {
            format!("the plant restarted a trial {} time(s)", p.restarts)
        } else if c.first_trial != 1 {
            format!("the controller started at trial {}", c.first_trial)
        } else if p.missed_ticks_truncated || c.skipped_ticks_truncated {
            "more faults than the recorded lists hold".into()
        } else {
            return None;
        },
    )
}

/// Exit codes of the two children (None: killed by a signal).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChildExits {
    /// Plant.
    pub plant: Option<i32>,
    /// Controller.
    pub controller: Option<i32>,
}

/// All histograms of a run: plant's then controller's.
pub fn histograms<const N: usize>(r: &RunReport<N>) -> Vec<StoredHistogram> {
    let mut v = Vec::new();
    if let Some(p) = &r.plant {
        v.extend(p.histograms.iter().cloned());
    }
    if let Some(c) = &r.controller {
        v.extend(c.histograms.iter().cloned());
    }
    v
}

/// The latency histograms worth plotting on one latency axis (slack and
/// compute time have other scales): what `latency.png` shows.
pub fn latency_histograms<const N: usize>(r: &RunReport<N>) -> Vec<StoredHistogram> {
    histograms(r)
        .into_iter()
        .filter(|h| !h.is(Series::Slack) && !h.is(Series::ControllerCompute))
        .collect()
}

/// The timing summary printed after a run.
pub fn timing_summary<const N: usize>(r: &RunReport<N>) -> String {
    let mut s = report::histogram_table(&histograms(r), None);
    s.push_str(&counts_summary(r));
    s
}

/// The real-time pools' line: what reached the system allocator on the
/// real-time threads, and each pool's high-water mark.
pub fn pool_summary<const N: usize>(r: &RunReport<N>) -> String {
    let sides: Vec<(&str, &loop_platform::alloc_count::CycleAllocations)> = [
        r.plant.as_ref().map(|p| ("plant", &p.allocations)),
        r.controller
            .as_ref()
            .map(|c| ("controller", &c.allocations)),
    ]
    .into_iter()
    .flatten()
    .collect();
    if sides.is_empty() {
        return String::new();
    }
    let system: u64 = sides.iter().map(|(_, a)| a.system_count).sum();
    let pools: Vec<String> = sides
        .iter()
        .map(|(who, a)| {
            let mut t = format!(
                "{who} pool high-water {} B of {} KiB, served {}",
                a.pool.high_water_bytes,
                a.pool.bytes / 1024,
                a.pool.served
            );
            if a.pool.exhausted > 0 {
                t.push_str(&format!(
                    ", EXHAUSTED {} times (fell back to the system allocator)",
                    a.pool.exhausted
                ));
            }
            t
        })
        .collect();
    format!(
        "{system} allocations reached the system allocator on real-time threads ({})\n",
        pools.join("; ")
    )
}

/// The counts part of the summary: misses by cause, allocations, observer, replay.
pub fn counts_summary<const N: usize>(r: &RunReport<N>) -> String {
    let mut s = String::new();
    if let Some(p) = &r.plant {
        let c = &p.misses_by_cause;
        s.push_str(&format!(
            "trial ticks {}: answered {}, missed {} (plant woke late {}, controller woke late {}, controller computed late {}, delivery late {}, unanswered {}, rejected torque {}); late answers discarded {}\n",
            p.trial_ticks, p.answered, p.missed, c.plant_woke_late, c.controller_woke_late, c.controller_computed_late, c.delivery_late, c.unanswered, c.rejected_torque, p.stale_torques
        ));
        s.push_str(&format!(
            "allocations in real-time cycles: plant {} by project code, {} inside iceoryx2 ({} B) over {} cycles",
            p.allocations.project_count, p.allocations.ipc_count, p.allocations.ipc_bytes, p.allocations.cycles
        ));
    }
    if let Some(c) = &r.controller {
        s.push_str(&format!(
            "; controller {} by project code, {} inside iceoryx2 ({} B) over {} cycles\n",
            c.allocations.project_count,
            c.allocations.ipc_count,
            c.allocations.ipc_bytes,
            c.allocations.cycles
        ));
    }
    s.push_str(&pool_summary(r));
    if let Some(c) = &r.controller {
        s.push_str(&format!(
            "controller: wait {}, answered {}, skipped {}, saturated at plant.torque-limit {}; learning memories copied on the real-time thread {} (received {})\n",
            c.wait.name(),
            c.answered,
            c.skipped,
            c.saturated,
            c.memory_copies_on_rt_thread,
            c.memories_received
        ));
    }
    if let Some(o) = &r.observer {
        s.push_str(&format!(
            "observer: logged {} states and {} torques, lost {} and {}\n",
            o.states_logged, o.torques_logged, o.states_lost, o.torques_lost
        ));
    }
    match &r.replay {
        Some(rc) if rc.identical => s.push_str(&format!(
            "offline replay with the same faults ({} misses, {} skips): identical to the last bit over {} trials\n",
            rc.misses_replayed, rc.skips_replayed, rc.trials_compared
        )),
        Some(rc) => s.push_str(&format!(
            "offline replay DIFFERS: {}\n",
            rc.first_difference.clone().unwrap_or_default()
        )),
        None => s.push_str(&format!(
            "offline replay: not possible ({})\n",
            replay_blocker(&r.config, r).unwrap_or_else(|| "not attempted".into())
        )),
    }
    s
}

/// plant or controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Process {
    /// The plant process.
    Plant,
    /// The controller process.
    Controller,
}

impl Process {
    /// Both, in report order.
    pub const ALL: [Process; 2] = [Process::Plant, Process::Controller];

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Plant => "plant",
            Self::Controller => "controller",
        }
    }
}

/// The hygiene and allocation figures of `p`'s real-time thread, if its report is there.
pub fn hygiene_of<const N: usize>(
    r: &RunReport<N>,
    p: Process,
) -> Option<(&ThreadCounterReport, &CycleAllocations)> {
    match p {
        Process::Plant => r.plant.as_ref().map(|x| (&x.hygiene, &x.allocations)),
        Process::Controller => r.controller.as_ref().map(|x| (&x.hygiene, &x.allocations)),
    }
}
