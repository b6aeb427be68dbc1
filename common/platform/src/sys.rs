//! The system calls that `rustix` does not cover, each behind a safe
//! function. This is the project's one module of raw FFI: every other
//! crate is `#![forbid(unsafe_code)]` and calls the kernel through `rustix`
//! or through these functions. Besides it, only three data structures of
//! this crate use `unsafe` for what they are: the counting allocator
//! (`alloc_count`), the real-time pool (`rt_pool`) and the ring (`spsc`).

use iceoryx2::prelude::FileDescriptorBased;
use std::os::fd::{BorrowedFd, FromRawFd, OwnedFd};
use std::os::unix::process::CommandExt;
use std::process::Command;

/// The errno of the last failed call, as an `io::Error`.
fn last_error() -> std::io::Error {
    std::io::Error::last_os_error()
}

/// Sets the calling thread's policy: SCHED_FIFO at `priority`, or
/// SCHED_OTHER when `priority` is None.
pub fn set_scheduler(priority: Option<i32>) -> std::io::Result<()> {
    let (policy, prio) = match priority {
        Some(p) => (libc::SCHED_FIFO, p),
        None => (libc::SCHED_OTHER, 0),
    };
    let param = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: pid 0 is the calling thread; param is a valid sched_param.
    if unsafe { libc::sched_setscheduler(0, policy, &param) } != 0 {
        return Err(last_error());
    }
    Ok(())
}

/// Tells glibc never to give memory back (no trim) and never to serve a
/// block by its own mmap; the two `mallopt` return codes (1 is success).
pub fn malloc_keep_memory() -> (i32, i32) {
    // SAFETY: plain library calls with documented parameters.
    let trim = unsafe { libc::mallopt(libc::M_TRIM_THRESHOLD, -1) };
    // SAFETY: as above.
    let mmap = unsafe { libc::mallopt(libc::M_MMAP_MAX, 0) };
    (trim, mmap)
}

/// The effective user id of this process.
pub fn effective_uid() -> u32 {
    // SAFETY: geteuid takes nothing and cannot fail.
    unsafe { libc::geteuid() }
}

/// The name of user `uid`, from the password database.
pub fn user_name(uid: u32) -> Option<String> {
    let mut buf = vec![0 as libc::c_char; 4096];
    // SAFETY: a zeroed passwd is a valid out-parameter; buf outlives the call
    // and its length is passed; pw_name points into buf on success.
    unsafe {
        let mut pwd: libc::passwd = std::mem::zeroed();
        let mut out: *mut libc::passwd = std::ptr::null_mut();
        let rc = libc::getpwuid_r(uid, &mut pwd, buf.as_mut_ptr(), buf.len(), &mut out);
        if rc != 0 || out.is_null() {
            return None;
        }
        Some(
            std::ffi::CStr::from_ptr(pwd.pw_name)
                .to_string_lossy()
                .into_owned(),
        )
    }
}

/// Installs `handler` for each of `signals`, without SA_RESTART (so that
/// blocking sleeps and waits return early with EINTR). The handler must
/// be async-signal-safe: touch atomics only.
pub fn install_signal_handler(
    signals: &[i32],
    handler: extern "C" fn(libc::c_int),
) -> std::io::Result<()> {
    for &sig in signals {
        // SAFETY: a zeroed sigaction with a plain handler and an empty mask.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = handler as *const () as usize;
            sa.sa_flags = 0;
            libc::sigemptyset(&mut sa.sa_mask);
            if libc::sigaction(sig, &sa, std::ptr::null_mut()) != 0 {
                return Err(last_error());
            }
        }
    }
    Ok(())
}

/// Sends `signal` to process `pid`.
pub fn send_signal(pid: u32, signal: i32) -> std::io::Result<()> {
    let pid = libc::pid_t::try_from(pid)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidInput, "pid out of range"))?;
    // SAFETY: kill(2) takes plain integers; the result is checked.
    if unsafe { libc::kill(pid, signal) } != 0 {
        return Err(last_error());
    }
    Ok(())
}

/// The calling thread's resource usage (`getrusage(RUSAGE_THREAD)`): CPU
/// times, page faults and context switches.
pub fn thread_rusage() -> libc::rusage {
    // SAFETY: rusage is plain data; getrusage fills it and cannot fail for RUSAGE_THREAD.
    unsafe {
        let mut ru: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_THREAD, &mut ru);
        ru
    }
}

/// Opens a counting perf event on tracepoint `id` for the calling thread,
/// on any CPU, with close-on-exec.
pub fn open_tracepoint_counter(id: u64) -> std::io::Result<OwnedFd> {
    let attr = PerfEventAttr {
        kind: PERF_TYPE_TRACEPOINT,
        size: std::mem::size_of::<PerfEventAttr>() as u32,
        config: id,
        sample_period: 0,
        sample_type: 0,
        read_format: 0,
        // exclude_kernel is not set: the tracepoint fires in the kernel.
        flags: 0,
        wakeup_events: 0,
        bp_type: 0,
        config1: 0,
    };
    // SAFETY: a plain system call with a valid attribute block that the
    // kernel only reads; pid 0 is this thread, cpu -1 any cpu, no group.
    let fd = unsafe {
        libc::syscall(
            libc::SYS_perf_event_open,
            &raw const attr,
            0,
            -1,
            -1,
            PERF_FLAG_FD_CLOEXEC,
        )
    };
    if fd < 0 {
        return Err(last_error());
    }
    // SAFETY: the kernel just returned this descriptor; nothing else owns it.
    Ok(unsafe { OwnedFd::from_raw_fd(fd as i32) })
}

const PERF_TYPE_TRACEPOINT: u32 = 2;
const PERF_FLAG_FD_CLOEXEC: libc::c_ulong = 8;

/// The leading part of the kernel's `struct perf_event_attr` (version 0
/// layout, 64 bytes; the kernel accepts any published size).
#[repr(C)]
struct PerfEventAttr {
    kind: u32,
    size: u32,
    config: u64,
    sample_period: u64,
    sample_type: u64,
    read_format: u64,
    flags: u64,
    wakeup_events: u32,
    bp_type: u32,
    config1: u64,
}

/// The descriptor of an iceoryx2 listener (or any port that owns one),
/// borrowed for as long as the port is: a wait on it cannot outlive it.
pub fn listener_fd<L: FileDescriptorBased>(l: &L) -> BorrowedFd<'_> {
    // SAFETY: the listener owns the descriptor and keeps it open while it
    // lives; the borrow is tied to the listener's.
    unsafe { BorrowedFd::borrow_raw(l.file_descriptor().native_handle()) }
}

/// Makes the child that `cmd` starts receive SIGTERM when the spawning
/// thread dies, and exit at once (status 1) if the spawner already died
/// before the request took effect.
pub fn die_with_parent(cmd: &mut Command) -> &mut Command {
    let parent = rustix::process::getpid();
    // SAFETY: the closure runs in the forked child before exec and calls only
    // async-signal-safe system calls (prctl, getppid, _exit); it allocates nothing.
    unsafe {
        cmd.pre_exec(move || {
            rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM))?;
            if rustix::process::getppid() != Some(parent) {
                libc::_exit(1);
            }
            Ok(())
        })
    }
}

/// Sets the umask of the child that `cmd` starts, before it execs.
pub fn umask_in_child(cmd: &mut Command, mask: u32) -> &mut Command {
    // SAFETY: umask is async-signal-safe and cannot fail.
    unsafe {
        cmd.pre_exec(move || {
            rustix::process::umask(rustix::fs::Mode::from_raw_mode(mask));
            Ok(())
        })
    }
}

/// Anonymous private pages that are not locked in memory: the pages a
/// test or an injected fault touches to cause minor page faults.
#[derive(Debug)]
pub struct AnonPages {
    base: *mut u8,
    pages: usize,
}

// SAFETY: the mapping is owned by this value and only touched through it.
unsafe impl Send for AnonPages {}

/// The page size these mappings assume.
pub const PAGE_BYTES: usize = 4096;

impl AnonPages {
    /// Maps `pages` fresh pages and unlocks them (undoing
    /// `mlockall(MCL_FUTURE)`), without touching any.
    pub fn map(pages: usize) -> std::io::Result<Self> {
        let len = pages.max(1) * PAGE_BYTES;
        // SAFETY: a fresh private anonymous mapping at an address the
        // kernel picks; nothing else refers to it.
        let p = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
                -1,
                0,
            )
        };
        if p == libc::MAP_FAILED {
            return Err(last_error());
        }
        // SAFETY: unlocks exactly this mapping.
        unsafe { libc::munlock(p, len) };
        Ok(AnonPages {
            base: p.cast(),
            pages: pages.max(1),
        })
    }

    /// Writes one byte to page `i` (a minor fault if it is not present).
    pub fn touch(&self, i: usize) {
        assert!(i < self.pages, "page {i} of {}", self.pages);
        // SAFETY: in bounds of this mapping, which is writable.
        unsafe { self.base.add(i * PAGE_BYTES).write_volatile(1) };
    }

    /// Drops page `i` (MADV_DONTNEED) and writes it again: one minor fault.
    pub fn refault(&self, i: usize) {
        assert!(i < self.pages, "page {i} of {}", self.pages);
        // SAFETY: the range is one page of this mapping; dropping it is
        // sound because the only access is the write that follows.
        unsafe {
            let p = self.base.add(i * PAGE_BYTES);
            libc::madvise(p.cast(), PAGE_BYTES, libc::MADV_DONTNEED);
            p.write_volatile(1);
        }
    }
}

impl Drop for AnonPages {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the mapping made in `map`.
        unsafe { libc::munmap(self.base.cast(), self.pages * PAGE_BYTES) };
    }
}
