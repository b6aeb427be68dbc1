//! The cycle protocol between plant and controller, as types.
//!
//! The wire carries flags (`wire::FLAG_*`); everything else reads them
//! through [`StateKind`] and [`ReplyKind`], decoded once per sample here.
//! The whole sequence, with a diagram, is in `docs/protocol.md`. In short:
//!
//! 1. The plant starts in a **hold**: it brakes and publishes
//!    [`StateKind::Hold`] states, one per tick, until a controller answers
//!    [`ReplyKind::Ready`] with the trial it wants to run.
//! 2. The plant then runs that trial from its start: each tick it publishes
//!    a [`StateKind::Tick`] (the first with `start`, the last with `end`)
//!    and applies the [`ReplyKind::Torque`] answering its `seq`, or the
//!    miss fallback when none came by the deadline.
//! 3. After a trial's last tick it goes straight on into the next trial
//!    (paper learning), or holds again with `after: Some(k)` until the
//!    controller is ready for trial k + 1 (robust learning: the controller
//!    filters its memory between trials).
//! 4. A controller that stops answering mid-trial is lost: by policy the
//!    plant ends the run, or holds (`after: None`) until a READY restarts a
//!    trial from its start. A READY mid-trial while answers are missing (a
//!    replacement controller) restarts at the next tick.
//! 5. The run ends with one [`StateKind::RunComplete`] (every trial done)
//!    or [`StateKind::Shutdown`] (stopped); a leaving controller sends
//!    [`ReplyKind::Shutdown`].

use serde::{Deserialize, Serialize};

use crate::wire::{
    JointState, TorqueCommand, FLAG_BETWEEN_TRIALS, FLAG_HOLD, FLAG_READY, FLAG_RESET,
    FLAG_RUN_COMPLETE, FLAG_SHUTDOWN, FLAG_TRIAL_END, FLAG_TRIAL_START,
};

/// What one plant state is, decoded from its flags, trial and index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateKind {
    /// The plant brakes and waits for a READY. `after` is the trial just
    /// completed when this is the robust law's wait between trials, `None`
    /// before the first trial and after a lost controller.
    Hold {
        /// The completed trial this hold follows, if any.
        after: Option<u32>,
    },
    /// One tick of a trial; the plant applies the answer to this state.
    Tick {
        /// Trial number, from 1.
        trial: u32,
        /// Tick within the trial, from 0.
        index: u32,
        /// The first tick of an attempt: the plant was reset to the start.
        start: bool,
        /// The last tick of the trial.
        end: bool,
    },
    /// Every trial is done; the plant's last state.
    RunComplete,
    /// The plant is stopping before the run is complete; its last state.
    Shutdown,
}

impl StateKind {
    /// Decodes a state. A shutdown or completion flag wins over any other;
    /// a hold flag wins over trial flags.
    #[inline]
    pub fn of<const N: usize>(s: &JointState<N>) -> StateKind {
        let f = s.flags;
        if f & FLAG_SHUTDOWN != 0 {
            StateKind::Shutdown
        } else if f & FLAG_RUN_COMPLETE != 0 {
            StateKind::RunComplete
        } else if f & FLAG_HOLD != 0 {
            StateKind::Hold {
                after: (f & FLAG_BETWEEN_TRIALS != 0).then_some(s.trial),
            }
        } else {
            StateKind::Tick {
                trial: s.trial,
                index: s.index,
                start: f & FLAG_TRIAL_START != 0,
                end: f & FLAG_TRIAL_END != 0,
            }
        }
    }

    /// The `(trial, index, flags)` a state of this kind carries on the wire.
    #[inline]
    pub fn encode(self) -> (u32, u32, u32) {
        match self {
            StateKind::Hold { after: None } => (0, 0, FLAG_HOLD),
            StateKind::Hold { after: Some(k) } => (k, 0, FLAG_HOLD | FLAG_BETWEEN_TRIALS),
            StateKind::Tick {
                trial,
                index,
                start,
                end,
            } => {
                let mut f = 0;
                if start {
                    f |= FLAG_TRIAL_START | FLAG_RESET;
                }
                if end {
                    f |= FLAG_TRIAL_END;
                }
                (trial, index, f)
            }
            StateKind::RunComplete => (0, 0, FLAG_RUN_COMPLETE),
            StateKind::Shutdown => (0, 0, FLAG_SHUTDOWN),
        }
    }

    /// The trial tick this state is, if it is one.
    #[inline]
    pub fn tick(self) -> Option<crate::TickId> {
        match self {
            StateKind::Tick { trial, index, .. } => Some(crate::TickId { trial, index }),
            _ => None,
        }
    }

    /// The plant's last state of the run (completion or shutdown).
    pub fn is_final(self) -> bool {
        matches!(self, StateKind::RunComplete | StateKind::Shutdown)
    }
}

/// What one controller answer is, decoded from its flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplyKind {
    /// The torque answering the state `seq` of `trial`.
    Torque {
        /// The state's `seq`.
        seq: u64,
        /// The state's trial.
        trial: u32,
    },
    /// The controller is ready to run `trial` from its start.
    Ready {
        /// The trial it wants to run.
        trial: u32,
    },
    /// The controller is leaving; its last answer.
    Shutdown,
}

impl ReplyKind {
    /// Decodes an answer. A shutdown flag wins over a ready flag.
    #[inline]
    pub fn of<const N: usize>(c: &TorqueCommand<N>) -> ReplyKind {
        if c.flags & FLAG_SHUTDOWN != 0 {
            ReplyKind::Shutdown
        } else if c.flags & FLAG_READY != 0 {
            ReplyKind::Ready { trial: c.trial }
        } else {
            ReplyKind::Torque {
                seq: c.seq,
                trial: c.trial,
            }
        }
    }

    /// The flags an answer of this kind carries on the wire.
    #[inline]
    pub fn flags(self) -> u32 {
        match self {
            ReplyKind::Torque { .. } => 0,
            ReplyKind::Ready { .. } => FLAG_READY,
            ReplyKind::Shutdown => FLAG_SHUTDOWN,
        }
    }
}

/// The three times a state is stamped with (CLOCK_MONOTONIC, ns).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StateTimes {
    /// The tick's scheduled wake-up.
    pub sched_ns: u64,
    /// The plant's actual wake-up.
    pub wake_ns: u64,
    /// Just before publishing.
    pub publish_ns: u64,
}

impl StateTimes {
    /// All three at `t` (a goodbye, a replayed tick, a test).
    #[inline]
    pub const fn all(t: u64) -> Self {
        StateTimes {
            sched_ns: t,
            wake_ns: t,
            publish_ns: t,
        }
    }
}

/// The two times an answer is stamped with (CLOCK_MONOTONIC, ns).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplyTimes {
    /// When the controller received the state it answers.
    pub receive_ns: u64,
    /// Just before publishing the answer.
    pub send_ns: u64,
}

impl ReplyTimes {
    /// Both at `t`.
    #[inline]
    pub const fn all(t: u64) -> Self {
        ReplyTimes {
            receive_ns: t,
            send_ns: t,
        }
    }
}

/// A state of `kind` at tick `seq`, stamped with `times` and carrying the
/// measured joint state and the plant's miss counter.
#[inline]
pub fn state<const N: usize>(
    kind: StateKind,
    seq: u64,
    times: StateTimes,
    q: [f64; N],
    qd: [f64; N],
    misses: u32,
) -> JointState<N> {
    let (trial, index, flags) = kind.encode();
    JointState {
        seq,
        trial,
        index,
        t_sched_ns: times.sched_ns,
        t_wake_ns: times.wake_ns,
        t_publish_ns: times.publish_ns,
        q,
        qd,
        flags,
        misses,
    }
}

/// An answer of `kind`, stamped with its receive and send times (ns).
/// `seq` is the state it answers (for READY and shutdown: the last state seen).
#[inline]
pub fn reply<const N: usize>(
    kind: ReplyKind,
    seq: u64,
    tau: [f64; N],
    times: ReplyTimes,
) -> TorqueCommand<N> {
    let trial = match kind {
        ReplyKind::Torque { trial, .. } | ReplyKind::Ready { trial } => trial,
        ReplyKind::Shutdown => 0,
    };
    let seq = match kind {
        ReplyKind::Torque { seq, .. } => seq,
        _ => seq,
    };
    TorqueCommand {
        seq,
        trial,
        flags: kind.flags(),
        tau,
        t_receive_ns: times.receive_ns,
        t_send_ns: times.send_ns,
    }
}

/// Every flag bit the wire defines; any other bit marks a sample as foreign.
pub const KNOWN_FLAGS: u32 = FLAG_TRIAL_START
    | FLAG_TRIAL_END
    | FLAG_RESET
    | FLAG_SHUTDOWN
    | FLAG_RUN_COMPLETE
    | FLAG_HOLD
    | FLAG_READY
    | FLAG_BETWEEN_TRIALS;

/// The shape of a run both sides agree on: what a well-formed sample may say.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunShape {
    /// Ticks per trial.
    pub ticks_per_trial: u32,
    /// Trials in the run (0 = until stopped).
    pub trials: u32,
}

impl RunShape {
    /// True when `trial` can be a trial of this run: from 1, at most the
    /// run's last, and never `u32::MAX` (its successor must exist).
    #[inline]
    pub fn has_trial(self, trial: u32) -> bool {
        (1..u32::MAX).contains(&trial) && (self.trials == 0 || trial <= self.trials)
    }
}

/// Why a received sample was refused before it reached a cycle machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    /// A flag bit the wire does not define.
    UnknownFlags,
    /// Flags that contradict each other or the index (a hold with trial
    /// flags, a start flag off tick 0, an end flag off the last tick).
    FlagsDisagree,
    /// Trial 0, past the run's last trial, or `u32::MAX`.
    TrialOutOfRange,
    /// A tick index at or past the trial's length.
    IndexPastEnd,
    /// A NaN or infinite joint position or velocity.
    NonFiniteState,
    /// A torque naming another trial than the state it answers.
    WrongTrial,
    /// A torque for a state not yet published.
    FutureSeq,
    /// A second answer for a state already answered.
    Duplicate,
}

/// Refused samples, by [`Reject`] cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct RejectCounts {
    /// [`Reject::UnknownFlags`].
    pub unknown_flags: u64,
    /// [`Reject::FlagsDisagree`].
    pub flags_disagree: u64,
    /// [`Reject::TrialOutOfRange`].
    pub trial_out_of_range: u64,
    /// [`Reject::IndexPastEnd`].
    pub index_past_end: u64,
    /// [`Reject::NonFiniteState`].
    pub non_finite_state: u64,
    /// [`Reject::WrongTrial`].
    pub wrong_trial: u64,
    /// [`Reject::FutureSeq`].
    pub future_seq: u64,
    /// [`Reject::Duplicate`].
    pub duplicate: u64,
}

impl RejectCounts {
    /// Books one refused sample.
    #[inline]
    pub fn count(&mut self, r: Reject) {
        let slot = match r {
            Reject::UnknownFlags => &mut self.unknown_flags,
            Reject::FlagsDisagree => &mut self.flags_disagree,
            Reject::TrialOutOfRange => &mut self.trial_out_of_range,
            Reject::IndexPastEnd => &mut self.index_past_end,
            Reject::NonFiniteState => &mut self.non_finite_state,
            Reject::WrongTrial => &mut self.wrong_trial,
            Reject::FutureSeq => &mut self.future_seq,
            Reject::Duplicate => &mut self.duplicate,
        };
        *slot += 1;
    }

    /// Every refused sample.
    pub fn total(&self) -> u64 {
        self.unknown_flags
            + self.flags_disagree
            + self.trial_out_of_range
            + self.index_past_end
            + self.non_finite_state
            + self.wrong_trial
            + self.future_seq
            + self.duplicate
    }
}

impl StateKind {
    /// Decodes a state and checks it against the run's shape: the only way
    /// a received state reaches the controller's cycle. A shutdown or a
    /// completion is always taken (the plant is leaving either way).
    #[inline]
    pub fn admit<const N: usize>(s: &JointState<N>, shape: RunShape) -> Result<StateKind, Reject> {
        if s.flags & !KNOWN_FLAGS != 0 {
            return Err(Reject::UnknownFlags);
        }
        let kind = StateKind::of(s);
        if kind.is_final() {
            return Ok(kind);
        }
        if s.flags & FLAG_READY != 0 {
            return Err(Reject::FlagsDisagree);
        }
        if !(s.q.iter().chain(&s.qd).all(|x| x.is_finite())) {
            return Err(Reject::NonFiniteState);
        }
        let trial_flags = FLAG_TRIAL_START | FLAG_TRIAL_END | FLAG_RESET;
        match kind {
            StateKind::Hold { .. } if s.flags & trial_flags != 0 => Err(Reject::FlagsDisagree),
            StateKind::Hold { after: Some(k) } if !shape.has_trial(k) => {
                Err(Reject::TrialOutOfRange)
            }
            StateKind::Tick { trial, .. } if !shape.has_trial(trial) => {
                Err(Reject::TrialOutOfRange)
            }
            StateKind::Tick { index, .. } if index >= shape.ticks_per_trial => {
                Err(Reject::IndexPastEnd)
            }
            StateKind::Tick {
                index, start, end, ..
            } => {
                let reset = s.flags & FLAG_RESET != 0;
                let agrees = start == (index == 0)
                    && reset == start
                    && end == (index + 1 == shape.ticks_per_trial)
                    && s.flags & FLAG_BETWEEN_TRIALS == 0;
                if agrees {
                    Ok(kind)
                } else {
                    Err(Reject::FlagsDisagree)
                }
            }
            _ => Ok(kind),
        }
    }
}

impl ReplyKind {
    /// Decodes an answer and checks what can be checked without the plant's
    /// state: defined flags, and a READY for a trial of this run. A
    /// shutdown is always taken.
    #[inline]
    pub fn admit<const N: usize>(
        c: &TorqueCommand<N>,
        shape: RunShape,
    ) -> Result<ReplyKind, Reject> {
        if c.flags & !KNOWN_FLAGS != 0 {
            return Err(Reject::UnknownFlags);
        }
        let kind = ReplyKind::of(c);
        match kind {
            ReplyKind::Shutdown => Ok(kind),
            _ if c.flags & !(FLAG_READY | FLAG_SHUTDOWN) != 0 => Err(Reject::FlagsDisagree),
            ReplyKind::Ready { trial } if !shape.has_trial(trial) => Err(Reject::TrialOutOfRange),
            _ => Ok(kind),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn every_state_kind() -> Vec<StateKind> {
        let mut v = vec![
            StateKind::Hold { after: None },
            StateKind::Hold { after: Some(1) },
            StateKind::Hold { after: Some(7) },
            StateKind::RunComplete,
            StateKind::Shutdown,
        ];
        for (start, end) in [(false, false), (true, false), (false, true), (true, true)] {
            v.push(StateKind::Tick {
                trial: 3,
                index: if start { 0 } else { 41 },
                start,
                end,
            });
        }
        v
    }

    #[test]
    fn every_state_kind_survives_the_wire() {
        for kind in every_state_kind() {
            let s = state(
                kind,
                9,
                StateTimes {
                    sched_ns: 1,
                    wake_ns: 2,
                    publish_ns: 3,
                },
                [0.1; 3],
                [0.2; 3],
                4,
            );
            assert_eq!(StateKind::of(&s), kind, "flags {:#x}", s.flags);
            assert_eq!((s.seq, s.misses, s.t_publish_ns), (9, 4, 3));
        }
    }

    #[test]
    fn every_reply_kind_survives_the_wire() {
        for kind in [
            ReplyKind::Torque { seq: 12, trial: 2 },
            ReplyKind::Ready { trial: 5 },
            ReplyKind::Shutdown,
        ] {
            let c = reply(
                kind,
                12,
                [1.0; 3],
                ReplyTimes {
                    receive_ns: 5,
                    send_ns: 6,
                },
            );
            assert_eq!(ReplyKind::of(&c), kind, "flags {:#x}", c.flags);
        }
    }

    #[test]
    fn flags_are_the_ones_the_wire_documents() {
        let start = StateKind::Tick {
            trial: 1,
            index: 0,
            start: true,
            end: false,
        };
        assert_eq!(start.encode().2, FLAG_TRIAL_START | FLAG_RESET);
        assert_eq!(StateKind::Hold { after: None }.encode(), (0, 0, FLAG_HOLD));
        assert_eq!(
            StateKind::Hold { after: Some(4) }.encode(),
            (4, 0, FLAG_HOLD | FLAG_BETWEEN_TRIALS)
        );
        assert_eq!(ReplyKind::Ready { trial: 1 }.flags(), FLAG_READY);
    }

    #[test]
    fn terminal_flags_win_over_the_others() {
        let mut s = state(
            StateKind::Hold { after: Some(2) },
            1,
            StateTimes::all(0),
            [0.0; 3],
            [0.0; 3],
            0,
        );
        s.flags |= FLAG_RUN_COMPLETE;
        assert_eq!(StateKind::of(&s), StateKind::RunComplete);
        s.flags |= FLAG_SHUTDOWN;
        assert_eq!(StateKind::of(&s), StateKind::Shutdown);
        let mut c = reply(
            ReplyKind::Ready { trial: 1 },
            0,
            [0.0; 3],
            ReplyTimes::all(0),
        );
        c.flags |= FLAG_SHUTDOWN;
        assert_eq!(ReplyKind::of(&c), ReplyKind::Shutdown);
        assert!(StateKind::Shutdown.is_final() && !StateKind::Hold { after: None }.is_final());
    }

    const SHAPE: RunShape = RunShape {
        ticks_per_trial: 5,
        trials: 4,
    };

    fn tick_state(trial: u32, index: u32) -> JointState {
        let kind = StateKind::Tick {
            trial,
            index,
            start: index == 0,
            end: index + 1 == SHAPE.ticks_per_trial,
        };
        state(kind, 9, StateTimes::all(0), [0.0; 3], [0.0; 3], 0)
    }

    #[test]
    fn a_state_the_run_cannot_have_is_refused_with_its_cause() {
        for k in every_state_kind()
            .into_iter()
            .filter(|k| k.tick().is_none())
        {
            let s = state(k, 1, StateTimes::all(0), [0.0; 3], [0.0; 3], 0);
            let fits = !matches!(k, StateKind::Hold { after: Some(7) });
            assert_eq!(StateKind::admit(&s, SHAPE).is_ok(), fits, "{k:?}");
        }
        assert_eq!(
            StateKind::admit(&tick_state(2, 4), SHAPE),
            Ok(StateKind::of(&tick_state(2, 4)))
        );
        let refused = |s: JointState| StateKind::admit(&s, SHAPE).unwrap_err();
        let mut s = tick_state(2, 1);
        s.flags |= 1 << 12;
        assert_eq!(refused(s), Reject::UnknownFlags);
        for (trial, index) in [(0, 1), (5, 1), (u32::MAX, 1)] {
            assert_eq!(refused(tick_state(trial, index)), Reject::TrialOutOfRange);
        }
        assert_eq!(refused(tick_state(1, 5)), Reject::IndexPastEnd);
        let mut s = tick_state(1, 2);
        s.flags |= FLAG_TRIAL_END;
        assert_eq!(
            refused(s),
            Reject::FlagsDisagree,
            "an end flag off the last tick"
        );
        let mut s = tick_state(1, 0);
        s.flags &= !FLAG_RESET;
        assert_eq!(
            refused(s),
            Reject::FlagsDisagree,
            "a start without its reset"
        );
        let mut s = state(
            StateKind::Hold { after: None },
            1,
            StateTimes::all(0),
            [0.0; 3],
            [0.0; 3],
            0,
        );
        s.flags |= FLAG_TRIAL_START;
        assert_eq!(refused(s), Reject::FlagsDisagree, "a hold with trial flags");
        for i in 0..6 {
            let mut s = tick_state(1, 1);
            let v = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][i % 3];
            if i < 3 {
                s.q[i] = v
            } else {
                s.qd[i - 3] = v
            }
            assert_eq!(refused(s), Reject::NonFiniteState);
        }
    }

    /// A trial tick of an arm of `N` joints, each a distinct finite value.
    fn tick_state_of<const N: usize>(index: u32) -> JointState<N> {
        let kind = StateKind::Tick {
            trial: 1,
            index,
            start: index == 0,
            end: index + 1 == SHAPE.ticks_per_trial,
        };
        let q = std::array::from_fn(|j| j as f64);
        state(kind, 9, StateTimes::all(0), q, q.map(|x| -x), 0)
    }

    /// Admission reads every joint of every count: a NaN or an infinity in
    /// any one joint's position or velocity refuses the state.
    fn every_joint_is_checked<const N: usize>() {
        assert_eq!(
            StateKind::admit(&tick_state_of::<N>(1), SHAPE),
            Ok(StateKind::of(&tick_state_of::<N>(1)))
        );
        for j in 0..N {
            for v in [f64::NAN, f64::INFINITY] {
                let mut s = tick_state_of::<N>(1);
                s.q[j] = v;
                assert_eq!(StateKind::admit(&s, SHAPE), Err(Reject::NonFiniteState));
                let mut s = tick_state_of::<N>(1);
                s.qd[j] = v;
                assert_eq!(StateKind::admit(&s, SHAPE), Err(Reject::NonFiniteState));
            }
        }
        let tau = std::array::from_fn::<f64, N, _>(|j| j as f64);
        let c = reply(
            ReplyKind::Torque { seq: 9, trial: 1 },
            0,
            tau,
            ReplyTimes::all(0),
        );
        assert_eq!(
            ReplyKind::admit(&c, SHAPE),
            Ok(ReplyKind::Torque { seq: 9, trial: 1 })
        );
        assert_eq!(c.tau, tau);
    }

    #[test]
    fn states_and_answers_of_one_to_seven_joints_are_admitted_by_every_joint() {
        every_joint_is_checked::<1>();
        every_joint_is_checked::<2>();
        every_joint_is_checked::<3>();
        every_joint_is_checked::<6>();
        every_joint_is_checked::<7>();
    }

    #[test]
    fn an_answer_the_run_cannot_have_is_refused_with_its_cause() {
        let ready = |trial| reply(ReplyKind::Ready { trial }, 3, [0.0; 3], ReplyTimes::all(0));
        assert_eq!(
            ReplyKind::admit(&ready(4), SHAPE),
            Ok(ReplyKind::Ready { trial: 4 })
        );
        for t in [0, 5, u32::MAX] {
            assert_eq!(
                ReplyKind::admit(&ready(t), SHAPE),
                Err(Reject::TrialOutOfRange)
            );
        }
        let mut c = ready(1);
        c.flags |= FLAG_TRIAL_END;
        assert_eq!(ReplyKind::admit(&c, SHAPE), Err(Reject::FlagsDisagree));
        c.flags = 1 << 20;
        assert_eq!(ReplyKind::admit(&c, SHAPE), Err(Reject::UnknownFlags));
        c.flags = FLAG_SHUTDOWN | FLAG_READY;
        assert_eq!(
            ReplyKind::admit(&c, SHAPE),
            Ok(ReplyKind::Shutdown),
            "a leaving peer always gets through"
        );
        let mut counts = RejectCounts::default();
        counts.count(Reject::Duplicate);
        counts.count(Reject::FutureSeq);
        assert_eq!(
            (counts.total(), counts.duplicate, counts.future_seq),
            (2, 1, 1)
        );
    }
}
