//! Motion errors: bad parameters (with their key path), unreadable recordings (with their
//! line), and load-time violations of the platform's workspace or actuator limits (with the
//! leg or axis, the time and by how much).

use thiserror::Error;

use crate::kinematics::IkError;
use crate::table::TableError;

/// (key path relative to the `[motion]` section, reason).
pub type Issue = (String, String);

/// Why a profile cannot be built or does not fit the platform.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ProfileError {
    /// A parameter is out of range; `path` is relative to the `[motion]` section.
    #[error("motion.{path}: {reason}")]
    Invalid { path: String, reason: String },
    #[error("duration {0} s: must be a finite number > 0")]
    Duration(f64),
    #[error("unknown profile `{name}`; valid names: {valid}")]
    UnknownProfile { name: String, valid: String },
    /// The recording cannot be opened or is unusable as a whole.
    #[error("{file}: {reason}")]
    PlaybackFile { file: String, reason: String },
    /// The recording is malformed; the table error names the line.
    #[error("{file}: {source}")]
    Playback {
        file: String,
        #[source]
        source: TableError,
    },
    #[error("validation: {reason}")]
    Sampling { reason: String },
    #[error("at t = {t_s:.3} s: {source}")]
    Ik {
        t_s: f64,
        #[source]
        source: IkError,
    },
    #[error(
        "axis {axis} at t = {t_s:.3} s: {value:.4} {unit} outside the workspace [{min:.4}, {max:.4}] by {by:.4} {unit}"
    )]
    Workspace {
        axis: &'static str,
        t_s: f64,
        value: f64,
        min: f64,
        max: f64,
        by: f64,
        unit: &'static str,
    },
    #[error(
        "leg {leg} at t = {t_s:.3} s: velocity {velocity:.2} {unit}/s exceeds the limit {limit} {unit}/s by {by:.2} {unit}/s"
    )]
    Velocity {
        leg: usize,
        t_s: f64,
        velocity: f64,
        limit: f64,
        by: f64,
        unit: &'static str,
    },
}

impl ProfileError {
    /// An [`Issue`] found under `prefix` (a key path, empty for the section itself).
    pub(super) fn invalid_at(prefix: &str, (path, reason): Issue) -> ProfileError {
        ProfileError::Invalid {
            path: join_path(prefix, &path),
            reason,
        }
    }
}

/// `prefix.path`, or `path` alone when the prefix is empty.
pub(super) fn join_path(prefix: &str, path: &str) -> String {
    match (prefix.is_empty(), path.is_empty()) {
        (true, _) => path.to_string(),
        (false, true) => prefix.to_string(),
        (false, false) => format!("{prefix}.{path}"),
    }
}

pub(super) fn issue(path: &str, reason: impl Into<String>) -> Issue {
    (path.to_string(), reason.into())
}

/// `v` must be finite and > 0.
pub(super) fn positive(path: &str, v: f64) -> Result<(), Issue> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(issue(path, format!("must be a finite number > 0, got {v}")))
    }
}

/// `v` must be finite and in `[lo, hi]`.
pub(super) fn within(path: &str, v: f64, lo: f64, hi: f64) -> Result<(), Issue> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(issue(path, format!("must lie in [{lo}, {hi}], got {v}")))
    }
}

/// `v` must be finite.
pub(super) fn finite(path: &str, v: f64) -> Result<(), Issue> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(issue(path, format!("must be finite, got {v}")))
    }
}
