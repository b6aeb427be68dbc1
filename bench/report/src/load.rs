//! The background load beside a measured run, and what it did.

use serde::{Deserialize, Serialize};

/// Kind of background load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum LoadKind {
    /// No load.
    None,
    /// Busy loops, one thread per load core.
    Cpu,
    /// Memory streaming (32 MiB copies), one thread per load core: cache and bus pressure.
    Memory,
    /// System-call storm (getppid, stat, sched_yield), one thread per load core.
    Syscalls,
    /// `stress-ng --cpu N --vm 1 --io 1` when installed.
    StressNg,
    /// Stall generator: one SCHED_FIFO 99 thread per load core that spins
    /// 2 ms every 250 ms, preempting the loop as a VM's stolen time does.
    Stalls,
    /// `hackbench` (scheduler and IPC load) when installed.
    Hackbench,
}

impl LoadKind {
    /// Every kind, for matrix sweeps.
    pub const ALL: [LoadKind; 7] = [
        Self::None,
        Self::Cpu,
        Self::Memory,
        Self::Syscalls,
        Self::StressNg,
        Self::Hackbench,
        Self::Stalls,
    ];

    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Cpu => "cpu",
            Self::Memory => "memory",
            Self::Syscalls => "syscalls",
            Self::StressNg => "stress-ng",
            Self::Hackbench => "hackbench",
            Self::Stalls => "stalls",
        }
    }
}

/// What ran as load.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoadReport {
    /// Kind asked for.
    pub kind: LoadKind,
    /// Cores it ran on.
    pub cpus: Vec<usize>,
    /// True when it ran; false when its tool is not installed.
    pub ran: bool,
    /// What ran, or why not.
    pub detail: String,
    /// Work units done (loop iterations, copies, syscalls) by built-in loads.
    pub work: u64,
}
