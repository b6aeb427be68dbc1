//! What the observer of a run saw.

use serde::{Deserialize, Serialize};

/// What the observer saw.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ObserverStats {
    /// States logged.
    pub states_logged: u64,
    /// Torques logged.
    pub torques_logged: u64,
    /// States lost (overwritten before the observer read them): ticks the
    /// plant ran minus states logged.
    pub states_lost: u64,
    /// Torques lost: torques the controller sent minus torques logged.
    pub torques_lost: u64,
    /// Rises of the plant's miss counter seen (the `/plant/misses` messages).
    #[serde(default)]
    pub miss_events: u64,
}
