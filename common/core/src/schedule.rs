//! Where a tick falls: trial number and index within the trial.

/// A tick of a trial: (trial from 1, index from 0). Faults are recorded by
/// tick, so a run can be replayed whatever the hold periods in between.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
pub struct TickId {
    /// Trial number.
    pub trial: u32,
    /// Index within the trial.
    pub index: u32,
}

impl TickId {
    /// The tick after this one, in trials of `ticks_per_trial` ticks.
    pub fn next(self, ticks_per_trial: u32) -> TickId {
        if self.index + 1 < ticks_per_trial {
            TickId {
                trial: self.trial,
                index: self.index + 1,
            }
        } else {
            TickId {
                trial: self.trial + 1,
                index: 0,
            }
        }
    }
}

/// Maps the plant's tick counter to (trial, index) for a run of fixed-length trials.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrialSchedule {
    /// Ticks per trial.
    pub ticks_per_trial: u64,
    /// Number of trials in the run (0 = unbounded).
    pub trials: u32,
}

/// One tick's place in the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickPlace {
    /// Trial number k, from 1.
    pub trial: u32,
    /// Tick within the trial, from 0.
    pub index: u32,
    /// First tick of its trial.
    pub trial_start: bool,
    /// Last tick of its trial.
    pub trial_end: bool,
}

impl TrialSchedule {
    /// A schedule from the configuration.
    pub fn new(cfg: &crate::Config) -> Self {
        TrialSchedule {
            ticks_per_trial: cfg.ticks_per_trial() as u64,
            trials: cfg.task.trials,
        }
    }

    /// Total ticks of the run (`u64::MAX` when unbounded).
    pub fn total_ticks(&self) -> u64 {
        if self.trials == 0 {
            u64::MAX
        } else {
            self.ticks_per_trial * self.trials as u64
        }
    }

    /// The place of tick `seq` (counted from 0 at the first tick of trial `first_trial`).
    #[inline]
    pub fn place(&self, seq: u64, first_trial: u32) -> TickPlace {
        let index = seq % self.ticks_per_trial;
        TickPlace {
            trial: first_trial + (seq / self.ticks_per_trial) as u32,
            index: index as u32,
            trial_start: index == 0,
            trial_end: index + 1 == self.ticks_per_trial,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn places() {
        let s = TrialSchedule {
            ticks_per_trial: 3,
            trials: 2,
        };
        assert_eq!(s.total_ticks(), 6);
        let p = s.place(4, 1);
        assert_eq!(
            (p.trial, p.index, p.trial_start, p.trial_end),
            (2, 1, false, false)
        );
        assert!(s.place(3, 1).trial_start && s.place(5, 1).trial_end);
        assert_eq!(s.place(0, 7).trial, 7);
        assert_eq!(
            TickId { trial: 2, index: 1 }.next(3),
            TickId { trial: 2, index: 2 }
        );
        assert_eq!(
            TickId { trial: 2, index: 2 }.next(3),
            TickId { trial: 3, index: 0 }
        );
    }
}
