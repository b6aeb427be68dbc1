//! `bench scale`'s report: every cell of the sweep, the headroom verdict
//! per row, and the offline learning check per rate.

use crate::jitter::Placement;
use crate::provenance::Provenance;
use loop_core::config::WaitStrategy;
use loop_core::cycle::MissCauses;
use loop_core::Config;
use serde::{Deserialize, Serialize};

/// Which sweep a cell belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sweep {
    /// One loop at a rate.
    Rate,
    /// Several loops side by side at one rate.
    Loops,
}

/// CPU time of one real-time thread per tick, from `getrusage(RUSAGE_THREAD)`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CpuPerTick {
    /// User-mode time per tick (ns).
    pub user_ns: f64,
    /// Kernel time per tick (ns).
    pub system_ns: f64,
}

impl CpuPerTick {
    /// User plus kernel time per tick (ns).
    pub fn total_ns(&self) -> f64 {
        self.user_ns + self.system_ns
    }
}

/// The same cell's floor: an empty absolute-sleep loop at the cell's rate,
/// core and priority (`bench floor`), run just before the loop.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct FloorFigures {
    /// Ticks it ran.
    pub ticks: u64,
    /// Its thread's CPU time per tick: what waking up once per period costs.
    pub cpu: CpuPerTick,
    /// Its wake latency p99 (ns).
    pub wake_p99_ns: u64,
    /// Its wakes later than the loop's deadline: stalls the platform shows
    /// with no loop at all.
    pub wakes_past_deadline: u64,
}

/// What one cell measured, over all its loops.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CellFigures {
    /// Loops whose plant and controller both exited 0.
    pub loops_completed: u32,
    /// Trial ticks the plants ran, all loops.
    pub ticks: u64,
    /// The plant's real-time thread.
    pub plant_cpu: CpuPerTick,
    /// The controller's real-time thread.
    pub controller_cpu: CpuPerTick,
    /// System calls per tick, plant (None: no tracepoint counter).
    pub plant_syscalls_per_tick: Option<f64>,
    /// System calls per tick, controller.
    pub controller_syscalls_per_tick: Option<f64>,
    /// Context switches (voluntary + involuntary) per tick, plant.
    pub plant_switches_per_tick: f64,
    /// Context switches per tick, controller.
    pub controller_switches_per_tick: f64,
    /// State-to-torque latency p50 (ns).
    pub s2t_p50_ns: u64,
    /// State-to-torque latency p99 (ns).
    pub s2t_p99_ns: u64,
    /// State-to-torque latency p99.9 (ns).
    pub s2t_p999_ns: u64,
    /// Plant wake latency p99 (ns).
    pub plant_wake_p99_ns: u64,
    /// Slack at the 0.1th percentile: the thinnest margin but one in a
    /// thousand (ns; answered ticks).
    pub slack_p001_ns: u64,
    /// Deadline misses by cause, all loops.
    pub misses: MissCauses,
    /// Misses the controller or the transport caused (all but the plant's own late wakes).
    pub loop_caused_misses: u64,
    /// Every loop's real-time run equals its offline replay.
    pub replay_identical: bool,
}

/// Where one loop of a cell ran.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoopSeat {
    /// Its iceoryx2 service prefix.
    pub prefix: String,
    /// The plant's core.
    pub plant_cpu: i32,
    /// The controller's core.
    pub controller_cpu: i32,
    /// Its folder, relative to the sweep's.
    pub dir: String,
}

/// One cell of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScaleCell {
    /// The sweep it belongs to.
    pub sweep: Sweep,
    /// Loop rate (Hz).
    pub rate_hz: u64,
    /// Controller wait strategy.
    pub wait: WaitStrategy,
    /// Placement of each loop's two processes.
    pub placement: Placement,
    /// Loops side by side.
    pub loops: u32,
    /// Period (us).
    pub period_us: u64,
    /// Deadline after the tick (us).
    pub deadline_us: u64,
    /// The hybrid wait's lead (us).
    pub hybrid_early_us: u64,
    /// Trials each loop ran.
    pub trials: u32,
    /// The loops.
    pub seats: Vec<LoopSeat>,
    /// The floor measured just before the loop (None: `--floor-seconds 0`).
    pub floor: Option<FloorFigures>,
    /// What it measured.
    pub figures: CellFigures,
    /// Files that could not be written, processes that failed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub problems: Vec<String>,
}

impl ScaleCell {
    /// The value this cell has on its sweep's axis.
    pub fn axis_value(&self) -> u64 {
        match self.sweep {
            Sweep::Rate => self.rate_hz,
            Sweep::Loops => self.loops as u64,
        }
    }

    /// Every loop completed and no miss came from the controller or the transport.
    pub fn passes(&self) -> bool {
        self.figures.loops_completed == self.loops && self.figures.loop_caused_misses == 0
    }
}

/// The headroom of one row (a sweep at one wait strategy and placement).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// The sweep.
    pub sweep: Sweep,
    /// Wait strategy of the row.
    pub wait: WaitStrategy,
    /// Placement of the row.
    pub placement: Placement,
    /// The highest value (rate in Hz, or loops) at which it and every lower
    /// value passed; None when the lowest failed.
    pub headroom: Option<u64>,
    /// The lowest value that failed, when one did.
    pub first_failure: Option<u64>,
    /// Misses from the plant's own late wakes over the row (VM stalls), named apart.
    pub plant_late_wakes: u64,
    /// The row's floors' wakes past the deadline: the stalls of the platform alone.
    pub floor_wakes_past_deadline: u64,
    /// The verdict in words.
    pub text: String,
}

/// The offline learning check at one rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OfflineAtRate {
    /// Loop rate (Hz).
    pub rate_hz: u64,
    /// Trials run (paper mode).
    pub trials: u32,
    /// Trial 1's max |e| per joint (rad).
    pub first_max_abs_e: [f64; 3],
    /// The last trial's max |e| per joint (rad).
    pub last_max_abs_e: [f64; 3],
    /// The last trial's max |e| over the reference rate's, per joint.
    pub last_over_reference: [f64; 3],
    /// Every joint's last max |e| is below a fifth of its first.
    pub converged: bool,
    /// Condition 1 (model reading) holds.
    pub condition1_holds: bool,
    /// Condition 2 holds.
    pub condition2_holds: bool,
    /// The paper law's largest trial-to-trial gain, and where (Hz).
    pub paper_peak_gain: f64,
    /// Where the paper law's gain peaks (Hz).
    pub paper_peak_hz: f64,
    /// The paper law's gain at this rate's Nyquist frequency.
    pub paper_at_nyquist: f64,
}

/// `report.json` of `bench scale`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScaleReport {
    /// What produced it.
    pub command: String,
    /// Version of the harness.
    pub version: String,
    /// Build (git describe).
    pub build: String,
    /// Machine and kernel.
    pub provenance: Option<Provenance>,
    /// The configuration every cell was resampled from.
    pub config: Config,
    /// Every cell, rate sweep first.
    pub cells: Vec<ScaleCell>,
    /// One per row.
    pub verdicts: Vec<Verdict>,
    /// The offline learning check per rate.
    pub offline: Vec<OfflineAtRate>,
    /// Wall time of the whole sweep (s).
    pub wall_s: f64,
}
