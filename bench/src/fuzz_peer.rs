//! `bench fuzz-peer`: a peer built against the wire contract, with bugs.
//!
//! It speaks the loop's protocol from the other side of a real `plant` or
//! `controller` process, on the same services, and mixes sane samples
//! (so that the loop makes progress and every state of its cycle is
//! reached) with wrong ones: undefined flag bits, contradicting flags,
//! trials 0, past the run and `u32::MAX`, indices past the trial's end,
//! NaN and ±Inf in every float, answers for old, future and duplicate
//! seqs, the wrong trial, late answers, READY for any trial, the peer
//! leaving, at 1 kHz and in bursts. The same seed sends the same sequence.
//!
//! It counts what it sent by the cause the process under test must book
//! it under ([`RejectCounts`]), so a test compares the two reports. At the
//! end it leaves as a sane peer would (a shutdown sample).

use anyhow::{Context, Result};
use loop_core::protocol::{
    self, RejectCounts, ReplyKind, ReplyTimes, RunShape, StateKind, StateTimes, KNOWN_FLAGS,
};
use loop_core::wire::{JointState, TorqueCommand, FLAG_HOLD, FLAG_READY, FLAG_TRIAL_END};
use loop_core::wire::{FLAG_SHUTDOWN, FLAG_TRIAL_START};
use loop_core::Config;
use loop_platform::cli::ConfigArgs;
use loop_transport::{self as ipc, ControllerPorts, LoopServices, PlantPorts};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Which side the fuzzing peer plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FuzzRole {
    /// Play the plant: publish states to a real controller.
    Plant,
    /// Play the controller: answer a real plant.
    Controller,
}

/// `bench fuzz-peer` arguments.
#[derive(clap::Args, Debug)]
pub struct FuzzPeerArgs {
    /// The side to play.
    #[arg(long, value_enum)]
    pub role: FuzzRole,
    /// Seed of the sequence (the same seed sends the same samples).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// How long to fuzz.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Share of samples that are wrong, 0 to 1.
    #[arg(long, default_value_t = 0.35)]
    pub wrong: f64,
    /// Write the summary (JSON) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The loop's configuration (prefix, shape), as the process under test has it.
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// What the fuzzing peer sent and saw.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FuzzSummary {
    /// The side it played.
    pub role: Option<FuzzRole>,
    /// Its seed.
    pub seed: u64,
    /// Samples sent, of every kind.
    pub sent: u64,
    /// Sane samples among them.
    pub sane: u64,
    /// Samples the process under test must refuse, by the cause it must
    /// book: exact when none were lost on the way.
    pub must_reject: RejectCounts,
    /// Torques that are NaN, infinite or past the limit (the plant books
    /// them as rejected torques when they arrive in time).
    pub bad_torques: u64,
    /// Well-formed but wrong samples: old, repeated or jumping seqs, holds
    /// and ticks out of order, READY for another trial, late answers.
    pub wrong_but_well_formed: u64,
    /// Bursts of several samples at once.
    pub bursts: u64,
    /// Answers to a tick after the first in the same burst (sane or with
    /// a bad torque, all naming the tick's seq and trial). A plant that
    /// reads the burst in time takes the first and meets the rest at its
    /// next tick as late answers; one that reads it after the deadline
    /// books the first as the tick's late answer and the rest as
    /// `duplicate`. So this bounds the plant's `duplicate` count.
    pub repeated_answers: u64,
    /// Samples received from the process under test.
    pub received: u64,
    /// The process under test went away before the end.
    pub peer_gone: bool,
}

/// Runs the fuzzing peer; returns its exit code (0).
pub fn run(a: &FuzzPeerArgs) -> Result<u8> {
    let cfg = crate::cli::load_puma3(&a.config, &[])?;
    anyhow::ensure!(
        (0.0..=1.0).contains(&a.wrong),
        "--wrong {} is not within 0..=1",
        a.wrong
    );
    ipc::init_logging();
    loop_platform::signals::install_stop_handlers().context("signal handlers")?;
    let rng = SplitMix(a.seed);
    let until = Instant::now() + Duration::from_secs_f64(a.seconds.max(0.0));
    let s = FuzzSummary {
        role: Some(a.role),
        seed: a.seed,
        ..FuzzSummary::default()
    };
    let mut f = Session {
        rng,
        wrong: a.wrong,
        until,
        summary: s,
    };
    match a.role {
        FuzzRole::Plant => as_plant(&cfg, &mut f)?,
        FuzzRole::Controller => as_controller(&cfg, &mut f)?,
    }
    let s = f.summary;
    let text = serde_json::to_string_pretty(&s)?;
    match &a.out {
        Some(p) => {
            std::fs::write(p, &text).with_context(|| format!("cannot write {}", p.display()))?
        }
        None => println!("{text}"),
    }
    eprintln!(
        "fuzz-peer ({:?}, seed {}): {} samples sent, {} sane, {} to be refused, {} bad torques, {} received{}",
        a.role,
        a.seed,
        s.sent,
        s.sane,
        s.must_reject.total(),
        s.bad_torques,
        s.received,
        if s.peer_gone { "; the peer left" } else { "" }
    );
    Ok(0)
}

/// One fuzzing run: its generator, its share of wrong samples, its end,
/// and what it has sent so far.
struct Session {
    rng: SplitMix,
    wrong: f64,
    until: Instant,
    summary: FuzzSummary,
}

/// A small, seedable generator (SplitMix64): the same seed, the same run.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }

    fn chance(&mut self, p: f64) -> bool {
        ((self.next() >> 11) as f64 / ((1u64 << 53) as f64)) < p
    }

    fn wild_float(&mut self) -> f64 {
        [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][self.below(3) as usize]
    }

    /// A flag bit the wire does not define.
    fn unknown_bit(&mut self) -> u32 {
        let free: Vec<u32> = (0..32)
            .map(|b| 1u32 << b)
            .filter(|b| b & KNOWN_FLAGS == 0)
            .collect();
        free[self.below(free.len() as u64) as usize]
    }

    /// A trial no sample of `shape` may name.
    fn bad_trial(&mut self, shape: RunShape) -> u32 {
        match (self.below(3), shape.trials) {
            (0, _) => 0,
            (1, n) if n > 0 => n + 1 + self.below(5) as u32,
            _ => u32::MAX,
        }
    }
}

/// The sane plant the fuzzing plant departs from: holds until a READY,
/// then runs that trial tick by tick.
struct FakePlant {
    shape: RunShape,
    seq: u64,
    running: Option<(u32, u32)>,
    last: JointState,
}

impl FakePlant {
    fn next_state(&mut self) -> JointState {
        self.seq += 1;
        let kind = match self.running {
            None => StateKind::Hold { after: None },
            Some((trial, index)) => {
                let n = self.shape.ticks_per_trial;
                self.running = match index + 1 < n {
                    true => Some((trial, index + 1)),
                    false if self.shape.has_trial(trial + 1) => Some((trial + 1, 0)),
                    false => None,
                };
                StateKind::Tick {
                    trial,
                    index,
                    start: index == 0,
                    end: index + 1 == n,
                }
            }
        };
        let q = [0.1, -0.2, 0.3];
        self.last = protocol::state(kind, self.seq, StateTimes::all(now()), q, [0.0; 3], 0);
        self.last
    }

    /// A state the controller must refuse, with the cause it must book.
    fn refused_state(&mut self, rng: &mut SplitMix, s: &mut FuzzSummary) -> JointState {
        self.seq += 1;
        let mut st = self.last;
        st.seq = self.seq;
        match rng.below(5) {
            0 => {
                st.flags |= rng.unknown_bit();
                s.must_reject.unknown_flags += 1;
            }
            1 => {
                // A start flag off tick 0, or a hold carrying trial flags.
                st.flags = match st.flags & FLAG_HOLD {
                    0 if st.index != 0 => st.flags | FLAG_TRIAL_START,
                    0 => st.flags | FLAG_READY,
                    _ => st.flags | FLAG_TRIAL_END,
                };
                s.must_reject.flags_disagree += 1;
            }
            2 => {
                st.flags &= !FLAG_HOLD;
                st.trial = rng.bad_trial(self.shape);
                s.must_reject.trial_out_of_range += 1;
            }
            3 => {
                st.flags &= !FLAG_HOLD;
                st.trial = 1;
                st.index = self.shape.ticks_per_trial + rng.below(1000) as u32;
                s.must_reject.index_past_end += 1;
            }
            _ => {
                let v = rng.wild_float();
                match rng.below(6) as usize {
                    i @ 0..=2 => st.q[i] = v,
                    i => st.qd[i - 3] = v,
                }
                s.must_reject.non_finite_state += 1;
            }
        }
        st
    }

    /// A well-formed but wrong state: the last one again, an old seq, a
    /// seq jump, or a hold in the middle of a trial.
    fn wrong_state(&mut self, rng: &mut SplitMix) -> JointState {
        let mut st = self.last;
        match rng.below(3) {
            0 => {}
            1 => st.seq = self.seq.saturating_sub(1 + rng.below(5)),
            _ => {
                self.seq += 2 + rng.below(30);
                st = protocol::state(
                    StateKind::Hold { after: None },
                    self.seq,
                    StateTimes::all(now()),
                    st.q,
                    st.qd,
                    0,
                );
            }
        }
        st
    }
}

/// How many samples go out at once: mostly one, in 5 % of the periods a
/// burst of 2 to `max` (kept under the receivers' buffer of 8).
fn burst_size(rng: &mut SplitMix, max: u64, s: &mut FuzzSummary) -> u64 {
    if !rng.chance(0.05) {
        return 1;
    }
    s.bursts += 1;
    2 + rng.below(max - 1)
}

fn now() -> u64 {
    loop_platform::clock::now_ns()
}

/// Plays the plant against a real controller.
fn as_plant(cfg: &Config, f: &mut Session) -> Result<()> {
    let (rng, s, wrong, until) = (&mut f.rng, &mut f.summary, f.wrong, f.until);
    let (node, _) = ipc::create_node(&cfg.services, "plant")?;
    let services = LoopServices::create(&node, cfg)?;
    let ports = PlantPorts::new(&services)?;
    let hold = StateKind::Hold { after: None };
    let mut plant = FakePlant {
        shape: cfg.run_shape(),
        seq: 0,
        running: None,
        last: protocol::state(hold, 0, StateTimes::all(now()), [0.0; 3], [0.0; 3], 0),
    };
    let period = Duration::from_nanos(cfg.period_ns());
    let mut next = Instant::now();
    // Give the controller its connect window before the first state.
    std::thread::sleep(Duration::from_millis(200));
    while Instant::now() < until && !loop_platform::signals::stop_requested() {
        let burst = burst_size(rng, 4, s);
        for _ in 0..burst {
            let st = match rng.chance(wrong) {
                false => {
                    s.sane += 1;
                    plant.next_state()
                }
                true if rng.chance(0.6) => plant.refused_state(rng, s),
                true => {
                    s.wrong_but_well_formed += 1;
                    plant.wrong_state(rng)
                }
            };
            ipc::send(&ports.state_pub, &ports.state_notifier, st)?;
            s.sent += 1;
        }
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
        while let Ok(Some(r)) = ports.torque_sub.receive() {
            s.received += 1;
            match ReplyKind::of(&r) {
                ReplyKind::Ready { trial }
                    if plant.running.is_none() && plant.shape.has_trial(trial) =>
                {
                    plant.running = Some((trial, 0));
                }
                ReplyKind::Shutdown => s.peer_gone = true,
                _ => {}
            }
        }
        if s.peer_gone {
            break;
        }
    }
    plant.seq += 1;
    let bye = protocol::state(
        StateKind::Shutdown,
        plant.seq,
        StateTimes::all(now()),
        [0.0; 3],
        [0.0; 3],
        0,
    );
    ipc::send(&ports.state_pub, &ports.state_notifier, bye)?;
    s.sent += 1;
    std::thread::sleep(Duration::from_millis(50));
    Ok(())
}

/// Plays the controller against a real plant.
fn as_controller(cfg: &Config, f: &mut Session) -> Result<()> {
    let (rng, s, wrong, until) = (&mut f.rng, &mut f.summary, f.wrong, f.until);
    let (node, _) = ipc::create_node(&cfg.services, "controller")?;
    let services = LoopServices::open(&node, cfg, Duration::from_secs(10), true)?;
    let ports = ControllerPorts::new(&services, &cfg.services.prefix)?;
    let shape = cfg.run_shape();
    let limit = cfg.plant.torque_limit.array();
    let mut next_trial = 1u32;
    let mut last_seen = Instant::now();
    while Instant::now() < until && !loop_platform::signals::stop_requested() {
        let mut newest: Option<JointState> = None;
        while let Ok(Some(st)) = ports.state_sub.receive() {
            s.received += 1;
            newest = Some(*st);
        }
        let Some(st) = newest else {
            if last_seen.elapsed() > Duration::from_secs(2) {
                s.peer_gone = true;
                break;
            }
            std::thread::sleep(Duration::from_micros(100));
            continue;
        };
        last_seen = Instant::now();
        if StateKind::of(&st).is_final() {
            s.peer_gone = true;
            break;
        }
        let burst = burst_size(rng, 3, s);
        let mut answers_to_the_tick = 0u64;
        for _ in 0..burst {
            let r = match rng.chance(wrong) {
                false => {
                    s.sane += 1;
                    sane_answer(&st, &mut next_trial)
                }
                true => wrong_answer(&st, shape, limit, rng, s),
            };
            answers_to_the_tick += u64::from(answers_tick(&r, &st, shape));
            ipc::send(&ports.torque_pub, &ports.torque_notifier, r)?;
            s.sent += 1;
        }
        s.repeated_answers += answers_to_the_tick.saturating_sub(1);
    }
    let t = now();
    let bye = protocol::reply(ReplyKind::Shutdown, 0, [0.0; 3], ReplyTimes::all(t));
    ipc::send(&ports.torque_pub, &ports.torque_notifier, bye)?;
    s.sent += 1;
    std::thread::sleep(Duration::from_millis(50));
    Ok(())
}

/// True when `r` is a torque the plant admits as an answer to tick `st`:
/// it names the tick's seq and trial (its torque may still be bad).
fn answers_tick(r: &TorqueCommand, st: &JointState, shape: RunShape) -> bool {
    let is_tick = matches!(StateKind::of(st), StateKind::Tick { .. });
    let names_it = matches!(ReplyKind::admit(r, shape),
        Ok(ReplyKind::Torque { seq, trial }) if seq == st.seq && trial == st.trial);
    is_tick && names_it
}

/// What a sane controller answers: READY to a hold, a zero torque to a tick.
fn sane_answer(st: &JointState, next_trial: &mut u32) -> TorqueCommand {
    let t = now();
    match StateKind::of(st) {
        StateKind::Tick { trial, end, .. } => {
            if end {
                *next_trial = trial + 1;
            }
            let kind = ReplyKind::Torque { seq: st.seq, trial };
            protocol::reply(kind, st.seq, [0.0; 3], ReplyTimes::all(t))
        }
        _ => protocol::reply(
            ReplyKind::Ready { trial: *next_trial },
            st.seq,
            [0.0; 3],
            ReplyTimes::all(t),
        ),
    }
}

/// A wrong answer to `st`, booked in `s` under the cause the plant must use.
fn wrong_answer(
    st: &JointState,
    shape: RunShape,
    limit: [f64; 3],
    rng: &mut SplitMix,
    s: &mut FuzzSummary,
) -> TorqueCommand {
    let t = now();
    let torque = ReplyKind::Torque {
        seq: st.seq,
        trial: st.trial,
    };
    let mut r = protocol::reply(torque, st.seq, [0.0; 3], ReplyTimes::all(t));
    let holding = st.flags & FLAG_HOLD != 0;
    match rng.below(8) {
        0 => {
            r.flags |= rng.unknown_bit();
            s.must_reject.unknown_flags += 1;
        }
        1 => {
            r.flags |= FLAG_READY | FLAG_TRIAL_END;
            s.must_reject.flags_disagree += 1;
        }
        2 => {
            r.flags = FLAG_READY;
            r.trial = rng.bad_trial(shape);
            s.must_reject.trial_out_of_range += 1;
        }
        // To a hold, torques are ignored whatever they say: count them as
        // wrong but well formed.
        3 | 4 if holding => s.wrong_but_well_formed += 1,
        3 => {
            r.trial = st.trial.wrapping_add(1);
            s.must_reject.wrong_trial += 1;
        }
        4 => {
            r.seq = st.seq + 1 + rng.below(100);
            s.must_reject.future_seq += 1;
        }
        5 if !holding => {
            let i = rng.below(3) as usize;
            r.tau[i] = match rng.chance(0.5) {
                true => rng.wild_float(),
                false => limit[i] * (1.5 + rng.below(10) as f64),
            };
            s.bad_torques += 1;
        }
        6 => {
            // An old seq, or READY for another trial: well formed, wrong.
            r.seq = st.seq.saturating_sub(1 + rng.below(10));
            if rng.chance(0.5) {
                r = protocol::reply(
                    ReplyKind::Ready {
                        trial: 1 + rng.below(3) as u32,
                    },
                    st.seq,
                    [0.0; 3],
                    ReplyTimes::all(t),
                );
            }
            s.wrong_but_well_formed += 1;
        }
        _ => {
            // The peer leaves for a moment (and comes back with the next answer).
            r.flags = FLAG_SHUTDOWN;
            s.wrong_but_well_formed += 1;
        }
    }
    r
}
