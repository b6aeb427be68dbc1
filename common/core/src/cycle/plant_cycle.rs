//! The plant's side of the cycle protocol (`loop_core::protocol`) as a pure
//! state machine: no clock, no IPC, no allocation after construction.
//!
//! The shell (`plant::process::run_loop`) drives one tick as
//!
//! 1. [`PlantCycle::begin_tick`]: which state to publish (hold, or which
//!    trial tick), and whether the plant must be reset to the start;
//! 2. [`PlantCycle::published`], then [`PlantCycle::on_reply`] for every
//!    answer that arrives while it waits, until [`PlantCycle::stop_waiting`]
//!    or the deadline;
//! 3. [`PlantCycle::torque`]: the torque to integrate (the answer, the miss
//!    fallback, or the brake of a hold), with the miss and its cause booked;
//! 4. [`PlantCycle::advance`]: go on, abandon the attempt, a trial is
//!    complete, or the run ends.
//!
//! Times are plain CLOCK_MONOTONIC nanoseconds handed in by the shell, so
//! every rule here is tested in microseconds without a process.

use crate::config::{Fallback, OnControllerLoss};
use crate::miss_fallback::{fallback_torque, FallbackRules, MissFallback, MAX_RECORDED_TICKS};
use crate::protocol::{Reject, RejectCounts, ReplyKind, RunShape, StateKind};
use crate::wire::TorqueCommand;
use crate::{Config, TickId};
use nalgebra::SVector;
use serde::{Deserialize, Serialize};

/// Deadline misses, by cause (docs/design.md, "The cycle").
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MissCauses {
    /// The plant itself woke so late that the deadline had passed.
    pub plant_woke_late: u64,
    /// The controller woke late (t_receive − t_publish was the largest share).
    pub controller_woke_late: u64,
    /// The controller computed late (t_send − t_receive was the largest share).
    pub controller_computed_late: u64,
    /// Delivery was late (arrival − t_send was the largest share).
    pub delivery_late: u64,
    /// No answer ever arrived for that tick (controller absent, hung or skipping).
    pub unanswered: u64,
    /// An answer arrived in time but was rejected (NaN, infinite or over the torque limit).
    pub rejected_torque: u64,
}

impl MissCauses {
    /// Sum over causes.
    pub fn total(&self) -> u64 {
        self.plant_woke_late
            + self.controller_woke_late
            + self.controller_computed_late
            + self.delivery_late
            + self.unanswered
            + self.rejected_torque
    }

    /// Misses the controller or the transport caused: every cause but the
    /// plant's own late wake (on a VM, a stall of the plant's vCPU).
    pub fn beyond_the_plant(&self) -> u64 {
        self.total() - self.plant_woke_late
    }

    /// Adds another ledger's counts to this one (several loops, one figure).
    pub fn add(&mut self, other: &MissCauses) {
        self.plant_woke_late += other.plant_woke_late;
        self.controller_woke_late += other.controller_woke_late;
        self.controller_computed_late += other.controller_computed_late;
        self.delivery_late += other.delivery_late;
        self.unanswered += other.unanswered;
        self.rejected_torque += other.rejected_torque;
    }
}

/// How the plant's run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantExit {
    /// Every trial ran.
    Completed,
    /// SIGINT/SIGTERM: finished the tick and stopped.
    StoppedBySignal,
    /// The controller was lost (too many consecutive misses) under the `stop` policy.
    ControllerLost,
    /// The controller announced its shutdown before the run was complete.
    ControllerLeft,
    /// The hardware behind the cycle failed (an error, a non-finite state,
    /// a call past its time limit): the run ended in the safe state.
    HardwareFailed,
}

/// True when the torque may be integrated: finite and within the limit.
#[inline]
pub fn torque_acceptable<const N: usize>(tau: &[f64; N], limit: &[f64; N]) -> bool {
    tau.iter()
        .zip(limit)
        .all(|(t, l)| t.is_finite() && t.abs() <= *l)
}

/// What the plant is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// Braking, waiting for a READY; `after` as in [`StateKind::Hold`].
    Hold { after: Option<u32> },
    /// Running a trial.
    Run { trial: u32, index: u32 },
}

/// A miss whose cause is known only if (and when) the late answer arrives.
#[derive(Debug, Clone, Copy)]
struct PendingMiss {
    seq: u64,
    t_publish: u64,
}

/// Every miss of the run: counts, causes and the list of missed ticks
/// (preallocated, [`MAX_RECORDED_TICKS`] entries, then counted as truncated).
#[derive(Debug, Clone)]
pub struct MissLedger {
    /// Trial ticks whose answer was accepted.
    pub answered: u64,
    /// Trial ticks integrated with the fallback.
    pub missed: u64,
    /// The misses by cause.
    pub causes: MissCauses,
    /// Answers that arrived after their tick's deadline.
    pub stale: u64,
    /// Answers that arrived in time but were not acceptable.
    pub rejected: u64,
    /// The first missed tick.
    pub first_miss: Option<TickId>,
    /// The missed ticks of completed (or current) attempts, in order.
    pub missed_ticks: Vec<TickId>,
    /// More misses than `missed_ticks` holds.
    pub truncated: bool,
    /// Misses dropped from `missed_ticks` with their abandoned attempts.
    pub missed_in_abandoned_attempts: u64,
    pending: Option<PendingMiss>,
    attempt_start_len: usize,
}

impl MissLedger {
    fn new() -> Self {
        MissLedger {
            answered: 0,
            missed: 0,
            causes: MissCauses::default(),
            stale: 0,
            rejected: 0,
            first_miss: None,
            missed_ticks: Vec::with_capacity(MAX_RECORDED_TICKS),
            truncated: false,
            missed_in_abandoned_attempts: 0,
            pending: None,
            attempt_start_len: 0,
        }
    }

    #[inline]
    fn miss(&mut self, tick: TickId) {
        self.missed += 1;
        self.first_miss.get_or_insert(tick);
        // Preallocated: push never reallocates below capacity.
        if self.missed_ticks.len() < self.missed_ticks.capacity() {
            self.missed_ticks.push(tick);
        } else {
            self.truncated = true;
        }
    }

    /// A late answer arrived: attribute the pending miss it belongs to, by
    /// the largest share of its round trip.
    #[inline]
    fn late_answer<const N: usize>(&mut self, cmd: &TorqueCommand<N>, arrival: u64) {
        self.stale += 1;
        let Some(p) = self.pending.filter(|p| p.seq == cmd.seq) else {
            return;
        };
        let ctrl_wake = cmd.t_receive_ns.saturating_sub(p.t_publish);
        let compute = cmd.t_send_ns.saturating_sub(cmd.t_receive_ns);
        let delivery = arrival.saturating_sub(cmd.t_send_ns);
        if ctrl_wake >= compute && ctrl_wake >= delivery {
            self.causes.controller_woke_late += 1;
        } else if compute >= delivery {
            self.causes.controller_computed_late += 1;
        } else {
            self.causes.delivery_late += 1;
        }
        self.pending = None;
    }

    /// A pending miss that will never be answered.
    #[inline]
    fn settle_pending(&mut self) {
        if self.pending.take().is_some() {
            self.causes.unanswered += 1;
        }
    }

    #[inline]
    fn pend(&mut self, seq: u64, t_publish: u64) {
        self.settle_pending();
        self.pending = Some(PendingMiss { seq, t_publish });
    }

    /// Drops the missed ticks of the attempt in progress (it will run again).
    fn abandon_attempt(&mut self) {
        let n = self.missed_ticks.len() - self.attempt_start_len;
        self.missed_in_abandoned_attempts += n as u64;
        self.missed_ticks.truncate(self.attempt_start_len);
    }
}

/// The rules of the cycle that come from the configuration, for an arm
/// of `N` joints.
#[derive(Debug, Clone)]
pub struct CycleRules<const N: usize = 3> {
    /// Ticks per trial.
    pub ticks_per_trial: u32,
    /// Trials in the run (0 = until stopped).
    pub trials: u32,
    /// Hold after each trial until the controller is READY
    /// ([`Config::holds_between_trials`]).
    pub hold_between_trials: bool,
    /// `plant.on-controller-loss = wait`: hold instead of ending the run.
    pub wait_on_loss: bool,
    /// Hold ticks in a row without a READY before the `stop` policy gives up.
    pub hold_limit_ticks: u64,
    /// Misses in a row after which the controller is lost (`plant.peer-lost-misses`).
    pub peer_lost_misses: u32,
    /// What a miss gets (`plant.fallback`, its count and the brake gains).
    pub fallback: FallbackRules<N>,
    /// The largest torque accepted per joint (`plant.torque-limit`, N m).
    pub torque_limit: [f64; N],
}

impl<const N: usize> CycleRules<N> {
    /// The run's shape: what a well-formed answer may name.
    #[inline]
    pub fn shape(&self) -> RunShape {
        RunShape {
            ticks_per_trial: self.ticks_per_trial,
            trials: self.trials,
        }
    }

    /// The rules of `cfg`, giving up a hold after `hold_limit_ticks`.
    pub fn of(cfg: &Config, hold_limit_ticks: u64) -> CycleRules<N> {
        CycleRules {
            ticks_per_trial: cfg.ticks_per_trial() as u32,
            trials: cfg.task.trials,
            hold_between_trials: cfg.holds_between_trials(),
            wait_on_loss: cfg.plant.on_controller_loss == OnControllerLoss::Wait,
            hold_limit_ticks,
            peer_lost_misses: cfg.plant.peer_lost_misses,
            fallback: FallbackRules::of(&cfg.plant),
            torque_limit: cfg.plant.torque_limit.array(),
        }
    }
}

/// When one tick's state went out, as the shell read the clock (CLOCK_MONOTONIC ns).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PublishTimes {
    /// Just before the state was published: the start of its round trip.
    pub publish_ns: u64,
    /// Just after the publish returned.
    pub sent_ns: u64,
    /// The tick's deadline: answers count until then.
    pub deadline_ns: u64,
}

/// One tick's facts the shell learned from the clock.
#[derive(Debug, Clone, Copy, Default)]
struct TickContext {
    seq: u64,
    /// The trial this tick runs (`None` in a hold).
    trial: Option<u32>,
    t_publish: u64,
    deadline: u64,
    /// The deadline had passed when the state went out: the plant's own miss.
    woke_late: bool,
    /// This tick's answer was taken.
    answered: bool,
    /// This tick's late answer arrived and booked the miss's cause.
    classified: bool,
    /// The controller said it is leaving.
    peer_left: bool,
}

/// The torque of one tick, and when its answer arrived if it was accepted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickTorque<const N: usize = 3> {
    /// The torque to integrate over the period.
    pub tau: SVector<f64, N>,
    /// The accepted answer's arrival (ns); `None` for a hold or a miss.
    pub answered_at: Option<u64>,
}

/// What follows a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Advance {
    /// Next tick, in the same trial, the next one or a hold.
    Next,
    /// The controller was lost; the attempt is abandoned and the plant holds
    /// until a READY (`wait` policy).
    Abandoned,
    /// Trial `trial` is complete; `last` when it was the run's last trial.
    TrialComplete {
        /// The trial just completed.
        trial: u32,
        /// It was the run's last trial: the run is complete.
        last: bool,
    },
    /// The run ends.
    Exit(PlantExit),
}

/// Counts the report carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleCounts {
    /// Ticks spent in trials.
    pub trial_ticks: u64,
    /// Ticks spent holding.
    pub hold_ticks: u64,
    /// Attempts started again from the start (abandoned ones).
    pub restarts: u32,
    /// Controllers lost mid-trial.
    pub controller_losses: u32,
}

/// The plant's cycle state machine (see the module documentation), for an
/// arm of `N` joints.
#[derive(Debug, Clone)]
pub struct PlantCycle<const N: usize = 3> {
    rules: CycleRules<N>,
    mode: Mode,
    start_next: Option<u32>,
    consecutive_misses: u32,
    held_in_a_row: u64,
    ran_before: bool,
    /// The seq of the first tick of the attempt in progress.
    attempt_start_seq: u64,
    last_tau: SVector<f64, N>,
    fallback: MissFallback,
    tick: TickContext,
    counts: CycleCounts,
    misses: MissLedger,
    rejects: RejectCounts,
}

impl<const N: usize> PlantCycle<N> {
    /// A plant that holds, waiting for its first READY.
    pub fn new(rules: CycleRules<N>) -> PlantCycle<N> {
        PlantCycle {
            rules,
            mode: Mode::Hold { after: None },
            start_next: None,
            consecutive_misses: 0,
            held_in_a_row: 0,
            ran_before: false,
            attempt_start_seq: 0,
            last_tau: SVector::zeros(),
            fallback: MissFallback::default(),
            tick: TickContext::default(),
            counts: CycleCounts::default(),
            misses: MissLedger::new(),
            rejects: RejectCounts::default(),
        }
    }

    /// The trial tick the next [`begin_tick`](Self::begin_tick) will run, if
    /// it is already decided (no READY pending); for faults aimed at a tick.
    #[inline]
    pub fn upcoming(&self) -> Option<TickId> {
        match (self.mode, self.start_next) {
            (Mode::Run { trial, index }, None) => Some(TickId { trial, index }),
            _ => None,
        }
    }

    /// Starts tick `seq`: takes a pending READY, and says what state to
    /// publish. A `Tick` with `start` means: reset the plant to the start.
    #[inline]
    pub fn begin_tick(&mut self, seq: u64) -> StateKind {
        self.tick = TickContext {
            seq,
            ..TickContext::default()
        };
        if let Some(k) = self.start_next.take() {
            if let Mode::Run { index, .. } = self.mode {
                if index > 0 {
                    // A replacement controller restarts the attempt in progress.
                    self.misses.abandon_attempt();
                }
            }
            let goes_on = self.mode == Mode::Hold { after: Some(k - 1) };
            if self.ran_before && !goes_on {
                self.counts.restarts += 1;
                // `hold-last` holds this attempt's last torque: the abandoned
                // attempt's must not carry over (as in a replay from a checkpoint).
                self.last_tau = SVector::zeros();
            }
            self.ran_before = true;
            self.mode = Mode::Run { trial: k, index: 0 };
            self.consecutive_misses = 0;
            self.held_in_a_row = 0;
        }
        match self.mode {
            Mode::Hold { after } => StateKind::Hold { after },
            Mode::Run { trial, index } => {
                self.tick.trial = Some(trial);
                if index == 0 {
                    self.attempt_start_seq = seq;
                    self.misses.attempt_start_len = self.misses.missed_ticks.len();
                    self.fallback.clear();
                }
                StateKind::Tick {
                    trial,
                    index,
                    start: index == 0,
                    end: index + 1 == self.rules.ticks_per_trial,
                }
            }
        }
    }

    /// The state went out at `times`. Returns whether to wait for its
    /// answer: not when the deadline had passed by the time the publish
    /// returned (the plant woke late; the tick is its own miss).
    #[inline]
    pub fn published(&mut self, times: PublishTimes) -> bool {
        self.tick.t_publish = times.publish_ns;
        self.tick.deadline = times.deadline_ns;
        self.tick.woke_late = times.sent_ns >= times.deadline_ns;
        !self.tick.woke_late
    }

    /// An answer arrived at `arrival`. Returns its torque when it is this
    /// tick's answer in time (the wait is over); books everything else.
    #[inline]
    pub fn on_reply(&mut self, cmd: &TorqueCommand<N>, arrival: u64) -> Option<[f64; N]> {
        let kind = match ReplyKind::admit(cmd, self.rules.shape()) {
            Ok(kind) => kind,
            Err(why) => {
                self.rejects.count(why);
                return None;
            }
        };
        let holding = matches!(self.mode, Mode::Hold { .. });
        match kind {
            ReplyKind::Shutdown => self.tick.peer_left = true,
            ReplyKind::Ready { trial } => {
                // Taken in a hold, or mid-trial when the current controller
                // is not answering (a replacement). A READY that answers a
                // state from before this attempt (a hold it has left) is stale.
                let replacement = cmd.seq >= self.attempt_start_seq
                    && (self.consecutive_misses > 0 || self.tick.peer_left);
                if holding || replacement {
                    self.start_next = Some(trial);
                }
            }
            ReplyKind::Torque { .. } if holding => {}
            ReplyKind::Torque { seq, trial } if seq == self.tick.seq => {
                return self.this_ticks_answer(cmd, trial, arrival)
            }
            ReplyKind::Torque { seq, .. } if seq < self.tick.seq => {
                self.misses.late_answer(cmd, arrival)
            }
            ReplyKind::Torque { .. } => self.rejects.count(Reject::FutureSeq),
        }
        None
    }

    /// An answer naming this tick's seq: taken when it is the first, names
    /// this trial and is in time; a late one books its miss's cause.
    #[inline]
    fn this_ticks_answer(
        &mut self,
        cmd: &TorqueCommand<N>,
        trial: u32,
        arrival: u64,
    ) -> Option<[f64; N]> {
        if self.tick.trial != Some(trial) {
            self.rejects.count(Reject::WrongTrial);
        } else if self.tick.answered || self.tick.classified {
            self.rejects.count(Reject::Duplicate);
        } else if self.tick.woke_late {
            // The plant's own miss; the answer only counts as stale.
            self.misses.stale += 1;
        } else if arrival <= self.tick.deadline {
            self.tick.answered = true;
            return Some(cmd.tau);
        } else {
            // This tick's answer, just too late: its cause is known now.
            self.misses.pend(self.tick.seq, self.tick.t_publish);
            self.misses.late_answer(cmd, arrival);
            self.tick.classified = true;
        }
        None
    }

    /// True when waiting longer is pointless: the controller left, or a
    /// hold got its READY.
    #[inline]
    pub fn stop_waiting(&self) -> bool {
        self.tick.peer_left || (matches!(self.mode, Mode::Hold { .. }) && self.start_next.is_some())
    }

    /// The torque of this tick, from the answer [`on_reply`](Self::on_reply)
    /// accepted (if any). `qd` is the measured velocity (brake).
    #[inline]
    pub fn torque(
        &mut self,
        answer: Option<([f64; N], u64)>,
        qd: &SVector<f64, N>,
    ) -> TickTorque<N> {
        let plant_woke_late = self.tick.woke_late;
        let (trial, index) = match self.mode {
            Mode::Hold { .. } => {
                self.counts.hold_ticks += 1;
                self.held_in_a_row += 1;
                let b = &self.rules.fallback.brake_gain;
                let tau = fallback_torque(Fallback::Brake, &self.last_tau, qd, b);
                return TickTorque {
                    tau,
                    answered_at: None,
                };
            }
            Mode::Run { trial, index } => (trial, index),
        };
        self.counts.trial_ticks += 1;
        let ledger = &mut self.misses;
        match answer {
            Some((tau, arrival)) if torque_acceptable(&tau, &self.rules.torque_limit) => {
                ledger.answered += 1;
                ledger.settle_pending();
                self.consecutive_misses = 0;
                self.last_tau = SVector::from(tau);
                self.fallback.clear();
                return TickTorque {
                    tau: self.last_tau,
                    answered_at: Some(arrival),
                };
            }
            Some(_) => {
                ledger.rejected += 1;
                ledger.causes.rejected_torque += 1;
            }
            None if plant_woke_late => ledger.causes.plant_woke_late += 1,
            // Cause decided later if the answer turns up; else unanswered.
            None if !self.tick.classified => ledger.pend(self.tick.seq, self.tick.t_publish),
            None => {}
        }
        ledger.miss(TickId { trial, index });
        // Only a tick the plant waited on without an answer counts against
        // the controller; the plant's own late wake-ups do not.
        if !plant_woke_late {
            self.consecutive_misses += 1;
        }
        let tau = self
            .fallback
            .torque(&self.rules.fallback, &self.last_tau, qd);
        TickTorque {
            tau,
            answered_at: None,
        }
    }

    /// Ends the tick: decides what the next one is.
    #[inline]
    pub fn advance(&mut self) -> Advance {
        let (trial, index) = match self.mode {
            Mode::Hold { .. } => {
                let give_up = self.start_next.is_none()
                    && !self.rules.wait_on_loss
                    && self.held_in_a_row >= self.rules.hold_limit_ticks;
                return if give_up {
                    Advance::Exit(PlantExit::ControllerLost)
                } else {
                    Advance::Next
                };
            }
            Mode::Run { trial, index } => (trial, index),
        };
        let lost = self.tick.peer_left || self.consecutive_misses >= self.rules.peer_lost_misses;
        if lost && self.start_next.is_none() {
            self.counts.controller_losses += 1;
            self.misses.settle_pending();
            if self.rules.wait_on_loss {
                // The attempt is abandoned; it will be run again from its start.
                self.misses.abandon_attempt();
                self.mode = Mode::Hold { after: None };
                self.held_in_a_row = 0;
                return Advance::Abandoned;
            }
            return Advance::Exit(if self.tick.peer_left {
                PlantExit::ControllerLeft
            } else {
                PlantExit::ControllerLost
            });
        }
        if self.start_next.is_some() {
            return Advance::Next; // restart at the next tick
        }
        if index + 1 < self.rules.ticks_per_trial {
            self.mode = Mode::Run {
                trial,
                index: index + 1,
            };
            return Advance::Next;
        }
        let last = self.rules.trials != 0 && trial >= self.rules.trials;
        if !last && self.rules.hold_between_trials {
            self.mode = Mode::Hold { after: Some(trial) };
            self.held_in_a_row = 0;
        } else if !last {
            self.mode = Mode::Run {
                trial: trial + 1,
                index: 0,
            };
        }
        Advance::TrialComplete { trial, last }
    }

    /// The counts so far.
    #[inline]
    pub fn counts(&self) -> CycleCounts {
        self.counts
    }

    /// True while a trial runs (not holding).
    #[inline]
    pub fn running(&self) -> bool {
        matches!(self.mode, Mode::Run { .. })
    }

    /// Every miss of the run so far.
    #[inline]
    pub fn misses(&self) -> &MissLedger {
        &self.misses
    }

    /// Answers refused before they reached the cycle, by cause.
    #[inline]
    pub fn rejects(&self) -> RejectCounts {
        self.rejects
    }

    /// Ends the run: a miss still waiting for its late answer never gets
    /// one (it is unanswered). Call once, after the last tick.
    #[inline]
    pub fn finish(&mut self) {
        self.misses.settle_pending();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{reply, ReplyKind as R, ReplyTimes};
    use nalgebra::Vector3;

    const TICKS: u32 = 3;
    const QD: [f64; 3] = [1.0, -2.0, 0.5];

    #[test]
    fn ledgers_add_cause_by_cause_and_set_the_plants_own_wakes_apart() {
        let one = MissCauses {
            plant_woke_late: 1,
            controller_woke_late: 2,
            controller_computed_late: 3,
            delivery_late: 4,
            unanswered: 5,
            rejected_torque: 6,
        };
        let mut sum = one;
        sum.add(&one);
        assert_eq!(sum.total(), 42);
        assert_eq!(sum.beyond_the_plant(), 40);
        assert_eq!((sum.plant_woke_late, sum.rejected_torque), (2, 12));
    }

    /// Trials of 3 ticks, 2 trials, lost after 2 misses, hold-last for one
    /// miss then the brake (gain 10), a hold given up after 4 ticks.
    fn rules(robust: bool, wait: bool) -> CycleRules {
        CycleRules {
            ticks_per_trial: TICKS,
            trials: 2,
            hold_between_trials: robust,
            wait_on_loss: wait,
            hold_limit_ticks: 4,
            peer_lost_misses: 2,
            fallback: FallbackRules {
                fallback: Fallback::HoldLast,
                max_misses: 1,
                brake_gain: [10.0; 3],
            },
            torque_limit: [100.0; 3],
        }
    }

    /// Times of tick `seq`: published at 1000·seq + 10, deadline + 500.
    fn publish(seq: u64) -> (u64, u64) {
        (seq * 1000 + 10, seq * 1000 + 500)
    }

    fn torque(seq: u64, trial: u32, tau: f64, receive: u64, send: u64) -> TorqueCommand {
        reply(
            R::Torque { seq, trial },
            seq,
            [tau; 3],
            ReplyTimes {
                receive_ns: receive,
                send_ns: send,
            },
        )
    }

    /// A READY answering state `seq` (the hold it saw).
    fn ready_to(trial: u32, seq: u64) -> TorqueCommand {
        reply(R::Ready { trial }, seq, [0.0; 3], ReplyTimes::all(0))
    }

    fn ready(trial: u32) -> TorqueCommand {
        ready_to(trial, 0)
    }

    /// One whole tick: the replies arrive at `arrival` (relative to the
    /// tick's publication), in order, while the plant waits.
    struct Tick {
        kind: StateKind,
        torque: TickTorque,
        advance: Advance,
    }

    /// Begins tick `seq` and publishes its state in time: its kind and
    /// its publication time.
    fn begin<const N: usize>(c: &mut PlantCycle<N>, seq: u64) -> (StateKind, u64) {
        let kind = c.begin_tick(seq);
        let (t_publish, deadline) = publish(seq);
        c.published(PublishTimes {
            publish_ns: t_publish,
            sent_ns: t_publish,
            deadline_ns: deadline,
        });
        (kind, t_publish)
    }

    fn tick(c: &mut PlantCycle, seq: u64, replies: &[TorqueCommand], arrival: u64) -> Tick {
        let (kind, t_publish) = begin(c, seq);
        let mut answer = None;
        for r in replies {
            if let Some(tau) = c.on_reply(r, t_publish + arrival) {
                answer = Some((tau, t_publish + arrival));
                break;
            }
            if c.stop_waiting() {
                break;
            }
        }
        let torque = c.torque(answer, &Vector3::from(QD));
        Tick {
            kind,
            torque,
            advance: c.advance(),
        }
    }

    /// Answers tick `seq` in time with torque `tau`.
    fn answered(c: &mut PlantCycle, seq: u64, trial: u32, tau: f64) -> Tick {
        tick(c, seq, &[torque(seq, trial, tau, 0, 0)], 100)
    }

    fn run_tick(trial: u32, index: u32) -> StateKind {
        StateKind::Tick {
            trial,
            index,
            start: index == 0,
            end: index + 1 == TICKS,
        }
    }

    fn brake() -> Vector3<f64> {
        Vector3::from(QD) * -10.0
    }

    #[test]
    fn holds_until_ready_then_runs_every_trial_straight_on() {
        let mut c = PlantCycle::new(rules(false, false));
        let t = tick(&mut c, 0, &[torque(0, 1, 5.0, 0, 0)], 100);
        assert_eq!(t.kind, StateKind::Hold { after: None });
        assert_eq!(t.torque.tau, brake(), "a hold brakes, whatever comes");
        assert_eq!((t.torque.answered_at, t.advance), (None, Advance::Next));
        assert!(!c.stop_waiting());
        let t = tick(&mut c, 1, &[ready(1)], 100);
        assert!(c.stop_waiting(), "a READY ends the hold's wait");
        assert_eq!(
            (t.kind, t.advance),
            (StateKind::Hold { after: None }, Advance::Next)
        );
        let mut seq = 2;
        for trial in 1..=2 {
            for index in 0..TICKS {
                let t = answered(&mut c, seq, trial, 1.5);
                assert_eq!(t.kind, run_tick(trial, index));
                assert_eq!(t.torque.tau, Vector3::repeat(1.5));
                assert_eq!(t.torque.answered_at, Some(publish(seq).0 + 100));
                let last = trial == 2;
                let want = match index + 1 == TICKS {
                    true => Advance::TrialComplete { trial, last },
                    false => Advance::Next,
                };
                assert_eq!(t.advance, want, "trial {trial} tick {index}");
                seq += 1;
            }
        }
        let counts = c.counts();
        assert_eq!(
            (counts.trial_ticks, counts.hold_ticks, counts.restarts),
            (6, 2, 0)
        );
        assert_eq!((c.misses().answered, c.misses().missed), (6, 0));
    }

    #[test]
    fn robust_learning_holds_between_trials_and_goes_straight_on_without_a_restart() {
        let mut c = PlantCycle::new(rules(true, false));
        tick(&mut c, 0, &[ready(1)], 100);
        for seq in 1..=3 {
            answered(&mut c, seq, 1, 1.0);
        }
        let t = tick(&mut c, 4, &[], 0);
        assert_eq!(t.kind, StateKind::Hold { after: Some(1) });
        let t = tick(&mut c, 5, &[ready(2)], 100);
        assert_eq!(t.kind, StateKind::Hold { after: Some(1) });
        assert_eq!(answered(&mut c, 6, 2, 1.0).kind, run_tick(2, 0));
        assert_eq!(c.counts().restarts, 0, "READY(k+1) after trial k goes on");
    }

    #[test]
    fn an_invalid_ready_is_refused() {
        let mut c = PlantCycle::new(rules(false, false));
        tick(&mut c, 0, &[ready(0), ready(3)], 100);
        assert_eq!(c.begin_tick(1), StateKind::Hold { after: None });
    }

    #[test]
    fn answers_to_other_ticks_are_not_taken() {
        let mut c = PlantCycle::new(rules(false, false));
        tick(&mut c, 0, &[ready(1)], 100);
        // A torque for a state not yet published, and one for the last tick.
        let t = tick(
            &mut c,
            1,
            &[torque(9, 1, 5.0, 0, 0), torque(0, 1, 5.0, 0, 0)],
            100,
        );
        assert_eq!(t.torque.answered_at, None);
        assert_eq!((c.misses().missed, c.misses().stale), (1, 1));
    }

    #[test]
    fn a_second_answer_read_after_the_deadline_is_a_duplicate() {
        // A loaded plant reads a burst of two answers to one tick after its
        // deadline: the first classifies the tick (its late answer), the
        // second names a tick already classified. Read in time, the first
        // would have ended the wait and the second would meet the next
        // tick as a late answer to an earlier one.
        let mut c = PlantCycle::new(rules(false, false));
        c.rules.peer_lost_misses = 10;
        tick(&mut c, 0, &[ready(1)], 100);
        let twice = [torque(1, 1, 2.0, 0, 0), torque(1, 1, 2.0, 0, 0)];
        let t = tick(&mut c, 1, &twice, 600);
        assert_eq!(t.torque.answered_at, None, "past the deadline");
        assert_eq!((c.misses().missed, c.rejects().duplicate), (1, 1));
        let t = tick(&mut c, 2, &twice[..1], 100);
        assert_eq!(
            t.torque.answered_at, None,
            "an answer to tick 1 is not tick 2's"
        );
        assert_eq!(c.rejects().duplicate, 1, "an old seq is a late answer");
    }

    #[test]
    fn the_fallback_holds_the_last_torque_then_brakes_until_an_answer() {
        let mut c = PlantCycle::new(rules(false, false));
        c.rules.peer_lost_misses = 10;
        tick(&mut c, 0, &[ready(1)], 100);
        answered(&mut c, 1, 1, 2.0);
        assert_eq!(
            tick(&mut c, 2, &[], 0).torque.tau,
            Vector3::repeat(2.0),
            "hold-last"
        );
        assert_eq!(
            tick(&mut c, 3, &[], 0).torque.tau,
            brake(),
            "then the brake"
        );
        // Trial 2 starts from reset: the count of misses in a row starts again.
        let t = tick(&mut c, 4, &[], 0);
        assert_eq!(
            (t.kind, t.torque.tau),
            (run_tick(2, 0), Vector3::repeat(2.0))
        );
        assert_eq!(tick(&mut c, 5, &[], 0).torque.tau, brake());
        // An accepted answer ends the fallback.
        assert_eq!(answered(&mut c, 6, 2, 3.0).torque.tau, Vector3::repeat(3.0));
        assert_eq!(c.misses().missed, 4);
    }

    #[test]
    fn a_lost_controller_ends_the_run_under_stop() {
        let mut c = PlantCycle::new(rules(false, false));
        tick(&mut c, 0, &[ready(1)], 100);
        answered(&mut c, 1, 1, 1.0);
        assert_eq!(tick(&mut c, 2, &[], 0).advance, Advance::Next);
        let t = tick(&mut c, 3, &[], 0);
        assert_eq!(t.advance, Advance::Exit(PlantExit::ControllerLost));
        assert_eq!(c.counts().controller_losses, 1);
        let m = &c.misses;
        assert_eq!(
            (m.missed, m.causes.unanswered, m.missed_ticks.len()),
            (2, 2, 2)
        );
        assert_eq!(m.first_miss, Some(TickId { trial: 1, index: 1 }));
    }

    #[test]
    fn a_leaving_controller_ends_the_run_at_once_under_stop() {
        let mut c = PlantCycle::new(rules(false, false));
        tick(&mut c, 0, &[ready(1)], 100);
        let bye = reply(R::Shutdown, 1, [0.0; 3], ReplyTimes::all(0));
        let t = tick(&mut c, 1, &[bye], 100);
        assert!(c.stop_waiting());
        assert_eq!(t.advance, Advance::Exit(PlantExit::ControllerLeft));
    }

    #[test]
    fn under_wait_a_lost_attempt_is_abandoned_and_restarted_from_its_start() {
        let mut c = PlantCycle::new(rules(false, true));
        tick(&mut c, 0, &[ready(1)], 100);
        answered(&mut c, 1, 1, 2.0);
        tick(&mut c, 2, &[], 0);
        assert_eq!(tick(&mut c, 3, &[], 0).advance, Advance::Abandoned);
        assert_eq!(
            c.misses().missed_ticks.len(),
            0,
            "the abandoned attempt's misses go"
        );
        assert_eq!(c.misses().missed_in_abandoned_attempts, 2);
        // It holds for as long as it takes under `wait`.
        for seq in 4..20 {
            let t = tick(&mut c, seq, &[], 0);
            assert_eq!(
                (t.kind, t.advance),
                (StateKind::Hold { after: None }, Advance::Next)
            );
        }
        tick(&mut c, 20, &[ready(1)], 100);
        let t = tick(&mut c, 21, &[], 0);
        assert_eq!(t.kind, run_tick(1, 0));
        assert_eq!(
            t.torque.tau,
            Vector3::zeros(),
            "hold-last of the old attempt is gone"
        );
        assert_eq!(c.counts().restarts, 1);
        assert_eq!(c.misses().missed_ticks, vec![TickId { trial: 1, index: 0 }]);
    }

    #[test]
    fn a_hold_without_ready_gives_up_only_under_stop() {
        let mut c = PlantCycle::new(rules(false, false));
        let advances: Vec<Advance> = (0..4).map(|s| tick(&mut c, s, &[], 0).advance).collect();
        assert_eq!(advances[..3], [Advance::Next; 3]);
        assert_eq!(advances[3], Advance::Exit(PlantExit::ControllerLost));
        let mut c = PlantCycle::new(rules(false, true));
        assert!((0..50).all(|s| tick(&mut c, s, &[], 0).advance == Advance::Next));
    }

    #[test]
    fn a_replacement_ready_restarts_mid_trial_only_while_answers_are_missing() {
        let mut c = PlantCycle::new(rules(false, false));
        c.rules.peer_lost_misses = 10;
        tick(&mut c, 0, &[ready(1)], 100);
        // Answering fine: a second controller's READY is not taken.
        let t = tick(&mut c, 1, &[ready(1), torque(1, 1, 1.0, 0, 0)], 100);
        assert_eq!(t.torque.answered_at, Some(publish(1).0 + 100));
        assert_eq!(c.upcoming(), Some(TickId { trial: 1, index: 1 }));
        tick(&mut c, 2, &[], 0);
        // Missing: a READY answering a state of this attempt restarts it
        // at the next tick.
        tick(&mut c, 3, &[ready_to(1, 2)], 100);
        assert_eq!(c.upcoming(), None, "a READY is pending");
        let t = answered(&mut c, 4, 1, 1.0);
        assert_eq!(t.kind, run_tick(1, 0));
        assert_eq!(c.counts().restarts, 1);
        assert_eq!(c.misses().missed_in_abandoned_attempts, 2);
        assert!(c.misses().missed_ticks.is_empty());
    }

    #[test]
    fn a_stale_ready_to_a_hold_already_left_does_not_restart_the_attempt() {
        // The controller answered holds 0 and 1; the second READY arrives
        // after the plant started trial 1, and then a tick goes unanswered.
        let mut c = PlantCycle::new(rules(false, false));
        c.rules.peer_lost_misses = 10;
        tick(&mut c, 0, &[], 0);
        tick(&mut c, 1, &[ready_to(1, 0)], 100);
        answered(&mut c, 2, 1, 1.0);
        tick(&mut c, 3, &[], 0);
        tick(&mut c, 4, &[ready_to(1, 1)], 100);
        // Trial 1 goes on to its end and trial 2 follows: no restart.
        assert_eq!(c.upcoming(), Some(TickId { trial: 2, index: 0 }));
        assert_eq!(c.counts().restarts, 0);
    }

    #[test]
    fn each_miss_gets_the_cause_of_its_largest_share() {
        let mut c = PlantCycle::new(rules(false, false));
        c.rules.peer_lost_misses = 100;
        c.rules.trials = 0;
        tick(&mut c, 0, &[ready(1)], 100);
        // This tick's answer after the deadline (arrival 600 > 490 after
        // publication): shares of ctrl wake, compute, delivery.
        let (p1, p2, p3) = (publish(1).0, publish(2).0, publish(3).0);
        tick(&mut c, 1, &[torque(1, 1, 1.0, p1 + 400, p1 + 450)], 600);
        tick(&mut c, 2, &[torque(2, 1, 1.0, p2 + 10, p2 + 550)], 600);
        tick(&mut c, 3, &[torque(3, 1, 1.0, p3 + 10, p3 + 20)], 600);
        // No answer in its tick; it turns up during the next one.
        tick(&mut c, 4, &[], 0);
        let p4 = publish(4).0;
        answered_after(&mut c, 5, &[torque(4, 2, 1.0, p4 + 900, p4 + 901)]);
        // An answer in time but not acceptable.
        tick(&mut c, 6, &[torque(6, 2, f64::NAN, 0, 0)], 100);
        // Nothing, ever.
        tick(&mut c, 7, &[], 0);
        tick(&mut c, 8, &[torque(8, 3, 1.0, 0, 0)], 100);
        // The plant itself woke past the deadline.
        c.begin_tick(9);
        let late = PublishTimes {
            publish_ns: publish(9).1,
            sent_ns: publish(9).1 + 5,
            deadline_ns: publish(9).1,
        };
        assert!(
            !c.published(late),
            "a plant that woke past its deadline does not wait"
        );
        c.torque(None, &Vector3::from(QD));
        let causes = c.misses().causes;
        assert_eq!(
            causes,
            MissCauses {
                plant_woke_late: 1,
                controller_woke_late: 2,
                controller_computed_late: 1,
                delivery_late: 1,
                unanswered: 1,
                rejected_torque: 1,
            }
        );
        assert_eq!(
            (c.misses().missed, c.misses().stale, c.misses().rejected),
            (7, 4, 1)
        );
        assert_eq!(
            c.consecutive_misses, 0,
            "a late wake does not count against the controller"
        );
    }

    /// Tick `seq`, answered in time, with `late` (older answers) arriving first.
    fn answered_after(c: &mut PlantCycle, seq: u64, late: &[TorqueCommand]) {
        let mut all = late.to_vec();
        // Trials of TICKS ticks from seq 1 on (the READY took seq 0).
        let trial = ((seq - 1) / u64::from(TICKS) + 1) as u32;
        all.push(torque(seq, trial, 1.0, 0, 0));
        tick(c, seq, &all, 100);
    }

    /// What one scripted run decided, whatever the joint count.
    type Decisions = (Vec<(StateKind, Advance, bool)>, CycleCounts, MissCauses);

    /// A run of `N` joints: a READY, then trial 1 answered in time except a
    /// silent tick and an answer over the limit on the last joint alone,
    /// then trial 2 answered in time. Checks each joint's torque.
    fn scripted<const N: usize>() -> Decisions {
        let mut c = PlantCycle::new(CycleRules::<N> {
            fallback: FallbackRules {
                fallback: Fallback::HoldLast,
                max_misses: 1,
                brake_gain: [10.0; N],
            },
            torque_limit: [100.0; N],
            ..rules_of_n(rules(false, false))
        });
        let qd = SVector::<f64, N>::from_fn(|i, _| i as f64 - 1.5);
        let answer = |seq: u64, trial: u32, over: bool| {
            let mut tau: [f64; N] = std::array::from_fn(|i| i as f64 + 0.25);
            if over {
                tau[N - 1] = 100.5;
            }
            let times = ReplyTimes::all(0);
            reply(R::Torque { seq, trial }, seq, tau, times)
        };
        let mut out = Vec::new();
        for seq in 0..(1 + 2 * u64::from(TICKS)) {
            let (kind, t_publish) = begin(&mut c, seq);
            let trial = kind.tick().map_or(0, |t| t.trial);
            let reply = match seq {
                0 => Some(reply(
                    R::Ready { trial: 1 },
                    0,
                    [0.0; N],
                    ReplyTimes::all(0),
                )),
                1 => None,
                2 => Some(answer(seq, trial, true)),
                _ => Some(answer(seq, trial, false)),
            };
            let got = reply.and_then(|r| c.on_reply(&r, t_publish + 100));
            let t = c.torque(got.map(|tau| (tau, t_publish + 100)), &qd);
            for i in 0..N {
                let want = match (seq, got) {
                    (0, _) | (2, _) => -10.0 * qd[i],
                    (1, _) => 0.0,
                    (_, Some(tau)) => tau[i],
                    (_, None) => unreachable!("every later tick is answered"),
                };
                assert_eq!(t.tau[i], want, "seq {seq}, joint {i} of {N}");
            }
            out.push((kind, c.advance(), got.is_some()));
        }
        (out, c.counts(), c.misses().causes)
    }

    /// The 3-joint rules' shape for `N` joints (the arrays set by the caller).
    fn rules_of_n<const N: usize>(r: CycleRules) -> CycleRules<N> {
        CycleRules {
            ticks_per_trial: r.ticks_per_trial,
            trials: r.trials,
            hold_between_trials: r.hold_between_trials,
            wait_on_loss: r.wait_on_loss,
            hold_limit_ticks: r.hold_limit_ticks,
            peer_lost_misses: r.peer_lost_misses,
            fallback: FallbackRules {
                fallback: r.fallback.fallback,
                max_misses: r.fallback.max_misses,
                brake_gain: [0.0; N],
            },
            torque_limit: [0.0; N],
        }
    }

    #[test]
    fn the_plant_decides_the_same_for_one_to_seven_joints_and_limits_each() {
        let three = scripted::<3>();
        assert_eq!(
            three.2.unanswered + three.2.rejected_torque,
            2,
            "{:?}",
            three.2
        );
        assert_eq!(three.1.trial_ticks, 2 * u64::from(TICKS));
        assert_eq!(scripted::<1>(), three);
        assert_eq!(scripted::<2>(), three);
        assert_eq!(scripted::<6>(), three);
        assert_eq!(scripted::<7>(), three);
    }
}
