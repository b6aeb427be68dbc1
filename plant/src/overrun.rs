//! `plant.overrun`: which late ticks the plant drops, and the count of
//! what it dropped and ran (docs/faults.md).

use loop_core::config::Overrun;

/// What `plant.overrun` does with late ticks, and what it did.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Overruns {
    /// The policy.
    pub(crate) policy: Overrun,
    /// How late a wake may be before its tick is dropped (ns): half a
    /// period past the tick's time, the injected `--fault-wake-late-us`
    /// being part of that time (it shifts the grid, it does not overrun it).
    limit_ns: u64,
    /// Ticks dropped.
    pub(crate) skipped: u64,
    /// Of those, the ticks of holds between trials: no miss is booked for
    /// them, as none is for any hold tick.
    pub(crate) skipped_in_holds: u64,
    /// Closest two ticks that ran (wake to wake, ns; None before two ran).
    pub(crate) min_gap_ns: Option<u64>,
    last_wake: Option<u64>,
}

impl Overruns {
    pub(crate) fn new(policy: Overrun, period_ns: u64, wake_late_ns: u64) -> Overruns {
        Overruns {
            policy,
            limit_ns: wake_late_ns + period_ns / 2,
            skipped: 0,
            skipped_in_holds: 0,
            min_gap_ns: None,
            last_wake: None,
        }
    }

    /// Whether the tick due at `t_sched`, woken at `t_wake`, is dropped
    /// (and counted): under `skip`, when it woke half a period or more late.
    #[inline]
    pub(crate) fn skips(&mut self, t_sched: u64, t_wake: u64) -> bool {
        let skip = self.policy == Overrun::Skip && t_wake >= t_sched + self.limit_ns;
        self.skipped += u64::from(skip);
        skip
    }

    /// A tick ran, woken at `t_wake`.
    #[inline]
    pub(crate) fn ran(&mut self, t_wake: u64) {
        if let Some(prev) = self.last_wake {
            let gap = t_wake.saturating_sub(prev);
            self.min_gap_ns = Some(self.min_gap_ns.map_or(gap, |g| g.min(gap)));
        }
        self.last_wake = Some(t_wake);
    }
}
