//! What both sides' forwarding threads share: the per-seq stamp table one
//! thread writes and the other reads ([`crate::seq_stamps`]), the stream counters with their
//! allocation figures, the real-time set-up of a forwarding thread, and
//! the publishers and subscribers with the loop's QoS.

pub use crate::seq_stamps::SeqStamps;
use crate::BridgeError;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::service::port_factory::{event as ev, publish_subscribe as ps};
use loop_core::Config;
use loop_platform::alloc_count::{self, AllocStats, ArmedScope, RtAllocScope};
use loop_platform::health::{HealthThread, Heartbeat, StatusOut};
use loop_stats::bridge_report::{BridgeReport, InjectedFate, StreamReport};
use loop_stats::LatencyHistogram;
use loop_transport::Svc;
use std::sync::Arc;
use std::time::Duration;
use zenoh::bytes::ZBytes;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::Wait;
use zenoh_buffers::{ZBuf, ZSliceBuffer};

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

/// Samples a stream forwards before its steady state, which
/// [`StreamReport::steady_system_allocations`] counts from: the first puts
/// and receives fill zenoh's and iceoryx2's caches.
pub const WARM_UP_SAMPLES: u64 = 100;

/// The counters of one stream. From [`StreamCount::new`] on, the
/// forwarding thread allocates from a real-time pool of its own (as the
/// loop's real-time threads do: iceoryx2's small blocks per sample come
/// from there, never from the system) and every allocation is counted.
pub struct StreamCount {
    report: StreamReport,
    /// The pool and the counting, or the counting alone when every pool is
    /// held (the report's `pool` says which).
    _scope: Result<RtAllocScope, ArmedScope>,
    start: AllocStats,
    system_start: u64,
    /// Allocations, and system allocations, when the steady state began.
    warm: (u64, u64),
}

impl StreamCount {
    /// Starts counting `stream` in `direction` on the calling thread.
    pub fn new(stream: &str, direction: &str) -> Self {
        let scope = RtAllocScope::enter().map_err(|_| ArmedScope::new());
        StreamCount {
            report: StreamReport {
                stream: stream.into(),
                direction: direction.into(),
                pool: scope.is_ok(),
                ..Default::default()
            },
            _scope: scope,
            start: alloc_count::thread_stats(),
            system_start: alloc_count::thread_system_count(),
            warm: (0, 0),
        }
    }

    /// Allocations on this thread since counting began that reached the
    /// system allocator.
    fn system_count(&self) -> u64 {
        alloc_count::thread_system_count() - self.system_start
    }

    /// One sample forwarded.
    pub fn forwarded(&mut self) {
        self.report.forwarded += 1;
        if self.report.forwarded == WARM_UP_SAMPLES {
            let all = alloc_count::thread_stats().count - self.start.count;
            self.warm = (all, self.system_count());
        }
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
        let now = alloc_count::thread_stats();
        let system = self.system_count();
        let mut r = self.report;
        r.allocations = now.count - self.start.count;
        r.allocation_bytes = now.bytes - self.start.bytes;
        r.allocations_per_sample = r.allocations as f64 / r.forwarded.max(1) as f64;
        r.system_allocations = system;
        if r.forwarded > WARM_UP_SAMPLES {
            r.steady_samples = r.forwarded - WARM_UP_SAMPLES;
            r.steady_allocations = r.allocations - self.warm.0;
            r.steady_system_allocations = system - self.warm.1;
        }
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

/// One sample's bytes in a buffer zenoh shares by reference count.
#[derive(Debug)]
struct PayloadBuffer(Vec<u8>);

impl ZSliceBuffer for PayloadBuffer {
    fn as_slice(&self) -> &[u8] {
        &self.0
    }
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

/// Buffers a stream hands zenoh its payloads in, each used again once
/// zenoh has let go of it. zenoh takes a payload as a reference-counted
/// buffer; a unicast put writes it into the link's batch before it
/// returns and drops its reference, so in steady state one buffer serves
/// every sample and a put allocates nothing. A buffer zenoh still holds
/// (a sample queued for a local subscriber) is skipped; only when it holds
/// every one is another made, and [`PayloadPool::grown`] counts those.
#[derive(Debug)]
pub struct PayloadPool {
    buffers: Vec<Arc<PayloadBuffer>>,
    next: usize,
    grown: u64,
}

/// Buffers a pool starts with.
pub const POOL_BUFFERS: usize = 4;

impl PayloadPool {
    /// [`POOL_BUFFERS`] buffers of `len` bytes, allocated here.
    pub fn new(len: usize) -> Self {
        let buffers = (0..POOL_BUFFERS)
            .map(|_| Arc::new(PayloadBuffer(Vec::with_capacity(len))))
            .collect();
        PayloadPool {
            buffers,
            next: 0,
            grown: 0,
        }
    }

    /// `bytes` in a buffer zenoh holds no reference to: no allocation
    /// unless zenoh holds every buffer, or `bytes` outgrew them.
    pub fn payload(&mut self, bytes: &[u8]) -> ZBytes {
        let count = self.buffers.len();
        for k in 0..count {
            let i = (self.next + k) % count;
            if let Some(b) = Arc::get_mut(&mut self.buffers[i]) {
                b.0.clear();
                b.0.extend_from_slice(bytes);
                self.next = (i + 1) % count;
                return ZBytes::from(ZBuf::from(Arc::clone(&self.buffers[i])));
            }
        }
        self.grown += 1;
        let b = Arc::new(PayloadBuffer(bytes.to_vec()));
        self.buffers.push(Arc::clone(&b));
        ZBytes::from(ZBuf::from(b))
    }

    /// Buffers made after [`PayloadPool::new`] because zenoh held all.
    pub fn grown(&self) -> u64 {
        self.grown
    }
}

/// Puts one sample's bytes through `pool`'s buffers.
pub fn put(p: &Publisher<'_>, pool: &mut PayloadPool, bytes: &[u8]) -> Result<(), zenoh::Error> {
    p.put(pool.payload(bytes)).wait()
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
    (buf, alive): (&mut [u8], &Heartbeat),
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
    let mut pool = PayloadPool::new(buf.len());
    let mut count = StreamCount::new(names.name, "to-zenoh");
    while !loop_platform::signals::stop_requested() {
        alive.beat();
        let _ = listener.timed_wait(|_| {}, POLL);
        while let Some(sample) = sub.receive().map_err(BridgeError::iox(names.receive))? {
            let value: T = *sample;
            drop(sample);
            encode(&value, buf);
            put(&publisher, &mut pool, buf).map_err(BridgeError::zenoh(names.put))?;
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

/// A running forwarding thread, and the heartbeat it bumps once per pass
/// of its loop (at least every [`POLL`], samples or not).
pub struct Thread {
    handle: std::thread::JoinHandle<Result<Forwarded, crate::BridgeError>>,
    heartbeat: Heartbeat,
}

/// Starts a real-time forwarding thread: it sets itself up as `[bridge]`
/// asks, then runs `f` with its set-up lines and its heartbeat.
pub fn spawn(
    cfg: &Config,
    name: &'static str,
    f: impl FnOnce(Vec<String>, Heartbeat) -> Result<Forwarded, crate::BridgeError> + Send + 'static,
) -> Result<Thread, crate::BridgeError> {
    let (b, lock_memory) = (cfg.bridge.clone(), cfg.rt.lock_memory);
    let heartbeat = Heartbeat::default();
    let beats = heartbeat.clone();
    let handle = std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            loop_platform::rt::prefault_stack();
            f(realtime_thread(&b, lock_memory, name), beats)
        })
        .map_err(|e| crate::BridgeError::Other(format!("starting the {name} thread: {e}")))?;
    Ok(Thread { handle, heartbeat })
}

/// Waits for a forwarding thread; its panic is an error.
pub fn join(t: Thread) -> Result<Forwarded, crate::BridgeError> {
    t.handle
        .join()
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

/// Tells systemd the side is up (`READY=1`), keeps its watchdog fed while
/// both real-time threads go round their loops, waits for the stop, joins
/// `threads` and puts their real-time set-ups and stream counts into
/// `report`; hands back the state's and the torque's forwarding for what
/// only one side reports.
pub fn finish_side(
    cfg: &Config,
    threads: SideThreads,
    report: &mut BridgeReport,
) -> Result<(Forwarded, Forwarded), BridgeError> {
    let side = match report.side {
        loop_stats::bridge_report::BridgeSide::PlantSide => "plant side",
        loop_stats::bridge_report::BridgeSide::ControllerSide => "controller side",
    };
    let up = format!("{side} forwarding {}", report.state_key);
    let mut status = Some(up);
    let health = HealthThread::spawn(
        "bridge-health",
        loop_platform::cpus::housekeeping(&cfg.rt),
        vec![
            threads.state.heartbeat.clone(),
            threads.torque.heartbeat.clone(),
        ],
        loop_platform::health::notify_ready("loop-bridge"),
        loop_platform::sdnotify::watchdog_interval(),
        StatusOut::Stderr("loop-bridge: "),
        move || status.take(),
    )
    .map_err(|e| BridgeError::Other(format!("starting the health thread: {e}")))?;
    crate::wait_for_stop();
    let joined = (join(threads.state), join(threads.torque));
    health.stop();
    let (mut state, mut torque) = (joined.0?, joined.1?);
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
pub(crate) mod tests {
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

    /// Two zenoh peers on loopback TCP.
    pub(crate) fn peers() -> (zenoh::Session, zenoh::Session) {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let peer = |endpoints: &str, value: String| {
            let mut c = zenoh::Config::default();
            for (k, v) in [
                ("mode", "\"peer\"".to_string()),
                ("scouting/multicast/enabled", "false".into()),
                ("scouting/gossip/enabled", "false".into()),
                (endpoints, value),
            ] {
                c.insert_json5(k, &v).unwrap();
            }
            zenoh::open(c).wait().unwrap()
        };
        let a = peer("listen/endpoints", format!("[\"tcp/127.0.0.1:{port}\"]"));
        let b = peer("connect/endpoints", format!("[\"tcp/127.0.0.1:{port}\"]"));
        (a, b)
    }

    /// Puts `samples` samples of 200 bytes through the loop's publisher
    /// with `put_one` and receives them on the other peer's loop
    /// subscriber, each side counting as a forwarding thread does; both
    /// streams' reports, the sender's first.
    fn through_zenoh(
        samples: u64,
        put_one: fn(&Publisher<'_>, &mut PayloadPool, &[u8]) -> Result<(), zenoh::Error>,
    ) -> (StreamReport, StreamReport, u64) {
        let (a, b) = peers();
        let key = format!("bridge-test/{}/alloc", std::process::id());
        let sub = loop_subscriber(&b, &key).unwrap();
        let receiver = std::thread::spawn(move || {
            let mut count = StreamCount::new("test", "from-zenoh");
            let mut last = 0u64;
            while let Ok(Some(sample)) = sub.recv_timeout(Duration::from_secs(3)) {
                let bytes = sample.payload().to_bytes();
                let seq = u64::from_le_bytes(bytes[..8].try_into().unwrap());
                assert!(seq > last, "in order: {seq} after {last}");
                last = seq;
                count.forwarded();
                if seq == samples {
                    break;
                }
            }
            count.finish()
        });
        let publisher = loop_publisher(&a, &key).unwrap();
        let mut buf = [7u8; 200];
        let mut pool = PayloadPool::new(buf.len());
        // zenoh drops samples until the route to the subscriber exists.
        std::thread::sleep(Duration::from_millis(500));
        let mut count = StreamCount::new("test", "to-zenoh");
        for seq in 1..=samples {
            buf[..8].copy_from_slice(&seq.to_le_bytes());
            put_one(&publisher, &mut pool, &buf).unwrap();
            count.forwarded();
            // Paced, so that the subscriber's ring of 16 never overflows.
            std::thread::sleep(Duration::from_micros(200));
        }
        let sent = count.finish();
        (sent, receiver.join().unwrap(), pool.grown())
    }

    #[test]
    fn forwarding_through_zenoh_reaches_the_system_allocator_zero_times_per_sample() {
        let (sent, received, grown) = through_zenoh(3000, put);
        for s in [&sent, &received] {
            assert!(s.pool && s.steady_samples >= 2000, "{s:?}");
            assert_eq!(s.steady_system_allocations, 0, "{s:?}");
        }
        // The payload buffers are reused: what the sender still allocates
        // is zenoh's, now and then (from 14 to 258 in 2900 samples here),
        // not per sample; the pool serves it.
        assert!(
            sent.steady_allocations * 5 < sent.steady_samples,
            "{sent:?}"
        );
        assert_eq!(grown, 0, "one buffer was free for every put");
        // A payload copied into a new buffer each time (`Publisher::put`
        // of a byte slice) allocates twice per sample.
        fn put_copied(
            p: &Publisher<'_>,
            _: &mut PayloadPool,
            b: &[u8],
        ) -> Result<(), zenoh::Error> {
            p.put(b.to_vec()).wait()
        }
        let (copied, _, _) = through_zenoh(500, put_copied);
        assert!(copied.steady_allocations >= 2 * 400, "{copied:?}");
        // With every pool held elsewhere, what zenoh's receive allocates
        // reaches the system allocator, and the report says so.
        let hold = std::sync::mpsc::channel();
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let release_rx = std::sync::Arc::new(std::sync::Mutex::new(release_rx));
        let holders: Vec<_> = (0..loop_platform::rt_pool::MAX_POOLS)
            .map(|_| {
                let (held, release) = (hold.0.clone(), release_rx.clone());
                std::thread::spawn(move || {
                    let pool = loop_platform::rt_pool::install();
                    held.send(pool.is_ok()).unwrap();
                    let _ = release.lock().unwrap().recv();
                })
            })
            .collect();
        assert!((0..holders.len()).all(|_| hold.1.recv().unwrap()));
        let (_, unpooled, _) = through_zenoh(500, put);
        for _ in &holders {
            release_tx.send(()).unwrap();
        }
        holders.into_iter().for_each(|h| h.join().unwrap());
        assert!(!unpooled.pool, "{unpooled:?}");
        assert!(unpooled.steady_system_allocations > 0, "{unpooled:?}");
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
