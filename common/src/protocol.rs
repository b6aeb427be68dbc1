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
    pub fn of(s: &JointState) -> StateKind {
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
    pub fn of(c: &TorqueCommand) -> ReplyKind {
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

/// A state of `kind` at tick `seq`, stamped with the given times (ns) and
/// carrying the measured joint state and the plant's miss counter.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn state(
    kind: StateKind,
    seq: u64,
    times: [u64; 3],
    q: [f64; 3],
    qd: [f64; 3],
    misses: u32,
) -> JointState {
    let (trial, index, flags) = kind.encode();
    JointState {
        seq,
        trial,
        index,
        t_sched_ns: times[0],
        t_wake_ns: times[1],
        t_publish_ns: times[2],
        q,
        qd,
        flags,
        misses,
    }
}

/// An answer of `kind`, stamped with its receive and send times (ns).
/// `seq` is the state it answers (for READY and shutdown: the last state seen).
#[inline]
pub fn reply(kind: ReplyKind, seq: u64, tau: [f64; 3], times: [u64; 2]) -> TorqueCommand {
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
        t_receive_ns: times[0],
        t_send_ns: times[1],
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
            let s = state(kind, 9, [1, 2, 3], [0.1; 3], [0.2; 3], 4);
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
            let c = reply(kind, 12, [1.0; 3], [5, 6]);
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
            [0; 3],
            [0.0; 3],
            [0.0; 3],
            0,
        );
        s.flags |= FLAG_RUN_COMPLETE;
        assert_eq!(StateKind::of(&s), StateKind::RunComplete);
        s.flags |= FLAG_SHUTDOWN;
        assert_eq!(StateKind::of(&s), StateKind::Shutdown);
        let mut c = reply(ReplyKind::Ready { trial: 1 }, 0, [0.0; 3], [0; 2]);
        c.flags |= FLAG_SHUTDOWN;
        assert_eq!(ReplyKind::of(&c), ReplyKind::Shutdown);
        assert!(StateKind::Shutdown.is_final() && !StateKind::Hold { after: None }.is_final());
    }
}
