//! What happens to the learning memory between two trials: the paper's law
//! keeps the sum, the robust law filters it and supervises it
//! (docs/learning.md).
//!
//! [`LearningPolicy::end_trial`] is a pure function of the trial's metrics,
//! its miss count and the two memories (the one the trial ran with and the
//! one it accumulated). The offline lockstep and the real-time controller's
//! reporter thread call the same code, so a real-time run still equals its
//! replay bit for bit. It is never called on the real-time thread.

use crate::metrics::{TrialMetrics, TrialVerdict};
use loop_core::config::{ControllerConfig, LearningMode};
use serde::{Deserialize, Serialize};

/// One memory: S[n] for every tick of a trial of `N` joints.
pub type Sums<const N: usize = 3> = [[f64; N]];

/// One second-order (or first-order, b2 = a2 = 0) section, transposed direct form II.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Section {
    b: [f64; 3],
    a: [f64; 2],
}

impl Section {
    /// Filters `x` in place, starting from the steady state of its first
    /// sample (so a constant input passes through unchanged).
    fn run(&self, x: &mut [f64]) {
        let Some(&x0) = x.first() else { return };
        let [b0, b1, b2] = self.b;
        let [a1, a2] = self.a;
        let mut s2 = (b2 - a2) * x0;
        let mut s1 = (b1 - a1) * x0 + s2;
        for v in x.iter_mut() {
            let xin = *v;
            let y = b0 * xin + s1;
            s1 = b1 * xin - a1 * y + s2;
            s2 = b2 * xin - a2 * y;
            *v = y;
        }
    }

    /// |H(e^{jω})| at ω = 2π f / fs.
    fn magnitude(&self, w: f64) -> f64 {
        let (c1, s1, c2, s2) = (w.cos(), w.sin(), (2.0 * w).cos(), (2.0 * w).sin());
        let [b0, b1, b2] = self.b;
        let [a1, a2] = self.a;
        let nr = b0 + b1 * c1 + b2 * c2;
        let ni = -(b1 * s1 + b2 * s2);
        let dr = 1.0 + a1 * c1 + a2 * c2;
        let di = -(a1 * s1 + a2 * s2);
        ((nr * nr + ni * ni) / (dr * dr + di * di)).sqrt()
    }
}

/// A zero-phase low-pass filter: a Butterworth filter of the configured
/// order (bilinear transform, prewarped cutoff) run forwards and then
/// backwards over one trial, as `filtfilt` does. Its gain is |H|², its
/// phase zero. The ends are padded with the mirror image of the signal
/// (x[−i] = x[i]): a component at the Nyquist frequency stays alternating
/// across the edge and is removed there too, where an odd reflection would
/// pin the end samples to their unfiltered values.
/// All buffers are allocated in [`QFilter::new`]; filtering allocates nothing.
#[derive(Debug, Clone)]
pub struct QFilter {
    sections: Vec<Section>,
    fs: f64,
    pad: usize,
    scratch: Vec<f64>,
}

impl QFilter {
    /// A filter of Butterworth order `order` with cutoff `cutoff_hz`, at
    /// sampling rate `fs_hz`, for signals of `len` samples.
    pub fn new(order: u32, cutoff_hz: f64, fs_hz: f64, len: usize) -> Self {
        let k = 2.0 * fs_hz;
        let wc = k * (std::f64::consts::PI * cutoff_hz / fs_hz).tan();
        let n = order.max(1) as usize;
        let mut sections = Vec::new();
        for i in 1..=n / 2 {
            // Analog pole pair at wc·exp(jθ), θ = π(2i + n − 1)/(2n).
            let theta = std::f64::consts::PI * (2 * i + n - 1) as f64 / (2 * n) as f64;
            let a = -2.0 * wc * theta.cos();
            let d0 = k * k + a * k + wc * wc;
            let g = wc * wc / d0;
            sections.push(Section {
                b: [g, 2.0 * g, g],
                a: [
                    (2.0 * wc * wc - 2.0 * k * k) / d0,
                    (k * k - a * k + wc * wc) / d0,
                ],
            });
        }
        if n % 2 == 1 {
            let d0 = k + wc;
            sections.push(Section {
                b: [wc / d0, wc / d0, 0.0],
                a: [(wc - k) / d0, 0.0],
            });
        }
        // About three time constants of the filter, within the signal.
        let pad = ((3.0 * fs_hz / cutoff_hz).ceil() as usize).min(len.saturating_sub(1));
        QFilter {
            sections,
            fs: fs_hz,
            pad,
            scratch: vec![0.0; len + 2 * pad],
        }
    }

    /// The zero-phase gain |H(e^{jω})|² at `hz`.
    pub fn gain(&self, hz: f64) -> f64 {
        let w = 2.0 * std::f64::consts::PI * hz / self.fs;
        self.sections
            .iter()
            .map(|s| s.magnitude(w).powi(2))
            .product()
    }

    /// Filters one joint's column of `sums` in place.
    fn filter_joint<const N: usize>(&mut self, sums: &mut Sums<N>, j: usize) {
        let (n, p) = (sums.len(), self.pad);
        if n == 0 {
            return;
        }
        let x = &mut self.scratch[..n + 2 * p];
        for i in 0..p {
            x[p - 1 - i] = sums[i + 1][j];
            x[p + n + i] = sums[n - 2 - i][j];
        }
        for (i, s) in sums.iter().enumerate() {
            x[p + i] = s[j];
        }
        // Forwards, then backwards: the second pass undoes the first's phase.
        for _ in 0..2 {
            for s in &self.sections {
                s.run(x);
            }
            x.reverse();
        }
        for (i, s) in sums.iter_mut().enumerate() {
            s[j] = x[p + i];
        }
    }

    /// Filters every joint of `sums` in place (zero phase).
    pub fn apply<const N: usize>(&mut self, sums: &mut Sums<N>) {
        for j in 0..N {
            self.filter_joint(sums, j);
        }
    }
}

/// The best trial the supervisor has seen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BestTrial<const N: usize = 3> {
    /// Its number.
    pub trial: u32,
    /// Its max |e| per joint (rad).
    #[serde(with = "loop_core::serde_array")]
    pub max_abs_e: [f64; N],
}

impl<const N: usize> BestTrial<N> {
    /// The supervisor's score: the largest max |e| over the joints.
    pub fn score(&self) -> f64 {
        score(&self.max_abs_e)
    }
}

fn score(max_abs_e: &[f64]) -> f64 {
    max_abs_e.iter().fold(0.0f64, |a, &b| a.max(b))
}

/// The supervisor's state; kept in the checkpoint, so a resumed run
/// supervises exactly as an uninterrupted one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SupervisorState<const N: usize = 3> {
    /// The best learned trial so far (its memory is kept beside it).
    pub best: Option<BestTrial<N>>,
    /// Learned trials in a row whose score exceeded factor × the best's.
    pub worse_in_a_row: u32,
}

/// The between-trials step of the learning law for `N` joints (see the
/// module docs).
#[derive(Debug, Clone)]
pub struct LearningPolicy<const N: usize = 3> {
    mode: LearningMode,
    filter: QFilter,
    forgetting: f64,
    learn_max_misses: u64,
    factor: f64,
    trials_to_act: u32,
    state: SupervisorState<N>,
    best_memory: Vec<[f64; N]>,
}

impl<const N: usize> LearningPolicy<N> {
    /// A policy for the configuration's trial.
    pub fn for_config(cfg: &loop_core::Config) -> Self {
        Self::new(&cfg.controller, 1.0 / cfg.period_s(), cfg.ticks_per_trial())
    }

    /// A policy for `ticks`-tick trials at `fs_hz` (no best trial yet).
    pub fn new(cfg: &ControllerConfig, fs_hz: f64, ticks: usize) -> Self {
        LearningPolicy {
            mode: cfg.learning,
            filter: QFilter::new(cfg.q_filter_order, cfg.q_filter_cutoff_hz, fs_hz, ticks),
            forgetting: cfg.forgetting,
            learn_max_misses: u64::from(cfg.learn_max_misses),
            factor: cfg.supervisor_factor,
            trials_to_act: cfg.supervisor_trials,
            state: SupervisorState::default(),
            best_memory: vec![[0.0; N]; ticks],
        }
    }

    /// Restores the supervisor from a checkpoint (its state and the best memory).
    pub fn restore(&mut self, state: SupervisorState<N>, best_memory: Option<&Sums<N>>) {
        self.state = state;
        if let Some(b) = best_memory.filter(|b| b.len() == self.best_memory.len()) {
            self.best_memory.copy_from_slice(b);
        }
    }

    /// The learning mode.
    pub fn mode(&self) -> LearningMode {
        self.mode
    }

    /// The supervisor's state.
    pub fn state(&self) -> SupervisorState<N> {
        self.state
    }

    /// The memory the best trial ran with (meaningful once `state().best` is set).
    pub fn best_memory(&self) -> &Sums<N> {
        &self.best_memory
    }

    /// The zero-phase Q-filter (robust mode).
    pub fn filter(&self) -> &QFilter {
        &self.filter
    }

    /// Ends trial `m.trial`: `start` is the memory it ran with, `learned`
    /// that memory plus the trial's z; writes the next trial's memory into
    /// `next` and says what was done.
    pub fn end_trial(
        &mut self,
        m: &TrialMetrics<N>,
        misses: u64,
        start: &Sums<N>,
        learned: &Sums<N>,
        next: &mut Sums<N>,
    ) -> TrialVerdict {
        if self.mode == LearningMode::Paper {
            next.copy_from_slice(learned);
            return TrialVerdict::Learned;
        }
        if misses > self.learn_max_misses {
            next.copy_from_slice(start);
            return TrialVerdict::Discarded { misses };
        }
        let s = score(&m.max_abs_e);
        match self.state.best {
            Some(b) if s >= b.score() => {
                if s > self.factor * b.score() {
                    self.state.worse_in_a_row += 1;
                } else {
                    self.state.worse_in_a_row = 0;
                }
            }
            _ => {
                self.state.best = Some(BestTrial {
                    trial: m.trial,
                    max_abs_e: m.max_abs_e,
                });
                self.state.worse_in_a_row = 0;
                self.best_memory.copy_from_slice(start);
            }
        }
        if self.state.worse_in_a_row >= self.trials_to_act {
            self.state.worse_in_a_row = 0;
            next.copy_from_slice(&self.best_memory);
            let best_trial = self.state.best.map_or(0, |b| b.trial);
            return TrialVerdict::RestoredBest { best_trial };
        }
        for (n, l) in next.iter_mut().zip(learned) {
            *n = l.map(|v| v * self.forgetting);
        }
        self.filter.apply(next);
        TrialVerdict::Learned
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use loop_core::Config;

    fn robust(extra: &[&str]) -> Config {
        let mut o = vec!["controller.learning=robust".to_string()];
        o.extend(extra.iter().map(|s| s.to_string()));
        Config::load(None, &o).unwrap()
    }

    fn metrics(trial: u32, e: f64) -> TrialMetrics {
        TrialMetrics {
            trial,
            max_abs_e: [e, e / 10.0, e / 2.0],
            rms_e: [0.0; 3],
            max_abs_ed: [0.0; 3],
            samples: 10,
            learning: None,
        }
    }

    #[test]
    fn butterworth_gain_is_one_at_dc_half_at_cutoff_and_falls_with_order() {
        for order in 1..=6 {
            let f = QFilter::new(order, 40.0, 1000.0, 3000);
            assert!((f.gain(0.0) - 1.0).abs() < 1e-12, "order {order}");
            // |H| = 1/√2 at the cutoff for a Butterworth: the zero-phase gain |H|² is 1/2.
            assert!(
                (f.gain(40.0) - 0.5).abs() < 1e-9,
                "order {order}: {}",
                f.gain(40.0)
            );
            assert!(f.gain(499.0) < 1e-3, "order {order}");
        }
        let (lo, hi) = (
            QFilter::new(1, 40.0, 1e3, 10),
            QFilter::new(4, 40.0, 1e3, 10),
        );
        assert!(hi.gain(100.0) < lo.gain(100.0) / 10.0);
    }

    #[test]
    fn filter_keeps_a_slow_signal_removes_nyquist_and_has_zero_phase() {
        let n = 3000;
        let mut f = QFilter::new(2, 40.0, 1000.0, n);
        let slow = |i: usize| (2.0 * std::f64::consts::PI * i as f64 / 1000.0).sin();
        let mut s: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let nyq = if i % 2 == 0 { 1.0 } else { -1.0 };
                [slow(i), slow(i) + nyq, 5.0]
            })
            .collect();
        f.apply(&mut s);
        // A 1 Hz sine passes with no delay (zero phase): error far below its
        // amplitude away from the ends (the mirror's kink costs a little there).
        let worst = (100..n - 100)
            .map(|i| (s[i][0] - slow(i)).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-3, "1 Hz sine changed by {worst}");
        let ends = (0..n)
            .map(|i| (s[i][0] - slow(i)).abs())
            .fold(0.0, f64::max);
        assert!(ends < 0.05, "1 Hz sine changed by {ends} near the ends");
        // The Nyquist component is gone everywhere, ends included.
        let nyq = (0..n)
            .map(|i| (s[i][1] - s[i][0]).abs())
            .fold(0.0, f64::max);
        assert!(nyq < 1e-6, "Nyquist left: {nyq}");
        // A constant passes unchanged, ends included.
        assert!(s.iter().all(|x| (x[2] - 5.0).abs() < 1e-12));
    }

    #[test]
    fn paper_mode_keeps_the_sum_bit_for_bit() {
        let cfg = Config::default();
        let mut p = LearningPolicy::for_config(&cfg);
        let start = vec![[1.0, 2.0, 3.0]; 3000];
        let learned = vec![[0.1, -0.2, 1e-300]; 3000];
        let mut next = vec![[9.0; 3]; 3000];
        for k in 1..5 {
            let v = p.end_trial(
                &metrics(k, 100.0 * k as f64),
                999,
                &start,
                &learned,
                &mut next,
            );
            assert_eq!(v, TrialVerdict::Learned);
            assert_eq!(next, learned);
        }
    }

    #[test]
    fn a_trial_with_too_many_misses_is_not_learned_from() {
        let cfg = robust(&["controller.learn-max-misses=5"]);
        let mut p = LearningPolicy::for_config(&cfg);
        let start = vec![[1.0, 2.0, 3.0]; 3000];
        let learned = vec![[7.0; 3]; 3000];
        let mut next = vec![[0.0; 3]; 3000];
        let v = p.end_trial(&metrics(1, 0.1), 6, &start, &learned, &mut next);
        assert_eq!(v, TrialVerdict::Discarded { misses: 6 });
        assert_eq!(next, start);
        // Not a candidate for the best trial either.
        assert_eq!(p.state().best, None);
        // At the limit it is learned (filtered: a constant stays constant).
        let v = p.end_trial(&metrics(2, 0.1), 5, &start, &learned, &mut next);
        assert_eq!(v, TrialVerdict::Learned);
        assert!(next.iter().flatten().all(|x| (x - 7.0).abs() < 1e-9));
    }

    #[test]
    fn supervisor_restores_the_best_memory_after_the_configured_worse_trials() {
        let cfg = robust(&[
            "controller.supervisor-factor=2.0",
            "controller.supervisor-trials=2",
            "controller.forgetting=0.5",
        ]);
        let mut p = LearningPolicy::for_config(&cfg);
        let mem = |v: f64| vec![[v; 3]; 3000];
        let mut next = mem(0.0);
        // Trial 1 is the best (score 1.0) and ran with memory 1.
        assert_eq!(
            p.end_trial(&metrics(1, 1.0), 0, &mem(1.0), &mem(2.0), &mut next),
            TrialVerdict::Learned
        );
        // Forgetting 0.5 of a constant 2: 1.
        assert!(next.iter().flatten().all(|x| (x - 1.0).abs() < 1e-9));
        // Worse, but within the factor: no count.
        p.end_trial(&metrics(2, 1.9), 0, &mem(2.0), &mem(3.0), &mut next);
        assert_eq!(p.state().worse_in_a_row, 0);
        // Past the factor once: counted, still learned.
        assert_eq!(
            p.end_trial(&metrics(3, 2.5), 0, &mem(3.0), &mem(4.0), &mut next),
            TrialVerdict::Learned
        );
        assert_eq!(p.state().worse_in_a_row, 1);
        // A discarded trial neither counts nor resets.
        p.end_trial(&metrics(4, 9.0), 100, &mem(4.0), &mem(5.0), &mut next);
        assert_eq!(p.state().worse_in_a_row, 1);
        // Second in a row: the best trial's memory comes back.
        let v = p.end_trial(&metrics(5, 3.0), 0, &mem(4.0), &mem(5.0), &mut next);
        assert_eq!(v, TrialVerdict::RestoredBest { best_trial: 1 });
        assert_eq!(next, mem(1.0));
        assert_eq!(p.state().worse_in_a_row, 0);
        // A new best replaces the old one, with its memory.
        p.end_trial(&metrics(6, 0.5), 0, &mem(6.0), &mem(7.0), &mut next);
        assert_eq!(p.state().best.unwrap().trial, 6);
        assert_eq!(p.best_memory(), &mem(6.0)[..]);
    }
}
