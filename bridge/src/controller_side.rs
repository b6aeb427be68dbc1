//! The bridge on the controller's host. To the controller it is the plant:
//! it creates the loop's iceoryx2 services (with the contract the plant's
//! side answered), publishes the states and subscribes to the torques. To
//! the network it forwards states in, torques out (with this host's stamps
//! after them) and telemetry in.

use crate::forward::{self, join, spawn, Forwarded, SeqStamps, StreamCount, POLL};
use crate::netfaults::Injector;
use crate::stamps::{RemoteStamps, REMOTE_STAMPS_LEN};
use crate::{BridgeError, BridgeOptions, LoopKeys};
use common::bridge_report::{BridgeReport, BridgeSide, StreamReport};
use common::ipc::{create_node, LoopServices, TelemetryPublisher};
use loop_core::robot::MAX_JOINTS;
use loop_core::wire::{torque_command_size, JointState, TelemetrySnapshot, TorqueCommand};
use loop_core::wire_bytes::WireBytes;
use loop_core::Config;
use std::sync::Arc;
use std::time::Instant;
use zenoh::Wait;

/// Runs the controller-side bridge until SIGINT/SIGTERM, with samples of
/// the configured robot's joint count.
pub fn run(cfg: &Config, opts: &BridgeOptions) -> Result<BridgeReport, BridgeError> {
    let joints = crate::joints(cfg)?;
    loop_core::with_joint_count!(joints, N => run_of::<N>(cfg, opts),
        _ => Err(loop_core::robot::RobotError::TooManyJoints(joints).into()))
}

/// [`run`] with samples of `N` joints.
fn run_of<const N: usize>(cfg: &Config, opts: &BridgeOptions) -> Result<BridgeReport, BridgeError> {
    let session = crate::session::open(&cfg.bridge, opts.connect_timeout)?;
    let keys = LoopKeys::new(cfg);
    let theirs = plant_sides_contract(&session, &keys, opts)?;
    let differences = crate::contract::differences(&theirs, cfg);
    if !differences.is_empty() {
        return Err(BridgeError::ContractMismatch {
            key: keys.contract.clone(),
            differences: differences.join("; "),
        });
    }
    let (node, _) = create_node(&cfg.services, "bridge-controller-side")?;
    let _services = LoopServices::<N>::create(&node, cfg)?;
    eprintln!(
        "loop-bridge: controller side up: {} (contract agreed)",
        keys.state
    );
    let received = Arc::new(SeqStamps::default());
    let state = spawn(cfg, "state-in", {
        let (cfg, s, rx, key) = (
            cfg.clone(),
            session.clone(),
            received.clone(),
            keys.state.clone(),
        );
        let opts = opts.clone();
        move |rt| states_in::<N>(&cfg, &s, &key, &rx, &opts, rt)
    })?;
    let torque = spawn(cfg, "torque-out", {
        let (cfg, s, rx, key) = (
            cfg.clone(),
            session.clone(),
            received.clone(),
            keys.torque.clone(),
        );
        let wait = opts.wait;
        move |rt| torques_out::<N>(&cfg, &s, &key, &rx, wait, rt)
    })?;
    let telemetry = std::thread::Builder::new()
        .name("telemetry-in".into())
        .spawn({
            let (cfg, s, key) = (cfg.clone(), session.clone(), keys.telemetry.clone());
            move || telemetry_in(&cfg, &s, &key)
        })
        .map_err(|e| BridgeError::Other(format!("starting the telemetry thread: {e}")))?;
    crate::wait_for_stop();
    let (state, torque) = (join(state)?, join(torque)?);
    let telemetry = telemetry
        .join()
        .map_err(|_| BridgeError::Other("the telemetry thread panicked".into()))??;
    let mut report = crate::report_base(cfg, BridgeSide::ControllerSide, &keys, opts);
    report.rt = [state.rt, torque.rt].concat();
    report.streams = vec![state.stream, torque.stream, telemetry];
    (report.fates, report.fates_truncated) = state.fates;
    Ok(report)
}

/// Asks the plant's side for its contract until one answers or the wait ends.
fn plant_sides_contract(
    session: &zenoh::Session,
    keys: &LoopKeys,
    opts: &BridgeOptions,
) -> Result<String, BridgeError> {
    let start = Instant::now();
    while start.elapsed() < opts.wait {
        if common::signals::stop_requested() {
            return Err(BridgeError::Other(
                "stopped while waiting for the plant's side".into(),
            ));
        }
        let replies = session
            .get(keys.contract.clone())
            .timeout(std::time::Duration::from_millis(500))
            .wait()
            .map_err(BridgeError::zenoh("query the loop contract"))?;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                return Ok(String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned());
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    Err(BridgeError::NoPlantSide {
        key: keys.contract.clone(),
        waited_s: start.elapsed().as_secs_f64(),
    })
}

/// The plant's states, in from the network, to the controller: stamped
/// with this host's receive and publish times (`t_publish` becomes this
/// host's, so the controller's wake is measured on its own clock).
fn states_in<const N: usize>(
    cfg: &Config,
    session: &zenoh::Session,
    key: &str,
    received: &SeqStamps,
    opts: &BridgeOptions,
    rt: Vec<String>,
) -> Result<Forwarded, BridgeError> {
    let (node, _) = create_node(&cfg.services, "bridge-state-in")?;
    let s = LoopServices::<N>::open(&node, cfg, opts.wait, false)?;
    let publisher = s
        .state
        .publisher_builder()
        .max_loaned_samples(2)
        .create()
        .map_err(BridgeError::iox("state publisher"))?;
    let notifier = s
        .state_event
        .notifier_builder()
        .create()
        .map_err(BridgeError::iox("state notifier"))?;
    let sub =
        forward::loop_subscriber(session, key).map_err(BridgeError::zenoh("state subscriber"))?;
    let mut inject = Injector::new(opts.faults);
    let mut count = StreamCount::new("state", "from-zenoh");
    while !common::signals::stop_requested() {
        let Ok(Some(sample)) = sub.recv_timeout(POLL) else {
            continue;
        };
        let r_in = common::clock::now_ns();
        let Ok(mut st) = <JointState<N> as WireBytes>::decode(&sample.payload().to_bytes()) else {
            count.undecodable();
            continue;
        };
        if !inject.admit(st.seq, st.trial, st.index, r_in) {
            count.dropped();
            continue;
        }
        st.t_publish_ns = common::clock::now_ns();
        received.put(st.seq, r_in, st.t_publish_ns);
        common::ipc::send(&publisher, &notifier, st)?;
        count.forwarded();
    }
    Ok(Forwarded {
        stream: count.finish(),
        rt,
        round_trip: None,
        fates: inject.into_fates(),
    })
}

/// The controller's torques, out to the network, each with this host's stamps.
fn torques_out<const N: usize>(
    cfg: &Config,
    session: &zenoh::Session,
    key: &str,
    received: &SeqStamps,
    wait: std::time::Duration,
    rt: Vec<String>,
) -> Result<Forwarded, BridgeError> {
    let (node, _) = create_node(&cfg.services, "bridge-torque-out")?;
    let s = LoopServices::<N>::open(&node, cfg, wait, false)?;
    let sub = s
        .torque
        .subscriber_builder()
        .buffer_size(8)
        .create()
        .map_err(BridgeError::iox("torque subscriber"))?;
    let listener = s
        .torque_event
        .listener_builder()
        .create()
        .map_err(BridgeError::iox("torque listener"))?;
    let publisher =
        forward::loop_publisher(session, key).map_err(BridgeError::zenoh("torque publisher"))?;
    let len = <TorqueCommand<N> as WireBytes>::LEN;
    // Sized for the most joints the loop is built for, used for N.
    let mut buf = [0u8; torque_command_size(MAX_JOINTS) + REMOTE_STAMPS_LEN];
    let buf = &mut buf[..len + REMOTE_STAMPS_LEN];
    let mut count = StreamCount::new("torque", "to-zenoh");
    while !common::signals::stop_requested() {
        let _ = listener.timed_wait(|_| {}, POLL);
        while let Some(sample) = sub
            .receive()
            .map_err(BridgeError::iox("receive a torque"))?
        {
            let cmd: TorqueCommand<N> = *sample;
            drop(sample);
            let (r_in, r_pub) = received
                .get(cmd.seq)
                .unwrap_or((cmd.t_receive_ns, cmd.t_receive_ns));
            let stamps = RemoteStamps {
                r_in,
                r_pub,
                r_out: common::clock::now_ns(),
            };
            cmd.encode_into(&mut buf[..len]);
            buf[len..].copy_from_slice(&stamps.encode());
            forward::put(&publisher, buf).map_err(BridgeError::zenoh("put a torque"))?;
            count.forwarded();
        }
    }
    Ok(Forwarded {
        stream: count.finish(),
        rt,
        round_trip: None,
        fates: (Vec::new(), false),
    })
}

/// The plant's telemetry, in from the network, for this host's watchers.
fn telemetry_in(
    cfg: &Config,
    session: &zenoh::Session,
    key: &str,
) -> Result<StreamReport, BridgeError> {
    let publisher = TelemetryPublisher::open(cfg)?;
    let sub = session
        .declare_subscriber(key.to_string())
        .with(zenoh::handlers::RingChannel::new(4))
        .wait()
        .map_err(BridgeError::zenoh("telemetry subscriber"))?;
    let mut count = StreamCount::new("telemetry", "from-zenoh");
    while !common::signals::stop_requested() {
        let Ok(Some(sample)) = sub.recv_timeout(POLL) else {
            continue;
        };
        match TelemetrySnapshot::decode(&sample.payload().to_bytes()) {
            Ok(s) => {
                publisher.publish(&s)?;
                count.forwarded();
            }
            Err(_) => count.undecodable(),
        }
    }
    Ok(count.finish())
}
