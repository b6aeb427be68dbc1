//! FAULT INJECTION for the CI gate's hygiene checks: one regression per
//! cycle of the kind people actually make in a real-time loop. Each one
//! moves exactly one deterministic counter of [`loop_platform::thread_counters`]:
//!
//! | fault | what the cycle does | counter it moves |
//! | --- | --- | --- |
//! | `alloc` | `Box::new` (one heap allocation) | project allocations |
//! | `write` | `pwrite(2)` of one byte to a file | write system calls |
//! | `lock` | locks a mutex that another thread holds most of the time | voluntary context switches |
//! | `page` | drops a page (`MADV_DONTNEED`) and touches it again | minor page faults |

use controller_report::HygieneFault;
use loop_platform::sys::AnonPages;
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Holds what a fault needs, set up before the loop; [`Injector::cycle`]
/// runs once per cycle.
#[derive(Debug)]
pub struct Injector {
    kind: HygieneFault,
    file: Option<File>,
    lock: Option<ContendedLock>,
    /// One anonymous page, not locked, that each cycle drops and touches again.
    page: Option<AnonPages>,
    cycles: u64,
}

impl Injector {
    /// Prepares `kind` (opens the file, starts the lock holder, maps the page).
    pub fn new(kind: HygieneFault, holder_cpus: Vec<usize>) -> std::io::Result<Self> {
        let mut inj = Injector {
            kind,
            file: None,
            lock: None,
            page: None,
            cycles: 0,
        };
        match kind {
            HygieneFault::Alloc => {}
            HygieneFault::Write => inj.file = Some(unlinked_file()?),
            HygieneFault::Lock => inj.lock = Some(ContendedLock::start(holder_cpus)?),
            HygieneFault::Page => inj.page = Some(AnonPages::map(1)?),
        }
        Ok(inj)
    }

    /// The fault, once.
    #[inline(never)]
    pub fn cycle(&mut self) {
        self.cycles += 1;
        match self.kind {
            HygieneFault::Alloc => drop(std::hint::black_box(Box::new(self.cycles))),
            HygieneFault::Write => {
                if let Some(f) = &self.file {
                    let _ = f.write_at(&self.cycles.to_le_bytes()[..1], 0);
                }
            }
            HygieneFault::Lock => {
                if let Some(l) = &self.lock {
                    drop(l.mutex.lock());
                }
            }
            HygieneFault::Page => {
                if let Some(p) = &self.page {
                    p.refault(0);
                }
            }
        }
    }
}

fn unlinked_file() -> std::io::Result<File> {
    let p = std::env::temp_dir().join(format!("puma-fault-write-{}", std::process::id()));
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(true)
        .write(true)
        .open(&p)?;
    std::fs::remove_file(&p)?;
    Ok(f)
}

/// A mutex held by a housekeeping thread 300 us out of every 400 us.
#[derive(Debug)]
struct ContendedLock {
    mutex: Arc<Mutex<()>>,
    stop: Arc<AtomicBool>,
    holder: Option<std::thread::JoinHandle<()>>,
}

impl ContendedLock {
    fn start(cpus: Vec<usize>) -> std::io::Result<Self> {
        let mutex = Arc::new(Mutex::new(()));
        let stop = Arc::new(AtomicBool::new(false));
        let (m, s) = (mutex.clone(), stop.clone());
        let holder = loop_platform::rt::spawn_housekeeping("fault-lock", cpus, move || {
            while !s.load(Ordering::Relaxed) {
                let g = m.lock();
                std::thread::sleep(Duration::from_micros(300));
                drop(g);
                std::thread::sleep(Duration::from_micros(100));
            }
        })?;
        Ok(ContendedLock {
            mutex,
            stop,
            holder: Some(holder),
        })
    }
}

impl Drop for ContendedLock {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.holder.take() {
            let _ = h.join();
        }
    }
}
