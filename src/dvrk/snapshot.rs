//! Lock-free publication of small fixed-size values between threads, made only of atomics.
//!
//! Owns a single-writer sequence lock whose payload is `N` `AtomicU64` words, so it needs no
//! `unsafe`: the writer makes the sequence odd, stores the words and makes it even again; a
//! reader keeps a copy only when it read the same even sequence before and after. A reader
//! that keeps losing the race gives up after [`READ_ATTEMPTS`] tries (`None`), so a writer
//! preempted mid-write never stalls it. Used for the arm state (receive thread → anyone) and
//! the command in flight (release thread → receive thread). `shared_counters!` declares a
//! counter set together with its relaxed-atomic published copy.
//! and its named listing (summaries print it, `--json` serialises it).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering, fence};

/// How many times a read torn by a concurrent write is retried.
pub const READ_ATTEMPTS: usize = 64;

#[derive(Debug)]
struct Words<const N: usize> {
    seq: AtomicU64,
    words: [AtomicU64; N],
}

/// The writing half; exactly one exists per cell (not `Clone`).
#[derive(Debug)]
pub struct WordsWriter<const N: usize> {
    cell: Arc<Words<N>>,
}

/// A reading half; clone it for every reader.
#[derive(Debug, Clone)]
pub struct WordsReader<const N: usize> {
    cell: Arc<Words<N>>,
}

/// A cell holding `initial`, its writer and a first reader.
pub fn words<const N: usize>(initial: [u64; N]) -> (WordsWriter<N>, WordsReader<N>) {
    let cell = Arc::new(Words {
        seq: AtomicU64::new(0),
        words: initial.map(AtomicU64::new),
    });
    (
        WordsWriter {
            cell: Arc::clone(&cell),
        },
        WordsReader { cell },
    )
}

impl<const N: usize> WordsWriter<N> {
    /// Publish `value`. Never blocks.
    pub fn write(&mut self, value: &[u64; N]) {
        let c = &*self.cell;
        let s = c.seq.load(Ordering::Relaxed);
        c.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        // Orders the odd sequence number before the words.
        fence(Ordering::Release);
        for (w, v) in c.words.iter().zip(value) {
            w.store(*v, Ordering::Relaxed);
        }
        c.seq.store(s.wrapping_add(2), Ordering::Release);
    }
}

impl<const N: usize> WordsReader<N> {
    /// The latest complete value, or `None` after [`READ_ATTEMPTS`] torn reads.
    pub fn read(&self) -> Option<[u64; N]> {
        let c = &*self.cell;
        for _ in 0..READ_ATTEMPTS {
            let s1 = c.seq.load(Ordering::Acquire);
            if s1 & 1 == 0 {
                let copy: [u64; N] = std::array::from_fn(|i| c.words[i].load(Ordering::Relaxed));
                // Orders the word loads before the second sequence read.
                fence(Ordering::Acquire);
                if c.seq.load(Ordering::Relaxed) == s1 {
                    return Some(copy);
                }
            }
            std::hint::spin_loop();
        }
        None
    }

    /// Number of completed writes.
    pub fn version(&self) -> u64 {
        self.cell.seq.load(Ordering::Acquire) / 2
    }
}

/// Declare a `Copy` counter struct (plain `u64` fields, owned by one thread) and its shared
/// copy (relaxed atomics; each field up to date, the set not a consistent snapshot) with
/// `publish` and `load`.
macro_rules! shared_counters {
    ($(#[doc = $sdoc:literal])* $name:ident, $shared:ident;
     $($(#[doc = $doc:literal])* $field:ident,)*) => {
        $(#[doc = $sdoc])*
        #[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
        pub struct $name {
            $($(#[doc = $doc])* pub $field: u64,)*
        }

        impl $name {
            /// Every counter with its name, in declaration order (for summaries).
            pub fn named(&self) -> Vec<(&'static str, u64)> {
                vec![$((stringify!($field), self.$field),)*]
            }
        }

        #[doc = concat!("[`", stringify!($name), "`] published lock-free by the thread that owns them.")]
        #[derive(Debug, Default)]
        pub struct $shared {
            $($field: std::sync::atomic::AtomicU64,)*
        }

        impl $shared {
            pub fn publish(&self, c: &$name) {
                $(self.$field.store(c.$field, std::sync::atomic::Ordering::Relaxed);)*
            }

            pub fn load(&self) -> $name {
                $name { $($field: self.$field.load(std::sync::atomic::Ordering::Relaxed),)* }
            }
        }
    };
}
pub(crate) use shared_counters;

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicBool;

    #[test]
    fn reads_the_latest_write_and_counts_versions() {
        let (mut w, r) = words([0u64; 3]);
        assert_eq!((r.read(), r.version()), (Some([0; 3]), 0));
        w.write(&[1, 2, 3]);
        w.write(&[4, 5, 6]);
        assert_eq!((r.clone().read(), r.version()), (Some([4, 5, 6]), 2));
    }

    #[test]
    fn a_write_in_progress_is_not_read() {
        let (w, r) = words([7u64]);
        w.cell.seq.store(1, Ordering::Relaxed);
        assert_eq!(r.read(), None);
    }

    #[test]
    fn concurrent_reads_are_never_torn() {
        use std::sync::atomic::AtomicU64;
        let (mut w, r) = words([0u64; 8]);
        let stop = Arc::new(AtomicBool::new(false));
        let seen = Arc::new(AtomicU64::new(0));
        let (stop_r, seen_r) = (Arc::clone(&stop), Arc::clone(&seen));
        let reader = std::thread::spawn(move || {
            while !stop_r.load(Ordering::Relaxed) {
                if let Some(v) = r.read() {
                    assert!(v.iter().all(|x| *x == v[0]), "torn read {v:?}");
                    seen_r.fetch_add(1, Ordering::Relaxed);
                }
            }
        });
        // Keep writing until the reader has raced many writes (bounded).
        let mut k = 1u64;
        while seen.load(Ordering::Relaxed) < 20_000 && k < 100_000_000 {
            w.write(&[k; 8]);
            k += 1;
        }
        stop.store(true, Ordering::Relaxed);
        reader.join().unwrap();
        assert!(seen.load(Ordering::Relaxed) >= 20_000);
    }
}
