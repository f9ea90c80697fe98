//! The platform pose and its twist: six numbers in the base frame, SI units.
//!
//! A pose is the platform frame relative to its home pose: translation (x, y, z) in metres
//! and roll, pitch, yaw in radians with R = Rz(yaw)·Ry(pitch)·Rx(roll).

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Names of the six degrees of freedom, in the order used everywhere (CSV columns, arrays).
pub const AXIS_NAMES: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];

/// Platform pose relative to home: metres and radians.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
}

/// Time derivative of a [`Pose`]: m/s for translation, rad/s for the RPY angle rates.
pub type Twist = Pose;

impl Pose {
    pub const ZERO: Pose = Pose::from_array([0.0; 6]);

    pub const fn from_array(a: [f64; 6]) -> Pose {
        Pose {
            x: a[0],
            y: a[1],
            z: a[2],
            roll: a[3],
            pitch: a[4],
            yaw: a[5],
        }
    }

    pub const fn to_array(self) -> [f64; 6] {
        [self.x, self.y, self.z, self.roll, self.pitch, self.yaw]
    }

    pub fn translation(&self) -> Vector3<f64> {
        Vector3::new(self.x, self.y, self.z)
    }

    /// R = Rz(yaw)·Ry(pitch)·Rx(roll).
    pub fn rotation(&self) -> Matrix3<f64> {
        Rotation3::from_euler_angles(self.roll, self.pitch, self.yaw).into_inner()
    }

    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }

    /// Component-wise `self + k·other`; used for integrating twists and summing profiles.
    pub fn add_scaled(self, other: Pose, k: f64) -> Pose {
        let (a, b) = (self.to_array(), other.to_array());
        Pose::from_array(std::array::from_fn(|i| a[i] + k * b[i]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_order_is_z_y_x() {
        let p = Pose {
            roll: 0.3,
            pitch: -0.2,
            yaw: 1.1,
            ..Pose::ZERO
        };
        let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), 1.1);
        let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), -0.2);
        let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), 0.3);
        let expected = (rz * ry * rx).into_inner();
        assert!((p.rotation() - expected).norm() < 1e-15);
    }
}
