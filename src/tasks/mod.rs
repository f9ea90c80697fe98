//! The surgical tasks as sequences of [`Step`](crate::sync::Step)s for the release scheduler:
//! pattern cutting along a line of the moving tissue, and debridement of inclusions with
//! retries.
//!
//! Owns the `[tasks]` configuration and each task's step sequence, which says which steps are
//! synchronised with the motion (the tissue contacts: each cut, each grasp) and which are not
//! (jaw opening, lift, drop-off). Pure: no clock, no I/O, no knowledge of the modes; the
//! scheduler decides timing. The sequences are built off the real-time thread.

pub mod config;
pub mod cutting;
pub mod debridement;

pub use config::{CuttingConfig, DebridementConfig, TasksConfig};
pub use cutting::{cut_count, cutting_steps};
pub use debridement::{Attempt, Debridement, DebridementOutcome, TaskError};
