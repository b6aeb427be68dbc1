//! The plant process: owns the clock and closes the loop over iceoryx2
//! (docs/design.md, "The cycle"). One cycle, at tick n:
//!
//! 1. sleep until t_n = t_0 + n·T (absolute `clock_nanosleep`), stamp the wake;
//! 2. publish the state x_n (stamped t_sched / t_wake / t_publish) and notify;
//! 3. wait for the torque answering seq n until the deadline t_n + D;
//! 4. integrate x_{n+1} with that torque, or with the fallback on a miss.
//!
//! This is the real-time shell: set-up, the ticker, the answer wait
//! (`wait`), and the cycle state machine (`loop_core::cycle::PlantCycle`),
//! which decides what to publish, which answer counts, which torque to
//! integrate and what comes next (docs/protocol.md). Its arguments,
//! faults, status lines and report live beside it.
//!
//! The cycle allocates nothing, takes no lock, does no I/O: figures go into
//! preallocated histograms and counters and are reported after the run.

use crate::args::PlantArgs;
use crate::faults::Faults;
use crate::housekeeping::{Housekeeping, Telemetry};
use crate::overrun::Overruns;
use crate::peer;
use crate::report::{CycleStats, LoopOutcome, ProcessFacts};
use crate::status::StatusWindow;
use crate::telemetry::PlantTick;
use crate::wait::AnswerWait;
use arm::{Arm, SimulatedArm};
use loop_core::cycle::{Advance, CycleRules, PlantCycle, PlantExit, PublishTimes};
use loop_core::protocol::{self, StateKind, StateTimes};
use loop_core::robot::{Robot, RobotError, MAX_JOINTS};
use loop_core::{Config, DesiredSample, Trajectory};
use loop_platform::alloc_count::RtAllocScope;
use loop_platform::clock;
use loop_platform::ftrace::BreakKind;
use loop_platform::rt::{self, RtRequest};
use loop_platform::thread_counters::ThreadCounterMeter;
use loop_stats::intervals::NONE;
use loop_transport::process::ProcessError;
use loop_transport::{self as ipc, LoopServices, PlantPorts};
use plant_hardware::{DriverWatch, FaultyDriver, Hardware, HardwareSetup, OnHardware};
use plant_report::PlantReport;

fn log(quiet: bool, msg: impl AsRef<str>) {
    loop_transport::process::log_line("plant", quiet, msg);
}

/// Runs the plant process to the end of the run. Returns its report (also
/// written to `--stats-out`) and the exit code.
pub fn run(args: &PlantArgs) -> Result<(PlantReport, u8), ProcessError> {
    let cfg = args.load_config()?;
    let robot = cfg.robot.read().map_err(|e| robot_gone(&cfg, e))?;
    let urdf = match robot {
        Robot::ClosedFormPuma3 => return run_arm(args, &cfg, Arm::new(&cfg.model)),
        Robot::Urdf(urdf) => urdf,
    };
    loop_core::with_joint_count!(urdf.chain.len(), N => {
        let arm = urdf.arm::<N>(&cfg.model).map_err(|e| ProcessError::Other(e.to_string()))?;
        run_arm(args, &cfg, arm)
    }, _ => Err(ProcessError::Other(format!("{} joints: the loop is built for 1 to {}", urdf.chain.len(), MAX_JOINTS))))
}

/// The robot of a validated configuration could not be read again (its
/// URDF changed or went away since).
pub(crate) fn robot_gone(cfg: &Config, e: RobotError) -> ProcessError {
    ProcessError::Other(format!("robot.urdf {:?}: {e}", cfg.robot.urdf))
}

/// [`run`] with the arm of `N` joints the configuration names: the
/// hardware `plant.hardware` names, built on that arm's simulator.
fn run_arm<const N: usize, A: SimulatedArm<N>>(
    args: &PlantArgs,
    cfg: &Config,
    arm: A,
) -> Result<(PlantReport, u8), ProcessError> {
    let setup = HardwareSetup {
        simulator: arm,
        config: cfg,
    };
    plant_hardware::with_hardware(setup, RunWithHardware { args, cfg })?
}

/// The rest of [`run_arm`], once the driver is built.
struct RunWithHardware<'a> {
    args: &'a PlantArgs,
    cfg: &'a Config,
}

impl<const N: usize> OnHardware<N> for RunWithHardware<'_> {
    type Out = Result<(PlantReport, u8), ProcessError>;
    fn on<H: Hardware<N>>(self, hw: H) -> Self::Out {
        match self.args.fault_driver {
            Some(fault) => {
                let period = std::time::Duration::from_nanos(self.cfg.period_ns());
                eprintln!("plant: FAULT INJECTION: the driver misbehaves: {fault:?}");
                run_hardware(self.args, self.cfg, FaultyDriver::new(hw, fault, period))
            }
            None => run_hardware(self.args, self.cfg, hw),
        }
    }
}

/// Runs the plant with `hw` behind its cycle, from its services to its report.
fn run_hardware<const N: usize, H: Hardware<N>>(
    args: &PlantArgs,
    cfg: &Config,
    hw: H,
) -> Result<(PlantReport, u8), ProcessError> {
    loop_transport::process::prepare_process("plant", &cfg.rt, args.quiet)?;
    let prefix = cfg.services.prefix.clone();
    let (node, cleaned) = ipc::create_node(&cfg.services, "plant")?;
    if cleaned > 0 {
        log(
            args.quiet,
            format!("cleaned the resources of {cleaned} dead iceoryx2 node(s)"),
        );
    }
    let services = LoopServices::<N>::create(&node, cfg)?;
    let mut ports = PlantPorts::new(&services)?;
    // Real-time setup before the wait, so that READY means "set up" and a
    // controller unit ordered after this one can start.
    let guard = rt::apply(&RtRequest::from_config(&cfg.rt, true))?;
    for line in guard.report.lines() {
        log(args.quiet, format!("rt: {line}"));
    }
    let (housekeeping, telemetry) = Housekeeping::start(cfg, args)?;
    log(
        args.quiet,
        format!("services up on prefix `{prefix}`; waiting for a controller"),
    );
    peer::wait_for_controller(&services, args.connect_timeout, &telemetry.heartbeat)?;
    let hold_limit_ticks = (args.connect_timeout * 1e9) as u64 / cfg.period_ns();
    let (faults, break_opened) = Faults::from_args(args);
    let ends = LoopEnds {
        hold_limit_ticks: hold_limit_ticks.max(1),
        faults,
        telemetry,
    };
    let result = run_loop(cfg, &mut ports, hw, ends);
    let (health, telemetry) = housekeeping.stop();
    let facts = ProcessFacts {
        rt: guard.report.clone(),
        dead_nodes_cleaned: cleaned,
        health,
        telemetry,
        break_opened,
    };
    let report = crate::report::assemble(result?, facts);
    drop(ports);
    drop(services);
    drop(node);
    if let Some(path) = &args.stats_out {
        loop_transport::process::write_stats(path, &report)?;
    }
    log(args.quiet, report.summary());
    if let Some(failure) = &report.driver.failure {
        eprintln!(
            "plant: error: the hardware `{}` failed: {failure}; it was deactivated and the controller told (exit {})",
            report.driver.name,
            loop_transport::process::HARDWARE_FAILED
        );
    }
    let code = report.exit_code();
    Ok((report, code))
}

/// [`run_ticks`] with `hw`, which is deactivated whatever ends the loop:
/// the loop itself does so when it ends, and an error of the transport
/// that ends it early leaves the hardware safe all the same.
fn run_loop<const N: usize, H: Hardware<N>>(
    cfg: &Config,
    ports: &mut PlantPorts<N>,
    mut hw: H,
    ends: LoopEnds,
) -> Result<LoopOutcome<N>, ProcessError> {
    let outcome = run_ticks(cfg, ports, &mut hw, ends);
    if outcome.is_err() {
        hw.deactivate();
    }
    outcome
}

/// The real-time loop: the shell around [`PlantCycle`], which holds every
/// rule of the protocol. Each tick: sleep to it, ask the cycle what to
/// publish, publish, wait for the answer (`wait::answer`), hand the
/// cycle's torque to the hardware, record, and let the cycle say what
/// follows. Everything it touches is allocated before the first tick.
fn run_ticks<const N: usize, H: Hardware<N>>(
    cfg: &Config,
    ports: &mut PlantPorts<N>,
    hw: &mut H,
    ends: LoopEnds,
) -> Result<LoopOutcome<N>, ProcessError> {
    let LoopEnds {
        hold_limit_ticks,
        mut faults,
        mut telemetry,
    } = ends;
    let wake_late_ns = faults.wake_late_us * 1000;
    // Taken (once) when it fires; the report records `faults` as given.
    let mut pending_stall = faults.stall;
    let period_ns = cfg.period_ns();
    let period_s = cfg.period_s();
    let deadline_ns = cfg.plant.deadline_us * 1000;
    let poll_ns = cfg.plant_poll_ns();
    let traj = Trajectory::<N>::new(&cfg.trajectory);
    let start = traj.at(0.0);
    let mut driver = DriverWatch::new(period_ns);
    // q_d of every tick of a trial, for the status line's max |e|.
    let reference: Vec<[f64; N]> = (0..cfg.ticks_per_trial())
        .map(|n| traj.at_tick(n, period_s).q)
        .collect();
    let mut cycle = PlantCycle::new(CycleRules::of(cfg, hold_limit_ticks));
    let mut window = StatusWindow::new();
    let mut stats = CycleStats::new();
    let mut waiter = AnswerWait::new(ports, poll_ns)?;
    // Before the loop's allocation scope and its clock: bringing real
    // hardware up may allocate and take seconds.
    let mut exit = match driver.activate(hw, &start) {
        true => PlantExit::Completed,
        false => PlantExit::HardwareFailed,
    };
    let mut overruns = Overruns::new(cfg.plant.overrun, period_ns, wake_late_ns);

    // Drop anything a previous controller instance left in the buffer.
    while let Ok(Some(_)) = ports.torque_sub.receive() {}
    ipc::drain_listener(&ports.torque_listener);

    let mut meter = ThreadCounterMeter::new(loop_platform::thread_counters::DEFAULT_WARMUP_CYCLES);
    // From here to the loop's end this thread's allocations (iceoryx2's
    // per-loan handles) come from the real-time pool, none from the system.
    let allocs =
        RtAllocScope::enter().map_err(|e| ProcessError::Other(format!("real-time pool: {e}")))?;
    // Start on a period boundary a few periods from now, so setup jitter is
    // gone: after the meter's setup, which opens a perf counter and reads
    // tracefs (milliseconds; a trace of `--break-us` showed the first tick
    // 9 ms late when the clock started before it).
    let ticker = clock::Ticker::start(period_ns);
    // The torque wait's deadline, armed for each tick at the end of the one before.
    waiter.arm_next(ticker.at(0) + deadline_ns);
    let mut seq = 0u64;
    while exit != PlantExit::HardwareFailed {
        let t_sched = ticker.at(seq);
        // 1. Absolute sleep to the tick (retry after a signal unless stopping).
        let mut late_ns = wake_late_ns;
        if let Some(st) = pending_stall.filter(|st| cycle.upcoming() == Some(st.at)) {
            late_ns += st.ms * 1_000_000;
            pending_stall = None;
        }
        let _ = ticker.sleep_to(seq, late_ns); // a stop is handled just below
        if loop_platform::signals::stop_requested() {
            exit = PlantExit::StoppedBySignal;
            break;
        }
        let t_wake = clock::now_ns();
        telemetry.heartbeat.beat();
        window.worst_wake_ns = window.worst_wake_ns.max(t_wake.saturating_sub(t_sched));
        stats.wake.record_diff(t_wake, t_sched);
        stats.wake_tail.record_diff(t_wake, t_sched);
        if let Some(b) = faults.trace_break.as_mut() {
            b.check(BreakKind::WakeLatency, seq, t_wake.saturating_sub(t_sched));
        }
        if overruns.skips(t_sched, t_wake) {
            let at = SkippedTick {
                seq,
                t_sched,
                t_wake,
                deadline: t_sched + deadline_ns,
            };
            let Some(in_trial) = skip_tick(
                &mut cycle,
                hw,
                &mut driver,
                &mut telemetry,
                at,
                period_s,
                &start,
            ) else {
                exit = PlantExit::HardwareFailed;
                break;
            };
            overruns.skipped_in_holds += u64::from(!in_trial);
        } else {
            overruns.ran(t_wake);
            // 2. What to publish; a new attempt starts from the trajectory's start.
            let kind = cycle.begin_tick(seq);
            if let StateKind::Tick { start: true, .. } = kind {
                if !driver.begin_trial(hw, seq, &start) {
                    exit = PlantExit::HardwareFailed;
                    break;
                }
                window.max_abs_e = 0.0;
            }
            let Some(s) = driver.read(hw, seq, clock::now_ns) else {
                exit = PlantExit::HardwareFailed;
                break;
            };
            let tick = kind.tick();
            let tick_abs_e = tick.map_or(0.0, |t| {
                window.track_error(&reference[t.index as usize], &s.q)
            });
            let t_publish = clock::now_ns();
            let misses = cycle.misses().missed.min(u32::MAX as u64) as u32;
            let stamped = StateTimes {
                sched_ns: t_sched,
                wake_ns: t_wake,
                publish_ns: t_publish,
            };
            let state = protocol::state(kind, seq, stamped, s.q.into(), s.qd.into(), misses);
            ipc::send(&ports.state_pub, &ports.state_notifier, state)?;
            let t_published = clock::now_ns();
            let deadline = t_sched + deadline_ns;
            let times = PublishTimes {
                publish_ns: t_publish,
                sent_ns: t_published,
                deadline_ns: deadline,
            };
            // 3. Wait for the answer to this seq until the deadline (no wait
            // when the plant itself woke past it).
            let answer = match cycle.published(times) {
                true => waiter.answer(&mut cycle, ports, t_published, deadline),
                false => None,
            };
            let t_resume = clock::now_ns();
            // 4. The cycle's torque (answer, fallback or brake); integrate it.
            let applied = cycle.torque(answer, &s.qd);
            let (mut s2t_ns, mut slack_ns) = (NONE, NONE);
            if let Some(arrival) = applied.answered_at {
                stats.latency.record_diff(arrival, t_publish);
                stats.slack.record(deadline - arrival);
                (s2t_ns, slack_ns) = (arrival.saturating_sub(t_publish), deadline - arrival);
                if let Some(b) = faults.trace_break.as_mut() {
                    b.check(BreakKind::StateToTorque, seq, s2t_ns);
                }
                window.lowest_slack_ns = window.lowest_slack_ns.min(slack_ns);
            }
            if !driver.write(hw, seq, &applied.tau, period_s, clock::now_ns) {
                // This tick's state went out under `seq`: the goodbye takes the next.
                seq += 1;
                exit = PlantExit::HardwareFailed;
                break;
            }
            let t_end = clock::now_ns();
            let exec_ns = (t_published - t_wake) + (t_end - t_resume);
            stats.exec.record(exec_ns);
            // Wait-free, never blocks: a full ring drops the record and counts it.
            telemetry.ticks.push(PlantTick {
                t_sched_ns: t_sched,
                values: [t_wake.saturating_sub(t_sched), exec_ns, s2t_ns, slack_ns],
                trial: state.trial,
                index: state.index,
                running: tick.is_some(),
                trial_end: matches!(kind, StateKind::Tick { end: true, .. }),
                abs_e: tick_abs_e,
                causes: cycle.misses().causes,
            });
        }
        seq += 1;
        meter.at_cycle(seq);
        // The next tick's deadline, armed now: after this tick's answer and
        // before the sleep, so that moving the timer (a trap on a VM) delays
        // neither the next state nor its round trip (docs/latency.md).
        waiter.arm_next(ticker.at(seq) + deadline_ns);
        // 5. What next.
        match cycle.advance() {
            Advance::Next | Advance::Abandoned => {}
            Advance::TrialComplete { trial, last } => {
                // Its status line (dropped, never waited for, if the health
                // thread fell behind).
                let causes = cycle.misses().causes;
                let restarts = cycle.counts().restarts;
                telemetry.status.push(window.close(trial, causes, restarts));
                if last {
                    break; // every trial done
                }
            }
            Advance::Exit(e) => {
                exit = e;
                break;
            }
        }
    }
    let allocations = allocs.finish(seq);
    let hygiene = meter.finish(seq);
    hw.deactivate();
    cycle.finish();
    peer::say_goodbye(ports, exit, seq, cycle.misses().missed);
    Ok(LoopOutcome {
        exit,
        ticks: seq,
        cycle,
        stats,
        faults,
        status_records_dropped: telemetry.status.dropped(),
        telemetry_records_dropped: telemetry.ticks.dropped(),
        allocations,
        hygiene,
        receive_errors: waiter.receive_errors(),
        overruns,
        driver: driver.report(cfg.plant.hardware.as_str()),
    })
}

/// What the loop is handed besides its configuration, ports and arm.
struct LoopEnds {
    /// Hold ticks without a READY before the `stop` policy gives up.
    hold_limit_ticks: u64,
    /// The injected faults.
    faults: Faults,
    /// The rings to the housekeeping threads.
    telemetry: Telemetry,
}

/// The times of a tick dropped under `plant.overrun = "skip"`.
#[derive(Debug, Clone, Copy)]
struct SkippedTick {
    seq: u64,
    t_sched: u64,
    t_wake: u64,
    deadline: u64,
}

/// One dropped tick: no state goes out and nothing is waited for; the
/// cycle books it as the plant's own miss (woke late) and its fallback
/// torque is integrated, exactly as the offline replay integrates a miss.
/// Returns whether the tick was a trial's (false: a hold's); None when
/// the driver failed.
fn skip_tick<const N: usize, H: Hardware<N>>(
    cycle: &mut PlantCycle<N>,
    hw: &mut H,
    driver: &mut DriverWatch,
    telemetry: &mut Telemetry,
    at: SkippedTick,
    period_s: f64,
    start: &DesiredSample<N>,
) -> Option<bool> {
    let kind = cycle.begin_tick(at.seq);
    if let StateKind::Tick { start: true, .. } = kind {
        if !driver.begin_trial(hw, at.seq, start) {
            return None;
        }
    }
    let never_sent = PublishTimes {
        publish_ns: at.t_wake,
        sent_ns: at.deadline,
        deadline_ns: at.deadline,
    };
    cycle.published(never_sent);
    let qd = driver.read(hw, at.seq, clock::now_ns)?.qd;
    let applied = cycle.torque(None, &qd);
    if !driver.write(hw, at.seq, &applied.tau, period_s, clock::now_ns) {
        return None;
    }
    let tick = kind.tick();
    telemetry.ticks.push(PlantTick {
        t_sched_ns: at.t_sched,
        values: [at.t_wake.saturating_sub(at.t_sched), NONE, NONE, NONE],
        trial: tick.map_or(0, |t| t.trial),
        index: tick.map_or(0, |t| t.index),
        running: tick.is_some(),
        trial_end: matches!(kind, StateKind::Tick { end: true, .. }),
        abs_e: 0.0,
        causes: cycle.misses().causes,
    });
    Some(tick.is_some())
}

/// Exits the process with the outcome of [`run`], printing errors.
pub fn main_with(args: &PlantArgs) -> std::process::ExitCode {
    match run(args) {
        Ok((_, code)) => std::process::ExitCode::from(code),
        Err(e) => {
            eprintln!("plant: error: {e}");
            std::process::ExitCode::from(e.exit_code())
        }
    }
}
