//! `side.json`: one side of an A/B gate round, summarised.

use crate::run::{self, ChildExits, Process, RunReport};
use anyhow::Context;
use loop_stats::Series;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Version of the `side.json` layout; a base that writes another is refused.
pub const SIDE_SCHEMA: u32 = 1;

/// The file a side writes into its output folder.
pub const SIDE_FILE: &str = "side.json";

/// One percentile set of one of the loop's histograms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct SideFigure {
    /// The histogram's name (`loop_stats::Series`).
    pub name: String,
    /// Samples.
    pub count: u64,
    /// Median (ns).
    pub p50_ns: u64,
    /// 99th percentile (ns).
    pub p99_ns: u64,
    /// 99.9th percentile (ns).
    pub p999_ns: u64,
}

/// One real-time thread's hygiene over its counted cycles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct SideHygiene {
    /// Which process.
    pub process: Process,
    /// Cycles counted after the warm-up.
    pub cycles: u64,
    /// Allocations by the project's own code in those cycles.
    pub project_allocations: u64,
    /// Allocations inside iceoryx2 per cycle.
    #[serde(deserialize_with = "crate::nan_when_null")]
    pub ipc_allocations_per_cycle: f64,
    /// Every system call per cycle (None: no tracepoint counter, or no
    /// cycle counted).
    pub syscalls_per_cycle: Option<f64>,
    /// Read- and write-family system calls per cycle.
    #[serde(deserialize_with = "crate::nan_when_null")]
    pub read_write_syscalls_per_cycle: f64,
    /// Voluntary context switches per cycle.
    #[serde(deserialize_with = "crate::nan_when_null")]
    pub voluntary_switches_per_cycle: f64,
    /// Involuntary context switches per cycle.
    #[serde(deserialize_with = "crate::nan_when_null")]
    pub involuntary_switches_per_cycle: f64,
    /// Minor and major page faults in the counted cycles.
    pub page_faults: u64,
}

/// What the round's run came to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct SideOutcome {
    /// Exit codes of plant and controller.
    pub exit_codes: ChildExits,
    /// Identical to its offline replay (None: not replayable).
    pub replay_identical: Option<bool>,
    /// Why it could not be replayed, or where it differed.
    pub replay_note: Option<String>,
    /// Misses blamed on the controller's compute.
    pub compute_misses: u64,
    /// All misses.
    pub misses: u64,
    /// Restarted trials (a VM stall can cause one).
    pub restarts: u32,
}

/// `side.json`: one side's run, summarised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct SideReport {
    /// Layout version ([`SIDE_SCHEMA`]).
    pub schema: u32,
    /// `git describe` of the build that ran.
    pub build: String,
    /// The plant's core.
    pub plant_cpu: usize,
    /// The controller's core.
    pub controller_cpu: usize,
    /// Percentiles of the loop's histograms.
    pub figures: Vec<SideFigure>,
    /// Both real-time threads' hygiene.
    pub hygiene: Vec<SideHygiene>,
    /// Exit codes, replay, misses.
    pub outcome: SideOutcome,
}

impl SideReport {
    /// The figure of `series`, if the run recorded it.
    pub fn figure(&self, series: Series) -> Option<&SideFigure> {
        self.figures.iter().find(|f| f.name == series.name())
    }

    /// The hygiene of `p`, if its report arrived.
    pub fn hygiene_of(&self, p: Process) -> Option<&SideHygiene> {
        self.hygiene.iter().find(|h| h.process == p)
    }

    /// Summarises a loop run.
    pub fn of<const N: usize>(r: &RunReport<N>, plant_cpu: usize, controller_cpu: usize) -> Self {
        let figures = run::histograms(r)
            .iter()
            .map(|h| SideFigure {
                name: h.name.clone(),
                count: h.summary.count,
                p50_ns: h.summary.p50_ns,
                p99_ns: h.summary.p99_ns,
                p999_ns: h.summary.p999_ns,
            })
            .collect();
        let hygiene = Process::ALL
            .iter()
            .filter_map(|&p| side_hygiene(r, p))
            .collect();
        let plant = r.plant.as_ref();
        SideReport {
            schema: SIDE_SCHEMA,
            build: crate::provenance::GIT_DESCRIBE.into(),
            plant_cpu,
            controller_cpu,
            figures,
            hygiene,
            outcome: SideOutcome {
                exit_codes: r.exit_codes,
                replay_identical: r.replay.as_ref().map(|x| x.identical),
                replay_note: match &r.replay {
                    Some(x) => x.first_difference.clone(),
                    None => run::replay_blocker(&r.config, r),
                },
                compute_misses: plant.map_or(0, |p| p.misses_by_cause.controller_computed_late),
                misses: plant.map_or(0, |p| p.missed),
                restarts: plant.map_or(0, |p| p.restarts),
            },
        }
    }
}

fn side_hygiene<const N: usize>(r: &RunReport<N>, p: Process) -> Option<SideHygiene> {
    let (h, a) = crate::run::hygiene_of(r, p)?;
    let per_alloc_cycle = |n: u64| {
        if a.cycles == 0 {
            f64::NAN
        } else {
            n as f64 / a.cycles as f64
        }
    };
    let per = |n: u64| {
        if h.cycles == 0 {
            f64::NAN
        } else {
            h.per_cycle(n)
        }
    };
    let c = &h.counts;
    let tracepoint =
        h.syscall_counter == loop_platform::thread_counters::SyscallCounter::Tracepoint;
    Some(SideHygiene {
        process: p,
        cycles: h.cycles,
        project_allocations: a.project_count,
        ipc_allocations_per_cycle: per_alloc_cycle(a.ipc_count),
        syscalls_per_cycle: c.syscalls.filter(|_| tracepoint).map(per),
        read_write_syscalls_per_cycle: per(
            c.read_syscalls.unwrap_or(0) + c.write_syscalls.unwrap_or(0)
        ),
        voluntary_switches_per_cycle: per(c.voluntary_switches),
        involuntary_switches_per_cycle: per(c.involuntary_switches),
        page_faults: c.minor_faults + c.major_faults,
    })
}

/// Reads a side's `side.json`; another layout version is an error that names it.
pub fn read_side(dir: &Path) -> anyhow::Result<SideReport> {
    let path = dir.join(SIDE_FILE);
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    #[derive(Deserialize)]
    struct Version {
        schema: u32,
    }
    let v: Version = serde_json::from_slice(&bytes)
        .with_context(|| format!("{} is not a side report", path.display()))?;
    anyhow::ensure!(
        v.schema == SIDE_SCHEMA,
        "{} has side-report layout {}, this build reads {SIDE_SCHEMA}",
        path.display(),
        v.schema
    );
    serde_json::from_slice(&bytes).with_context(|| format!("{} is damaged", path.display()))
}
