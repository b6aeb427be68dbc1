//! `bench gate-stats DIR...`: the distribution of every gate check over a
//! set of `bench ci` runs, the evidence behind the limits in the baseline.
//!
//! For each check it prints the minimum, median, 90th percentile and
//! maximum of the measured value over the runs, how many runs failed it,
//! and two figures derived from the distribution (docs/ci-gate.md):
//!
//! - the **expected false-failure rate** of the gate on that check: with
//!   `f` of `n` clean runs failing it, a noise-sensitive check fails the
//!   gate only when all `attempts` fail, so about `(f/n)^attempts`; when no
//!   run failed, the 95 % upper bound `(3/n)^attempts` (rule of three);
//! - the **smallest regression caught with 95 % probability** over
//!   `attempts`: a regression adding Δ fails one attempt when the clean
//!   value plus Δ exceeds the limit; all attempts fail with probability
//!   ≥ 0.95 when one does with ≥ 0.95^(1/attempts), so
//!   Δ = limit − the (1 − 0.95^(1/attempts)) quantile of the clean values.

use crate::baselines::Attempt;
use crate::checks::Check;
use std::path::{Path, PathBuf};

/// Arguments of `bench gate-stats`.
#[derive(Debug, Clone, clap::Args)]
pub struct GateStatsArgs {
    /// `bench ci` output folders (their gate.json; the first attempt of each counts).
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
    /// Attempts the gate makes (for the derived rates).
    #[arg(long, default_value_t = 3, value_name = "N")]
    pub attempts: u32,
    /// Judge each run's report.json again against this baseline's figures
    /// and limits, instead of reading the verdicts in its gate.json.
    #[arg(long, value_name = "FILE")]
    pub baseline: Option<PathBuf>,
}

/// The distribution of one check over the runs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CheckStats {
    /// The check.
    pub what: String,
    /// Its unit.
    pub unit: String,
    /// Runs that measured it.
    pub runs: usize,
    /// Minimum, median, 90th percentile and maximum.
    pub min: f64,
    /// Median.
    pub median: f64,
    /// 90th percentile (nearest rank).
    pub p90: f64,
    /// Maximum.
    pub max: f64,
    /// The limit (of the last run read).
    pub limit: f64,
    /// Runs whose value exceeded the limit.
    pub failed: usize,
    /// Expected rate at which noise alone fails the gate on this check.
    pub false_failure_rate: f64,
    /// The smallest added amount (in the check's unit) that fails the gate
    /// with 95 % probability.
    pub caught_with_95: f64,
}

/// Nearest-rank quantile of sorted values.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

/// The statistics of each check over `runs` (one check list per run).
pub fn stats(runs: &[Vec<Check>], attempts: u32) -> Vec<CheckStats> {
    let mut names: Vec<&str> = Vec::new();
    for c in runs.iter().flatten() {
        if !names.contains(&c.what.as_str()) {
            names.push(&c.what);
        }
    }
    let a = f64::from(attempts.max(1));
    names
        .iter()
        .map(|name| {
            let cs: Vec<&Check> = runs.iter().flatten().filter(|c| c.what == *name).collect();
            let mut v: Vec<f64> = cs
                .iter()
                .map(|c| c.value)
                .filter(|x| x.is_finite())
                .collect();
            v.sort_by(f64::total_cmp);
            let n = v.len().max(1) as f64;
            let limit = cs.last().map_or(f64::NAN, |c| c.limit);
            let failed = v.iter().filter(|&&x| x > limit).count();
            let per_attempt = if failed == 0 {
                3.0 / n
            } else {
                failed as f64 / n
            };
            // A stable check fails the gate on its first failure.
            let a = if cs.iter().any(|c| c.noise_sensitive) {
                a
            } else {
                1.0
            };
            let low = 1.0 - 0.95f64.powf(1.0 / a);
            let (min, median, p90, max, caught) = if v.is_empty() {
                (f64::NAN, f64::NAN, f64::NAN, f64::NAN, f64::NAN)
            } else {
                let clean_low = quantile(&v, low);
                (
                    v[0],
                    quantile(&v, 0.5),
                    quantile(&v, 0.9),
                    v[v.len() - 1],
                    (limit - clean_low).max(0.0),
                )
            };
            CheckStats {
                what: name.to_string(),
                unit: cs[0].unit.clone(),
                runs: v.len(),
                min,
                median,
                p90,
                max,
                limit,
                failed,
                false_failure_rate: per_attempt.min(1.0).powf(a),
                caught_with_95: caught,
            }
        })
        .collect()
}

/// The first attempt's checks of one `bench ci` output folder.
pub fn read_run(dir: &Path) -> anyhow::Result<Vec<Check>> {
    let p = dir.join("gate.json");
    let attempts: Vec<Attempt> = bench_report::input::read_json(&p, "a bench ci gate.json")?;
    Ok(attempts
        .into_iter()
        .next()
        .map(|a| a.checks)
        .unwrap_or_default())
}

/// The checks of one `bench ci` output folder judged again against `b`
/// (the gate's rules are pure: the same report gives the same verdicts).
pub fn rejudge(dir: &Path, b: &crate::checks::Baseline) -> anyhow::Result<Vec<Check>> {
    let p = dir.join("report.json");
    let r: bench_report::jitter::JitterReport =
        bench_report::input::read_json(&p, "a jitter report")?;
    let icount = dir.join("icount.json");
    let mut checks = match icount.exists() {
        true => {
            let steps: Vec<_> = bench_report::input::read_json(&icount, "a bench icount report")?;
            crate::checks::instruction_checks(&steps, Some(b))
        }
        false => Vec::new(),
    };
    checks.extend(crate::checks::hygiene_checks(&r, Some(b), &b.limits));
    checks.extend(crate::checks::timing_checks(&r, Some(b), &b.limits));
    checks.extend(crate::checks::outcome_checks(&r));
    Ok(checks)
}

/// Runs `bench gate-stats`.
pub fn run(args: &GateStatsArgs) -> anyhow::Result<u8> {
    let baseline = args
        .baseline
        .as_deref()
        .map(crate::baselines::read_baseline)
        .transpose()?;
    let runs = args
        .dirs
        .iter()
        .map(|d| match &baseline {
            Some(b) => rejudge(d, b),
            None => read_run(d),
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let s = stats(&runs, args.attempts);
    let w = s.iter().map(|c| c.what.len()).max().unwrap_or(5);
    println!(
        "{} runs; rates for --attempts {}\n{:<w$} {:>4} {:>9} {:>9} {:>9} {:>9} {:>9} {:>6} {:>10} {:>10}",
        runs.len(),
        args.attempts,
        "check",
        "runs",
        "min",
        "median",
        "p90",
        "max",
        "limit",
        "failed",
        "false-fail",
        "caught@95%"
    );
    for c in &s {
        println!(
            "{:<w$} {:>4} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>6} {:>10.1e} {:>10.3}{}",
            c.what,
            c.runs,
            c.min,
            c.median,
            c.p90,
            c.max,
            c.limit,
            c.failed,
            c.false_failure_rate,
            c.caught_with_95,
            if c.unit.is_empty() {
                String::new()
            } else {
                format!(" {}", c.unit)
            }
        );
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checks::CheckKind;

    #[test]
    fn distribution_rates_and_catch_size() {
        let runs: Vec<Vec<Check>> = (1..=30)
            .map(|i| {
                vec![Check::new("r", CheckKind::Timing, 1.0 + f64::from(i) / 100.0, 1.5).noisy()]
            })
            .collect();
        let s = &stats(&runs, 3)[0];
        assert_eq!((s.runs, s.failed), (30, 0));
        assert_eq!((s.min, s.max), (1.01, 1.30));
        assert_eq!(s.median, 1.15);
        // No failure in 30: bounded by (3/30)^3.
        assert!((s.false_failure_rate - 1e-3).abs() < 1e-12, "{s:?}");
        // The 1.7 % quantile of 30 values is the smallest: 1.5 - 1.01.
        assert!((s.caught_with_95 - 0.49).abs() < 1e-9, "{s:?}");
        let one_fails: Vec<Vec<Check>> = (0..10)
            .map(|i| {
                vec![
                    Check::new("r", CheckKind::Timing, if i == 0 { 2.0 } else { 1.0 }, 1.5).noisy(),
                ]
            })
            .collect();
        let s = &stats(&one_fails, 3)[0];
        assert_eq!(s.failed, 1);
        assert!((s.false_failure_rate - 1e-3).abs() < 1e-12);
        // A stable check fails the gate at its first failure: no power.
        let stable: Vec<Vec<Check>> = (0..10)
            .map(|i| {
                vec![Check::new(
                    "r",
                    CheckKind::Outcome,
                    if i == 0 { 2.0 } else { 1.0 },
                    1.5,
                )]
            })
            .collect();
        assert!((stats(&stable, 3)[0].false_failure_rate - 0.1).abs() < 1e-12);
    }
}
