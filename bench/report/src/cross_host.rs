//! `bench cross-host`'s report (`cross-host.json`): the loop on two
//! network namespaces joined by a private link, beside the network's floor
//! measured in the same run (docs/cross-host.md).

use loop_stats::bridge_report::{BridgeReport, BridgeSide, FloorReport};
use loop_stats::Summary;
use serde::{Deserialize, Serialize};

/// The goal: the cross-host state-to-torque p50 at most this many times the
/// zenoh floor's p50 plus the local iceoryx2 round trip's.
pub const GOAL_P50_RATIO: f64 = 1.2;

/// One "host": a network and mount namespace with its own /dev/shm and
/// iceoryx2 root, and its end of the link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostInfo {
    /// `plant` or `controller`.
    pub name: String,
    /// Its address on the link.
    pub address: String,
    /// Its end of the veth pair.
    pub device: String,
}

/// The link taken down mid-run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkOutage {
    /// Seconds after the run started.
    pub at_s: f64,
    /// How long it was down (ms, as asked).
    pub ms: u64,
    /// How long it was down (ms, measured between the two `ip` calls).
    pub measured_ms: f64,
}

/// A controller-side bridge whose certificate the plant's side refused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Refusal {
    /// The refused bridge's exit code.
    pub exit_code: Option<i32>,
    /// Its error line.
    pub message: String,
    /// Contract queries the plant's side answered (0: nothing got through).
    pub contract_queries: u64,
}

/// What one loop of `--loops` cost, per tick of its run (ns of CPU):
/// its plant's and controller's real-time threads (their hygiene counters,
/// as `bench scale` gives them) and each bridge process, whole, over its
/// life (zenoh's threads and its start-up included).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct LoopCpu {
    /// The plant's real-time thread.
    pub plant_ns: f64,
    /// The controller's real-time thread.
    pub controller_ns: f64,
    /// The plant-side bridge process.
    pub plant_side_bridge_ns: f64,
    /// The controller-side bridge process.
    pub controller_side_bridge_ns: f64,
}

/// One loop of a run: its prefixes, how it ended, and what it cost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopFigures {
    /// Its zenoh key prefix (`bridge.key-prefix`).
    pub key_prefix: String,
    /// Its iceoryx2 services prefix on both hosts.
    pub services_prefix: String,
    /// Its run's folder.
    pub run_dir: String,
    /// `bench run`'s exit code.
    pub run_exit: Option<i32>,
    /// The run equals its offline replay (None: not replayed).
    pub replay_identical: Option<bool>,
    /// The plant's trial ticks, answered and missed.
    pub trial_ticks: u64,
    /// Ticks answered in time.
    pub answered: u64,
    /// Ticks missed.
    pub missed: u64,
    /// Torques the plant refused (another seq, trial or loop).
    pub rejected_torques: u64,
    /// State-to-torque, the plant's clock (ns).
    pub state_to_torque: Option<Summary>,
    /// Both bridges' exit codes (plant side first).
    pub bridge_exits: Vec<Option<i32>>,
    /// Both bridges' state keys (plant side first).
    pub state_keys: Vec<String>,
    /// States each bridge forwarded (plant side out, controller side in).
    pub states_forwarded: Vec<u64>,
    /// Contract queries the plant side answered.
    pub contract_queries: u64,
    /// CPU per tick.
    pub cpu_per_tick: LoopCpu,
}

/// The zenoh router of `--router`, on a third host.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RouterReport {
    /// The endpoints it listened on (one on each host's link).
    pub endpoints: Vec<String>,
    /// Times it was started (2 after a kill and restart).
    pub starts: u32,
    /// Its exit codes, in order (None: killed).
    pub exits: Vec<Option<i32>>,
}

/// The outside zenoh client `bench cross-host --reader` ran on the
/// controller's host.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReaderRun {
    /// The program and the arguments the lab gave it.
    pub command: Vec<String>,
    /// Its exit code (None: killed, or it did not stop in time).
    pub exit_code: Option<i32>,
    /// The JSON lines it wrote (one decoded snapshot each).
    pub output: String,
    /// The end of its standard error.
    pub stderr: String,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CrossHostReport {
    /// The hosts (plant's, controller's, and the router's with `--router`).
    pub hosts: Vec<HostInfo>,
    /// The bridges' zenoh mode: `peer` (they meet directly) or `client`
    /// (through the router).
    #[serde(default)]
    pub mode: String,
    /// The router, with `--router`.
    #[serde(default)]
    pub router: Option<RouterReport>,
    /// The router killed and started again, when asked.
    #[serde(default)]
    pub router_outage: Option<LinkOutage>,
    /// Mutual TLS on the link (false: `bridge.insecure`).
    pub tls: bool,
    /// The zenoh ping-pong between the same hosts.
    pub floor: Option<FloorReport>,
    /// The iceoryx2 ping-pong on one host (the loop's services and ports).
    pub local_round_trip: Option<Summary>,
    /// The loop's state-to-torque latency, plant's clock (ns).
    pub state_to_torque: Option<Summary>,
    /// State-to-torque p50 / (zenoh floor p50 + local round trip p50).
    pub p50_over_floor: Option<f64>,
    /// [`GOAL_P50_RATIO`].
    pub goal_p50_ratio: f64,
    /// `bench run`'s exit code on the plant's host.
    pub run_exit: Option<i32>,
    /// The run's folder (its `report.json`).
    pub run_dir: String,
    /// The outage, when one was asked for.
    pub link_outage: Option<LinkOutage>,
    /// `bench watch --once --json` on the controller's host, mid-run.
    pub watch: Option<serde_json::Value>,
    /// Both bridges' reports (plant side first).
    pub bridges: Vec<BridgeReport>,
    /// Both bridges' exit codes (plant side first; None: killed).
    pub bridge_exits: Vec<Option<i32>>,
    /// The refused bridge, in the bad-certificate check.
    pub refusal: Option<Refusal>,
    /// Each bridge's forwarding threads' allocations that reached the
    /// system allocator, per sample of its loop streams (state and torque)
    /// in the steady state.
    #[serde(default)]
    pub bridge_allocations_per_sample: BridgeAllocations,
    /// The outside reader, when `--reader` named one.
    #[serde(default)]
    pub reader: Option<ReaderRun>,
    /// Every loop of the run (`--loops`), the first being the one the
    /// fields above describe.
    #[serde(default)]
    pub loops: Vec<LoopFigures>,
}

/// [`CrossHostReport::bridge_allocations_per_sample`], per side (None: that
/// bridge left no report).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct BridgeAllocations {
    /// The plant's host's bridge.
    pub plant_side: Option<f64>,
    /// The controller's host's bridge.
    pub controller_side: Option<f64>,
}

impl BridgeAllocations {
    /// From the bridges' reports: the state's and the torque's streams'
    /// steady-state system allocations over their steady samples.
    pub fn of(bridges: &[BridgeReport]) -> Self {
        let side = |which: BridgeSide| {
            let b = bridges.iter().find(|b| b.side == which)?;
            let loop_streams = || {
                b.streams
                    .iter()
                    .filter(|s| s.stream == "state" || s.stream == "torque")
            };
            let allocations: u64 = loop_streams().map(|s| s.steady_system_allocations).sum();
            let samples: u64 = loop_streams().map(|s| s.steady_samples).sum();
            Some(allocations as f64 / samples.max(1) as f64)
        };
        BridgeAllocations {
            plant_side: side(BridgeSide::PlantSide),
            controller_side: side(BridgeSide::ControllerSide),
        }
    }
}
