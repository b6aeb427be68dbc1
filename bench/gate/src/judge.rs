//! The A/B gate's checks: pure functions from the paired rounds of two
//! builds (and their instruction counts) to verdicts.
//!
//! Every timing figure and every per-cycle counter is judged by its shift,
//! candidate minus base, over the rounds ([`crate::shift`]). A check fails
//! when the lower bound of the shift's interval exceeds the smallest effect
//! worth failing for: the shift is then both real (the interval excludes
//! zero) and large enough to matter. No stored figure is read, so a new
//! machine, CPU or toolchain needs nothing rewritten.

use crate::checks::{Check, CheckKind, Effect};
use crate::shift::{self, Shift};
use bench_report::icount::StepInstructions;
use bench_report::run::Process;
use bench_report::side::{SideHygiene, SideReport};
use common::stats::Series;

/// One-sided level of each bound: 1 % (the interval printed is 98 %).
pub const ALPHA: f64 = 0.01;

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

/// A check on the shift of `base` → `candidate`: fails when the shift's
/// lower bound exceeds `threshold`; too few pairs: reported, not judged.
pub fn shift_check(
    what: String,
    kind: CheckKind,
    unit: &str,
    base: &[f64],
    candidate: &[f64],
    threshold: f64,
) -> Check {
    let s: Shift = shift::paired_shift(base, candidate, ALPHA);
    let mut c = Check::new(what, kind, s.low, threshold)
        .unit(unit)
        .basis(format!(
            "fails when the shift's lower bound ({:.0} % one-sided, {} paired rounds) exceeds {}",
            100.0 * (1.0 - ALPHA),
            s.pairs,
            crate::checks::fmt_value(threshold, unit)
        ));
    c.effect = Some(Effect {
        shift: s,
        base: shift::median(base),
        candidate: shift::median(candidate),
    });
    if s.pairs < shift::min_pairs(ALPHA) {
        c.gated = false;
        c.basis = format!(
            "not judged: {} paired rounds, {} needed at this level",
            s.pairs,
            shift::min_pairs(ALPHA)
        );
    }
    c
}

/// The timing checks: each rule's shift over the rounds.
pub fn timing_checks(rounds: &[RoundPair]) -> Vec<Check> {
    let mut out: Vec<Check> = TIMING_RULES
        .iter()
        .map(|r| {
            let (b, c) = paired(rounds, |s| us_of(s, r.series, r.pct));
            let threshold = r.abs_us + r.rel * shift::median(&b).max(0.0);
            let pct = match r.pct {
                Pct::P50 => "p50",
                Pct::P99 => "p99",
            };
            shift_check(
                format!("{} {pct}", r.series.name()),
                CheckKind::Timing,
                "us",
                &b,
                &c,
                threshold,
            )
        })
        .collect();
    let (b, c) = paired(rounds, |s| s.outcome.compute_misses as f64);
    out.push(shift_check(
        "misses caused by controller compute per round".into(),
        CheckKind::Timing,
        "",
        &b,
        &c,
        0.5,
    ));
    out
}

/// The hygiene checks: project allocations exactly 0 in the candidate;
/// every other counter by its shift over the base.
pub fn hygiene_checks(rounds: &[RoundPair]) -> Vec<Check> {
    let mut out = Vec::new();
    for p in Process::ALL {
        let name = p.name();
        let total: u64 = rounds
            .iter()
            .filter_map(|r| r.candidate.as_ref()?.hygiene_of(p))
            .map(|h| h.project_allocations)
            .sum();
        out.push(
            Check::new(
                format!("{name} allocations by project code"),
                CheckKind::Deterministic,
                total as f64,
                0.0,
            )
            .basis("exactly 0 over every candidate round"),
        );
        for rule in COUNTER_RULES {
            let get = |s: &SideReport| s.hygiene_of(p).and_then(rule.get).unwrap_or(f64::NAN);
            let (mut b, mut c) = paired(rounds, get);
            let mut what = format!("{name} {}", rule.what);
            let no_tracepoint = b.iter().chain(&c).any(|x| x.is_nan());
            if rule.what == "system calls per cycle" && no_tracepoint {
                // A side without the tracepoint counter: the read/write family only.
                let rw = |s: &SideReport| {
                    s.hygiene_of(p)
                        .map_or(f64::NAN, |h| h.read_write_syscalls_per_cycle)
                };
                (b, c) = paired(rounds, rw);
                what = format!("{name} read/write system calls per cycle");
            }
            out.push(shift_check(
                what,
                CheckKind::Deterministic,
                "",
                &b,
                &c,
                rule.margin,
            ));
        }
    }
    out
}

/// Instructions per step: the candidate's within the tolerance of the base's.
pub fn instruction_checks(base: &[StepInstructions], candidate: &[StepInstructions]) -> Vec<Check> {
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
            });
            check
        })
        .collect()
}

/// The candidate's runs completed and equal their replays. A crash, a
/// kill, another exit code or a replay that differs fails in any round;
/// what a VM stall alone can cause (peer lost, a restarted trial) fails
/// only when it happens in every round.
pub fn outcome_checks(rounds: &[RoundPair]) -> Vec<Check> {
    let cands: Vec<&SideReport> = rounds.iter().filter_map(|r| r.candidate.as_ref()).collect();
    let missing = rounds.len() - cands.len();
    let mut out = vec![Check::new(
        "candidate rounds without a report",
        CheckKind::Outcome,
        missing as f64,
        0.0,
    )
    .basis("0: every candidate round reports")];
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
            timing_checks(&same).iter().all(|c| c.pass && c.gated),
            "{:?}",
            timing_checks(&same)
        );
        let slower = rounds(10, |i| {
            (
                side(300 + jitter(i), 4.0, 0),
                side(2300 + jitter(i + 3), 4.0, 0),
            )
        });
        let c = timing_checks(&slower);
        let compute = named(&c, "controller_compute p50");
        assert!(!compute.pass, "{compute:?}");
        let e = compute.effect.unwrap();
        assert!(e.shift.estimate > 1.9 && e.shift.low > 1.8, "{e:?}");
        assert!((e.base - 0.345).abs() < 0.05, "{e:?}");
    }

    #[test]
    fn one_write_per_cycle_and_one_allocation_fail_the_hygiene_checks() {
        let ok = rounds(8, |_| (side(300, 4.0, 0), side(300, 4.0, 0)));
        assert!(
            hygiene_checks(&ok).iter().all(|c| c.pass),
            "{:?}",
            hygiene_checks(&ok)
        );
        let write = rounds(8, |_| (side(300, 4.0, 0), side(300, 5.0, 0)));
        assert!(!named(&hygiene_checks(&write), "controller system calls per cycle").pass);
        let alloc = rounds(8, |_| (side(300, 4.0, 0), side(300, 4.0, 2000)));
        assert!(
            !named(
                &hygiene_checks(&alloc),
                "controller allocations by project code"
            )
            .pass
        );
    }

    #[test]
    fn too_few_rounds_are_reported_not_judged() {
        let few = rounds(4, |_| (side(300, 4.0, 0), side(9000, 4.0, 0)));
        let c = timing_checks(&few);
        let compute = named(&c, "controller_compute p50");
        assert!(
            !compute.gated && compute.basis.contains("not judged"),
            "{compute:?}"
        );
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
        assert!(
            !named(
                &outcome_checks(&missing),
                "candidate rounds without a report"
            )
            .pass
        );
    }
}
