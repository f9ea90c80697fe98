//! The validated geometry of one platform: anchors, home height and actuator kind.
//!
//! Built by `config` from a firmware file; every field here has already been checked, so
//! kinematics never re-validates on the per-cycle path.

use nalgebra::Vector3;

use super::LEGS;

/// What drives each leg, with the limits of its actuator value.
#[derive(Debug, Clone, PartialEq)]
pub enum Actuator {
    /// A linear actuator whose value is the leg length |l| in metres.
    Prismatic { stroke_m: [f64; 2] },
    /// A rotary servo with a horn and a rod; its value is the horn angle in radians.
    Rotary(Horns),
}

/// Rotary legs: a horn of length a on each servo, joined to its platform anchor by a rod of
/// length s. Horn i turns in the vertical plane at azimuth β_i. The direction (cos β, sin β)
/// is computed once here, not on every IK call.
#[derive(Debug, Clone, PartialEq)]
pub struct Horns {
    horn_length_m: f64,
    rod_length_m: f64,
    horn_azimuth_rad: [f64; LEGS],
    horn_range_rad: [f64; 2],
    direction: [[f64; 2]; LEGS],
}

impl Horns {
    pub fn new(
        horn_length_m: f64,
        rod_length_m: f64,
        horn_azimuth_rad: [f64; LEGS],
        horn_range_rad: [f64; 2],
    ) -> Horns {
        let direction = horn_azimuth_rad.map(|b| [b.cos(), b.sin()]);
        Horns {
            horn_length_m,
            rod_length_m,
            horn_azimuth_rad,
            horn_range_rad,
            direction,
        }
    }

    /// The same horns with another angle range.
    pub fn with_range(self, horn_range_rad: [f64; 2]) -> Horns {
        Horns {
            horn_range_rad,
            ..self
        }
    }

    pub fn horn_length_m(&self) -> f64 {
        self.horn_length_m
    }

    pub fn rod_length_m(&self) -> f64 {
        self.rod_length_m
    }

    pub fn horn_azimuth_rad(&self) -> &[f64; LEGS] {
        &self.horn_azimuth_rad
    }

    pub fn horn_range_rad(&self) -> [f64; 2] {
        self.horn_range_rad
    }

    /// (cos β_i, sin β_i).
    pub fn direction(&self, leg: usize) -> [f64; 2] {
        self.direction[leg]
    }
}

impl Actuator {
    /// `[min, max]` of the actuator value (m or rad).
    pub fn range(&self) -> [f64; 2] {
        match self {
            Actuator::Prismatic { stroke_m } => *stroke_m,
            Actuator::Rotary(h) => h.horn_range_rad,
        }
    }

    pub fn kind_name(&self) -> &'static str {
        match self {
            Actuator::Prismatic { .. } => "prismatic",
            Actuator::Rotary(_) => "rotary",
        }
    }

    /// Unit of the actuator value, for messages.
    pub fn unit(&self) -> &'static str {
        match self {
            Actuator::Prismatic { .. } => "m",
            Actuator::Rotary(_) => "rad",
        }
    }
}

/// A Stewart platform: base anchors b_i (base frame), platform anchors p_i (platform
/// frame), the home height h0 and the actuator of every leg.
#[derive(Debug, Clone, PartialEq)]
pub struct Platform {
    pub base_anchors_m: [Vector3<f64>; LEGS],
    pub platform_anchors_m: [Vector3<f64>; LEGS],
    pub home_height_m: f64,
    pub actuator: Actuator,
}

/// Anchors of the usual layout of three pairs: base pairs centred at 0°, 120°, 240° and
/// platform pairs centred at 60°, 180°, 300°, each leg joining a base anchor to the nearer
/// anchor of the neighbouring platform pair. Leg order goes counter-clockwise from the
/// anchor just below 0°, so a yaw of 120° maps leg i onto leg i + 2.
pub fn paired_layout(
    base_radius_m: f64,
    base_spacing_rad: f64,
    platform_radius_m: f64,
    platform_spacing_rad: f64,
) -> ([Vector3<f64>; LEGS], [Vector3<f64>; LEGS]) {
    let third = 2.0 * std::f64::consts::PI / 3.0;
    let base_angle = |i: usize| {
        let side = if i.is_multiple_of(2) { -0.5 } else { 0.5 };
        (i / 2) as f64 * third + side * base_spacing_rad
    };
    let platform_angle = |i: usize| {
        let (toward, side) = if i.is_multiple_of(2) {
            (-0.5, 0.5)
        } else {
            (0.5, -0.5)
        };
        (i / 2) as f64 * third + toward * third + side * platform_spacing_rad
    };
    let on_circle = |r: f64, a: f64| Vector3::new(r * a.cos(), r * a.sin(), 0.0);
    (
        std::array::from_fn(|i| on_circle(base_radius_m, base_angle(i))),
        std::array::from_fn(|i| on_circle(platform_radius_m, platform_angle(i))),
    )
}

/// Horn azimuths for the paired layout: tangential to the base circle, the two horns of a
/// pair pointing away from each other (towards their platform anchors).
pub fn tangential_horn_azimuths(base_anchors_m: &[Vector3<f64>; LEGS]) -> [f64; LEGS] {
    std::array::from_fn(|i| {
        let radial = base_anchors_m[i].y.atan2(base_anchors_m[i].x);
        let turn = if i.is_multiple_of(2) { -0.5 } else { 0.5 };
        wrap_angle(radial + turn * std::f64::consts::PI)
    })
}

/// Angle in (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(2.0 * std::f64::consts::PI);
    if w > std::f64::consts::PI {
        w - 2.0 * std::f64::consts::PI
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paired_layout_pairs_anchors_as_documented() {
        let (b, p) = paired_layout(1.0, 0.2, 1.0, 0.2);
        let deg = |v: &Vector3<f64>| v.y.atan2(v.x).to_degrees();
        let expect_b = [-5.7296, 5.7296, 114.2704, 125.7296, -125.7296, -114.2704];
        let expect_p = [-54.2704, 54.2704, 65.7296, 174.2704, -174.2704, -65.7296];
        for i in 0..LEGS {
            assert!(
                (deg(&b[i]) - expect_b[i]).abs() < 1e-3,
                "base {i}: {}",
                deg(&b[i])
            );
            assert!(
                (deg(&p[i]) - expect_p[i]).abs() < 1e-3,
                "platform {i}: {}",
                deg(&p[i])
            );
        }
    }

    #[test]
    fn horns_of_a_pair_point_apart() {
        let (b, _) = paired_layout(1.0, 0.2, 1.0, 0.2);
        let beta = tangential_horn_azimuths(&b);
        assert!((beta[0] - wrap_angle(-0.1 - std::f64::consts::FRAC_PI_2)).abs() < 1e-12);
        assert!((beta[1] - wrap_angle(0.1 + std::f64::consts::FRAC_PI_2)).abs() < 1e-12);
    }
}
