//! The plant's side of the handshake with a controller: wait until one
//! is connected, and say goodbye when the run ends.

use loop_core::cycle::PlantExit;
use loop_core::protocol::{self, StateKind, StateTimes};
use loop_platform::clock;
use loop_platform::health::Heartbeat;
use loop_transport::process::ProcessError;
use loop_transport::{self as ipc, LoopServices, PlantPorts};
use std::time::Duration;

/// Waits until a controller has a torque publisher and a state subscriber.
pub(crate) fn wait_for_controller<const N: usize>(
    s: &LoopServices<N>,
    timeout_s: f64,
    heartbeat: &Heartbeat,
) -> Result<(), ProcessError> {
    let start = std::time::Instant::now();
    loop {
        heartbeat.beat();
        let (torque_pubs, _) = ipc::connected(&s.torque);
        let (_, state_subs) = ipc::connected(&s.state);
        if torque_pubs >= 1 && state_subs >= 1 {
            return Ok(());
        }
        if loop_platform::signals::stop_requested() {
            return Err(ProcessError::Ipc(ipc::IpcError::Interrupted));
        }
        if start.elapsed().as_secs_f64() > timeout_s {
            return Err(ProcessError::PeerLost(format!(
                "no controller connected within {timeout_s} s"
            )));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Tells the peer the run is complete, or that the plant is shutting down,
/// and gives it a moment to read that before the ports go away.
pub(crate) fn say_goodbye<const N: usize>(
    ports: &PlantPorts<N>,
    exit: PlantExit,
    seq: u64,
    missed: u64,
) {
    let kind = match exit {
        PlantExit::Completed => StateKind::RunComplete,
        _ => StateKind::Shutdown,
    };
    let now = clock::now_ns();
    let misses = missed.min(u32::MAX as u64) as u32;
    let goodbye = protocol::state(kind, seq, StateTimes::all(now), [0.0; N], [0.0; N], misses);
    // Before the first tick (the hardware failed to come up) no sample has
    // shown that the controller's ports are joined to the plant's: a single
    // goodbye can be sent before they are, and be lost. It is repeated for
    // 100 ms then; after a tick, once is enough.
    let sends = if seq == 0 { 25 } else { 1 };
    for _ in 0..sends {
        let _ = ipc::send(&ports.state_pub, &ports.state_notifier, goodbye);
        std::thread::sleep(Duration::from_millis(4));
    }
    std::thread::sleep(Duration::from_millis(16));
}
