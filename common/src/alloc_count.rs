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
}

/// The system allocator with per-thread counting of allocations made while armed.
#[derive(Debug, Default, Clone, Copy)]
pub struct CountingAllocator;

#[inline]
fn note(size: usize) {
    // try_with: the thread-locals may already be gone during thread teardown.
    let _ = ARMED.try_with(|armed| {
        if armed.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
            let _ = BYTES.try_with(|b| b.set(b.get() + size as u64));
        }
    });
}

// SAFETY: forwards every call to the system allocator unchanged; the counting
// touches only const-initialised thread-locals, which never allocate.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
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
