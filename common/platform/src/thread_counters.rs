//! Real-time hygiene counters of one thread: page faults, context switches
//! and system calls over the cycles of a real-time loop, after a warm-up.
//!
//! These are deterministic where timing is not: a cycle that touches a
//! fresh page adds a minor fault, one that blocks on a contended lock adds
//! a voluntary context switch, one that writes to a file adds a system call,
//! on any machine and under any load. `bench ci` gates on them.
//!
//! Sources, all read by the thread itself:
//! - `getrusage(RUSAGE_THREAD)`: minor and major faults, voluntary and
//!   involuntary context switches, user and system CPU time;
//! - `/proc/thread-self/io`: `syscr` and `syscw`, the read- and write-family
//!   system calls (task I/O accounting, free: the kernel counts them anyway);
//! - a `perf_event_open` counter on the `raw_syscalls:sys_enter` tracepoint,
//!   bound to this thread: every system call. It needs tracefs (for the
//!   tracepoint's id) and perf rights (root, or `perf_event_paranoid` ≤ -1);
//!   without them the total is `None` and the report says why.
//!
//! The loop calls [`ThreadCounterMeter::at_cycle`] once per cycle (a compare);
//! at the warm-up's end it takes one snapshot: `getrusage`, one `pread` of
//! the already open io file and one `read` of the counter. [`ThreadCounterMeter::finish`]
//! takes the second after the loop and subtracts the snapshots' own calls.

use serde::{Deserialize, Serialize};
use std::fs::File;
use std::os::fd::OwnedFd;
use std::os::unix::fs::FileExt;

/// Cycles a loop runs before the counters start (page-ins, first wake-ups).
pub const DEFAULT_WARMUP_CYCLES: u64 = 1000;

/// System calls that one snapshot pair adds to the tracepoint count: the
/// end snapshot's `getrusage`, `pread` and `read` (the start read counts itself).
const SNAPSHOT_SYSCALLS: u64 = 3;
/// Read-family calls the snapshot pair adds to `syscr`: the start snapshot's
/// `read` of the counter and its own `pread` (each file read reports the
/// count before itself).
const SNAPSHOT_READS_WITH_COUNTER: u64 = 2;

/// How the total of system calls was counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SyscallCounter {
    /// A per-thread perf counter on `raw_syscalls:sys_enter`: every call.
    Tracepoint,
    /// Not available (no tracefs, no perf rights): only `syscr` + `syscw`.
    #[default]
    Unavailable,
}

/// Counter values of one thread: at one moment, or the change between two.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ThreadCounters {
    /// Minor page faults (a page mapped without I/O: a fresh page).
    pub minor_faults: u64,
    /// Major page faults (a page read from disk).
    pub major_faults: u64,
    /// Voluntary context switches (the thread blocked).
    pub voluntary_switches: u64,
    /// Involuntary context switches (the thread was preempted).
    pub involuntary_switches: u64,
    /// CPU time the thread spent in user mode (ns).
    #[serde(default)]
    pub user_cpu_ns: u64,
    /// CPU time the thread spent in the kernel on its behalf (ns).
    #[serde(default)]
    pub system_cpu_ns: u64,
    /// Read-family system calls (`syscr`), when task I/O accounting exists.
    pub read_syscalls: Option<u64>,
    /// Write-family system calls (`syscw`), when task I/O accounting exists.
    pub write_syscalls: Option<u64>,
    /// Every system call, when the tracepoint counter is open.
    pub syscalls: Option<u64>,
}

/// What a real-time loop's thread did after its warm-up: the deltas the
/// CI gate reads, per cycle.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ThreadCounterReport {
    /// Cycles counted (after the warm-up).
    pub cycles: u64,
    /// Cycles left out before the counters started.
    pub warmup_cycles: u64,
    /// What the counters moved by in the counted cycles (`None`: not counted).
    #[serde(flatten)]
    pub counts: ThreadCounters,
    /// How `counts.syscalls` was counted.
    pub syscall_counter: SyscallCounter,
    /// Why the tracepoint counter is not available, if it is not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub syscall_counter_note: Option<String>,
}

impl ThreadCounterReport {
    /// `count` per counted cycle (0 when no cycle was counted).
    pub fn per_cycle(&self, count: u64) -> f64 {
        if self.cycles == 0 {
            0.0
        } else {
            count as f64 / self.cycles as f64
        }
    }
}

/// Counts one thread's hygiene over a loop; create it on that thread.
#[derive(Debug)]
pub struct ThreadCounterMeter {
    warmup_cycles: u64,
    io: Option<File>,
    counter: Option<OwnedFd>,
    counter_note: Option<String>,
    start: Option<(u64, ThreadCounters)>,
}

impl ThreadCounterMeter {
    /// Opens the io file and the system-call counter for the calling
    /// thread (before its loop: this allocates and opens files).
    pub fn new(warmup_cycles: u64) -> Self {
        let io = File::open("/proc/thread-self/io").ok();
        let (counter, counter_note) = match open_syscall_counter() {
            Ok(fd) => (Some(fd), None),
            Err(why) => (None, Some(why)),
        };
        ThreadCounterMeter {
            warmup_cycles,
            io,
            counter,
            counter_note,
            start: None,
        }
    }

    /// Call once per cycle with the cycles done so far; takes the start
    /// snapshot when the warm-up ends (a compare otherwise).
    #[inline]
    pub fn at_cycle(&mut self, cycles_done: u64) {
        if cycles_done == self.warmup_cycles && self.start.is_none() {
            self.start = Some((cycles_done, self.snapshot()));
        }
    }

    /// The counts since the warm-up's end (all zero when the loop never got there).
    pub fn finish(&mut self, cycles_done: u64) -> ThreadCounterReport {
        let note = self.counter_note.clone();
        let kind = if self.counter.is_some() {
            SyscallCounter::Tracepoint
        } else {
            SyscallCounter::Unavailable
        };
        let Some((from, a)) = self.start else {
            return ThreadCounterReport {
                warmup_cycles: self.warmup_cycles,
                syscall_counter: kind,
                syscall_counter_note: note,
                ..ThreadCounterReport::default()
            };
        };
        let b = self.snapshot();
        let reads_added = if self.counter.is_some() {
            SNAPSHOT_READS_WITH_COUNTER
        } else {
            1
        };
        let delta = |x: Option<u64>, y: Option<u64>, own: u64| {
            Some(y?.saturating_sub(x?).saturating_sub(own))
        };
        ThreadCounterReport {
            cycles: cycles_done - from,
            warmup_cycles: from,
            counts: ThreadCounters {
                minor_faults: b.minor_faults - a.minor_faults,
                major_faults: b.major_faults - a.major_faults,
                voluntary_switches: b.voluntary_switches - a.voluntary_switches,
                involuntary_switches: b.involuntary_switches - a.involuntary_switches,
                user_cpu_ns: b.user_cpu_ns.saturating_sub(a.user_cpu_ns),
                system_cpu_ns: b.system_cpu_ns.saturating_sub(a.system_cpu_ns),
                read_syscalls: delta(a.read_syscalls, b.read_syscalls, reads_added),
                write_syscalls: delta(a.write_syscalls, b.write_syscalls, 0),
                syscalls: delta(a.syscalls, b.syscalls, SNAPSHOT_SYSCALLS),
            },
            syscall_counter: kind,
            syscall_counter_note: note,
        }
    }

    /// Reads every counter of the calling thread (no allocation).
    pub fn snapshot(&self) -> ThreadCounters {
        let ru = crate::sys::thread_rusage();
        let (read_syscalls, write_syscalls) = self.io.as_ref().map_or((None, None), read_io);
        let syscalls = self.counter.as_ref().and_then(read_counter);
        ThreadCounters {
            minor_faults: ru.ru_minflt as u64,
            major_faults: ru.ru_majflt as u64,
            voluntary_switches: ru.ru_nvcsw as u64,
            involuntary_switches: ru.ru_nivcsw as u64,
            user_cpu_ns: timeval_ns(ru.ru_utime),
            system_cpu_ns: timeval_ns(ru.ru_stime),
            read_syscalls,
            write_syscalls,
            syscalls,
        }
    }
}

/// A `timeval` of `getrusage` in nanoseconds (negative fields read as 0).
fn timeval_ns(t: libc::timeval) -> u64 {
    let s = u64::try_from(t.tv_sec).unwrap_or(0);
    let us = u64::try_from(t.tv_usec).unwrap_or(0);
    s * 1_000_000_000 + us * 1000
}

/// `syscr` and `syscw` from an open `/proc/thread-self/io`, into a stack buffer.
fn read_io(f: &File) -> (Option<u64>, Option<u64>) {
    let mut buf = [0u8; 512];
    let Ok(n) = f.read_at(&mut buf, 0) else {
        return (None, None);
    };
    let text = std::str::from_utf8(&buf[..n]).unwrap_or("");
    let field = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.trim().parse().ok())
    };
    (field("syscr:"), field("syscw:"))
}

fn read_counter(fd: &OwnedFd) -> Option<u64> {
    let mut v = [0u8; 8];
    let n = rustix::io::read(fd, &mut v).ok()?;
    (n == 8).then(|| u64::from_ne_bytes(v))
}

/// Where tracefs may be mounted.
const TRACEFS: [&str; 2] = ["/sys/kernel/tracing", "/sys/kernel/debug/tracing"];

/// Mounts tracefs at /sys/kernel/tracing when it is not mounted and this
/// process may (root); the error says why the tracepoint counter stays off.
pub fn ensure_tracefs() -> Result<(), String> {
    if sys_enter_id().is_ok() {
        return Ok(());
    }
    let (src, target, fs) = (c"nodev", c"/sys/kernel/tracing", c"tracefs");
    if let Err(e) = rustix::mount::mount(src, target, fs, rustix::mount::MountFlags::empty(), None)
    {
        return Err(format!(
            "tracefs is not mounted and mounting it failed: {e}"
        ));
    }
    sys_enter_id().map(|_| ())
}

/// The id of `raw_syscalls:sys_enter`, or why it cannot be read.
fn sys_enter_id() -> Result<u64, String> {
    for root in TRACEFS {
        let p = format!("{root}/events/raw_syscalls/sys_enter/id");
        if let Ok(t) = std::fs::read_to_string(&p) {
            return t
                .trim()
                .parse()
                .map_err(|e| format!("{p} holds {t:?}: {e}"));
        }
    }
    Err("tracefs is not mounted (mount -t tracefs nodev /sys/kernel/tracing)".into())
}

/// A counting perf event on `raw_syscalls:sys_enter` for the calling thread.
fn open_syscall_counter() -> Result<OwnedFd, String> {
    let id = sys_enter_id()?;
    crate::sys::open_tracepoint_counter(id).map_err(|e| {
        format!(
            "perf_event_open(raw_syscalls:sys_enter) refused: {e} (needs root or kernel.perf_event_paranoid <= -1)"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn counts_exactly_the_calls_and_faults_between_snapshots() {
        // On a thread of its own, so that the test harness's threads do not count.
        let h = std::thread::spawn(|| {
            let mut f = tempfile();
            let mut m = ThreadCounterMeter::new(2);
            m.at_cycle(1);
            m.at_cycle(2); // the start snapshot
            for _ in 0..7 {
                f.write_all(b"x").unwrap();
            }
            let mut buf = [0u8; 1];
            for _ in 0..3 {
                let _ = f.read_at(&mut buf, 0).unwrap();
            }
            // One mmap and one munlock, five first touches.
            let pages = crate::sys::AnonPages::map(5).expect("mmap");
            (0..5).for_each(|i| pages.touch(i));
            let h = m.finish(12);
            drop(pages);
            h
        });
        let h = h.join().unwrap();
        assert_eq!((h.cycles, h.warmup_cycles), (10, 2));
        assert_eq!(h.counts.write_syscalls, Some(7), "{h:?}");
        assert_eq!(h.counts.read_syscalls, Some(3), "{h:?}");
        assert!(h.counts.minor_faults >= 5, "{h:?}");
        assert_eq!(h.counts.major_faults, 0);
        match h.syscall_counter {
            // 7 writes + 3 preads + mmap + munlock, the snapshots' own calls taken out.
            SyscallCounter::Tracepoint => assert_eq!(h.counts.syscalls, Some(12), "{h:?}"),
            SyscallCounter::Unavailable => {
                eprintln!(
                    "NOTE: SKIPPED the tracepoint count: {:?}",
                    h.syscall_counter_note
                );
                assert!(
                    std::env::var_os("CI").is_none(),
                    "CI runs as root with tracefs: the counter must open"
                );
                assert_eq!(h.counts.syscalls, None);
            }
        }
    }

    #[test]
    fn counts_the_cpu_time_the_thread_burnt_and_not_the_time_it_slept() {
        let h = std::thread::spawn(|| {
            let mut m = ThreadCounterMeter::new(0);
            m.at_cycle(0);
            // Sleep 50 ms (no CPU), then burn at least 20 ms of this thread's CPU time.
            std::thread::sleep(std::time::Duration::from_millis(50));
            let burnt_from = thread_cpu_ns();
            let mut x = 0u64;
            // Arithmetic in user mode, the clock (a system call) read rarely.
            while thread_cpu_ns() - burnt_from < 20_000_000 {
                for _ in 0..100_000 {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            }
            (m.finish(1), thread_cpu_ns() - burnt_from)
        });
        let (h, burnt) = h.join().unwrap();
        let (user, system) = (h.counts.user_cpu_ns, h.counts.system_cpu_ns);
        let counted = user + system;
        // getrusage splits the thread's exact runtime between user and
        // system in the ratio of its tick samples: the sum is at least what
        // was burnt less one 10 ms tick, far below the 50 ms slept on top of
        // it, and almost all of it is user time.
        let seen = format!("user {user} ns, system {system} ns, {burnt} ns burnt");
        assert!(counted + 10_000_000 >= burnt, "{seen}");
        assert!(counted < burnt + 40_000_000, "{seen}");
        assert!(user > system, "{seen}");
    }

    /// CLOCK_THREAD_CPUTIME_ID of the calling thread (ns).
    fn thread_cpu_ns() -> u64 {
        let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
        t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
    }

    #[test]
    fn no_start_before_the_warmup_ends() {
        let mut m = ThreadCounterMeter::new(100);
        m.at_cycle(99);
        let h = m.finish(99);
        assert_eq!(h.cycles, 0);
        assert_eq!(h.per_cycle(5), 0.0);
    }

    fn tempfile() -> File {
        let p = std::env::temp_dir().join(format!("hygiene-{}", std::process::id()));
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(true)
            .read(true)
            .write(true)
            .open(&p)
            .unwrap();
        let _ = std::fs::remove_file(&p);
        f
    }
}
