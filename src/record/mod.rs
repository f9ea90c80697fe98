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

/// Which channels a `sim` trial's recording holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channels {
    /// Every channel, the platform's set-points, drive feedback and CAN frames included.
    All,
    /// The pipeline's only (observations, estimates, decisions, the arm): what `intersync
    /// replay` needs, without the platform's set-points, drive feedback, CAN frames, faults
    /// and safety state; about 20× smaller than [`Channels::All`].
    Pipeline,
}

pub use replay::{Divergence, ReplayError, ReplayReport, replay};
pub use tap::{EstimatorItem, PlatformItem, PlatformTap, ReleaseTap, SessionItem, Tap};
pub use writer::{
    RecordError, RecordSummary, Recorder, RecorderThread, Taps, record_platform, sample_platform,
};
