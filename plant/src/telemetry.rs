//! The plant's per-tick telemetry, off the real-time thread: the real-time
//! loop pushes one [`PlantTick`] per tick into a wait-free ring; the
//! `plant-telemetry` housekeeping thread turns them into
//!
//! - one-second interval histograms, written to the part log (`--hlog`),
//! - and one [`TelemetrySnapshot`] per second on the loop's telemetry
//!   service, which `bench watch` reads.
//!
//! Summed over the intervals, each histogram equals the report's of the
//! same name: the loop pushes exactly the values it records.

use loop_core::cycle::MissCauses;
use loop_core::wire::{TelemetrySnapshot, TELEMETRY_TRIALS};
use loop_stats::intervals::{ClosedInterval, HlogSink, RecordSink};
use loop_stats::Series;
use loop_transport::TelemetryPublisher;
use plant_report::TelemetryCounts;
use std::collections::VecDeque;

/// What one tick hands the telemetry thread.
#[derive(Debug, Clone, Copy)]
pub struct PlantTick {
    /// Scheduled wake-up (CLOCK_MONOTONIC, ns): the interval clock.
    pub t_sched_ns: u64,
    /// Wake latency, cycle time, state-to-torque latency and slack (ns;
    /// [`loop_stats::intervals::NONE`] when not measured), in [`SERIES`] order.
    pub values: [u64; 4],
    /// Trial (0 while holding before the first).
    pub trial: u32,
    /// Tick in the trial.
    pub index: u32,
    /// A trial tick (not a hold).
    pub running: bool,
    /// The last tick of its trial.
    pub trial_end: bool,
    /// Largest |q_d − q| over the joints at this tick (rad; 0 in a hold).
    pub abs_e: f64,
    /// Misses by cause so far.
    pub causes: MissCauses,
}

/// The histograms of the interval log, in [`PlantTick::values`] order.
pub const SERIES: [&str; 4] = [
    Series::PLANT[0].name(),
    Series::PLANT[1].name(),
    Series::PLANT[2].name(),
    Series::PLANT[3].name(),
];

/// The telemetry thread's state.
pub struct PlantTelemetry {
    hlog: HlogSink<4>,
    period_ns: u64,
    publisher: Result<TelemetryPublisher, String>,
    snapshot: TelemetrySnapshot,
    recent: VecDeque<(u32, f64)>,
    trial_max: f64,
    published: u64,
    dropped: u64,
}

impl PlantTelemetry {
    /// Opens the part log (when `hlog` is given) and the telemetry publisher.
    pub fn new(cfg: &loop_core::Config, hlog: Option<&std::path::Path>) -> Self {
        let hlog = HlogSink::new(SERIES, hlog, "plant").unwrap_or_else(|e| {
            eprintln!("plant: warning: cannot create the interval log: {e}");
            HlogSink::new(SERIES, None, "plant").expect("no file to create")
        });
        PlantTelemetry {
            hlog,
            period_ns: cfg.period_ns(),
            publisher: open_publisher(cfg),
            snapshot: TelemetrySnapshot::default(),
            recent: VecDeque::with_capacity(TELEMETRY_TRIALS),
            trial_max: 0.0,
            published: 0,
            dropped: 0,
        }
    }
}

fn open_publisher(cfg: &loop_core::Config) -> Result<TelemetryPublisher, String> {
    TelemetryPublisher::open(cfg).map_err(|e| e.to_string())
}

/// p50, p99 and max of a window's histogram (zeros when empty).
fn three(h: &loop_stats::LatencyHistogram) -> [u64; 3] {
    let s = h.summary();
    [s.p50_ns, s.p99_ns, s.max_ns]
}

impl PlantTelemetry {
    fn publish(
        snapshot: &mut TelemetrySnapshot,
        published: &mut u64,
        publisher: &Result<TelemetryPublisher, String>,
        w: &ClosedInterval<'_>,
    ) {
        snapshot.window_start_ns = w.start_ns;
        snapshot.ticks = w.series[0].1.len();
        snapshot.wake_ns = three(w.series[0].1);
        snapshot.state_to_torque_ns = three(w.series[2].1);
        snapshot.answered = w.series[2].1.len();
        if let Ok(p) = publisher {
            snapshot.number = *published + 1;
            if p.publish(snapshot).is_ok() {
                *published += 1;
            }
        }
    }
}

impl RecordSink for PlantTelemetry {
    type Record = PlantTick;
    type Report = TelemetryCounts;

    fn take(&mut self, r: PlantTick) {
        if r.running {
            if r.index == 0 {
                self.trial_max = 0.0;
            }
            self.trial_max = self.trial_max.max(r.abs_e);
            if r.trial_end {
                if self.recent.len() == TELEMETRY_TRIALS {
                    self.recent.pop_front();
                }
                self.recent.push_back((r.trial, self.trial_max));
            }
        }
        let s = &mut self.snapshot;
        s.trial = r.trial;
        s.index = r.index;
        s.trial_max_abs_e = self.trial_max;
        let c = r.causes;
        s.misses_by_cause = [
            c.plant_woke_late,
            c.controller_woke_late,
            c.controller_computed_late,
            c.delivery_late,
            c.unanswered,
            c.rejected_torque,
        ];
        s.records_dropped = self.dropped;
        s.recent_count = self.recent.len() as u32;
        s.recent_first_trial = self.recent.front().map_or(0, |t| t.0);
        for (slot, (_, e)) in s.recent_max_abs_e.iter_mut().zip(&self.recent) {
            *slot = *e;
        }
        let (snapshot, published, publisher) =
            (&mut self.snapshot, &mut self.published, &self.publisher);
        self.hlog.record(r.t_sched_ns, &r.values, &mut |w| {
            Self::publish(snapshot, published, publisher, w)
        });
    }

    fn idle(&mut self, dropped: u64) {
        self.dropped = dropped;
    }

    fn finish(mut self) -> TelemetryCounts {
        let (snapshot, published, publisher) =
            (&mut self.snapshot, &mut self.published, &self.publisher);
        let hlog = self.hlog.finish(self.period_ns, &mut |w| {
            Self::publish(snapshot, published, publisher, w)
        });
        TelemetryCounts {
            hlog,
            snapshots: self.published,
            publish_problem: self.publisher.err().unwrap_or_default(),
        }
    }
}
