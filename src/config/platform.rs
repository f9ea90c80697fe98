//! The `[platform]` and `[limits]` sections: geometry, actuators and their limits.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::Vector3;
use serde::Deserialize;

use crate::kinematics::geometry::{Horns, paired_layout, tangential_horn_azimuths};
use crate::kinematics::{Actuator, LEGS, Platform, Pose};
use crate::rt::limiter::ActuatorLimits;

/// (key path relative to the section, reason).
pub(super) type Issue = (String, String);

fn issue(path: &str, reason: impl Into<String>) -> Issue {
    (path.to_string(), reason.into())
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(super) enum ActuatorKind {
    Rotary,
    Prismatic,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPlatform {
    pub name: Option<String>,
    actuator: ActuatorKind,
    home_height_m: Option<f64>,
    horn_length_m: Option<f64>,
    rod_length_m: Option<f64>,
    horn_range_rad: Option<[f64; 2]>,
    horn_azimuth_rad: Option<[f64; LEGS]>,
    stroke_m: Option<[f64; 2]>,
    anchors: RawAnchors,
}

/// Six anchor points, one per leg.
type Anchors = [Vector3<f64>; LEGS];

/// Either the paired layout from radii and spacings, or explicit anchor lists.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAnchors {
    base_radius_m: Option<f64>,
    base_spacing_rad: Option<f64>,
    platform_radius_m: Option<f64>,
    platform_spacing_rad: Option<f64>,
    base_m: Option<[[f64; 3]; LEGS]>,
    platform_m: Option<[[f64; 3]; LEGS]>,
}

fn require(path: &str, v: Option<f64>) -> Result<f64, Issue> {
    let v = v.ok_or_else(|| issue(path, "is required"))?;
    finite(path, v)
}

fn finite(path: &str, v: f64) -> Result<f64, Issue> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(issue(path, format!("must be finite, got {v}")))
    }
}

fn positive(path: &str, v: Option<f64>) -> Result<f64, Issue> {
    let v = require(path, v)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(issue(path, format!("must be greater than 0, got {v}")))
    }
}

fn ordered_range(path: &str, r: [f64; 2]) -> Result<[f64; 2], Issue> {
    finite(path, r[0])?;
    finite(path, r[1])?;
    if r[0] < r[1] {
        Ok(r)
    } else {
        Err(issue(
            path,
            format!("must be [min, max] with min < max, got {r:?}"),
        ))
    }
}

fn forbid(kind: &str, path: &str, present: bool) -> Result<(), Issue> {
    if present {
        Err(issue(path, format!("does not apply to a {kind} platform")))
    } else {
        Ok(())
    }
}

impl RawAnchors {
    fn validate(&self) -> Result<(Anchors, Anchors), Issue> {
        let generated = [
            self.base_radius_m,
            self.base_spacing_rad,
            self.platform_radius_m,
            self.platform_spacing_rad,
        ];
        match (&self.base_m, &self.platform_m) {
            (Some(base), Some(plat)) => {
                if let Some(i) = generated.iter().position(Option::is_some) {
                    let key = [
                        "base_radius_m",
                        "base_spacing_rad",
                        "platform_radius_m",
                        "platform_spacing_rad",
                    ][i];
                    return Err(issue(
                        &format!("anchors.{key}"),
                        "cannot be combined with explicit base_m/platform_m",
                    ));
                }
                let to_vectors =
                    |key: &str, a: &[[f64; 3]; LEGS]| -> Result<[Vector3<f64>; LEGS], Issue> {
                        for (i, p) in a.iter().enumerate() {
                            for v in p {
                                finite(&format!("anchors.{key}[{i}]"), *v)?;
                            }
                        }
                        Ok(std::array::from_fn(|i| Vector3::from(a[i])))
                    };
                Ok((to_vectors("base_m", base)?, to_vectors("platform_m", plat)?))
            }
            (Some(_), None) => Err(issue(
                "anchors.platform_m",
                "is required when base_m is given",
            )),
            (None, Some(_)) => Err(issue(
                "anchors.base_m",
                "is required when platform_m is given",
            )),
            (None, None) => {
                let spacing = |key: &str, v: Option<f64>| -> Result<f64, Issue> {
                    let path = format!("anchors.{key}");
                    let v = require(&path, v)?;
                    if (0.0..2.0 * PI / 3.0).contains(&v) {
                        Ok(v)
                    } else {
                        Err(issue(
                            &path,
                            format!("must be in [0, 2π/3) so pairs do not overlap, got {v}"),
                        ))
                    }
                };
                Ok(paired_layout(
                    positive("anchors.base_radius_m", self.base_radius_m)?,
                    spacing("base_spacing_rad", self.base_spacing_rad)?,
                    positive("anchors.platform_radius_m", self.platform_radius_m)?,
                    spacing("platform_spacing_rad", self.platform_spacing_rad)?,
                ))
            }
        }
    }
}

impl RawPlatform {
    pub(super) fn validate(&self) -> Result<Platform, Issue> {
        let (base, plat) = self.anchors.validate()?;
        let actuator = match self.actuator {
            ActuatorKind::Rotary => {
                forbid("rotary", "stroke_m", self.stroke_m.is_some())?;
                let a = positive("horn_length_m", self.horn_length_m)?;
                let s = positive("rod_length_m", self.rod_length_m)?;
                if s <= a {
                    return Err(issue(
                        "rod_length_m",
                        format!("must be greater than horn_length_m ({a})"),
                    ));
                }
                let range = ordered_range(
                    "horn_range_rad",
                    self.horn_range_rad.unwrap_or([-FRAC_PI_2, FRAC_PI_2]),
                )?;
                if range[0] < -PI || range[1] > PI {
                    return Err(issue(
                        "horn_range_rad",
                        format!("must lie within [-π, π], got {range:?}"),
                    ));
                }
                let azimuth = match self.horn_azimuth_rad {
                    Some(az) => {
                        for (i, v) in az.iter().enumerate() {
                            finite(&format!("horn_azimuth_rad[{i}]"), *v)?;
                        }
                        az
                    }
                    None => tangential_horn_azimuths(&base),
                };
                Actuator::Rotary(Horns::new(a, s, azimuth, range))
            }
            ActuatorKind::Prismatic => {
                for (key, present) in [
                    ("horn_length_m", self.horn_length_m.is_some()),
                    ("rod_length_m", self.rod_length_m.is_some()),
                    ("horn_range_rad", self.horn_range_rad.is_some()),
                    ("horn_azimuth_rad", self.horn_azimuth_rad.is_some()),
                ] {
                    forbid("prismatic", key, present)?;
                }
                let stroke = self
                    .stroke_m
                    .ok_or_else(|| issue("stroke_m", "is required for a prismatic platform"))?;
                let stroke = ordered_range("stroke_m", stroke)?;
                if stroke[0] <= 0.0 {
                    return Err(issue(
                        "stroke_m",
                        format!("minimum length must be greater than 0, got {}", stroke[0]),
                    ));
                }
                Actuator::Prismatic { stroke_m: stroke }
            }
        };
        let home_height_m = match self.home_height_m {
            Some(h) => positive("home_height_m", Some(h))?,
            None => derived_home_height(&base, &plat, &actuator)?,
        };
        let platform = Platform {
            base_anchors_m: base,
            platform_anchors_m: plat,
            home_height_m,
            actuator,
        };
        platform.inverse(&Pose::ZERO).map_err(|e| {
            issue(
                if self.home_height_m.is_some() {
                    "home_height_m"
                } else {
                    "anchors"
                },
                format!("home pose is unreachable: {e}"),
            )
        })?;
        Ok(platform)
    }
}

/// Rotary: the height where horn and rod are perpendicular, h0 = √(s² + a² − Δx² − Δy²) + Δz.
/// Prismatic: the height at mid-stroke, h0 = √(ℓ² − Δx² − Δy²) + Δz. Δ = b_i − p_i must give
/// the same h0 for every leg; otherwise the layout is asymmetric and h0 must be set.
fn derived_home_height(
    base: &[Vector3<f64>; LEGS],
    plat: &[Vector3<f64>; LEGS],
    actuator: &Actuator,
) -> Result<f64, Issue> {
    let (reach_sq, key) = match actuator {
        Actuator::Rotary(h) => (
            h.rod_length_m().powi(2) + h.horn_length_m().powi(2),
            "rod_length_m",
        ),
        Actuator::Prismatic { stroke_m } => {
            ((0.5 * (stroke_m[0] + stroke_m[1])).powi(2), "stroke_m")
        }
    };
    let mut heights = [0.0; LEGS];
    for i in 0..LEGS {
        let d = base[i] - plat[i];
        let under = reach_sq - d.x * d.x - d.y * d.y;
        if under <= 0.0 {
            return Err(issue(
                key,
                format!(
                    "too short: leg {} spans {:.4} m horizontally at home",
                    i + 1,
                    d.xy().norm()
                ),
            ));
        }
        heights[i] = under.sqrt() + d.z;
    }
    let (lo, hi) = heights
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &h| {
            (lo.min(h), hi.max(h))
        });
    if hi - lo > 1e-9 {
        return Err(issue(
            "home_height_m",
            format!("is required: the layout is asymmetric (legs give {lo:.6} to {hi:.6} m)"),
        ));
    }
    Ok(heights[0])
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawLimits {
    max_velocity_rad_per_s: Option<f64>,
    max_acceleration_rad_per_s2: Option<f64>,
    max_velocity_m_per_s: Option<f64>,
    max_acceleration_m_per_s2: Option<f64>,
}

impl RawLimits {
    pub(super) fn validate(&self, actuator: &Actuator) -> Result<ActuatorLimits, Issue> {
        let rotary = [
            ("max_velocity_rad_per_s", self.max_velocity_rad_per_s),
            (
                "max_acceleration_rad_per_s2",
                self.max_acceleration_rad_per_s2,
            ),
        ];
        let prismatic = [
            ("max_velocity_m_per_s", self.max_velocity_m_per_s),
            ("max_acceleration_m_per_s2", self.max_acceleration_m_per_s2),
        ];
        let (used, other) = match actuator {
            Actuator::Rotary(_) => (rotary, prismatic),
            Actuator::Prismatic { .. } => (prismatic, rotary),
        };
        for (key, v) in other {
            forbid(actuator.kind_name(), key, v.is_some())?;
        }
        Ok(ActuatorLimits {
            max_velocity_per_s: positive(used[0].0, used[0].1)?,
            max_acceleration_per_s2: positive(used[1].0, used[1].1)?,
        })
    }
}
