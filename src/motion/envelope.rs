//! The start/stop ramp: a smootherstep envelope e(t) multiplying a profile, so every
//! profile starts at home with zero velocity and, when it has a duration, ends there too.
//!
//! e rises over `[0, ramp_s]` and falls over `[duration − ramp_s, duration]`; it is C²
//! (S(x) = 6x⁵ − 15x⁴ + 10x³), so the commanded velocity never steps. Before 0 and after
//! the duration the pose is home.

use super::{Profile, ProfileError, finite_or_home};
use crate::kinematics::{Pose, Twist};

/// A profile with its start (and stop) ramp applied.
#[derive(Debug)]
pub struct Ramped {
    inner: Box<dyn Profile>,
    ramp_s: f64,
    duration_s: Option<f64>,
}

/// S(x) and S'(x) for x in [0, 1], clamped outside.
fn smootherstep(x: f64) -> (f64, f64) {
    if x <= 0.0 {
        (0.0, 0.0)
    } else if x >= 1.0 {
        (1.0, 0.0)
    } else {
        let x2 = x * x;
        (
            x2 * x * (10.0 + x * (-15.0 + 6.0 * x)),
            30.0 * x2 * (1.0 - x) * (1.0 - x),
        )
    }
}

impl Ramped {
    /// Wraps `inner` with a ramp of `ramp_s` (> 0) at the start and, if `duration_s` is
    /// given (> 0), at the end. Ramps longer than half the duration overlap smoothly.
    pub fn new(
        inner: Box<dyn Profile>,
        ramp_s: f64,
        duration_s: Option<f64>,
    ) -> Result<Ramped, ProfileError> {
        if !(ramp_s.is_finite() && ramp_s > 0.0) {
            return Err(ProfileError::Invalid {
                path: "ramp_s".into(),
                reason: format!("must be a finite number > 0, got {ramp_s}"),
            });
        }
        if let Some(d) = duration_s
            && !(d.is_finite() && d > 0.0)
        {
            return Err(ProfileError::Duration(d));
        }
        Ok(Ramped {
            inner,
            ramp_s,
            duration_s,
        })
    }

    pub fn ramp_s(&self) -> f64 {
        self.ramp_s
    }

    /// e(t) and e'(t).
    pub fn envelope(&self, t_s: f64) -> (f64, f64) {
        let (up, dup) = smootherstep(t_s / self.ramp_s);
        let (down, ddown) = match self.duration_s {
            Some(d) => smootherstep((d - t_s) / self.ramp_s),
            None => (1.0, 0.0),
        };
        (up * down, (dup * down - up * ddown) / self.ramp_s)
    }
}

impl Profile for Ramped {
    fn pose_at(&self, t_s: f64) -> Pose {
        let (e, _) = self.envelope(t_s);
        if !t_s.is_finite() || e == 0.0 {
            return Pose::ZERO;
        }
        finite_or_home(Pose::ZERO.add_scaled(self.inner.pose_at(t_s), e))
    }

    fn twist_at(&self, t_s: f64) -> Twist {
        let (e, de) = self.envelope(t_s);
        if !t_s.is_finite() || (e == 0.0 && de == 0.0) {
            return Pose::ZERO;
        }
        let raw = self.inner.pose_at(t_s);
        let raw_rate = self.inner.twist_at(t_s);
        finite_or_home(Pose::ZERO.add_scaled(raw, de).add_scaled(raw_rate, e))
    }

    fn duration_s(&self) -> Option<f64> {
        self.duration_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A constant velocity along x: the worst case for a ramp (raw velocity ≠ 0 at t = 0).
    #[derive(Debug)]
    struct Line;
    impl Profile for Line {
        fn pose_at(&self, t_s: f64) -> Pose {
            Pose {
                x: 0.01 + 0.02 * t_s,
                ..Pose::ZERO
            }
        }
        fn twist_at(&self, _: f64) -> Twist {
            Pose {
                x: 0.02,
                ..Pose::ZERO
            }
        }
    }

    #[test]
    fn starts_and_stops_at_home_with_zero_velocity() {
        let r = Ramped::new(Box::new(Line), 0.5, Some(3.0)).unwrap();
        for t in [-1.0, 0.0, 3.0, 4.0] {
            assert_eq!(r.pose_at(t), Pose::ZERO, "pose at {t}");
            assert_eq!(r.twist_at(t), Pose::ZERO, "twist at {t}");
        }
        // Inside, fully on.
        assert!((r.pose_at(1.5).x - Line.pose_at(1.5).x).abs() < 1e-15);
        assert_eq!(r.envelope(1.5), (1.0, 0.0));
    }

    #[test]
    fn velocity_is_continuous_and_matches_finite_differences() {
        let r = Ramped::new(Box::new(Line), 0.5, Some(3.0)).unwrap();
        let h = 1e-6;
        let mut previous = r.twist_at(-0.01).x;
        let mut t = -0.01;
        while t < 3.01 {
            let v = r.twist_at(t).x;
            let fd = (r.pose_at(t + h).x - r.pose_at(t - h).x) / (2.0 * h);
            assert!((v - fd).abs() < 1e-6, "t = {t}: analytic {v}, numeric {fd}");
            // No step: over 1 ms the velocity changes by at most max|a|·1 ms (|a| < 2 m/s²),
            // where a step would be e'·m ≈ 0.2 m/s.
            assert!((v - previous).abs() < 2e-3, "velocity step at t = {t}");
            previous = v;
            t += 1e-3;
        }
    }

    #[test]
    fn overlapping_ramps_stay_smooth_and_bounded() {
        let r = Ramped::new(Box::new(Line), 2.0, Some(1.0)).unwrap();
        for k in 0..=100 {
            let (e, _) = r.envelope(k as f64 * 0.01);
            assert!((0.0..=1.0).contains(&e));
        }
        assert_eq!(r.envelope(0.0).0, 0.0);
        assert_eq!(r.envelope(1.0).0, 0.0);
    }

    #[test]
    fn rejects_bad_ramp_and_duration() {
        assert!(matches!(
            Ramped::new(Box::new(Line), 0.0, None),
            Err(ProfileError::Invalid { path, .. }) if path == "ramp_s"
        ));
        assert!(matches!(
            Ramped::new(Box::new(Line), 1.0, Some(f64::NAN)),
            Err(ProfileError::Duration(d)) if d.is_nan()
        ));
    }

    #[test]
    fn non_finite_time_gives_home() {
        let r = Ramped::new(Box::new(Line), 0.5, None).unwrap();
        assert_eq!(r.pose_at(f64::NAN), Pose::ZERO);
        assert_eq!(r.twist_at(f64::INFINITY), Pose::ZERO);
    }
}
