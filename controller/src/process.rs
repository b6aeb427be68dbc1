//! The controller process: waits for each state, computes the DO-ILC torque,
//! publishes it and notifies, then updates its learning memory (docs/design.md, "The cycle").
//!
//! This is the real-time shell: set-up, the wait (`wait`), and the cycle
//! state machine (`loop_core::cycle::ControllerCycle`), which decides what each
//! state calls for: READY, abandon, or a torque (docs/protocol.md). Its
//! arguments, faults, starting point and report live beside it.
//!
//! The real-time cycle allocates nothing, takes no lock and does no I/O. Per
//! tick it pushes the errors and z into a wait-free ring; the reporter thread
//! (`reporter`) turns them into trial metrics, keeps a shadow of the
//! learning memory (the same additions in the same order, so the same bits)
//! and writes the checkpoint after every completed trial.

use crate::args::ControllerArgs;
use crate::faults::Faults;
use crate::log;
use crate::report::{LoopOutcome, ProcessFacts};
use crate::reporter::{RecordKind, ReporterThread, RtMail, TickRecord};
use crate::resume;
use crate::wait::{self, Waited, Waiter};
use arm::any_arm::{ClosedFormPuma3, LawModel};
use ilc::laws::{self, Law, LawSetup, OnLaw};
use ilc::lockstep::Resume;
use loop_core::cycle::{ControllerCycle, ControllerExit, Step};
use loop_core::protocol::{ReplyKind, ReplyTimes};
use loop_core::robot::{Robot, MAX_JOINTS};
use loop_core::Config;
use loop_platform::alloc_count::RtAllocScope;
use loop_platform::clock;
use loop_platform::health::{HealthThread, Heartbeat, StatusOut};
use loop_platform::rt;
use loop_platform::spsc;
use loop_platform::thread_counters::ThreadCounterMeter;
use loop_stats::{LatencyHistogram, Series, StoredHistogram};
use loop_transport::process::ProcessError;
use loop_transport::{self as ipc, ControllerPorts, LoopServices};
use std::path::PathBuf;
use std::time::Duration;

/// Runs the controller process until the plant ends the run; returns its
/// exit code (its report is written to `--stats-out`).
pub fn run(args: &ControllerArgs) -> Result<u8, ProcessError> {
    let cfg = args.load_config()?;
    let robot = cfg
        .robot
        .read()
        .map_err(|e| ProcessError::Other(format!("robot.urdf {:?}: {e}", cfg.robot.urdf)))?;
    let urdf = match robot {
        Robot::ClosedFormPuma3 => return run_model(args, &cfg, ClosedFormPuma3),
        Robot::Urdf(urdf) => urdf,
    };
    let joints = urdf.chain.len();
    loop_core::with_joint_count!(joints, N => {
        let model = urdf.law_model::<N>()
            .map_err(|e| ProcessError::Other(e.to_string()))?;
        run_model(args, &cfg, model)
    }, _ => Err(ProcessError::Other(format!("{joints} joints: the loop is built for 1 to {MAX_JOINTS}"))))
}

/// [`run`] with the law's model of the arm of `N` joints the configuration names.
fn run_model<const N: usize, M: LawModel<N>>(
    args: &ControllerArgs,
    cfg: &Config,
    model: M,
) -> Result<u8, ProcessError> {
    loop_transport::process::prepare_process("controller", &cfg.rt, args.quiet)?;
    // Learning memory: fresh, or from the checkpoint (never used silently).
    let ck_path = args.checkpoint_path(cfg);
    let start = resume::starting_point::<N>(args, cfg, &ck_path)?;
    let setup = LawSetup {
        model,
        config: cfg,
        memory: start.memory.clone(),
    };
    let visit = RunWithLaw {
        args,
        cfg,
        start,
        ck_path,
    };
    laws::with_law(setup, visit)?
}

/// The rest of [`run_model`], once the configured law is built.
struct RunWithLaw<'a, const N: usize> {
    args: &'a ControllerArgs,
    cfg: &'a Config,
    start: Resume<N>,
    ck_path: PathBuf,
}

impl<const N: usize> OnLaw<N> for RunWithLaw<'_, N> {
    type Out = Result<u8, ProcessError>;
    fn on<L: Law<N>>(self, law: L) -> Self::Out {
        run_law(self.args, self.cfg, law, self.start, self.ck_path)
    }
}

/// Connects to the plant and runs the loop with `law` until the plant ends
/// the run: the process from its services to its report.
fn run_law<const N: usize, L: Law<N>>(
    args: &ControllerArgs,
    cfg: &Config,
    law: L,
    start: Resume<N>,
    ck_path: PathBuf,
) -> Result<u8, ProcessError> {
    let first_trial = start.first_trial;
    let prefix = cfg.services.prefix.clone();
    let (node, cleaned) = ipc::create_node(&cfg.services, "controller")?;
    if cleaned > 0 {
        log(
            args.quiet,
            format!("cleaned the resources of {cleaned} dead iceoryx2 node(s)"),
        );
    }
    let services = LoopServices::<N>::open(
        &node,
        cfg,
        Duration::from_secs_f64(args.connect_timeout),
        true,
    )?;
    let ports = ControllerPorts::new(&services, &prefix)?;
    log(
        args.quiet,
        format!(
            "connected to the plant on prefix `{prefix}` (wait: {})",
            cfg.controller.wait.name()
        ),
    );
    let half = law.between_trials_half(cfg);
    let (reporter, records, mail) = ReporterThread::start(cfg, half, args, start, ck_path.clone());
    let request = wait::rt_request(cfg, args.quiet);
    let guard = rt::apply(&request)?;
    for line in guard.report.lines() {
        log(args.quiet, format!("rt: {line}"));
    }
    let heartbeat = Heartbeat::default();
    let health = HealthThread::for_process(
        "controller",
        "ilc-health",
        &cfg.rt,
        heartbeat.clone(),
        StatusOut::Off,
        || None,
    )
    .map_err(|e| ProcessError::Other(format!("cannot start the health thread: {e}")))?;
    let faults = Faults::from_args(args);
    let rt_side = RtSide {
        law,
        first_trial,
        records,
        mail,
        heartbeat: &heartbeat,
    };
    let result = run_loop(cfg, &ports, rt_side, args.connect_timeout, faults);
    let health = health.stop();
    let reporter = reporter.finish()?;
    let facts = ProcessFacts {
        wait: cfg.controller.wait,
        rt: guard.report.clone(),
        first_trial,
        faults,
        health,
        reporter,
    };
    let report = crate::report::assemble(result?, facts);
    drop(ports);
    drop(services);
    drop(node);
    if let Some(path) = &args.stats_out {
        loop_transport::process::write_stats(path, &report)?;
    }
    log(args.quiet, report.summary());
    if report.exit == ControllerExit::PlantLost {
        eprintln!(
            "controller: error: the plant went silent (no state for {} ms); is it still running? Learning is kept in {}",
            cfg.controller.watchdog_ms,
            ck_path.display()
        );
    }
    Ok(report.exit_code())
}

/// What the real-time loop owns or shares: the law with its memory, the
/// ring to the reporter and the memory mailboxes, and the heartbeat.
struct RtSide<'h, const N: usize, L> {
    law: L,
    first_trial: u32,
    records: spsc::Producer<TickRecord<N>>,
    mail: RtMail<N>,
    heartbeat: &'h Heartbeat,
}

/// The real-time loop: the shell around [`ControllerCycle`], which holds
/// every rule of the protocol. Each state: wait for it, let the cycle close
/// a trial and decide, then answer READY, tell the reporter, or compute,
/// send and learn. Everything it touches is allocated before the first state.
fn run_loop<const N: usize, L: Law<N>>(
    cfg: &Config,
    ports: &ControllerPorts<N>,
    rt_side: RtSide<'_, N, L>,
    connect_timeout_s: f64,
    faults: Faults,
) -> Result<LoopOutcome, ProcessError> {
    let RtSide {
        mut law,
        first_trial,
        records: mut tx,
        mut mail,
        heartbeat,
    } = rt_side;
    let watchdog_ns = cfg.controller.watchdog_ms * 1_000_000;
    let period_ns = cfg.period_ns();
    let early_ns = cfg.controller.hybrid_early_us * 1000;
    let mut waiter = Waiter::new(cfg.controller.wait, ports, early_ns, period_ns)?;
    let mut wake = LatencyHistogram::new();
    let mut compute = LatencyHistogram::new();
    let mut saturated = 0u64;
    let mut cycle = ControllerCycle::new(cfg.run_shape(), cfg.holds_between_trials(), first_trial);
    let mut give_up_at = clock::now_ns() + (connect_timeout_s * 1e9) as u64;
    let mut expected_at: Option<u64> = None;
    let mut last_seq = 0u64;
    let mut injector = faults
        .injector(loop_platform::cpus::housekeeping(&cfg.rt))
        .map_err(|e| ProcessError::Other(format!("cannot set up --fault-hygiene: {e}")))?;
    let mut meter = ThreadCounterMeter::new(loop_platform::thread_counters::DEFAULT_WARMUP_CYCLES);
    // From here to the loop's end this thread's allocations (iceoryx2's
    // per-loan handles) come from the real-time pool, none from the system.
    let allocs =
        RtAllocScope::enter().map_err(|e| ProcessError::Other(format!("real-time pool: {e}")))?;
    let copies_start = ilc::law::memory_copies_on_this_thread();
    let exit = loop {
        let state = match waiter.wait(ports, give_up_at, expected_at, &mut cycle) {
            Waited::State(s) => s,
            Waited::Lost => break ControllerExit::PlantLost,
            Waited::Stop => break ControllerExit::StoppedBySignal,
        };
        let t_receive = clock::now_ns();
        heartbeat.beat();
        last_seq = state.seq;
        give_up_at = t_receive + watchdog_ns;
        expected_at = Some(state.t_sched_ns + period_ns);
        if let Some(c) = cycle.trial_over(&state) {
            let close = RecordKind::Close { misses: c.misses };
            tx.push(TickRecord::marker(c.trial, close));
            if c.awaits_memory {
                mail.awaiting = true;
            }
        }
        let (index, end, first) = match cycle.step(&state, || mail.collect(&mut law)) {
            Step::Exit(e) => break e,
            Step::AwaitMemory | Step::Ignore => continue, // the plant holds meanwhile
            Step::Abandon { trial } => {
                tx.push(TickRecord::marker(trial, RecordKind::Abandon));
                mail.awaiting = true;
                continue;
            }
            Step::SendReady { trial } => {
                let times = ReplyTimes {
                    receive_ns: t_receive,
                    send_ns: clock::now_ns(),
                };
                let ready = ReplyKind::Ready { trial };
                ports.reply(ready, state.seq, [0.0; N], times)?;
                continue;
            }
            Step::Compute { index, end, first } => (index, end, first),
        };
        let n = index as usize;
        if first {
            law.reset();
        }
        let out = law.update(n, &state.q, &state.qd);
        let answered = cycle.counts().answered;
        let tau = faults.apply(out.tau.into(), t_receive, answered, injector.as_mut());
        let t_send = clock::now_ns();
        let kind = ReplyKind::Torque {
            seq: state.seq,
            trial: state.trial,
        };
        let times = ReplyTimes {
            receive_ns: t_receive,
            send_ns: t_send,
        };
        ports.reply(kind, state.seq, tau, times)?;
        // After the answer is out: learn, hand the errors to the reporter, record.
        law.learn(n, &out.z);
        tx.push(TickRecord {
            trial: state.trial,
            index,
            kind: RecordKind::Sample { end },
            e: out.e,
            ed: out.ed,
            z: out.z,
            t_ns: state.t_sched_ns,
            timings: [
                t_receive.saturating_sub(state.t_publish_ns),
                t_send.saturating_sub(t_receive),
            ],
        });
        wake.record_diff(t_receive, state.t_publish_ns);
        compute.record_diff(t_send, t_receive);
        cycle.answered(&state);
        meter.at_cycle(cycle.counts().answered);
        saturated += u64::from(out.saturated);
    };
    let counts = cycle.counts();
    let memory_copies_on_rt_thread = ilc::law::memory_copies_on_this_thread() - copies_start;
    let allocations = allocs.finish(counts.answered);
    let hygiene = meter.finish(counts.answered);
    drop(injector);
    if exit == ControllerExit::StoppedBySignal {
        // Tell the plant we are leaving.
        let times = ReplyTimes::all(clock::now_ns());
        let _ = ports.reply(ReplyKind::Shutdown, last_seq, [0.0; N], times);
    }
    Ok(LoopOutcome {
        exit,
        counts,
        rejected_states: cycle.rejects(),
        receive_errors: waiter.receive_errors(),
        skips: cycle.into_skips(),
        saturated,
        records_dropped: tx.dropped(),
        allocations,
        memory_copies_on_rt_thread,
        memories_received: mail.received,
        histograms: vec![
            StoredHistogram::of(Series::ControllerWakeLatency, &wake),
            StoredHistogram::of(Series::ControllerCompute, &compute),
        ],
        hygiene,
    })
}

/// Exits the process with the outcome of [`run`], printing errors.
pub fn main_with(args: &ControllerArgs) -> std::process::ExitCode {
    match run(args) {
        Ok(code) => std::process::ExitCode::from(code),
        Err(e) => {
            eprintln!("controller: error: {e}");
            std::process::ExitCode::from(e.exit_code())
        }
    }
}
