//! The one single-writer sequence lock for `Copy` snapshots, made only of atomics: the writer
//! never waits, readers never lock, allocate or block.
//!
//! Owns the publication protocol between one writer thread ([`SeqWriter`]: the estimator, the
//! vision ingest, the arm link's receive and release threads) and any number of readers
//! ([`SeqReader`], e.g. the real-time release scheduler). The writer makes the sequence number
//! odd, stores the value and makes it even again; a reader copies the value out between two
//! reads of the sequence number and keeps it only when both are the same even number. A reader
//! that keeps losing the race gives up after [`READ_ATTEMPTS`] tries and returns `None` (the
//! caller keeps its previous copy), so a writer preempted mid-write cannot stall it.
//!
//! The value lives in atomic 64-bit words, so the racing copy is never a data race. The words
//! are `AtomicMaybeUninit<u64>` (crate `atomic-maybe-uninit`): a `T` with padding moves
//! through them byte for byte without its uninitialised padding ever becoming an integer. A
//! torn copy stays a `MaybeUninit<T>` and is discarded. Under `cfg(loom)` (the model test in
//! the README's *Tests*) the words are loom's `AtomicU64`, and only padding-free values are
//! used.

use std::marker::PhantomData;
use std::mem::{MaybeUninit, size_of};

#[cfg(not(all(loom, test)))]
use std::sync::{
    Arc,
    atomic::{AtomicU64, Ordering, fence},
};

#[cfg(all(loom, test))]
use loom::sync::{
    Arc,
    atomic::{AtomicU64, Ordering, fence},
};

/// How many times [`SeqReader::read`] retries a read torn by a concurrent write.
pub const READ_ATTEMPTS: usize = 64;

/// One payload word, loaded and stored with relaxed ordering (the sequence number orders them).
#[cfg(not(all(loom, test)))]
mod word {
    use atomic_maybe_uninit::AtomicMaybeUninit;
    use std::mem::MaybeUninit;
    use std::sync::atomic::Ordering;

    pub type Word = AtomicMaybeUninit<u64>;

    pub fn new(v: MaybeUninit<u64>) -> Word {
        AtomicMaybeUninit::new(v)
    }

    pub fn load(w: &Word) -> MaybeUninit<u64> {
        w.load(Ordering::Relaxed)
    }

    pub fn store(w: &Word, v: MaybeUninit<u64>) {
        w.store(v, Ordering::Relaxed);
    }
}

/// Loom's atomics for the model test; its payloads have no padding, so every word is init.
#[cfg(all(loom, test))]
mod word {
    use loom::sync::atomic::{AtomicU64, Ordering};
    use std::mem::MaybeUninit;

    pub type Word = AtomicU64;

    pub fn new(v: MaybeUninit<u64>) -> Word {
        // SAFETY: loom builds only use padding-free payloads (see the module doc).
        AtomicU64::new(unsafe { v.assume_init() })
    }

    pub fn load(w: &Word) -> MaybeUninit<u64> {
        MaybeUninit::new(w.load(Ordering::Relaxed))
    }

    pub fn store(w: &Word, v: MaybeUninit<u64>) {
        // SAFETY: as in `new`.
        w.store(unsafe { v.assume_init() }, Ordering::Relaxed);
    }
}

const WORD: usize = size_of::<u64>();

struct Cell<T> {
    seq: AtomicU64,
    words: Box<[word::Word]>,
    _value: PhantomData<T>,
}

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

/// Bytes of word `i` of a `T` (the last word may be partial).
fn word_len<T>(i: usize) -> usize {
    (size_of::<T>() - i * WORD).min(WORD)
}

/// Word `i` of `value`'s bytes, padding and all.
fn word_of<T: Copy>(value: &T, i: usize) -> MaybeUninit<u64> {
    let mut w = MaybeUninit::<u64>::uninit();
    // SAFETY: bytes `i*8 .. i*8 + word_len` lie inside `*value`; the destination is a distinct
    // 8-byte local. An untyped byte copy carries uninitialised (padding) bytes as they are.
    unsafe {
        std::ptr::copy_nonoverlapping(
            std::ptr::from_ref(value).cast::<u8>().add(i * WORD),
            w.as_mut_ptr().cast::<u8>(),
            word_len::<T>(i),
        );
    }
    w
}

/// A cell holding `initial`, and its writer and first reader. Allocates the cell (once).
pub fn seqlock<T: Copy>(initial: T) -> (SeqWriter<T>, SeqReader<T>) {
    let n = size_of::<T>().div_ceil(WORD);
    let cell = Arc::new(Cell {
        seq: AtomicU64::new(0),
        words: (0..n).map(|i| word::new(word_of(&initial, i))).collect(),
        _value: PhantomData,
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
        // Orders the odd sequence number before the words.
        fence(Ordering::Release);
        for (i, w) in c.words.iter().enumerate() {
            word::store(w, word_of(&value, i));
        }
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
        let mut copy = MaybeUninit::<T>::uninit();
        for (i, w) in c.words.iter().enumerate() {
            let v = word::load(w);
            // SAFETY: bytes `i*8 .. i*8 + word_len` lie inside `copy`; the source is a local.
            unsafe {
                std::ptr::copy_nonoverlapping(
                    v.as_ptr().cast::<u8>(),
                    copy.as_mut_ptr().cast::<u8>().add(i * WORD),
                    word_len::<T>(i),
                );
            }
        }
        // Orders the word loads before the second sequence read.
        fence(Ordering::Acquire);
        let s2 = c.seq.load(Ordering::Relaxed);
        // SAFETY: no write started or finished during the copy, so every byte is that of the
        // write that made the sequence number `s1`: a whole, valid `T`.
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

#[cfg(all(test, not(loom)))]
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

    /// Padding and a size that is not a multiple of 8 go through the words unchanged.
    #[test]
    fn a_padded_value_round_trips() {
        #[derive(Debug, Clone, Copy, PartialEq)]
        struct Padded {
            flag: bool,
            x: f64,
            tag: Option<u8>,
        }
        let v = Padded {
            flag: true,
            x: -2.5,
            tag: Some(7),
        };
        let (mut w, r) = seqlock(Padded {
            flag: false,
            x: 0.0,
            tag: None,
        });
        w.write(v);
        assert_eq!(r.read(), Some(v));
        let (mut w3, r3) = seqlock([1u8, 2, 3]);
        w3.write([4, 5, 6]);
        assert_eq!(r3.read(), Some([4, 5, 6]));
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

/// Loom explores every interleaving of one writer's two writes with one reader's attempt:
/// whatever the reader accepts is a whole value that was written.
#[cfg(all(test, loom))]
mod loom_model {
    use super::*;

    #[test]
    fn a_reader_accepts_only_whole_writes() {
        loom::model(|| {
            let (mut w, r) = seqlock([0u64; 2]);
            let reader = loom::thread::spawn(move || r.try_read());
            w.write([1, 1]);
            w.write([2, 2]);
            if let Some(v) = reader.join().unwrap() {
                assert!(v[0] == v[1] && v[0] <= 2, "torn or invented read {v:?}");
            }
        });
    }
}
