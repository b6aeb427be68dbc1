//! A fixed-capacity, wait-free single-producer single-consumer ring.
//!
//! The real-time thread pushes; a normal-priority thread pops. Push never
//! blocks, never allocates and never takes a lock: when the ring is full the
//! item is dropped and counted, so a starved consumer can never stall the loop.
//!
//! Items need not be `Copy`: [`Producer::try_push`] hands a refused item
//! back instead of dropping it, so an owned buffer (a learning memory) can
//! travel between the real-time thread and a helper without ever being
//! freed on the real-time side. Items left in the ring are dropped with it.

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

impl<T> Drop for Shared<T> {
    fn drop(&mut self) {
        let head = *self.head.get_mut();
        let mut tail = *self.tail.get_mut();
        while tail != head {
            // SAFETY: slots between tail and head were written and not read;
            // `&mut self` means no other side can touch them now.
            unsafe { self.buf[tail].get_mut().assume_init_drop() };
            tail = (tail + 1) % self.buf.len();
        }
    }
}

/// A ring with room for `capacity` items (all memory allocated now).
pub fn ring<T: Send>(capacity: usize) -> (Producer<T>, Consumer<T>) {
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
        match self.try_push(item) {
            Ok(()) => true,
            Err(_) => {
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }
}

impl<T: Send> Producer<T> {
    /// Pushes an item, or hands it back when the ring is full (not counted).
    #[inline]
    pub fn try_push(&mut self, item: T) -> Result<(), T> {
        let s = &*self.shared;
        let head = s.head.load(Ordering::Relaxed);
        let next = (head + 1) % s.buf.len();
        if next == s.tail.load(Ordering::Acquire) {
            return Err(item);
        }
        // SAFETY: slot `head` is not visible to the consumer until head is published.
        unsafe { (*s.buf[head].get()).write(item) };
        s.head.store(next, Ordering::Release);
        Ok(())
    }

    /// Items dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }
}

impl<T: Send> Consumer<T> {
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
        let item = unsafe { (*s.buf[tail].get()).assume_init_read() };
        s.tail.store((tail + 1) % s.buf.len(), Ordering::Release);
        Some(item)
    }

    /// Items dropped by the producer because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// True when the producer half is gone; every item it pushed is then
    /// visible to [`Consumer::pop`].
    pub fn producer_gone(&self) -> bool {
        let gone = Arc::strong_count(&self.shared) == 1;
        if gone {
            // Pairs with the release of the producer's drop of its Arc.
            std::sync::atomic::fence(Ordering::Acquire);
        }
        gone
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
    fn owned_items_come_back_when_full_and_leftovers_are_dropped() {
        let (mut p, mut c) = ring::<Vec<u8>>(1);
        assert!(p.try_push(vec![1]).is_ok());
        assert_eq!(
            p.try_push(vec![2]),
            Err(vec![2]),
            "refused item handed back"
        );
        assert_eq!(
            p.dropped(),
            0,
            "a handed-back item is not counted as dropped"
        );
        assert_eq!(c.pop(), Some(vec![1]));
        assert!(p.try_push(vec![3]).is_ok());
        // Dropping the ring drops what it still holds .
        let (mut p2, c2) = ring::<std::sync::Arc<u8>>(2);
        let a = std::sync::Arc::new(7u8);
        assert!(p2.try_push(a.clone()).is_ok());
        assert_eq!(std::sync::Arc::strong_count(&a), 2);
        drop((p2, c2));
        assert_eq!(std::sync::Arc::strong_count(&a), 1, "leftover item dropped");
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
