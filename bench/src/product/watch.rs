//! `bench watch`: a live view of a running loop, its own or one started by
//! systemd. It subscribes to the loop's telemetry service, where the
//! plant's housekeeping thread publishes one snapshot per second of the
//! loop; the real-time threads never see the watcher (the service
//! overflows safely: a stalled watcher loses old snapshots, the publisher
//! never waits).
//!
//! The figures are a pure function of the snapshots ([`WatchView`]); the
//! terminal view (ratatui) and `--once --json` only present them.

use bench_report::watch::WatchView;
use loop_platform::cli::ConfigArgs;
use loop_transport::TelemetryWatcher;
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

/// Runs `bench watch`.
pub fn run(args: &WatchArgs) -> anyhow::Result<u8> {
    let extra: Vec<String> = args
        .prefix
        .iter()
        .map(|p| format!("services.prefix={p:?}"))
        .collect();
    let cfg = args.config.load(&extra)?;
    loop_transport::check_same_owner(&cfg.services)?;
    let watcher = TelemetryWatcher::attach(&cfg)?;
    if args.once {
        let view = first_view(&watcher, Duration::from_secs_f64(args.timeout), &cfg)?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&view)?);
        } else {
            print!(
                "{}",
                crate::product::watch_tui::text(&view, &cfg.services.prefix)
            );
        }
        return Ok(0);
    }
    crate::product::watch_tui::live(&watcher, &cfg.services.prefix)
}

/// Waits up to `timeout` for a snapshot.
fn first_view(
    watcher: &TelemetryWatcher,
    timeout: Duration,
    cfg: &loop_core::Config,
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
    use loop_core::wire::TelemetrySnapshot;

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
