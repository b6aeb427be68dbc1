//! A per-seq table of two stamps that one thread writes and another reads
//! without a lock: a seqlock per slot, correct on weak memory models.
//!
//! Each slot holds a tag (its seq + 1; 0 while it is being written) and
//! two words. The orderings follow Boehm, "Can seqlocks get along with
//! programming language memory models?" (MSPC 2012):
//! - the writer clears the tag, then a release fence keeps the data stores
//!   that follow from becoming visible before the cleared tag; the new tag
//!   is stored with release, after the data;
//! - the reader loads the tag with acquire, then the data, then an acquire
//!   fence before it loads the tag again, so that a data word written by a
//!   later put makes that put's cleared tag visible to the re-check.
//!
//! Without the writer's fence, or the reader's, a reader on aarch64 can
//! pair one put's tag with another's stamps. `tests/seq_stamps_model.rs`
//! checks both orderings under loom, which explores the C++11 memory
//! model's reorderings: this one holds, the one without the fences tears.
//!
//! The file names its atomics through `super::atomic`, so that the loom
//! test compiles this very file against loom's atomics.

use super::atomic::{fence, AtomicU64, Ordering};

/// Slots of a [`SeqStamps`] table by default: far more ticks than are ever in flight.
pub const SLOTS: usize = 256;

/// Two stamps per seq, written by one thread and read by another without a
/// lock (see the module's documentation for the orderings).
pub struct SeqStamps<const N: usize = SLOTS> {
    slots: [[AtomicU64; 3]; N],
}

impl<const N: usize> Default for SeqStamps<N> {
    fn default() -> Self {
        SeqStamps {
            slots: std::array::from_fn(|_| std::array::from_fn(|_| AtomicU64::new(0))),
        }
    }
}

impl<const N: usize> SeqStamps<N> {
    /// Records `a` and `b` for `seq` (one writer thread per table).
    pub fn put(&self, seq: u64, a: u64, b: u64) {
        let s = &self.slots[seq as usize % N];
        s[0].store(0, Ordering::Relaxed);
        fence(Ordering::Release);
        s[1].store(a, Ordering::Relaxed);
        s[2].store(b, Ordering::Relaxed);
        s[0].store(seq + 1, Ordering::Release);
    }

    /// The stamps of `seq`, if its slot holds them whole.
    pub fn get(&self, seq: u64) -> Option<(u64, u64)> {
        let s = &self.slots[seq as usize % N];
        let tag = s[0].load(Ordering::Acquire);
        if tag != seq + 1 {
            return None;
        }
        let (a, b) = (s[1].load(Ordering::Relaxed), s[2].load(Ordering::Relaxed));
        fence(Ordering::Acquire);
        (s[0].load(Ordering::Relaxed) == tag).then_some((a, b))
    }
}
