//! Marker observations from the camera/tracker: the datagram codec, offline CSV input,
//! acceptance rules and the UDP ingest thread.
//!
//! Owns: the [`Observation`] type that crosses the SPSC ring to the estimator, the wire
//! format ([`datagram`]), validation with per-reason drop counters ([`validate`]), the CSV
//! reader ([`csv`]), the configuration section ([`config`]), the imperative shell
//! ([`ingest`]) that owns the socket, and a synthetic UDP sender ([`sender`]) for loopback
//! tests. Everything except `ingest` and `sender` is pure: time is a parameter.
//! May not touch: the estimator's internals, the platform's commanded trajectory.

pub mod auth;
pub mod config;
pub mod csv;
pub mod datagram;
pub mod ingest;
pub mod registration;
pub mod sender;
pub mod validate;

use serde::{Deserialize, Serialize};

/// Names of the six pose axes in the order used by [`Observation::pose`], CSV columns and
/// the datagram. Same order as the kinematics module's pose arrays.
pub const AXIS_NAMES: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];

/// Bit mask with all six axis-validity bits set.
pub const ALL_AXES_VALID: u8 = 0b0011_1111;

/// One timestamped marker pose.
///
/// `t_ns` is the capture time on the controller's CLOCK_MONOTONIC (after any configured
/// clock offset has been applied). `pose` is (x, y, z, roll, pitch, yaw) in metres and
/// radians; axis `i` is meaningful only when bit `i` of `valid` is set, and the value of an
/// invalid axis is always `0.0` (never NaN). `quality` is the tracker's detection quality in
/// `[0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    pub seq: u64,
    pub t_ns: u64,
    pub pose: [f64; 6],
    pub valid: u8,
    pub quality: f32,
}

impl Observation {
    /// Whether axis `axis` (0..6) carries a measurement.
    pub fn is_valid(&self, axis: usize) -> bool {
        axis < 6 && self.valid & (1 << axis) != 0
    }
}

/// An accepted observation together with the time its datagram arrived
/// (CLOCK_MONOTONIC ns, read by the ingest shell), so end-to-end latency can be measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received {
    /// Registered into the arm's base frame: what the estimator works on.
    pub obs: Observation,
    /// The datagram's observation as the camera sent it (camera frame, validated, before
    /// registration): what a recording keeps.
    pub raw: Observation,
    pub arrival_ns: u64,
}

impl Received {
    /// Capture-to-arrival latency in nanoseconds; 0 when the capture stamp is later than the
    /// arrival (allowed within the future tolerance).
    pub fn latency_ns(&self) -> u64 {
        self.arrival_ns.saturating_sub(self.obs.t_ns)
    }
}
