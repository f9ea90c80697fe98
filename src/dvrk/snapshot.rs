//! The arm link's published counters: `shared_counters!` declares a counter set together
//! with its relaxed-atomic published copy and its named listing (summaries print it, `--json`
//! serialises it). Snapshots (arm state, command in flight) go through [`crate::seqlock`].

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
