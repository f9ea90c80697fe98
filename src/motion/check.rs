//! The load-time check of a profile against a platform: sampled densely over its duration,
//! every pose must have a valid IK solution and every leg's rate must stay within the
//! actuator velocity limit. Runs once before motion starts, never on the RT path.

use super::{Profile, ProfileError};
use crate::kinematics::{AXIS_NAMES, Platform};
use crate::rt::limiter::ActuatorLimits;

/// Most samples one check may take (e.g. 28 hours at 1 ms).
pub const MAX_SAMPLES: f64 = 1e8;

/// Samples `profile` at t = 0, step, 2·step, … and at `duration_s` itself. Returns the first
/// pose failure: an axis outside the platform's per-axis workspace (when that explains an
/// IK failure), else the IK error (naming the leg). Only if every pose is reachable, the
/// first leg rate above `limits.max_velocity_per_s` (naming the leg and the excess). Leg
/// rates come from the profile's analytic twist through [`Platform::leg_rates`].
pub fn validate(
    profile: &dyn Profile,
    platform: &Platform,
    limits: &ActuatorLimits,
    duration_s: f64,
    step_s: f64,
) -> Result<(), ProfileError> {
    let sampling = |reason: String| ProfileError::Sampling { reason };
    if !(duration_s.is_finite() && duration_s >= 0.0) {
        return Err(sampling(format!(
            "duration must be a finite number ≥ 0 s, got {duration_s}"
        )));
    }
    if !(step_s.is_finite() && step_s > 0.0) {
        return Err(sampling(format!(
            "step must be a finite number > 0 s, got {step_s}"
        )));
    }
    let steps = (duration_s / step_s).floor();
    if steps > MAX_SAMPLES {
        return Err(sampling(format!(
            "{duration_s} s at {step_s} s steps is more than {MAX_SAMPLES:e} samples"
        )));
    }
    let workspace = platform.workspace().as_array();
    let unit = platform.actuator.unit();
    let limit = limits.max_velocity_per_s;
    let times = || {
        (0..=steps as u64)
            .map(move |k| k as f64 * step_s)
            .chain((duration_s > steps * step_s).then_some(duration_s))
    };
    // Positions first: leg rates blow up near the edge of the workspace (a singularity),
    // so a velocity error there would hide the real cause.
    for t_s in times() {
        let pose = profile.pose_at(t_s);
        if let Err(source) = platform.inverse(&pose) {
            let outside = pose
                .to_array()
                .into_iter()
                .zip(workspace)
                .enumerate()
                .find(|(_, (v, [lo, hi]))| v < lo || v > hi);
            return Err(match outside {
                Some((axis, (value, [min, max]))) => ProfileError::Workspace {
                    axis: AXIS_NAMES[axis],
                    t_s,
                    value,
                    min,
                    max,
                    by: if value < min {
                        min - value
                    } else {
                        value - max
                    },
                    unit: if axis < 3 { "m" } else { "rad" },
                },
                None => ProfileError::Ik { t_s, source },
            });
        }
    }
    for t_s in times() {
        let rates = platform
            .leg_rates(&profile.pose_at(t_s), &profile.twist_at(t_s))
            .map_err(|source| ProfileError::Ik { t_s, source })?;
        if let Some((leg, rate)) = rates.iter().enumerate().find(|(_, r)| r.abs() > limit) {
            return Err(ProfileError::Velocity {
                leg: leg + 1,
                t_s,
                velocity: rate.abs(),
                limit,
                by: rate.abs() - limit,
                unit,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::FirmwareConfig;
    use crate::kinematics::{Pose, Twist};
    use crate::motion::{Ramped, Sine, SineSpec};

    fn default_platform() -> FirmwareConfig {
        FirmwareConfig::embedded_default().unwrap()
    }

    fn ramped(spec: SineSpec, duration_s: f64) -> Ramped {
        Ramped::new(Box::new(Sine::new(&spec).unwrap()), 1.0, Some(duration_s)).unwrap()
    }

    #[test]
    fn the_papers_cases_fit_the_default_platform() {
        let cfg = default_platform();
        for spec in [
            SineSpec::preset_x(),
            SineSpec::preset_debridement(),
            SineSpec::preset_3d(),
            SineSpec::preset_6d(),
        ] {
            validate(&ramped(spec, 12.0), &cfg.platform, &cfg.limits, 12.0, 1e-3).unwrap();
        }
    }

    #[test]
    fn a_workspace_violation_names_the_axis_time_and_excess() {
        let cfg = default_platform();
        // 60 mm along x at 0.25 Hz: beyond the +x reach (≈ 58 mm) on the first crest. (The
        // leg rates blow up just before; the position error is reported first.)
        let p = ramped(SineSpec::translation(0, 0.060, 0.25), 20.0);
        let err = validate(&p, &cfg.platform, &cfg.limits, 20.0, 1e-3).unwrap_err();
        let ProfileError::Workspace {
            axis,
            t_s,
            value,
            max,
            by,
            ..
        } = err
        else {
            panic!("expected a workspace error, got {err}");
        };
        assert_eq!(axis, "x");
        let reach = cfg.platform.workspace().x_m[1];
        assert!((max - reach).abs() < 1e-12);
        assert!(value > reach && (by - (value - reach)).abs() < 1e-15);
        // The first sample beyond the reach, 1 ms resolution.
        assert!(p.pose_at(t_s - 1e-3).x <= reach && t_s < 1.0);
        let msg = err.to_string();
        assert!(
            msg.starts_with(&format!(
                "axis x at t = {t_s:.3} s: {value:.4} m outside the workspace [-0.0516, 0.0581] by "
            )),
            "{msg}"
        );
    }

    #[test]
    fn an_ik_failure_inside_the_axis_ranges_names_the_leg() {
        let cfg = default_platform();
        // Twice the 6-D case's rotation: every axis stays in its range alone, not together.
        let mut spec = SineSpec::preset_6d();
        for r in [&mut spec.roll, &mut spec.pitch, &mut spec.yaw] {
            r.as_mut().unwrap().amplitude_rad *= 2.0;
        }
        let p = ramped(spec, 20.0);
        let err = validate(&p, &cfg.platform, &cfg.limits, 20.0, 1e-3).unwrap_err();
        let msg = err.to_string();
        match err {
            ProfileError::Ik { source, t_s } => {
                assert!(source.leg().is_some());
                assert!(
                    msg.starts_with(&format!("at t = {t_s:.3} s: leg ")),
                    "{msg}"
                );
            }
            other => panic!("expected an IK error, got {other}"),
        }
    }

    #[test]
    fn a_velocity_violation_names_the_leg_time_and_excess() {
        let cfg = default_platform();
        // 5 mm at 8 Hz along z: 0.25 m/s, far above 6 rad/s of a 30 mm horn.
        let p = ramped(SineSpec::translation(2, 0.005, 8.0), 5.0);
        let err = validate(&p, &cfg.platform, &cfg.limits, 5.0, 1e-3).unwrap_err();
        let ProfileError::Velocity {
            leg,
            t_s,
            velocity,
            limit,
            by,
            unit,
        } = err
        else {
            panic!("expected a velocity error, got {err}");
        };
        assert!((1..=6).contains(&leg));
        assert_eq!((limit, unit), (6.0, "rad"));
        assert!(velocity > 6.0 && (by - (velocity - 6.0)).abs() < 1e-12);
        // Rates are checked against the same leg_rates the RT path would see.
        let rates = cfg
            .platform
            .leg_rates(&p.pose_at(t_s), &p.twist_at(t_s))
            .unwrap();
        assert_eq!(rates[leg - 1].abs(), velocity);
        let earlier = cfg
            .platform
            .leg_rates(&p.pose_at(t_s - 1e-3), &p.twist_at(t_s - 1e-3))
            .unwrap();
        assert!(earlier.iter().all(|r| r.abs() <= 6.0));
        assert_eq!(
            err.to_string(),
            format!(
                "leg {leg} at t = {t_s:.3} s: velocity {velocity:.2} rad/s exceeds the limit 6 rad/s by {by:.2} rad/s"
            )
        );
    }

    #[test]
    fn a_non_finite_twist_is_reported() {
        #[derive(Debug)]
        struct BadTwist;
        impl Profile for BadTwist {
            fn pose_at(&self, _: f64) -> Pose {
                Pose::ZERO
            }
            fn twist_at(&self, _: f64) -> Twist {
                Pose {
                    y: f64::NAN,
                    ..Pose::ZERO
                }
            }
        }
        let cfg = default_platform();
        let err = validate(&BadTwist, &cfg.platform, &cfg.limits, 1.0, 0.1).unwrap_err();
        assert_eq!(err.to_string(), "at t = 0.000 s: twist.y is not finite");
    }

    #[test]
    fn samples_the_end_and_rejects_bad_sampling() {
        let cfg = default_platform();
        // Fine everywhere except exactly at t = 1.05, which is not on the 0.1 s grid.
        #[derive(Debug)]
        struct LateSpike;
        impl Profile for LateSpike {
            fn pose_at(&self, t: f64) -> Pose {
                Pose {
                    z: if t == 1.05 { 1.0 } else { 0.0 },
                    ..Pose::ZERO
                }
            }
            fn twist_at(&self, _: f64) -> Twist {
                Pose::ZERO
            }
        }
        assert!(validate(&LateSpike, &cfg.platform, &cfg.limits, 1.0, 0.1).is_ok());
        let err = validate(&LateSpike, &cfg.platform, &cfg.limits, 1.05, 0.1).unwrap_err();
        assert!(
            matches!(
                err,
                ProfileError::Workspace {
                    axis: "z",
                    t_s: 1.05,
                    ..
                }
            ),
            "{err}"
        );
        for (d, s) in [(f64::NAN, 1e-3), (1.0, 0.0), (-1.0, 1e-3), (1e9, 1e-3)] {
            assert!(matches!(
                validate(&LateSpike, &cfg.platform, &cfg.limits, d, s),
                Err(ProfileError::Sampling { .. })
            ));
        }
    }
}
