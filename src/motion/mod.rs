//! Rhythmic motion profiles m[t]: the pose (relative to home) the platform should have at
//! time t. Owns sine in 1–6 DOF, breathing (Lujan), heartbeat (Fourier), sums, playback of
//! a recorded trajectory, the start/stop ramp, the `[motion]` config section and the
//! load-time check against a platform's workspace and actuator velocity limits.
//!
//! Evaluation is pure: [`Profile::pose_at`] and [`Profile::twist_at`] take `&self` and a
//! time, never allocate, read a clock or do I/O, so the RT thread may call them every
//! cycle and the simulator at any time in any order. All randomness (seeded) and all file
//! reading happen at construction. May not touch threads, clocks, CAN or the estimator.

mod breathing;
mod check;
mod config;
mod envelope;
mod error;
mod heartbeat;
mod playback;
mod sine;
mod sum;

use serde::{Deserialize, Serialize};

use crate::kinematics::{Pose, Twist};

pub use breathing::{Breathing, BreathingSpec};
pub use check::validate;
pub use config::{MotionConfig, PRESETS, ProfileSpec, SumSpec};
pub use envelope::Ramped;
pub use error::{Issue, ProfileError};
pub use heartbeat::{Heartbeat, HeartbeatSpec, MAX_HARMONICS};
pub use playback::{
    HEADER as PLAYBACK_HEADER, INTERACT_COLUMNS, Origin, Playback, PlaybackFormat, PlaybackSpec,
    SignedAxis,
};
pub use sine::{AngularSine, LinearSine, Sine, SineSpec};
pub use sum::Sum;

/// A motion profile m[t]. Implementations are immutable after construction.
pub trait Profile: Send + Sync + std::fmt::Debug {
    /// The pose at `t_s` seconds, relative to home (m, rad). Always finite: a non-finite
    /// time gives the home pose. Never allocates.
    fn pose_at(&self, t_s: f64) -> Pose;

    /// The analytic time derivative of [`Profile::pose_at`] (m/s, rad/s). Always finite.
    fn twist_at(&self, t_s: f64) -> Twist;

    /// The profile's natural length, s; `None` when it runs for ever.
    fn duration_s(&self) -> Option<f64> {
        None
    }
}

/// A translation axis, for one-dimensional profiles (breathing, heartbeat).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LinearAxis {
    X,
    Y,
    #[default]
    Z,
}

impl LinearAxis {
    /// Index into [`Pose::to_array`].
    pub const fn index(self) -> usize {
        match self {
            LinearAxis::X => 0,
            LinearAxis::Y => 1,
            LinearAxis::Z => 2,
        }
    }

    /// A pose that is `v` along this axis and zero elsewhere.
    pub fn pose(self, v: f64) -> Pose {
        let mut a = [0.0; 6];
        a[self.index()] = v;
        Pose::from_array(a)
    }
}

/// A profile along one translation axis, given by its value and rate there. Breathing and
/// heartbeat implement this rather than [`Profile`]: the blanket impl below makes it a
/// profile, with the one guard for a non-finite time.
trait AxisProfile {
    fn axis(&self) -> LinearAxis;
    /// (value, rate) along the axis at a finite `t_s`.
    fn value_and_rate(&self, t_s: f64) -> (f64, f64);
}

/// Home and at rest for a non-finite time, like every profile.
impl<P: AxisProfile + Send + Sync + std::fmt::Debug> Profile for P {
    fn pose_at(&self, t_s: f64) -> Pose {
        if !t_s.is_finite() {
            return Pose::ZERO;
        }
        finite_or_home(self.axis().pose(self.value_and_rate(t_s).0))
    }

    fn twist_at(&self, t_s: f64) -> Twist {
        if !t_s.is_finite() {
            return Pose::ZERO;
        }
        finite_or_home(self.axis().pose(self.value_and_rate(t_s).1))
    }
}

/// `p` if every coordinate is finite, else home: the last guard against passing a NaN on.
fn finite_or_home(p: Pose) -> Pose {
    if p.is_finite() { p } else { Pose::ZERO }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Half the peak-to-peak range of `samples`.
    pub(crate) fn measure_amplitude(samples: &[f64]) -> f64 {
        let (lo, hi) = samples
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        0.5 * (hi - lo)
    }

    /// Times (s) where `samples` (taken every `dt_s`) cross `level` upwards, interpolated.
    pub(crate) fn upward_crossings(samples: &[f64], dt_s: f64, level: f64) -> Vec<f64> {
        samples
            .windows(2)
            .enumerate()
            .filter(|(_, w)| w[0] < level && w[1] >= level)
            .map(|(k, w)| (k as f64 + (level - w[0]) / (w[1] - w[0])) * dt_s)
            .collect()
    }

    /// Mean period between upward crossings of the mid-range level.
    pub(crate) fn measure_period(samples: &[f64], dt_s: f64) -> f64 {
        let (lo, hi) = samples
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        let c = upward_crossings(samples, dt_s, 0.5 * (lo + hi));
        assert!(c.len() >= 2, "fewer than two crossings");
        (c[c.len() - 1] - c[0]) / (c.len() - 1) as f64
    }

    #[test]
    fn linear_axis_poses_and_names() {
        assert_eq!(LinearAxis::default(), LinearAxis::Z);
        assert_eq!(LinearAxis::Y.pose(0.5).y, 0.5);
        assert_eq!(
            LinearAxis::X.pose(0.5).to_array(),
            [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]
        );
        let a: LinearAxis = serde_json::from_str("\"x\"").unwrap();
        assert_eq!(a, LinearAxis::X);
    }

    #[test]
    fn helpers_measure_a_known_sine() {
        let s: Vec<f64> = (0..4000)
            .map(|k| 2.0 * (2.0 * std::f64::consts::PI * k as f64 * 1e-3).sin())
            .collect();
        assert!((measure_amplitude(&s) - 2.0).abs() < 1e-5);
        assert!((measure_period(&s, 1e-3) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn finite_or_home_replaces_nan() {
        let bad = Pose {
            y: f64::NAN,
            ..Pose::ZERO
        };
        assert_eq!(finite_or_home(bad), Pose::ZERO);
    }
}
