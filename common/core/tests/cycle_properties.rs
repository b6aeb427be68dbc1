//! Stateful property tests of both cycle machines: long random sequences
//! of what a peer and the clock can do, with every invariant of the cycle
//! protocol checked after every event. A failing case shrinks to a minimal
//! sequence (proptest), and is kept in `cycle_properties.proptest-regressions`.
//!
//! The peers here are wrong on purpose: replies for old, future and
//! duplicate seqs, reordered and dropped; READY for any trial, stale or
//! not; undefined flag bits, trial 0 and `u32::MAX`, indices past the
//! trial's end; NaN and ±Inf in every float; answers after the deadline;
//! a peer that leaves, comes back, or stops.
#![forbid(unsafe_code)]

use loop_core::config::{Fallback, LearningMode, OnControllerLoss};
use loop_core::cycle::{Advance, CycleRules, PlantCycle, PublishTimes};
use loop_core::cycle::{ControllerCycle, Step};
use loop_core::protocol::{reply, state, ReplyKind, ReplyTimes, RunShape, StateKind, StateTimes};
use loop_core::wire::{JointState, TorqueCommand};
use nalgebra::Vector3;
use proptest::prelude::*;
use proptest::test_runner::Config as RunnerConfig;

/// Sequences per machine, and events per sequence.
const CASES: u32 = 10_000;
const EVENTS: usize = 500;

/// Ticks per trial in these tests: short, so that trials end often.
const TICKS: u32 = 5;
/// Trials in a run (0 would be "until stopped").
const TRIALS: u32 = 4;

fn runner() -> RunnerConfig {
    let cases = std::env::var("CYCLE_PROPERTY_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(CASES);
    RunnerConfig {
        cases,
        failure_persistence: Some(Box::new(
            proptest::test_runner::FileFailurePersistence::WithSource("proptest-regressions"),
        )),
        ..RunnerConfig::default()
    }
}

/// A trial number as a wrong peer may send it: relative to the plant's, or absolute junk.
#[derive(Debug, Clone, Copy)]
enum TrialPick {
    Offset(i8),
    Zero,
    Max,
}

fn trial_pick() -> impl Strategy<Value = TrialPick> {
    prop_oneof![
        12 => Just(TrialPick::Offset(0)),
        4 => (-2i8..=2).prop_map(TrialPick::Offset),
        1 => Just(TrialPick::Zero),
        1 => Just(TrialPick::Max),
    ]
}

fn resolve_trial(p: TrialPick, current: u32) -> u32 {
    match p {
        TrialPick::Offset(o) => {
            (i64::from(current) + i64::from(o)).clamp(0, i64::from(u32::MAX)) as u32
        }
        TrialPick::Zero => 0,
        TrialPick::Max => u32::MAX,
    }
}

/// One answer a controller (right or wrong) may send while the plant waits.
#[derive(Debug, Clone)]
enum PeerReply {
    /// A torque for the state `seq_offset` ticks from the one just published.
    Torque {
        seq_offset: i8,
        trial: TrialPick,
        tau: [f64; 3],
        in_time: bool,
        extra_flags: u32,
    },
    /// READY for a trial, answering the state `seq_offset` ticks away.
    Ready { trial: TrialPick, seq_offset: i8 },
    /// The controller leaves.
    Shutdown,
}

/// One answer decoded from 64 random bits. One integer per answer keeps
/// proptest's value trees flat (which is what lets 10 000 sequences run
/// in seconds), and 0 decodes to the simplest answer (this tick's torque,
/// in time), so a shrunk case shows only the answers that matter.
fn reply_of(bits: u64) -> PeerReply {
    let field = |at: u32| ((bits >> at) & 0xf) as usize;
    let hi = (bits >> 32) as u32;
    let trial = match field(8) {
        0..=11 => TrialPick::Offset(0),
        12 => TrialPick::Offset(1),
        13 => TrialPick::Offset(-1),
        14 => TrialPick::Zero,
        _ => TrialPick::Max,
    };
    match field(0) {
        0..=11 => {
            let seq_offset = match field(4) {
                0..=9 => 0,
                n => [-3, -2, -1, 1, 2, 3][n - 10],
            };
            let tau = [0u32, 1, 2].map(|j| match field(20 + 4 * j) {
                0..=9 => f64::from((hi >> (8 * j)) as u8) / 2.55 - 50.0,
                10 => f64::NAN,
                11 => f64::INFINITY,
                12 => f64::NEG_INFINITY,
                13 => 1e6,
                14 => -1e6,
                _ => f64::MAX,
            });
            let extra_flags = if field(16) == 15 {
                hi | 1 << (hi % 32)
            } else {
                0
            };
            let in_time = field(12) < 13;
            PeerReply::Torque {
                seq_offset,
                trial,
                tau,
                in_time,
                extra_flags,
            }
        }
        12..=14 => PeerReply::Ready {
            trial,
            seq_offset: [0, -1, -2, -3, 1][field(4) % 5],
        },
        _ => PeerReply::Shutdown,
    }
}

/// One tick of the plant: whether it woke late, and what arrived while it waited.
#[derive(Debug, Clone)]
struct PlantTick {
    woke_late: bool,
    /// The wait ends at the first answer taken (as the shell does); when
    /// false the later replies are offered too (duplicates, for instance).
    stop_at_answer: bool,
    replies: Vec<PeerReply>,
}

/// A tick from 8 bits and three answers' bits: 0 is a quiet tick (no late
/// wake, no answer), the simplest there is.
fn plant_tick() -> impl Strategy<Value = PlantTick> {
    (any::<u8>(), any::<[u64; 3]>()).prop_map(|(b, replies)| PlantTick {
        woke_late: b & 0x0f == 0x0f,
        stop_at_answer: (b >> 4) & 0x3 != 0x3,
        replies: replies[..usize::from(b >> 6)]
            .iter()
            .map(|&r| reply_of(r))
            .collect(),
    })
}

/// Names the event at which an invariant broke: the events after it in
/// the printed input play no part.
fn at_event(i: usize, e: TestCaseError) -> TestCaseError {
    TestCaseError::fail(format!("event {i}: {e}"))
}

/// Rules small enough that every branch is reached within a few hundred ticks.
fn plant_rules(robust: bool, wait: bool, fallback: Fallback) -> CycleRules {
    let mut cfg = loop_core::Config::load(None, &[]).unwrap();
    cfg.controller.learning = if robust {
        LearningMode::Robust
    } else {
        LearningMode::Paper
    };
    cfg.plant.on_controller_loss = if wait {
        OnControllerLoss::Wait
    } else {
        OnControllerLoss::Stop
    };
    let mut rules = CycleRules::<3>::of(&cfg, 6);
    rules.ticks_per_trial = TICKS;
    rules.trials = TRIALS;
    rules.fallback.fallback = fallback;
    rules.fallback.max_misses = 2;
    rules.fallback.brake_gain = [10.0, 20.0, 30.0];
    rules.torque_limit = [100.0; 3];
    rules.peer_lost_misses = 4;
    rules
}

/// What the test knows of the plant beyond the machine: the model each
/// invariant is checked against.
#[derive(Debug, Default)]
struct PlantModel {
    /// Last accepted torque of the attempt (hold-last falls back to it).
    last_tau: Vector3<f64>,
    /// Misses in a row since the last accepted answer or trial start.
    in_a_row: u32,
    /// Misses in a row that count against the controller (not the plant's own late wake).
    unanswered_in_a_row: u32,
    /// Hold ticks in a row.
    held_in_a_row: u64,
}

/// Drives one tick and checks every invariant; Err ends the run (exit).
fn plant_step(
    cycle: &mut PlantCycle,
    model: &mut PlantModel,
    rules: &CycleRules,
    seq: u64,
    ev: &PlantTick,
) -> Result<bool, TestCaseError> {
    let qd = Vector3::new(0.5, -1.0, 2.0);
    let restarts_before = cycle.counts().restarts;
    let kind = cycle.begin_tick(seq);
    if cycle.counts().restarts > restarts_before {
        model.last_tau = Vector3::zeros(); // an abandoned attempt's torque never carries over
    }
    let (trial_now, index_now) = match kind {
        StateKind::Tick { trial, index, .. } => (trial, Some(index)),
        StateKind::Hold { after } => (after.unwrap_or(0), None),
        _ => {
            return Err(TestCaseError::fail(format!(
                "the plant published {kind:?} mid-run"
            )))
        }
    };
    if let Some(index) = index_now {
        prop_assert!(
            index < rules.ticks_per_trial,
            "tick index {index} past the trial"
        );
        prop_assert!(
            rules.shape().has_trial(trial_now),
            "trial {trial_now} outside the run"
        );
        if index == 0 {
            model.in_a_row = 0;
            model.unanswered_in_a_row = 0;
        }
        model.held_in_a_row = 0;
    }
    // A late wake publishes after the deadline: the plant must not wait,
    // and whatever still arrives (the replies below) must not be taken.
    let deadline = seq * 1000 + 500;
    let (t_publish, sent) = match ev.woke_late {
        false => (seq * 1000 + 10, seq * 1000 + 12),
        true => (deadline - 5, deadline + 5),
    };
    let waits = cycle.published(PublishTimes {
        publish_ns: t_publish,
        sent_ns: sent,
        deadline_ns: deadline,
    });
    prop_assert_eq!(waits, !ev.woke_late, "waits only when it woke in time");
    let mut answer = None;
    for r in &ev.replies {
        if cycle.stop_waiting() {
            break;
        }
        let (cmd, arrival) = build_reply(r, seq, trial_now, t_publish, deadline);
        if let Some(tau) = cycle.on_reply(&cmd, arrival) {
            // Invariant: only this tick's answer, in time, in a trial, is taken.
            prop_assert_eq!(cmd.seq, seq, "took an answer to another seq");
            prop_assert!(arrival <= deadline, "took a late answer");
            prop_assert!(index_now.is_some(), "took a torque while holding");
            prop_assert_eq!(cmd.trial, trial_now, "took an answer naming another trial");
            prop_assert!(answer.is_none(), "took two answers in one tick");
            let is_torque = matches!(ReplyKind::of(&cmd), ReplyKind::Torque { .. });
            prop_assert!(is_torque, "took a READY or a shutdown as a torque");
            prop_assert_eq!(tau.map(f64::to_bits), cmd.tau.map(f64::to_bits));
            answer = Some((tau, arrival));
            if ev.stop_at_answer {
                break; // the shell's rule; the other ticks go on offering replies
            }
        }
    }
    let misses_before = cycle.misses().missed;
    let t = cycle.torque(answer, &qd);
    // Invariant: a torque that leaves the plant is finite.
    prop_assert!(
        t.tau.iter().all(|x| x.is_finite()),
        "non-finite torque {:?}",
        t.tau
    );
    let brake = Vector3::new(-10.0 * qd[0], -20.0 * qd[1], -30.0 * qd[2]);
    match index_now {
        None => {
            prop_assert_eq!(t.tau, brake, "a hold brakes");
            model.held_in_a_row += 1;
        }
        Some(_) if t.answered_at.is_some() => {
            let limit = rules.torque_limit;
            prop_assert!(
                t.tau.iter().zip(limit).all(|(x, l)| x.abs() <= l),
                "over-limit torque {:?}",
                t.tau
            );
            prop_assert_eq!(Some(t.tau), answer.map(|(tau, _)| Vector3::from(tau)));
            model.last_tau = t.tau;
            model.in_a_row = 0;
            model.unanswered_in_a_row = 0;
        }
        Some(_) => {
            prop_assert_eq!(
                cycle.misses().missed,
                misses_before + 1,
                "a trial tick without an answer is a miss"
            );
            // Invariant: the fallback for the configured misses in a row, then the brake.
            model.in_a_row += 1;
            let expected = if model.in_a_row > rules.fallback.max_misses {
                brake
            } else {
                match rules.fallback.fallback {
                    Fallback::HoldLast => model.last_tau,
                    Fallback::Zero => Vector3::zeros(),
                    Fallback::Brake => brake,
                }
            };
            prop_assert_eq!(t.tau, expected, "miss {} in a row", model.in_a_row);
            if !ev.woke_late {
                model.unanswered_in_a_row += 1;
            }
        }
    }
    check_ledger(cycle)?;
    let adv = cycle.advance();
    // Invariant: a controller that stopped answering is given up within
    // the configured ticks (or replaced by a READY at the next tick).
    if index_now.is_some() && model.unanswered_in_a_row >= rules.peer_lost_misses {
        prop_assert!(
            matches!(adv, Advance::Abandoned | Advance::Exit(_)) || cycle.upcoming().is_none(),
            "{} unanswered ticks in a row and the plant goes on: {adv:?}",
            model.unanswered_in_a_row
        );
    }
    // Invariant: a hold without a READY ends within its limit, unless the policy waits.
    if !rules.wait_on_loss {
        prop_assert!(
            model.held_in_a_row <= rules.hold_limit_ticks,
            "held {} ticks",
            model.held_in_a_row
        );
    }
    if matches!(adv, Advance::Abandoned) {
        model.unanswered_in_a_row = 0;
    }
    Ok(!matches!(adv, Advance::Exit(_)))
}

/// The miss ledger adds up after every tick.
fn check_ledger(cycle: &PlantCycle) -> Result<(), TestCaseError> {
    let m = cycle.misses();
    let c = cycle.counts();
    prop_assert_eq!(
        m.answered + m.missed,
        c.trial_ticks,
        "answered + missed = ticks in trials"
    );
    let booked = m.causes.total();
    prop_assert!(
        booked <= m.missed && m.missed - booked <= 1,
        "causes {booked} of {} misses (at most one pending)",
        m.missed
    );
    if !m.truncated {
        prop_assert!(m.missed_ticks.len() as u64 <= m.missed);
    }
    Ok(())
}

fn build_reply(
    r: &PeerReply,
    seq: u64,
    trial: u32,
    t_publish: u64,
    deadline: u64,
) -> (TorqueCommand, u64) {
    let offset = |o: i8| seq.saturating_add_signed(i64::from(o));
    match *r {
        PeerReply::Torque {
            seq_offset,
            trial: pick,
            tau,
            in_time,
            extra_flags,
        } => {
            let s = offset(seq_offset);
            let kind = ReplyKind::Torque {
                seq: s,
                trial: resolve_trial(pick, trial),
            };
            let mut cmd = reply(
                kind,
                s,
                tau,
                ReplyTimes {
                    receive_ns: t_publish + 40,
                    send_ns: t_publish + 60,
                },
            );
            cmd.flags |= extra_flags;
            let arrival = if in_time {
                t_publish + 80
            } else {
                deadline + 300
            };
            (cmd, arrival)
        }
        PeerReply::Ready {
            trial: pick,
            seq_offset,
        } => {
            let kind = ReplyKind::Ready {
                trial: resolve_trial(pick, trial + 1),
            };
            (
                reply(kind, offset(seq_offset), [0.0; 3], ReplyTimes::all(0)),
                t_publish + 50,
            )
        }
        PeerReply::Shutdown => (
            reply(ReplyKind::Shutdown, seq, [0.0; 3], ReplyTimes::all(0)),
            t_publish + 50,
        ),
    }
}

proptest! {
    #![proptest_config(runner())]

    #[test]
    fn the_plant_cycle_keeps_every_invariant_against_any_peer(
        robust in any::<bool>(),
        wait in any::<bool>(),
        until_stopped in any::<bool>(),
        fallback in prop_oneof![Just(Fallback::HoldLast), Just(Fallback::Zero), Just(Fallback::Brake)],
        ticks in prop::collection::vec(plant_tick(), EVENTS),
    ) {
        let mut rules = plant_rules(robust, wait, fallback);
        if until_stopped {
            rules.trials = 0;
        }
        let mut cycle = PlantCycle::new(rules.clone());
        let mut model = PlantModel::default();
        for (seq, ev) in ticks.iter().enumerate() {
            let go_on = plant_step(&mut cycle, &mut model, &rules, seq as u64, ev)
                .map_err(|e| at_event(seq, e))?;
            if !go_on {
                break;
            }
        }
    }
}

/// What the plant may publish, as a wrong or a restarting plant would.
#[derive(Debug, Clone)]
enum PlantSays {
    /// The next state of a sane plant (a tick, in order).
    Next,
    /// A trial tick, any trial and index (indices past the trial's end too),
    /// with the flags a sane plant would give that index.
    Tick { trial: TrialPick, index: u32 },
    /// A hold.
    Hold { after: Option<TrialPick> },
    /// A seq jump (states lost in between, or an old one again).
    Jump(i8),
    /// The next state with flag bits flipped (undefined ones too).
    Garbage(u32),
    /// The next state with a NaN or infinite joint value.
    NonFinite { slot: usize, value: f64 },
    /// The same state again.
    Duplicate,
    /// The run is complete, or the plant stops.
    End { complete: bool },
}

fn plant_says() -> impl Strategy<Value = PlantSays> {
    prop_oneof![
        30 => Just(PlantSays::Next),
        2 => (trial_pick(), 0u32..TICKS + 3).prop_map(|(trial, index)| PlantSays::Tick { trial, index }),
        3 => prop::option::of(trial_pick()).prop_map(|after| PlantSays::Hold { after }),
        2 => (-3i8..=4).prop_map(PlantSays::Jump),
        1 => any::<u32>().prop_map(PlantSays::Garbage),
        1 => (0usize..6, prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)])
            .prop_map(|(slot, value)| PlantSays::NonFinite { slot, value }),
        1 => Just(PlantSays::Duplicate),
        1 => any::<bool>().prop_map(|complete| PlantSays::End { complete }),
    ]
}

/// The sane plant the generated events depart from.
#[derive(Debug)]
struct FakePlant {
    seq: u64,
    trial: u32,
    index: u32,
    last: JointState,
}

impl FakePlant {
    fn new() -> FakePlant {
        FakePlant {
            seq: 0,
            trial: 1,
            index: 0,
            last: JointState::default(),
        }
    }

    fn next_tick(&mut self) -> StateKind {
        let k = StateKind::Tick {
            trial: self.trial,
            index: self.index,
            start: self.index == 0,
            end: self.index + 1 == TICKS,
        };
        self.index += 1;
        if self.index == TICKS {
            self.index = 0;
            self.trial += 1;
        }
        k
    }

    fn next(&mut self, ev: &PlantSays) -> JointState {
        if let PlantSays::Duplicate = ev {
            return self.last;
        }
        self.seq = self.seq.wrapping_add(1);
        let kind = match *ev {
            PlantSays::Next | PlantSays::Garbage(_) | PlantSays::NonFinite { .. } => {
                self.next_tick()
            }
            PlantSays::Tick { trial, index } => StateKind::Tick {
                trial: resolve_trial(trial, self.trial),
                index,
                start: index == 0,
                end: index + 1 == TICKS,
            },
            PlantSays::Hold { after } => StateKind::Hold {
                after: after.map(|p| resolve_trial(p, self.trial)),
            },
            PlantSays::Jump(o) => {
                self.seq = self.seq.saturating_add_signed(i64::from(o));
                StateKind::Hold { after: None }
            }
            PlantSays::End { complete: true } => StateKind::RunComplete,
            PlantSays::End { complete: false } => StateKind::Shutdown,
            PlantSays::Duplicate => unreachable!(),
        };
        let mut s = state(
            kind,
            self.seq,
            StateTimes::all(0),
            [0.1, -0.2, 0.3],
            [0.0; 3],
            0,
        );
        match *ev {
            PlantSays::Garbage(bits) => s.flags ^= bits,
            PlantSays::NonFinite { slot, value } if slot < 3 => s.q[slot] = value,
            PlantSays::NonFinite { slot, value } => s.qd[slot - 3] = value,
            _ => {}
        }
        self.last = s;
        s
    }
}

/// One batch the controller finds waiting: one state, or a burst.
fn plant_batch() -> impl Strategy<Value = (Vec<PlantSays>, bool)> {
    (
        prop::collection::vec(plant_says(), 1..4),
        prop::bool::weighted(0.1),
    )
}

/// What the test tracks of the controller beyond the machine.
#[derive(Debug, Default)]
struct ControllerModel {
    /// The attempt it computes in, and the last index it computed.
    computing: Option<(u32, u32)>,
    /// The newest seq it computed for.
    last_seq: Option<u64>,
}

/// Hands one batch to the controller as its shell does and checks every
/// invariant; false when the run is over.
fn controller_step(
    cycle: &mut ControllerCycle,
    model: &mut ControllerModel,
    shape: RunShape,
    batch: &[JointState],
    memory_late: bool,
) -> Result<bool, TestCaseError> {
    let mut latest = None;
    for s in batch {
        cycle.offer(&mut latest, *s);
    }
    // Invariant: the skip ledger adds up.
    let k = cycle.skips();
    if !k.truncated {
        prop_assert_eq!(
            k.count,
            k.ticks.len() as u64,
            "skips counted = skips listed"
        );
    }
    let Some(s) = latest else {
        return Ok(true);
    };
    let kind = StateKind::of(&s);
    let close = cycle.trial_over(&s);
    if let (Some(c), Some((t, _))) = (close, model.computing) {
        prop_assert_eq!(c.trial, t, "closed another trial than the one it ran");
    }
    if close.is_some() {
        model.computing = None;
    }
    match cycle.step(&s, || !memory_late) {
        Step::Exit(_) => {
            prop_assert!(kind.is_final(), "exit on {kind:?}");
            return Ok(false);
        }
        Step::Compute { index, end, first } => {
            let StateKind::Tick {
                trial, index: i, ..
            } = kind
            else {
                return Err(TestCaseError::fail(format!("compute on {kind:?}")));
            };
            // Invariant: the memory is never indexed outside the trial.
            prop_assert!(index < TICKS, "compute at index {index} of {TICKS}");
            prop_assert_eq!(index, i);
            prop_assert_eq!(
                end,
                index + 1 == TICKS,
                "the index says which tick ends the trial"
            );
            prop_assert!(
                shape.has_trial(trial),
                "compute in trial {trial}, outside the run"
            );
            // Invariant: it learns only from finite, in-order ticks of its own attempt.
            prop_assert!(
                s.q.iter().chain(&s.qd).all(|x| x.is_finite()),
                "learns from {s:?}"
            );
            prop_assert!(
                model.last_seq.is_none_or(|l| s.seq > l),
                "seq {} after {:?}",
                s.seq,
                model.last_seq
            );
            // Invariant: the law's per-attempt state starts at the first
            // tick computed in an attempt, and only there.
            prop_assert_eq!(
                first,
                model.computing.is_none(),
                "first = {} at trial {} index {} while computing {:?}",
                first,
                trial,
                index,
                model.computing
            );
            if let Some((t, last)) = model.computing {
                prop_assert_eq!(t, trial, "computes trial {} inside trial {}", trial, t);
                prop_assert!(index > last, "trial {trial}: index {index} after {last}");
            }
            model.computing = (!end).then_some((trial, index));
            model.last_seq = Some(s.seq);
            cycle.answered(&s);
        }
        Step::Abandon { trial } => {
            if let Some((t, _)) = model.computing {
                prop_assert_eq!(t, trial, "abandoned another trial than the one it ran");
            }
            model.computing = None;
        }
        Step::SendReady { trial } => {
            prop_assert!(
                model.computing.is_none(),
                "READY while computing {:?}",
                model.computing
            );
            prop_assert!(trial >= 1, "READY for trial 0");
        }
        Step::AwaitMemory | Step::Ignore => {}
    }
    Ok(true)
}

proptest! {
    #![proptest_config(runner())]

    #[test]
    fn the_controller_cycle_keeps_every_invariant_against_any_plant(
        robust in any::<bool>(),
        until_stopped in any::<bool>(),
        first_trial in 1u32..3,
        batches in prop::collection::vec(plant_batch(), EVENTS),
    ) {
        let trials = if until_stopped { 0 } else { TRIALS };
        let shape = RunShape { ticks_per_trial: TICKS, trials };
        let mut cycle = ControllerCycle::new(shape, robust, first_trial);
        let mut plant = FakePlant::new();
        let mut model = ControllerModel::default();
        for (i, (says, memory_late)) in batches.iter().enumerate() {
            let batch: Vec<JointState> = says.iter().map(|e| plant.next(e)).collect();
            let go_on = controller_step(&mut cycle, &mut model, shape, &batch, *memory_late)
                .map_err(|e| at_event(i, e))?;
            if !go_on {
                break;
            }
        }
    }
}

/// Found by the property above: a plant that starts the trial the
/// controller is running again (tick 0 of trial 4 after its tick 2, with a
/// newer seq) had that attempt learned into the same memory. It must
/// abandon the attempt instead.
#[test]
fn a_restart_of_the_running_trial_abandons_it() {
    use PlantSays::{Garbage, Next, Tick};
    let batches: Vec<Vec<PlantSays>> = vec![
        vec![Next],
        vec![Next],
        vec![Next],
        vec![Next],
        vec![Next, Next, Next],
        vec![Next, Next],
        vec![Next],
        vec![Garbage(0), Next],
        vec![Garbage(160)],
        vec![Next, Garbage(256)],
        vec![Next, Next, Next],
        vec![
            Next,
            Next,
            Tick {
                trial: TrialPick::Offset(-1),
                index: 0,
            },
        ],
    ];
    let shape = RunShape {
        ticks_per_trial: TICKS,
        trials: TRIALS,
    };
    let mut cycle = ControllerCycle::new(shape, false, 1);
    let (mut plant, mut model) = (FakePlant::new(), ControllerModel::default());
    for b in &batches {
        let batch: Vec<JointState> = b.iter().map(|e| plant.next(e)).collect();
        controller_step(&mut cycle, &mut model, shape, &batch, false).unwrap();
    }
    assert_eq!(
        cycle.counts().abandoned,
        2,
        "the hold and the restart each abandon"
    );
}

/// Found by the plant's property: a plant that woke past its deadline,
/// whose late answer for that very tick then arrived, booked two causes
/// for the one miss (the answer's share and its own late wake).
#[test]
fn a_late_wake_with_a_late_answer_books_one_cause() {
    let rules = plant_rules(false, false, Fallback::HoldLast);
    let mut cycle = PlantCycle::new(rules.clone());
    let mut model = PlantModel::default();
    let quiet = |woke_late| PlantTick {
        woke_late,
        stop_at_answer: true,
        replies: vec![],
    };
    let ready = PlantTick {
        replies: vec![PeerReply::Ready {
            trial: TrialPick::Offset(0),
            seq_offset: 0,
        }],
        ..quiet(false)
    };
    let own_late_answer = PlantTick {
        replies: vec![PeerReply::Torque {
            seq_offset: 0,
            trial: TrialPick::Offset(0),
            tau: [1.0; 3],
            in_time: false,
            extra_flags: 0,
        }],
        ..quiet(true)
    };
    let ticks = [
        quiet(false),
        quiet(false),
        quiet(false),
        ready,
        quiet(false),
        quiet(false),
        quiet(false),
        own_late_answer,
    ];
    for (seq, t) in ticks.iter().enumerate() {
        plant_step(&mut cycle, &mut model, &rules, seq as u64 + 1, t).unwrap();
    }
    cycle.finish();
    let m = cycle.misses();
    assert_eq!((m.missed, m.causes.total()), (4, 4), "{:?}", m.causes);
    assert_eq!(m.causes.plant_woke_late, 1);
}

/// A case the controller's property found: a state with the end flag at
/// index 2 of a 5-tick trial must not close the trial early. It is
/// refused, and the cycle itself goes by the index.
#[test]
fn an_end_flag_off_the_last_tick_neither_ends_nor_reaches_the_trial() {
    let shape = RunShape {
        ticks_per_trial: TICKS,
        trials: TRIALS,
    };
    let mut cycle = ControllerCycle::new(shape, false, 1);
    let mut plant = FakePlant::new();
    let mut model = ControllerModel::default();
    for _ in 0..2 {
        let s = plant.next(&PlantSays::Next);
        controller_step(&mut cycle, &mut model, shape, &[s], false).unwrap();
    }
    let mut s = plant.next(&PlantSays::Next);
    s.flags |= loop_core::wire::FLAG_TRIAL_END;
    let mut latest = None;
    cycle.offer(&mut latest, s);
    assert!(latest.is_none(), "refused at the door");
    assert_eq!(cycle.rejects().flags_disagree, 1);
    assert_eq!(
        cycle.step(&s, || true),
        Step::Compute {
            index: 2,
            end: false,
            first: false
        }
    );
}

/// A plant that jumps to a far trial and seq: the skip ledger counts the
/// ticks in between at once and lists no more than its room, instead of
/// walking them one by one (which, in a run until stopped, never ends).
#[test]
fn a_wild_seq_jump_is_counted_at_once() {
    let shape = RunShape {
        ticks_per_trial: TICKS,
        trials: 0,
    };
    let mut cycle = ControllerCycle::new(shape, true, 1);
    let mut plant = FakePlant::new();
    let mut model = ControllerModel::default();
    for _ in 0..2 {
        let s = plant.next(&PlantSays::Next);
        controller_step(&mut cycle, &mut model, shape, &[s], false).unwrap();
    }
    let far = StateKind::Tick {
        trial: u32::MAX - 1,
        index: 3,
        start: false,
        end: false,
    };
    let s = state(far, u64::MAX / 2, StateTimes::all(0), [0.0; 3], [0.0; 3], 0);
    let mut latest = None;
    cycle.offer(&mut latest, s);
    let k = cycle.skips();
    let expected = u64::from(u32::MAX - 2) * u64::from(TICKS) + 3 - 2;
    assert_eq!(k.count, expected, "every tick in between is counted");
    assert!(k.truncated && k.ticks.len() == loop_core::miss_fallback::MAX_RECORDED_TICKS);
}

/// `.ci/run` runs these properties a second time with integer overflow
/// checks on in the core's packages, and sets `CYCLE_PROPERTIES_CHECKED`
/// to say so: then an overflow here must panic, or the run checks nothing
/// more than the first.
#[test]
fn overflow_panics_when_the_run_asks_for_overflow_checks() {
    if std::env::var_os("CYCLE_PROPERTIES_CHECKED").is_none() {
        eprintln!("not asked for (CYCLE_PROPERTIES_CHECKED unset): overflow checks not required");
        return;
    }
    let max = std::hint::black_box(u32::MAX);
    let wrapped = std::panic::catch_unwind(|| max + std::hint::black_box(1));
    assert!(
        wrapped.is_err(),
        "u32::MAX + 1 gave {wrapped:?}: this build has no overflow checks"
    );
}
