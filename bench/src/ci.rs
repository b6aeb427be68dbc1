//! `bench ci`: a short real run that fails on a real regression and passes
//! on a noisy shared VM. It gates only on what is stable there:
//!
//! - compute-time percentiles (controller compute, plant cycle execution)
//!   against a committed baseline, with a generous tolerance: they are CPU
//!   work, not scheduling luck;
//! - zero misses caused by controller compute;
//! - latency as ratios to the floors measured in the same run (the VM's
//!   noise moves both), never as absolute figures: the plant's wake median
//!   against the floor's catches a lateness on every tick; its wake tail is
//!   compared window by window (the median second's p99), so that a few
//!   seconds of VM stall during the loop but not during the floors cannot
//!   fail it;
//! - the run completed and equals its offline replay to the last bit.
//!
//! Checks that VM noise can still move (the p99s, the ratios, misses blamed
//! on compute) fail the gate only when they fail in every attempt (default
//! 3): a real regression fails them every time. A stable check (the compute
//! p50s, the exit codes, the replay) fails the gate at once.

use crate::cli::ConfigArgs;
use crate::jitter::{self, JitterReport, JitterSettings, Placement};
use crate::load::LoadKind;
use crate::report;
use common::stats::us;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Default baseline file (relative to the repository root).
pub const DEFAULT_BASELINE: &str = "bench/ci-baseline.json";

/// Arguments of `bench ci`.
#[derive(Debug, Clone, clap::Args)]
pub struct CiArgs {
    #[command(flatten)]
    /// Configuration.
    pub config: ConfigArgs,
    /// Baseline to gate against.
    #[arg(long, default_value = DEFAULT_BASELINE, value_name = "FILE")]
    pub baseline: PathBuf,
    /// Measure and write the baseline instead of gating (see the README).
    #[arg(long)]
    pub write_baseline: bool,
    /// Loop time (s).
    #[arg(long, default_value_t = 20.0, value_name = "S")]
    pub duration: f64,
    /// Each floor's length (s).
    #[arg(long, default_value_t = 3.0, value_name = "S")]
    pub floor_seconds: f64,
    /// Attempts: noise-sensitive checks fail the gate only when they fail in every attempt.
    #[arg(long, default_value_t = 3, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=10))]
    pub attempts: u32,
    /// Output folder (default: out/ci-<UTC time>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// FAULT INJECTION (to show the gate works): busy-wait this long (us) in every controller cycle.
    #[arg(long, hide = true, default_value_t = 0, value_name = "US")]
    pub fault_busy_us: u64,
    /// FAULT INJECTION (to show the latency gate works): the plant wakes this long (us) after each tick.
    #[arg(long, hide = true, default_value_t = 0, value_name = "US")]
    pub fault_wake_late_us: u64,
}

/// A compute-time figure in the baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct BaselineFigure {
    /// Histogram name.
    pub name: String,
    /// Median (ns).
    pub p50_ns: u64,
    /// 99th percentile (ns).
    pub p99_ns: u64,
}

/// The committed baseline and the gate's limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Baseline {
    /// How it was made.
    pub note: String,
    /// Compute-time figures.
    pub compute: Vec<BaselineFigure>,
    /// Allowed: baseline × factor + slack.
    pub factor: f64,
    /// Allowed absolute slack (us) on top of the factor.
    pub slack_us: f64,
    /// Limit of the plant's wake p50 / the floor's wake p50 (a lateness on
    /// every tick: stalls cannot move a median).
    pub max_plant_wake_p50_over_floor: f64,
    /// Limit of the median window's plant wake p99 / the median window's floor p99.
    pub max_plant_wake_window_p99_over_floor: f64,
    /// Limit of state-to-torque p50 / ping-pong p50.
    pub max_state_to_torque_p50_over_pingpong: f64,
}

/// One gate check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// What is checked.
    pub what: String,
    /// Measured.
    pub value: String,
    /// Limit.
    pub limit: String,
    /// Passed?
    pub pass: bool,
    /// Can VM noise alone fail it? (Then only a failure in every attempt fails the gate.)
    pub noise_sensitive: bool,
}

/// One attempt's measurement and verdicts, as written to `gate.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// From 1.
    pub attempt: u32,
    /// Where its report is.
    pub dir: PathBuf,
    /// Its checks.
    pub checks: Vec<Check>,
}

/// What the attempts so far mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The last attempt passed every check.
    Pass,
    /// A stable check failed, or every attempt failed: a regression.
    Fail,
    /// Only noise-sensitive checks failed and attempts remain: measure again.
    MeasureAgain,
}

/// Decides after an attempt: pass when every check passed; fail at once on
/// a stable check; otherwise measure again while attempts remain.
pub fn verdict(checks: &[Check], attempt: u32, attempts: u32) -> Verdict {
    if checks.iter().all(|c| c.pass) {
        Verdict::Pass
    } else if checks.iter().any(|c| !c.pass && !c.noise_sensitive) || attempt >= attempts {
        Verdict::Fail
    } else {
        Verdict::MeasureAgain
    }
}

/// Evaluates the gate on one measurement.
pub fn gate(r: &JitterReport, b: &Baseline) -> Vec<Check> {
    let mut checks = Vec::new();
    let hists = crate::run::histograms(&r.run);
    for f in &b.compute {
        let Some(h) = hists.iter().find(|h| h.name == f.name) else {
            checks.push(Check {
                what: format!("{} present", f.name),
                value: "missing".into(),
                limit: "present".into(),
                pass: false,
                noise_sensitive: false,
            });
            continue;
        };
        for (label, base, got) in [
            ("p50", f.p50_ns, h.summary.p50_ns),
            ("p99", f.p99_ns, h.summary.p99_ns),
        ] {
            let limit = base as f64 * b.factor + b.slack_us * 1000.0;
            checks.push(Check {
                what: format!("{} {label}", f.name),
                value: format!("{} us", us(got)),
                limit: format!(
                    "{:.1} us (baseline {} us x {} + {} us)",
                    limit / 1000.0,
                    us(base),
                    b.factor,
                    b.slack_us
                ),
                pass: (got as f64) <= limit,
                // A median of CPU work does not move with a few stalls; a p99 can.
                noise_sensitive: label != "p50",
            });
        }
    }
    checks.push(Check {
        what: "misses caused by controller compute".into(),
        value: r.compute_misses().to_string(),
        limit: "0".into(),
        pass: r.compute_misses() == 0,
        // A VM stall between receive and send is blamed on compute.
        noise_sensitive: true,
    });
    for (what, v, limit) in [
        (
            "plant wake p50 / floor p50 (same run)",
            r.ratios.plant_wake_p50_over_floor,
            b.max_plant_wake_p50_over_floor,
        ),
        (
            "plant wake p99 / floor p99, median 1000-tick window",
            r.ratios.plant_wake_window_p99_over_floor,
            b.max_plant_wake_window_p99_over_floor,
        ),
        (
            "state-to-torque p50 / ping-pong p50 (same run)",
            r.ratios.state_to_torque_p50_over_pingpong,
            b.max_state_to_torque_p50_over_pingpong,
        ),
    ] {
        checks.push(Check {
            what: what.into(),
            value: format!("{v:.2}"),
            limit: format!("{limit:.2}"),
            pass: v.is_finite() && v <= limit,
            noise_sensitive: true,
        });
    }
    let completed = r.run.exit_codes.plant == Some(0) && r.run.exit_codes.controller == Some(0);
    checks.push(Check {
        what: "run completed (exit codes plant, controller)".into(),
        value: {
            let code = |c: Option<i32>| c.map_or("killed".to_string(), |c| c.to_string());
            format!(
                "{}, {}",
                code(r.run.exit_codes.plant),
                code(r.run.exit_codes.controller)
            )
        },
        limit: "0, 0".into(),
        pass: completed,
        noise_sensitive: false,
    });
    let replay = r.run.replay.as_ref().map(|x| x.identical).unwrap_or(false);
    checks.push(Check {
        what: "run equals its offline replay".into(),
        value: if replay {
            "identical".into()
        } else {
            "differs or not replayable".into()
        },
        limit: "identical".into(),
        pass: replay,
        noise_sensitive: false,
    });
    checks
}

/// Runs `bench ci`; 0 when every check passes, 1 otherwise.
pub fn run(args: &CiArgs) -> anyhow::Result<u8> {
    let cfg = args.config.load(&[])?;
    let dir = report::prepare_out_dir(
        &args
            .out
            .clone()
            .unwrap_or_else(|| report::default_out_dir("ci")),
    )?;
    common::signals::install_stop_handlers()?;
    let baseline: Option<Baseline> = if args.write_baseline {
        None
    } else {
        let text = std::fs::read_to_string(&args.baseline)
            .map_err(|e| anyhow::anyhow!("cannot read the baseline {}: {e} (run from the repository root, or pass --baseline)", args.baseline.display()))?;
        Some(
            serde_json::from_str(&text).map_err(|e| {
                anyhow::anyhow!("baseline {} is invalid: {e}", args.baseline.display())
            })?,
        )
    };
    let mut extras = crate::run::ChildExtras::default();
    if args.fault_busy_us > 0 {
        extras.controller = vec!["--fault-busy-us".into(), args.fault_busy_us.to_string()];
        eprintln!(
            "bench ci: FAULT INJECTION: {} us busy wait in every controller cycle",
            args.fault_busy_us
        );
    }
    if args.fault_wake_late_us > 0 {
        extras.plant = vec![
            "--fault-wake-late-us".into(),
            args.fault_wake_late_us.to_string(),
        ];
        eprintln!(
            "bench ci: FAULT INJECTION: the plant wakes {} us after each tick",
            args.fault_wake_late_us
        );
    }
    let s = JitterSettings {
        duration_s: args.duration,
        floor_s: args.floor_seconds,
        strategy: cfg.controller.wait,
        placement: Placement::SameCore,
        load: LoadKind::None,
        load_cpus: Vec::new(),
        cyclictest: false,
        observer: true,
        extras,
        progress: true,
    };
    let measure = |dir: &std::path::Path| -> anyhow::Result<JitterReport> {
        let r = jitter::measure(&cfg, &args.config, &s, dir)?;
        print!("{}", jitter::summary_text(&r));
        let problems = jitter::write_cell(dir, &r);
        if !problems.is_empty() {
            anyhow::bail!("the gate's report is incomplete: {}", problems.join("; "));
        }
        Ok(r)
    };
    if args.write_baseline {
        let r = measure(&dir)?;
        let hists = crate::run::histograms(&r.run);
        let fig = |name: &str| -> anyhow::Result<BaselineFigure> {
            let h = hists
                .iter()
                .find(|h| h.name == name)
                .ok_or_else(|| anyhow::anyhow!("{name} missing from the run"))?;
            Ok(BaselineFigure {
                name: name.into(),
                p50_ns: h.summary.p50_ns,
                p99_ns: h.summary.p99_ns,
            })
        };
        let b = Baseline {
            note: format!(
                "written by `bench ci --write-baseline --duration {}` ({} trials of {} s); refresh after a deliberate change of the compute path",
                args.duration, r.run.config.task.trials, r.run.config.task.trial_seconds
            ),
            compute: vec![fig(controller::process::hist::COMPUTE)?, fig(plant::process::hist::CYCLE_EXEC)?],
            factor: 3.0,
            slack_us: 50.0,
            max_plant_wake_p50_over_floor: 3.0,
            max_plant_wake_window_p99_over_floor: 4.0,
            max_state_to_torque_p50_over_pingpong: 3.0,
        };
        report::write_atomic(
            &args.baseline,
            format!("{}\n", serde_json::to_string_pretty(&b)?).as_bytes(),
        )?;
        println!("baseline written to {}", args.baseline.display());
        return Ok(0);
    }
    let b = baseline.expect("read above");
    let mut attempts: Vec<Attempt> = Vec::new();
    let verdict = loop {
        let n = attempts.len() as u32 + 1;
        let attempt_dir = if n == 1 {
            dir.clone()
        } else {
            report::prepare_out_dir(&dir.join(format!("attempt-{n}")))?
        };
        if args.attempts > 1 {
            eprintln!("== attempt {n} of at most {}", args.attempts);
        }
        let r = measure(&attempt_dir)?;
        let checks = gate(&r, &b);
        print_checks(&checks);
        println!("report: {}", attempt_dir.display());
        let v = verdict(&checks, n, args.attempts);
        attempts.push(Attempt {
            attempt: n,
            dir: attempt_dir,
            checks,
        });
        if v != Verdict::MeasureAgain {
            break v;
        }
        let noisy: Vec<String> = attempts[attempts.len() - 1]
            .checks
            .iter()
            .filter(|c| !c.pass)
            .map(|c| format!("{} = {} (limit {})", c.what, c.value, c.limit))
            .collect();
        eprintln!(
            "bench ci: attempt {n} failed only noise-sensitive checks ({}); measuring again",
            noisy.join("; ")
        );
        if common::signals::stop_requested() {
            break Verdict::Fail;
        }
    };
    report::write_atomic(
        &dir.join("gate.json"),
        serde_json::to_string_pretty(&attempts)?.as_bytes(),
    )?;
    let last = attempts.last().expect("one attempt at least");
    if verdict == Verdict::Pass {
        println!(
            "bench ci: PASS ({} checks, attempt {} of at most {})",
            last.checks.len(),
            last.attempt,
            args.attempts
        );
        Ok(0)
    } else {
        for c in last.checks.iter().filter(|c| !c.pass) {
            eprintln!(
                "bench ci: FAIL: {} = {} exceeds {}",
                c.what, c.value, c.limit
            );
        }
        if last.checks.iter().all(|c| c.pass || c.noise_sensitive) {
            eprintln!(
                "bench ci: noise-sensitive checks failed in every one of {} attempts: a regression, not luck",
                last.attempt
            );
        }
        Ok(1)
    }
}

fn print_checks(checks: &[Check]) {
    let width = |f: fn(&Check) -> &str, min: usize| {
        checks
            .iter()
            .map(|c| f(c).len())
            .max()
            .unwrap_or(0)
            .max(min)
    };
    let (w1, w2, w3) = (
        width(|c| &c.what, 4),
        width(|c| &c.value, 8),
        width(|c| &c.limit, 5),
    );
    println!(
        "{:<w1$} {:>w2$}  {:<w3$} verdict",
        "gate", "measured", "limit"
    );
    for c in checks {
        println!(
            "{:<w1$} {:>w2$}  {:<w3$} {}",
            c.what,
            c.value,
            c.limit,
            if c.pass { "pass" } else { "FAIL" }
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(pass: bool, noise_sensitive: bool) -> Check {
        Check {
            what: "x".into(),
            value: "1".into(),
            limit: "0".into(),
            pass,
            noise_sensitive,
        }
    }

    #[test]
    fn stable_failures_fail_at_once_noisy_ones_only_in_every_attempt() {
        let all_pass = [check(true, false), check(true, true)];
        assert_eq!(verdict(&all_pass, 1, 3), Verdict::Pass);
        let stable_fails = [check(false, false), check(true, true)];
        assert_eq!(verdict(&stable_fails, 1, 3), Verdict::Fail);
        let both_fail = [check(false, false), check(false, true)];
        assert_eq!(verdict(&both_fail, 1, 3), Verdict::Fail);
        let noisy_fails = [check(true, false), check(false, true)];
        assert_eq!(verdict(&noisy_fails, 1, 3), Verdict::MeasureAgain);
        assert_eq!(verdict(&noisy_fails, 2, 3), Verdict::MeasureAgain);
        assert_eq!(verdict(&noisy_fails, 3, 3), Verdict::Fail);
        assert_eq!(verdict(&noisy_fails, 1, 1), Verdict::Fail);
    }

    #[test]
    fn committed_baseline_parses() {
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/ci-baseline.json"))
                .unwrap();
        let b: Baseline = serde_json::from_str(&text).unwrap();
        assert_eq!(b.compute.len(), 2);
        assert!(b.max_plant_wake_p50_over_floor > 1.0);
        assert!(b.max_plant_wake_window_p99_over_floor > 1.0);
    }
}
