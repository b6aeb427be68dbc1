//! `bench ci --against REV`: the gate as an A/B comparison of two builds on
//! the same machine, in the same job, with no stored figure.
//!
//! 1. REV (and `--candidate REV2`, else this very build) is resolved to a
//!    commit and built once into `target/ci-ab/`, cached by commit id
//!    ([`revision`]).
//! 2. Both builds count their instructions per step under valgrind, at the
//!    same time (the counts do not depend on what else runs).
//! 3. Rounds: each round runs the real loop of both builds under the same
//!    conditions ([`side`]). In `duet` mode both loops run at once, one per
//!    core, and swap cores every round, so that a VM stall hits both. In
//!    `sequential` mode they run one after the other in ABBA order, with
//!    the cores and the placement changed every second round.
//! 4. Every figure is judged by its shift over the paired rounds
//!    (`bench_gate::judge`, `bench_gate::shift`).
//!
//! Exit codes: 0 pass, 1 regression, 2 the gate could not judge.

pub mod revision;
pub mod side;

use anyhow::Context;
use bench_gate::ab_report::{AbMode, AbReport, BuildUnderTest, Role, RoundRecord, SlotPlan};
use bench_gate::checks::{Check, Verdict};
use bench_gate::judge::RoundPair;
use bench_gate::output::{GateFiles, GateSummary};
use bench_report::icount::StepInstructions;
use bench_report::side::SideReport;
use side::SideFaults;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Instant;

/// The sides of round `r` (from 0) on `cpus` cores. Duet: both at once,
/// one core each, swapped every round. Sequential: in this order, ABBA
/// (AB, BA, AB, ...), plant core changed every 2 rounds, placement
/// (same core, split) every 4.
pub fn round_plan(mode: AbMode, r: usize, cpus: usize) -> [SlotPlan; 2] {
    let other = |c: usize| if cpus >= 2 { 1 - c } else { c };
    match mode {
        AbMode::Duet => {
            let b = if cpus >= 2 { r % 2 } else { 0 };
            [
                slot(Role::Base, b, b),
                slot(Role::Candidate, other(b), other(b)),
            ]
        }
        AbMode::Sequential => {
            let plant = if cpus >= 2 { (r / 2) % 2 } else { 0 };
            let ctrl = if (r / 4).is_multiple_of(2) {
                plant
            } else {
                other(plant)
            };
            let (first, second) = if r.is_multiple_of(2) {
                (Role::Base, Role::Candidate)
            } else {
                (Role::Candidate, Role::Base)
            };
            [slot(first, plant, ctrl), slot(second, plant, ctrl)]
        }
    }
}

fn slot(role: Role, plant_cpu: usize, controller_cpu: usize) -> SlotPlan {
    SlotPlan {
        role,
        plant_cpu,
        controller_cpu,
    }
}

/// What to compare and how.
#[derive(Debug, Clone)]
pub struct AbSettings {
    /// The base revision, as given.
    pub against: String,
    /// The candidate revision, as given (None: this build).
    pub candidate: Option<String>,
    /// Where revisions are built and cached.
    pub build_dir: Option<PathBuf>,
    /// Rounds.
    pub rounds: u32,
    /// Loop time per side and round (s).
    pub round_seconds: f64,
    /// Duet or sequential.
    pub mode: AbMode,
    /// Count instructions.
    pub icount: bool,
    /// Faults for the candidate.
    pub faults: SideFaults,
    /// Extra arithmetic for the candidate's instruction count (%).
    pub fault_extra_percent: u32,
    /// The configuration both sides load (`--config`, `--set`).
    pub config_args: Vec<String>,
    /// The robot (`--robot`) whose steps both builds count, when it is not
    /// the gate's PUMA-3.
    pub icount_robot: Option<String>,
}

/// Resolves and builds both sides (errors mean exit 2).
fn prepare(s: &AbSettings) -> anyhow::Result<(BuildUnderTest, BuildUnderTest)> {
    let cwd = std::env::current_dir()?;
    let repo = revision::repository_of(&cwd)?;
    let build_dir = s
        .build_dir
        .clone()
        .unwrap_or_else(|| repo.join("target/ci-ab"));
    let build = |name: &str| -> anyhow::Result<BuildUnderTest> {
        let commit = revision::resolve(&repo, name)?;
        let bin = revision::build(&repo, &commit, &build_dir)?;
        revision::check_supports_ab(&bin, &commit)?;
        Ok(BuildUnderTest {
            commit: Some(commit),
            bin,
        })
    };
    let base = build(&s.against)?;
    let candidate = match &s.candidate {
        Some(name) => build(name)?,
        None => BuildUnderTest {
            commit: None,
            bin: std::env::current_exe().context("locating this executable")?,
        },
    };
    Ok((base, candidate))
}

/// `--build-only`: builds and caches both sides, prints where they are, and
/// runs nothing (exit 0; a revision that does not build is an error, exit 2).
pub fn build_only(s: &AbSettings) -> anyhow::Result<u8> {
    let (base, cand) = prepare(s)?;
    for (role, b) in [("base", &base), ("candidate", &cand)] {
        let commit = b.commit.as_deref().map_or("this build", revision::short);
        eprintln!("bench ci: {role} {commit}: {}", b.bin.display());
    }
    Ok(0)
}

/// Both builds' instruction counts, measured at the same time.
fn count_instructions(
    s: &AbSettings,
    base: &BuildUnderTest,
    cand: &BuildUnderTest,
) -> anyhow::Result<[Vec<StepInstructions>; 2]> {
    if !s.icount {
        eprintln!("bench ci: WARNING: --no-icount: the instruction-count gate is SKIPPED");
        return Ok([Vec::new(), Vec::new()]);
    }
    eprintln!("bench ci: instruction counts of both builds under valgrind");
    let spawn = |b: &BuildUnderTest, extra: u32| {
        crate::child::tie_to_this_process(&mut Command::new(&b.bin))
            .args([
                "icount",
                "--json",
                "--fault-extra-percent",
                &extra.to_string(),
            ])
            .args(s.icount_robot.iter().flat_map(|r| ["--robot", r.as_str()]))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {} icount", b.bin.display()))
    };
    let children = [spawn(base, 0)?, spawn(cand, s.fault_extra_percent)?];
    let mut out: [Vec<StepInstructions>; 2] = [Vec::new(), Vec::new()];
    for (i, child) in children.into_iter().enumerate() {
        let o = child.wait_with_output()?;
        let who = if i == 0 { "base" } else { "candidate" };
        if !o.status.success() {
            anyhow::bail!(
                "the {who}'s instruction count failed ({}): {}",
                o.status,
                String::from_utf8_lossy(&o.stderr).trim()
            );
        }
        out[i] = serde_json::from_slice(&o.stdout)
            .with_context(|| format!("the {who}'s icount --json output"))?;
    }
    Ok(out)
}

/// Starts one side of a round.
fn start_side(
    s: &AbSettings,
    b: &BuildUnderTest,
    plan: SlotPlan,
    dir: &Path,
    prefix: &str,
) -> anyhow::Result<Child> {
    std::fs::create_dir_all(dir)?;
    let log = std::fs::File::create(dir.join("gate-side.log"))?;
    let mut cmd = Command::new(&b.bin);
    crate::child::tie_to_this_process(&mut cmd)
        .arg("gate-side")
        .arg("--out")
        .arg(dir)
        .args(["--seconds", &s.round_seconds.to_string()])
        .args(["--plant-cpu", &plan.plant_cpu.to_string()])
        .args(["--controller-cpu", &plan.controller_cpu.to_string()])
        .args(&s.config_args)
        .args(["--set", &format!("services.prefix={prefix}")])
        .stdin(Stdio::null())
        .stdout(Stdio::from(log.try_clone()?))
        .stderr(Stdio::from(log));
    if plan.role == Role::Candidate {
        cmd.args(s.faults.to_args());
    }
    cmd.spawn()
        .with_context(|| format!("starting {} gate-side", b.bin.display()))
}

/// How long a side may take beyond its loop time before it is killed: its
/// start-up, the replay, and a VM stall or two.
pub const SIDE_GRACE_S: f64 = 60.0;

/// Waits for a side, at most until `deadline` (then kills it), and reads
/// its report (None, with a note, when it has none).
fn finish_side(mut child: Child, dir: &Path, role: Role, deadline: Instant) -> Option<SideReport> {
    let status = loop {
        match child.try_wait() {
            Ok(Some(st)) => break st.to_string(),
            Ok(None) if Instant::now() < deadline => {
                std::thread::sleep(std::time::Duration::from_millis(20))
            }
            Ok(None) => {
                let _ = child.kill();
                let _ = child.wait();
                break format!("killed after {SIDE_GRACE_S} s past its loop time");
            }
            Err(e) => break format!("cannot wait for it: {e}"),
        }
    };
    match bench_report::side::read_side(dir) {
        Ok(r) => Some(r),
        Err(e) => {
            eprintln!(
                "bench ci: the {} side of {} gave no report ({status}): {e:#}; see {}",
                role.name(),
                dir.display(),
                dir.join("gate-side.log").display()
            );
            None
        }
    }
}

/// Runs round `r` and returns its record.
fn run_round(
    s: &AbSettings,
    builds: [&BuildUnderTest; 2],
    r: usize,
    dir: &Path,
) -> anyhow::Result<RoundRecord> {
    let plan = round_plan(s.mode, r, loop_platform::cpus::available());
    let round_dir = dir.join(format!("round-{:02}", r + 1));
    let mut got: [Option<SideReport>; 2] = [None, None];
    let build_of = |role: Role| match role {
        Role::Base => builds[0],
        Role::Candidate => builds[1],
    };
    let side_dir = |role: Role| round_dir.join(role.name());
    let prefix = |role: Role| format!("ab{}r{}{}", std::process::id(), r + 1, &role.name()[..1]);
    let limit = std::time::Duration::from_secs_f64(s.round_seconds + SIDE_GRACE_S);
    match s.mode {
        AbMode::Duet => {
            let children: Vec<(Role, Child)> = plan
                .iter()
                .map(|p| {
                    let c = start_side(s, build_of(p.role), *p, &side_dir(p.role), &prefix(p.role));
                    c.map(|c| (p.role, c))
                })
                .collect::<anyhow::Result<_>>()?;
            let deadline = Instant::now() + limit;
            for (role, child) in children {
                got[role as usize] = finish_side(child, &side_dir(role), role, deadline);
            }
        }
        AbMode::Sequential => {
            for p in plan {
                let child = start_side(s, build_of(p.role), p, &side_dir(p.role), &prefix(p.role))?;
                let deadline = Instant::now() + limit;
                got[p.role as usize] = finish_side(child, &side_dir(p.role), p.role, deadline);
            }
        }
    }
    let [base, candidate] = got;
    Ok(RoundRecord {
        round: r + 1,
        plan,
        base,
        candidate,
    })
}

/// One progress line per round.
fn round_line(rec: &RoundRecord, rounds: u32) -> String {
    let fig = |s: &Option<SideReport>, series: loop_stats::Series| {
        s.as_ref()
            .and_then(|s| s.figure(series))
            .map_or("-".to_string(), |f| {
                format!("{:.2}", f.p50_ns as f64 / 1000.0)
            })
    };
    let cpus: Vec<String> = rec
        .plan
        .iter()
        .map(|p| {
            format!(
                "{} plant cpu {} controller cpu {}",
                p.role.name(),
                p.plant_cpu,
                p.controller_cpu
            )
        })
        .collect();
    use loop_stats::Series::*;
    format!(
        "round {}/{rounds} ({}): compute p50 {} / {} us, state-to-torque p50 {} / {} us (base / candidate)",
        rec.round,
        cpus.join(", "),
        fig(&rec.base, ControllerCompute),
        fig(&rec.candidate, ControllerCompute),
        fig(&rec.base, StateToTorque),
        fig(&rec.candidate, StateToTorque),
    )
}

/// One verdict line: `controller_compute p50 +9.8 us [9.6, 10.1] (base 0.8,
/// candidate 10.6; fails above 0.5 us): FAIL`.
pub fn check_line(c: &Check) -> String {
    let verdict = if !c.gated {
        "not judged"
    } else if c.pass {
        "pass"
    } else {
        "FAIL"
    };
    match c.effect_text() {
        Some(e) => format!(
            "{} {}; fails above {}): {verdict}",
            c.what,
            e.trim_end_matches(')'),
            c.limit_text()
        ),
        None => format!(
            "{} = {} (limit {}): {verdict}",
            c.what,
            c.value_text(),
            c.limit_text()
        ),
    }
}

/// Runs the A/B gate: 0 pass, 1 regression; an error means exit 2.
pub fn run(s: &AbSettings, dir: &Path, files: &GateFiles) -> anyhow::Result<u8> {
    let t0 = Instant::now();
    use bench_gate::judge;
    anyhow::ensure!(
        s.rounds as usize >= judge::min_rounds(),
        "--rounds {} is too few: {} paired rounds are needed for any of the {} shift checks \
         to fail at a family-wise {} % (Holm)",
        s.rounds,
        judge::min_rounds(),
        judge::SHIFT_CHECKS,
        judge::FAMILY_ALPHA * 100.0
    );
    if s.mode == AbMode::Duet && loop_platform::cpus::available() < 2 {
        anyhow::bail!("--ab-mode duet needs 2 cores, this machine has 1: use --ab-mode sequential");
    }
    let (base, cand) = prepare(s)?;
    eprintln!(
        "bench ci: A/B gate, base {} against candidate {}, {} rounds of {} s ({:?})",
        label(&base),
        label(&cand),
        s.rounds,
        s.round_seconds,
        s.mode
    );
    for f in s.faults.describe() {
        eprintln!("bench ci: FAULT INJECTION (candidate only): {f}");
    }
    if s.fault_extra_percent > 0 {
        eprintln!(
            "bench ci: FAULT INJECTION (candidate only): {} % more arithmetic per counted step",
            s.fault_extra_percent
        );
    }
    let instructions = count_instructions(s, &base, &cand)?;
    loop_platform::signals::install_stop_handlers()?;
    let mut rounds = Vec::new();
    for r in 0..s.rounds as usize {
        let rec = run_round(s, [&base, &cand], r, dir)?;
        eprintln!("{}", round_line(&rec, s.rounds));
        rounds.push(rec);
        if loop_platform::signals::stop_requested() {
            anyhow::bail!("stopped by a signal after {} rounds", r + 1);
        }
    }
    let pairs: Vec<RoundPair> = rounds
        .iter()
        .map(|r| RoundPair {
            base: r.base.clone(),
            candidate: r.candidate.clone(),
        })
        .collect();
    let gaps = judge::incomplete(&pairs, &instructions);
    let mut checks = Vec::new();
    if s.icount {
        checks.extend(judge::instruction_checks(
            &instructions[0],
            &instructions[1],
        ));
    }
    checks.extend(judge::allocation_checks(&pairs));
    checks.extend(judge::shift_checks(&pairs));
    checks.extend(judge::outcome_checks(&pairs));
    let pass = gaps.is_empty() && bench_gate::checks::verdict(&[&checks], 1) == Verdict::Pass;
    let report = AbReport {
        base,
        candidate: cand,
        mode: s.mode,
        round_seconds: s.round_seconds,
        instructions,
        rounds,
        checks,
        pass,
        wall_s: t0.elapsed().as_secs_f64(),
    };
    if !gaps.is_empty() {
        loop_platform::fsutil::write_atomic(
            &dir.join("gate.json"),
            serde_json::to_string_pretty(&report)?.as_bytes(),
        )?;
        for g in &gaps {
            eprintln!("bench ci: cannot judge: {g}");
        }
        anyhow::bail!(
            "the gate's report is incomplete ({} gaps, listed above; each side's gate-side.log under {} says why): not judged",
            gaps.len(),
            dir.display()
        );
    }
    finish(&report, dir, files)
}

/// Writes gate.json, JUnit and Markdown; prints the verdict; the exit code.
fn finish(r: &AbReport, dir: &Path, files: &GateFiles) -> anyhow::Result<u8> {
    loop_platform::fsutil::write_atomic(
        &dir.join("gate.json"),
        serde_json::to_string_pretty(r)?.as_bytes(),
    )?;
    let notes = vec![format!(
        "A/B: base {} against candidate {}, {} {:?} rounds of {} s, {:.0} s in all",
        label(&r.base),
        label(&r.candidate),
        r.rounds.len(),
        r.mode,
        r.round_seconds,
        r.wall_s
    )];
    let summary = GateSummary {
        checks: &r.checks,
        attempt: 1,
        attempts: 1,
        pass: r.pass,
        notes: &notes,
        build: bench_report::provenance::GIT_DESCRIBE,
    };
    files.write(&summary)?;
    for c in &r.checks {
        println!("{}", check_line(c));
    }
    println!("report: {}", dir.display());
    println!("note: {}", notes[0]);
    if r.pass {
        println!("bench ci: PASS ({} checks, A/B)", r.checks.len());
        return Ok(0);
    }
    for c in r.checks.iter().filter(|c| c.failed()) {
        eprintln!("bench ci: FAIL: {}", check_line(c));
    }
    Ok(1)
}

/// How a build is named in the gate's lines: its commit, or this build.
fn label(b: &BuildUnderTest) -> String {
    match &b.commit {
        Some(c) => revision::short(c).to_string(),
        None => format!("this build ({})", bench_report::provenance::GIT_DESCRIBE),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duet_rounds_swap_cores_and_sequential_rounds_are_abba() {
        let d0 = round_plan(AbMode::Duet, 0, 2);
        let d1 = round_plan(AbMode::Duet, 1, 2);
        assert_eq!(
            (d0[0].role, d0[0].plant_cpu, d0[1].plant_cpu),
            (Role::Base, 0, 1)
        );
        assert_eq!((d1[0].plant_cpu, d1[1].plant_cpu), (1, 0));
        assert!(d0.iter().all(|p| p.plant_cpu == p.controller_cpu));
        let order: Vec<Role> = (0..4)
            .flat_map(|r| round_plan(AbMode::Sequential, r, 2).map(|p| p.role))
            .collect();
        use Role::*;
        assert_eq!(
            order,
            [Base, Candidate, Candidate, Base, Base, Candidate, Candidate, Base]
        );
        // Both sides of a sequential round share cores; placement changes every 4 rounds.
        for r in 0..8 {
            let [a, b] = round_plan(AbMode::Sequential, r, 2);
            assert_eq!(
                (a.plant_cpu, a.controller_cpu),
                (b.plant_cpu, b.controller_cpu)
            );
            assert_eq!(a.plant_cpu == a.controller_cpu, r < 4, "round {r}");
        }
        // One core: everything on core 0.
        assert!(round_plan(AbMode::Duet, 1, 1)
            .iter()
            .all(|p| p.plant_cpu == 0));
    }

    #[test]
    fn a_side_that_hangs_is_killed_at_its_deadline_and_gives_no_report() {
        let dir = std::env::temp_dir().join(format!("ab-hang-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let hung = Command::new("sleep").arg("30").spawn().unwrap();
        let t0 = Instant::now();
        let deadline = t0 + std::time::Duration::from_millis(200);
        assert!(finish_side(hung, &dir, Role::Base, deadline).is_none());
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(5),
            "{:?}",
            t0.elapsed()
        );
    }
}
