//! The shift between two builds, from paired rounds: the Hodges-Lehmann
//! estimate (the median of the Walsh averages of the paired differences)
//! and its distribution-free confidence interval from the exact null
//! distribution of Wilcoxon's signed-rank statistic.
//!
//! Each round measures the base and the candidate under the same
//! conditions (the same placement and cores, back to back or at once), so
//! one difference per round cancels what the round shares: the machine's
//! mood of that minute, the core, the placement. The signed-rank interval
//! assumes only that the differences are independent and symmetric about
//! the true shift; no normality, which a VM's latency never has.

/// A shift estimate with its interval, in the unit of the figures.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct Shift {
    /// Hodges-Lehmann estimate of candidate − base.
    #[serde(with = "non_finite_as_null")]
    pub estimate: f64,
    /// Lower bound: with probability at least 1 − α the true shift is above it.
    #[serde(with = "non_finite_as_null")]
    pub low: f64,
    /// Upper bound: with probability at least 1 − α the true shift is below it.
    #[serde(with = "non_finite_as_null")]
    pub high: f64,
    /// Pairs it was computed from.
    pub pairs: usize,
}

/// How many of the 2^n equally likely sign patterns give each value of the
/// signed-rank statistic T+ (0 ..= n(n+1)/2) under no shift.
fn signed_rank_counts(n: usize) -> Vec<f64> {
    let max = n * (n + 1) / 2;
    let mut counts = vec![0.0; max + 1];
    counts[0] = 1.0;
    for rank in 1..=n {
        for t in (rank..=max).rev() {
            counts[t] += counts[t - rank];
        }
    }
    counts
}

/// The largest c with P(T+ <= c) <= alpha under no shift, or None when
/// even c = 0 is too likely (too few pairs for this alpha).
pub fn critical_count(n: usize, alpha: f64) -> Option<usize> {
    if n == 0 {
        return None;
    }
    let counts = signed_rank_counts(n);
    let total = 2f64.powi(n as i32);
    let mut cumulative = 0.0;
    let mut c = None;
    for (t, k) in counts.iter().enumerate() {
        cumulative += k;
        if cumulative / total <= alpha {
            c = Some(t);
        } else {
            break;
        }
    }
    c
}

/// The fewest pairs that can show a shift at one-sided level `alpha`.
pub fn min_pairs(alpha: f64) -> usize {
    (1..64)
        .find(|&n| critical_count(n, alpha).is_some())
        .unwrap_or(64)
}

/// The sorted Walsh averages (d_i + d_j) / 2, i <= j.
fn walsh_averages(d: &[f64]) -> Vec<f64> {
    let mut w = Vec::with_capacity(d.len() * (d.len() + 1) / 2);
    for i in 0..d.len() {
        for j in i..d.len() {
            w.push((d[i] + d[j]) / 2.0);
        }
    }
    w.sort_by(f64::total_cmp);
    w
}

fn median_sorted(v: &[f64]) -> f64 {
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// The shift of `candidate` over `base`, pair by pair (pairs where either
/// figure is not finite are left out), with bounds at one-sided level
/// `alpha` each. Too few pairs: infinite bounds, which judge nothing.
pub fn paired_shift(base: &[f64], candidate: &[f64], alpha: f64) -> Shift {
    let d = finite_differences(base, candidate);
    let w = walsh_averages(&d);
    let (low, high) = match critical_count(d.len(), alpha) {
        Some(c) => (w[c], w[w.len() - 1 - c]),
        None => (f64::NEG_INFINITY, f64::INFINITY),
    };
    Shift {
        estimate: median_sorted(&w),
        low,
        high,
        pairs: d.len(),
    }
}

/// The one-sided p-value of "the shift exceeds `threshold`", from the same
/// pairs as [`paired_shift`]: P(T+ <= k) under a shift of exactly
/// `threshold`, where k counts the Walsh averages at or below it. A Walsh
/// average equal to the threshold (a tie, common for counters that do not
/// move) counts against the shift. Rejecting when this is at most α is the
/// same decision as the lower bound at level α exceeding the threshold.
/// NaN when no pair is finite.
pub fn p_above(base: &[f64], candidate: &[f64], threshold: f64) -> f64 {
    let d = finite_differences(base, candidate);
    if d.is_empty() {
        return f64::NAN;
    }
    let k = walsh_averages(&d)
        .iter()
        .filter(|w| **w <= threshold)
        .count();
    let counts = signed_rank_counts(d.len());
    let total = 2f64.powi(d.len() as i32);
    counts[..=k.min(counts.len() - 1)].iter().sum::<f64>() / total
}

/// One hypothesis's place in Holm's step-down procedure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HolmStep {
    /// Its rank by p-value, from 1 (the smallest).
    pub rank: usize,
    /// The level it is tested at: `family_alpha / (m - rank + 1)`.
    pub level: f64,
    /// Rejected: its p-value and every smaller one met their levels.
    pub rejected: bool,
}

/// Holm's step-down over `p` (one p-value per hypothesis, in any order):
/// the chance of rejecting any true hypothesis is at most `family_alpha`,
/// whatever their dependence. A NaN p-value is never rejected and stops
/// the procedure where it sorts (last).
pub fn holm(p: &[f64], family_alpha: f64) -> Vec<HolmStep> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| {
        let key = |i: usize| if p[i].is_nan() { f64::INFINITY } else { p[i] };
        key(a).total_cmp(&key(b))
    });
    let mut out = vec![
        HolmStep {
            rank: 0,
            level: 0.0,
            rejected: false,
        };
        m
    ];
    let mut still = true;
    for (j, &i) in order.iter().enumerate() {
        let level = family_alpha / (m - j) as f64;
        still = still && p[i] <= level;
        out[i] = HolmStep {
            rank: j + 1,
            level,
            rejected: still,
        };
    }
    out
}

fn finite_differences(base: &[f64], candidate: &[f64]) -> Vec<f64> {
    base.iter()
        .zip(candidate)
        .filter(|(b, c)| b.is_finite() && c.is_finite())
        .map(|(b, c)| c - b)
        .collect()
}

/// The median of the finite values (NaN when there are none).
pub fn median(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    median_sorted(&s)
}

/// JSON has no NaN or infinity: they are written as null and read back as NaN.
pub(crate) mod non_finite_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_null_distribution_is_the_textbook_one() {
        // n = 3: T+ takes 0..=6 with counts 1 1 1 2 1 1 1 (8 patterns).
        assert_eq!(
            signed_rank_counts(3),
            vec![1.0, 1.0, 1.0, 2.0, 1.0, 1.0, 1.0]
        );
        // Tables (Hollander & Wolfe): n = 8, P(T+ <= 1) = 2/256, P(T+ <= 2) = 3/256.
        assert_eq!(critical_count(8, 0.01), Some(1));
        assert_eq!(critical_count(8, 0.05), Some(5)); // P(T+ <= 5) = 10/256 = 0.039, P(<= 6) = 14/256
        assert_eq!(critical_count(6, 0.01), None); // 1/64 > 0.01
        assert_eq!(min_pairs(0.01), 7);
        assert_eq!(min_pairs(0.05), 5);
    }

    #[test]
    fn a_clear_shift_has_an_interval_that_excludes_zero() {
        let base = [1.0, 1.2, 0.9, 1.1, 1.0, 1.3, 0.8, 1.0];
        let cand: Vec<f64> = base.iter().map(|b| b + 2.0).collect();
        let s = paired_shift(&base, &cand, 0.01);
        assert_eq!(s.pairs, 8);
        assert!((s.estimate - 2.0).abs() < 1e-12, "{s:?}");
        assert!(s.low > 1.99 && s.high < 2.01, "{s:?}");
    }

    #[test]
    fn no_shift_keeps_zero_inside_and_a_stall_cannot_move_the_bound() {
        let base = [1.0, 1.2, 0.9, 1.1, 1.0, 1.3, 0.8, 1.0, 1.1, 0.9];
        let mut cand = [1.1, 1.0, 1.0, 1.0, 1.2, 1.1, 0.9, 0.9, 1.0, 1.0];
        let s = paired_shift(&base, &cand, 0.01);
        assert!(s.low < 0.0 && s.high > 0.0, "{s:?}");
        // One round hit by a 5 ms stall on the candidate's side only.
        cand[3] = 5000.0;
        let stalled = paired_shift(&base, &cand, 0.01);
        assert!(
            stalled.low < 0.1,
            "one bad round cannot fail the gate: {stalled:?}"
        );
    }

    #[test]
    fn too_few_pairs_judge_nothing_and_nan_pairs_are_left_out() {
        let s = paired_shift(&[1.0, 2.0, 3.0], &[9.0, 9.0, 9.0], 0.01);
        assert!(s.low.is_infinite() && s.low < 0.0, "{s:?}");
        let s = paired_shift(&[1.0, f64::NAN], &[2.0, 3.0], 0.05);
        assert_eq!(s.pairs, 1);
        assert_eq!(median(&[3.0, f64::NAN, 1.0, 2.0]), 2.0);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn the_p_value_decides_as_the_bound_does_and_ties_count_against_a_shift() {
        let base = [1.0, 1.2, 0.9, 1.1, 1.0, 1.3, 0.8, 1.0, 1.1, 0.9];
        let cand: Vec<f64> = base.iter().map(|b| b + 0.4).collect();
        for alpha in [0.001, 0.0025, 0.01, 0.05] {
            for thr in [0.0, 0.2, 0.39, 0.41, 0.6] {
                let by_bound = paired_shift(&base, &cand, alpha).low > thr;
                let by_p = p_above(&base, &cand, thr) <= alpha;
                assert_eq!(by_bound, by_p, "alpha {alpha} threshold {thr}");
            }
        }
        // Ten rounds, every difference exactly 1 syscall per cycle: all ties.
        let same = [4.0; 10];
        let one_more = [5.0; 10];
        assert_eq!(p_above(&same, &one_more, 0.5), 1.0 / 1024.0);
        // The threshold itself: the tied Walsh averages count against it.
        assert_eq!(p_above(&same, &one_more, 1.0), 1.0);
        // No change at all: nothing to reject.
        assert_eq!(p_above(&same, &same, 0.5), 1.0);
        assert!(p_above(&[f64::NAN], &[1.0], 0.0).is_nan());
    }

    #[test]
    fn holm_steps_down_and_stops_at_the_first_hypothesis_it_keeps() {
        // m = 4, family 5 %: levels 1.25 %, 1.67 %, 2.5 %, 5 % in p order.
        let s = holm(&[0.04, 0.001, 0.03, 0.012], 0.05);
        let got: Vec<(usize, bool)> = s.iter().map(|h| (h.rank, h.rejected)).collect();
        assert_eq!(got, [(4, false), (1, true), (3, false), (2, true)]);
        assert!((s[1].level - 0.0125).abs() < 1e-12);
        // Each meets its level in turn: all rejected.
        let s = holm(&[0.001, 0.012, 0.02, 0.06], 0.05);
        assert_eq!(
            s.iter().map(|h| h.rejected).collect::<Vec<_>>(),
            [true, true, true, false]
        );
        // A kept hypothesis stops the rest, even one whose own level it meets.
        let s = holm(&[0.001, 0.03, 0.031, 0.04], 0.05);
        assert_eq!(
            s.iter().map(|h| h.rejected).collect::<Vec<_>>(),
            [true, false, false, false]
        );
        assert!(!holm(&[f64::NAN, 0.0], 0.05)[0].rejected);
    }
}
