//! The life of a loop process: its exit codes (documented in the README),
//! the error that ends it ([`ProcessError`]) and what it does first.

/// Success: the run completed (or was stopped by SIGINT/SIGTERM and shut down cleanly).
pub const OK: u8 = 0;
/// A runtime failure (I/O, iceoryx2, a refused integration).
pub const FAILURE: u8 = 1;
/// Bad configuration or command-line arguments.
pub const CONFIG: u8 = 2;
/// The peer was lost (controller dead or hung past the limit, plant silent past the watchdog).
pub const PEER_LOST: u8 = 3;
/// `--strict` and the OS refused part of the real-time setup.
pub const RT_REFUSED: u8 = 4;
/// Refused at connect: another plant/controller owns the prefix, or the peers' contracts differ.
pub const REFUSED_AT_CONNECT: u8 = 5;
/// `--resume` and the checkpoint was refused (damaged, other version, other configuration).
pub const CHECKPOINT_REFUSED: u8 = 6;
/// The hardware behind the plant failed; the run ended in the safe state.
pub const HARDWARE_FAILED: u8 = 7;

/// Why a plant or controller process ended with an error; maps to an exit code.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] loop_core::ConfigError),
    /// iceoryx2 or connection problem.
    #[error(transparent)]
    Ipc(#[from] crate::IpcError),
    /// Strict real-time setup refused.
    #[error(transparent)]
    Rt(#[from] loop_platform::rt::RtRefused),
    /// The loop's deadline timer could not be created.
    #[error(transparent)]
    Timer(#[from] loop_platform::deadline::TimerCreateError),
    /// The peer is gone.
    #[error("{0}")]
    PeerLost(String),
    /// The learning checkpoint was refused.
    #[error("{0}")]
    Checkpoint(String),
    /// Anything else (I/O, integration).
    #[error("{0}")]
    Other(String),
}

impl ProcessError {
    /// The exit code for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            ProcessError::Config(_) => CONFIG,
            ProcessError::Rt(_) => RT_REFUSED,
            ProcessError::PeerLost(_) => PEER_LOST,
            ProcessError::Checkpoint(_) => CHECKPOINT_REFUSED,
            ProcessError::Ipc(e) => e.exit_code(),
            ProcessError::Timer(_) | ProcessError::Other(_) => FAILURE,
        }
    }
}

/// A line on standard error prefixed `role: `, unless `quiet`: how the
/// loop's processes say what they do off the real-time path.
pub fn log_line(role: &str, quiet: bool, msg: impl AsRef<str>) {
    if !quiet {
        eprintln!("{role}: {}", msg.as_ref());
    }
}

/// What every loop process does first: install the SIGINT/SIGTERM
/// handlers, and print the placement warnings of `rt` (unless `quiet`),
/// each line prefixed with `name`.
pub fn prepare_process(
    name: &str,
    rt: &loop_core::config::RtConfig,
    quiet: bool,
) -> Result<(), ProcessError> {
    loop_platform::signals::install_stop_handlers()
        .map_err(|e| ProcessError::Other(format!("cannot install signal handlers: {e}")))?;
    if !quiet {
        for w in loop_platform::rt::affinity_warnings(rt) {
            eprintln!("{name}: warning: {w}");
        }
    }
    Ok(())
}

/// Writes a process's report as JSON to `path` (`-`: standard output; see
/// [`loop_platform::fsutil::write_report`]); the error names the file.
pub fn write_stats(
    path: &std::path::Path,
    report: &impl serde::Serialize,
) -> Result<(), ProcessError> {
    let text =
        serde_json::to_string_pretty(report).map_err(|e| ProcessError::Other(e.to_string()))?;
    loop_platform::fsutil::write_report(path, &text)
        .map_err(|e| ProcessError::Other(format!("cannot write {}: {e}", path.display())))
}

impl crate::IpcError {
    /// The exit code of a process this error ends: refused at connect, the
    /// peer never came, a clean stop, or a failure.
    pub fn exit_code(&self) -> u8 {
        use crate::IpcError;
        match self {
            IpcError::PlantAlreadyRunning { .. }
            | IpcError::ControllerAlreadyRunning { .. }
            | IpcError::ContractMismatch { .. }
            | IpcError::WireVersionMismatch { .. } => REFUSED_AT_CONNECT,
            IpcError::NoPlant { .. } => PEER_LOST,
            // Stopped by SIGINT/SIGTERM before the loop started: a clean stop.
            IpcError::Interrupted => OK,
            _ => FAILURE,
        }
    }
}
