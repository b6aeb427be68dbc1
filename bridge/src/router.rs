//! `loop-bridge router`: a zenoh session in router mode on `[bridge]`'s
//! listen endpoints. The bridges of a site connect to it in client mode
//! (`bridge.mode = "client"`), and zenoh routes each key to its
//! subscribers: the router forwards what the bridges declare and holds no
//! loop state of its own, so a restarted router is a link outage to them.

use crate::BridgeError;
use loop_core::Config;
use loop_platform::health::{HealthThread, Heartbeat, StatusOut};
use std::time::Duration;

/// Runs the router until SIGINT or SIGTERM: READY=1 once it listens, then
/// the watchdog fed while its main loop turns.
pub fn run(cfg: &Config) -> Result<(), BridgeError> {
    let b = &cfg.bridge;
    if b.listen.is_empty() {
        return Err(loop_core::ConfigError::Invalid {
            key: "bridge.listen".into(),
            value: "[]".into(),
            rule: "a router needs at least one endpoint to listen on".into(),
        }
        .into());
    }
    let session = crate::session::open_router(b)?;
    eprintln!("loop-bridge: router up on {:?}", b.listen);
    let beat = Heartbeat::default();
    let mut status = Some(format!("router on {}", b.listen.join(", ")));
    let health = HealthThread::spawn(
        "router-health",
        loop_platform::cpus::housekeeping(&cfg.rt),
        vec![beat.clone()],
        loop_platform::health::notify_ready("loop-bridge"),
        loop_platform::sdnotify::watchdog_interval(),
        StatusOut::Stderr("loop-bridge: "),
        move || status.take(),
    )
    .map_err(|e| BridgeError::Other(format!("starting the health thread: {e}")))?;
    while !loop_platform::signals::stop_requested() {
        beat.beat();
        std::thread::sleep(Duration::from_millis(50));
    }
    health.stop();
    crate::close(session);
    Ok(())
}
