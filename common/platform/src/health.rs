//! The health thread of a plant or controller process: a housekeeping
//! thread (SCHED_OTHER, off the real-time core) that
//!
//! - keeps systemd's watchdog fed (`WATCHDOG=1`), but only while the
//!   real-time threads make progress: it watches the [`Heartbeat`] each
//!   one bumps once per cycle, and stops pinging when any stands still;
//! - prints the status lines the process hands it (one per trial) and
//!   sends each as `STATUS=` too, so `systemctl status` shows the last one.
//!
//! The real-time thread only stores a counter; everything else happens here.

use crate::sdnotify::SdNotify;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A cycle counter bumped by the real-time thread (one relaxed store per cycle).
#[derive(Debug, Clone, Default)]
pub struct Heartbeat(Arc<AtomicU64>);

impl Heartbeat {
    /// One more cycle.
    #[inline]
    pub fn beat(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }

    /// Cycles so far.
    pub fn count(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// Where status lines go, and the label printed before each (`STATUS=`
/// carries the bare line).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatusOut {
    /// Nowhere (`--quiet`).
    Off,
    /// Standard output (the journal, under systemd).
    Stdout(&'static str),
    /// Standard error (standard output carries a report).
    Stderr(&'static str),
}

/// What the health thread did (for the process's report).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct HealthCounts {
    /// `WATCHDOG=1` messages sent.
    pub watchdog_pings: u64,
    /// Pings withheld because the real-time thread had not moved.
    pub watchdog_withheld: u64,
    /// Status lines printed.
    pub status_lines: u64,
}

/// The running health thread; [`HealthThread::stop`] ends and joins it.
pub struct HealthThread {
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<HealthCounts>>,
}

/// How often the thread looks at the heartbeat and the status source.
const POLL: Duration = Duration::from_millis(50);

impl HealthThread {
    /// Starts the thread on `cpus`. `status` is polled every 50 ms and
    /// returns the next status line, if any. `watchdog` is systemd's
    /// interval (`WATCHDOG_USEC`); pings go out at half of it, and only
    /// when every one of `heartbeats` moved since the last.
    pub fn spawn(
        name: &str,
        cpus: Vec<usize>,
        heartbeats: Vec<Heartbeat>,
        notify: Option<SdNotify>,
        watchdog: Option<Duration>,
        out: StatusOut,
        mut status: impl FnMut() -> Option<String> + Send + 'static,
    ) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = crate::rt::spawn_housekeeping(name, cpus, move || {
            let mut counts = HealthCounts::default();
            let mut seen: Vec<u64> = heartbeats.iter().map(Heartbeat::count).collect();
            let mut last_ping = Instant::now();
            let send = |m: &str| {
                if let Some(n) = &notify {
                    let _ = n.send(m);
                }
            };
            loop {
                let stopping = flag.load(Ordering::Relaxed);
                while let Some(line) = status() {
                    match out {
                        StatusOut::Off => {}
                        StatusOut::Stdout(label) => println!("{label}{line}"),
                        StatusOut::Stderr(label) => eprintln!("{label}{line}"),
                    }
                    send(&format!("STATUS={line}"));
                    counts.status_lines += 1;
                }
                if stopping {
                    return counts;
                }
                if let Some(w) = watchdog {
                    if last_ping.elapsed() >= w / 2 {
                        let moved = heartbeats.iter().zip(&seen).all(|(h, s)| h.count() != *s);
                        if moved {
                            send("WATCHDOG=1");
                            counts.watchdog_pings += 1;
                            for (s, h) in seen.iter_mut().zip(&heartbeats) {
                                *s = h.count();
                            }
                            last_ping = Instant::now();
                        } else {
                            counts.watchdog_withheld += 1;
                        }
                    }
                }
                std::thread::sleep(POLL);
            }
        })?;
        Ok(HealthThread {
            stop,
            handle: Some(handle),
        })
    }

    /// The health thread of a plant or controller process: READY sent now
    /// (after the real-time setup), the watchdog interval from the
    /// environment, the thread on `rt.housekeeping-cpus`.
    pub fn for_process(
        who: &str,
        thread_name: &str,
        rt: &loop_core::config::RtConfig,
        heartbeat: Heartbeat,
        out: StatusOut,
        status: impl FnMut() -> Option<String> + Send + 'static,
    ) -> std::io::Result<Self> {
        Self::spawn(
            thread_name,
            crate::cpus::housekeeping(rt),
            vec![heartbeat],
            notify_ready(who),
            crate::sdnotify::watchdog_interval(),
            out,
            status,
        )
    }

    /// Prints what is left, stops the thread and returns its counts.
    pub fn stop(mut self) -> HealthCounts {
        self.stop.store(true, Ordering::Relaxed);
        self.handle
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default()
    }
}

impl Drop for HealthThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Tells systemd the process is ready (after its real-time setup); a no-op
/// outside a `Type=notify` unit. Returns the connection for the health thread.
pub fn notify_ready(who: &str) -> Option<SdNotify> {
    match SdNotify::from_env() {
        Ok(Some(n)) => {
            if let Err(e) = n.send("READY=1") {
                eprintln!("{who}: warning: cannot notify systemd (NOTIFY_SOCKET): {e}");
            }
            Some(n)
        }
        Ok(None) => None,
        Err(e) => {
            eprintln!("{who}: warning: NOTIFY_SOCKET is unusable: {e}");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::net::UnixDatagram;

    fn socket(tag: &str) -> (UnixDatagram, std::path::PathBuf) {
        let p = std::env::temp_dir().join(format!("health-{tag}-{}.sock", std::process::id()));
        let _ = std::fs::remove_file(&p);
        let s = UnixDatagram::bind(&p).unwrap();
        s.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
        (s, p)
    }

    fn drain(s: &UnixDatagram) -> Vec<String> {
        let mut out = Vec::new();
        let mut buf = [0u8; 512];
        while let Ok(n) = s.recv(&mut buf) {
            out.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
        out
    }

    #[test]
    fn pings_only_while_the_heartbeat_moves_and_forwards_status_lines() {
        let (server, path) = socket("wd");
        let hb = Heartbeat::default();
        let mut lines = vec!["trial 2".to_string(), "trial 1".to_string()];
        let t = HealthThread::spawn(
            "test-health",
            Vec::new(),
            vec![hb.clone()],
            Some(SdNotify::to(path.to_str().unwrap()).unwrap()),
            Some(Duration::from_millis(100)),
            StatusOut::Off,
            move || lines.pop(),
        )
        .unwrap();
        // Moving: pings arrive.
        for _ in 0..30 {
            hb.beat();
            std::thread::sleep(Duration::from_millis(10));
        }
        let moving = drain(&server);
        // Standing still for 400 ms (8 intervals of 50 ms). A thread that
        // ran late may still ping once, for beats it had not seen before
        // they stopped; after that ping, none: the heartbeat stands still.
        std::thread::sleep(Duration::from_millis(400));
        let still = drain(&server);
        let counts = t.stop();
        let pings = |v: &[String]| v.iter().filter(|m| *m == "WATCHDOG=1").count();
        assert!(pings(&moving) >= 2, "{moving:?}");
        assert!(moving.contains(&"STATUS=trial 1".to_string()), "{moving:?}");
        assert!(moving.contains(&"STATUS=trial 2".to_string()), "{moving:?}");
        assert!(
            pings(&still) <= 1,
            "pinged while the heartbeat stood still: {still:?}"
        );
        assert!(counts.watchdog_withheld >= 2, "{counts:?}");
        assert_eq!(counts.status_lines, 2);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn withholds_the_ping_while_any_one_of_two_heartbeats_stands_still() {
        let (server, path) = socket("wd2");
        let (a, b) = (Heartbeat::default(), Heartbeat::default());
        let t = HealthThread::spawn(
            "test-health2",
            Vec::new(),
            vec![a.clone(), b.clone()],
            Some(SdNotify::to(path.to_str().unwrap()).unwrap()),
            Some(Duration::from_millis(100)),
            StatusOut::Off,
            || None,
        )
        .unwrap();
        for _ in 0..30 {
            a.beat();
            b.beat();
            std::thread::sleep(Duration::from_millis(10));
        }
        let both = drain(&server);
        // Only `a` moves for 400 ms: at most one late ping for beats of
        // both seen before `b` stopped, then none.
        for _ in 0..40 {
            a.beat();
            std::thread::sleep(Duration::from_millis(10));
        }
        let one = drain(&server);
        let counts = t.stop();
        let pings = |v: &[String]| v.iter().filter(|m| *m == "WATCHDOG=1").count();
        assert!(pings(&both) >= 2, "{both:?}");
        assert!(
            pings(&one) <= 1,
            "pinged while one heartbeat stood still: {one:?}"
        );
        assert!(counts.watchdog_withheld >= 2, "{counts:?}");
        std::fs::remove_file(&path).unwrap();
    }
}
