//! Kinematics against hand-computed poses, IK→FK round trips, symmetry and IK errors.

use std::f64::consts::{FRAC_PI_2, PI};

use intersync::config::FirmwareConfig;
use intersync::kinematics::{Actuator, FkParams, Horns, IkError, Platform, Pose};
use nalgebra::Vector3;
use proptest::prelude::*;

fn load(name: &str) -> Platform {
    let path = format!("{}/firmware_cfg/{name}", env!("CARGO_MANIFEST_DIR"));
    FirmwareConfig::load(path.as_ref()).unwrap().platform
}

/// Six legs whose platform anchors sit straight above their base anchors.
fn vertical_legs(actuator: Actuator, home_height_m: f64) -> Platform {
    let anchors = std::array::from_fn(|i| {
        let a = i as f64 * PI / 3.0;
        Vector3::new(0.1 * a.cos(), 0.1 * a.sin(), 0.0)
    });
    Platform {
        base_anchors_m: anchors,
        platform_anchors_m: anchors,
        home_height_m,
        actuator,
    }
}

#[test]
fn prismatic_leg_lengths_by_hand() {
    let p = vertical_legs(
        Actuator::Prismatic {
            stroke_m: [0.1, 0.4],
        },
        0.25,
    );
    assert_eq!(p.inverse(&Pose::ZERO).unwrap(), [0.25; 6]);
    // 3 cm up: every leg 0.28 m. 4 cm sideways: every leg √(0.25² + 0.04²).
    let up = p
        .inverse(&Pose {
            z: 0.03,
            ..Pose::ZERO
        })
        .unwrap();
    up.iter().for_each(|q| assert!((q - 0.28).abs() < 1e-15));
    let side = p
        .inverse(&Pose {
            x: 0.04,
            ..Pose::ZERO
        })
        .unwrap();
    side.iter()
        .for_each(|q| assert!((q - (0.25f64.powi(2) + 0.04f64.powi(2)).sqrt()).abs() < 1e-15));
}

#[test]
fn prismatic_yaw_by_hand() {
    // Yaw θ moves each platform anchor along the circle of radius 0.1: chord 2·0.1·sin(θ/2).
    let p = vertical_legs(
        Actuator::Prismatic {
            stroke_m: [0.1, 0.4],
        },
        0.25,
    );
    let q = p
        .inverse(&Pose {
            yaw: 0.2,
            ..Pose::ZERO
        })
        .unwrap();
    let chord = 2.0 * 0.1 * 0.1f64.sin();
    q.iter()
        .for_each(|v| assert!((v - (0.25f64.powi(2) + chord * chord).sqrt()).abs() < 1e-15));
}

#[test]
fn rotary_horn_angle_by_hand() {
    // Horn a = 0.03, rod s = 0.2, anchors vertical: at h0 = √(s² + a²) the horn is
    // perpendicular to the rod, so sin α = a / h0 (the rod closes a right triangle).
    let (a, s) = (0.03, 0.2);
    let h0 = f64::sqrt(s * s + a * a);
    let azimuths = std::array::from_fn(|i| i as f64 * PI / 3.0 + FRAC_PI_2);
    let rotary = Actuator::Rotary(Horns::new(a, s, azimuths, [-FRAC_PI_2, FRAC_PI_2]));
    let p = vertical_legs(rotary, h0);
    let q = p.inverse(&Pose::ZERO).unwrap();
    q.iter()
        .for_each(|v| assert!((v - (a / h0).asin()).abs() < 1e-14, "{v}"));
    // At height a + s the only solution is the horn straight up under a vertical rod: α = π/2.
    let top = p
        .inverse(&Pose {
            z: a + s - h0,
            ..Pose::ZERO
        })
        .unwrap();
    top.iter()
        .for_each(|v| assert!((v - FRAC_PI_2).abs() < 1e-6, "{v}"));
}

#[test]
fn default_config_home_pose_has_perpendicular_horns() {
    let p = load("default.toml");
    let Actuator::Rotary(h) = p.actuator.clone() else {
        panic!("default is rotary")
    };
    let (a, s) = (h.horn_length_m(), h.rod_length_m());
    let q = p.inverse(&Pose::ZERO).unwrap();
    for (i, l) in p.leg_vectors(&Pose::ZERO).iter().enumerate() {
        let [cb, sb] = h.direction(i);
        let horn = a * Vector3::new(q[i].cos() * cb, q[i].cos() * sb, q[i].sin());
        let rod = l - horn;
        assert!((rod.norm() - s).abs() < 1e-12, "leg {i} rod length");
        assert!(horn.dot(&rod).abs() < 1e-12, "leg {i} horn ⊥ rod at home");
    }
}

/// The pose seen from a base frame turned by 120° about z: translation Rz·T and
/// orientation Rz·R·Rzᵀ. The layout is 3-fold symmetric, so leg i of `pose` becomes leg i + 2.
fn turned_by_120_degrees(pose: &Pose) -> Pose {
    let turn = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 2.0 * PI / 3.0);
    let t = turn * pose.translation();
    let r = turn * nalgebra::Rotation3::from_matrix_unchecked(pose.rotation()) * turn.inverse();
    let (roll, pitch, yaw) = r.euler_angles();
    Pose {
        x: t.x,
        y: t.y,
        z: t.z,
        roll,
        pitch,
        yaw,
    }
}

#[test]
fn yaw_of_120_degrees_permutes_the_legs() {
    for file in ["default.toml", "linear_actuator.toml"] {
        let p = load(file);
        for pose in [
            Pose {
                x: 0.004,
                y: -0.003,
                z: 0.002,
                roll: 0.02,
                pitch: -0.03,
                yaw: 0.05,
            },
            Pose {
                x: -0.01,
                y: 0.006,
                z: -0.004,
                roll: -0.05,
                pitch: 0.04,
                yaw: -0.2,
            },
        ] {
            let (q, q_turned) = (
                p.inverse(&pose).unwrap(),
                p.inverse(&turned_by_120_degrees(&pose)).unwrap(),
            );
            for i in 0..6 {
                // Explicit anchors are rounded to 1 µm, so the linear platform is symmetric to ~1e-6.
                assert!(
                    (q_turned[(i + 2) % 6] - q[i]).abs() < 2e-5,
                    "{file} leg {i}: {q:?} vs {q_turned:?}"
                );
            }
        }
    }
}

#[test]
fn unreachable_pose_names_the_leg() {
    let p = load("default.toml");
    let err = p
        .inverse(&Pose {
            x: 0.2,
            ..Pose::ZERO
        })
        .unwrap_err();
    assert!(matches!(err, IkError::Unreachable { .. }), "{err}");
    assert!(err.leg().is_some());
    assert!(
        err.to_string()
            .starts_with(&format!("leg {}: ", err.leg().unwrap()))
    );
}

#[test]
fn horn_outside_its_range_is_an_error() {
    let mut p = load("default.toml");
    if let Actuator::Rotary(h) = p.actuator.clone() {
        p.actuator = Actuator::Rotary(h.with_range([-0.3, 0.3]));
    }
    let err = p
        .inverse(&Pose {
            z: 0.015,
            ..Pose::ZERO
        })
        .unwrap_err();
    let IkError::HornOutOfRange {
        leg,
        angle,
        min,
        max,
    } = err
    else {
        panic!("{err}")
    };
    assert_eq!((leg, min, max), (1, -0.3, 0.3));
    assert!(angle > 0.3);
    assert_eq!(
        err.to_string(),
        format!("leg 1: horn angle {angle:.2} rad outside [-0.30, 0.30]")
    );
}

#[test]
fn stroke_outside_its_range_is_an_error() {
    let p = load("linear_actuator.toml");
    let err = p
        .inverse(&Pose {
            z: 0.08,
            ..Pose::ZERO
        })
        .unwrap_err();
    assert!(
        matches!(
            err,
            IkError::StrokeOutOfRange {
                leg: 1,
                max: 0.35,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn non_finite_pose_is_an_error_never_nan() {
    let p = load("default.toml");
    let err = p
        .inverse(&Pose {
            pitch: f64::NAN,
            ..Pose::ZERO
        })
        .unwrap_err();
    assert_eq!(err.to_string(), "pose.pitch is not finite");
    let err = p
        .leg_rates(
            &Pose::ZERO,
            &Pose {
                x: f64::INFINITY,
                ..Pose::ZERO
            },
        )
        .unwrap_err();
    assert_eq!(err.to_string(), "twist.x is not finite");
}

#[test]
fn velocity_ik_matches_finite_differences() {
    for file in ["default.toml", "linear_actuator.toml"] {
        let p = load(file);
        let pose = Pose {
            x: 0.005,
            y: 0.002,
            z: -0.003,
            roll: 0.05,
            pitch: -0.04,
            yaw: 0.1,
        };
        let twist = Pose {
            x: 0.01,
            y: -0.02,
            z: 0.005,
            roll: 0.3,
            pitch: 0.2,
            yaw: -0.4,
        };
        let h = 1e-6;
        let (ahead, behind) = (
            p.inverse(&pose.add_scaled(twist, h)).unwrap(),
            p.inverse(&pose.add_scaled(twist, -h)).unwrap(),
        );
        let rates = p.leg_rates(&pose, &twist).unwrap();
        for i in 0..6 {
            let numeric = (ahead[i] - behind[i]) / (2.0 * h);
            assert!(
                (rates[i] - numeric).abs() < 1e-7 * (1.0 + numeric.abs()),
                "{file} leg {i}: {} vs {numeric}",
                rates[i]
            );
        }
    }
}

#[test]
fn fk_reports_actuator_values_it_cannot_use() {
    let p = load("default.toml");
    let err = p
        .forward(
            &[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0],
            &Pose::ZERO,
            FkParams::default(),
        )
        .unwrap_err();
    assert_eq!(err.to_string(), "actuator a3 is not finite");
    let err = p
        .forward(
            &[0.0, 0.0, 0.0, 2.0, 0.0, 0.0],
            &Pose::ZERO,
            FkParams::default(),
        )
        .unwrap_err();
    assert!(
        err.to_string()
            .starts_with("leg 4: actuator value 2 outside"),
        "{err}"
    );
}

#[test]
fn fk_reports_non_convergence() {
    let p = load("default.toml");
    let params = FkParams::default();
    let err = p
        .forward(&[1.5, -1.5, 1.5, -1.5, 1.5, -1.5], &Pose::ZERO, params)
        .unwrap_err();
    assert!(
        err.to_string().contains("no convergence") || err.to_string().contains("singular"),
        "{err}"
    );
}

#[test]
fn workspace_bounds_are_reachable_and_tight() {
    for file in ["default.toml", "linear_actuator.toml"] {
        let p = load(file);
        for (axis, [lo, hi]) in p.workspace().as_array().into_iter().enumerate() {
            assert!(lo < 0.0 && hi > 0.0, "{file} axis {axis}");
            for (edge, beyond) in [(lo, lo * 1.001), (hi, hi * 1.001)] {
                let mut v = [0.0; 6];
                v[axis] = edge;
                assert!(
                    p.inverse(&Pose::from_array(v)).is_ok(),
                    "{file} axis {axis} edge {edge}"
                );
                v[axis] = beyond;
                assert!(
                    p.inverse(&Pose::from_array(v)).is_err(),
                    "{file} axis {axis} beyond {beyond}"
                );
            }
        }
    }
}

/// A pose drawn from within `fraction` of the per-axis workspace.
fn pose_in(p: &Platform, fraction: f64) -> impl Strategy<Value = Pose> {
    let ws = p.workspace().as_array();
    let axis = move |i: usize| (ws[i][0] * fraction)..(ws[i][1] * fraction);
    (axis(0), axis(1), axis(2), axis(3), axis(4), axis(5)).prop_map(
        |(x, y, z, roll, pitch, yaw)| Pose {
            x,
            y,
            z,
            roll,
            pitch,
            yaw,
        },
    )
}

fn round_trip(p: &Platform, pose: Pose) -> Result<(), TestCaseError> {
    let Ok(q) = p.inverse(&pose) else {
        return Err(TestCaseError::reject("combined pose unreachable"));
    };
    let back = p
        .forward(&q, &Pose::ZERO, FkParams::default())
        .map_err(|e| TestCaseError::fail(e.to_string()))?;
    for (a, b) in pose.to_array().iter().zip(back.to_array()) {
        prop_assert!((a - b).abs() < 1e-9, "{pose:?} → {back:?}");
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, max_global_rejects: 100_000, ..ProptestConfig::default() })]

    #[test]
    fn rotary_ik_fk_round_trip(pose in pose_in(&load("default.toml"), 0.6)) {
        round_trip(&load("default.toml"), pose)?;
    }

    #[test]
    fn prismatic_ik_fk_round_trip(pose in pose_in(&load("linear_actuator.toml"), 0.6)) {
        round_trip(&load("linear_actuator.toml"), pose)?;
    }
}
