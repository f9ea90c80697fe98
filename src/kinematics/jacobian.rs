//! The analytic Jacobian dq/dpose and velocity IK: leg rates from a pose and its twist.
//!
//! Columns are the six pose coordinates (x, y, z, roll, pitch, yaw); the rotational part
//! goes through E(roll, pitch, yaw), the map from RPY rates to angular velocity for
//! R = Rz·Ry·Rx, so the same matrix serves Newton's method in FK and velocity IK.

use nalgebra::{Matrix3, Matrix6, Vector3};

use super::geometry::{Actuator, Platform};
use super::ik::{IkError, check_finite};
use super::pose::{Pose, Twist};
use super::{Actuators, LEGS};

/// Angular velocity ω = E · (roll rate, pitch rate, yaw rate) for R = Rz(yaw)·Ry(pitch)·Rx(roll).
pub fn rpy_rate_to_angular_velocity(pose: &Pose) -> Matrix3<f64> {
    let (sp, cp) = pose.pitch.sin_cos();
    let (sy, cy) = pose.yaw.sin_cos();
    Matrix3::new(cy * cp, -sy, 0.0, sy * cp, cy, 0.0, -sp, 0.0, 1.0)
}

impl Platform {
    /// J with q̇ = J · twist, evaluated at `pose` (where the actuator values are `q`).
    pub(super) fn jacobian_at(&self, pose: &Pose, q: &Actuators) -> Matrix6<f64> {
        let r = pose.rotation();
        let e = rpy_rate_to_angular_velocity(pose);
        let legs = self.leg_vectors(pose);
        let mut j = Matrix6::zeros();
        for i in 0..LEGS {
            // q̇_i = g · l̇ with l̇ = v + ω × (R p_i), so the row is [g, ((R p_i) × g) · E].
            let g = self.leg_rate_gradient(i, &legs[i], q[i]);
            let rp = r * self.platform_anchors_m[i];
            let rot = rp.cross(&g).transpose() * e;
            for c in 0..3 {
                j[(i, c)] = g[c];
                j[(i, c + 3)] = rot[c];
            }
        }
        j
    }

    /// dq_i/dl for leg `i` at leg vector `l` and actuator value `q`.
    fn leg_rate_gradient(&self, i: usize, l: &Vector3<f64>, q: f64) -> Vector3<f64> {
        match &self.actuator {
            Actuator::Prismatic { .. } => l / q,
            Actuator::Rotary(h) => {
                let a = h.horn_length_m();
                let [cos_b, sin_b] = h.direction(i);
                // Constraint |l − a·u(α)|² = s². Differentiating: α̇ = rod·l̇ / (a · rod·u'(α)),
                // with rod = l − a·u and u' = du/dα.
                let (sin_a, cos_a) = q.sin_cos();
                let u = Vector3::new(cos_a * cos_b, cos_a * sin_b, sin_a);
                let du = Vector3::new(-sin_a * cos_b, -sin_a * sin_b, cos_a);
                let rod = l - a * u;
                rod / (a * rod.dot(&du))
            }
        }
    }

    /// Leg rates (m/s or rad/s) for a platform at `pose` moving with `twist`.
    pub fn leg_rates(&self, pose: &Pose, twist: &Twist) -> Result<Actuators, IkError> {
        check_finite("twist", twist)?;
        let q = self.inverse(pose)?;
        let rates = self.jacobian_at(pose, &q) * nalgebra::Vector6::from(twist.to_array());
        Ok(rates.into())
    }
}
