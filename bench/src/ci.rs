//! `bench ci`: the CI gate, in two modes. It measures; [`bench_gate`]
//! judges (`checks` and `baselines` hold the stored-baseline rules, `judge`
//! the A/B comparison whose rounds [`crate::ab`] runs, and `output` the
//! JUnit and Markdown writers).
//!
//! **A/B** (`--against REV`, for ephemeral runners): the base revision is
//! built and run beside this build on the same machine, in the same job;
//! every figure is judged by the difference between the two ([`crate::ab`]).
//!
//! **Stored baseline** (for a fixed runner):
//! 1. picks this machine's baseline from `bench/baselines/` by fingerprint
//!    (a damaged file: exit 2);
//! 2. counts instructions per controller and plant step under valgrind;
//! 3. runs the loop beside its floors (`bench jitter`'s measurement), and
//!    judges hygiene, timing and outcome. With no baseline of this
//!    machine, only the checks with absolute rules are judged (allocations
//!    by project code, page faults, switches, the same-run floor ratios,
//!    compute misses, the outcome); the ones that compare with stored
//!    figures are reported as not judged, with how to get them judged;
//! 4. measures again while only noise-sensitive checks failed and attempts
//!    remain: a real regression fails every attempt.
//!
//! Exit codes: 0 pass, 1 regression, 2 the gate could not judge.

use crate::ab::{self, side::SideFaults};
use crate::lab::icount;
use crate::lab::jitter::{self, JitterSettings};
use anyhow::Context;
use bench_gate::ab_report::AbMode;
use bench_gate::baselines::{choose_reference, default_limits, Attempt};
use bench_gate::checks::{self as gate, Baseline, BaselineFigure, Check, HygieneFigure, Verdict};
use bench_gate::output::{GateFiles, GateSummary};
use bench_report::files as report;
use bench_report::icount::{StepInstructions, StepKind};
use bench_report::jitter::{JitterReport, Placement};
use bench_report::load::LoadKind;
use bench_report::provenance::{Fingerprint, GIT_DESCRIBE};
use bench_report::run::Process;
use loop_platform::cli::ConfigArgs;
use loop_stats::{self as stats, Series};
use std::path::{Path, PathBuf};

/// Default baseline folder (relative to the repository root): one file per machine.
pub const DEFAULT_BASELINE: &str = "bench/baselines";

/// Exit code when the gate could not judge (usage, a missing or damaged baseline, a missing tool).
pub const EXIT_TOOL_ERROR: u8 = 2;

/// Arguments of `bench ci`.
#[derive(Debug, Clone, clap::Args)]
pub struct CiArgs {
    #[command(flatten)]
    /// Configuration.
    pub config: ConfigArgs,
    /// A/B mode: judge this build against revision REV (a commit, a tag,
    /// `HEAD~1`, `merge-base:origin/main` for where HEAD forked), built and run here.
    #[arg(long, value_name = "REV")]
    pub against: Option<String>,
    /// A/B mode: the candidate is revision REV instead of this build.
    #[arg(long, value_name = "REV", requires = "against")]
    pub candidate: Option<String>,
    /// A/B mode: paired rounds.
    #[arg(long, default_value_t = 10, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=200))]
    pub rounds: u32,
    /// A/B mode: loop time of each side in each round (s).
    #[arg(long, default_value_t = 3.0, value_name = "S")]
    pub round_seconds: f64,
    /// A/B mode: both loops at once on their own cores (duet), or one after the other.
    #[arg(long, value_enum, default_value_t = AbMode::Duet)]
    pub ab_mode: AbMode,
    /// A/B mode: where revisions are built and cached (default: <repository>/target/ci-ab).
    #[arg(long, value_name = "DIR")]
    pub build_dir: Option<PathBuf>,
    /// A/B mode: build and cache the revisions, then exit without a round
    /// (a CI builds them while other work runs, and gates later).
    #[arg(long, requires = "against")]
    pub build_only: bool,
    /// Baselines: a folder with one file per machine, chosen by fingerprint, or one file.
    #[arg(long, default_value = DEFAULT_BASELINE, value_name = "PATH")]
    pub baseline: PathBuf,
    /// Measure and write this machine's baseline instead of gating (into the folder, or the file given).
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
    /// Judge every check against a baseline of another machine (one file, or a folder holding one).
    #[arg(long)]
    pub any_machine: bool,
    /// Background load during the loop (`stalls` is the stall generator the limits were measured under).
    #[arg(long, value_enum, default_value_t = LoadKind::None)]
    pub load: LoadKind,
    #[command(flatten)]
    /// Faults (the candidate's only, in A/B mode).
    pub faults: SideFaults,
    /// FAULT INJECTION (to show the instruction gate works): this many percent more arithmetic per counted step.
    #[arg(long, hide = true, default_value_t = 0, value_name = "P")]
    pub fault_extra_percent: u32,
}

/// The loop settings of the gate: the controller's strategy, both on one core.
fn settings(args: &CiArgs, strategy: loop_core::config::WaitStrategy) -> JitterSettings {
    let extras = args.faults.child_extras();
    for f in args.faults.describe() {
        eprintln!("bench ci: FAULT INJECTION: {f}");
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
    loop_platform::fsutil::write_atomic(
        &dir.join("icount.json"),
        serde_json::to_string_pretty(&counts)?.as_bytes(),
    )?;
    Ok(Some(counts))
}

/// Runs `bench ci`: 0 pass, 1 regression; an error means exit 2.
pub fn run(args: &CiArgs) -> anyhow::Result<u8> {
    if let Some(against) = &args.against {
        return run_against(args, against);
    }
    let cfg = args.config.load(&[])?;
    if !cfg.robot.urdf.is_empty() {
        return Err(loop_core::ConfigError::Invalid {
            key: "robot.urdf".into(),
            value: format!("{:?}", cfg.robot.urdf),
            rule: "names a URDF robot: the committed baselines are the closed-form PUMA-3 loop's; `bench ci --robot NAME --against REV` gates any robot, A/B on this machine".into(),
        }
        .into());
    }
    let here = Fingerprint::of(Path::new("/"));
    let reference = if args.write_baseline {
        None
    } else {
        Some(choose_reference(&args.baseline, &here, args.any_machine)?)
    };
    let dir = report::out_dir(args.out.as_deref(), "ci")?;
    loop_platform::signals::install_stop_handlers()?;
    if let Err(why) = loop_platform::thread_counters::ensure_tracefs() {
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
    let Some(reference) = reference else {
        return write_baseline(args, &here, &measure(&dir)?, counts.unwrap_or_default());
    };
    let mut notes = reference.notes.clone();
    for n in &notes {
        eprintln!("bench ci: NOTE: {n}");
    }
    let b = reference.baseline.as_ref().map(|(_, b)| b);
    if counts.is_none() {
        notes.push("instruction-count gate SKIPPED (--no-icount)".into());
    } else if let Some((path, b)) = &reference.baseline {
        if b.instructions.is_empty() {
            anyhow::bail!("the baseline {} has no instruction counts (written with --no-icount); write it again, or pass --no-icount", path.display());
        }
    }
    let icount_checks = counts
        .as_ref()
        .map_or(Vec::new(), |c| gate::instruction_checks(c, b));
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
        checks.extend(gate::hygiene_checks(&r, b, &reference.limits));
        checks.extend(gate::timing_checks(&r, b, &reference.limits));
        checks.extend(gate::outcome_checks(&r));
        print_checks(&checks);
        println!("report: {}", attempt_dir.display());
        attempts.push(Attempt {
            attempt: n,
            dir: attempt_dir,
            checks,
        });
        let history: Vec<&[Check]> = attempts.iter().map(|a| a.checks.as_slice()).collect();
        let v = gate::verdict(&history, args.attempts);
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
            "bench ci: attempt {n} failed only noise-sensitive checks ({}); measuring again (a check fails the gate when it fails in every attempt)",
            noisy.join("; ")
        );
        if loop_platform::signals::stop_requested() {
            break Verdict::Fail;
        }
    };
    finish(args, &dir, &attempts, verdict == Verdict::Pass, &notes)
}

/// `bench ci --against REV`: the A/B gate.
fn run_against(args: &CiArgs, against: &str) -> anyhow::Result<u8> {
    anyhow::ensure!(
        !args.write_baseline,
        "--write-baseline stores figures, --against needs none: give one of them"
    );
    // The configuration must load here, so that a bad key is exit 2 before any build.
    let cfg = args.config.load(&[])?;
    let icount_robot = match (&args.config.robot, cfg.robot.urdf.is_empty()) {
        (_, true) => None,
        (Some(name), false) => Some(name.clone()),
        (None, false) => {
            return Err(loop_core::ConfigError::Invalid {
                key: "robot.urdf".into(),
                value: format!("{:?}", cfg.robot.urdf),
                rule: "names a URDF robot from --config: give it as --robot NAME, which both builds' instruction counts take too".into(),
            }
            .into())
        }
    };
    let settings = ab::AbSettings {
        against: against.to_string(),
        candidate: args.candidate.clone(),
        build_dir: args.build_dir.clone(),
        rounds: args.rounds,
        round_seconds: args.round_seconds,
        mode: args.ab_mode,
        icount: !args.no_icount,
        faults: args.faults.clone(),
        fault_extra_percent: args.fault_extra_percent,
        config_args: args.config.to_args(&[]),
        icount_robot,
    };
    if args.build_only {
        return ab::build_only(&settings);
    }
    let dir = report::out_dir(args.out.as_deref(), "ci")?;
    if let Err(why) = loop_platform::thread_counters::ensure_tracefs() {
        eprintln!("bench ci: note: {why}; system calls are counted for the read/write family only");
    }
    ab::run(&settings, &dir, &gate_files(args))
}

/// The JUnit and Markdown files asked for.
fn gate_files(args: &CiArgs) -> GateFiles {
    GateFiles {
        junit: args.junit.clone(),
        summary_md: args.summary_md.clone(),
    }
}

/// Writes gate.json, JUnit and Markdown, prints the verdict; returns the exit code.
fn finish(
    args: &CiArgs,
    dir: &Path,
    attempts: &[Attempt],
    pass: bool,
    notes: &[String],
) -> anyhow::Result<u8> {
    loop_platform::fsutil::write_atomic(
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
    gate_files(args).write(&summary)?;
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

/// Writes this machine's baseline: into the folder `args.baseline` as
/// `<fingerprint>.json` (replacing this machine's file), or to the file given.
fn write_baseline(
    args: &CiArgs,
    here: &Fingerprint,
    r: &JitterReport,
    instructions: Vec<StepInstructions>,
) -> anyhow::Result<u8> {
    let hists = bench_report::run::histograms(&r.run);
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
        fingerprint: here.clone(),
        strategy: r.strategy,
        compute: vec![fig(Series::ControllerCompute)?, fig(Series::PlantCycleExec)?],
        instructions,
        hygiene,
        limits: default_limits(),
    };
    let is_file = args.baseline.extension().is_some_and(|x| x == "json");
    let path = if is_file {
        args.baseline.clone()
    } else {
        std::fs::create_dir_all(&args.baseline)
            .with_context(|| format!("creating {}", args.baseline.display()))?;
        args.baseline.join(here.file_name())
    };
    loop_platform::fsutil::write_atomic(
        &path,
        format!("{}\n", serde_json::to_string_pretty(&b)?).as_bytes(),
    )?;
    println!("baseline written to {}", path.display());
    Ok(0)
}

fn hygiene_figure(r: &JitterReport, p: Process) -> anyhow::Result<HygieneFigure> {
    let (h, a) = bench_report::run::hygiene_of(&r.run, p)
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
