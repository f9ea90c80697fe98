//! The one counters pattern of the crate: what is counted, by whom, and how others read it.
//!
//! - A pure core counts in a plain `Copy` struct of `u64` fields (`+= 1`), returned by value
//!   (`ModelCounters`, `SyncCounters`, `ClampCounts`, `DropCounters`, ...).
//! - A count bumped on one thread and read on another is a [`Counter`]: a relaxed atomic,
//!   bumped in place without allocation or locks (safe on the RT path).
//! - A set of such counters is declared once with [`counters!`]: a plain `Copy` struct (the
//!   snapshot: `Serialize`, field names = the JSON keys, [`named`](counters!) for summaries)
//!   and its shared twin of [`Counter`]s with `snapshot()` (and `publish()` for a thread that
//!   keeps the plain struct and publishes it). Each field of a snapshot is exact; the set is
//!   not read at one instant (relaxed loads, one by one).
//! - Names: a count's field says what was counted (`tx_frames`, `rx_dropped`, `refused`) and
//!   is its JSON key and its summary label; the bump verbs are `incr`/`add` (`set` only to
//!   publish a count kept elsewhere), the read is `snapshot()` for a set, `get()` for one.
//! - A set that must be read consistently (the ingest counters, whose publication is also the
//!   ingest thread's heartbeat) is published whole through [`crate::seqlock`] instead.
//!
//! No metrics crate: the ones on crates.io (`metrics`, `prometheus-client`) register counters
//! by name in a global registry; here every set is a fixed struct known at compile time.

use std::sync::atomic::{AtomicU64, Ordering};

/// A count shared between threads: a relaxed atomic `u64`. Every bump is counted exactly
/// (atomic read-modify-write); a reader sees some value between the ones before and after
/// the bumps running at the time.
#[derive(Debug, Default)]
#[repr(transparent)]
pub struct Counter(AtomicU64);

impl Counter {
    pub const fn new() -> Counter {
        Counter(AtomicU64::new(0))
    }

    /// One more.
    pub fn incr(&self) {
        self.add(1);
    }

    pub fn add(&self, n: u64) {
        self.0.fetch_add(n, Ordering::Relaxed);
    }

    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }

    /// Overwrites the count (publishing a count kept elsewhere).
    pub fn set(&self, n: u64) {
        self.0.store(n, Ordering::Relaxed);
    }
}

/// Declare a counter set: `Plain, Shared; field, ...` gives a `Copy` struct `Plain` of `u64`
/// fields (the snapshot) with `named()`, and `Shared`, its [`Counter`] twin, with
/// `snapshot() -> Plain` and `publish(&Plain)`. After the counters, `; field: Type, ...`
/// adds fields to `Shared` only (state that is not a count, e.g. a flag).
macro_rules! counters {
    ($(#[doc = $sdoc:literal])* $name:ident, $shared:ident;
     $($(#[doc = $doc:literal])* $field:ident,)*
     $(; $($(#[doc = $xdoc:literal])* $extra:ident: $xty:ty,)*)?) => {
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

        #[doc = concat!("[`", stringify!($name), "`] shared between threads: bumped in place or published.")]
        #[derive(Debug, Default)]
        pub struct $shared {
            $($(#[doc = $doc])* pub $field: $crate::counters::Counter,)*
            $($($(#[doc = $xdoc])* pub $extra: $xty,)*)?
        }

        impl $shared {
            /// Every counter now (each exact, not all at one instant).
            pub fn snapshot(&self) -> $name {
                $name { $($field: self.$field.get(),)* }
            }

            /// Stores every counter of `c` (for a thread that counts in the plain struct).
            pub fn publish(&self, c: &$name) {
                $(self.$field.set(c.$field);)*
            }
        }
    };
}
pub(crate) use counters;

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;

    counters! {
        /// Test set.
        Plain, Shared;
        /// First.
        a,
        b,
        ;
        /// Not a count.
        flag: AtomicBool,
    }

    #[test]
    fn bumps_from_two_threads_add_up_exactly() {
        let shared = Arc::new(Shared::default());
        let bump = |s: Arc<Shared>, n: u64| {
            std::thread::spawn(move || {
                for i in 0..n {
                    s.a.incr();
                    s.b.add(i % 3);
                }
            })
        };
        let (t1, t2) = (
            bump(Arc::clone(&shared), 100_000),
            bump(Arc::clone(&shared), 70_000),
        );
        t1.join().unwrap();
        t2.join().unwrap();
        let expect_b = |n: u64| (0..n).map(|i| i % 3).sum::<u64>();
        assert_eq!(
            shared.snapshot(),
            Plain {
                a: 170_000,
                b: expect_b(100_000) + expect_b(70_000)
            }
        );
    }

    #[test]
    fn a_snapshot_taken_while_counting_is_between_the_counts_before_and_after() {
        let shared = Arc::new(Shared::default());
        let writer = {
            let s = Arc::clone(&shared);
            std::thread::spawn(move || {
                for _ in 0..200_000 {
                    s.a.incr();
                }
                s.flag.store(true, std::sync::atomic::Ordering::Release);
            })
        };
        let mut last = shared.snapshot();
        while !shared.flag.load(std::sync::atomic::Ordering::Acquire) {
            let now = shared.snapshot();
            // a counter never goes back, and never passes what the writer did
            assert!(now.a >= last.a && now.a <= 200_000, "{last:?} then {now:?}");
            assert_eq!(now.b, 0);
            last = now;
        }
        writer.join().unwrap();
        assert_eq!(shared.snapshot().a, 200_000);
    }

    #[test]
    fn publish_and_snapshot_round_trip_and_names_follow_the_declaration() {
        let shared = Shared::default();
        let c = Plain { a: 7, b: u64::MAX };
        shared.publish(&c);
        assert_eq!(shared.snapshot(), c);
        assert_eq!(c.named(), vec![("a", 7), ("b", u64::MAX)]);
        assert_eq!(
            serde_json::to_string(&c).unwrap(),
            format!("{{\"a\":7,\"b\":{}}}", u64::MAX)
        );
    }
}
