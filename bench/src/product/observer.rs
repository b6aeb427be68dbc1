//! The bench's observer: an extra subscriber on both streams that records
//! every sample (MCAP and/or CSV, [`crate::product::recording`]) and keeps the first
//! and last trial for the plots.
//!
//! It can never stall the loop: its subscribers have a bounded buffer with
//! safe overflow (the publisher overwrites the oldest sample and never
//! waits), and every sample lost that way is counted from the seq gaps.

use crate::product::recording::{MissEvent, SampleSink};
use bench_report::observer::ObserverStats;
use ilc::TrialTrace;
use loop_core::protocol::{ReplyKind, StateKind};
use loop_core::wire::{JointState, TorqueCommand};
use loop_transport::{LoopServices, ObserverPorts};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Live figures for the progress line.
#[derive(Debug, Default)]
pub struct Progress {
    /// Trial of the newest state.
    pub trial: AtomicU32,
    /// Plant's miss counter in the newest state.
    pub misses: AtomicU32,
    /// Newest seq seen.
    pub seq: AtomicU64,
    /// The observer's subscribers exist: samples published from now on reach it.
    pub subscribed: AtomicBool,
}

/// What the observer of `N` joints hands back at the end.
pub struct ObserverResult<const N: usize = 3> {
    /// Counters.
    pub stats: ObserverStats,
    /// First trial's states and torques (complete only if nothing was lost in it).
    pub first: TrialTrace<N>,
    /// Last trial's.
    pub last: TrialTrace<N>,
}

/// Runs the observer until `stop` is set, then drains once more; every
/// sample goes to each of `sinks`.
pub fn observe<const N: usize>(
    services: &LoopServices<N>,
    mut sinks: Vec<Box<dyn SampleSink<N> + Send>>,
    last_trial: u32,
    stop: Arc<AtomicBool>,
    progress: Arc<Progress>,
) -> std::io::Result<ObserverResult<N>> {
    let ports = ObserverPorts::new(services).map_err(std::io::Error::other)?;
    progress.subscribed.store(true, Ordering::SeqCst);
    let mut misses_seen = 0u32;
    let mut stats = ObserverStats::default();
    let mut first = TrialTrace {
        trial: 1,
        ..Default::default()
    };
    let mut last = TrialTrace {
        trial: last_trial,
        ..Default::default()
    };
    // torque per seq of the traced trials, filled as torques arrive
    let mut pending_tau: std::collections::BTreeMap<u64, [f64; N]> = Default::default();
    let mut traced_seqs: Vec<(u32, u64)> = Vec::new();
    loop {
        let stopping = stop.load(Ordering::SeqCst);
        while let Ok(Some(s)) = ports.state_sub.receive() {
            let s: JointState<N> = *s;
            if StateKind::of(&s).tick().is_none() {
                continue; // not a trial tick
            }
            stats.states_logged += 1;
            for sink in &mut sinks {
                sink.state(&s)?;
            }
            if s.misses > misses_seen {
                let m = MissEvent {
                    seq: s.seq,
                    trial: s.trial,
                    index: s.index,
                    misses_total: s.misses,
                    new_misses: s.misses - misses_seen,
                    t_publish_ns: s.t_publish_ns,
                };
                misses_seen = s.misses;
                stats.miss_events += 1;
                for sink in &mut sinks {
                    sink.miss(&m)?;
                }
            }
            progress.trial.store(s.trial, Ordering::Relaxed);
            progress.misses.store(s.misses, Ordering::Relaxed);
            progress.seq.store(s.seq, Ordering::Relaxed);
            let trace = if s.trial == 1 {
                Some(&mut first)
            } else if s.trial == last_trial {
                Some(&mut last)
            } else {
                None
            };
            if let Some(trace) = trace {
                if trace.q.len() == s.index as usize {
                    trace.q.push(s.q);
                    trace.qd.push(s.qd);
                    traced_seqs.push((s.trial, s.seq));
                }
            }
        }
        while let Ok(Some(t)) = ports.torque_sub.receive() {
            let t: TorqueCommand<N> = *t;
            if !matches!(ReplyKind::of(&t), ReplyKind::Torque { .. }) {
                continue; // not an answer to a trial tick
            }
            stats.torques_logged += 1;
            for sink in &mut sinks {
                sink.torque(&t)?;
            }
            if t.trial == 1 || t.trial == last_trial {
                pending_tau.insert(t.seq, t.tau);
            }
        }
        if stopping {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    for sink in sinks {
        sink.finish()?;
    }
    for (trial, seq) in traced_seqs {
        let tau = pending_tau.get(&seq).copied().unwrap_or([f64::NAN; N]);
        if trial == 1 {
            first.tau.push(tau);
        } else {
            last.tau.push(tau);
        }
    }
    if last_trial == 1 {
        last = first.clone();
    }
    Ok(ObserverResult { stats, first, last })
}
