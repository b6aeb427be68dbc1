//! Real-time setup of one process (docs/design.md, "Real-time setup"): pinning, SCHED_FIFO,
//! memory locking, timer slack, stack prefault and /dev/cpu_dma_latency.
//!
//! Everything is requested; whatever the OS refuses is reported, and only
//! `strict` turns a refusal into an error.

use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::Write;

/// What to ask the OS for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtRequest {
    /// Core to pin the calling thread to.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority for the calling thread (None: keep SCHED_OTHER).
    pub fifo_priority: Option<i32>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at 0 while the returned guard lives.
    pub dma_latency: bool,
    /// Fail on any refusal.
    pub strict: bool,
}

impl RtRequest {
    /// The request for the plant or the controller, from the `[rt]` config.
    pub fn from_config(rt: &loop_core::config::RtConfig, plant: bool) -> Self {
        let (cpu, prio) = if plant {
            (rt.plant_cpu, rt.plant_priority)
        } else {
            (rt.controller_cpu, rt.controller_priority)
        };
        RtRequest {
            cpu: usize::try_from(cpu).ok(),
            fifo_priority: (prio > 0).then_some(prio),
            lock_memory: rt.lock_memory,
            dma_latency: rt.dma_latency,
            strict: rt.strict,
        }
    }
}

/// Outcome of one request.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtItem {
    /// What was asked (`pin`, `sched-fifo`, ...).
    pub what: String,
    /// The requested value.
    pub requested: String,
    /// Granted?
    pub granted: bool,
    /// The OS's answer when refused, or a note.
    pub detail: String,
}

/// What the OS granted and refused.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtReport {
    /// One entry per request, in order.
    pub items: Vec<RtItem>,
}

impl RtReport {
    /// Requests that were refused.
    pub fn refused(&self) -> impl Iterator<Item = &RtItem> {
        self.items.iter().filter(|i| !i.granted)
    }

    /// One line per item, `granted`/`REFUSED`.
    pub fn lines(&self) -> Vec<String> {
        self.items
            .iter()
            .map(|i| {
                format!(
                    "{:<16} {:<12} {}{}",
                    i.what,
                    i.requested,
                    if i.granted { "granted" } else { "REFUSED" },
                    if i.detail.is_empty() {
                        String::new()
                    } else {
                        format!(" ({})", i.detail)
                    }
                )
            })
            .collect()
    }
}

/// A refusal under strict mode.
#[derive(Debug, thiserror::Error)]
#[error("real-time setup refused under --strict: {what} {requested}: {detail}")]
pub struct RtRefused {
    /// What was refused.
    pub what: String,
    /// Requested value.
    pub requested: String,
    /// The OS's answer.
    pub detail: String,
}

/// Holds what must stay alive for the run (the cpu_dma_latency descriptor).
#[derive(Debug)]
pub struct RtGuard {
    _dma: Option<File>,
    /// The report.
    pub report: RtReport,
}

/// Applies the request to the calling thread and process. Call it after the
/// shared memory is mapped (mlockall then covers it) and before the loop.
pub fn apply(req: &RtRequest) -> Result<RtGuard, RtRefused> {
    let mut report = RtReport::default();
    let mut push = |what: &str, requested: String, res: Result<String, String>| {
        let (granted, detail) = match res {
            Ok(d) => (true, d),
            Err(d) => (false, d),
        };
        report.items.push(RtItem {
            what: what.into(),
            requested,
            granted,
            detail,
        });
    };

    if let Some(cpu) = req.cpu {
        let ok = pin_to(cpu);
        push(
            "pin",
            format!("cpu {cpu}"),
            if ok {
                Ok(String::new())
            } else {
                Err("sched_setaffinity failed".into())
            },
        );
    }
    if let Some(prio) = req.fifo_priority {
        push(
            "sched-fifo",
            format!("prio {prio}"),
            crate::sys::set_scheduler(Some(prio))
                .map(|()| String::new())
                .map_err(|e| e.to_string()),
        );
    }
    if req.lock_memory {
        use rustix::mm::{mlockall, MlockAllFlags};
        push(
            "mlockall",
            "current+future".into(),
            mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE)
                .map(|()| String::new())
                .map_err(|e| e.to_string()),
        );
    }
    // glibc for every other thread: never give memory back to the system
    // (no trim), and never serve a large block by its own mmap, so that a
    // free or an allocation cannot become a system call and a page fault.
    let (trim, mmap) = crate::sys::malloc_keep_memory();
    push(
        "malloc",
        "M_TRIM_THRESHOLD -1, M_MMAP_MAX 0".into(),
        if trim == 1 && mmap == 1 {
            Ok(String::new())
        } else {
            Err(format!("mallopt returned {trim} and {mmap}"))
        },
    );
    push(
        "timer-slack",
        "1 ns".into(),
        rustix::thread::set_current_timer_slack(std::num::NonZeroU64::new(1))
            .map(|()| String::new())
            .map_err(|e| e.to_string()),
    );
    prefault_stack();
    push("stack-prefault", "256 KiB".into(), Ok(String::new()));
    let mut dma = None;
    if req.dma_latency {
        match std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
        {
            Ok(mut f) => match f.write_all(&0i32.to_ne_bytes()) {
                Ok(()) => {
                    dma = Some(f);
                    push(
                        "cpu-dma-latency",
                        "0 us".into(),
                        Ok("held open for the run".into()),
                    );
                }
                Err(e) => push("cpu-dma-latency", "0 us".into(), Err(e.to_string())),
            },
            Err(e) => push("cpu-dma-latency", "0 us".into(), Err(e.to_string())),
        }
    }
    if req.strict {
        if let Some(r) = report.refused().next() {
            return Err(RtRefused {
                what: r.what.clone(),
                requested: r.requested.clone(),
                detail: r.detail.clone(),
            });
        }
    }
    Ok(RtGuard { _dma: dma, report })
}

/// Pins the calling thread to `cpu`; false when the kernel refuses it.
pub fn pin_to(cpu: usize) -> bool {
    // core_affinity panics (libc CPU_SET) past CPU_SETSIZE: refuse before calling it.
    cpu < rustix::thread::CpuSet::MAX_CPU
        && core_affinity::set_for_current(core_affinity::CoreId { id: cpu })
}

/// Makes the calling thread a housekeeping thread: SCHED_OTHER (whatever
/// policy it inherited from its creator or from `chrt`/`CPUSchedulingPolicy=`)
/// on `cpus`. Every thread but the real-time one calls it first thing.
pub fn become_housekeeping(cpus: &[usize]) -> Result<(), String> {
    crate::sys::set_scheduler(None).map_err(|e| format!("sched_setscheduler(SCHED_OTHER): {e}"))?;
    if cpus.is_empty() {
        return Ok(());
    }
    let mut set = rustix::thread::CpuSet::new();
    for &c in cpus
        .iter()
        .filter(|&&c| c < rustix::thread::CpuSet::MAX_CPU)
    {
        set.set(c);
    }
    rustix::thread::sched_setaffinity(None, &set).map_err(|e| {
        format!(
            "sched_setaffinity({}): {e}",
            loop_core::config::cpu_list(cpus),
        )
    })
}

/// Spawns a named housekeeping thread: it runs `f` after
/// [`become_housekeeping`] (a refusal is printed, not fatal).
pub fn spawn_housekeeping<T: Send + 'static>(
    name: &str,
    cpus: Vec<usize>,
    f: impl FnOnce() -> T + Send + 'static,
) -> std::io::Result<std::thread::JoinHandle<T>> {
    let who = name.to_string();
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            if let Err(e) = become_housekeeping(&cpus) {
                eprintln!("{who}: warning: housekeeping placement refused: {e}");
            }
            f()
        })
}

/// The kernel's real-time throttling, as "R us per P us" (`unknown` when
/// /proc cannot be read).
pub fn rt_throttling() -> String {
    let read = |f: &str| {
        std::fs::read_to_string(format!("/proc/sys/kernel/{f}")).map(|s| s.trim().to_string())
    };
    match (read("sched_rt_runtime_us"), read("sched_rt_period_us")) {
        (Ok(r), Ok(p)) => format!("{r} us per {p} us"),
        _ => "unknown".into(),
    }
}

/// Touches 256 KiB of stack so that the loop never page-faults on it.
#[inline(never)]
pub fn prefault_stack() {
    let mut buf = [0u8; 256 * 1024];
    // Through black_box, so that the writes are not optimised away.
    let pages = std::hint::black_box(&mut buf);
    for i in (0..pages.len()).step_by(4096) {
        pages[i] = 1;
    }
    std::hint::black_box(&buf);
}

/// The CPUs of the calling thread's affinity mask (None if it cannot be read).
pub fn inherited_cpus() -> Option<Vec<usize>> {
    let set = rustix::thread::sched_getaffinity(None).ok()?;
    Some(
        (0..rustix::thread::CpuSet::MAX_CPU)
            .filter(|&c| set.is_set(c))
            .collect(),
    )
}

/// Warnings for configured cores outside the CPU mask this process
/// inherited (none when the mask cannot be read).
pub fn affinity_warnings(rt: &loop_core::config::RtConfig) -> Vec<String> {
    inherited_cpus()
        .map(|mask| rt.affinity_warnings(&mask))
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_are_reported_and_strict_fails() {
        // Pinning to a core that does not exist is always refused.
        let req = RtRequest {
            cpu: Some(1000),
            fifo_priority: None,
            lock_memory: false,
            dma_latency: false,
            strict: false,
        };
        let g = apply(&req).unwrap();
        let pin = &g.report.items[0];
        assert_eq!(pin.what, "pin");
        assert!(!pin.granted);
        assert!(g.report.lines()[0].contains("REFUSED"));
        let strict = RtRequest {
            strict: true,
            ..req
        };
        let e = apply(&strict).unwrap_err();
        assert!(e.to_string().contains("pin"), "{e}");
        // Past CPU_SETSIZE: refused, not a panic.
        let far = RtRequest {
            cpu: Some(1 << 20),
            ..req
        };
        assert!(!apply(&far).unwrap().report.items[0].granted);
    }
}
