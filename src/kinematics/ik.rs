//! Inverse kinematics: pose → six actuator values, or a typed error naming the leg.

use nalgebra::Vector3;
use thiserror::Error;

use super::fastmath::atan2_array;
use super::geometry::{Actuator, Platform};
use super::pose::{AXIS_NAMES, Pose};
use super::{Actuators, LEGS};

/// Why a pose has no valid actuator values. Legs are numbered 1–6 in messages.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum IkError {
    #[error("{what}.{axis} is not finite")]
    NotFinite {
        what: &'static str,
        axis: &'static str,
    },
    #[error("leg {leg}: rod cannot reach the platform anchor (|L| = {l:.4} > {reach:.4})")]
    Unreachable { leg: usize, l: f64, reach: f64 },
    #[error("leg {leg}: horn angle {angle:.2} rad outside [{min:.2}, {max:.2}]")]
    HornOutOfRange {
        leg: usize,
        angle: f64,
        min: f64,
        max: f64,
    },
    #[error("leg {leg}: length {length:.4} m outside stroke [{min:.4}, {max:.4}]")]
    StrokeOutOfRange {
        leg: usize,
        length: f64,
        min: f64,
        max: f64,
    },
}

impl IkError {
    /// The leg at fault, 1-based, when the error is about one leg.
    pub fn leg(&self) -> Option<usize> {
        match *self {
            IkError::NotFinite { .. } => None,
            IkError::Unreachable { leg, .. }
            | IkError::HornOutOfRange { leg, .. }
            | IkError::StrokeOutOfRange { leg, .. } => Some(leg),
        }
    }
}

impl Platform {
    /// Leg vectors l_i = T + (0, 0, h0) + R·p_i − b_i in the base frame.
    pub fn leg_vectors(&self, pose: &Pose) -> [Vector3<f64>; LEGS] {
        let r = pose.rotation();
        let origin = pose.translation() + Vector3::new(0.0, 0.0, self.home_height_m);
        std::array::from_fn(|i| origin + r * self.platform_anchors_m[i] - self.base_anchors_m[i])
    }

    /// Actuator values for `pose`, checked against the actuator limits.
    pub fn inverse(&self, pose: &Pose) -> Result<Actuators, IkError> {
        check_finite("pose", pose)?;
        let values = self.unchecked_values(&self.leg_vectors(pose))?;
        let [min, max] = self.actuator.range();
        match values.iter().position(|v| !(min..=max).contains(v)) {
            Some(i) => Err(self.out_of_range(i, values[i])),
            None => Ok(values),
        }
    }

    /// The actuator values for the leg vectors `legs`, without the range check.
    pub(super) fn unchecked_values(
        &self,
        legs: &[Vector3<f64>; LEGS],
    ) -> Result<Actuators, IkError> {
        let Actuator::Rotary(h) = &self.actuator else {
            return Ok(legs.map(|l| l.norm()));
        };
        // sin(α + θ) = L/√(M²+N²) with θ = atan2(N, M). Expanding sin and cos of
        // α = asin(L/R) − θ gives α = atan2(L·M − c·N, c·M + L·N) with c = √(R² − L²): one
        // square root and one atan2 per leg, the six atan2 done together (see `fastmath`).
        let (a, s) = (h.horn_length_m(), h.rod_length_m());
        let (mut num, mut den) = ([0.0; LEGS], [0.0; LEGS]);
        for (i, l) in legs.iter().enumerate() {
            let [cos_b, sin_b] = h.direction(i);
            let big_l = l.norm_squared() - (s * s - a * a);
            let m = 2.0 * a * l.z;
            let n = 2.0 * a * (cos_b * l.x + sin_b * l.y);
            let reach_sq = m * m + n * n;
            let c_sq = reach_sq - big_l * big_l;
            if c_sq < 0.0 {
                return Err(IkError::Unreachable {
                    leg: i + 1,
                    l: big_l,
                    reach: reach_sq.sqrt(),
                });
            }
            let c = c_sq.sqrt();
            num[i] = big_l * m - c * n;
            den[i] = c * m + big_l * n;
        }
        Ok(atan2_array(&num, &den))
    }

    fn out_of_range(&self, i: usize, value: f64) -> IkError {
        let [min, max] = self.actuator.range();
        match self.actuator {
            Actuator::Prismatic { .. } => IkError::StrokeOutOfRange {
                leg: i + 1,
                length: value,
                min,
                max,
            },
            Actuator::Rotary { .. } => IkError::HornOutOfRange {
                leg: i + 1,
                angle: value,
                min,
                max,
            },
        }
    }
}

/// `Err(NotFinite)` naming the first non-finite coordinate of `pose`.
pub(super) fn check_finite(what: &'static str, pose: &Pose) -> Result<(), IkError> {
    match pose.to_array().iter().position(|v| !v.is_finite()) {
        Some(i) => Err(IkError::NotFinite {
            what,
            axis: AXIS_NAMES[i],
        }),
        None => Ok(()),
    }
}
