//! The real-time thread's heap: a preallocated, bounded TLSF pool.
//!
//! iceoryx2 takes a small heap block for every loaned sample (48 bytes per
//! `loan_uninit`), so the real-time cycles cannot be made allocation-free
//! by the project's own code alone. Instead, while a [`PoolGuard`] lives on
//! a thread, the process's global allocator ([`crate::alloc_count::CountingAllocator`])
//! serves every allocation of that thread from this pool:
//!
//! - **TLSF** (two-level segregated fit, crate `rlsf`): allocation and free
//!   are O(1), bounded by a few bit scans, never a system call and never a
//!   lock. `rlsf` was chosen because it is `no_std`, has no global state of
//!   its own, works on a caller-provided block of memory, and is the
//!   allocator the Rust embedded and RTOS communities use; `tlsf` crates
//!   wrapping the C implementation would bring a C build for the same
//!   algorithm.
//! - **Preallocated and bounded**: [`install`] maps the pool once, before
//!   the loop, touches every page (with `mlockall` in force they stay
//!   resident) and never grows it.
//! - **One owner thread**: only the installing thread allocates from the
//!   pool, so the TLSF state needs no lock. A block freed by another thread
//!   (a value that left the real-time thread) is pushed on a lock-free list
//!   and returned to the pool by the owner on its next allocation.
//! - **Exhaustion falls back**: an allocation the pool cannot serve goes to
//!   the system allocator and is counted ([`PoolStats::exhausted`]); the
//!   reports say so. Nothing panics.

use rlsf::Tlsf;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::{Cell, UnsafeCell};
use std::ptr::NonNull;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering};

/// Size of the pool (bytes): iceoryx2's handles need a few hundred bytes
/// at a time; the rest is headroom, all resident.
pub const RT_POOL_BYTES: usize = 1 << 20;

/// Smallest block handed out, so that a freed block can hold a deferred-free node.
const MIN_BLOCK: usize = 16;
const MIN_ALIGN: usize = 8;

type PoolTlsf = Tlsf<'static, u32, u32, 24, 16>;

struct PoolCell {
    tlsf: UnsafeCell<PoolTlsf>,
}

// SAFETY: the TLSF state is touched only by the thread holding the pool
// (OWNED is taken with a compare-exchange in `install`, and OWNER marks
// that one thread); other threads only push onto the atomic DEFERRED list.
unsafe impl Sync for PoolCell {}

static POOL: PoolCell = PoolCell {
    tlsf: UnsafeCell::new(Tlsf::new()),
};
static START: AtomicUsize = AtomicUsize::new(0);
static END: AtomicUsize = AtomicUsize::new(0);
static OWNED: AtomicBool = AtomicBool::new(false);
static DEFERRED: AtomicPtr<Deferred> = AtomicPtr::new(std::ptr::null_mut());
static SERVED: AtomicU64 = AtomicU64::new(0);
static IN_USE: AtomicU64 = AtomicU64::new(0);
static HIGH_WATER: AtomicU64 = AtomicU64::new(0);
static EXHAUSTED: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static OWNER: Cell<bool> = const { Cell::new(false) };
}

/// A block freed by a thread that does not own the pool, waiting for the owner.
struct Deferred {
    next: *mut Deferred,
    align: usize,
}

/// What the pool did (process-wide).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PoolStats {
    /// Whether a pool was installed in this process.
    pub installed: bool,
    /// Pool size (bytes).
    pub bytes: u64,
    /// Allocations the pool served.
    pub served: u64,
    /// Most bytes in use at once.
    pub high_water_bytes: u64,
    /// Allocations of the owner thread the pool could not serve (they went
    /// to the system allocator).
    pub exhausted: u64,
}

/// Why [`install`] refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RtPoolError {
    /// Another thread holds the pool.
    #[error("the real-time pool is held by another thread")]
    HeldElsewhere,
    /// The pool's memory could not be mapped.
    #[error("cannot reserve the real-time pool ({bytes} bytes)")]
    NoMemory {
        /// Size asked for.
        bytes: usize,
    },
}

/// The calling thread's hold on the pool; dropping it returns the thread
/// to the system allocator.
#[derive(Debug)]
pub struct PoolGuard {
    _not_send: std::marker::PhantomData<*const ()>,
}

impl Drop for PoolGuard {
    fn drop(&mut self) {
        OWNER.with(|o| o.set(false));
        OWNED.store(false, Ordering::Release);
    }
}

/// Makes the calling thread the pool's owner: from now until the guard
/// drops, its allocations come from the pool. The first call maps
/// `RT_POOL_BYTES` and touches every page; later ones reuse that memory.
pub fn install() -> Result<PoolGuard, RtPoolError> {
    if OWNED
        .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
        .is_err()
    {
        return Err(RtPoolError::HeldElsewhere);
    }
    if START.load(Ordering::Relaxed) == 0 {
        let layout = Layout::from_size_align(RT_POOL_BYTES, 4096).expect("valid pool layout");
        // SAFETY: non-zero size; the memory is never returned (static pool).
        let base = unsafe { System.alloc(layout) };
        if base.is_null() {
            OWNED.store(false, Ordering::Release);
            return Err(RtPoolError::NoMemory {
                bytes: RT_POOL_BYTES,
            });
        }
        // SAFETY: `base` points to RT_POOL_BYTES writable bytes; touching
        // them now keeps page faults out of the loop.
        unsafe { std::ptr::write_bytes(base, 0, RT_POOL_BYTES) };
        let block = NonNull::slice_from_raw_parts(
            NonNull::new(base).expect("non-null checked above"),
            RT_POOL_BYTES,
        );
        // SAFETY: this thread owns the pool (OWNED taken above); the block
        // is valid, unused and lives for the rest of the process.
        unsafe { (*POOL.tlsf.get()).insert_free_block_ptr(block) };
        START.store(base as usize, Ordering::Relaxed);
        END.store(base as usize + RT_POOL_BYTES, Ordering::Relaxed);
    }
    OWNER.with(|o| o.set(true));
    Ok(PoolGuard {
        _not_send: std::marker::PhantomData,
    })
}

/// The pool's figures so far.
pub fn stats() -> PoolStats {
    PoolStats {
        installed: START.load(Ordering::Relaxed) != 0,
        bytes: if START.load(Ordering::Relaxed) != 0 {
            RT_POOL_BYTES as u64
        } else {
            0
        },
        served: SERVED.load(Ordering::Relaxed),
        high_water_bytes: HIGH_WATER.load(Ordering::Relaxed),
        exhausted: EXHAUSTED.load(Ordering::Relaxed),
    }
}

#[inline]
fn is_owner() -> bool {
    OWNER.try_with(|o| o.get()).unwrap_or(false)
}

#[inline]
fn pool_layout(layout: Layout) -> Option<Layout> {
    Layout::from_size_align(layout.size().max(MIN_BLOCK), layout.align().max(MIN_ALIGN)).ok()
}

/// Whether `ptr` lies in the pool.
#[inline]
pub(crate) fn owns(ptr: *mut u8) -> bool {
    let p = ptr as usize;
    p >= START.load(Ordering::Relaxed) && p < END.load(Ordering::Relaxed)
}

/// Returns the blocks other threads freed (owner only).
#[inline]
fn drain_deferred(tlsf: &mut PoolTlsf) {
    if DEFERRED.load(Ordering::Relaxed).is_null() {
        return;
    }
    let mut node = DEFERRED.swap(std::ptr::null_mut(), Ordering::Acquire);
    while let Some(n) = NonNull::new(node) {
        // SAFETY: every node was written by `free` into a pool block that
        // nothing uses any more; the Acquire swap made its fields visible.
        let Deferred { next, align } = unsafe { n.as_ptr().read() };
        // SAFETY: the block came from this TLSF with this alignment.
        unsafe { tlsf.deallocate(n.cast(), align) };
        node = next;
    }
}

/// Serves `layout` from the pool when the calling thread owns it; `None`
/// (the caller uses the system allocator) otherwise or when it is full.
#[inline]
pub(crate) fn alloc(layout: Layout) -> Option<*mut u8> {
    if !is_owner() {
        return None;
    }
    let pl = pool_layout(layout)?;
    // SAFETY: the calling thread owns the pool (is_owner), so nothing else
    // touches the TLSF state.
    let tlsf = unsafe { &mut *POOL.tlsf.get() };
    drain_deferred(tlsf);
    match tlsf.allocate(pl) {
        Some(p) => {
            SERVED.fetch_add(1, Ordering::Relaxed);
            let used = IN_USE.fetch_add(pl.size() as u64, Ordering::Relaxed) + pl.size() as u64;
            HIGH_WATER.fetch_max(used, Ordering::Relaxed);
            Some(p.as_ptr())
        }
        None => {
            EXHAUSTED.fetch_add(1, Ordering::Relaxed);
            None
        }
    }
}

/// Frees a pool block (`owns(ptr)` must hold): at once on the owner
/// thread, else through the deferred list.
#[inline]
pub(crate) fn free(ptr: *mut u8, layout: Layout) {
    let Some(pl) = pool_layout(layout) else {
        return;
    };
    IN_USE.fetch_sub(pl.size() as u64, Ordering::Relaxed);
    let Some(nn) = NonNull::new(ptr) else { return };
    if is_owner() {
        // SAFETY: owner thread (see `alloc`); the block came from this
        // TLSF with this alignment.
        unsafe { (*POOL.tlsf.get()).deallocate(nn, pl.align()) };
        return;
    }
    let node = ptr.cast::<Deferred>();
    let mut head = DEFERRED.load(Ordering::Relaxed);
    loop {
        // SAFETY: the block is at least MIN_BLOCK bytes, aligned to
        // MIN_ALIGN, and no longer used by anyone: it can hold the node.
        unsafe {
            node.write(Deferred {
                next: head,
                align: pl.align(),
            })
        };
        match DEFERRED.compare_exchange_weak(head, node, Ordering::Release, Ordering::Relaxed) {
            Ok(_) => return,
            Err(h) => head = h,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // The global allocator of unit tests is the system's, so these drive
    // the pool's functions directly.
    #[test]
    fn the_owner_allocates_from_the_pool_and_others_free_through_the_list() {
        let guard = install().unwrap();
        assert_eq!(
            std::thread::spawn(|| install().map(|_| ())).join().unwrap(),
            Err(RtPoolError::HeldElsewhere)
        );
        let before = stats();
        let l = Layout::from_size_align(48, 8).unwrap();
        let p = alloc(l).expect("served by the pool");
        assert!(owns(p));
        free(p, l);
        // A block freed on another thread comes back on the next allocation.
        let q = alloc(l).unwrap() as usize;
        std::thread::spawn(move || free(q as *mut u8, l))
            .join()
            .unwrap();
        assert!(!DEFERRED.load(Ordering::Relaxed).is_null());
        let r = alloc(l).unwrap();
        assert!(DEFERRED.load(Ordering::Relaxed).is_null());
        free(r, l);
        let after = stats();
        assert_eq!(after.served - before.served, 3);
        assert!(after.high_water_bytes >= 48);
        // Too big for the pool: refused and counted, not a panic.
        let huge = Layout::from_size_align(2 * RT_POOL_BYTES, 8).unwrap();
        assert_eq!(alloc(huge), None);
        assert_eq!(stats().exhausted - after.exhausted, 1);
        // Another thread gets nothing from the pool.
        assert_eq!(
            std::thread::spawn(move || alloc(l).map(|p| p as usize))
                .join()
                .unwrap(),
            None
        );
        drop(guard);
        assert_eq!(alloc(l), None, "no pool after the guard dropped");
    }
}
