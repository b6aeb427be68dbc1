//! What a cross-host bridge (`loop-bridge`) reports when it stops, and what
//! its zenoh floor measures: written by the bridge, read by `bench
//! cross-host` (docs/cross-host.md).

use crate::Summary;
use serde::{Deserialize, Serialize};

/// Which host's end of the loop a bridge serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BridgeSide {
    /// Beside the plant: it stands for the controller there.
    PlantSide,
    /// Beside the controller: it stands for the plant there.
    ControllerSide,
}

/// One forwarded stream.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StreamReport {
    /// `state`, `torque` or `telemetry`.
    pub stream: String,
    /// `to-zenoh` or `from-zenoh`.
    pub direction: String,
    /// Samples forwarded.
    pub forwarded: u64,
    /// Samples of the wrong length (refused, counted).
    pub undecodable: u64,
    /// Samples dropped by the injected loss.
    pub dropped_by_injection: u64,
    /// Heap allocations the forwarding thread made while it forwarded.
    pub allocations: u64,
    /// Bytes of those allocations.
    pub allocation_bytes: u64,
    /// `allocations / forwarded`.
    pub allocations_per_sample: f64,
    /// Whether the thread allocated from a real-time pool of its own
    /// (false: every pool was held, and every allocation reached the
    /// system allocator).
    #[serde(default)]
    pub pool: bool,
    /// Allocations that reached the system allocator (the pool could not
    /// serve them, or there was none).
    #[serde(default)]
    pub system_allocations: u64,
    /// Samples forwarded in the steady state: after the first
    /// `bridge::forward::WARM_UP_SAMPLES`.
    #[serde(default)]
    pub steady_samples: u64,
    /// Allocations in the steady state, served by the pool or not.
    #[serde(default)]
    pub steady_allocations: u64,
    /// System allocations in the steady state.
    #[serde(default)]
    pub steady_system_allocations: u64,
}

impl StreamReport {
    /// System allocations per sample in the steady state (0 with no
    /// steady samples).
    pub fn steady_system_allocations_per_sample(&self) -> f64 {
        self.steady_system_allocations as f64 / self.steady_samples.max(1) as f64
    }
}

/// One injected fate, with the tick it hit (see `bridge::netfaults`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct InjectedFate {
    /// The sample's seq.
    pub seq: u64,
    /// Its trial (0: a hold tick).
    pub trial: u32,
    /// Its tick within the trial.
    pub index: u32,
    /// Added delay (ns); None when dropped.
    pub delay_ns: Option<u64>,
}

/// A bridge's report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BridgeReport {
    /// Its side.
    pub side: BridgeSide,
    /// The zenoh key of the loop's states.
    pub state_key: String,
    /// Endpoints it listened on.
    pub listen: Vec<String>,
    /// Endpoints it connected to.
    pub connect: Vec<String>,
    /// Mutual TLS on its endpoints.
    pub tls: bool,
    /// Plain TCP allowed (`bridge.insecure`).
    pub insecure: bool,
    /// The loop contract it served or checked (`key=value`).
    pub contract: Vec<String>,
    /// Contract queries it answered (plant side).
    pub contract_queries: u64,
    /// The real-time setup of its forwarding threads, one line each.
    pub rt: Vec<String>,
    /// Each forwarded stream.
    pub streams: Vec<StreamReport>,
    /// Network round trip between the bridges, remote residence excluded
    /// (plant side; ns).
    pub network_round_trip: Option<Summary>,
    /// The injected delay and loss (`delay-us`, `jitter-us`, `loss`, `seed`).
    pub injected: Option<String>,
    /// Every injected fate, in order.
    pub fates: Vec<InjectedFate>,
    /// More fates than the report holds.
    pub fates_truncated: bool,
}

/// The zenoh ping-pong floor between two hosts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FloorReport {
    /// Bytes of each ping (the state's size).
    pub ping_bytes: usize,
    /// Bytes of each pong (the torque's, with the bridge's stamps).
    pub pong_bytes: usize,
    /// Pings sent.
    pub sent: u64,
    /// Pings never answered within the timeout.
    pub lost: u64,
    /// Round trip, ns.
    pub round_trip: Summary,
}
