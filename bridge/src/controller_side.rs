//! The bridge on the controller's host. To the controller it is the plant:
//! it creates the loop's iceoryx2 services (with the contract the plant's
//! side answered), publishes the states and subscribes to the torques. To
//! the network it forwards states in, torques out (with this host's stamps
//! after them) and telemetry in.

use crate::forward::{
    self, spawn, Forwarded, OutStream, SeqStamps, SideThreads, StreamCount, POLL,
};
use crate::netfaults::Injector;
use crate::stamps::{RemoteStamps, REMOTE_STAMPS_LEN};
use crate::{BridgeError, BridgeOptions, LoopKeys};
use loop_core::robot::MAX_JOINTS;
use loop_core::wire::{torque_command_size, JointState, TelemetrySnapshot, TorqueCommand};
use loop_core::wire_bytes::WireBytes;
use loop_core::Config;
use loop_platform::health::Heartbeat;
use loop_stats::bridge_report::{BridgeReport, BridgeSide, StreamReport};
use loop_transport::{create_node, LoopServices, TelemetryPublisher};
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
        move |rt, hb| states_in::<N>(&cfg, &s, &key, &rx, &opts, (rt, hb))
    })?;
    let torque = spawn(cfg, "torque-out", {
        let (cfg, s, rx, key) = (
            cfg.clone(),
            session.clone(),
            received.clone(),
            keys.torque.clone(),
        );
        let wait = opts.wait;
        move |rt, hb| torques_out::<N>(&cfg, &s, &key, &rx, wait, (rt, hb))
    })?;
    let telemetry = forward::spawn_telemetry("telemetry-in", {
        let (cfg, s, key) = (cfg.clone(), session.clone(), keys.telemetry.clone());
        move || telemetry_in(&cfg, &s, &key)
    })?;
    let mut report = crate::report_base(cfg, BridgeSide::ControllerSide, &keys, opts);
    let threads = SideThreads {
        state,
        torque,
        telemetry,
    };
    let (state, _) = forward::finish_side(cfg, threads, &mut report)?;
    (report.fates, report.fates_truncated) = state.fates;
    crate::close(session);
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
        if loop_platform::signals::stop_requested() {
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
    (rt, alive): (Vec<String>, Heartbeat),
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
    while !loop_platform::signals::stop_requested() {
        alive.beat();
        let Ok(Some(sample)) = sub.recv_timeout(POLL) else {
            continue;
        };
        let r_in = loop_platform::clock::now_ns();
        let Ok(mut st) = <JointState<N> as WireBytes>::decode(&sample.payload().to_bytes()) else {
            count.undecodable();
            continue;
        };
        if !inject.admit(st.seq, st.trial, st.index, r_in) {
            count.dropped();
            continue;
        }
        st.t_publish_ns = loop_platform::clock::now_ns();
        received.put(st.seq, r_in, st.t_publish_ns);
        loop_transport::send(&publisher, &notifier, st)?;
        count.forwarded();
    }
    Ok(Forwarded {
        stream: count.finish(),
        rt,
        round_trip: None,
        fates: inject.into_fates(),
    })
}

/// The controller's torques, out to the network, each with this host's
/// stamps after it (`received` holds the state's arrival).
fn torques_out<const N: usize>(
    cfg: &Config,
    session: &zenoh::Session,
    key: &str,
    received: &SeqStamps,
    wait: std::time::Duration,
    (rt, alive): (Vec<String>, Heartbeat),
) -> Result<Forwarded, BridgeError> {
    let (node, _) = create_node(&cfg.services, "bridge-torque-out")?;
    let s = LoopServices::<N>::open(&node, cfg, wait, false)?;
    let len = <TorqueCommand<N> as WireBytes>::LEN;
    // Sized for the most joints the loop is built for, used for N.
    let mut buf = [0u8; torque_command_size(MAX_JOINTS) + REMOTE_STAMPS_LEN];
    let buf = &mut buf[..len + REMOTE_STAMPS_LEN];
    let names = OutStream {
        name: "torque",
        subscriber: "torque subscriber",
        listener: "torque listener",
        publisher: "torque publisher",
        receive: "receive a torque",
        put: "put a torque",
    };
    let encode = |cmd: &TorqueCommand<N>, buf: &mut [u8]| {
        let (r_in, r_pub) = received
            .get(cmd.seq)
            .unwrap_or((cmd.t_receive_ns, cmd.t_receive_ns));
        let stamps = RemoteStamps {
            r_in,
            r_pub,
            r_out: loop_platform::clock::now_ns(),
        };
        cmd.encode_into(&mut buf[..len]);
        buf[len..].copy_from_slice(&stamps.encode());
    };
    let out = forward::loop_stream_out(
        (&s.torque, &s.torque_event),
        session,
        key,
        names,
        (buf, &alive),
        encode,
    )?;
    Ok(Forwarded { rt, ..out })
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
    while !loop_platform::signals::stop_requested() {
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
