//! The network's floor: a ping-pong between two hosts written with the
//! zenoh API alone (no iceoryx2, no loop), with the loop's payload sizes
//! and QoS. A ping is a state's size; a pong is a torque's with the
//! bridge's stamps. The session comes from the same `[bridge]` section as
//! the bridge's, so the floor crosses the same link, TLS included.

use loop_stats::bridge_report::FloorReport;
use loop_stats::LatencyHistogram;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Bytes of a ping: a state of `joints` joints on the wire.
pub fn ping_bytes(joints: usize) -> usize {
    loop_core::wire::joint_state_size(joints)
}

/// Bytes of a pong: a torque of `joints` joints with the bridge's stamps.
pub fn pong_bytes(joints: usize) -> usize {
    loop_core::wire::torque_command_size(joints) + crate::stamps::REMOTE_STAMPS_LEN
}

fn keys(prefix: &str) -> (String, String) {
    (
        format!("{prefix}/floor/ping"),
        format!("{prefix}/floor/pong"),
    )
}

/// Answers every ping with a pong (of a torque of `joints`) until
/// SIGINT/SIGTERM.
pub fn pong(session: &zenoh::Session, prefix: &str, joints: usize) -> Result<u64, zenoh::Error> {
    let (ping, pong) = keys(prefix);
    let publisher = crate::forward::loop_publisher(session, &pong)?;
    let sub = crate::forward::loop_subscriber(session, &ping)?;
    let mut answered = 0;
    let mut reply = vec![0u8; pong_bytes(joints)];
    while !loop_platform::signals::stop_requested() {
        if let Ok(Some(s)) = sub.recv_timeout(Duration::from_millis(100)) {
            let b = s.payload().to_bytes();
            reply[..8].copy_from_slice(&b[..8.min(b.len())]);
            publisher.put(reply.clone()).wait()?;
            answered += 1;
        }
    }
    Ok(answered)
}

/// Sends `count` pings, one per `period`, each waiting up to `timeout`
/// for its pong; the round trips, with the lost ones counted. A ping is a
/// state of `joints` joints.
pub fn ping(
    session: &zenoh::Session,
    prefix: &str,
    joints: usize,
    count: u64,
    period: Duration,
    timeout: Duration,
) -> Result<FloorReport, zenoh::Error> {
    let (ping, pong) = keys(prefix);
    let publisher = crate::forward::loop_publisher(session, &ping)?;
    let sub = crate::forward::loop_subscriber(session, &pong)?;
    // The first pong says the other side listens: the link is up.
    let ready = Instant::now() + Duration::from_secs(20);
    let mut payload = vec![0u8; ping_bytes(joints)];
    loop {
        publisher.put(payload.clone()).wait()?;
        if sub.recv_timeout(Duration::from_millis(200))?.is_some() || Instant::now() > ready {
            break;
        }
    }
    while sub.try_recv()?.is_some() {}
    let mut h = LatencyHistogram::new();
    let (mut lost, start) = (0, Instant::now());
    for n in 1..=count {
        let due = start + period * n as u32;
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
        payload[..8].copy_from_slice(&n.to_le_bytes());
        let t0 = Instant::now();
        publisher.put(payload.clone()).wait()?;
        let got = loop {
            match sub.recv_deadline(t0 + timeout)? {
                Some(s) if s.payload().to_bytes()[..8] == n.to_le_bytes() => break true,
                Some(_) => continue,
                None => break false,
            }
        };
        if got {
            h.record(t0.elapsed().as_nanos() as u64);
        } else {
            lost += 1;
        }
    }
    Ok(FloorReport {
        ping_bytes: ping_bytes(joints),
        pong_bytes: pong_bytes(joints),
        sent: count,
        lost,
        round_trip: h.summary(),
    })
}
