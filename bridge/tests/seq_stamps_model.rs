//! The bridge's per-seq stamp table under loom's model of the C++11 memory
//! model: every interleaving and every reordering the model allows of a
//! writer putting two seqs into one slot while a reader gets the first.
//! The table's own file is compiled here against loom's atomics; a copy
//! without the seqlock's fences is checked beside it, and must tear, so
//! that the model is shown to see the defect the fences prevent.

#![forbid(unsafe_code)]

mod atomic {
    pub use loom::sync::atomic::{fence, AtomicU64};
    pub use std::sync::atomic::Ordering;
}

#[path = "../src/seq_stamps.rs"]
#[allow(dead_code)]
mod seq_stamps;

use loom::sync::Arc;
use seq_stamps::SeqStamps;

/// The read every model run checks: a hit is one put's stamps, whole.
fn whole(got: Option<(u64, u64)>) {
    if let Some((a, b)) = got {
        assert!((a, b) == (10, 11), "seq 0 read as ({a}, {b})");
    }
}

/// A table of stamps, as the model drives it.
trait Table: Default + Send + Sync + 'static {
    fn put(&self, seq: u64, a: u64, b: u64);
    fn get(&self, seq: u64) -> Option<(u64, u64)>;
}

impl Table for SeqStamps<1> {
    fn put(&self, seq: u64, a: u64, b: u64) {
        SeqStamps::put(self, seq, a, b)
    }
    fn get(&self, seq: u64) -> Option<(u64, u64)> {
        SeqStamps::get(self, seq)
    }
}

/// Every execution of: a writer puts seq 0, then seq 1 into the same
/// slot, while a reader gets seq 0; each read must be whole.
fn model<T: Table>() {
    loom::model(|| {
        let t = Arc::new(T::default());
        let w = t.clone();
        let writer = loom::thread::spawn(move || {
            w.put(0, 10, 11);
            w.put(1, 20, 21);
        });
        whole(t.get(0));
        writer.join().unwrap();
    });
}

#[test]
fn a_reader_never_pairs_one_puts_tag_with_anothers_stamps() {
    // One slot: seq 1 overwrites seq 0's stamps.
    model::<SeqStamps<1>>();
}

/// The ordering without the fences: the data stored relaxed after a
/// release store of the cleared tag, and no acquire fence before the
/// re-check.
mod unfenced {
    use loom::sync::atomic::AtomicU64;
    use std::sync::atomic::Ordering;

    #[derive(Default)]
    pub struct Stamps {
        slot: [AtomicU64; 3],
    }

    impl super::Table for Stamps {
        fn put(&self, seq: u64, a: u64, b: u64) {
            let s = &self.slot;
            s[0].store(0, Ordering::Release);
            s[1].store(a, Ordering::Relaxed);
            s[2].store(b, Ordering::Relaxed);
            s[0].store(seq + 1, Ordering::Release);
        }

        fn get(&self, seq: u64) -> Option<(u64, u64)> {
            let s = &self.slot;
            let tag = s[0].load(Ordering::Acquire);
            let (a, b) = (s[1].load(Ordering::Relaxed), s[2].load(Ordering::Relaxed));
            (tag == seq + 1 && s[0].load(Ordering::Acquire) == tag).then_some((a, b))
        }
    }
}

#[test]
fn without_the_fences_the_model_finds_a_torn_read() {
    let found = std::panic::catch_unwind(model::<unfenced::Stamps>);
    assert!(
        found.is_err(),
        "loom found no torn read in the unfenced seqlock: the model test above proves nothing"
    );
}
