//! What both sides' forwarding threads share: the per-seq stamp table one
//! thread writes and the other reads ([`crate::seq_stamps`]), the stream counters with their
//! allocation figures, the real-time set-up of a forwarding thread, and
//! the publishers and subscribers with the loop's QoS.

pub use crate::seq_stamps::SeqStamps;
use crate::BridgeError;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::service::port_factory::{event as ev, publish_subscribe as ps};
use loop_core::Config;
use loop_platform::alloc_count::ArmedScope;
use loop_stats::bridge_report::{BridgeReport, InjectedFate, StreamReport};
use loop_stats::LatencyHistogram;
use loop_transport::Svc;
use std::time::Duration;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::Wait;

/// How long a forwarding thread blocks before it looks at the stop flag.
pub const POLL: Duration = Duration::from_millis(100);

/// Packs a tick (trial, index) into one word.
pub fn pack_tick(trial: u32, index: u32) -> u64 {
    (u64::from(trial) << 32) | u64::from(index)
}

/// The inverse of [`pack_tick`].
pub fn unpack_tick(w: u64) -> (u32, u32) {
    ((w >> 32) as u32, w as u32)
}

/// The counters of one stream; allocations are counted on the forwarding
/// thread from [`StreamCount::new`] on (with the counting allocator).
pub struct StreamCount {
    report: StreamReport,
    armed: ArmedScope,
}

impl StreamCount {
    /// Starts counting `stream` in `direction` on the calling thread.
    pub fn new(stream: &str, direction: &str) -> Self {
        StreamCount {
            report: StreamReport {
                stream: stream.into(),
                direction: direction.into(),
                ..Default::default()
            },
            armed: ArmedScope::new(),
        }
    }

    /// One sample forwarded.
    pub fn forwarded(&mut self) {
        self.report.forwarded += 1;
    }

    /// One sample of the wrong length.
    pub fn undecodable(&mut self) {
        self.report.undecodable += 1;
    }

    /// One sample dropped by the injected loss.
    pub fn dropped(&mut self) {
        self.report.dropped_by_injection += 1;
    }

    /// The stream's report, with its allocations so far.
    pub fn finish(self) -> StreamReport {
        let s = self.armed.stats();
        let mut r = self.report;
        r.allocations = s.count;
        r.allocation_bytes = s.bytes;
        r.allocations_per_sample = s.count as f64 / r.forwarded.max(1) as f64;
        r
    }
}

/// Pins the calling forwarding thread and raises it to SCHED_FIFO as
/// `[bridge]` asks, and locks the process's memory as the loop's processes
/// do (`rt.lock-memory`: a page fault on a forwarding thread is a late
/// sample); one line per request, for the report.
pub fn realtime_thread(
    b: &loop_core::config::BridgeConfig,
    lock_memory: bool,
    name: &str,
) -> Vec<String> {
    let req = loop_platform::rt::RtRequest {
        cpu: usize::try_from(b.cpu).ok(),
        fifo_priority: (b.priority > 0).then_some(b.priority),
        lock_memory,
        dma_latency: false,
        strict: false,
    };
    match loop_platform::rt::apply(&req) {
        Ok(g) => g
            .report
            .lines()
            .into_iter()
            .map(|l| format!("{name}: {l}"))
            .collect(),
        Err(e) => vec![format!("{name}: {e}")],
    }
}

/// A publisher of loop samples: express (no batching), real-time priority,
/// and dropped rather than queued when the link is congested (a late sample
/// is a miss either way; a queue would make every later one late too).
pub fn loop_publisher(
    session: &zenoh::Session,
    key: &str,
) -> Result<Publisher<'static>, zenoh::Error> {
    session
        .declare_publisher(key.to_string())
        .express(true)
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Drop)
        .wait()
}

/// A subscriber whose samples wait in a small ring (oldest dropped), so
/// zenoh's receiving task never waits for a forwarding thread.
pub fn loop_subscriber(
    session: &zenoh::Session,
    key: &str,
) -> Result<Subscriber<RingChannelHandler<Sample>>, zenoh::Error> {
    session
        .declare_subscriber(key.to_string())
        .with(RingChannel::new(16))
        .wait()
}

/// Puts one sample's bytes (zenoh takes the buffer: one allocation).
pub fn put(p: &Publisher<'_>, bytes: &[u8]) -> Result<(), zenoh::Error> {
    p.put(bytes.to_vec()).wait()
}

/// What a stream out to the network names its failures with.
#[derive(Debug, Clone, Copy)]
pub struct OutStream {
    /// The stream, as its counts name it (`state`, `torque`).
    pub name: &'static str,
    /// Creating its iceoryx2 subscriber.
    pub subscriber: &'static str,
    /// Creating its iceoryx2 listener.
    pub listener: &'static str,
    /// Declaring its zenoh publisher.
    pub publisher: &'static str,
    /// Receiving one sample.
    pub receive: &'static str,
    /// Putting one sample.
    pub put: &'static str,
}

/// One loop stream out to the network, until a stop is asked: each sample
/// of the iceoryx2 service `samples` (woken by its event `wake`) is copied
/// out, written into `buf` by `encode` and put to `key`.
pub fn loop_stream_out<T: Copy + std::fmt::Debug + ZeroCopySend + 'static>(
    (samples, wake): (&ps::PortFactory<Svc, T, ()>, &ev::PortFactory<Svc>),
    session: &zenoh::Session,
    key: &str,
    names: OutStream,
    buf: &mut [u8],
    mut encode: impl FnMut(&T, &mut [u8]),
) -> Result<Forwarded, BridgeError> {
    let sub = samples
        .subscriber_builder()
        .buffer_size(8)
        .create()
        .map_err(BridgeError::iox(names.subscriber))?;
    let listener = wake
        .listener_builder()
        .create()
        .map_err(BridgeError::iox(names.listener))?;
    let publisher = loop_publisher(session, key).map_err(BridgeError::zenoh(names.publisher))?;
    let mut count = StreamCount::new(names.name, "to-zenoh");
    while !loop_platform::signals::stop_requested() {
        let _ = listener.timed_wait(|_| {}, POLL);
        while let Some(sample) = sub.receive().map_err(BridgeError::iox(names.receive))? {
            let value: T = *sample;
            drop(sample);
            encode(&value, buf);
            put(&publisher, buf).map_err(BridgeError::zenoh(names.put))?;
            count.forwarded();
        }
    }
    Ok(Forwarded {
        stream: count.finish(),
        rt: Vec::new(),
        round_trip: None,
        fates: (Vec::new(), false),
    })
}

/// What a forwarding thread hands back.
pub struct Forwarded {
    /// The stream's counts.
    pub stream: StreamReport,
    /// The thread's real-time set-up.
    pub rt: Vec<String>,
    /// Round trips it measured (plant side's torques).
    pub round_trip: Option<LatencyHistogram>,
    /// The fates it injected, and whether more happened than it lists.
    pub fates: (Vec<InjectedFate>, bool),
}

/// A running forwarding thread.
pub type Thread = std::thread::JoinHandle<Result<Forwarded, crate::BridgeError>>;

/// Starts a real-time forwarding thread: it sets itself up as `[bridge]`
/// asks, then runs `f` with its set-up lines.
pub fn spawn(
    cfg: &Config,
    name: &'static str,
    f: impl FnOnce(Vec<String>) -> Result<Forwarded, crate::BridgeError> + Send + 'static,
) -> Result<Thread, crate::BridgeError> {
    let (b, lock_memory) = (cfg.bridge.clone(), cfg.rt.lock_memory);
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            loop_platform::rt::prefault_stack();
            f(realtime_thread(&b, lock_memory, name))
        })
        .map_err(|e| crate::BridgeError::Other(format!("starting the {name} thread: {e}")))
}

/// Waits for a forwarding thread; its panic is an error.
pub fn join(t: Thread) -> Result<Forwarded, crate::BridgeError> {
    t.join()
        .map_err(|_| crate::BridgeError::Other("a forwarding thread panicked".into()))?
}

/// A side's three forwarding threads: the state's and the torque's (real-time)
/// and the telemetry's.
pub struct SideThreads {
    /// States, out (plant side) or in (controller side).
    pub state: Thread,
    /// Torques, in (plant side) or out (controller side).
    pub torque: Thread,
    /// Telemetry, at normal priority: it is not on the loop's path.
    pub telemetry: std::thread::JoinHandle<Result<StreamReport, BridgeError>>,
}

/// Starts the telemetry thread `name` at normal priority.
pub fn spawn_telemetry(
    name: &str,
    f: impl FnOnce() -> Result<StreamReport, BridgeError> + Send + 'static,
) -> Result<std::thread::JoinHandle<Result<StreamReport, BridgeError>>, BridgeError> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(f)
        .map_err(|e| BridgeError::Other(format!("starting the telemetry thread: {e}")))
}

/// Waits for the stop, joins `threads` and puts their real-time set-ups
/// and stream counts into `report`; hands back the state's and the
/// torque's forwarding for what only one side reports.
pub fn finish_side(
    threads: SideThreads,
    report: &mut BridgeReport,
) -> Result<(Forwarded, Forwarded), BridgeError> {
    crate::wait_for_stop();
    let (mut state, mut torque) = (join(threads.state)?, join(threads.torque)?);
    let telemetry = threads
        .telemetry
        .join()
        .map_err(|_| BridgeError::Other("the telemetry thread panicked".into()))??;
    report.rt = [
        std::mem::take(&mut state.rt),
        std::mem::take(&mut torque.rt),
    ]
    .concat();
    report.streams = vec![state.stream.clone(), torque.stream.clone(), telemetry];
    Ok((state, torque))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seq_stamps::SLOTS;

    #[test]
    fn a_slot_answers_only_for_its_own_seq() {
        let t: SeqStamps = SeqStamps::default();
        t.put(5, 10, pack_tick(3, 2999));
        assert_eq!(
            t.get(5).map(|(a, b)| (a, unpack_tick(b))),
            Some((10, (3, 2999)))
        );
        assert_eq!(t.get(5 + SLOTS as u64), None, "same slot, other seq");
        t.put(5 + SLOTS as u64, 11, 0);
        assert_eq!(t.get(5), None, "overwritten");
        assert_eq!(t.get(0), None, "never written");
    }

    #[test]
    fn a_forwarding_thread_locks_memory_as_the_loop_does() {
        let cfg = loop_core::Config::default();
        assert!(cfg.rt.lock_memory, "the default locks memory");
        // A thread of its own: the pin and the policy stay there.
        let lines = std::thread::spawn(move || {
            realtime_thread(&cfg.bridge, cfg.rt.lock_memory, "test-thread")
        })
        .join()
        .unwrap();
        assert!(
            lines.iter().any(|l| l.contains("mlockall")),
            "no mlockall requested: {lines:?}"
        );
    }
}
