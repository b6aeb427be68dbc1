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
    pub fn from_config(rt: &crate::config::RtConfig, plant: bool) -> Self {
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

fn errno_text() -> String {
    std::io::Error::last_os_error().to_string()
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
        // core_affinity panics (libc CPU_SET) past CPU_SETSIZE: refuse before calling it.
        let ok = cpu < libc::CPU_SETSIZE as usize
            && core_affinity::set_for_current(core_affinity::CoreId { id: cpu });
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
        let param = libc::sched_param {
            sched_priority: prio,
        };
        // SAFETY: pid 0 is the calling thread; param is valid.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        push(
            "sched-fifo",
            format!("prio {prio}"),
            if rc == 0 {
                Ok(String::new())
            } else {
                Err(errno_text())
            },
        );
    }
    if req.lock_memory {
        // SAFETY: plain syscall.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        push(
            "mlockall",
            "current+future".into(),
            if rc == 0 {
                Ok(String::new())
            } else {
                Err(errno_text())
            },
        );
    }
    // glibc for every other thread: never give memory back to the system
    // (no trim), and never serve a large block by its own mmap, so that a
    // free or an allocation cannot become a system call and a page fault.
    // SAFETY: plain library calls with documented parameters.
    let trim = unsafe { libc::mallopt(libc::M_TRIM_THRESHOLD, -1) };
    // SAFETY: as above.
    let mmap = unsafe { libc::mallopt(libc::M_MMAP_MAX, 0) };
    push(
        "malloc",
        "M_TRIM_THRESHOLD -1, M_MMAP_MAX 0".into(),
        if trim == 1 && mmap == 1 {
            Ok(String::new())
        } else {
            Err(format!("mallopt returned {trim} and {mmap}"))
        },
    );
    // SAFETY: plain prctl; 1 ns slack.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    push(
        "timer-slack",
        "1 ns".into(),
        if rc == 0 {
            Ok(String::new())
        } else {
            Err(errno_text())
        },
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

/// Makes the calling thread a housekeeping thread: SCHED_OTHER (whatever
/// policy it inherited from its creator or from `chrt`/`CPUSchedulingPolicy=`)
/// on `cpus`. Every thread but the real-time one calls it first thing.
pub fn become_housekeeping(cpus: &[usize]) -> Result<(), String> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; param is valid.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } != 0 {
        return Err(format!("sched_setscheduler(SCHED_OTHER): {}", errno_text()));
    }
    if cpus.is_empty() {
        return Ok(());
    }
    // SAFETY: a zeroed cpu_set_t is an empty set; CPU_SET is given in-range
    // cores only, and sched_setaffinity reads size_of::<cpu_set_t>() bytes.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc != 0 {
        return Err(format!(
            "sched_setaffinity({}): {}",
            crate::config::cpu_list(cpus),
            errno_text()
        ));
    }
    Ok(())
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

/// Touches 256 KiB of stack so that the loop never page-faults on it.
#[inline(never)]
pub fn prefault_stack() {
    let mut buf = [0u8; 256 * 1024];
    for i in (0..buf.len()).step_by(4096) {
        // SAFETY: in-bounds volatile write, only to force the page in.
        unsafe { std::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
    }
    std::hint::black_box(&buf);
}

/// The CPUs of the calling thread's affinity mask (None if it cannot be read).
pub fn inherited_cpus() -> Option<Vec<usize>> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_getaffinity
    // writes at most size_of::<cpu_set_t>() bytes into it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return None;
        }
        Some(
            (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| libc::CPU_ISSET(c, &set))
                .collect(),
        )
    }
}

/// Warnings for configured cores outside the CPU mask this process
/// inherited (none when the mask cannot be read).
pub fn affinity_warnings(rt: &crate::config::RtConfig) -> Vec<String> {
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
