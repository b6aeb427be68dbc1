//! A counting global allocator: proves that the real-time path allocates
//! nothing, and measures what a dependency allocates on it.
//!
//! Install it with `#[global_allocator] static A: CountingAllocator = CountingAllocator;`.
//! Counting is per thread and only while armed ([`count_allocations`] or
//! [`ArmedScope`]), so other threads (loggers, the harness) never pollute
//! the real-time thread's figures.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
    static BYTES: Cell<u64> = const { Cell::new(0) };
    static IN_IPC: Cell<bool> = const { Cell::new(false) };
    static IPC_COUNT: Cell<u64> = const { Cell::new(0) };
    static IPC_BYTES: Cell<u64> = const { Cell::new(0) };
    static SYSTEM_COUNT: Cell<u64> = const { Cell::new(0) };
}

/// The process's global allocator: the system allocator, except on a
/// thread that holds the real-time pool ([`crate::rt_pool`]), with
/// per-thread counting of allocations made while armed (and of those of
/// them that reached the system allocator).
#[derive(Debug, Default, Clone, Copy)]
pub struct CountingAllocator;

#[inline]
fn note(size: usize) {
    // try_with: the thread-locals may already be gone during thread teardown.
    let _ = ARMED.try_with(|armed| {
        if armed.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
            let _ = BYTES.try_with(|b| b.set(b.get() + size as u64));
            if IN_IPC.try_with(|f| f.get()).unwrap_or(false) {
                let _ = IPC_COUNT.try_with(|c| c.set(c.get() + 1));
                let _ = IPC_BYTES.try_with(|b| b.set(b.get() + size as u64));
            }
        }
    });
}

#[inline]
fn note_system() {
    let _ = ARMED.try_with(|armed| {
        if armed.get() {
            let _ = SYSTEM_COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: every block comes either from the system allocator or from the
// real-time pool (crate::rt_pool), and goes back to the one it came from
// (`rt_pool::owns` tells them apart by address); the counting touches only
// const-initialised thread-locals, which never allocate.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        if let Some(p) = crate::rt_pool::alloc(layout) {
            return p;
        }
        note_system();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        if let Some(p) = crate::rt_pool::alloc(layout) {
            // SAFETY: the pool block holds layout.size() writable bytes.
            unsafe { std::ptr::write_bytes(p, 0, layout.size()) };
            return p;
        }
        note_system();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if !crate::rt_pool::owns(ptr) {
            if let Some(p) = Layout::from_size_align(new_size, layout.align())
                .ok()
                .and_then(crate::rt_pool::alloc)
            {
                // A system block grown on the pool's owner: move it into the pool.
                // SAFETY: both blocks hold at least min(old, new) bytes.
                unsafe {
                    std::ptr::copy_nonoverlapping(ptr, p, layout.size().min(new_size));
                    System.dealloc(ptr, layout);
                }
                note(new_size);
                return p;
            }
            note(new_size);
            note_system();
            // SAFETY: same contract as the caller's; the block is the system's.
            return unsafe { System.realloc(ptr, layout, new_size) };
        }
        // A pool block: allocate anew (pool or system), copy, free the old one.
        let Ok(new_layout) = Layout::from_size_align(new_size, layout.align()) else {
            return std::ptr::null_mut();
        };
        // SAFETY: non-zero size per GlobalAlloc::realloc's contract.
        let p = unsafe { self.alloc(new_layout) };
        if !p.is_null() {
            // SAFETY: both blocks hold at least min(old, new) bytes.
            unsafe { std::ptr::copy_nonoverlapping(ptr, p, layout.size().min(new_size)) };
            crate::rt_pool::free(ptr, layout);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if crate::rt_pool::owns(ptr) {
            crate::rt_pool::free(ptr, layout);
            return;
        }
        // SAFETY: same contract as the caller's; the block is the system's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Allocation counts of one thread.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AllocStats {
    /// Number of allocations (alloc, alloc_zeroed, realloc).
    pub count: u64,
    /// Bytes requested.
    pub bytes: u64,
}

/// Arms counting on this thread while alive; read the counts with [`ArmedScope::stats`].
#[derive(Debug)]
pub struct ArmedScope {
    start: AllocStats,
    was_armed: bool,
}

impl ArmedScope {
    /// Starts counting on this thread.
    pub fn new() -> Self {
        let start = thread_stats();
        let was_armed = ARMED.with(|a| a.replace(true));
        ArmedScope { start, was_armed }
    }

    /// Allocations since this scope began.
    pub fn stats(&self) -> AllocStats {
        let now = thread_stats();
        AllocStats {
            count: now.count - self.start.count,
            bytes: now.bytes - self.start.bytes,
        }
    }
}

impl Default for ArmedScope {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for ArmedScope {
    fn drop(&mut self) {
        ARMED.with(|a| a.set(self.was_armed));
    }
}

/// Totals counted on this thread so far (only while armed).
pub fn thread_stats() -> AllocStats {
    AllocStats {
        count: COUNT.with(|c| c.get()),
        bytes: BYTES.with(|b| b.get()),
    }
}

/// Runs `f` with counting armed on this thread and returns its result and
/// the allocations it made. Only meaningful when [`CountingAllocator`] is
/// the global allocator.
pub fn count_allocations<R>(f: impl FnOnce() -> R) -> (R, AllocStats) {
    let scope = ArmedScope::new();
    let r = f();
    let s = scope.stats();
    drop(scope);
    (r, s)
}

/// Runs `f` (a call into iceoryx2) so that allocations it makes while
/// counting is armed are attributed to the IPC layer as well as to the total.
#[inline]
pub fn in_ipc<R>(f: impl FnOnce() -> R) -> R {
    let was = IN_IPC.with(|x| x.replace(true));
    let r = f();
    IN_IPC.with(|x| x.set(was));
    r
}

/// Allocations counted inside [`in_ipc`] on this thread so far (only while armed).
pub fn thread_ipc_stats() -> AllocStats {
    AllocStats {
        count: IPC_COUNT.with(|c| c.get()),
        bytes: IPC_BYTES.with(|b| b.get()),
    }
}

/// Allocations counted on this thread so far that reached the system
/// allocator (only while armed): on a thread holding the real-time pool,
/// the ones the pool could not serve.
pub fn thread_system_count() -> u64 {
    SYSTEM_COUNT.with(|c| c.get())
}

/// Allocation figures of a real-time loop, split by who allocated.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CycleAllocations {
    /// Cycles counted.
    pub cycles: u64,
    /// Allocations in those cycles that reached the system allocator (0
    /// while the real-time pool serves the thread).
    #[serde(default)]
    pub system_count: u64,
    /// The real-time pool's figures at the end of the loop.
    #[serde(default)]
    pub pool: crate::rt_pool::PoolStats,
    /// Allocations made by the project's own code in those cycles (must be 0).
    pub project_count: u64,
    /// Allocations made inside iceoryx2 calls in those cycles.
    pub ipc_count: u64,
    /// Bytes requested inside iceoryx2 calls.
    pub ipc_bytes: u64,
    /// Whether a counting allocator was installed (false: the figures mean nothing).
    pub counter_installed: bool,
}

impl CycleAllocations {
    /// Figures of this thread since `start`/`ipc_start`/`system_start` were taken.
    pub fn since(cycles: u64, start: AllocStats, ipc_start: AllocStats, system_start: u64) -> Self {
        let (now, ipc) = (thread_stats(), thread_ipc_stats());
        let total = now.count - start.count;
        let ipc_count = ipc.count - ipc_start.count;
        CycleAllocations {
            cycles,
            system_count: thread_system_count() - system_start,
            pool: crate::rt_pool::stats(),
            project_count: total - ipc_count,
            ipc_count,
            ipc_bytes: ipc.bytes - ipc_start.bytes,
            counter_installed: counter_installed(),
        }
    }
}

/// The allocation accounting of a real-time loop: from
/// [`RtAllocScope::enter`] to [`RtAllocScope::finish`] the calling thread
/// allocates from the real-time pool, and its allocations are counted.
#[derive(Debug)]
pub struct RtAllocScope {
    start: AllocStats,
    ipc_start: AllocStats,
    system_start: u64,
    // Dropped in this order: counting stops before the pool is left.
    armed: ArmedScope,
    pool: crate::rt_pool::PoolGuard,
}

impl RtAllocScope {
    /// Makes the calling thread the real-time pool's owner and starts counting.
    pub fn enter() -> Result<Self, crate::rt_pool::RtPoolError> {
        let pool = crate::rt_pool::install()?;
        Ok(RtAllocScope {
            start: thread_stats(),
            ipc_start: thread_ipc_stats(),
            system_start: thread_system_count(),
            armed: ArmedScope::new(),
            pool,
        })
    }

    /// The figures of `cycles` cycles; stops counting and leaves the pool.
    pub fn finish(self, cycles: u64) -> CycleAllocations {
        let figures =
            CycleAllocations::since(cycles, self.start, self.ipc_start, self.system_start);
        drop(self.armed);
        drop(self.pool);
        figures
    }
}

/// True when the [`CountingAllocator`] is this process's global allocator
/// (checked by making one armed allocation).
pub fn counter_installed() -> bool {
    let (_, s) = count_allocations(|| std::hint::black_box(Box::new(0u64)));
    s.count > 0
}
