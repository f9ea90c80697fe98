//! The workspace as derived facts of a config: how far the platform reaches from home
//! along each axis alone, with every other coordinate held at zero.

use serde::Serialize;

use super::geometry::Platform;
use super::pose::Pose;

/// `[min, max]` reach from home along one axis (m or rad); min ≤ 0 ≤ max.
pub type AxisRange = [f64; 2];

/// Reach along x, y, z (m) and roll, pitch, yaw (rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Workspace {
    pub x_m: AxisRange,
    pub y_m: AxisRange,
    pub z_m: AxisRange,
    pub roll_rad: AxisRange,
    pub pitch_rad: AxisRange,
    pub yaw_rad: AxisRange,
}

/// Coarse steps taken outwards before bisecting the first failure.
const SCAN_STEPS: u32 = 400;
/// Bisection steps on the boundary: resolves it to 2⁻⁴⁰ of a scan step.
const BISECTION_STEPS: u32 = 40;

impl Workspace {
    pub fn as_array(&self) -> [AxisRange; 6] {
        [
            self.x_m,
            self.y_m,
            self.z_m,
            self.roll_rad,
            self.pitch_rad,
            self.yaw_rad,
        ]
    }

    /// Whether `pose` lies inside the per-axis ranges (a necessary, not sufficient, test of
    /// reachability for combined motions).
    pub fn contains_axiswise(&self, pose: &Pose) -> bool {
        let p = pose.to_array();
        self.as_array()
            .iter()
            .zip(p)
            .all(|([lo, hi], v)| (*lo..=*hi).contains(&v))
    }
}

impl Platform {
    /// The contiguous reachable range from home along each axis. Translations are searched
    /// up to the platform's largest dimension, rotations up to π/2 (beyond that the RPY
    /// parameterisation is not one-to-one).
    pub fn workspace(&self) -> Workspace {
        let size = self
            .base_anchors_m
            .iter()
            .chain(&self.platform_anchors_m)
            .map(|v| v.norm())
            .fold(self.home_height_m.abs(), f64::max);
        let bound = |axis: usize| {
            if axis < 3 {
                2.0 * size
            } else {
                std::f64::consts::FRAC_PI_2
            }
        };
        let r: [AxisRange; 6] = std::array::from_fn(|axis| {
            [
                -self.reach(axis, -bound(axis)),
                self.reach(axis, bound(axis)),
            ]
        });
        Workspace {
            x_m: r[0],
            y_m: r[1],
            z_m: r[2],
            roll_rad: r[3],
            pitch_rad: r[4],
            yaw_rad: r[5],
        }
    }

    /// |extent| of valid poses from home towards `limit` along `axis`.
    fn reach(&self, axis: usize, limit: f64) -> f64 {
        let valid = |v: f64| {
            let mut p = [0.0; 6];
            p[axis] = v;
            self.inverse(&Pose::from_array(p)).is_ok()
        };
        if !valid(0.0) {
            return 0.0;
        }
        let step = limit / SCAN_STEPS as f64;
        let Some(first_bad) = (1..=SCAN_STEPS)
            .map(|k| k as f64 * step)
            .find(|&v| !valid(v))
        else {
            return limit.abs();
        };
        let (mut good, mut bad) = (first_bad - step, first_bad);
        for _ in 0..BISECTION_STEPS {
            let mid = 0.5 * (good + bad);
            if valid(mid) { good = mid } else { bad = mid }
        }
        good.abs()
    }
}
