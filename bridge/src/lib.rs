//! The cross-host bridge (docs/cross-host.md): one process on each host
//! forwards a loop's iceoryx2 services over zenoh, as fixed-size
//! little-endian bytes (`loop_core::wire_bytes`), with mutual TLS, express
//! delivery and real-time priority.
//!
//! - [`plant_side`] sits beside the plant and stands for the controller;
//! - [`controller_side`] sits beside the controller and stands for the plant;
//! - [`contract`] keeps two hosts from running different loops;
//! - [`stamps`] keeps the loop's accounting true across two clocks;
//! - [`seq_stamps`] hands per-seq stamps from one forwarding thread to the other;
//! - [`netfaults`] injects delay and loss in the bridge itself;
//! - [`router`] is a zenoh router for bridges in client mode;
//! - [`floor`] is the network's floor: a ping-pong on the zenoh API alone.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod contract;
pub mod controller_side;
pub mod floor;
pub mod forward;
pub mod keys;
pub mod netfaults;
pub mod plant_side;
pub mod router;
pub mod seq_stamps;
pub mod session;
pub mod stamps;

pub use keys::LoopKeys;

/// The unit tests count allocations and serve real-time pools as the
/// bridge's binary does.
#[cfg(test)]
#[global_allocator]
static ALLOCATOR: loop_platform::alloc_count::CountingAllocator =
    loop_platform::alloc_count::CountingAllocator;

/// The atomics [`seq_stamps`] is written against (loom's, in its model test).
mod atomic {
    pub use std::sync::atomic::{fence, AtomicU64, Ordering};
}

use loop_stats::bridge_report::{BridgeReport, BridgeSide};
use std::time::Duration;

/// How a bridge runs, beyond its configuration.
#[derive(Debug, Clone)]
pub struct BridgeOptions {
    /// How long to wait for the local peer's services or the remote
    /// bridge's contract.
    pub wait: Duration,
    /// How long to try the connect endpoints.
    pub connect_timeout: Duration,
    /// Delay and loss injected on the stream this bridge receives.
    pub faults: netfaults::NetFaultSpec,
}

/// Why a bridge stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// The configuration cannot work.
    #[error(transparent)]
    Config(#[from] loop_core::ConfigError),
    /// iceoryx2, or the local peer's contract.
    #[error(transparent)]
    Ipc(#[from] loop_transport::IpcError),
    /// The zenoh session.
    #[error(transparent)]
    Session(#[from] session::SessionError),
    /// The two hosts run different loops.
    #[error("the bridge on the plant's host (key {key}) serves a different loop: {differences}; give both hosts the same [task] and wire layout")]
    ContractMismatch {
        /// The contract's key.
        key: String,
        /// Every difference.
        differences: String,
    },
    /// Another plant-side bridge serves this loop's contract key.
    #[error("another plant-side bridge already serves the loop contract on {key}: give each loop its own bridge.key-prefix (or services.prefix)")]
    ContractServedElsewhere {
        /// The contract's key.
        key: String,
    },
    /// No plant-side bridge answered.
    #[error("no plant-side bridge answered the loop contract on {key} after {waited_s:.1} s: start it first, and check bridge.connect, bridge.key-prefix and services.prefix on both hosts")]
    NoPlantSide {
        /// The contract's key.
        key: String,
        /// How long it asked.
        waited_s: f64,
    },
    /// The configured robot cannot be read (its URDF changed or went away
    /// since the configuration was loaded).
    #[error("robot.urdf: {0}")]
    Robot(#[from] loop_core::robot::RobotError),
    /// A zenoh call failed.
    #[error("zenoh: {what}: {detail}")]
    Zenoh {
        /// What was being done.
        what: &'static str,
        /// zenoh's message.
        detail: String,
    },
    /// An iceoryx2 port failed.
    #[error("iceoryx2: {what}: {detail}")]
    Iceoryx {
        /// What was being done.
        what: &'static str,
        /// iceoryx2's message.
        detail: String,
    },
    /// Anything else.
    #[error("{0}")]
    Other(String),
}

impl BridgeError {
    /// Maps a zenoh error, naming what was being done.
    pub fn zenoh(what: &'static str) -> impl FnOnce(zenoh::Error) -> BridgeError {
        move |e| BridgeError::Zenoh {
            what,
            detail: e.to_string(),
        }
    }

    /// Maps an iceoryx2 error, naming what was being done.
    pub fn iox<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> BridgeError {
        move |e| BridgeError::Iceoryx {
            what,
            detail: format!("{e:?}"),
        }
    }

    /// The process exit code (the loop processes' codes, README).
    pub fn exit_code(&self) -> u8 {
        use loop_transport::process as code;
        match self {
            BridgeError::Config(_) | BridgeError::Robot(_) => code::CONFIG,
            BridgeError::ContractMismatch { .. } | BridgeError::ContractServedElsewhere { .. } => {
                code::REFUSED_AT_CONNECT
            }
            BridgeError::Ipc(e) => e.exit_code(),
            BridgeError::NoPlantSide { .. } | BridgeError::Session(_) => code::PEER_LOST,
            _ => code::FAILURE,
        }
    }
}

/// The joint count of the configured robot: the size of every sample the
/// bridge forwards.
pub fn joints(cfg: &loop_core::Config) -> Result<usize, BridgeError> {
    Ok(cfg.robot.read()?.joints())
}

/// Closes a stopping side's session within [`session::CLOSE_LIMIT`], or
/// says that it left it to the peer's lease.
pub fn close(session: zenoh::Session) {
    if !session::close_within(session, session::CLOSE_LIMIT) {
        eprintln!(
            "loop-bridge: zenoh did not close the session within {} s; the peer's lease ends the link",
            session::CLOSE_LIMIT.as_secs_f64()
        );
    }
}

/// Blocks until SIGINT or SIGTERM.
pub fn wait_for_stop() {
    while !loop_platform::signals::stop_requested() {
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The parts of a report every side fills the same way.
pub fn report_base(
    cfg: &loop_core::Config,
    side: BridgeSide,
    keys: &LoopKeys,
    opts: &BridgeOptions,
) -> BridgeReport {
    let b = &cfg.bridge;
    BridgeReport {
        side,
        state_key: keys.state.clone(),
        listen: b.listen.clone(),
        connect: b.connect.clone(),
        tls: b.uses_tls(),
        insecure: b.insecure,
        contract: contract::encode(cfg).lines().map(str::to_string).collect(),
        contract_queries: 0,
        rt: Vec::new(),
        streams: Vec::new(),
        network_round_trip: None,
        injected: opts.faults.active().then(|| {
            let f = opts.faults;
            format!(
                "delay-us={} jitter-us={} loss={} seed={}",
                f.delay_us, f.jitter_us, f.loss, f.seed
            )
        }),
        fates: Vec::new(),
        fates_truncated: false,
    }
}
