//! A single-writer sequence lock for `Copy` snapshots: the writer never waits, readers never
//! lock, allocate or block.
//!
//! Owns the publication protocol between the estimator thread (one [`SeqWriter`]) and any
//! number of readers ([`SeqReader`], e.g. the real-time release scheduler). The writer makes
//! the sequence number odd, copies the value in, and makes it even again; a reader copies the
//! value out between two reads of the sequence number and keeps it only when both are the same
//! even number. A reader that keeps losing the race to the writer gives up after
//! [`READ_ATTEMPTS`] tries and returns `None` (the caller keeps its previous copy), so a
//! writer preempted in the middle of a write cannot stall it.

use std::cell::UnsafeCell;
use std::mem::MaybeUninit;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering, fence};

/// How many times [`SeqReader::read`] retries a read torn by a concurrent write.
pub const READ_ATTEMPTS: usize = 64;

struct Cell<T> {
    seq: AtomicU64,
    value: UnsafeCell<T>,
}

// SAFETY: the value is only written through the unique `SeqWriter` and only read by copying
// it out under the sequence protocol; a copy made during a write is never used (it stays a
// `MaybeUninit` and is discarded). `T: Copy` means no destructor can observe a torn value.
unsafe impl<T: Copy + Send> Sync for Cell<T> {}

/// The writing half: exactly one exists per cell (it is not `Clone`).
pub struct SeqWriter<T: Copy> {
    cell: Arc<Cell<T>>,
}

/// A reading half; clone it for every reader.
pub struct SeqReader<T: Copy> {
    cell: Arc<Cell<T>>,
}

impl<T: Copy> Clone for SeqReader<T> {
    fn clone(&self) -> Self {
        SeqReader {
            cell: Arc::clone(&self.cell),
        }
    }
}

impl<T: Copy> std::fmt::Debug for SeqWriter<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SeqWriter")
            .field("version", &(self.cell.seq.load(Ordering::Relaxed) / 2))
            .finish()
    }
}

impl<T: Copy> std::fmt::Debug for SeqReader<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SeqReader")
            .field("version", &self.version())
            .finish()
    }
}

/// A cell holding `initial`, and its writer and first reader.
pub fn seqlock<T: Copy>(initial: T) -> (SeqWriter<T>, SeqReader<T>) {
    let cell = Arc::new(Cell {
        seq: AtomicU64::new(0),
        value: UnsafeCell::new(initial),
    });
    (
        SeqWriter {
            cell: Arc::clone(&cell),
        },
        SeqReader { cell },
    )
}

impl<T: Copy> SeqWriter<T> {
    /// Publish `value`. Never blocks; readers racing with it retry.
    pub fn write(&mut self, value: T) {
        let c = &*self.cell;
        let s = c.seq.load(Ordering::Relaxed);
        c.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        // Orders the odd sequence number before the value's bytes.
        fence(Ordering::Release);
        // SAFETY: `&mut self` on the unique writer: no other write is in progress. Readers may
        // copy concurrently; they discard what they copied unless the sequence number is
        // unchanged, which this write prevents until the store below.
        unsafe { std::ptr::write_volatile(c.value.get(), value) };
        c.seq.store(s.wrapping_add(2), Ordering::Release);
    }
}

impl<T: Copy> SeqReader<T> {
    /// One attempt: the value, or `None` when a write was in progress or overlapped the copy.
    pub fn try_read(&self) -> Option<T> {
        let c = &*self.cell;
        let s1 = c.seq.load(Ordering::Acquire);
        if s1 & 1 == 1 {
            return None;
        }
        // SAFETY: the pointer is valid and aligned for `T`. The copy is taken as
        // `MaybeUninit<T>`, so a torn copy (possibly an invalid bit pattern for `T`) is never
        // turned into a `T`.
        let copy = unsafe { std::ptr::read_volatile(c.value.get().cast::<MaybeUninit<T>>()) };
        // Orders the value's bytes before the second sequence read.
        fence(Ordering::Acquire);
        let s2 = c.seq.load(Ordering::Relaxed);
        // SAFETY: no write started or finished during the copy, so it is the complete value
        // of the write that made the sequence number `s1`.
        (s1 == s2).then(|| unsafe { copy.assume_init() })
    }

    /// The latest value, retrying torn reads up to [`READ_ATTEMPTS`] times.
    pub fn read(&self) -> Option<T> {
        for _ in 0..READ_ATTEMPTS {
            if let Some(v) = self.try_read() {
                return Some(v);
            }
            std::hint::spin_loop();
        }
        None
    }

    /// Number of completed writes (a reader can tell whether anything new was published).
    pub fn version(&self) -> u64 {
        self.cell.seq.load(Ordering::Acquire) / 2
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicBool;

    #[test]
    fn reads_the_latest_write() {
        let (mut w, r) = seqlock([0u64; 4]);
        assert_eq!((r.read(), r.version()), (Some([0; 4]), 0));
        w.write([1, 2, 3, 4]);
        w.write([5, 6, 7, 8]);
        let r2 = r.clone();
        assert_eq!((r2.read(), r2.version()), (Some([5, 6, 7, 8]), 2));
    }

    #[test]
    fn a_write_in_progress_is_not_read() {
        let (w, r) = seqlock(7u32);
        // Simulate a writer stopped between its two sequence stores.
        w.cell.seq.store(1, Ordering::Relaxed);
        assert_eq!(r.try_read(), None);
        assert_eq!(r.read(), None);
        w.cell.seq.store(2, Ordering::Relaxed);
        assert_eq!(r.read(), Some(7));
    }

    /// A 4 KiB value takes long enough to copy that readers overlap writes all the time; every
    /// value a reader accepts must be one the writer wrote whole, in increasing order.
    #[test]
    fn concurrent_reads_are_never_torn() {
        const WORDS: usize = 512;
        const WRITES: u64 = 200_000;
        let (mut w, r) = seqlock([0u64; WORDS]);
        let done = Arc::new(AtomicBool::new(false));
        let readers: Vec<_> = (0..2)
            .map(|_| {
                let (r, done) = (r.clone(), Arc::clone(&done));
                std::thread::spawn(move || {
                    let (mut accepted, mut refused, mut last) = (0u64, 0u64, 0u64);
                    while !done.load(Ordering::Relaxed) {
                        match r.try_read() {
                            Some(v) => {
                                assert!(v.iter().all(|&x| x == v[0]), "torn read: {}", v[0]);
                                assert!(v[0] >= last, "went back from {last} to {}", v[0]);
                                last = v[0];
                                accepted += 1;
                            }
                            None => refused += 1,
                        }
                    }
                    (accepted, refused)
                })
            })
            .collect();
        for k in 1..=WRITES {
            w.write([k; WORDS]);
        }
        done.store(true, Ordering::Relaxed);
        let mut total = (0, 0);
        for h in readers {
            let (a, t) = h.join().unwrap();
            total = (total.0 + a, total.1 + t);
        }
        assert!(total.0 > 0, "no read succeeded");
        assert_eq!(r.read(), Some([WRITES; WORDS]));
        assert_eq!(r.version(), WRITES);
    }
}
