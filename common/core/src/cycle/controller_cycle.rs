//! The controller's side of the cycle protocol (`loop_core::protocol`) as a
//! pure state machine: no clock, no IPC, no allocation after construction.
//!
//! The shell (`controller::process::run_loop`) hands every state it receives to
//! [`ControllerCycle::trial_over`] (a trial to close: tell the reporter),
//! then to [`ControllerCycle::step`], and does what the [`Step`] says: exit,
//! wait for the next memory, answer READY, abandon the trial, or compute
//! and send the torque, after which it calls [`ControllerCycle::answered`].
//! The rules:
//!
//! - a controller joins a trial at its start; one that has been running
//!   trials may also go straight on into its next trial when it missed that
//!   trial's first states (they count as skipped);
//! - to a hold, or to a trial it may not join, it answers READY(k), k the
//!   trial it will run next;
//! - when the plant gives up on the trial it was running (a hold, or
//!   another trial, arrives), the trial is abandoned: its learning is
//!   forgotten and it will run again from its start;
//! - a trial whose end went by unseen is closed as its last tick would
//!   have closed it (paper learning); robust learning closes every trial
//!   when the plant's hold after it says how many misses it had.

use crate::miss_fallback::MAX_RECORDED_TICKS;
use crate::protocol::{RejectCounts, RunShape, StateKind};
use crate::wire::JointState;
use crate::TickId;
use serde::{Deserialize, Serialize};

/// How the controller's run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerExit {
    /// The plant announced the end of the run.
    RunComplete,
    /// The plant announced its shutdown.
    PlantStopped,
    /// SIGINT/SIGTERM.
    StoppedBySignal,
    /// No state within the watchdog period.
    PlantLost,
}

/// Trial states the controller skipped (preallocated record): older states
/// it found queued behind a newer one, and states that never reached it
/// (overwritten while it was descheduled), seen as gaps in seq.
#[derive(Debug, Clone)]
pub struct SkipLedger {
    /// States skipped.
    pub count: u64,
    /// The skipped trial ticks (up to [`MAX_RECORDED_TICKS`]).
    pub ticks: Vec<TickId>,
    /// More skips than `ticks` holds.
    pub truncated: bool,
    next_seq: u64,
    /// The trial tick expected with `next_seq`, when inside a trial.
    next_tick: Option<TickId>,
    ticks_per_trial: u32,
}

impl SkipLedger {
    fn new(ticks_per_trial: u32) -> SkipLedger {
        SkipLedger {
            count: 0,
            ticks: Vec::with_capacity(MAX_RECORDED_TICKS),
            truncated: false,
            next_seq: 0,
            next_tick: None,
            ticks_per_trial,
        }
    }

    #[inline]
    fn note(&mut self, t: TickId) {
        self.count += 1;
        if self.ticks.len() < self.ticks.capacity() {
            self.ticks.push(t);
        } else {
            self.truncated = true;
        }
    }

    /// Forgets the skips noted since the list had `len` entries (states of a
    /// trial attempt this controller did not run, or abandoned).
    fn forget_since(&mut self, len: usize) {
        if len < self.ticks.len() {
            self.count -= (self.ticks.len() - len) as u64;
            self.ticks.truncate(len);
        }
    }

    /// One admitted state received in a batch, whose newest so far is
    /// `latest`: a duplicate (or a state of an earlier plant instance) is
    /// dropped; a newer state replaces `latest`, which is skipped if it was
    /// a trial tick.
    #[inline]
    fn offer<const N: usize>(&mut self, latest: &mut Option<JointState<N>>, s: JointState<N>) {
        if s.seq < self.next_seq {
            return;
        }
        if let Some(t) = latest.as_ref().and_then(|old| StateKind::of(old).tick()) {
            self.note(t);
        }
        self.saw(&s);
        *latest = Some(s);
    }

    /// Accounts for a received state: notes the trial ticks between the
    /// expected one and it (lost states), then expects its successor.
    /// After a hold the expected tick is unknown; a trial tick then says
    /// that its attempt's earlier ticks, up to the gap in seq, were lost.
    #[inline]
    fn saw<const N: usize>(&mut self, s: &JointState<N>) {
        let here = StateKind::of(s).tick();
        let gap = s.seq.saturating_sub(self.next_seq);
        match (self.next_tick, here) {
            (Some(t), _) => {
                let n = gap.min(self.ticks_between(t, here));
                self.note_run(t, n);
            }
            (None, Some(h)) => {
                let n = gap.min(u64::from(h.index));
                let index = h.index - n as u32;
                self.note_run(TickId { index, ..h }, n);
            }
            (None, None) => {}
        }
        self.next_seq = s.seq.saturating_add(1);
        self.next_tick = here.map(|h| h.next(self.ticks_per_trial));
    }

    /// Trial ticks from `from` up to `to` (exclusive); with no `to` (a
    /// hold), up to the end of `from`'s trial, none if `from` starts one.
    #[inline]
    fn ticks_between(&self, from: TickId, to: Option<TickId>) -> u64 {
        let n = u64::from(self.ticks_per_trial);
        let at = |t: TickId| u64::from(t.trial) * n + u64::from(t.index);
        match to {
            Some(h) => at(h).saturating_sub(at(from)),
            None if from.index == 0 => 0,
            None => n - u64::from(from.index),
        }
    }

    /// Notes `n` skipped ticks from `from` on: all are counted, at most the
    /// list's free room is listed, so a wild seq jump costs no more time
    /// than [`MAX_RECORDED_TICKS`] notes over the whole run.
    #[inline]
    fn note_run(&mut self, from: TickId, n: u64) {
        let room = (self.ticks.capacity() - self.ticks.len()) as u64;
        let mut t = from;
        for _ in 0..n.min(room) {
            self.ticks.push(t);
            t = t.next(self.ticks_per_trial);
        }
        self.count += n;
        self.truncated |= n > room;
    }
}

/// A trial the reporter must close now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Close {
    /// The trial.
    pub trial: u32,
    /// Its misses as the plant counted them (robust learning; 0 otherwise).
    pub misses: u32,
    /// The next trial waits for the reporter's filtered memory.
    pub awaits_memory: bool,
}

/// What the shell does with one state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// The run is over.
    Exit(ControllerExit),
    /// The next memory has not arrived: send nothing (the plant holds).
    AwaitMemory,
    /// Answer READY(trial).
    SendReady {
        /// The trial the controller will run next.
        trial: u32,
    },
    /// The plant gave up on `trial`: tell the reporter (it sends the trial's
    /// starting memory back, which the next READY waits for). Send nothing.
    Abandon {
        /// The abandoned trial.
        trial: u32,
    },
    /// Compute the torque of tick `index` of the state's trial and send it.
    Compute {
        /// Tick within the trial.
        index: u32,
        /// The trial's last tick.
        end: bool,
        /// The first tick this controller computes in the attempt (tick 0,
        /// or the first it received): the law starts its per-attempt state
        /// here (`ilc::laws::Law::reset`).
        first: bool,
    },
    /// Nothing to do (a tick beyond the memory; cannot happen with a
    /// matching configuration).
    Ignore,
}

/// Counts the report carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleCounts {
    /// Torques sent.
    pub answered: u64,
    /// READY answers sent.
    pub ready_answers: u64,
    /// Trials abandoned.
    pub abandoned: u32,
}

/// The controller's cycle state machine (see the module documentation).
#[derive(Debug, Clone)]
pub struct ControllerCycle {
    shape: RunShape,
    ticks_per_trial: u32,
    robust: bool,
    next_trial: u32,
    joined: Option<u32>,
    /// Robust: the trial whose last tick was answered, until the plant says
    /// how many misses it had (its first hold after it, or the run's end).
    pending_close: Option<u32>,
    /// The plant's miss counter when the trial in progress started.
    misses_base: u32,
    /// Length of the skipped list at the end of the last trial this
    /// controller completed: later skips count only once it runs a trial.
    committed_skips: usize,
    has_run: bool,
    /// The last tick computed in the attempt it joined.
    last_computed: Option<TickId>,
    /// The seq of the state its last READY answered.
    ready_seq: Option<u64>,
    counts: CycleCounts,
    skips: SkipLedger,
    rejects: RejectCounts,
}

impl ControllerCycle {
    /// A controller that will run `first_trial` next (1, or a checkpoint's
    /// next trial), in a run of `shape`; `hold` when the plant holds after
    /// each trial ([`crate::Config::holds_between_trials`]).
    pub fn new(shape: RunShape, hold: bool, first_trial: u32) -> ControllerCycle {
        let ticks_per_trial = shape.ticks_per_trial;
        ControllerCycle {
            shape,
            ticks_per_trial,
            robust: hold,
            next_trial: first_trial,
            joined: None,
            pending_close: None,
            misses_base: 0,
            committed_skips: 0,
            has_run: false,
            last_computed: None,
            ready_seq: None,
            counts: CycleCounts::default(),
            skips: SkipLedger::new(ticks_per_trial),
            rejects: RejectCounts::default(),
        }
    }

    /// One state received in a batch, whose newest admitted one so far is
    /// `latest`. A state the run's shape forbids is counted by cause and
    /// dropped: it never reaches the law, the memory or the skip ledger.
    #[inline]
    pub fn offer<const N: usize>(&mut self, latest: &mut Option<JointState<N>>, s: JointState<N>) {
        match StateKind::admit(&s, self.shape) {
            Ok(_) => self.skips.offer(latest, s),
            Err(why) => self.rejects.count(why),
        }
    }

    /// The skipped states so far.
    #[inline]
    pub fn skips(&self) -> &SkipLedger {
        &self.skips
    }

    /// States refused so far, by cause.
    #[inline]
    pub fn rejects(&self) -> RejectCounts {
        self.rejects
    }

    /// Takes the skip ledger out at the run's end (for the report).
    pub fn into_skips(self) -> SkipLedger {
        self.skips
    }

    /// First half of a state: the trial it shows to be over, which the
    /// reporter must close before anything else happens.
    #[inline]
    pub fn trial_over<const N: usize>(&mut self, state: &JointState<N>) -> Option<Close> {
        self.close_if_over(state, StateKind::of(state))
    }

    /// Second half: what to do with `state`. `memory_ready` is asked only
    /// for a state that is not the run's last; it says whether the memory
    /// awaited from the reporter (if any) has arrived.
    #[inline]
    pub fn step<const N: usize>(
        &mut self,
        state: &JointState<N>,
        memory_ready: impl FnOnce() -> bool,
    ) -> Step {
        match StateKind::of(state) {
            StateKind::RunComplete => Step::Exit(ControllerExit::RunComplete),
            StateKind::Shutdown => Step::Exit(ControllerExit::PlantStopped),
            _ if !memory_ready() => Step::AwaitMemory,
            StateKind::Hold { .. } => self.not_ours(state),
            StateKind::Tick { trial, index, .. } => self.tick(state, trial, index),
        }
    }

    /// The torque of a [`Step::Compute`] went out.
    #[inline]
    pub fn answered<const N: usize>(&mut self, state: &JointState<N>) {
        self.counts.answered += 1;
        let last = |index: u32| index + 1 == self.ticks_per_trial;
        if let StateKind::Tick { trial, index, .. } = StateKind::of(state) {
            self.last_computed = Some(TickId { trial, index });
            if !last(index) {
                return;
            }
            // Paper learning goes on in the same memory; robust learning
            // waits for the plant's word on the trial's misses.
            self.joined = None;
            if self.robust {
                self.pending_close = Some(trial);
            } else {
                self.next_trial = trial.saturating_add(1);
                self.committed_skips = self.skips.ticks.len();
            }
        }
    }

    /// The counts so far.
    pub fn counts(&self) -> CycleCounts {
        self.counts
    }

    /// Closes the trial this state shows to be over, if any.
    #[inline]
    fn close_if_over<const N: usize>(
        &mut self,
        state: &JointState<N>,
        kind: StateKind,
    ) -> Option<Close> {
        let complete = kind == StateKind::RunComplete;
        let shutdown = kind == StateKind::Shutdown;
        if self.robust {
            let over = |k: u32| match kind {
                StateKind::Hold { after } => after == Some(k),
                StateKind::RunComplete => true,
                StateKind::Shutdown => self.pending_close == Some(k),
                StateKind::Tick { .. } => false,
            };
            let k = self.pending_close.or(self.joined).filter(|&k| over(k))?;
            // Trial k is over (its end seen or not): the reporter closes it
            // with its misses and prepares the next trial's memory.
            let misses = state.misses.saturating_sub(self.misses_base);
            (self.next_trial, self.joined, self.pending_close) = (k.saturating_add(1), None, None);
            self.committed_skips = self.skips.ticks.len();
            let awaits_memory = !(complete || shutdown);
            return Some(Close {
                trial: k,
                misses,
                awaits_memory,
            });
        }
        let k = self.joined?;
        let later = matches!(kind, StateKind::Tick { trial, .. } if trial > k);
        if !(later || complete) {
            return None;
        }
        // The end of trial k went by unseen (its last states were skipped):
        // close it as its last tick would have, then go on.
        (self.next_trial, self.joined) = (k.saturating_add(1), None);
        self.committed_skips = self.skips.ticks.len();
        Some(Close {
            trial: k,
            misses: 0,
            awaits_memory: false,
        })
    }

    /// A trial tick: join it, go straight on into it, or refuse it.
    #[inline]
    fn tick<const N: usize>(&mut self, state: &JointState<N>, trial: u32, index: u32) -> Step {
        let starts_ours = index == 0 && trial == self.next_trial;
        // A controller that asked for this attempt (its READY came before
        // the attempt's first tick) may go straight on into it as well.
        let attempt_start = state.seq.saturating_sub(u64::from(index));
        let asked = self.ready_seq.is_some_and(|r| attempt_start > r);
        let continues =
            (self.has_run || asked) && self.joined.is_none() && trial == self.next_trial;
        if self.joined != Some(trial) && !starts_ours && !continues {
            return self.not_ours(state);
        }
        // A newer state at or before the last tick computed: the plant
        // started the attempt again, and what this one learned is void.
        let restarted = self
            .last_computed
            .is_some_and(|t| t.trial == trial && index <= t.index);
        if self.joined == Some(trial) && restarted {
            return self.not_ours(state);
        }
        let first = self.joined != Some(trial);
        if first {
            self.joined = Some(trial);
            self.last_computed = None;
            if index == 0 {
                self.misses_base = state.misses;
            }
            if !self.has_run {
                // What it saw before its first trial were another run's
                // states; the first states of this attempt it never saw are
                // skips of this run.
                self.skips.forget_since(self.committed_skips);
                for i in 0..index.min(self.ticks_per_trial) {
                    self.skips.note(TickId { trial, index: i });
                }
            }
            self.has_run = true;
        }
        if index >= self.ticks_per_trial {
            return Step::Ignore; // never index out of the memory
        }
        // The index, not the flag, says which tick ends the trial.
        let end = index + 1 == self.ticks_per_trial;
        Step::Compute { index, end, first }
    }

    /// A hold, or a trial this controller may not join: abandon the trial
    /// it was running, or ask for its next trial.
    #[inline]
    fn not_ours<const N: usize>(&mut self, state: &JointState<N>) -> Step {
        if let Some(k) = self.joined.take().or(self.pending_close.take()) {
            // The plant gave up on the trial we were running: forget what
            // this trial taught; it will run again from its start.
            self.skips.forget_since(self.committed_skips);
            self.counts.abandoned += 1;
            return Step::Abandon { trial: k };
        }
        self.misses_base = state.misses;
        self.ready_seq = Some(state.seq);
        self.counts.ready_answers += 1;
        Step::SendReady {
            trial: self.next_trial,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{state as wire_state, StateTimes};

    const TICKS: u32 = 4;
    const SHAPE: RunShape = RunShape {
        ticks_per_trial: TICKS,
        trials: 0,
    };

    fn hold(seq: u64, after: Option<u32>, misses: u32) -> JointState {
        wire_state(
            StateKind::Hold { after },
            seq,
            StateTimes::all(0),
            [0.0; 3],
            [0.0; 3],
            misses,
        )
    }

    fn tick(seq: u64, trial: u32, index: u32) -> JointState {
        let kind = StateKind::Tick {
            trial,
            index,
            start: index == 0,
            end: index + 1 == TICKS,
        };
        wire_state(kind, seq, StateTimes::all(0), [0.0; 3], [0.0; 3], 0)
    }

    fn last(kind: StateKind, seq: u64) -> JointState {
        wire_state(kind, seq, StateTimes::all(0), [0.0; 3], [0.0; 3], 0)
    }

    /// Receives `s` alone, closes what it closes, decides (memory ready),
    /// and answers a Compute.
    fn feed(c: &mut ControllerCycle, s: JointState) -> (Option<Close>, Step) {
        let mut latest = None;
        c.offer(&mut latest, s);
        let close = c.trial_over(&s);
        let step = c.step(&s, || true);
        if let Step::Compute { .. } = step {
            c.answered(&s);
        }
        (close, step)
    }

    /// Tick `index` computed; at index 0 the first of its attempt.
    fn compute(index: u32) -> Step {
        Step::Compute {
            index,
            end: index + 1 == TICKS,
            first: index == 0,
        }
    }

    /// Tick `index` computed as the first of the attempt (a join mid-trial).
    fn joins(index: u32) -> Step {
        Step::Compute {
            index,
            end: index + 1 == TICKS,
            first: true,
        }
    }

    /// Runs trial `trial` from tick `from`, seqs from `seq`; returns the next seq.
    fn run_trial(c: &mut ControllerCycle, seq: u64, trial: u32, from: u32) -> u64 {
        for (i, index) in (from..TICKS).enumerate() {
            assert_eq!(
                feed(c, tick(seq + i as u64, trial, index)),
                (None, compute(index))
            );
        }
        seq + u64::from(TICKS - from)
    }

    /// `s` as a state of a 7-joint arm: the same header, other joints.
    fn seven_joints(s: JointState) -> JointState<7> {
        JointState::<7> {
            seq: s.seq,
            trial: s.trial,
            index: s.index,
            flags: s.flags,
            misses: s.misses,
            q: [0.5; 7],
            ..Default::default()
        }
    }

    /// `feed` for any joint count, as the shell does it: only a state the
    /// cycle kept reaches its decisions.
    fn feed_any<const N: usize>(
        c: &mut ControllerCycle,
        s: JointState<N>,
    ) -> Option<(Option<Close>, Step)> {
        let mut latest = None;
        c.offer(&mut latest, s);
        let s = latest?;
        let close = c.trial_over(&s);
        let step = c.step(&s, || true);
        if let Step::Compute { .. } = step {
            c.answered(&s);
        }
        Some((close, step))
    }

    #[test]
    fn the_cycle_decides_the_same_whatever_the_joint_count() {
        // A hold, a trial with a lost state, a late duplicate, the next
        // trial, the run's end: every decision reads the header alone.
        let mut states = vec![hold(0, None, 0), hold(1, None, 0)];
        states.extend([tick(2, 1, 0), tick(3, 1, 1), tick(5, 1, 3), tick(4, 1, 2)]);
        states.extend((0..TICKS).map(|i| tick(6 + u64::from(i), 2, i)));
        states.push(last(StateKind::RunComplete, 10));
        let mut three = ControllerCycle::new(SHAPE, false, 1);
        let mut seven = ControllerCycle::new(SHAPE, false, 1);
        for s in states {
            assert_eq!(
                feed_any(&mut three, s),
                feed_any(&mut seven, seven_joints(s)),
                "{s:?}"
            );
        }
        assert_eq!(three.counts(), seven.counts());
        assert_eq!(three.skips().ticks, seven.skips().ticks);
        assert_eq!(three.skips().ticks, [TickId { trial: 1, index: 2 }]);
        assert_eq!(three.rejects(), seven.rejects());
    }

    #[test]
    fn answers_a_hold_with_ready_then_joins_at_the_start_and_goes_straight_on() {
        let mut c = ControllerCycle::new(SHAPE, false, 1);
        assert_eq!(
            feed(&mut c, hold(0, None, 0)),
            (None, Step::SendReady { trial: 1 })
        );
        assert_eq!(
            feed(&mut c, hold(1, None, 0)),
            (None, Step::SendReady { trial: 1 })
        );
        let seq = run_trial(&mut c, 2, 1, 0);
        let seq = run_trial(&mut c, seq, 2, 0);
        assert_eq!(
            feed(&mut c, last(StateKind::RunComplete, seq)).1,
            Step::Exit(ControllerExit::RunComplete)
        );
        let n = c.counts();
        assert_eq!(
            (n.answered, n.ready_answers, n.abandoned, c.skips().count),
            (8, 2, 0, 0)
        );
    }

    #[test]
    fn a_controller_new_to_the_run_never_joins_mid_trial() {
        let mut c = ControllerCycle::new(SHAPE, false, 1);
        assert_eq!(
            feed(&mut c, tick(10, 1, 2)),
            (None, Step::SendReady { trial: 1 })
        );
        assert_eq!(
            feed(&mut c, tick(11, 1, 3)),
            (None, Step::SendReady { trial: 1 })
        );
        // A checkpoint's next trial: trial 1 is not ours even at its start.
        let mut c = ControllerCycle::new(SHAPE, false, 5);
        assert_eq!(feed(&mut c, tick(0, 1, 0)).1, Step::SendReady { trial: 5 });
        run_trial(&mut c, 1, 5, 0);
        assert_eq!(
            c.skips().count,
            0,
            "states before its first trial are another run's"
        );
    }

    #[test]
    fn a_controller_that_asked_for_the_trial_goes_straight_on_when_it_missed_its_start() {
        // Starved after its READY, it first sees the trial's third tick.
        let mut c = ControllerCycle::new(SHAPE, false, 1);
        assert_eq!(
            feed(&mut c, hold(4, None, 0)).1,
            Step::SendReady { trial: 1 }
        );
        assert_eq!(feed(&mut c, tick(7, 1, 2)), (None, joins(2)));
        let lost = [0, 1].map(|index| TickId { trial: 1, index });
        assert_eq!(
            c.skips().ticks,
            lost,
            "the attempt's first two ticks are skips"
        );
        // An attempt that began before its READY is not the one it asked for.
        let mut c = ControllerCycle::new(SHAPE, false, 1);
        feed(&mut c, hold(4, None, 0));
        assert_eq!(feed(&mut c, tick(6, 1, 2)).1, Step::SendReady { trial: 1 });
    }

    #[test]
    fn a_trial_end_gone_unseen_is_closed_and_the_next_trial_goes_straight_on() {
        let mut c = ControllerCycle::new(SHAPE, false, 1);
        feed(&mut c, hold(0, None, 0));
        assert_eq!(feed(&mut c, tick(1, 1, 0)).1, compute(0));
        assert_eq!(feed(&mut c, tick(2, 1, 1)).1, compute(1));
        // Ticks 2 and 3 of trial 1 and tick 0 of trial 2 never arrived.
        let (close, step) = feed(&mut c, tick(6, 2, 1));
        let want = Close {
            trial: 1,
            misses: 0,
            awaits_memory: false,
        };
        assert_eq!((close, step), (Some(want), joins(1)));
        assert_eq!(c.skips().count, 3);
        let lost = [(1, 2), (1, 3), (2, 0)].map(|(trial, index)| TickId { trial, index });
        assert_eq!(c.skips().ticks, lost);
    }

    #[test]
    fn a_trial_the_plant_gave_up_is_abandoned_then_asked_for_again() {
        let mut c = ControllerCycle::new(SHAPE, false, 1);
        feed(&mut c, hold(0, None, 0));
        feed(&mut c, tick(1, 1, 0));
        feed(&mut c, tick(3, 1, 2)); // tick 1 lost: skipped
        assert_eq!(c.skips().count, 1);
        assert_eq!(
            feed(&mut c, hold(4, None, 0)),
            (None, Step::Abandon { trial: 1 })
        );
        assert_eq!(
            c.skips().count,
            0,
            "the abandoned attempt's skips go with it"
        );
        assert_eq!(
            feed(&mut c, hold(5, None, 0)).1,
            Step::SendReady { trial: 1 }
        );
        run_trial(&mut c, 6, 1, 0);
        assert_eq!((c.counts().abandoned, c.counts().answered), (1, 6));
    }

    #[test]
    fn a_restart_of_the_running_trial_abandons_what_it_learned() {
        // Mid-trial, the plant starts trial 1 again from its start.
        let mut c = ControllerCycle::new(SHAPE, false, 1);
        feed(&mut c, hold(0, None, 0));
        feed(&mut c, tick(1, 1, 0));
        feed(&mut c, tick(2, 1, 1));
        // What ticks 0 and 1 taught is void: the attempt is abandoned ...
        assert_eq!(feed(&mut c, tick(3, 1, 0)).1, Step::Abandon { trial: 1 });
        // ... and, its starting memory back, it goes straight on in the new one.
        assert_eq!(feed(&mut c, tick(4, 1, 1)).1, joins(1));
        assert_eq!(c.counts().abandoned, 1);
    }

    #[test]
    fn robust_learning_closes_each_trial_with_its_misses_and_waits_for_the_memory() {
        let mut c = ControllerCycle::new(SHAPE, true, 1);
        feed(&mut c, hold(0, None, 1));
        run_trial(&mut c, 1, 1, 0);
        let s = hold(5, Some(1), 4);
        let close = c.trial_over(&s);
        // The plant's counter at the hold less its counter at the trial's start.
        assert_eq!(
            close,
            Some(Close {
                trial: 1,
                misses: 4,
                awaits_memory: true
            })
        );
        assert_eq!(c.step(&s, || false), Step::AwaitMemory);
        let s = hold(6, Some(1), 4);
        assert_eq!(c.trial_over(&s), None, "closed once");
        assert_eq!(c.step(&s, || true), Step::SendReady { trial: 2 });
        run_trial(&mut c, 7, 2, 0);
        // The run's end closes the last trial, and needs no memory.
        let s = last(StateKind::RunComplete, 11);
        let close = c.trial_over(&s).expect("trial 2 closed");
        assert_eq!((close.trial, close.awaits_memory), (2, false));
        let step = c.step(&s, || panic!("no memory is asked for at the end"));
        assert_eq!(step, Step::Exit(ControllerExit::RunComplete));
    }

    #[test]
    fn a_plant_shutdown_ends_the_run() {
        let mut c = ControllerCycle::new(SHAPE, true, 1);
        feed(&mut c, hold(0, None, 0));
        feed(&mut c, tick(1, 1, 0));
        let (close, step) = feed(&mut c, last(StateKind::Shutdown, 2));
        assert_eq!(close, None, "a trial cut short is not closed");
        assert_eq!(step, Step::Exit(ControllerExit::PlantStopped));
    }

    #[test]
    fn skips_count_states_queued_behind_newer_ones_and_gaps_in_seq() {
        let mut c = ControllerCycle::new(SHAPE, false, 1);
        let mut latest = None;
        for s in [tick(0, 1, 0), tick(1, 1, 1), tick(1, 1, 1), tick(2, 1, 2)] {
            c.offer(&mut latest, s);
        }
        assert_eq!(latest.map(|s| s.seq), Some(2), "the newest is kept");
        assert_eq!(c.skips().count, 2, "the duplicate is not a skip");
        // Holds are not skipped, and a gap ending in a hold stops at the trial's end.
        let mut latest = None;
        c.offer(&mut latest, hold(9, None, 0));
        assert_eq!(c.skips().count, 3, "tick 3 of trial 1 was lost");
        c.offer(&mut latest, hold(10, None, 0));
        assert_eq!(c.skips().count, 3);
        // An older state (an earlier plant instance) is dropped.
        c.offer(&mut latest, tick(4, 1, 0));
        assert_eq!(latest.map(|s| s.seq), Some(10));
    }

    /// A robust controller answers READY to the hold after a trial, then
    /// loses the next trial's first two states: they are skips of that
    /// trial (a replay must not compute them), and it goes on from tick 2.
    #[test]
    fn the_first_states_of_a_trial_lost_after_a_hold_are_skips() {
        let mut c = ControllerCycle::new(SHAPE, true, 1);
        assert_eq!(
            feed(&mut c, hold(0, None, 0)).1,
            Step::SendReady { trial: 1 }
        );
        let seq = run_trial(&mut c, 1, 1, 0);
        let (close, step) = feed(&mut c, hold(seq, Some(1), 0));
        assert_eq!(close.map(|c| c.trial), Some(1));
        assert_eq!(step, Step::SendReady { trial: 2 });
        assert_eq!(c.skips().count, 0);
        // Trial 2 starts at seq + 1; its ticks 0 and 1 never arrive.
        assert_eq!(feed(&mut c, tick(seq + 3, 2, 2)), (None, joins(2)));
        let lost = [TickId { trial: 2, index: 0 }, TickId { trial: 2, index: 1 }];
        assert_eq!(c.skips().ticks, lost);
        assert_eq!(c.skips().count, 2);
        // A hold seen again after a hold is no loss.
        let mut d = ControllerCycle::new(SHAPE, true, 1);
        for s in [hold(0, None, 0), hold(5, None, 0), tick(6, 1, 0)] {
            feed(&mut d, s);
        }
        assert_eq!(d.skips().count, 0);
    }
}
