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
//! - **One owner thread per pool**: only the installing thread allocates
//!   from its pool, so the TLSF state needs no lock. A block freed by
//!   another thread (a value that left the real-time thread) is pushed on
//!   that pool's lock-free list and returned by the owner on its next
//!   allocation. A process holds up to [`MAX_POOLS`] pools at once, one per
//!   real-time thread: the loop's processes one, a bridge one per
//!   forwarding thread.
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

/// Pools a process can hold at once, one per real-time thread.
pub const MAX_POOLS: usize = 4;

/// No pool: what a thread that holds none has in [`OWNER`].
const NO_POOL: usize = usize::MAX;

/// One pool: its TLSF state, its memory and its owner's flag.
struct Pool {
    tlsf: UnsafeCell<PoolTlsf>,
    start: AtomicUsize,
    end: AtomicUsize,
    owned: AtomicBool,
    deferred: AtomicPtr<Deferred>,
}

impl Pool {
    const fn new() -> Self {
        Pool {
            tlsf: UnsafeCell::new(Tlsf::new()),
            start: AtomicUsize::new(0),
            end: AtomicUsize::new(0),
            owned: AtomicBool::new(false),
            deferred: AtomicPtr::new(std::ptr::null_mut()),
        }
    }

    /// Whether `p` lies in this pool's memory.
    #[inline]
    fn holds(&self, p: usize) -> bool {
        p >= self.start.load(Ordering::Relaxed) && p < self.end.load(Ordering::Relaxed)
    }
}

// SAFETY: a pool's TLSF state is touched only by the thread holding it
// (`owned` is taken with a compare-exchange in `install`, and OWNER names
// that pool on that one thread); other threads only push onto its atomic
// `deferred` list.
unsafe impl Sync for Pool {}

static POOLS: [Pool; MAX_POOLS] = [const { Pool::new() }; MAX_POOLS];
static SERVED: AtomicU64 = AtomicU64::new(0);
static IN_USE: AtomicU64 = AtomicU64::new(0);
static HIGH_WATER: AtomicU64 = AtomicU64::new(0);
static EXHAUSTED: AtomicU64 = AtomicU64::new(0);

thread_local! {
    /// The pool this thread holds, or [`NO_POOL`].
    static OWNER: Cell<usize> = const { Cell::new(NO_POOL) };
}

/// A block freed by a thread that does not own the pool, waiting for the owner.
struct Deferred {
    next: *mut Deferred,
    align: usize,
}

/// What the pools did (process-wide, summed over them).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PoolStats {
    /// Whether a pool was installed in this process.
    pub installed: bool,
    /// Size of the pools mapped so far (bytes).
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
    /// Other threads hold every pool.
    #[error("all {MAX_POOLS} real-time pools are held by other threads")]
    HeldElsewhere,
    /// The pool's memory could not be mapped.
    #[error("cannot reserve the real-time pool ({bytes} bytes)")]
    NoMemory {
        /// Size asked for.
        bytes: usize,
    },
}

/// The calling thread's hold on a pool; dropping it returns the thread
/// to the system allocator.
#[derive(Debug)]
pub struct PoolGuard {
    pool: usize,
    _not_send: std::marker::PhantomData<*const ()>,
}

impl Drop for PoolGuard {
    fn drop(&mut self) {
        OWNER.with(|o| o.set(NO_POOL));
        POOLS[self.pool].owned.store(false, Ordering::Release);
    }
}

/// Makes the calling thread the owner of a free pool: from now until the
/// guard drops, its allocations come from that pool. A pool's first owner
/// maps `RT_POOL_BYTES` and touches every page; later ones reuse that
/// memory.
pub fn install() -> Result<PoolGuard, RtPoolError> {
    let taken = |p: &Pool| {
        p.owned
            .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
            .is_ok()
    };
    let index = POOLS
        .iter()
        .position(taken)
        .ok_or(RtPoolError::HeldElsewhere)?;
    let pool = &POOLS[index];
    if pool.start.load(Ordering::Relaxed) == 0 {
        if let Err(e) = map(pool) {
            pool.owned.store(false, Ordering::Release);
            return Err(e);
        }
    }
    OWNER.with(|o| o.set(index));
    Ok(PoolGuard {
        pool: index,
        _not_send: std::marker::PhantomData,
    })
}

/// Maps `pool`'s memory, touches it and hands it to its TLSF (its owner,
/// once).
fn map(pool: &Pool) -> Result<(), RtPoolError> {
    let layout = Layout::from_size_align(RT_POOL_BYTES, 4096).expect("valid pool layout");
    // SAFETY: non-zero size; the memory is never returned (static pool).
    let base = unsafe { System.alloc(layout) };
    if base.is_null() {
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
    // SAFETY: the calling thread owns the pool (`owned` taken by
    // `install`); the block is valid, unused and lives for the rest of
    // the process.
    unsafe { (*pool.tlsf.get()).insert_free_block_ptr(block) };
    pool.start.store(base as usize, Ordering::Relaxed);
    pool.end
        .store(base as usize + RT_POOL_BYTES, Ordering::Relaxed);
    Ok(())
}

/// The pools' figures so far.
pub fn stats() -> PoolStats {
    let mapped = POOLS
        .iter()
        .filter(|p| p.start.load(Ordering::Relaxed) != 0)
        .count() as u64;
    PoolStats {
        installed: mapped > 0,
        bytes: mapped * RT_POOL_BYTES as u64,
        served: SERVED.load(Ordering::Relaxed),
        high_water_bytes: HIGH_WATER.load(Ordering::Relaxed),
        exhausted: EXHAUSTED.load(Ordering::Relaxed),
    }
}

/// The pool the calling thread holds.
#[inline]
fn owned_pool() -> Option<&'static Pool> {
    let index = OWNER.try_with(|o| o.get()).unwrap_or(NO_POOL);
    POOLS.get(index)
}

#[inline]
fn pool_layout(layout: Layout) -> Option<Layout> {
    Layout::from_size_align(layout.size().max(MIN_BLOCK), layout.align().max(MIN_ALIGN)).ok()
}

/// Whether `ptr` lies in a pool.
#[inline]
pub(crate) fn owns(ptr: *mut u8) -> bool {
    pool_of(ptr).is_some()
}

/// The pool whose memory holds `ptr`.
#[inline]
fn pool_of(ptr: *mut u8) -> Option<&'static Pool> {
    let p = ptr as usize;
    POOLS.iter().find(|pool| pool.holds(p))
}

/// Returns the blocks other threads freed into `pool` (its owner only).
#[inline]
fn drain_deferred(pool: &Pool, tlsf: &mut PoolTlsf) {
    if pool.deferred.load(Ordering::Relaxed).is_null() {
        return;
    }
    let mut node = pool.deferred.swap(std::ptr::null_mut(), Ordering::Acquire);
    while let Some(n) = NonNull::new(node) {
        // SAFETY: every node was written by `free` into a block of this
        // pool that nothing uses any more; the Acquire swap made its
        // fields visible.
        let Deferred { next, align } = unsafe { n.as_ptr().read() };
        // SAFETY: the block came from this TLSF with this alignment.
        unsafe { tlsf.deallocate(n.cast(), align) };
        node = next;
    }
}

/// Serves `layout` from the calling thread's pool; `None` (the caller uses
/// the system allocator) when it holds none or it is full.
#[inline]
pub(crate) fn alloc(layout: Layout) -> Option<*mut u8> {
    let pool = owned_pool()?;
    let pl = pool_layout(layout)?;
    // SAFETY: the calling thread owns this pool (OWNER), so nothing else
    // touches its TLSF state.
    let tlsf = unsafe { &mut *pool.tlsf.get() };
    drain_deferred(pool, tlsf);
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

/// Frees a pool block (`owns(ptr)` must hold): at once on its pool's
/// owner, else through that pool's deferred list.
#[inline]
pub(crate) fn free(ptr: *mut u8, layout: Layout) {
    let Some(pl) = pool_layout(layout) else {
        return;
    };
    let Some(pool) = pool_of(ptr) else { return };
    IN_USE.fetch_sub(pl.size() as u64, Ordering::Relaxed);
    let Some(nn) = NonNull::new(ptr) else { return };
    if owned_pool().is_some_and(|mine| std::ptr::eq(mine, pool)) {
        // SAFETY: the owner of the block's pool (see `alloc`); the block
        // came from its TLSF with this alignment.
        unsafe { (*pool.tlsf.get()).deallocate(nn, pl.align()) };
        return;
    }
    let node = ptr.cast::<Deferred>();
    let mut head = pool.deferred.load(Ordering::Relaxed);
    loop {
        // SAFETY: the block is at least MIN_BLOCK bytes, aligned to
        // MIN_ALIGN, and no longer used by anyone: it can hold the node.
        unsafe {
            node.write(Deferred {
                next: head,
                align: pl.align(),
            })
        };
        match pool
            .deferred
            .compare_exchange_weak(head, node, Ordering::Release, Ordering::Relaxed)
        {
            Ok(_) => return,
            Err(h) => head = h,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // The global allocator of unit tests is the system's, so these drive
    // the pools' functions directly. One test, so that no other test of
    // this binary holds a pool meanwhile.
    #[test]
    fn each_owner_allocates_from_its_own_pool_and_others_free_through_its_list() {
        let guard = install().unwrap();
        let mine = owned_pool().unwrap() as *const Pool as usize;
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
        let deferred = |p: usize| {
            // SAFETY: `p` is the address of one of POOLS.
            let pool = unsafe { &*(p as *const Pool) };
            pool.deferred.load(Ordering::Relaxed).is_null()
        };
        assert!(!deferred(mine));
        let r = alloc(l).unwrap();
        assert!(deferred(mine));
        free(r, l);
        let after = stats();
        assert_eq!(after.served - before.served, 3);
        assert!(after.high_water_bytes >= 48);
        // Too big for the pool: refused and counted, not a panic.
        let huge = Layout::from_size_align(2 * RT_POOL_BYTES, 8).unwrap();
        assert_eq!(alloc(huge), None);
        assert_eq!(stats().exhausted - after.exhausted, 1);
        // A thread without a pool gets nothing from one.
        assert_eq!(
            std::thread::spawn(move || alloc(l).map(|p| p as usize))
                .join()
                .unwrap(),
            None
        );
        // Every other thread that asks gets a pool of its own, until all
        // MAX_POOLS are held; a block of one pool freed on another pool's
        // owner goes back to its own pool's list.
        let (held_tx, held_rx) = std::sync::mpsc::channel();
        let (go_tx, go_rx) = std::sync::mpsc::channel::<()>();
        let go_rx = std::sync::Arc::new(std::sync::Mutex::new(go_rx));
        let others: Vec<_> = (1..MAX_POOLS)
            .map(|_| {
                let (held_tx, go_rx) = (held_tx.clone(), go_rx.clone());
                std::thread::spawn(move || {
                    let g = install().unwrap();
                    let pool = owned_pool().unwrap() as *const Pool as usize;
                    let block = alloc(l).unwrap() as usize;
                    held_tx.send((pool, block)).unwrap();
                    let _ = go_rx.lock().unwrap().recv();
                    drop(g);
                })
            })
            .collect();
        let held: Vec<(usize, usize)> = (1..MAX_POOLS).map(|_| held_rx.recv().unwrap()).collect();
        let mut pools: Vec<usize> = held.iter().map(|h| h.0).chain([mine]).collect();
        pools.sort();
        pools.dedup();
        assert_eq!(pools.len(), MAX_POOLS, "each owner has its own pool");
        assert_eq!(
            std::thread::spawn(|| install().map(|_| ())).join().unwrap(),
            Err(RtPoolError::HeldElsewhere)
        );
        let (theirs, block) = held[0];
        free(block as *mut u8, l);
        assert!(!deferred(theirs), "freed into its own pool's list");
        assert!(deferred(mine));
        for _ in &others {
            go_tx.send(()).unwrap();
        }
        others.into_iter().for_each(|t| t.join().unwrap());
        assert_eq!(stats().bytes, (MAX_POOLS * RT_POOL_BYTES) as u64);
        drop(guard);
        assert_eq!(alloc(l), None, "no pool after the guard dropped");
        // A pool given up is there for the next thread.
        assert!(std::thread::spawn(|| install().map(|_| ()))
            .join()
            .unwrap()
            .is_ok());
    }
}
