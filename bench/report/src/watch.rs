//! What `bench watch --once --json` prints: one view of a running loop,
//! built from its telemetry snapshots.

use loop_core::wire::TelemetrySnapshot;
use serde::Serialize;
use std::collections::BTreeMap;

/// Three figures of a latency over the last second (us).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latency {
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Largest.
    pub max_us: f64,
}

impl Latency {
    fn of(ns: [u64; 3]) -> Self {
        Latency {
            p50_us: ns[0] as f64 / 1e3,
            p99_us: ns[1] as f64 / 1e3,
            max_us: ns[2] as f64 / 1e3,
        }
    }
}

/// The names of `TelemetrySnapshot::misses_by_cause`, in order.
pub const CAUSES: [&str; 6] = [
    "plant_woke_late",
    "controller_woke_late",
    "controller_computed_late",
    "delivery_late",
    "unanswered",
    "rejected_torque",
];

/// What the view shows, from the snapshots seen so far.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WatchView {
    /// Number of the newest snapshot.
    pub snapshot: u64,
    /// Ticks in the last second.
    pub ticks: u64,
    /// Answered ticks in the last second.
    pub answered: u64,
    /// Plant wake latency over the last second.
    pub wake: Latency,
    /// State-to-torque latency over the last second.
    pub state_to_torque: Latency,
    /// Misses since the start of the run, by cause.
    pub misses_by_cause: BTreeMap<&'static str, u64>,
    /// Their sum.
    pub misses: u64,
    /// The trial in progress and its tick.
    pub trial: u32,
    /// Tick of the trial in progress.
    pub index: u32,
    /// Largest |e| of the trial in progress so far (rad).
    pub trial_max_abs_e: f64,
    /// Largest |e| per completed trial (rad), by trial.
    pub trials: BTreeMap<u32, f64>,
    /// Tick records the plant could not hand to its telemetry thread.
    pub records_dropped: u64,
}

impl WatchView {
    /// The view of the first snapshot.
    pub fn new(s: &TelemetrySnapshot) -> Self {
        let mut v = WatchView {
            snapshot: 0,
            ticks: 0,
            answered: 0,
            wake: Latency::of([0; 3]),
            state_to_torque: Latency::of([0; 3]),
            misses_by_cause: BTreeMap::new(),
            misses: 0,
            trial: 0,
            index: 0,
            trial_max_abs_e: 0.0,
            trials: BTreeMap::new(),
            records_dropped: 0,
        };
        v.update(s);
        v
    }

    /// Takes a newer snapshot; completed trials accumulate (a watcher that
    /// stays sees every trial, one that attaches late the last 64).
    pub fn update(&mut self, s: &TelemetrySnapshot) {
        self.snapshot = s.number;
        self.ticks = s.ticks;
        self.answered = s.answered;
        self.wake = Latency::of(s.wake_ns);
        self.state_to_torque = Latency::of(s.state_to_torque_ns);
        self.misses_by_cause = CAUSES.iter().copied().zip(s.misses_by_cause).collect();
        self.misses = s.misses_by_cause.iter().sum();
        self.trial = s.trial;
        self.index = s.index;
        self.trial_max_abs_e = s.trial_max_abs_e;
        self.records_dropped = s.records_dropped;
        let n = (s.recent_count as usize).min(s.recent_max_abs_e.len());
        for (i, e) in s.recent_max_abs_e[..n].iter().enumerate() {
            self.trials.insert(s.recent_first_trial + i as u32, *e);
        }
    }
}
