//! `bench ci`: the CI gate. It measures and decides; [`crate::gate`] holds
//! the rules and [`crate::gate_output`] the JUnit and Markdown writers.
//!
//! One gate run:
//! 1. reads the committed baseline (missing or damaged: exit 2);
//! 2. compares this machine's fingerprint with the baseline's: on another
//!    machine the timing checks are reported but not judged, unless
//!    `--any-machine`;
//! 3. counts instructions per controller and plant step under valgrind
//!    (deterministic, once);
//! 4. runs the loop beside its floors (`bench jitter`'s measurement), and
//!    judges hygiene, timing and outcome;
//! 5. measures again while only noise-sensitive checks failed and attempts
//!    remain: a real regression fails every attempt.
//!
//! Exit codes: 0 pass, 1 regression, 2 the gate could not judge.

use crate::cli::ConfigArgs;
use crate::gate::{self, Baseline, BaselineFigure, Check, HygieneFigure, Limits, Process, Verdict};
use crate::gate_output::{self, GateSummary};
use crate::icount::{self, StepInstructions, StepKind};
use crate::jitter::{self, JitterReport, JitterSettings, Placement};
use crate::load::LoadKind;
use crate::machine::{Fingerprint, GIT_DESCRIBE};
use crate::report;
use anyhow::Context;
use common::stats::{self, Series};
use controller::hygiene_fault::HygieneFault;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Default baseline file (relative to the repository root).
pub const DEFAULT_BASELINE: &str = "bench/ci-baseline.json";

/// Exit code when the gate could not judge (usage, a missing or damaged baseline, a missing tool).
pub const EXIT_TOOL_ERROR: u8 = 2;

/// Arguments of `bench ci`.
#[derive(Debug, Clone, clap::Args)]
pub struct CiArgs {
    #[command(flatten)]
    /// Configuration.
    pub config: ConfigArgs,
    /// Baseline to gate against.
    #[arg(long, default_value = DEFAULT_BASELINE, value_name = "FILE")]
    pub baseline: PathBuf,
    /// Measure and write the baseline instead of gating (docs/ci-gate.md).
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
    /// Also write the verdict as JUnit XML (one test case per check).
    #[arg(long, value_name = "FILE")]
    pub junit: Option<PathBuf>,
    /// Also write the verdict as a Markdown table (PR comment, job summary).
    #[arg(long, value_name = "FILE")]
    pub summary_md: Option<PathBuf>,
    /// Skip the instruction-count gate (no valgrind). Said loudly in the verdict.
    #[arg(long)]
    pub no_icount: bool,
    /// Judge the timing checks even when this machine differs from the baseline's.
    #[arg(long)]
    pub any_machine: bool,
    /// Background load during the loop (`stalls` is the stall generator the limits were measured under).
    #[arg(long, value_enum, default_value_t = LoadKind::None)]
    pub load: LoadKind,
    /// FAULT INJECTION (to show the gate works): busy-wait this long (us) in every controller cycle.
    #[arg(long, hide = true, default_value_t = 0, value_name = "US")]
    pub fault_busy_us: u64,
    /// FAULT INJECTION (to show the latency gate works): the plant wakes this long (us) after each tick.
    #[arg(long, hide = true, default_value_t = 0, value_name = "US")]
    pub fault_wake_late_us: u64,
    /// FAULT INJECTION (to show the hygiene gate works): one allocation, write, contended lock or fresh page per controller cycle.
    #[arg(long, hide = true, value_enum, value_name = "KIND")]
    pub fault_hygiene: Option<HygieneFault>,
    /// FAULT INJECTION (to show the instruction gate works): this many percent more arithmetic per counted step.
    #[arg(long, hide = true, default_value_t = 0, value_name = "P")]
    pub fault_extra_percent: u32,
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

/// Reads and parses the baseline; a missing or damaged file is an error (exit 2).
pub fn read_baseline(path: &Path) -> anyhow::Result<Baseline> {
    let text = std::fs::read_to_string(path).with_context(|| {
        format!(
            "cannot read the baseline {} (run from the repository root, pass --baseline, or write one with --write-baseline)",
            path.display()
        )
    })?;
    serde_json::from_str(&text).with_context(|| {
        format!(
            "the baseline {} is damaged or from another version; write it again with --write-baseline",
            path.display()
        )
    })
}

/// The loop settings of the gate: the controller's strategy, both on one core.
fn settings(args: &CiArgs, strategy: common::config::WaitStrategy) -> JitterSettings {
    let mut extras = crate::run::ChildExtras::default();
    if args.fault_busy_us > 0 {
        extras.controller = vec!["--fault-busy-us".into(), args.fault_busy_us.to_string()];
        eprintln!(
            "bench ci: FAULT INJECTION: {} us busy wait in every controller cycle",
            args.fault_busy_us
        );
    }
    if let Some(k) = args.fault_hygiene {
        extras
            .controller
            .extend(["--fault-hygiene".to_string(), k.name().to_string()]);
        eprintln!(
            "bench ci: FAULT INJECTION: one {} regression in every controller cycle",
            k.name()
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
    JitterSettings {
        duration_s: args.duration,
        floor_s: args.floor_seconds,
        strategy,
        placement: Placement::SameCore,
        load: args.load,
        load_cpus: Vec::new(),
        cyclictest: false,
        observer: true,
        extras,
        progress: true,
    }
}

/// Counts instructions per step, or None with --no-icount.
fn count_instructions(args: &CiArgs, dir: &Path) -> anyhow::Result<Option<Vec<StepInstructions>>> {
    if args.no_icount {
        eprintln!("bench ci: WARNING: --no-icount: the instruction-count gate is SKIPPED");
        return Ok(None);
    }
    if args.fault_extra_percent > 0 {
        eprintln!(
            "bench ci: FAULT INJECTION: {} % more arithmetic per counted step",
            args.fault_extra_percent
        );
    }
    eprintln!(
        "instruction counts under valgrind: {} steps of each kind",
        icount::DEFAULT_STEPS
    );
    let counts = StepKind::ALL
        .iter()
        .map(|&k| icount::measure(k, icount::DEFAULT_STEPS, args.fault_extra_percent, dir))
        .collect::<Result<Vec<_>, _>>()?;
    report::write_atomic(
        &dir.join("icount.json"),
        serde_json::to_string_pretty(&counts)?.as_bytes(),
    )?;
    Ok(Some(counts))
}

/// Runs `bench ci`: 0 pass, 1 regression; an error means exit 2.
pub fn run(args: &CiArgs) -> anyhow::Result<u8> {
    let cfg = args.config.load(&[])?;
    let baseline = if args.write_baseline {
        None
    } else {
        Some(read_baseline(&args.baseline)?)
    };
    let dir = report::out_dir(args.out.as_deref(), "ci")?;
    common::signals::install_stop_handlers()?;
    if let Err(why) = common::hygiene::ensure_tracefs() {
        eprintln!("bench ci: note: {why}; system calls are counted for the read/write family only");
    }
    let counts = count_instructions(args, &dir)?;
    let s = settings(args, cfg.controller.wait);
    let measure = |dir: &Path| -> anyhow::Result<JitterReport> {
        let r = jitter::measure(&cfg, &s, dir)?;
        print!("{}", jitter::summary_text(&r));
        let problems = jitter::write_cell(dir, &r);
        if !problems.is_empty() {
            anyhow::bail!("the gate's report is incomplete: {}", problems.join("; "));
        }
        Ok(r)
    };
    let Some(b) = baseline else {
        return write_baseline(args, &measure(&dir)?, counts.unwrap_or_default());
    };
    let mut notes = machine_notes(&b, args);
    if counts.is_none() {
        notes.push("instruction-count gate SKIPPED (--no-icount)".into());
    } else if b.instructions.is_empty() {
        anyhow::bail!("the baseline {} has no instruction counts (written with --no-icount); write it again, or pass --no-icount", args.baseline.display());
    }
    let timing_gated = notes.iter().all(|n| !n.starts_with("other machine")) || args.any_machine;
    let icount_checks = counts
        .as_ref()
        .map_or(Vec::new(), |c| gate::instruction_checks(c, &b));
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
        let mut checks = icount_checks.clone();
        checks.extend(gate::hygiene_checks(&r, &b));
        checks.extend(gate::timing_checks(&r, &b, timing_gated));
        checks.extend(gate::outcome_checks(&r));
        print_checks(&checks);
        println!("report: {}", attempt_dir.display());
        let v = gate::verdict(&checks, n, args.attempts);
        attempts.push(Attempt {
            attempt: n,
            dir: attempt_dir,
            checks,
        });
        if v != Verdict::MeasureAgain {
            break v;
        }
        let failed = attempts[attempts.len() - 1]
            .checks
            .iter()
            .filter(|c| c.failed());
        let noisy: Vec<String> = failed
            .map(|c| format!("{} = {} (limit {})", c.what, c.value_text(), c.limit_text()))
            .collect();
        eprintln!(
            "bench ci: attempt {n} failed only noise-sensitive checks ({}); measuring again",
            noisy.join("; ")
        );
        if common::signals::stop_requested() {
            break Verdict::Fail;
        }
    };
    finish(args, &dir, &attempts, verdict == Verdict::Pass, &notes)
}

/// Why the timing checks may not be judged, and other notes for the verdict.
fn machine_notes(b: &Baseline, args: &CiArgs) -> Vec<String> {
    let here = Fingerprint::of(Path::new("/"));
    let diff = here.differences(&b.fingerprint);
    if diff.is_empty() {
        return Vec::new();
    }
    let what = if args.any_machine {
        "judged anyway (--any-machine)"
    } else {
        "reported, not judged (pass --any-machine to judge them)"
    };
    let note = format!("other machine than the baseline's ({}): timing checks {what}; deterministic checks are judged", diff.join("; "));
    eprintln!("bench ci: NOTE: {note}");
    vec![note]
}

/// Writes gate.json, JUnit and Markdown, prints the verdict; returns the exit code.
fn finish(
    args: &CiArgs,
    dir: &Path,
    attempts: &[Attempt],
    pass: bool,
    notes: &[String],
) -> anyhow::Result<u8> {
    report::write_atomic(
        &dir.join("gate.json"),
        serde_json::to_string_pretty(attempts)?.as_bytes(),
    )?;
    let last = attempts.last().expect("one attempt at least");
    let summary = GateSummary {
        checks: &last.checks,
        attempt: last.attempt,
        attempts: args.attempts,
        pass,
        notes,
        build: GIT_DESCRIBE,
    };
    if let Some(p) = &args.junit {
        report::write_atomic(p, gate_output::junit_xml(&summary).as_bytes())
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    if let Some(p) = &args.summary_md {
        report::write_atomic(p, gate_output::summary_markdown(&summary).as_bytes())
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    for n in notes {
        println!("note: {n}");
    }
    if pass {
        println!(
            "bench ci: PASS ({} checks, attempt {} of at most {})",
            last.checks.len(),
            last.attempt,
            args.attempts
        );
        return Ok(0);
    }
    for c in last.checks.iter().filter(|c| c.failed()) {
        eprintln!(
            "bench ci: FAIL: {} = {} exceeds {} ({})",
            c.what,
            c.value_text(),
            c.limit_text(),
            c.basis
        );
    }
    if last.checks.iter().all(|c| !c.failed() || c.noise_sensitive) {
        eprintln!("bench ci: noise-sensitive checks failed in every one of {} attempts: a regression, not luck", last.attempt);
    }
    Ok(1)
}

/// The limits the committed baseline carries (docs/ci-gate.md: how they were set).
pub fn default_limits() -> Limits {
    Limits {
        compute_factor: 2.0,
        compute_slack_us: 3.0,
        instructions_tolerance_percent: 2.0,
        ipc_allocations_margin_per_cycle: 0.1,
        switches_margin_per_cycle: 0.1,
        syscalls_margin_per_cycle: 0.5,
        max_plant_wake_p50_over_floor: 1.5,
        max_plant_wake_window_p99_over_floor: 5.0,
        max_state_to_torque_p50_over_pingpong: 2.0,
    }
}

fn write_baseline(
    args: &CiArgs,
    r: &JitterReport,
    instructions: Vec<StepInstructions>,
) -> anyhow::Result<u8> {
    let hists = crate::run::histograms(&r.run);
    let fig = |series: Series| -> anyhow::Result<BaselineFigure> {
        let name = series.name();
        let h = stats::find(&hists, series)
            .ok_or_else(|| anyhow::anyhow!("{name} missing from the run"))?;
        Ok(BaselineFigure {
            name: name.into(),
            p50_ns: h.summary.p50_ns,
            p99_ns: h.summary.p99_ns,
        })
    };
    let hygiene = Process::ALL
        .iter()
        .map(|&p| hygiene_figure(r, p))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let b = Baseline {
        note: format!(
            "written by `bench ci --write-baseline --duration {}` ({} trials of {} s); refresh after a deliberate change of the real-time path",
            args.duration, r.run.config.task.trials, r.run.config.task.trial_seconds
        ),
        build: GIT_DESCRIBE.into(),
        fingerprint: Fingerprint::of(Path::new("/")),
        strategy: r.strategy,
        compute: vec![fig(Series::ControllerCompute)?, fig(Series::PlantCycleExec)?],
        instructions,
        hygiene,
        limits: default_limits(),
    };
    report::write_atomic(
        &args.baseline,
        format!("{}\n", serde_json::to_string_pretty(&b)?).as_bytes(),
    )?;
    println!("baseline written to {}", args.baseline.display());
    Ok(0)
}

fn hygiene_figure(r: &JitterReport, p: Process) -> anyhow::Result<HygieneFigure> {
    let (h, a) = gate::hygiene_of(r, p)
        .ok_or_else(|| anyhow::anyhow!("the {} report is missing", p.name()))?;
    anyhow::ensure!(
        h.cycles > 0 && a.cycles > 0,
        "the {} counted no cycle after its warm-up",
        p.name()
    );
    Ok(HygieneFigure {
        process: p,
        ipc_allocations_per_cycle: a.ipc_count as f64 / a.cycles as f64,
        syscalls_per_cycle: h.counts.syscalls.map(|n| h.per_cycle(n)),
        read_write_syscalls_per_cycle: h
            .per_cycle(h.counts.read_syscalls.unwrap_or(0) + h.counts.write_syscalls.unwrap_or(0)),
    })
}

fn print_checks(checks: &[Check]) {
    let rows: Vec<[String; 4]> = checks
        .iter()
        .map(|c| {
            let v = if !c.gated {
                "not judged"
            } else if c.pass {
                "pass"
            } else {
                "FAIL"
            };
            [
                c.what.clone(),
                c.value_text(),
                c.limit_text(),
                v.to_string(),
            ]
        })
        .collect();
    let w = |i: usize, min: usize| rows.iter().map(|r| r[i].len()).max().unwrap_or(0).max(min);
    let (w0, w1, w2) = (w(0, 4), w(1, 8), w(2, 5));
    println!(
        "{:<w0$} {:>w1$}  {:>w2$}  verdict",
        "gate", "measured", "limit"
    );
    for r in rows {
        println!("{:<w0$} {:>w1$}  {:>w2$}  {}", r[0], r[1], r[2], r[3]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn committed_baseline_parses_and_carries_every_family() {
        let b = read_baseline(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/ci-baseline.json"
        )))
        .unwrap();
        assert_eq!(b.compute.len(), 2);
        assert_eq!(b.instructions.len(), 2);
        assert_eq!(b.hygiene.len(), 2);
        assert_eq!(
            b.limits,
            default_limits(),
            "the committed limits are the documented ones"
        );
    }

    #[test]
    fn missing_and_damaged_baselines_are_errors() {
        let d = std::env::temp_dir().join(format!("ci-baseline-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let e = read_baseline(&d.join("none.json")).unwrap_err();
        assert!(
            format!("{e:#}").contains("cannot read the baseline"),
            "{e:#}"
        );
        std::fs::write(d.join("bad.json"), "{\"note\": 1").unwrap();
        let e = read_baseline(&d.join("bad.json")).unwrap_err();
        assert!(format!("{e:#}").contains("damaged"), "{e:#}");
    }
}
