//! A trace of the moment a tick was late, as cyclictest's `-b`/`--tracemark`
//! takes one: scheduler events are traced into a private ftrace instance
//! from the start; when a tick's latency passes the limit, the real-time
//! thread writes a mark into the instance's `trace_marker` and stops its
//! tracing, so that the buffer ends with what ran on the core just before.
//!
//! - [`TraceBreak`] is the real-time side: both files are opened before the
//!   loop, the mark is formatted into a stack buffer (no allocation), and it
//!   fires once.
//! - [`TraceSession`] is the harness side: it creates the instance, enables
//!   the events, and reads and removes the instance at the end.
//! - [`summarize`] reads ftrace's text: which task ran on the marked core
//!   just before the mark.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Where tracefs is mounted (mounted here when it is not and we may).
pub fn tracefs_root() -> Result<PathBuf, String> {
    let _ = crate::thread_counters::ensure_tracefs();
    for root in ["/sys/kernel/tracing", "/sys/kernel/debug/tracing"] {
        if Path::new(root).join("trace_marker").exists() {
            return Ok(PathBuf::from(root));
        }
    }
    Err("tracefs is not mounted and cannot be mounted here (needs root or CAP_SYS_ADMIN)".into())
}

/// Which latency passed the limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BreakKind {
    /// t_wake − t_sched.
    WakeLatency,
    /// Torque arrival − t_publish.
    StateToTorque,
}

impl BreakKind {
    fn name(self) -> &'static str {
        match self {
            Self::WakeLatency => "wake latency",
            Self::StateToTorque => "state-to-torque latency",
        }
    }
}

/// The tick that passed the limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BreakHit {
    /// Which latency.
    pub kind: BreakKind,
    /// Tick number.
    pub seq: u64,
    /// The latency (ns).
    pub value_ns: u64,
}

/// The text every mark starts with.
pub const MARK_PREFIX: &str = "puma-ilc break:";

/// The real-time side: the instance's `trace_marker` and `tracing_on`,
/// opened before the loop.
pub struct TraceBreak {
    marker: File,
    tracing_on: File,
    limit_ns: u64,
    /// The tick that fired it, once it has.
    pub hit: Option<BreakHit>,
}

impl TraceBreak {
    /// Opens the files of the ftrace instance at `dir` (tracefs's root for
    /// the global buffer).
    pub fn open(dir: &Path, limit_us: u64) -> std::io::Result<Self> {
        let open = |f: &str| OpenOptions::new().write(true).open(dir.join(f));
        Ok(TraceBreak {
            marker: open("trace_marker")?,
            tracing_on: open("tracing_on")?,
            limit_ns: limit_us * 1000,
            hit: None,
        })
    }

    /// The limit (us).
    pub fn limit_us(&self) -> u64 {
        self.limit_ns / 1000
    }

    /// Marks the trace and stops it when `value_ns` passes the limit (once).
    /// Returns true when it fired now.
    #[inline]
    pub fn check(&mut self, kind: BreakKind, seq: u64, value_ns: u64) -> bool {
        if self.hit.is_some() || value_ns <= self.limit_ns {
            return false;
        }
        self.fire(BreakHit {
            kind,
            seq,
            value_ns,
        });
        true
    }

    #[cold]
    fn fire(&mut self, hit: BreakHit) {
        let mut buf = [0u8; 160];
        let mut cur = std::io::Cursor::new(&mut buf[..]);
        let _ = writeln!(
            cur,
            "{MARK_PREFIX} seq {} {} {} us > {} us",
            hit.seq,
            hit.kind.name(),
            hit.value_ns / 1000,
            self.limit_ns / 1000
        );
        let n = cur.position() as usize;
        let _ = self.marker.write(&buf[..n]);
        let _ = self.tracing_on.write(b"0");
        self.hit = Some(hit);
    }
}

/// The scheduler events a session traces.
pub const EVENTS: [&str; 3] = [
    "sched/sched_switch",
    "sched/sched_wakeup",
    "sched/sched_migrate_task",
];

/// A private ftrace instance for one run.
pub struct TraceSession {
    /// The instance's folder (what the plant opens).
    pub dir: PathBuf,
}

impl TraceSession {
    /// Creates `instances/<name>` with a 4 MB per-CPU buffer and the
    /// scheduler events on, tracing.
    pub fn start(name: &str) -> Result<Self, String> {
        let root = tracefs_root()?;
        let dir = root.join("instances").join(name);
        std::fs::create_dir(&dir)
            .or_else(|e| if dir.exists() { Ok(()) } else { Err(e) })
            .map_err(|e| format!("cannot create the ftrace instance {}: {e}", dir.display()))?;
        let session = TraceSession { dir };
        let set = |rel: &str, v: &str| {
            std::fs::write(session.dir.join(rel), v)
                .map_err(|e| format!("cannot write {v:?} to {}/{rel}: {e}", session.dir.display()))
        };
        set("buffer_size_kb", "4096")?;
        set("trace", "")?;
        for ev in EVENTS {
            set(&format!("events/{ev}/enable"), "1")?;
        }
        set("tracing_on", "1")?;
        Ok(session)
    }

    /// The trace text; the instance is removed.
    pub fn finish(self) -> Result<String, String> {
        let _ = std::fs::write(self.dir.join("tracing_on"), "0");
        let text = std::fs::read_to_string(self.dir.join("trace"))
            .map_err(|e| format!("cannot read {}/trace: {e}", self.dir.display()));
        text
    }
}

impl Drop for TraceSession {
    fn drop(&mut self) {
        let _ = std::fs::write(self.dir.join("tracing_on"), "0");
        let _ = std::fs::remove_dir(&self.dir);
    }
}

/// What the trace says about the mark.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TraceSummary {
    /// The mark's line.
    pub mark: String,
    /// The core it was written on.
    pub cpu: u32,
    /// Task that had the core before the marking thread got it (`comm-pid`).
    pub ran_before: Option<String>,
    /// The last scheduler switches on that core before the mark, oldest first.
    pub last_switches: Vec<String>,
}

/// The CPU field `[001]` of an ftrace line.
fn cpu_of(line: &str) -> Option<u32> {
    let open = line.find('[')?;
    let close = line[open..].find(']')? + open;
    line[open + 1..close].trim().parse().ok()
}

fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    let at = line.find(key)? + key.len();
    line[at..].split_whitespace().next()
}

/// Reads ftrace's text: the mark, its core, and who ran there before it.
pub fn summarize(text: &str) -> Option<TraceSummary> {
    let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    let at = lines.iter().position(|l| l.contains(MARK_PREFIX))?;
    let mark = lines[at].trim().to_string();
    let cpu = cpu_of(mark.as_str())?;
    let switches: Vec<&str> = lines[..at]
        .iter()
        .copied()
        .filter(|l| l.contains("sched_switch:") && cpu_of(l) == Some(cpu))
        .collect();
    let ran_before = switches.last().and_then(|l| {
        Some(format!(
            "{}-{}",
            field(l, "prev_comm=")?,
            field(l, "prev_pid=")?
        ))
    });
    let last_switches = switches
        .iter()
        .rev()
        .take(8)
        .rev()
        .map(|l| l.trim().to_string())
        .collect();
    Some(TraceSummary {
        mark,
        cpu,
        ran_before,
        last_switches,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRACE: &str = "\
# tracer: nop
#
      kworker/1:2-88      [001] d..2.   100.000100: sched_switch: prev_comm=kworker/1:2 prev_pid=88 prev_prio=120 prev_state=R ==> next_comm=stress prev_pid=9 next_pid=900 next_prio=120
           stress-900     [001] d..2.   100.000900: sched_switch: prev_comm=stress prev_pid=900 prev_prio=120 prev_state=R ==> next_comm=plant next_pid=77 next_prio=19
           <idle>-0       [000] d..2.   100.000950: sched_switch: prev_comm=swapper/0 prev_pid=0 prev_prio=120 prev_state=R ==> next_comm=ilc next_pid=78 next_prio=19
            plant-77      [001] .....   100.001000: tracing_mark_write: puma-ilc break: seq 7 wake latency 900 us > 200 us
";

    #[test]
    fn the_summary_names_the_task_that_had_the_core_before_the_mark() {
        let s = summarize(TRACE).unwrap();
        assert_eq!(s.cpu, 1);
        assert!(s.mark.contains("seq 7 wake latency 900 us"));
        assert_eq!(s.ran_before.as_deref(), Some("stress-900"));
        assert_eq!(s.last_switches.len(), 2, "only core 1's switches");
        assert_eq!(summarize("# tracer: nop\n"), None);
    }

    #[test]
    fn a_break_fires_once_past_the_limit_and_writes_one_mark() {
        let dir = std::env::temp_dir().join(format!("ftrace-fake-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for f in ["trace_marker", "tracing_on"] {
            std::fs::write(dir.join(f), "").unwrap();
        }
        let mut b = TraceBreak::open(&dir, 200).unwrap();
        assert!(
            !b.check(BreakKind::WakeLatency, 1, 200_000),
            "at the limit: no"
        );
        assert!(b.check(BreakKind::StateToTorque, 2, 250_000));
        assert!(!b.check(BreakKind::WakeLatency, 3, 900_000), "once");
        let mark = std::fs::read_to_string(dir.join("trace_marker")).unwrap();
        assert_eq!(
            mark,
            "puma-ilc break: seq 2 state-to-torque latency 250 us > 200 us\n"
        );
        assert_eq!(
            std::fs::read_to_string(dir.join("tracing_on")).unwrap(),
            "0"
        );
        assert_eq!(b.hit.unwrap().seq, 2);
    }
}
