//! `bench watch`: a live view of a running loop, its own or one started by
//! systemd. It subscribes to the loop's telemetry service, where the
//! plant's housekeeping thread publishes one snapshot per second of the
//! loop; the real-time threads never see the watcher (the service
//! overflows safely: a stalled watcher loses old snapshots, the publisher
//! never waits).
//!
//! The figures are a pure function of the snapshots ([`WatchView`]); the
//! terminal view (ratatui) and `--once --json` only present them.

use crate::cli::ConfigArgs;
use common::ipc::TelemetryWatcher;
use common::wire::TelemetrySnapshot;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Arguments of `bench watch`.
#[derive(Debug, Clone, clap::Args)]
pub struct WatchArgs {
    #[command(flatten)]
    /// Configuration (the service prefix and iceoryx2's settings).
    pub config: ConfigArgs,
    /// Service prefix of the loop (overrides services.prefix).
    #[arg(long, value_name = "P")]
    pub prefix: Option<String>,
    /// Print one snapshot and exit (with --json: as JSON, for scripts).
    #[arg(long)]
    pub once: bool,
    /// With --once: print JSON.
    #[arg(long, requires = "once")]
    pub json: bool,
    /// How long to wait for the first snapshot (s).
    #[arg(long, default_value_t = 10.0, value_name = "S")]
    pub timeout: f64,
}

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

/// Runs `bench watch`.
pub fn run(args: &WatchArgs) -> anyhow::Result<u8> {
    let extra: Vec<String> = args
        .prefix
        .iter()
        .map(|p| format!("services.prefix={p:?}"))
        .collect();
    let cfg = args.config.load(&extra)?;
    common::ipc::check_same_owner(&cfg.services)?;
    let watcher = TelemetryWatcher::attach(&cfg)?;
    if args.once {
        let view = first_view(&watcher, Duration::from_secs_f64(args.timeout), &cfg)?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&view)?);
        } else {
            print!("{}", crate::watch_tui::text(&view, &cfg.services.prefix));
        }
        return Ok(0);
    }
    crate::watch_tui::live(&watcher, &cfg.services.prefix)
}

/// Waits up to `timeout` for a snapshot.
fn first_view(
    watcher: &TelemetryWatcher,
    timeout: Duration,
    cfg: &common::Config,
) -> anyhow::Result<WatchView> {
    let start = Instant::now();
    loop {
        if let Some(s) = watcher.newest()? {
            return Ok(WatchView::new(&s));
        }
        if start.elapsed() >= timeout {
            anyhow::bail!(
                "no telemetry on service prefix `{}` within {:.1} s: is a loop running there (bench run, or the plant unit)? Set the prefix with --prefix or --config",
                cfg.services.prefix,
                timeout.as_secs_f64()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snap(number: u64, first: u32, es: &[f64]) -> TelemetrySnapshot {
        let mut s = TelemetrySnapshot {
            number,
            ticks: 1000,
            answered: 998,
            wake_ns: [20_000, 45_000, 90_000],
            state_to_torque_ns: [30_000, 60_000, 120_000],
            misses_by_cause: [1, 0, 0, 0, 2, 0],
            trial: first + es.len() as u32,
            index: 17,
            trial_max_abs_e: 0.25,
            recent_first_trial: first,
            recent_count: es.len() as u32,
            ..Default::default()
        };
        s.recent_max_abs_e[..es.len()].copy_from_slice(es);
        s
    }

    #[test]
    fn the_view_converts_units_and_keeps_every_trial_it_saw() {
        let mut v = WatchView::new(&snap(1, 1, &[0.5, 0.4]));
        assert_eq!(v.wake.p50_us, 20.0);
        assert_eq!(v.state_to_torque.max_us, 120.0);
        assert_eq!(v.misses, 3);
        assert_eq!(v.misses_by_cause["unanswered"], 2);
        assert_eq!(v.trial, 3);
        // A later snapshot whose window of recent trials moved on.
        v.update(&snap(2, 2, &[0.4, 0.3, 0.2]));
        assert_eq!(v.snapshot, 2);
        assert_eq!(
            v.trials.into_iter().collect::<Vec<_>>(),
            vec![(1, 0.5), (2, 0.4), (3, 0.3), (4, 0.2)]
        );
    }
}
