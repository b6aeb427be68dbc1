//! `bench pingpong --minimal`: the honest transport floor. Two processes,
//! raw iceoryx2 only: one publish-subscribe and one event service per
//! direction, created with iceoryx2's defaults; each side sends with
//! `loan_uninit` → `write_payload` → `send` → `notify` and waits with
//! `Listener::timed_wait`, then `Subscriber::receive`. None of the project's
//! IPC code (services, ports, waits) is on this path; only the thread's
//! real-time setup is shared, so that both sides run exactly as plant and
//! controller do (core, SCHED_FIFO priority, locked memory, DMA latency).
//!
//! `--minimal-wait` swaps the wait, an ablation inside one program:
//! - `ppoll`: `ppoll` with a timeout on the listener's descriptor, then
//!   `try_wait` (a timeout that arms a kernel timer on every wait);
//! - `ppoll-no-timeout`: the same with no timeout (no deadline at all);
//! - `deadline-timer`: the loop's own wait (`loop_platform::deadline`).

use anyhow::Context;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use loop_core::Config;
use loop_platform::clock::{self, Wake};
use loop_platform::deadline::DeadlineTimer;
use loop_platform::rt::{self, RtRequest};
use loop_stats::{LatencyHistogram, StoredHistogram};
use rustix::event::{poll, PollFd, PollFlags};
use std::process::{Command, Stdio};
use std::time::Duration;

/// Name of the minimal ping-pong's round-trip histogram.
pub const MINIMAL_RTT: &str = "minimal_pingpong_round_trip";

/// The ping: the size of the loop's `JointState` (96 bytes).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("puma_ilc::MinimalPing::v1")]
#[repr(C)]
pub struct MinimalPing {
    /// Round-trip number.
    pub seq: u64,
    /// Padding to the loop's state size.
    pub pad: [u64; 11],
}

/// The pong: the size of the loop's `TorqueCommand` (56 bytes).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("puma_ilc::MinimalPong::v1")]
#[repr(C)]
pub struct MinimalPong {
    /// The ping's round-trip number.
    pub seq: u64,
    /// Padding to the loop's torque size.
    pub pad: [u64; 6],
}

const _: () = assert!(core::mem::size_of::<MinimalPing>() == 96);
const _: () = assert!(core::mem::size_of::<MinimalPong>() == 56);

/// The ping's sequence number that ends the run.
const LAST: u64 = u64::MAX;

/// How the minimal program waits for its peer's notification.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Default)]
pub enum MinimalWait {
    /// `Listener::timed_wait` (the reference; its timeout is rounded to the
    /// scheduler tick).
    #[default]
    TimedWait,
    /// `ppoll` on the listener's descriptor, then `Listener::try_wait`.
    Ppoll,
    /// `ppoll` with no timeout, then `Listener::try_wait` (an ablation: no
    /// deadline at all).
    PpollNoTimeout,
    /// The loop's wait: `ppoll` on the listener and a `timerfd` armed at the
    /// deadline beforehand (`loop_platform::deadline`).
    DeadlineTimer,
}

impl MinimalWait {
    /// Its command-line spelling.
    pub fn name(self) -> &'static str {
        match self {
            MinimalWait::TimedWait => "timed-wait",
            MinimalWait::Ppoll => "ppoll",
            MinimalWait::PpollNoTimeout => "ppoll-no-timeout",
            MinimalWait::DeadlineTimer => "deadline-timer",
        }
    }
}

/// Arguments of the hidden `bench pingpong-minimal-peer`.
#[derive(Debug, Clone, clap::Args)]
pub struct MinimalPeerArgs {
    #[command(flatten)]
    /// Same configuration as the pinger (controller core and priority).
    pub config: loop_platform::cli::ConfigArgs,
    /// Service-name prefix of this ping-pong.
    #[arg(long)]
    pub name: String,
    /// How to wait.
    #[arg(long, value_enum, default_value = "timed-wait")]
    pub minimal_wait: MinimalWait,
    /// Stamp each step into the pong.
    #[arg(long)]
    pub breakdown: bool,
}

/// One direction: a publish-subscribe service and its event service.
struct Direction {
    pubsub_name: ServiceName,
    event_name: ServiceName,
}

fn direction(name: &str, which: &str) -> anyhow::Result<Direction> {
    let s = |suffix: &str| -> anyhow::Result<ServiceName> {
        let n = format!("{name}/{which}/{suffix}");
        ServiceName::new(&n).map_err(|e| anyhow::anyhow!("service name {n}: {e:?}"))
    };
    Ok(Direction {
        pubsub_name: s("data")?,
        event_name: s("event")?,
    })
}

/// Wraps an iceoryx2 error with what was being done.
fn raw<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> anyhow::Error {
    move |e| anyhow::anyhow!("{what}: {e:?}")
}

/// Waits for one notification until `deadline` (CLOCK_MONOTONIC ns).
fn wait(l: &Listener<ipc::Service>, how: MinimalWait, deadline: u64, timer: &mut DeadlineTimer) {
    let now = clock::now_ns();
    if now >= deadline {
        return;
    }
    let fd = loop_platform::sys::listener_fd(l);
    let mut pfd = [PollFd::from_borrowed_fd(fd, PollFlags::IN)];
    let left = rustix::time::Timespec {
        tv_sec: ((deadline - now) / 1_000_000_000) as i64,
        tv_nsec: ((deadline - now) % 1_000_000_000) as _,
    };
    let ready = match how {
        MinimalWait::TimedWait => {
            let _ = l.timed_wait(|_| {}, Duration::from_nanos(deadline - now));
            return;
        }
        MinimalWait::Ppoll => poll(&mut pfd, Some(&left)).is_ok_and(|n| n > 0),
        MinimalWait::PpollNoTimeout => poll(&mut pfd, None).is_ok_and(|n| n > 0),
        MinimalWait::DeadlineTimer => timer.wait_readable(fd) == Wake::Ready,
    };
    if ready {
        let _ = l.try_wait(|_| {});
    }
}

/// The steps of one round trip, timed in place (`--breakdown`), in order.
/// Step 3 runs from the ping's notify returning to the pong's wait
/// returning; step 6 from the pong's write to the ping's wait returning.
pub const STEPS: [&str; 7] = [
    "1 ping loan+write+send",
    "2 ping notify",
    "3 pong woken",
    "4 pong receive",
    "5 pong loan+write",
    "6 pong send+notify,ping woken",
    "7 ping receive",
];

/// Per-step timing of the round trips (one histogram per [`STEPS`] entry).
struct Steps {
    hists: Vec<LatencyHistogram>,
}

impl Steps {
    fn new() -> Self {
        Steps {
            hists: STEPS.iter().map(|_| LatencyHistogram::new()).collect(),
        }
    }

    /// Records one round trip from its eight instants (CLOCK_MONOTONIC ns,
    /// both processes share the clock); a step that overlapped its
    /// predecessor counts as 0.
    fn record(&mut self, t: &[u64; 8]) {
        for (i, h) in self.hists.iter_mut().enumerate() {
            h.record_diff(t[i + 1], t[i]);
        }
    }

    fn stored(&self) -> Vec<StoredHistogram> {
        STEPS
            .iter()
            .zip(&self.hists)
            .map(|(n, h)| StoredHistogram::new(n, h))
            .collect()
    }
}

/// Measures the minimal ping-pong for `duration_s`: this process pings once
/// per period from a thread set up like the plant's, a child pongs from a
/// thread set up like the controller's. Returns publish → answer arrival,
/// and with `breakdown` each step's time (the peer stamps its steps into
/// the pong; the extra clock reads cost about 0.1 µs per round trip).
pub fn measure_minimal(
    cfg: &Config,
    cfg_args: &[String],
    duration_s: f64,
    how: MinimalWait,
    breakdown: bool,
) -> anyhow::Result<(StoredHistogram, Vec<StoredHistogram>)> {
    // iceoryx2 warns that no config file was loaded: its defaults are the point.
    set_log_level_from_env_or(LogLevel::Error);
    let name = format!("puma-ilc-minimal-{}", std::process::id());
    let period = cfg.period_ns();
    let ticks = ((duration_s * 1e9) as u64 / period).max(1);
    let req = RtRequest::from_config(&cfg.rt, true);
    let cfg_args = cfg_args.to_vec();
    // iceoryx2 ports are !Send: everything lives on the ping thread.
    let h = std::thread::Builder::new().name("ping".into()).spawn(
        move || -> anyhow::Result<(LatencyHistogram, Steps)> {
            let node = NodeBuilder::new()
                .create::<ipc::Service>()
                .map_err(raw("iceoryx2 node"))?;
            let (ping, pong) = (direction(&name, "ping")?, direction(&name, "pong")?);
            let ping_ps = node
                .service_builder(&ping.pubsub_name)
                .publish_subscribe::<MinimalPing>()
                .create()
                .map_err(raw("ping service"))?;
            let pong_ps = node
                .service_builder(&pong.pubsub_name)
                .publish_subscribe::<MinimalPong>()
                .create()
                .map_err(raw("pong service"))?;
            let ping_ev = node
                .service_builder(&ping.event_name)
                .event()
                .create()
                .map_err(raw("ping event"))?;
            let pong_ev = node
                .service_builder(&pong.event_name)
                .event()
                .create()
                .map_err(raw("pong event"))?;
            let publisher = ping_ps
                .publisher_builder()
                .create()
                .map_err(raw("publisher"))?;
            let notifier = ping_ev
                .notifier_builder()
                .create()
                .map_err(raw("notifier"))?;
            let subscriber = pong_ps
                .subscriber_builder()
                .create()
                .map_err(raw("subscriber"))?;
            let listener = pong_ev
                .listener_builder()
                .create()
                .map_err(raw("listener"))?;
            let exe = std::env::current_exe()?;
            let mut child = crate::child::tie_to_this_process(&mut Command::new(exe))
                .arg("pingpong-minimal-peer")
                .args(&cfg_args)
                .args(["--name", &name, "--minimal-wait", how.name()])
                .args(breakdown.then_some("--breakdown"))
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .spawn()
                .context("starting the minimal ping-pong's peer")?;
            let start = std::time::Instant::now();
            while pong_ps.dynamic_config().number_of_publishers() == 0
                || ping_ps.dynamic_config().number_of_subscribers() == 0
            {
                if start.elapsed() > Duration::from_secs(20) {
                    let _ = child.kill();
                    anyhow::bail!("the minimal ping-pong's peer did not connect within 20 s");
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            let mut timer = DeadlineTimer::new()?;
            let _guard = rt::apply(&req)?;
            let mut h = LatencyHistogram::new();
            let mut steps = Steps::new();
            let stamp = |on: bool| if on { clock::now_ns() } else { 0 };
            let ticker = clock::Ticker::start(period);
            if how == MinimalWait::DeadlineTimer {
                timer.arm_at(ticker.at(1)); // then after each round trip, as the plant
            }
            for seq in 0..ticks {
                let t = ticker.at(seq);
                let _ = ticker.sleep_to(seq, 0);
                let deadline = t + period;
                let t_pub = clock::now_ns();
                let sample = publisher.loan_uninit().map_err(raw("loan"))?;
                let ping = MinimalPing { seq, pad: [0; 11] };
                sample.write_payload(ping).send().map_err(raw("send"))?;
                let t_sent = stamp(breakdown);
                notifier.notify().map_err(raw("notify"))?;
                let t_notified = stamp(breakdown);
                'answer: while clock::now_ns() < deadline {
                    wait(&listener, how, deadline, &mut timer);
                    let t_woke = stamp(breakdown);
                    while let Ok(Some(pong)) = subscriber.receive() {
                        if pong.seq == seq {
                            let t_received = clock::now_ns();
                            h.record_diff(t_received, t_pub);
                            if breakdown {
                                let [d, e, f, ..] = pong.pad;
                                steps.record(&[
                                    t_pub, t_sent, t_notified, d, e, f, t_woke, t_received,
                                ]);
                            }
                            break 'answer;
                        }
                    }
                }
                if how == MinimalWait::DeadlineTimer {
                    timer.arm_at(deadline + period); // the next one's, as the plant
                }
            }
            if let Ok(sample) = publisher.loan_uninit() {
                let _ = sample
                    .write_payload(MinimalPing {
                        seq: LAST,
                        pad: [0; 11],
                    })
                    .send();
                let _ = notifier.notify();
            }
            let _ = child.wait();
            Ok((h, steps))
        },
    )?;
    let (h, steps) = h
        .join()
        .map_err(|_| anyhow::anyhow!("minimal ping thread panicked"))??;
    let steps = if breakdown {
        steps.stored()
    } else {
        Vec::new()
    };
    Ok((StoredHistogram::new(MINIMAL_RTT, &h), steps))
}

/// The minimal ping-pong's peer: answers every ping at once.
pub fn run_minimal_peer(args: &MinimalPeerArgs) -> anyhow::Result<()> {
    set_log_level_from_env_or(LogLevel::Error);
    let cfg = args.config.load(&[])?;
    let node = NodeBuilder::new()
        .create::<ipc::Service>()
        .map_err(raw("iceoryx2 node"))?;
    let (ping, pong) = (
        direction(&args.name, "ping")?,
        direction(&args.name, "pong")?,
    );
    let ping_ps = node
        .service_builder(&ping.pubsub_name)
        .publish_subscribe::<MinimalPing>()
        .open()
        .map_err(raw("opening the pinger's ports"))?;
    let pong_ps = node
        .service_builder(&pong.pubsub_name)
        .publish_subscribe::<MinimalPong>()
        .open()
        .map_err(raw("opening the pinger's ports"))?;
    let ping_ev = node
        .service_builder(&ping.event_name)
        .event()
        .open()
        .map_err(raw("opening the pinger's ports"))?;
    let pong_ev = node
        .service_builder(&pong.event_name)
        .event()
        .open()
        .map_err(raw("opening the pinger's ports"))?;
    let subscriber = ping_ps
        .subscriber_builder()
        .create()
        .map_err(raw("opening the pinger's ports"))?;
    let listener = ping_ev
        .listener_builder()
        .create()
        .map_err(raw("opening the pinger's ports"))?;
    let publisher = pong_ps
        .publisher_builder()
        .create()
        .map_err(raw("opening the pinger's ports"))?;
    let notifier = pong_ev
        .notifier_builder()
        .create()
        .map_err(raw("opening the pinger's ports"))?;
    let mut timer = DeadlineTimer::new()?;
    let _guard = rt::apply(&RtRequest::from_config(&cfg.rt, false))?;
    let stamp = || if args.breakdown { clock::now_ns() } else { 0 };
    let mut last_ping = clock::now_ns();
    loop {
        let until = clock::now_ns() + 100_000_000;
        if args.minimal_wait == MinimalWait::DeadlineTimer {
            timer.arm_at(until); // after the answer, as the controller arms it
        }
        wait(&listener, args.minimal_wait, until, &mut timer);
        let t_woke = stamp();
        while let Ok(Some(ping)) = subscriber.receive() {
            let t_received = stamp();
            last_ping = clock::now_ns();
            if ping.seq == LAST {
                return Ok(());
            }
            let sample = publisher.loan_uninit().map_err(raw("loan"))?;
            let mut pong = MinimalPong {
                seq: ping.seq,
                pad: [t_woke, t_received, 0, 0, 0, 0],
            };
            pong.pad[2] = stamp();
            sample.write_payload(pong).send().map_err(raw("send"))?;
            notifier.notify().map_err(raw("notify"))?;
        }
        if clock::now_ns() - last_ping > 2_000_000_000 {
            anyhow::bail!("no ping for 2 s");
        }
    }
}
