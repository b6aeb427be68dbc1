//! The bridge on the plant's host. To the plant it is the controller: it
//! subscribes to the states and publishes the torques on the plant's
//! iceoryx2 services. To the network it answers the loop contract and
//! forwards states out, torques in (with their stamps laid into this
//! host's clock) and telemetry out.

use crate::forward::{
    self, pack_tick, spawn, unpack_tick, Forwarded, OutStream, SeqStamps, SideThreads, StreamCount,
    POLL,
};
use crate::netfaults::Injector;
use crate::stamps::{into_plant_clock, network_round_trip, RemoteStamps, REMOTE_STAMPS_LEN};
use crate::{BridgeError, BridgeOptions, LoopKeys};
use loop_core::robot::MAX_JOINTS;
use loop_core::wire::{joint_state_size, JointState, TorqueCommand};
use loop_core::wire_bytes::WireBytes;
use loop_core::Config;
use loop_platform::health::Heartbeat;
use loop_stats::bridge_report::{BridgeSide, StreamReport};
use loop_stats::LatencyHistogram;
use loop_transport::{create_node, LoopServices, TelemetryWatcher};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use zenoh::Wait;

/// Runs the plant-side bridge until SIGINT/SIGTERM, with samples of the
/// configured robot's joint count.
pub fn run(
    cfg: &Config,
    opts: &BridgeOptions,
) -> Result<loop_stats::bridge_report::BridgeReport, BridgeError> {
    let joints = crate::joints(cfg)?;
    loop_core::with_joint_count!(joints, N => run_of::<N>(cfg, opts),
        _ => Err(loop_core::robot::RobotError::TooManyJoints(joints).into()))
}

/// [`run`] with samples of `N` joints.
fn run_of<const N: usize>(
    cfg: &Config,
    opts: &BridgeOptions,
) -> Result<loop_stats::bridge_report::BridgeReport, BridgeError> {
    let (node, _) = create_node(&cfg.services, "bridge-plant-side")?;
    // The plant's contract must be ours: refused here, with every difference.
    let _services = LoopServices::<N>::open(&node, cfg, opts.wait, true)?;
    let session = crate::session::open(&cfg.bridge, opts.connect_timeout)?;
    let keys = LoopKeys::new(cfg);
    crate::contract::refuse_if_served(&session, &keys.contract)?;
    let queries = Arc::new(AtomicU64::new(0));
    let contract = crate::contract::encode(cfg);
    let _queryable = {
        let (queries, key, contract) = (queries.clone(), keys.contract.clone(), contract.clone());
        session
            .declare_queryable(keys.contract.clone())
            .callback(move |q| {
                queries.fetch_add(1, Ordering::Relaxed);
                let _ = q.reply(key.clone(), contract.clone()).wait();
            })
            .wait()
            .map_err(BridgeError::zenoh("declare the contract queryable"))?
    };
    eprintln!(
        "loop-bridge: plant side up: {} (contract served on {})",
        keys.state, keys.contract
    );
    let sent = Arc::new(SeqStamps::default());
    let state = spawn(cfg, "state-out", {
        let (cfg, s, sent, key) = (
            cfg.clone(),
            session.clone(),
            sent.clone(),
            keys.state.clone(),
        );
        let wait = opts.wait;
        move |rt, hb| states_out::<N>(&cfg, &s, &key, &sent, wait, (rt, hb))
    })?;
    let torque = spawn(cfg, "torque-in", {
        let (cfg, s, sent, key) = (
            cfg.clone(),
            session.clone(),
            sent.clone(),
            keys.torque.clone(),
        );
        let opts = opts.clone();
        move |rt, hb| torques_in::<N>(&cfg, &s, &key, &sent, &opts, (rt, hb))
    })?;
    let telemetry = forward::spawn_telemetry("telemetry-out", {
        let (cfg, s, key) = (cfg.clone(), session.clone(), keys.telemetry.clone());
        move || telemetry_out(&cfg, &s, &key)
    })?;
    let mut report = crate::report_base(cfg, BridgeSide::PlantSide, &keys, opts);
    let threads = SideThreads {
        state,
        torque,
        telemetry,
    };
    let (_, torque) = forward::finish_side(cfg, threads, &mut report)?;
    report.contract_queries = queries.load(Ordering::Relaxed);
    report.network_round_trip = torque
        .round_trip
        .filter(|h| !h.is_empty())
        .map(|h| h.summary());
    (report.fates, report.fates_truncated) = torque.fates;
    crate::close(session);
    Ok(report)
}

/// The plant's states, out to the network, each stamped in `sent` as it leaves.
fn states_out<const N: usize>(
    cfg: &Config,
    session: &zenoh::Session,
    key: &str,
    sent: &SeqStamps,
    wait: std::time::Duration,
    (rt, alive): (Vec<String>, Heartbeat),
) -> Result<Forwarded, BridgeError> {
    let (node, _) = create_node(&cfg.services, "bridge-state-out")?;
    let s = LoopServices::<N>::open(&node, cfg, wait, false)?;
    // Sized for the most joints the loop is built for, used for N.
    let mut buf = [0u8; joint_state_size(MAX_JOINTS)];
    let buf = &mut buf[..<JointState<N> as WireBytes>::LEN];
    let names = OutStream {
        name: "state",
        subscriber: "state subscriber",
        listener: "state listener",
        publisher: "state publisher",
        receive: "receive a state",
        put: "put a state",
    };
    let encode = |st: &JointState<N>, buf: &mut [u8]| {
        st.encode_into(buf);
        sent.put(
            st.seq,
            loop_platform::clock::now_ns(),
            pack_tick(st.trial, st.index),
        );
    };
    let out = forward::loop_stream_out(
        (&s.state, &s.state_event),
        session,
        key,
        names,
        (buf, &alive),
        encode,
    )?;
    Ok(Forwarded { rt, ..out })
}

/// The controller's torques, in from the network: stamps into this host's
/// clock, the injected faults, then to the plant.
fn torques_in<const N: usize>(
    cfg: &Config,
    session: &zenoh::Session,
    key: &str,
    sent: &SeqStamps,
    opts: &BridgeOptions,
    (rt, alive): (Vec<String>, Heartbeat),
) -> Result<Forwarded, BridgeError> {
    let (node, _) = create_node(&cfg.services, "bridge-torque-in")?;
    let s = LoopServices::<N>::open(&node, cfg, opts.wait, false)?;
    // The controller's ports: a controller already running on this host is
    // refused here (ControllerAlreadyRunning). Their state side stays idle;
    // the state-out thread reads the states.
    let ports = loop_transport::ControllerPorts::new(&s, &cfg.services.prefix)?;
    let sub =
        forward::loop_subscriber(session, key).map_err(BridgeError::zenoh("torque subscriber"))?;
    let mut inject = Injector::new(opts.faults);
    let mut rtt = LatencyHistogram::new();
    let mut count = StreamCount::new("torque", "from-zenoh");
    while !loop_platform::signals::stop_requested() {
        alive.beat();
        let Ok(Some(sample)) = sub.recv_timeout(POLL) else {
            continue;
        };
        let t_in = loop_platform::clock::now_ns();
        let bytes = sample.payload().to_bytes();
        let (cmd, stamps) = match decode_torque::<N>(&bytes) {
            Some(v) => v,
            None => {
                count.undecodable();
                continue;
            }
        };
        let mut cmd = cmd;
        let tick = match sent.get(cmd.seq) {
            Some((t_fwd, tick)) => {
                rtt.record(network_round_trip(t_fwd, t_in, &stamps));
                into_plant_clock(&mut cmd, &stamps, t_fwd);
                unpack_tick(tick)
            }
            // Too old for the table: the plant will find it stale.
            None => {
                (cmd.t_receive_ns, cmd.t_send_ns) = (t_in, t_in);
                (cmd.trial, 0)
            }
        };
        if !inject.admit(cmd.seq, tick.0, tick.1, t_in) {
            count.dropped();
            continue;
        }
        loop_transport::send(&ports.torque_pub, &ports.torque_notifier, cmd)?;
        count.forwarded();
    }
    Ok(Forwarded {
        stream: count.finish(),
        rt,
        round_trip: Some(rtt),
        fates: inject.into_fates(),
    })
}

/// A torque and the remote bridge's stamps, or None for another length.
pub(crate) fn decode_torque<const N: usize>(b: &[u8]) -> Option<(TorqueCommand<N>, RemoteStamps)> {
    let len = <TorqueCommand<N> as WireBytes>::LEN;
    if b.len() != len + REMOTE_STAMPS_LEN {
        return None;
    }
    let cmd = <TorqueCommand<N> as WireBytes>::decode(&b[..len]).ok()?;
    Some((cmd, RemoteStamps::decode(&b[len..])?))
}

/// The plant's telemetry, out to the network (a normal-priority thread).
fn telemetry_out(
    cfg: &Config,
    session: &zenoh::Session,
    key: &str,
) -> Result<StreamReport, BridgeError> {
    let watcher = TelemetryWatcher::attach(cfg)?;
    let publisher = session
        .declare_publisher(key.to_string())
        .wait()
        .map_err(BridgeError::zenoh("telemetry publisher"))?;
    let mut buf = vec![0u8; loop_core::wire::TelemetrySnapshot::LEN];
    let mut pool = forward::PayloadPool::new(buf.len());
    let mut count = StreamCount::new("telemetry", "to-zenoh");
    while !loop_platform::signals::stop_requested() {
        std::thread::sleep(POLL);
        if let Some(s) = watcher.newest()? {
            s.encode_into(&mut buf);
            forward::put(&publisher, &mut pool, &buf)
                .map_err(BridgeError::zenoh("put telemetry"))?;
            count.forwarded();
        }
    }
    Ok(count.finish())
}
