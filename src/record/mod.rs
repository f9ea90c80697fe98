//! Recording and replay: the pipeline's taps, the MCAP recorder that drains them off the
//! timed threads, the channels and their JSON schemas, and deterministic replay of the
//! estimator and the release scheduler from a recording.
//!
//! Owns the recording format ([`channels`]). May not touch the pipeline's decisions: taps
//! only observe (they drop and count when full, never block), and replay runs the pipeline's
//! own types on recorded inputs.

pub mod channels;
pub mod replay;
pub mod tap;
pub mod writer;

pub use replay::{Divergence, ReplayError, ReplayReport, replay};
pub use tap::{EstimatorItem, PlatformItem, PlatformTap, ReleaseTap, SessionItem, Tap};
pub use writer::{
    RecordError, RecordSummary, Recorder, RecorderThread, Taps, record_platform, sample_platform,
};
