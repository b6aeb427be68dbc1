//! The A/B gate's checks: pure functions from the paired rounds of two
//! builds (and their instruction counts) to verdicts.
//!
//! Every timing figure and every per-cycle counter is judged by its shift,
//! candidate minus base, over the rounds ([`crate::shift`]). A check fails
//! when the lower bound of the shift's interval exceeds the smallest effect
//! worth failing for: the shift is then both real (the interval excludes
//! zero) and large enough to matter. No stored figure is read, so a new
//! machine, CPU or toolchain needs nothing rewritten.

use crate::checks::{Check, CheckKind, Effect, ShiftTest};
use crate::shift::{self, Shift};
use bench_report::icount::StepInstructions;
use bench_report::run::Process;
use bench_report::side::{SideHygiene, SideReport};
use loop_stats::Series;

/// The family-wise level of the shift checks: the chance that a change
/// which changed nothing fails any of them is at most 5 %, by Holm's
/// step-down procedure over all of them ([`shift_checks`]).
pub const FAMILY_ALPHA: f64 = 0.05;

/// Instructions per step may exceed the base's by this much (%).
pub const INSTRUCTIONS_TOLERANCE_PERCENT: f64 = 2.0;

/// Which percentile of a histogram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pct {
    /// Median.
    P50,
    /// 99th percentile.
    P99,
}

/// A timing figure the gate judges, and the smallest shift that fails it:
/// `abs_us` plus `rel` times the base's median.
#[derive(Debug, Clone, Copy)]
pub struct TimingRule {
    /// Histogram.
    pub series: Series,
    /// Percentile.
    pub pct: Pct,
    /// Absolute part of the smallest failing shift (us).
    pub abs_us: f64,
    /// Relative part (fraction of the base's median).
    pub rel: f64,
}

/// The timing figures judged, with their smallest failing shifts.
pub const TIMING_RULES: [TimingRule; 9] = [
    rule(Series::ControllerCompute, Pct::P50, 0.5, 0.10),
    rule(Series::ControllerCompute, Pct::P99, 2.0, 0.25),
    rule(Series::PlantCycleExec, Pct::P50, 1.0, 0.10),
    rule(Series::PlantCycleExec, Pct::P99, 5.0, 0.25),
    rule(Series::StateToTorque, Pct::P50, 2.0, 0.10),
    rule(Series::StateToTorque, Pct::P99, 10.0, 0.25),
    rule(Series::PlantWakeLatency, Pct::P50, 3.0, 0.15),
    rule(Series::PlantWakeLatency, Pct::P99, 20.0, 0.50),
    rule(Series::ControllerWakeLatency, Pct::P50, 3.0, 0.15),
];

const fn rule(series: Series, pct: Pct, abs_us: f64, rel: f64) -> TimingRule {
    TimingRule {
        series,
        pct,
        abs_us,
        rel,
    }
}

/// Smallest failing shift of a per-cycle counter (per cycle, or per round for counts).
#[derive(Debug, Clone, Copy)]
struct CounterRule {
    what: &'static str,
    margin: f64,
    get: fn(&SideHygiene) -> Option<f64>,
}

const COUNTER_RULES: [CounterRule; 5] = [
    CounterRule {
        what: "voluntary switches per cycle",
        margin: 0.1,
        get: |h| Some(h.voluntary_switches_per_cycle),
    },
    CounterRule {
        what: "involuntary switches per cycle",
        margin: 0.1,
        get: |h| Some(h.involuntary_switches_per_cycle),
    },
    CounterRule {
        what: "system calls per cycle",
        margin: 0.5,
        get: |h| h.syscalls_per_cycle,
    },
    CounterRule {
        what: "iceoryx2 allocations per cycle",
        margin: 0.1,
        get: |h| Some(h.ipc_allocations_per_cycle),
    },
    CounterRule {
        what: "page faults per round",
        margin: 0.5,
        get: |h| Some(h.page_faults as f64),
    },
];

/// One round: both sides' reports (None: that side produced none).
#[derive(Debug, Clone)]
pub struct RoundPair {
    /// The base's.
    pub base: Option<SideReport>,
    /// The candidate's.
    pub candidate: Option<SideReport>,
}

fn us_of(r: &SideReport, series: Series, pct: Pct) -> f64 {
    r.figure(series).map_or(f64::NAN, |f| {
        let ns = match pct {
            Pct::P50 => f.p50_ns,
            Pct::P99 => f.p99_ns,
        };
        if f.count == 0 {
            f64::NAN
        } else {
            ns as f64 / 1000.0
        }
    })
}

/// Each side's value of `get` per round (NaN where missing).
fn paired(rounds: &[RoundPair], get: impl Fn(&SideReport) -> f64) -> (Vec<f64>, Vec<f64>) {
    let side = |s: &Option<SideReport>| s.as_ref().map_or(f64::NAN, &get);
    rounds
        .iter()
        .map(|r| (side(&r.base), side(&r.candidate)))
        .unzip()
}

/// One shift to judge: each side's figure per round and the smallest
/// shift worth failing for.
#[derive(Debug, Clone)]
pub struct ShiftQuestion {
    /// What is checked.
    pub what: String,
    /// Its family.
    pub kind: CheckKind,
    /// Unit of the figures.
    pub unit: &'static str,
    /// The base's figure per round.
    pub base: Vec<f64>,
    /// The candidate's figure per round.
    pub candidate: Vec<f64>,
    /// The smallest failing shift.
    pub threshold: f64,
}

/// How many shift checks the gate asks: the family Holm's levels divide.
pub const SHIFT_CHECKS: usize = TIMING_RULES.len() + 1 + Process::ALL.len() * COUNTER_RULES.len();

/// The fewest rounds that let the first of [`SHIFT_CHECKS`] checks fail
/// at Holm's strictest level (every round's difference on one side).
pub fn min_rounds() -> usize {
    shift::min_pairs(FAMILY_ALPHA / SHIFT_CHECKS as f64)
}

/// The shift checks, judged as one family: each check's p-value is tested
/// at Holm's level for its rank, and its interval is printed at that
/// level, so a check fails exactly when the lower bound shown exceeds its
/// threshold and every clearer check failed too.
pub fn family(questions: Vec<ShiftQuestion>, family_alpha: f64) -> Vec<Check> {
    let p: Vec<f64> = questions
        .iter()
        .map(|q| shift::p_above(&q.base, &q.candidate, q.threshold))
        .collect();
    let steps = shift::holm(&p, family_alpha);
    let m = questions.len();
    questions
        .into_iter()
        .zip(p)
        .zip(steps)
        .map(|((q, p), step)| {
            let s: Shift = shift::paired_shift(&q.base, &q.candidate, step.level);
            let mut c = Check::new(q.what, q.kind, s.low, q.threshold).unit(q.unit);
            c.pass = !step.rejected;
            c.basis = format!(
                "fails when the shift's lower bound exceeds {} at Holm's level {:.2} % \
                 (rank {} of {m} by p = {}, family {:.0} %, {} paired rounds)",
                crate::checks::fmt_value(q.threshold, q.unit),
                100.0 * step.level,
                step.rank,
                fmt_p(p),
                100.0 * family_alpha,
                s.pairs,
            );
            if s.pairs < shift::min_pairs(step.level) {
                c.pass = false;
                c.basis = format!(
                    "cannot judge: {} paired rounds, {} needed at Holm's level {:.2} %",
                    s.pairs,
                    shift::min_pairs(step.level),
                    100.0 * step.level
                );
            }
            c.effect = Some(Effect {
                shift: s,
                base: shift::median(&q.base),
                candidate: shift::median(&q.candidate),
                test: Some(ShiftTest {
                    p_value: p,
                    level: step.level,
                    rank: step.rank,
                    family: m,
                }),
            });
            c
        })
        .collect()
}

fn fmt_p(p: f64) -> String {
    if p.is_nan() {
        "-".into()
    } else {
        format!("{p:.2e}")
    }
}

/// The timing questions: each rule's figure, and compute misses per round.
fn timing_questions(rounds: &[RoundPair]) -> Vec<ShiftQuestion> {
    let mut out: Vec<ShiftQuestion> = TIMING_RULES
        .iter()
        .map(|r| {
            let (base, candidate) = paired(rounds, |s| us_of(s, r.series, r.pct));
            let threshold = r.abs_us + r.rel * shift::median(&base).max(0.0);
            let pct = match r.pct {
                Pct::P50 => "p50",
                Pct::P99 => "p99",
            };
            ShiftQuestion {
                what: format!("{} {pct}", r.series.name()),
                kind: CheckKind::Timing,
                unit: "us",
                base,
                candidate,
                threshold,
            }
        })
        .collect();
    let (base, candidate) = paired(rounds, |s| s.outcome.compute_misses as f64);
    out.push(ShiftQuestion {
        what: "misses caused by controller compute per round".into(),
        kind: CheckKind::Timing,
        unit: "",
        base,
        candidate,
        threshold: 0.5,
    });
    out
}

/// The hygiene questions: every per-cycle counter of both threads.
fn hygiene_questions(rounds: &[RoundPair]) -> Vec<ShiftQuestion> {
    let mut out = Vec::new();
    for p in Process::ALL {
        let name = p.name();
        for rule in COUNTER_RULES {
            let get = |s: &SideReport| s.hygiene_of(p).and_then(rule.get).unwrap_or(f64::NAN);
            let (mut base, mut candidate) = paired(rounds, get);
            let mut what = format!("{name} {}", rule.what);
            let no_tracepoint = base.iter().chain(&candidate).any(|x| x.is_nan());
            if rule.what == "system calls per cycle" && no_tracepoint {
                // A side without the tracepoint counter: the read/write family only.
                let rw = |s: &SideReport| {
                    s.hygiene_of(p)
                        .map_or(f64::NAN, |h| h.read_write_syscalls_per_cycle)
                };
                (base, candidate) = paired(rounds, rw);
                what = format!("{name} read/write system calls per cycle");
            }
            out.push(ShiftQuestion {
                what,
                kind: CheckKind::Deterministic,
                unit: "",
                base,
                candidate,
                threshold: rule.margin,
            });
        }
    }
    out
}

/// Every shift check, timing and hygiene, judged as one family at
/// [`FAMILY_ALPHA`].
pub fn shift_checks(rounds: &[RoundPair]) -> Vec<Check> {
    let mut q = timing_questions(rounds);
    q.extend(hygiene_questions(rounds));
    debug_assert_eq!(q.len(), SHIFT_CHECKS);
    family(q, FAMILY_ALPHA)
}

/// Project allocations: exactly 0 in every candidate round, each thread.
pub fn allocation_checks(rounds: &[RoundPair]) -> Vec<Check> {
    Process::ALL
        .iter()
        .map(|&p| {
            let total: u64 = rounds
                .iter()
                .filter_map(|r| r.candidate.as_ref()?.hygiene_of(p))
                .map(|h| h.project_allocations)
                .sum();
            Check::new(
                format!("{} allocations by project code", p.name()),
                CheckKind::Deterministic,
                total as f64,
                0.0,
            )
            .basis("exactly 0 over every candidate round")
        })
        .collect()
}

/// What keeps the rounds from being judged, one line per gap: a side with
/// no report, a judged figure with no samples, a thread with no (or a
/// non-finite) counter, an instruction count on one side only. Any gap
/// makes the gate exit 2 (docs/ci-gate.md): a side that cannot be
/// measured must not shrink the evidence into a pass.
pub fn incomplete(rounds: &[RoundPair], instructions: &[Vec<StepInstructions>; 2]) -> Vec<String> {
    let mut gaps = Vec::new();
    for (i, r) in rounds.iter().enumerate() {
        for (role, side) in [("base", &r.base), ("candidate", &r.candidate)] {
            let at = format!("round {}: the {role} side", i + 1);
            match side {
                None => gaps.push(format!("{at} gave no report")),
                Some(s) => gaps.extend(side_gaps(s).into_iter().map(|g| format!("{at} {g}"))),
            }
        }
    }
    let [base, cand] = instructions;
    for (role, have, other) in [("base", base, cand), ("candidate", cand, base)] {
        for o in other {
            if !have.iter().any(|h| h.kind == o.kind) {
                gaps.push(format!(
                    "the {role} has no {} instruction count",
                    o.kind.name()
                ));
            }
        }
    }
    for (role, counts) in [("base", base), ("candidate", cand)] {
        for c in counts
            .iter()
            .filter(|c| c.steps == 0 || !c.per_step.is_finite())
        {
            gaps.push(format!(
                "the {role}'s {} instruction count has no steps",
                c.kind.name()
            ));
        }
    }
    gaps
}

/// One side's figures and counters that cannot be judged.
fn side_gaps(s: &SideReport) -> Vec<String> {
    let mut gaps = Vec::new();
    let mut seen: Vec<Series> = Vec::new();
    for r in TIMING_RULES {
        if seen.contains(&r.series) {
            continue;
        }
        seen.push(r.series);
        match s.figure(r.series) {
            None => gaps.push(format!("has no {} figure", r.series.name())),
            Some(f) if f.count == 0 => {
                gaps.push(format!("has a {} figure with no samples", r.series.name()))
            }
            Some(_) => {}
        }
    }
    for p in Process::ALL {
        match s.hygiene_of(p) {
            None => gaps.push(format!("has no {} counters", p.name())),
            Some(h) if h.cycles == 0 => gaps.push(format!("counted no {} cycle", p.name())),
            Some(h) => {
                let bad = COUNTER_RULES
                    .iter()
                    .filter(|r| (r.get)(h).is_some_and(|v| !v.is_finite()))
                    .map(|r| r.what)
                    .collect::<Vec<_>>();
                if !bad.is_empty() {
                    gaps.push(format!("has non-finite {} {}", p.name(), bad.join(", ")));
                }
            }
        }
    }
    gaps
}

/// Instructions per step: the candidate's within the tolerance of the base's;
/// a step the base build does not count is reported, not judged.
pub fn instruction_checks(base: &[StepInstructions], candidate: &[StepInstructions]) -> Vec<Check> {
    let new_steps = candidate
        .iter()
        .filter(|c| base.iter().all(|b| b.kind != c.kind))
        .map(|c| {
            let what = format!("{} instructions per step", c.kind.name());
            let mut check = Check::new(what, CheckKind::Deterministic, c.per_step, f64::NAN)
                .basis("not judged: the base build does not count this step");
            check.gated = false;
            check
        });
    base.iter()
        .map(|b| {
            let c = candidate
                .iter()
                .find(|c| c.kind == b.kind)
                .map_or(f64::NAN, |c| c.per_step);
            let percent = (c / b.per_step - 1.0) * 100.0;
            let mut check = Check::new(
                format!("{} instructions per step", b.kind.name()),
                CheckKind::Deterministic,
                percent,
                INSTRUCTIONS_TOLERANCE_PERCENT,
            )
            .unit("%")
            .basis(format!(
                "candidate {c:.1} against base {:.1} per step (valgrind, same run)",
                b.per_step
            ));
            check.effect = Some(Effect {
                shift: Shift {
                    estimate: percent,
                    low: percent,
                    high: percent,
                    pairs: 1,
                },
                base: b.per_step,
                candidate: c,
                test: None,
            });
            check
        })
        .chain(new_steps)
        .collect()
}

/// The candidate's runs completed and equal their replays (a round with
/// no report is a gap, [`incomplete`], not a verdict). A crash, a
/// kill, another exit code or a replay that differs fails in any round;
/// what a VM stall alone can cause (peer lost, a restarted trial) fails
/// only when it happens in every round.
pub fn outcome_checks(rounds: &[RoundPair]) -> Vec<Check> {
    let cands: Vec<&SideReport> = rounds.iter().filter_map(|r| r.candidate.as_ref()).collect();
    let mut out = Vec::new();
    for (what, get) in [
        (
            "plant exit code",
            (|s| s.outcome.exit_codes.plant) as fn(&SideReport) -> Option<i32>,
        ),
        ("controller exit code", |s| s.outcome.exit_codes.controller),
    ] {
        let codes: Vec<Check> = cands
            .iter()
            .map(|s| crate::checks::exit_check(what, get(s)))
            .collect();
        out.push(worst_of_rounds(what, codes));
    }
    let replays: Vec<Check> = cands
        .iter()
        .map(|s| {
            let note = s.outcome.replay_note.clone().unwrap_or_default();
            let c = Check::new(
                "run differs from its offline replay",
                CheckKind::Outcome,
                if s.outcome.replay_identical == Some(true) {
                    0.0
                } else {
                    1.0
                },
                0.0,
            );
            match s.outcome.replay_identical {
                Some(_) => c.basis(format!("0: identical to the last bit {note}")),
                None => c
                    .basis(format!(
                        "0: identical to the last bit (not replayable: {note})"
                    ))
                    .noisy(),
            }
        })
        .collect();
    out.push(worst_of_rounds(
        "run differs from its offline replay",
        replays,
    ));
    out
}

/// One check from the same check over rounds: a stable failure in any
/// round fails it; noise-sensitive failures only when every round failed.
fn worst_of_rounds(what: &str, per_round: Vec<Check>) -> Check {
    let n = per_round.len();
    let stable = per_round.iter().find(|c| !c.pass && !c.noise_sensitive);
    let noisy = per_round.iter().filter(|c| !c.pass).count();
    let pick = match stable {
        Some(c) => c.clone(),
        None if n > 0 && noisy == n => per_round[0].clone(),
        None => {
            let mut c = Check::new(what, CheckKind::Outcome, 0.0, 0.0);
            c.basis = format!(
                "{noisy} of {n} rounds hit what a VM stall can cause; fails only in every round"
            );
            return c;
        }
    };
    let mut c = pick;
    c.noise_sensitive = false;
    c.basis = format!(
        "{} ({} of {n} rounds failed)",
        c.basis,
        per_round.iter().filter(|c| !c.pass).count()
    );
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use bench_report::run::ChildExits;
    use bench_report::side::{SideFigure, SideOutcome};

    fn side(compute_p50_ns: u64, syscalls: f64, project_allocs: u64) -> SideReport {
        let fig = |s: Series, p50: u64| SideFigure {
            name: s.name().into(),
            count: 3000,
            p50_ns: p50,
            p99_ns: p50 * 3,
            p999_ns: p50 * 5,
        };
        let hyg = |p| SideHygiene {
            process: p,
            cycles: 2000,
            project_allocations: project_allocs,
            ipc_allocations_per_cycle: 1.0,
            syscalls_per_cycle: Some(syscalls),
            read_write_syscalls_per_cycle: 0.0,
            voluntary_switches_per_cycle: 1.0,
            involuntary_switches_per_cycle: 1.0,
            page_faults: 0,
        };
        SideReport {
            schema: bench_report::side::SIDE_SCHEMA,
            build: "test".into(),
            plant_cpu: 0,
            controller_cpu: 0,
            figures: vec![
                fig(Series::ControllerCompute, compute_p50_ns),
                fig(Series::PlantCycleExec, 7000),
                fig(Series::StateToTorque, 18000),
                fig(Series::PlantWakeLatency, 20000),
                fig(Series::ControllerWakeLatency, 12000),
            ],
            hygiene: vec![hyg(Process::Plant), hyg(Process::Controller)],
            outcome: SideOutcome {
                exit_codes: ChildExits {
                    plant: Some(0),
                    controller: Some(0),
                },
                replay_identical: Some(true),
                replay_note: None,
                compute_misses: 0,
                misses: 0,
                restarts: 0,
            },
        }
    }

    fn rounds(n: usize, f: impl Fn(usize) -> (SideReport, SideReport)) -> Vec<RoundPair> {
        (0..n)
            .map(|i| {
                let (b, c) = f(i);
                RoundPair {
                    base: Some(b),
                    candidate: Some(c),
                }
            })
            .collect()
    }

    fn named<'a>(checks: &'a [Check], what: &str) -> &'a Check {
        checks
            .iter()
            .find(|c| c.what == what)
            .unwrap_or_else(|| panic!("no {what}"))
    }

    #[test]
    fn the_same_build_passes_and_two_microseconds_of_compute_fail() {
        let jitter = |i: usize| (i as u64 * 37) % 90;
        let same = rounds(10, |i| {
            (
                side(300 + jitter(i), 4.0, 0),
                side(300 + jitter(i + 3), 4.0, 0),
            )
        });
        assert!(
            shift_checks(&same).iter().all(|c| c.pass && c.gated),
            "{:?}",
            shift_checks(&same)
        );
        let slower = rounds(10, |i| {
            (
                side(300 + jitter(i), 4.0, 0),
                side(2300 + jitter(i + 3), 4.0, 0),
            )
        });
        let c = shift_checks(&slower);
        let compute = named(&c, "controller_compute p50");
        assert!(!compute.pass, "{compute:?}");
        let e = compute.effect.unwrap();
        assert!(e.shift.estimate > 1.9 && e.shift.low > 1.8, "{e:?}");
        assert!((e.base - 0.345).abs() < 0.05, "{e:?}");
    }

    #[test]
    fn one_write_per_cycle_and_one_allocation_fail_the_hygiene_checks() {
        // Every counter equal in every round: each difference is a tie at 0.
        let ok = rounds(10, |_| (side(300, 4.0, 0), side(300, 4.0, 0)));
        assert!(
            shift_checks(&ok).iter().all(|c| c.pass),
            "{:?}",
            shift_checks(&ok)
        );
        // One more system call in every round: ten tied differences of +1.
        let write = rounds(10, |_| (side(300, 4.0, 0), side(300, 5.0, 0)));
        let c = shift_checks(&write);
        let w = named(&c, "controller system calls per cycle");
        assert!(!w.pass, "{w:?}");
        let t = w.effect.unwrap().test.unwrap();
        // Both threads' counters moved (the helper sets both): ranks 1 and 2.
        assert_eq!((t.p_value, t.family), (1.0 / 1024.0, SHIFT_CHECKS));
        assert!(t.rank <= 2, "{t:?}");
        assert!(!named(&c, "plant system calls per cycle").pass);
        let alloc = rounds(10, |_| (side(300, 4.0, 0), side(300, 4.0, 2000)));
        assert!(
            !named(
                &allocation_checks(&alloc),
                "controller allocations by project code"
            )
            .pass
        );
    }

    #[test]
    fn too_few_rounds_cannot_pass() {
        // Four rounds cannot show any shift at Holm's levels: the check
        // fails as "cannot judge" rather than passing unjudged.
        for n in [4, min_rounds() - 1] {
            let few = rounds(n, |_| (side(300, 4.0, 0), side(300, 4.0, 0)));
            let c = shift_checks(&few);
            let compute = named(&c, "controller_compute p50");
            assert!(
                compute.gated && !compute.pass && compute.basis.contains("cannot judge"),
                "{n} rounds: {compute:?}"
            );
        }
        assert_eq!(min_rounds(), 9);
        assert_eq!(SHIFT_CHECKS, 20);
    }

    #[test]
    fn a_base_side_that_crashes_in_some_rounds_is_a_gap_not_a_pass() {
        let mut r = rounds(10, |_| (side(300, 4.0, 0), side(300, 4.0, 0)));
        for i in [1, 3, 5, 7] {
            r[i].base = None;
        }
        let none: [Vec<StepInstructions>; 2] = [Vec::new(), Vec::new()];
        let gaps = incomplete(&r, &none);
        assert_eq!(
            gaps,
            ["round 2", "round 4", "round 6", "round 8"]
                .map(|at| format!("{at}: the base side gave no report"))
        );
        // The checks alone would have no pairs to fail on: the gap is the verdict.
        assert!(incomplete(
            &rounds(10, |_| (side(300, 4.0, 0), side(300, 4.0, 0))),
            &none
        )
        .is_empty());
        // A candidate figure with no samples, and a thread that counted nothing.
        let mut r = rounds(10, |_| (side(300, 4.0, 0), side(300, 4.0, 0)));
        r[2].candidate.as_mut().unwrap().figures[2].count = 0;
        r[6].base.as_mut().unwrap().hygiene[0].cycles = 0;
        r[9].candidate.as_mut().unwrap().hygiene.pop();
        assert_eq!(
            incomplete(&r, &none),
            [
                "round 3: the candidate side has a state_to_torque_latency figure with no samples",
                "round 7: the base side counted no plant cycle",
                "round 10: the candidate side has no controller counters",
            ]
        );
    }

    /// A small deterministic generator (xorshift64*) and standard normals.
    struct Noise(u64);
    impl Noise {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn normal(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    #[test]
    fn twenty_checks_on_the_edge_fail_an_a_a_run_at_most_five_percent_of_the_time() {
        // The worst case for a true null: every one of the 20 figures
        // shifted by exactly its smallest failing shift, with independent
        // noise, 10 rounds. Holm bounds the chance that any check fails by
        // FAMILY_ALPHA; 20 checks judged each at 1 % would fail about
        // 1 − 0.99^20 = 18 % of such runs.
        let runs = 4000;
        let mut noise = Noise(0x9E37_79B9_7F4A_7C15);
        let (mut family_fails, mut each_at_1pc_fails) = (0, 0);
        for _ in 0..runs {
            let q: Vec<ShiftQuestion> = (0..SHIFT_CHECKS)
                .map(|i| {
                    let base: Vec<f64> = (0..10).map(|_| 10.0 + noise.normal()).collect();
                    let candidate = base.iter().map(|b| b + 1.0 + noise.normal()).collect();
                    ShiftQuestion {
                        what: format!("figure {i}"),
                        kind: CheckKind::Timing,
                        unit: "us",
                        base,
                        candidate,
                        threshold: 1.0,
                    }
                })
                .collect();
            let unadjusted = q
                .iter()
                .any(|q| shift::p_above(&q.base, &q.candidate, q.threshold) <= 0.01);
            each_at_1pc_fails += usize::from(unadjusted);
            family_fails += usize::from(family(q, FAMILY_ALPHA).iter().any(|c| !c.pass));
        }
        let rate = family_fails as f64 / runs as f64;
        let unadjusted = each_at_1pc_fails as f64 / runs as f64;
        eprintln!("{runs} A/A runs on the edge: Holm {rate:.4}, each check at 1 % {unadjusted:.4}");
        // 3 standard errors above the bound.
        let slack = 3.0 * (FAMILY_ALPHA * (1.0 - FAMILY_ALPHA) / runs as f64).sqrt();
        assert!(
            rate <= FAMILY_ALPHA + slack,
            "family-wise false-fail rate {rate}"
        );
        assert!(unadjusted > 0.12, "the unadjusted rule's rate {unadjusted}");
    }

    #[test]
    fn instructions_hold_the_tolerance_against_the_same_runs_base() {
        use bench_report::icount::StepKind;
        let at = |per_step: f64| StepInstructions {
            kind: StepKind::Controller,
            steps: 2000,
            instructions: (per_step * 2000.0) as u64,
            per_step,
        };
        assert!(instruction_checks(&[at(1000.0)], &[at(1019.0)])[0].pass);
        assert!(!instruction_checks(&[at(1000.0)], &[at(1050.0)])[0].pass);
        assert!(
            !instruction_checks(&[at(1000.0)], &[])[0].pass,
            "a missing count fails"
        );
        // A step only the candidate counts is reported, and gates nothing.
        let noilc = StepInstructions {
            kind: StepKind::NoilcController,
            ..at(5000.0)
        };
        let checks = instruction_checks(&[at(1000.0)], &[at(1000.0), noilc]);
        assert_eq!(checks.len(), 2);
        assert!(checks[0].gated && checks[0].pass);
        assert!(!checks[1].gated && !checks[1].failed() && checks[1].value == 5000.0);
        assert!(checks[1].what.starts_with("noilc_controller_step"));
    }

    #[test]
    fn a_crash_in_one_round_fails_a_stall_in_one_round_does_not() {
        let crash = rounds(8, |i| {
            let mut c = side(300, 4.0, 0);
            if i == 5 {
                c.outcome.exit_codes.controller = Some(1);
            }
            (side(300, 4.0, 0), c)
        });
        assert!(!named(&outcome_checks(&crash), "controller exit code").pass);
        let lost_once = rounds(8, |i| {
            let mut c = side(300, 4.0, 0);
            if i == 2 {
                c.outcome.exit_codes.controller = Some(3);
            }
            (side(300, 4.0, 0), c)
        });
        assert!(named(&outcome_checks(&lost_once), "controller exit code").pass);
        let lost_always = rounds(8, |_| {
            let mut c = side(300, 4.0, 0);
            c.outcome.exit_codes.controller = Some(3);
            (side(300, 4.0, 0), c)
        });
        assert!(!named(&outcome_checks(&lost_always), "controller exit code").pass);
        let mut missing = crash.clone();
        missing[0].candidate = None;
        let none: [Vec<StepInstructions>; 2] = [Vec::new(), Vec::new()];
        assert_eq!(
            incomplete(&missing, &none),
            ["round 1: the candidate side gave no report"]
        );
    }
}
