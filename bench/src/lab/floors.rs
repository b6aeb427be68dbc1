//! The platform's floors, measured in the same session as the loop:
//!
//! - `bench floor`: a cyclictest-style loop (absolute `clock_nanosleep`,
//!   same period, core, policy and priority as the plant, no IPC): what the
//!   OS itself gives a periodic real-time thread;
//! - `bench pingpong`: a bare iceoryx2 publish + notify round trip between two
//!   processes, with the loop's own services and ports but no computation:
//!   the transport's floor for the state-to-torque latency.

use anyhow::Context;
use loop_core::protocol::{self, StateKind, StateTimes};
use loop_core::wire::{JointState, TorqueCommand};
use loop_core::Config;
use loop_platform::cli::ConfigArgs;
use loop_platform::clock::{self, Wake};
use loop_platform::deadline::DeadlineTimer;
use loop_platform::rt::{self, RtReport, RtRequest};
use loop_platform::thread_counters::{ThreadCounterMeter, ThreadCounterReport};
use loop_stats::{LatencyHistogram, StoredHistogram, WindowTails, WindowedTail};
use loop_transport::{self as ipc, ControllerPorts, LoopServices, PlantPorts};
use std::process::{Command, Stdio};
use std::time::Duration;

/// Name of the floor's wake-latency histogram.
pub const FLOOR_WAKE: &str = "floor_wake_latency";
/// Name of the ping-pong round-trip histogram.
pub const PINGPONG_RTT: &str = "pingpong_round_trip";

/// Arguments of `bench floor`.
#[derive(Debug, Clone, clap::Args)]
pub struct FloorArgs {
    #[command(flatten)]
    /// Configuration (period, plant core and priority).
    pub config: ConfigArgs,
    /// How long to measure (s).
    #[arg(long, default_value_t = 10.0, value_name = "S")]
    pub duration: f64,
}

/// One floor measurement.
#[derive(Debug, Clone)]
pub struct Floor {
    /// Wake latency.
    pub hist: StoredHistogram,
    /// Wake latency's 1 % tail per window (the same windows as the plant's).
    pub tails: WindowTails,
    /// What the OS granted the floor's thread.
    pub rt: RtReport,
    /// The floor thread's CPU time, switches and system calls over its ticks.
    pub hygiene: ThreadCounterReport,
}

/// Measures the cyclictest-style floor on the calling process: a thread
/// pinned and prioritised like the plant, sleeping to absolute ticks.
pub fn measure_floor(cfg: &Config, duration_s: f64) -> anyhow::Result<Floor> {
    let req = RtRequest::from_config(&cfg.rt, true);
    let period = cfg.period_ns();
    let ticks = ((duration_s * 1e9) as u64 / period).max(1);
    type FloorThread = (
        LatencyHistogram,
        WindowedTail,
        RtReport,
        ThreadCounterReport,
    );
    let handle = std::thread::Builder::new().name("floor".into()).spawn(
        move || -> anyhow::Result<FloorThread> {
            let guard = rt::apply(&req)?;
            let mut h = LatencyHistogram::new();
            let mut tail = WindowedTail::new();
            let mut meter = ThreadCounterMeter::new(0);
            meter.at_cycle(0);
            let ticker = clock::Ticker::start(period);
            let mut done = 0;
            while done < ticks {
                let t = ticker.at(done);
                if !ticker.sleep_to(done, 0) {
                    break;
                }
                let now = clock::now_ns();
                h.record_diff(now, t);
                tail.record_diff(now, t);
                done += 1;
            }
            Ok((h, tail, guard.report.clone(), meter.finish(done)))
        },
    )?;
    let (h, tail, rt, hygiene) = handle
        .join()
        .map_err(|_| anyhow::anyhow!("floor thread panicked"))??;
    Ok(Floor {
        hist: StoredHistogram::new(FLOOR_WAKE, &h),
        tails: tail.report(),
        rt,
        hygiene,
    })
}

/// Runs `bench floor`.
pub fn run_floor(args: &FloorArgs) -> anyhow::Result<()> {
    let cfg = args.config.load(&[])?;
    println!(
        "floor: absolute-sleep loop, period {} us, cpu {}, priority {}, {} s",
        cfg.task.period_us, cfg.rt.plant_cpu, cfg.rt.plant_priority, args.duration
    );
    let f = measure_floor(&cfg, args.duration)?;
    for l in f.rt.lines() {
        println!("rt: {l}");
    }
    print!("{}", bench_report::files::histogram_table(&[f.hist], None));
    Ok(())
}

/// Arguments of `bench pingpong`.
#[derive(Debug, Clone, clap::Args)]
pub struct PingPongArgs {
    #[command(flatten)]
    /// Configuration (period, cores and priorities of plant and controller).
    pub config: ConfigArgs,
    /// How long to measure (s).
    #[arg(long, default_value_t = 10.0, value_name = "S")]
    pub duration: f64,
    /// Measure the minimal program instead: raw iceoryx2 only, none of the
    /// project's IPC code (the honest transport floor).
    #[arg(long)]
    pub minimal: bool,
    /// With `--minimal`: how it waits.
    #[arg(long, value_enum, default_value = "timed-wait", requires = "minimal")]
    pub minimal_wait: crate::lab::minimal::MinimalWait,
    /// With `--minimal`: time each step of the round trip in place, and print them.
    #[arg(long, requires = "minimal")]
    pub breakdown: bool,
}

/// Arguments of the hidden `bench pingpong-peer`.
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    #[command(flatten)]
    /// Same configuration as the pinger.
    pub config: ConfigArgs,
}

fn pingpong_cfg(cfg: &Config) -> Config {
    let mut c = cfg.clone();
    c.services.prefix = format!("{}-pingpong-{}", cfg.services.prefix, std::process::id());
    c
}

/// Measures the transport floor: this process pings (as the plant would,
/// pinned and prioritised like it) once per period; a child process pongs
/// (as the controller would) with no computation. Returns the round trip
/// publish → answer arrival, the same definition as the loop's
/// state-to-torque latency.
/// The samples are the robot's, of its joint count.
pub fn measure_pingpong(
    cfg: &Config,
    cfg_args: &[String],
    duration_s: f64,
) -> anyhow::Result<StoredHistogram> {
    let joints = cfg.robot.read()?.joints();
    loop_core::with_joint_count!(joints, N => measure_pingpong_of::<N>(cfg, cfg_args, duration_s),
        _ => Err(loop_core::robot::RobotError::TooManyJoints(joints).into()))
}

/// [`measure_pingpong`] with samples of `N` joints.
fn measure_pingpong_of<const N: usize>(
    cfg: &Config,
    cfg_args: &[String],
    duration_s: f64,
) -> anyhow::Result<StoredHistogram> {
    let pp = pingpong_cfg(cfg);
    let cfg_args = cfg_args.to_vec();
    // iceoryx2 ports are !Send: node, ports and loop all live on this thread,
    // which alone gets the real-time settings.
    let h = std::thread::Builder::new().name("ping".into()).spawn(
        move || -> anyhow::Result<LatencyHistogram> {
            let (node, _) = ipc::create_node(&pp.services, "ping")?;
            let services = LoopServices::<N>::create(&node, &pp)?;
            let ports = PlantPorts::new(&services)?;
            let exe = std::env::current_exe()?;
            let mut child = crate::child::tie_to_this_process(&mut Command::new(exe))
                .arg("pingpong-peer")
                .args(&cfg_args)
                .args(["--set", &format!("services.prefix={}", pp.services.prefix)])
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .spawn()
                .context("starting the ping-pong peer")?;
            let start = std::time::Instant::now();
            while ipc::connected(&services.torque).0 == 0 {
                if start.elapsed() > Duration::from_secs(20) {
                    let _ = child.kill();
                    anyhow::bail!("the ping-pong peer did not connect");
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            let _guard = rt::apply(&RtRequest::from_config(&pp.rt, true))?;
            let period = pp.period_ns();
            let ticks = ((duration_s * 1e9) as u64 / period).max(1);
            let fd = loop_platform::sys::listener_fd(&ports.torque_listener);
            let mut timer = DeadlineTimer::new()?;
            let mut h = LatencyHistogram::new();
            let ticker = clock::Ticker::start(period);
            timer.arm_at(ticker.at(1)); // then at the end of each round trip, as the plant
            for seq in 0..ticks {
                let t = ticker.at(seq);
                let _ = ticker.sleep_to(seq, 0);
                let deadline = t + period;
                let t_pub = clock::now_ns();
                ipc::send(
                    &ports.state_pub,
                    &ports.state_notifier,
                    JointState::<N> {
                        seq,
                        t_publish_ns: t_pub,
                        ..Default::default()
                    },
                )?;
                'wait: loop {
                    while let Ok(Some(c)) = ports.torque_sub.receive() {
                        if c.seq == seq {
                            h.record_diff(clock::now_ns(), t_pub);
                            break 'wait;
                        }
                    }
                    let now = clock::now_ns();
                    if now >= deadline {
                        break;
                    }
                    if timer.wait_readable(fd) == Wake::Ready {
                        ipc::drain_listener(&ports.torque_listener);
                    }
                }
                timer.arm_at(deadline + period); // the next round trip's, as the plant
            }
            let _ = ipc::send(
                &ports.state_pub,
                &ports.state_notifier,
                protocol::state(
                    StateKind::RunComplete,
                    ticks,
                    StateTimes::all(0),
                    [0.0; N],
                    [0.0; N],
                    0,
                ),
            );
            let _ = child.wait();
            Ok(h)
        },
    )?;
    let h = h
        .join()
        .map_err(|_| anyhow::anyhow!("ping thread panicked"))??;
    Ok(StoredHistogram::new(PINGPONG_RTT, &h))
}

/// The ping-pong peer: answers every ping at once, pinned and prioritised like the controller.
pub fn run_peer(args: &PeerArgs) -> anyhow::Result<()> {
    let cfg = args.config.load(&[])?;
    let joints = cfg.robot.read()?.joints();
    loop_core::with_joint_count!(joints, N => run_peer_of::<N>(&cfg),
        _ => Err(loop_core::robot::RobotError::TooManyJoints(joints).into()))
}

/// [`run_peer`] with samples of `N` joints.
fn run_peer_of<const N: usize>(cfg: &Config) -> anyhow::Result<()> {
    let (node, _) = ipc::create_node(&cfg.services, "pong")?;
    let services = LoopServices::<N>::open(&node, cfg, Duration::from_secs(20), false)?;
    let ports = ControllerPorts::new(&services, &cfg.services.prefix)?;
    let _guard = rt::apply(&RtRequest::from_config(&cfg.rt, false))?;
    let fd = loop_platform::sys::listener_fd(&ports.state_listener);
    let mut timer = DeadlineTimer::new()?;
    loop {
        // Armed after the answer, as the controller arms it.
        timer.arm_at(clock::now_ns() + 2_000_000_000);
        if timer.wait_readable(fd) == Wake::TimedOut {
            anyhow::bail!("no ping for 2 s");
        }
        ipc::drain_listener(&ports.state_listener);
        while let Ok(Some(s)) = ports.state_sub.receive() {
            if StateKind::of(&s) == StateKind::RunComplete {
                return Ok(());
            }
            let now = clock::now_ns();
            ipc::send(
                &ports.torque_pub,
                &ports.torque_notifier,
                TorqueCommand::<N> {
                    seq: s.seq,
                    t_receive_ns: now,
                    t_send_ns: now,
                    ..Default::default()
                },
            )?;
        }
    }
}

/// Runs `bench pingpong`.
pub fn run_pingpong(args: &PingPongArgs) -> anyhow::Result<()> {
    let cfg = args.config.load(&[])?;
    let what = if args.minimal {
        format!(
            "minimal raw iceoryx2 program, wait {}",
            args.minimal_wait.name()
        )
    } else {
        "the project's services and ports".to_string()
    };
    println!(
        "pingpong: iceoryx2 publish+notify round trip between two processes ({what}), period {} us, cpus {}/{}, {} s",
        cfg.task.period_us, cfg.rt.plant_cpu, cfg.rt.controller_cpu, args.duration
    );
    let cfg_args = args.config.to_args(&[]);
    let (h, steps) = if args.minimal {
        crate::lab::minimal::measure_minimal(
            &cfg,
            &cfg_args,
            args.duration,
            args.minimal_wait,
            args.breakdown,
        )?
    } else {
        (
            measure_pingpong(&cfg, &cfg_args, args.duration)?,
            Vec::new(),
        )
    };
    if !steps.is_empty() {
        println!("steps of one round trip, timed in place:");
        print!("{}", bench_report::files::histogram_table(&steps, None));
    }
    print!("{}", bench_report::files::histogram_table(&[h], None));
    Ok(())
}
