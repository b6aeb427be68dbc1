//! Background load for latency tests: built-in generators (cpu, memory,
//! syscalls) pinned to chosen cores, or the external `stress-ng` /
//! `hackbench` when installed. Loads run at the normal policy, never at a
//! real-time priority.

use bench_report::load::{LoadKind, LoadReport};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

/// A running load; stops when dropped or with [`RunningLoad::stop`].
pub struct RunningLoad {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    child: Option<Child>,
    work: Arc<AtomicU64>,
    report: LoadReport,
}

/// Finds an executable on PATH.
pub fn which(tool: &str) -> Option<std::path::PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(tool))
        .find(|p| p.is_file())
}

impl RunningLoad {
    /// Starts a load on `cpus`.
    pub fn start(kind: LoadKind, cpus: &[usize]) -> RunningLoad {
        let stop = Arc::new(AtomicBool::new(false));
        let work = Arc::new(AtomicU64::new(0));
        let mut threads = Vec::new();
        let mut child = None;
        let mut report = LoadReport {
            kind,
            cpus: cpus.to_vec(),
            ran: true,
            detail: String::new(),
            work: 0,
        };
        let cpu_list = cpus
            .iter()
            .map(|c| c.to_string())
            .collect::<Vec<_>>()
            .join(",");
        match kind {
            LoadKind::None => report.detail = "no load".into(),
            LoadKind::Cpu | LoadKind::Memory | LoadKind::Syscalls | LoadKind::Stalls => {
                for &cpu in cpus {
                    let (stop, work) = (stop.clone(), work.clone());
                    threads.push(std::thread::spawn(move || {
                        let _ = loop_platform::rt::pin_to(cpu);
                        run_builtin(kind, &stop, &work);
                    }));
                }
                report.detail = format!(
                    "built-in {} load, {} thread(s) on cpus {cpu_list}",
                    kind.name(),
                    cpus.len()
                );
            }
            LoadKind::StressNg | LoadKind::Hackbench => {
                let tool = if kind == LoadKind::StressNg {
                    "stress-ng"
                } else {
                    "hackbench"
                };
                match which(tool) {
                    None => {
                        report.ran = false;
                        report.detail = format!("{tool} is not installed (Debian: apt-get install {}); ran without load", if tool == "hackbench" { "rt-tests" } else { "stress-ng" });
                    }
                    Some(path) => {
                        let mut cmd = if let Some(taskset) = which("taskset") {
                            let mut c = Command::new(taskset);
                            c.arg("-c").arg(&cpu_list).arg(&path);
                            c
                        } else {
                            Command::new(&path)
                        };
                        if kind == LoadKind::StressNg {
                            cmd.args([
                                "--cpu",
                                &cpus.len().to_string(),
                                "--vm",
                                "1",
                                "--vm-bytes",
                                "64M",
                                "--io",
                                "1",
                                "--timeout",
                                "24h",
                                "--quiet",
                            ]);
                        } else {
                            cmd.args(["-l", "100000000", "-g", "2"]);
                        }
                        crate::child::tie_to_this_process(&mut cmd);
                        match cmd
                            .stdin(Stdio::null())
                            .stdout(Stdio::null())
                            .stderr(Stdio::null())
                            .spawn()
                        {
                            Ok(c) => {
                                report.detail = format!("{} on cpus {cpu_list}", path.display());
                                child = Some(c);
                            }
                            Err(e) => {
                                report.ran = false;
                                report.detail = format!("{tool} failed to start: {e}");
                            }
                        }
                    }
                }
            }
        }
        RunningLoad {
            stop,
            threads,
            child,
            work,
            report,
        }
    }

    /// Stops the load and returns what ran.
    pub fn stop(mut self) -> LoadReport {
        self.halt();
        let mut r = self.report.clone();
        r.work = self.work.load(Ordering::Relaxed);
        r
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        if let Some(mut c) = self.child.take() {
            // SIGTERM lets stress-ng reap its workers.
            let _ = loop_platform::sys::send_signal(c.id(), libc::SIGTERM);
            let _ = c.wait();
        }
    }
}

impl Drop for RunningLoad {
    fn drop(&mut self) {
        self.halt();
    }
}

fn run_builtin(kind: LoadKind, stop: &AtomicBool, work: &AtomicU64) {
    match kind {
        LoadKind::Cpu => {
            let mut x = 1u64;
            while !stop.load(Ordering::Relaxed) {
                for _ in 0..100_000 {
                    x = x
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                }
                std::hint::black_box(x);
                work.fetch_add(1, Ordering::Relaxed);
            }
        }
        LoadKind::Memory => {
            let mut a = vec![1u8; 32 << 20];
            let mut b = vec![0u8; 32 << 20];
            while !stop.load(Ordering::Relaxed) {
                b.copy_from_slice(&a);
                std::mem::swap(&mut a, &mut b);
                std::hint::black_box(&a);
                work.fetch_add(1, Ordering::Relaxed);
            }
        }
        LoadKind::Syscalls => {
            while !stop.load(Ordering::Relaxed) {
                for _ in 0..100 {
                    let _ = rustix::process::getppid();
                    rustix::thread::sched_yield();
                    let _ = std::fs::metadata("/proc/self/stat");
                }
                work.fetch_add(300, Ordering::Relaxed);
            }
        }
        LoadKind::Stalls => run_stalls(stop, work),
        _ => {}
    }
}

/// Length and period of one generated stall.
const STALL: std::time::Duration = std::time::Duration::from_millis(2);
const STALL_EVERY: std::time::Duration = std::time::Duration::from_millis(250);

fn run_stalls(stop: &AtomicBool, work: &AtomicU64) {
    let rt = loop_platform::sys::set_scheduler(Some(99)).is_ok();
    if !rt {
        eprintln!("load stalls: warning: SCHED_FIFO 99 refused; the stalls run as SCHED_OTHER and cannot preempt the loop");
    }
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(STALL_EVERY);
        let t = std::time::Instant::now();
        while t.elapsed() < STALL {
            std::hint::spin_loop();
        }
        work.fetch_add(1, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_loads_do_work_and_stop() {
        for kind in [
            LoadKind::Cpu,
            LoadKind::Memory,
            LoadKind::Syscalls,
            LoadKind::Stalls,
        ] {
            let l = RunningLoad::start(kind, &[0]);
            std::thread::sleep(std::time::Duration::from_millis(300));
            let r = l.stop();
            assert!(r.ran && r.work > 0, "{kind:?}: {r:?}");
        }
    }

    #[test]
    fn missing_tool_is_reported() {
        let l = RunningLoad::start(LoadKind::None, &[0]);
        assert_eq!(l.stop().detail, "no load");
        if which("hackbench").is_none() {
            let r = RunningLoad::start(LoadKind::Hackbench, &[0]).stop();
            assert!(!r.ran && r.detail.contains("not installed"), "{r:?}");
        }
    }
}
