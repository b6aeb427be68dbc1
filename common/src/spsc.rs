//! A fixed-capacity, wait-free single-producer single-consumer ring.
//!
//! The real-time thread pushes; a normal-priority thread pops. Push never
//! blocks, never allocates and never takes a lock: when the ring is full the
//! item is dropped and counted, so a starved consumer can never stall the loop.

use std::cell::UnsafeCell;
use std::mem::MaybeUninit;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;

struct Shared<T> {
    buf: Box<[UnsafeCell<MaybeUninit<T>>]>,
    head: AtomicUsize, // next slot to write (producer)
    tail: AtomicUsize, // next slot to read (consumer)
    dropped: AtomicU64,
}

// SAFETY: each slot is accessed by exactly one side at a time, as governed by
// the acquire/release head and tail indices; T: Send moves across threads.
unsafe impl<T: Send> Sync for Shared<T> {}

/// The pushing half (real-time side).
pub struct Producer<T> {
    shared: Arc<Shared<T>>,
}

/// The popping half (normal-priority side).
pub struct Consumer<T> {
    shared: Arc<Shared<T>>,
}

/// A ring with room for `capacity` items (all memory allocated now).
pub fn ring<T: Copy + Send>(capacity: usize) -> (Producer<T>, Consumer<T>) {
    let cap = capacity.max(1) + 1; // one slot stays empty to tell full from empty
    let buf = (0..cap)
        .map(|_| UnsafeCell::new(MaybeUninit::uninit()))
        .collect::<Vec<_>>()
        .into_boxed_slice();
    let shared = Arc::new(Shared {
        buf,
        head: AtomicUsize::new(0),
        tail: AtomicUsize::new(0),
        dropped: AtomicU64::new(0),
    });
    (
        Producer {
            shared: shared.clone(),
        },
        Consumer { shared },
    )
}

impl<T: Copy + Send> Producer<T> {
    /// Pushes an item; returns false (and counts it) when the ring is full.
    #[inline]
    pub fn push(&mut self, item: T) -> bool {
        let s = &*self.shared;
        let head = s.head.load(Ordering::Relaxed);
        let next = (head + 1) % s.buf.len();
        if next == s.tail.load(Ordering::Acquire) {
            s.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        // SAFETY: slot `head` is not visible to the consumer until head is published.
        unsafe { (*s.buf[head].get()).write(item) };
        s.head.store(next, Ordering::Release);
        true
    }

    /// Items dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }
}

impl<T: Copy + Send> Consumer<T> {
    /// Pops the oldest item, if any.
    #[inline]
    pub fn pop(&mut self) -> Option<T> {
        let s = &*self.shared;
        let tail = s.tail.load(Ordering::Relaxed);
        if tail == s.head.load(Ordering::Acquire) {
            return None;
        }
        // SAFETY: the producer published this slot (release on head) and will not
        // touch it again until tail moves past it.
        let item = unsafe { (*s.buf[tail].get()).assume_init() };
        s.tail.store((tail + 1) % s.buf.len(), Ordering::Release);
        Some(item)
    }

    /// Items dropped by the producer because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// True when the producer half is gone.
    pub fn producer_gone(&self) -> bool {
        Arc::strong_count(&self.shared) == 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fifo_full_and_dropped() {
        let (mut p, mut c) = ring::<u32>(3);
        assert!(p.push(1) && p.push(2) && p.push(3));
        assert!(!p.push(4));
        assert_eq!(p.dropped(), 1);
        assert_eq!((c.pop(), c.pop()), (Some(1), Some(2)));
        assert!(p.push(5));
        assert_eq!((c.pop(), c.pop(), c.pop()), (Some(3), Some(5), None));
    }

    #[test]
    fn across_threads_in_order() {
        let (mut p, mut c) = ring::<u64>(64);
        let t = std::thread::spawn(move || {
            let (mut next, mut full) = (0u64, 0u64);
            while next < 100_000 {
                if p.push(next) {
                    next += 1;
                } else {
                    full += 1;
                    std::hint::spin_loop();
                }
            }
            full
        });
        let mut expect = 0u64;
        while expect < 100_000 {
            if let Some(v) = c.pop() {
                assert_eq!(v, expect);
                expect += 1;
            }
        }
        let full = t.join().unwrap();
        assert_eq!(c.dropped(), full, "every refused push is counted");
        assert!(c.producer_gone());
    }
}
