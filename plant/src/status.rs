//! The plant's status lines: one per completed trial, written by the
//! health thread from a record the real-time thread hands it.

use crate::args::PlantArgs;
use loop_core::cycle::MissCauses;
use loop_platform::health::StatusOut;
use loop_platform::spsc;
use nalgebra::SVector;

/// What the journal shows before each status line.
const STATUS_LABEL: &str = "plant: status: ";

/// Where the status lines go: nowhere under `--quiet`, standard error when
/// standard output carries the report, else standard output (the journal).
pub(crate) fn status_out(args: &PlantArgs) -> StatusOut {
    if args.quiet {
        StatusOut::Off
    } else if args.stats_out.as_deref() == Some(std::path::Path::new("-")) {
        StatusOut::Stderr(STATUS_LABEL)
    } else {
        StatusOut::Stdout(STATUS_LABEL)
    }
}

/// Capacity of the ring of per-trial status records (the health thread
/// drains it every 50 ms; a trial lasts seconds).
pub(crate) const STATUS_RING: usize = 64;

/// What the real-time thread hands the health thread at each trial's end.
#[derive(Debug, Clone, Copy)]
pub struct TrialStatus {
    /// The trial that completed.
    pub trial: u32,
    /// Largest |q_d − q| over the trial's states and joints (rad).
    pub max_abs_e: f64,
    /// Misses by cause since the start of the run.
    pub causes: MissCauses,
    /// Worst wake latency since the previous status (ns).
    pub worst_wake_ns: u64,
    /// Lowest slack of an answered tick since the previous status (ns).
    pub lowest_slack_ns: Option<u64>,
    /// Trial restarts since the start of the run.
    pub restarts: u32,
}

/// The status line source of the health thread: one line per completed
/// trial, with the misses by cause since the previous line.
pub(crate) fn status_lines(
    mut rx: spsc::Consumer<TrialStatus>,
) -> impl FnMut() -> Option<String> + Send {
    let mut before = MissCauses::default();
    move || {
        let st = rx.pop()?;
        let line = format_status(&st, &before);
        before = st.causes;
        Some(line)
    }
}

/// One status line: trial, max |e|, misses by cause since `before`, the
/// worst wake latency and the lowest slack.
pub fn format_status(st: &TrialStatus, before: &MissCauses) -> String {
    let (c, b) = (&st.causes, before);
    let parts = [
        ("plant-woke-late", c.plant_woke_late - b.plant_woke_late),
        (
            "controller-woke-late",
            c.controller_woke_late - b.controller_woke_late,
        ),
        (
            "controller-computed-late",
            c.controller_computed_late - b.controller_computed_late,
        ),
        ("delivery-late", c.delivery_late - b.delivery_late),
        ("unanswered", c.unanswered - b.unanswered),
        ("rejected-torque", c.rejected_torque - b.rejected_torque),
    ];
    let total: u64 = parts.iter().map(|p| p.1).sum();
    let by_cause: Vec<String> = parts
        .iter()
        .filter(|p| p.1 > 0)
        .map(|(k, n)| format!("{k} {n}"))
        .collect();
    let slack = st.lowest_slack_ns.map_or("none answered".to_string(), |s| {
        format!("{:.1} us", s as f64 / 1e3)
    });
    format!(
        "trial {} done: max|e| {:.3e} rad; misses {}{}; worst wake {:.1} us; lowest slack {}; restarts {}",
        st.trial,
        st.max_abs_e,
        total,
        if by_cause.is_empty() {
            String::new()
        } else {
            format!(" ({})", by_cause.join(", "))
        },
        st.worst_wake_ns as f64 / 1e3,
        slack,
        st.restarts
    )
}

/// The status figures gathered between two status lines.
pub(crate) struct StatusWindow {
    pub(crate) max_abs_e: f64,
    pub(crate) worst_wake_ns: u64,
    pub(crate) lowest_slack_ns: u64,
}

impl StatusWindow {
    pub(crate) fn new() -> Self {
        StatusWindow {
            max_abs_e: 0.0,
            worst_wake_ns: 0,
            lowest_slack_ns: u64::MAX,
        }
    }

    /// Tracks the trial's max |e|; returns this tick's, over the joints.
    #[inline]
    pub(crate) fn track_error<const N: usize>(
        &mut self,
        desired: &[f64; N],
        q: &SVector<f64, N>,
    ) -> f64 {
        let mut tick = 0.0f64;
        for i in 0..N {
            tick = tick.max((desired[i] - q[i]).abs());
        }
        self.max_abs_e = self.max_abs_e.max(tick);
        tick
    }

    /// The record of the trial that just completed; starts a new window.
    pub(crate) fn close(&mut self, trial: u32, causes: MissCauses, restarts: u32) -> TrialStatus {
        let st = TrialStatus {
            trial,
            max_abs_e: self.max_abs_e,
            causes,
            worst_wake_ns: self.worst_wake_ns,
            lowest_slack_ns: (self.lowest_slack_ns != u64::MAX).then_some(self.lowest_slack_ns),
            restarts,
        };
        *self = StatusWindow::new();
        st
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_status_line_counts_misses_by_cause_since_the_previous_line() {
        let before = MissCauses {
            plant_woke_late: 3,
            unanswered: 1,
            ..Default::default()
        };
        let st = TrialStatus {
            trial: 12,
            max_abs_e: 2.443e-1,
            causes: MissCauses {
                plant_woke_late: 4,
                unanswered: 3,
                ..before
            },
            worst_wake_ns: 1_319_700,
            lowest_slack_ns: Some(543_400),
            restarts: 0,
        };
        assert_eq!(
            format_status(&st, &before),
            "trial 12 done: max|e| 2.443e-1 rad; misses 3 (plant-woke-late 1, unanswered 2); worst wake 1319.7 us; lowest slack 543.4 us; restarts 0"
        );
        let quiet = TrialStatus {
            lowest_slack_ns: None,
            ..st
        };
        assert!(format_status(&quiet, &st.causes)
            .contains("misses 0; worst wake 1319.7 us; lowest slack none answered"));
    }
}
