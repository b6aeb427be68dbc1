//! The CI gate's checks: pure functions from measurements and a baseline
//! to verdicts. `bench ci` measures and hands its reports here; this
//! module only judges, so every rule is unit-tested without a run.
//!
//! Three families:
//! - **deterministic** counters, gated on any machine: instructions per
//!   step (valgrind), allocations, page faults, context switches and
//!   system calls per real-time cycle;
//! - **timing**, gated only on the baseline's machine (see
//!   [`bench_report::provenance::Fingerprint`]): compute percentiles against the
//!   baseline, latency as ratios to floors measured in the same run;
//! - **the run itself**: it completed and equals its offline replay.

use bench_report::icount::StepInstructions;
use bench_report::jitter::{JitterReport, Placement};
use bench_report::provenance::Fingerprint;
use bench_report::run::{hygiene_of, Process};
use loop_core::config::WaitStrategy;
use loop_platform::thread_counters::{SyscallCounter, ThreadCounterReport};
use loop_stats::{self as stats, Series};
use serde::{Deserialize, Serialize};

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

/// One process's hygiene figures in the baseline (per real-time cycle).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct HygieneFigure {
    /// Which process.
    pub process: Process,
    /// Allocations inside iceoryx2 calls per cycle.
    pub ipc_allocations_per_cycle: f64,
    /// Every system call per cycle (None: no tracepoint counter when written).
    pub syscalls_per_cycle: Option<f64>,
    /// Read- and write-family system calls per cycle.
    pub read_write_syscalls_per_cycle: f64,
}

/// The gate's limits (written with the baseline, set from measured distributions).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Limits {
    /// Compute percentile limit: baseline × factor + slack.
    pub compute_factor: f64,
    /// Compute percentile slack (us).
    pub compute_slack_us: f64,
    /// Instructions per step may exceed the baseline by this much (%).
    pub instructions_tolerance_percent: f64,
    /// iceoryx2 allocations per cycle may exceed the baseline by this much.
    pub ipc_allocations_margin_per_cycle: f64,
    /// Context switches per cycle may exceed what the strategy implies by this much.
    pub switches_margin_per_cycle: f64,
    /// System calls per cycle may exceed the baseline by this much.
    pub syscalls_margin_per_cycle: f64,
    /// Limit of plant wake p50 / floor p50.
    pub max_plant_wake_p50_over_floor: f64,
    /// Limit of the median window's plant wake p99 / floor p99.
    pub max_plant_wake_window_p99_over_floor: f64,
    /// Limit of state-to-torque p50 / ping-pong p50.
    pub max_state_to_torque_p50_over_pingpong: f64,
}

/// The committed baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Baseline {
    /// How it was made.
    pub note: String,
    /// `git describe` of the build that wrote it.
    pub build: String,
    /// The machine it was measured on.
    pub fingerprint: Fingerprint,
    /// The wait strategy it was measured with.
    pub strategy: WaitStrategy,
    /// Compute-time figures.
    pub compute: Vec<BaselineFigure>,
    /// Instructions per step (empty: written with --no-icount).
    pub instructions: Vec<StepInstructions>,
    /// Hygiene figures of both processes.
    pub hygiene: Vec<HygieneFigure>,
    /// The limits.
    pub limits: Limits,
}

/// Which family a check belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CheckKind {
    /// A count that does not depend on timing: gated on any machine.
    Deterministic,
    /// A timing figure: gated only on the baseline's machine.
    Timing,
    /// The run's outcome (exit codes, replay).
    Outcome,
}

/// One gate check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// What is checked.
    pub what: String,
    /// Its family.
    pub kind: CheckKind,
    /// Measured (NaN: not measured; null in JSON).
    #[serde(with = "crate::shift::non_finite_as_null")]
    pub value: f64,
    /// The largest passing value.
    #[serde(with = "crate::shift::non_finite_as_null")]
    pub limit: f64,
    /// Unit of value and limit ("" for a ratio or count).
    pub unit: String,
    /// How the limit was formed.
    pub basis: String,
    /// value <= limit.
    pub pass: bool,
    /// Can VM noise alone fail it? Then only a failure in every attempt fails the gate.
    pub noise_sensitive: bool,
    /// False when the check is reported but not judged (no figure of this machine to judge it by).
    pub gated: bool,
    /// A/B checks (`bench ci --against`): the shift and both builds' medians.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub effect: Option<Effect>,
}

/// What an A/B check measured: the shift of candidate over base with its
/// interval, and each build's median over the rounds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct Effect {
    /// Candidate − base.
    pub shift: crate::shift::Shift,
    /// The base's median.
    #[serde(with = "crate::shift::non_finite_as_null")]
    pub base: f64,
    /// The candidate's median.
    #[serde(with = "crate::shift::non_finite_as_null")]
    pub candidate: f64,
    /// The one-sided p-value of a shift above the smallest failing one,
    /// and the level Holm's procedure tested it at (None: not a test).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub test: Option<ShiftTest>,
}

/// An A/B shift check as one hypothesis of the family (docs/ci-gate.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct ShiftTest {
    /// P(a shift this clear | the true shift is the smallest failing one).
    pub p_value: f64,
    /// Holm's level for its rank: family α / (checks − rank + 1).
    pub level: f64,
    /// Its rank by p-value among the family, from 1.
    pub rank: usize,
    /// How many shift checks the family holds.
    pub family: usize,
}

impl Check {
    /// A judged check that passes when `value <= limit` (a NaN fails).
    pub fn new(what: impl Into<String>, kind: CheckKind, value: f64, limit: f64) -> Self {
        Check {
            what: what.into(),
            kind,
            value,
            limit,
            unit: String::new(),
            basis: String::new(),
            pass: value.is_finite() && value <= limit,
            noise_sensitive: false,
            gated: true,
            effect: None,
        }
    }
    /// With a unit.
    pub fn unit(mut self, u: &str) -> Self {
        self.unit = u.into();
        self
    }
    /// With how its limit was formed.
    pub fn basis(mut self, b: impl Into<String>) -> Self {
        self.basis = b.into();
        self
    }
    /// Marked noise-sensitive.
    pub fn noisy(mut self) -> Self {
        self.noise_sensitive = true;
        self
    }

    /// Failed and judged.
    pub fn failed(&self) -> bool {
        self.gated && !self.pass
    }

    /// The measured value with its unit, for tables.
    pub fn value_text(&self) -> String {
        fmt_value(self.value, &self.unit)
    }

    /// The limit with its unit, for tables.
    pub fn limit_text(&self) -> String {
        fmt_value(self.limit, &self.unit)
    }

    /// An A/B check's shift with its interval and both medians, e.g.
    /// `+9.753 us [9.612, 9.799] (base 0.338, candidate 10.1)`; None for
    /// a check without a shift.
    pub fn effect_text(&self) -> Option<String> {
        let e = self.effect?;
        let u = if self.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", self.unit)
        };
        let num = |v: f64| {
            let v = v + 0.0; // -0.0 prints as 0.000
            if !v.is_finite() {
                "-".to_string()
            } else if v.abs() >= 10.0 {
                format!("{v:.1}")
            } else {
                format!("{v:.3}")
            }
        };
        let sign = if e.shift.estimate >= 0.0 { "+" } else { "" };
        Some(format!(
            "{sign}{}{u} [{}, {}] (base {}, candidate {})",
            num(e.shift.estimate),
            num(e.shift.low),
            num(e.shift.high),
            num(e.base),
            num(e.candidate)
        ))
    }

    /// What was measured, for messages and tables: the shift for an A/B
    /// check, else the value.
    pub fn measured_text(&self) -> String {
        self.effect_text().unwrap_or_else(|| self.value_text())
    }
}

/// A value with its unit, 3 decimals below 10 and 1 above.
pub fn fmt_value(v: f64, unit: &str) -> String {
    if !v.is_finite() {
        return "-".into();
    }
    let digits = if v != 0.0 && v.abs() < 10.0 { 3 } else { 1 };
    if unit.is_empty() {
        format!("{v:.digits$}")
    } else {
        format!("{v:.digits$} {unit}")
    }
}

/// What the attempts so far mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// No judged check failed in the last attempt, or none failed in every attempt.
    Pass,
    /// A stable check failed, or the same noise-sensitive check failed in
    /// every one of the attempts allowed: a regression.
    Fail,
    /// A noise-sensitive check has failed in every attempt so far and
    /// attempts remain: measure again.
    MeasureAgain,
}

/// The gate's one retry rule (docs/ci-gate.md, `bench gate-stats`): a
/// stable check fails the gate at once; a noise-sensitive check fails it
/// only when that same check failed in every one of `attempts` attempts.
/// `history` holds each attempt's checks so far, oldest first.
pub fn verdict(history: &[&[Check]], attempts: u32) -> Verdict {
    let Some(last) = history.last() else {
        return Verdict::MeasureAgain;
    };
    if last.iter().any(|c| c.failed() && !c.noise_sensitive) {
        return Verdict::Fail;
    }
    let failed_in =
        |attempt: &[Check], what: &str| attempt.iter().any(|c| c.what == what && c.failed());
    let every_time = last
        .iter()
        .filter(|c| c.failed())
        .any(|c| history.iter().all(|a| failed_in(a, &c.what)));
    match every_time {
        false => Verdict::Pass,
        true if history.len() as u32 >= attempts => Verdict::Fail,
        true => Verdict::MeasureAgain,
    }
}

/// Why a check that compares with a stored figure is not judged here.
pub const NEEDS_OWN_BASELINE: &str =
    "not judged: no baseline of this machine (bench ci --against REV, or --write-baseline)";

/// A check reported but not judged: its stored figure is not this machine's.
fn unjudged(what: String, kind: CheckKind, value: f64, unit: &str) -> Check {
    let mut c = Check::new(what, kind, value, f64::NAN)
        .unit(unit)
        .basis(NEEDS_OWN_BASELINE);
    c.gated = false;
    c
}

/// Instructions per step against the baseline (deterministic, stable); with
/// no baseline of this machine, reported but not judged (the counts depend
/// on the CPU's libm variant and on the compiler).
pub fn instruction_checks(counts: &[StepInstructions], b: Option<&Baseline>) -> Vec<Check> {
    let Some(b) = b else {
        return counts
            .iter()
            .map(|c| {
                let what = format!("{} instructions per step", c.kind.name());
                unjudged(what, CheckKind::Deterministic, c.per_step, "")
            })
            .collect();
    };
    let tol = b.limits.instructions_tolerance_percent;
    let new_steps = counts
        .iter()
        .filter(|c| b.instructions.iter().all(|base| base.kind != c.kind))
        .map(|c| {
            let what = format!("{} instructions per step", c.kind.name());
            let mut check = Check::new(what, CheckKind::Deterministic, c.per_step, f64::NAN)
                .basis("not judged: the baseline does not count this step");
            check.gated = false;
            check
        });
    b.instructions
        .iter()
        .map(|base| {
            let got = counts
                .iter()
                .find(|c| c.kind == base.kind)
                .map_or(f64::NAN, |c| c.per_step);
            Check::new(
                format!("{} instructions per step", base.kind.name()),
                CheckKind::Deterministic,
                got,
                base.per_step * (1.0 + tol / 100.0),
            )
            .basis(format!("baseline {:.1} + {tol} %", base.per_step))
        })
        .chain(new_steps)
        .collect()
}

/// Voluntary and involuntary context switches per cycle that `process`'s
/// loop implies, for the controller's wait strategy and the placement.
///
/// - The plant blocks twice per cycle: its absolute sleep to the tick, and
///   its wait for the torque.
/// - The controller blocks once when it waits on the event or sleeps
///   before polling (hybrid), never when it spins.
/// - On one core, the plant wakes on the controller's notify and preempts
///   it: one involuntary switch of the controller per cycle.
pub fn implied_switches(
    process: Process,
    strategy: WaitStrategy,
    placement: Placement,
) -> (f64, f64) {
    match process {
        Process::Plant => (2.0, 0.0),
        Process::Controller => {
            let voluntary = if strategy == WaitStrategy::Spin {
                0.0
            } else {
                1.0
            };
            let involuntary = if placement == Placement::SameCore {
                1.0
            } else {
                0.0
            };
            (voluntary, involuntary)
        }
    }
}

/// Real-time hygiene of both processes' real-time threads. Allocations by
/// project code, page faults and switches have absolute rules; iceoryx2
/// allocations and system calls compare with `b`'s figures, and are not
/// judged without a baseline of this machine.
pub fn hygiene_checks(r: &JitterReport, b: Option<&Baseline>, limits: &Limits) -> Vec<Check> {
    let mut out = Vec::new();
    for p in Process::ALL {
        let name = p.name();
        let base = b.and_then(|b| b.hygiene.iter().find(|h| h.process == p));
        let Some((h, a)) = hygiene_of(&r.run, p) else {
            out.push(Check::new(
                format!("{name} report missing"),
                CheckKind::Outcome,
                1.0,
                0.0,
            ));
            continue;
        };
        let ipc_per_cycle = if a.cycles == 0 {
            f64::NAN
        } else {
            a.ipc_count as f64 / a.cycles as f64
        };
        out.push(
            Check::new(
                format!("{name} allocations by project code"),
                CheckKind::Deterministic,
                a.project_count as f64,
                0.0,
            )
            .basis("exactly 0"),
        );
        let m = limits.ipc_allocations_margin_per_cycle;
        let what = format!("{name} iceoryx2 allocations per cycle");
        out.push(match base {
            Some(base) => Check::new(
                what,
                CheckKind::Deterministic,
                ipc_per_cycle,
                base.ipc_allocations_per_cycle + m,
            )
            .basis(format!(
                "baseline {:.3} + {m}",
                base.ipc_allocations_per_cycle
            )),
            None => unjudged(what, CheckKind::Deterministic, ipc_per_cycle, ""),
        });
        out.extend(counter_checks(p, h, base, r, limits));
    }
    out
}

fn counter_checks(
    process: Process,
    h: &ThreadCounterReport,
    base: Option<&HygieneFigure>,
    r: &JitterReport,
    l: &Limits,
) -> Vec<Check> {
    let name = process.name();
    let per = |n: u64| {
        if h.cycles == 0 {
            f64::NAN
        } else {
            h.per_cycle(n)
        }
    };
    let warm = format!("after {} warm-up cycles", h.warmup_cycles);
    let (vol, invol) = implied_switches(process, r.strategy, r.placement);
    let sm = l.switches_margin_per_cycle;
    let cm = l.syscalls_margin_per_cycle;
    let mut v = vec![
        Check::new(
            format!("{name} page faults"),
            CheckKind::Deterministic,
            (h.counts.minor_faults + h.counts.major_faults) as f64,
            0.0,
        )
        .basis(format!("0 {warm}"))
        .noisy(),
        Check::new(
            format!("{name} voluntary switches per cycle"),
            CheckKind::Deterministic,
            per(h.counts.voluntary_switches),
            vol + sm,
        )
        .basis(format!("{vol} implied by {} + {sm}", r.strategy.name()))
        .noisy(),
        Check::new(
            format!("{name} involuntary switches per cycle"),
            CheckKind::Deterministic,
            per(h.counts.involuntary_switches),
            invol + sm,
        )
        .basis(format!("{invol} implied by {} + {sm}", r.placement.name()))
        .noisy(),
    ];
    let what = format!("{name} system calls per cycle");
    let Some(base) = base else {
        let n = h.counts.syscalls.unwrap_or(0);
        v.push(unjudged(what, CheckKind::Deterministic, per(n), "").noisy());
        return v;
    };
    let (got, limit, basis) = match (
        h.syscall_counter,
        h.counts.syscalls,
        base.syscalls_per_cycle,
    ) {
        (SyscallCounter::Tracepoint, Some(n), Some(bs)) => (
            per(n),
            bs + cm,
            format!("baseline {bs:.3} + {cm} (every call, tracepoint)"),
        ),
        _ => {
            let rw = h.counts.read_syscalls.unwrap_or(0) + h.counts.write_syscalls.unwrap_or(0);
            let bs = base.read_write_syscalls_per_cycle;
            (
                per(rw),
                bs + cm,
                format!("baseline {bs:.3} + {cm} (read/write family only: no tracepoint counter)"),
            )
        }
    };
    v.push(
        Check::new(what, CheckKind::Deterministic, got, limit)
            .basis(basis)
            .noisy(),
    );
    v
}

/// The compute figures a baseline carries.
pub const COMPUTE_SERIES: [Series; 2] = [Series::ControllerCompute, Series::PlantCycleExec];

/// Timing checks: compute percentiles against `b` (not judged without a
/// baseline of this machine), and latency as ratios to the same run's
/// floors, which need no stored figure.
pub fn timing_checks(r: &JitterReport, b: Option<&Baseline>, l: &Limits) -> Vec<Check> {
    let mut checks = Vec::new();
    let hists = bench_report::run::histograms(&r.run);
    if b.is_none() {
        for series in COMPUTE_SERIES {
            let h = stats::find(&hists, series);
            for label in ["p50", "p99"] {
                let got = h.map_or(f64::NAN, |h| {
                    let s = &h.summary;
                    (if label == "p50" { s.p50_ns } else { s.p99_ns }) as f64
                });
                let what = format!("{} {label}", series.name());
                checks.push(unjudged(what, CheckKind::Timing, got / 1000.0, "us").noisy());
            }
        }
    }
    for f in b.map_or(&[][..], |b| &b.compute[..]) {
        let h = hists.iter().find(|h| h.name == f.name);
        for (label, base) in [("p50", f.p50_ns), ("p99", f.p99_ns)] {
            let got = h.map_or(f64::NAN, |h| {
                let s = &h.summary;
                if label == "p50" {
                    s.p50_ns
                } else {
                    s.p99_ns
                }
            } as f64);
            let limit_us = base as f64 / 1000.0 * l.compute_factor + l.compute_slack_us;
            checks.push(
                Check::new(
                    format!("{} {label}", f.name),
                    CheckKind::Timing,
                    got / 1000.0,
                    limit_us,
                )
                .unit("us")
                .basis(format!(
                    "baseline {:.2} us x {} + {} us",
                    base as f64 / 1000.0,
                    l.compute_factor,
                    l.compute_slack_us
                )),
            );
            // Noise-sensitive, the medians too: on a shared runner, a
            // neighbour's load moves them by microseconds for a whole attempt.
            checks.last_mut().expect("just pushed").noise_sensitive = true;
        }
    }
    checks.push(
        Check::new(
            "misses caused by controller compute",
            CheckKind::Timing,
            r.compute_misses() as f64,
            0.0,
        )
        .basis("0 (a VM stall between receive and send is blamed on compute)")
        .noisy(),
    );
    for (what, v, limit) in [
        (
            "plant wake p50 / floor p50 (same run)",
            r.ratios.plant_wake_p50_over_floor,
            l.max_plant_wake_p50_over_floor,
        ),
        (
            "plant wake p99 / floor p99, median 1000-tick window",
            r.ratios.plant_wake_window_p99_over_floor,
            l.max_plant_wake_window_p99_over_floor,
        ),
        (
            "state-to-torque p50 / ping-pong p50 (same run)",
            r.ratios.state_to_torque_p50_over_pingpong,
            l.max_state_to_torque_p50_over_pingpong,
        ),
    ] {
        checks.push(
            Check::new(what, CheckKind::Timing, v, limit)
                .basis("limit set from measured clean runs (docs/ci-gate.md)")
                .noisy(),
        );
    }
    checks
}

/// A process's exit code must be 0; a kill counts as 256, above every
/// real code. Peer lost (3) can be a VM stall: noise-sensitive.
pub fn exit_check(what: &str, code: Option<i32>) -> Check {
    let value = code.map_or(256.0, |c| f64::from(c).abs());
    let check = Check::new(what, CheckKind::Outcome, value, 0.0)
        .basis("0 (256: killed by a signal; 3, peer lost, can be a VM stall)");
    if code == Some(i32::from(loop_transport::process::PEER_LOST)) {
        check.noisy()
    } else {
        check
    }
}

/// The run completed and equals its offline replay.
///
/// Stable, except for what a VM stall alone can cause: a peer declared
/// lost (exit 3, a stall longer than the watchdog), and a run that cannot
/// be replayed because a stall made the plant restart a trial. Those fail
/// the gate only when they happen in every attempt; a crash, a kill, any
/// other exit code, or a replay that differs fails it at once.
pub fn outcome_checks(r: &JitterReport) -> Vec<Check> {
    let exit = exit_check;
    let replay = match &r.run.replay {
        Some(x) => Check::new(
            "run differs from its offline replay",
            CheckKind::Outcome,
            if x.identical { 0.0 } else { 1.0 },
            0.0,
        )
        .basis("0: identical to the last bit"),
        None => {
            let why = bench_report::run::replay_blocker(&r.run.config, &r.run)
                .unwrap_or_else(|| "not attempted".into());
            Check::new(
                "run differs from its offline replay",
                CheckKind::Outcome,
                1.0,
                0.0,
            )
            .basis(format!(
                "0: identical to the last bit (not replayable: {why})"
            ))
            .noisy()
        }
    };
    vec![
        exit("plant exit code", r.run.exit_codes.plant),
        exit("controller exit code", r.run.exit_codes.controller),
        replay,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(pass: bool, noise_sensitive: bool) -> Check {
        let mut c = Check::new("x", CheckKind::Timing, if pass { 0.0 } else { 1.0 }, 0.5);
        c.noise_sensitive = noise_sensitive;
        c
    }

    #[test]
    fn stable_failures_fail_at_once_noisy_ones_only_in_every_attempt() {
        let all_pass = [check(true, false), check(true, true)];
        assert_eq!(verdict(&[&all_pass], 3), Verdict::Pass);
        let stable_fails = [check(false, false), check(true, true)];
        assert_eq!(verdict(&[&stable_fails], 3), Verdict::Fail);
        let both_fail = [check(false, false), check(false, true)];
        assert_eq!(verdict(&[&both_fail], 3), Verdict::Fail);
        let noisy_fails = [check(true, false), check(false, true)];
        assert_eq!(verdict(&[&noisy_fails], 3), Verdict::MeasureAgain);
        assert_eq!(
            verdict(&[&noisy_fails, &noisy_fails], 3),
            Verdict::MeasureAgain
        );
        let thrice: [&[Check]; 3] = [&noisy_fails, &noisy_fails, &noisy_fails];
        assert_eq!(verdict(&thrice, 3), Verdict::Fail);
        assert_eq!(verdict(&[&noisy_fails], 1), Verdict::Fail);
    }

    #[test]
    fn a_different_noisy_check_in_each_attempt_passes() {
        let named = |what: &str, pass: bool| {
            let mut c = Check::new(what, CheckKind::Timing, if pass { 0.0 } else { 1.0 }, 0.5);
            c.noise_sensitive = true;
            c
        };
        let a = [named("wake p99", false), named("window p99", true)];
        let b = [named("wake p99", true), named("window p99", false)];
        // Some noisy check failed in every attempt, never the same one.
        assert_eq!(verdict(&[&a, &b], 3), Verdict::Pass);
        let thrice: [&[Check]; 3] = [&a, &b, &a];
        assert_eq!(verdict(&thrice, 3), Verdict::Pass);
        // The same one in every attempt fails.
        let thrice: [&[Check]; 3] = [&a, &a, &a];
        assert_eq!(verdict(&thrice, 3), Verdict::Fail);
    }

    #[test]
    fn an_ungated_failure_does_not_fail_the_gate() {
        let mut c = check(false, false);
        c.gated = false;
        assert_eq!(verdict(&[&[c]], 3), Verdict::Pass);
    }

    #[test]
    fn a_missing_figure_fails_and_round_trips_through_json() {
        let c = Check::new("x", CheckKind::Deterministic, f64::NAN, f64::INFINITY);
        assert!(!c.pass);
        let text = serde_json::to_string(&c).unwrap();
        assert!(text.contains("\"value\":null,\"limit\":null"), "{text}");
        let back: Check = serde_json::from_str(&text).unwrap();
        assert!(back.value.is_nan() && back.limit.is_nan() && !back.pass);
        let ok = Check::new("y", CheckKind::Timing, 1.5, 2.0);
        assert_eq!(
            serde_json::from_str::<Check>(&serde_json::to_string(&ok).unwrap()).unwrap(),
            ok
        );
    }

    #[test]
    fn only_what_a_stall_can_cause_is_retried_among_outcomes() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/data/trend/a/report.json"
        ))
        .unwrap();
        let clean: JitterReport = serde_json::from_str(&text).unwrap();
        let checks = outcome_checks(&clean);
        assert!(
            checks.iter().all(|c| c.pass && !c.noise_sensitive),
            "{checks:?}"
        );
        let with = |f: &dyn Fn(&mut JitterReport)| {
            let mut r = clean.clone();
            f(&mut r);
            outcome_checks(&r)
        };
        // Peer lost: retried. A failure or a kill: at once.
        let lost = with(&|r| r.run.exit_codes.controller = Some(3));
        assert!(!lost[1].pass && lost[1].noise_sensitive);
        let failed = with(&|r| r.run.exit_codes.controller = Some(1));
        assert!(!failed[1].pass && !failed[1].noise_sensitive);
        let killed = with(&|r| r.run.exit_codes.plant = None);
        assert!(!killed[0].pass && !killed[0].noise_sensitive);
        // A restart makes the run unreplayable: retried, and the basis says why.
        let restarted = with(&|r| {
            r.run.replay = None;
            r.run.plant.as_mut().unwrap().restarts = 1;
        });
        assert!(!restarted[2].pass && restarted[2].noise_sensitive);
        assert!(
            restarted[2].basis.contains("restarted a trial 1 time"),
            "{:?}",
            restarted[2]
        );
        // A replay that differs: at once.
        let differs = with(&|r| r.run.replay.as_mut().unwrap().identical = false);
        assert!(!differs[2].pass && !differs[2].noise_sensitive);
    }

    #[test]
    fn switches_implied_by_strategy_and_placement() {
        use Placement::*;
        use WaitStrategy::*;
        assert_eq!(
            implied_switches(Process::Plant, Event, SameCore),
            (2.0, 0.0)
        );
        assert_eq!(
            implied_switches(Process::Controller, Event, SameCore),
            (1.0, 1.0)
        );
        assert_eq!(
            implied_switches(Process::Controller, Event, Split),
            (1.0, 0.0)
        );
        assert_eq!(
            implied_switches(Process::Controller, Spin, Split),
            (0.0, 0.0)
        );
        assert_eq!(
            implied_switches(Process::Controller, Hybrid, Split),
            (1.0, 0.0)
        );
    }

    #[test]
    fn instruction_check_holds_the_tolerance() {
        use bench_report::icount::StepKind;
        let b = crate::baselines::committed_baselines().remove(0).1;
        let base = b.instructions[0];
        let at = |f: f64| StepInstructions {
            per_step: base.per_step * f,
            ..base
        };
        let tol = 1.0 + b.limits.instructions_tolerance_percent / 100.0;
        assert!(instruction_checks(&[at(1.0)], Some(&b))[0].pass);
        assert!(instruction_checks(&[at(tol * 0.999)], Some(&b))[0].pass);
        assert!(
            !instruction_checks(&[at(1.05)], Some(&b))[0].pass,
            "5 % more must fail"
        );
        assert!(
            !instruction_checks(&[], Some(&b))[0].pass,
            "a missing count fails"
        );
        assert_eq!(base.kind, StepKind::Controller);
        // Without a baseline of this machine: reported, never judged.
        let unjudged = instruction_checks(&[at(1.05)], None);
        assert!(!unjudged[0].gated && unjudged[0].basis.contains("--against"));
        assert_eq!(verdict(&[&unjudged], 3), Verdict::Pass);
    }
}
