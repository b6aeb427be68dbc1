//! The zenoh key expressions of one loop: `KEY-PREFIX/SERVICES-PREFIX/vN/...`,
//! with the wire layout version in every key, as in the iceoryx2 names.

use loop_core::wire::WIRE_LAYOUT_VERSION;

/// The keys of one loop on zenoh.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoopKeys {
    /// Plant → controller states.
    pub state: String,
    /// Controller → plant torques (with the remote bridge's stamps).
    pub torque: String,
    /// Plant → watchers telemetry.
    pub telemetry: String,
    /// The plant-side bridge's queryable: the loop contract.
    pub contract: String,
}

impl LoopKeys {
    /// The keys of `cfg`'s loop.
    pub fn new(cfg: &loop_core::Config) -> Self {
        let base = format!(
            "{}/{}/v{WIRE_LAYOUT_VERSION}",
            cfg.bridge.key_prefix, cfg.services.prefix
        );
        LoopKeys {
            state: format!("{base}/state"),
            torque: format!("{base}/torque"),
            telemetry: format!("{base}/telemetry"),
            contract: format!("{base}/contract"),
        }
    }
}
