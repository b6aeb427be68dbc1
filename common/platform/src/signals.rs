//! SIGINT/SIGTERM handling for clean shutdown: the handler only sets a
//! flag; the loops check it once per tick and finish the tick first.

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    SIGNAL.store(sig, Ordering::SeqCst);
    STOP.store(true, Ordering::SeqCst);
}

/// Installs the SIGINT and SIGTERM handlers (without SA_RESTART, so blocking
/// sleeps and waits return early with EINTR and the loop sees the flag).
pub fn install_stop_handlers() -> std::io::Result<()> {
    crate::sys::install_signal_handler(&[libc::SIGINT, libc::SIGTERM], on_signal)
}

/// True once SIGINT or SIGTERM arrived (or [`request_stop`] was called).
#[inline]
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// The signal that requested the stop (0 if none).
pub fn stop_signal() -> i32 {
    SIGNAL.load(Ordering::Relaxed)
}

/// Requests a stop from inside the process.
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}
