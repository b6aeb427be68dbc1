//! Report files: `metrics.csv`, `report.json`, the output folder.

use crate::utc::utc_stamp;
use ilc::conditions::ConditionsReport;
use ilc::TrialMetrics;
use loop_stats::Series;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Header of `metrics.csv`.
pub const METRICS_CSV_HEADER: &str = "trial,joint,max_abs_e,rms_e,max_abs_ed";

/// `metrics.csv`: one row per trial and joint, full f64 precision
/// (shortest text that reads back to the same bits).
pub fn metrics_csv<const N: usize>(metrics: &[TrialMetrics<N>]) -> String {
    let mut s = String::with_capacity(64 * metrics.len() * N + 64);
    s.push_str(METRICS_CSV_HEADER);
    s.push('\n');
    for m in metrics {
        for j in 0..N {
            s.push_str(&format!(
                "{},{},{:?},{:?},{:?}\n",
                m.trial,
                j + 1,
                m.max_abs_e[j],
                m.rms_e[j],
                m.max_abs_ed[j]
            ));
        }
    }
    s
}

/// Timing of an offline run.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct OfflineTimings {
    /// Wall time of the simulation loop (s).
    pub wall_s: f64,
    /// Ticks simulated.
    pub ticks: u64,
    /// Mean time per tick (us): plant step + controller step.
    pub mean_tick_us: f64,
}

/// `report.json` of `bench offline`, of a robot of `N` joints.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct OfflineReport<const N: usize = 3> {
    /// What produced it.
    pub command: String,
    /// Version of this program.
    pub version: String,
    /// `git describe` of the build that produced it.
    #[serde(default)]
    pub build: String,
    /// The configuration used (every key).
    pub config: loop_core::Config,
    /// The theorem's conditions (computed for the closed-form PUMA-3
    /// only; absent for a URDF robot).
    pub conditions: Option<ConditionsReport>,
    /// Per-trial metrics.
    pub trials: Vec<TrialMetrics<N>>,
    /// Largest |tau| per joint (N m).
    #[serde(with = "loop_core::serde_array")]
    pub max_abs_tau: [f64; N],
    /// Timings.
    pub timings: OfflineTimings,
    /// Where, on what and by what it was measured.
    #[serde(default)]
    pub provenance: Option<crate::provenance::Provenance>,
}

/// Creates (if needed) and checks an output folder before any work starts,
/// so an unusable folder is reported up front.
pub fn prepare_out_dir(dir: &Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir)
        .map_err(|e| anyhow::anyhow!("cannot create output folder {}: {e}", dir.display()))?;
    let probe = dir.join(".write-test");
    std::fs::write(&probe, b"ok")
        .map_err(|e| anyhow::anyhow!("output folder {} is not writable: {e}", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(dir.to_path_buf())
}

/// The output folder of `command`: `given`, or `out/<command>-<UTC time>`;
/// created and checked writable ([`prepare_out_dir`]).
pub fn out_dir(given: Option<&Path>, command: &str) -> anyhow::Result<PathBuf> {
    match given {
        Some(d) => prepare_out_dir(d),
        None => prepare_out_dir(&default_out_dir(command)),
    }
}

/// Default output folder `out/<command>-<UTC timestamp>`, so runs never
/// overwrite each other.
pub fn default_out_dir(command: &str) -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    PathBuf::from("out").join(format!("{command}-{}", utc_stamp(secs)))
}

/// One line on what the between-trials learning did over the trials (robust
/// DO-ILC, noilc; None in paper mode, where every trial is learned from).
pub fn learning_summary<const N: usize>(trials: &[TrialMetrics<N>]) -> Option<String> {
    use ilc::TrialVerdict;
    let verdicts: Vec<TrialVerdict> = trials.iter().filter_map(|m| m.learning).collect();
    if verdicts.is_empty() {
        return None;
    }
    let count = |f: fn(&TrialVerdict) -> bool| verdicts.iter().filter(|v| f(v)).count();
    let restored: Vec<String> = trials
        .iter()
        .filter_map(|m| match m.learning {
            Some(TrialVerdict::RestoredBest { best_trial }) => {
                Some(format!("after trial {} (to trial {best_trial})", m.trial))
            }
            _ => None,
        })
        .take(10)
        .collect();
    Some(format!(
        "learning between trials: {} trials learned from, {} discarded (too many misses), {} supervisor restores{}",
        count(|v| matches!(v, TrialVerdict::Learned)),
        count(|v| matches!(v, TrialVerdict::Discarded { .. })),
        count(|v| matches!(v, TrialVerdict::RestoredBest { .. })),
        if restored.is_empty() {
            String::new()
        } else {
            format!(": {}", restored.join(", "))
        }
    ))
}

/// One line of the per-trial table (robust mode: a trial not learned from
/// as usual says so at the end of its row).
pub fn trial_row<const N: usize>(m: &TrialMetrics<N>) -> String {
    let note = match m.learning {
        Some(ilc::TrialVerdict::Discarded { misses }) => {
            format!("  not learned from ({misses} misses)")
        }
        Some(ilc::TrialVerdict::RestoredBest { best_trial }) => {
            format!("  supervisor: restored trial {best_trial}'s memory")
        }
        _ => String::new(),
    };
    let group = |v: &[f64; N]| {
        v.iter()
            .map(|x| format!("{x:>10.3e}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let row = format!(
        "{:>5}  {}  {}  {}",
        m.trial,
        group(&m.max_abs_e),
        group(&m.rms_e),
        group(&m.max_abs_ed)
    );
    row + &note
}

/// Header of the per-trial table of `joints` joints.
pub fn trial_header(joints: usize) -> String {
    let width = 11 * joints - 1;
    let names = (1..=joints)
        .map(|j| format!("{:>10}", format!("j{j}")))
        .collect::<Vec<_>>()
        .join(" ");
    format!(
        "{:>5}  {:>width$}  {:>width$}  {:>width$}\n{:>5}  {names}  {names}  {names}",
        "", "max |e| (rad)", "RMS e (rad)", "max |e'| (rad/s)", "trial"
    )
}

/// A table of histogram percentiles in microseconds; with a floor, each
/// p50/p99 is also given as a ratio to the floor's.
pub fn histogram_table(
    hists: &[loop_stats::StoredHistogram],
    floor: Option<&loop_stats::StoredHistogram>,
) -> String {
    use loop_stats::us;
    let mut s = format!(
        "{:<26} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>7} {:>7}",
        "histogram (us)",
        "count",
        "p50",
        "p90",
        "p99",
        "p99.9",
        "p99.99",
        "max",
        ">100us",
        ">500us"
    );
    if floor.is_some() {
        s.push_str(&format!(" {:>8} {:>8}", "p50/flr", "p99/flr"));
    }
    s.push('\n');
    let mut row = |h: &loop_stats::StoredHistogram| {
        let m = &h.summary;
        s.push_str(&format!(
            "{:<26} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>7} {:>7}",
            h.name,
            m.count,
            us(m.p50_ns),
            us(m.p90_ns),
            us(m.p99_ns),
            us(m.p999_ns),
            us(m.p9999_ns),
            us(m.max_ns),
            m.over_100us,
            m.over_500us
        ));
        if let Some(f) = floor.filter(|_| !h.is(Series::Slack)) {
            let r = |a: u64, b: u64| {
                if b == 0 {
                    "-".to_string()
                } else {
                    format!("{:.2}", a as f64 / b as f64)
                }
            };
            s.push_str(&format!(
                " {:>8} {:>8}",
                r(m.p50_ns, f.summary.p50_ns),
                r(m.p99_ns, f.summary.p99_ns)
            ));
        } else if floor.is_some() {
            s.push_str(&format!(" {:>8} {:>8}", "-", "-"));
        }
        s.push('\n');
    };
    if let Some(f) = floor {
        row(f);
    }
    for h in hists {
        row(h);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_is_exact() {
        let m = TrialMetrics {
            trial: 1,
            max_abs_e: [0.1, 1.0 / 3.0, 2.0],
            rms_e: [0.0; 3],
            max_abs_ed: [1e-300; 3],
            samples: 1,
            learning: None,
        };
        let csv = metrics_csv(&[m]);
        let mut lines = csv.lines();
        assert_eq!(lines.next(), Some(METRICS_CSV_HEADER));
        let row: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(row[0], "1");
        assert_eq!(row[3].parse::<f64>().unwrap(), 0.0);
        let second: Vec<&str> = csv.lines().nth(2).unwrap().split(',').collect();
        assert_eq!(
            second[2].parse::<f64>().unwrap().to_bits(),
            (1.0f64 / 3.0).to_bits()
        );
    }
}
