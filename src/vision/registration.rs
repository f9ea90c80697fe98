//! Camera-to-arm registration: maps a tracker's marker pose, measured in the camera frame,
//! into the observation convention the estimator and the scheduler work in.
//!
//! That convention is the marker's displacement from its home pose, in the arm's base frame:
//! the translation of the marker's origin since home, and the rotation since home expressed
//! in base coordinates (R = Rz(yaw)·Ry(pitch)·Rx(roll)), the same as a platform pose. With
//! the camera's registration ᵇT_c (the arm base in the camera frame, ᶜT_b, is what the dVRK
//! camera-registration script writes) and the marker's pose at home in the camera frame ᶜT_m0:
//!
//!   T(t) = R_bc·(p_c(t) − p_c0),   R(t) = R_bc·R_cm(t)·R_cm0ᵀ·R_bcᵀ,
//!
//! and the point the tissue turns about is the marker's home origin in the base frame,
//! ᵇp_m0 = R_bc·p_c0 + t_bc ([`Registration::marker_home_in_base`]). Without a registration
//! (the default) the camera frame is taken parallel to the base frame and its observations as
//! displacements already, which is what the simulated camera produces.
//!
//! Pure: no I/O here; `config::registration` reads and checks the section and the file.

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::Observation;

/// Why an observation cannot be mapped into the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unregistrable {
    /// Not all of x, y, z are valid: a rotated camera mixes them.
    PartialTranslation,
    /// One or two of roll, pitch, yaw are valid: a rotation cannot be completed.
    PartialRotation,
}

/// A validated registration (identity by default).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    /// ᵇT_c: the camera frame in the arm's base frame.
    base_from_camera: Isometry3<f64>,
    /// ᶜT_m0: the marker's pose at the platform's home, in the camera frame.
    marker_home_in_camera: Isometry3<f64>,
}

impl Default for Registration {
    fn default() -> Self {
        Registration {
            base_from_camera: Isometry3::identity(),
            marker_home_in_camera: Isometry3::identity(),
        }
    }
}

const TRANSLATION: u8 = 0b000_111;
const ROTATION: u8 = 0b111_000;

/// A rigid transform from a pose (x, y, z m; roll, pitch, yaw rad).
pub fn isometry_of_pose(pose: &[f64; 6]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(pose[0], pose[1], pose[2]),
        UnitQuaternion::from_euler_angles(pose[3], pose[4], pose[5]),
    )
}

impl Registration {
    /// From ᶜT_b (the arm base in the camera frame, as the dVRK registration file gives it)
    /// and ᶜT_m0.
    pub fn new(
        camera_from_base: Isometry3<f64>,
        marker_home_in_camera: Isometry3<f64>,
    ) -> Registration {
        Registration {
            base_from_camera: camera_from_base.inverse(),
            marker_home_in_camera,
        }
    }

    /// From its two transforms as [`Registration::parts`] gives them (a recording's copy).
    pub fn from_parts(
        base_from_camera: Isometry3<f64>,
        marker_home_in_camera: Isometry3<f64>,
    ) -> Registration {
        Registration {
            base_from_camera,
            marker_home_in_camera,
        }
    }

    /// ᵇT_c and ᶜT_m0, exactly as held (so a copy maps observations bit for bit the same).
    pub fn parts(&self) -> (Isometry3<f64>, Isometry3<f64>) {
        (self.base_from_camera, self.marker_home_in_camera)
    }

    /// No registration: observations pass unchanged.
    pub fn is_identity(&self) -> bool {
        *self == Registration::default()
    }

    /// ᵇp_m0, the marker's origin at home in the base frame: the pivot of the tissue's
    /// rotation (what `sync.marker_origin_m` is for).
    pub fn marker_home_in_base(&self) -> [f64; 3] {
        let p = self
            .base_from_camera
            .transform_point(&self.marker_home_in_camera.translation.vector.into());
        [p.x, p.y, p.z]
    }

    /// The camera really mounted `error` (a pose in the base frame: x, y, z m; roll, pitch,
    /// yaw rad) away from where this registration puts it. The marker's home pose in the
    /// camera frame stays as configured: it is measured through the real camera, so only the
    /// registration is off. A displacement read through `self` then comes out turned by the
    /// error's rotation; the error's translation moves only the pivot.
    pub fn perturbed(&self, error: &[f64; 6]) -> Registration {
        Registration {
            base_from_camera: isometry_of_pose(error) * self.base_from_camera,
            ..*self
        }
    }

    /// The camera-frame pose a marker at `displacement` (the observation convention) is seen
    /// at: the inverse of [`Registration::apply`], for a simulated camera mounted this way.
    pub fn camera_pose_of(&self, displacement: &[f64; 6]) -> [f64; 6] {
        let r_bc = self.base_from_camera.rotation;
        let home = self.marker_home_in_camera;
        let t = Vector3::new(displacement[0], displacement[1], displacement[2]);
        let r =
            UnitQuaternion::from_euler_angles(displacement[3], displacement[4], displacement[5]);
        let p_c = home.translation.vector + r_bc.inverse() * t;
        let r_cm = r_bc.inverse() * r * r_bc * home.rotation;
        let (roll, pitch, yaw) = r_cm.euler_angles();
        [p_c.x, p_c.y, p_c.z, roll, pitch, yaw]
    }

    /// `obs` (camera frame) as a displacement in the base frame. Translation needs x, y, z
    /// all valid; rotation needs roll, pitch, yaw all valid or none (then the result carries
    /// translation only).
    pub fn apply(&self, obs: Observation) -> Result<Observation, Unregistrable> {
        if self.is_identity() {
            return Ok(obs);
        }
        if obs.valid & TRANSLATION != TRANSLATION {
            return Err(Unregistrable::PartialTranslation);
        }
        let rotation_valid = match obs.valid & ROTATION {
            ROTATION => true,
            0 => false,
            _ => return Err(Unregistrable::PartialRotation),
        };
        let r_bc = self.base_from_camera.rotation;
        let home = self.marker_home_in_camera;
        let p_c = Vector3::new(obs.pose[0], obs.pose[1], obs.pose[2]);
        let t = r_bc * (p_c - home.translation.vector);
        let mut pose = [t.x, t.y, t.z, 0.0, 0.0, 0.0];
        if rotation_valid {
            let r_cm = UnitQuaternion::from_euler_angles(obs.pose[3], obs.pose[4], obs.pose[5]);
            let r = r_bc * r_cm * home.rotation.inverse() * r_bc.inverse();
            let (roll, pitch, yaw) = r.euler_angles();
            pose[3..].copy_from_slice(&[roll, pitch, yaw]);
        }
        Ok(Observation {
            pose,
            valid: obs.valid & (TRANSLATION | ROTATION),
            ..obs
        })
    }
}

/// A rotation matrix given as rows, checked to be a proper rotation: (reason) if not.
pub fn proper_rotation(rows: &[[f64; 3]; 3]) -> Result<Rotation3<f64>, String> {
    let m = nalgebra::Matrix3::from_fn(|i, j| rows[i][j]);
    if !m.iter().all(|v| v.is_finite()) {
        return Err("has a value that is not finite".to_string());
    }
    let orthogonality = (m.transpose() * m - nalgebra::Matrix3::identity())
        .abs()
        .max();
    if orthogonality > 1e-6 {
        return Err(format!(
            "is not a rotation: RᵀR differs from I by {orthogonality:.2e} (at most 1e-6)"
        ));
    }
    if m.determinant() < 0.0 {
        return Err("is a reflection (determinant −1), not a rotation".to_string());
    }
    Ok(Rotation3::from_matrix_unchecked(m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn obs(pose: [f64; 6], valid: u8) -> Observation {
        Observation {
            seq: 7,
            t_ns: 1_000,
            pose,
            valid,
            quality: 1.0,
        }
    }

    /// A camera 0.4 m above the base looking down (its z along −z of the base), turned
    /// 90° about its axis; the marker 0.35 m in front of it at home, tilted a little.
    fn looking_down() -> Registration {
        let base_from_camera = Isometry3::from_parts(
            Translation3::new(0.02, -0.01, 0.4),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, FRAC_PI_2),
        );
        let home = isometry_of_pose(&[0.01, -0.02, 0.35, 0.05, -0.03, 0.2]);
        Registration::new(base_from_camera.inverse(), home)
    }

    fn close(a: &[f64], b: &[f64], tol: f64) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < tol, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn without_a_registration_observations_pass_unchanged() {
        let r = Registration::default();
        assert!(r.is_identity());
        let o = obs([0.1, 0.2, 0.3, 0.4, 0.5, 0.6], 0b010_101);
        assert_eq!(r.apply(o), Ok(o));
    }

    #[test]
    fn the_marker_at_home_is_the_zero_displacement() {
        let r = looking_down();
        let home = r.marker_home_in_camera;
        let (roll, pitch, yaw) = home.rotation.euler_angles();
        let t = home.translation.vector;
        let o = r
            .apply(obs([t.x, t.y, t.z, roll, pitch, yaw], 0x3f))
            .unwrap();
        close(&o.pose, &[0.0; 6], 1e-12);
        assert_eq!((o.seq, o.t_ns, o.valid), (7, 1_000, 0x3f));
        // Its origin in the base frame: 0.35 m below the camera (at 0.4 m), the image-plane
        // offset (0.01, −0.02) turned by the camera's roll of π then yaw of π/2:
        // (0.01, −0.02) → (0.01, 0.02) → (−0.02, 0.01).
        let p = r.marker_home_in_base();
        close(&p, &[0.02 - 0.02, -0.01 + 0.01, 0.4 - 0.35], 1e-12);
    }

    #[test]
    fn a_displacement_in_the_base_frame_round_trips_through_the_camera() {
        let r = looking_down();
        for d in [
            [0.025, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, -0.01, 0.004, 0.0, 0.0, 0.0],
            [0.003, 0.002, -0.001, 0.1, -0.05, 0.2],
        ] {
            let seen = r.camera_pose_of(&d);
            let back = r.apply(obs(seen, 0x3f)).unwrap();
            close(&back.pose, &d, 1e-12);
        }
        // A base-frame x move is not a camera x move: the camera is turned.
        let seen = r.camera_pose_of(&[0.025, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let home = r.marker_home_in_camera.translation.vector;
        assert!((seen[0] - home.x).abs() < 1e-9 && (seen[1] - home.y).abs() > 0.02);
    }

    #[test]
    fn a_mount_error_shows_as_a_rotated_displacement_and_nothing_else() {
        let r = looking_down();
        assert_eq!(r.perturbed(&[0.0; 6]), r);
        // The camera really sits 3 mm off and turned 0.02 rad about z: a base-frame move
        // read through the registration comes out turned by 0.02 rad, its length kept.
        let truth = r.perturbed(&[0.003, 0.0, 0.0, 0.0, 0.0, 0.02]);
        let d = [0.025, 0.0, 0.0, 0.0, 0.0, 0.0];
        let read = r.apply(obs(truth.camera_pose_of(&d), 0x3f)).unwrap().pose;
        close(
            &read[..3],
            &[0.025 * 0.02f64.cos(), -0.025 * 0.02f64.sin(), 0.0],
            1e-12,
        );
        close(&read[3..], &[0.0; 3], 1e-12);
        // At home the marker still reads zero.
        let home = truth.camera_pose_of(&[0.0; 6]);
        close(&r.apply(obs(home, 0x3f)).unwrap().pose, &[0.0; 6], 1e-12);
    }

    #[test]
    fn translation_only_observations_stay_translation_only() {
        let r = looking_down();
        let d = [0.01, 0.002, 0.0, 0.3, 0.3, 0.3];
        let seen = r.camera_pose_of(&d);
        let o = r.apply(obs(seen, TRANSLATION)).unwrap();
        assert_eq!(o.valid, TRANSLATION);
        // The translation does not depend on the marker's rotation.
        close(&o.pose[..3], &d[..3], 1e-12);
        assert_eq!(&o.pose[3..], &[0.0; 3]);
    }

    #[test]
    fn partial_axes_are_unregistrable() {
        let r = looking_down();
        let p = [0.0; 6];
        assert_eq!(
            r.apply(obs(p, 0b111_011)),
            Err(Unregistrable::PartialTranslation)
        );
        assert_eq!(
            r.apply(obs(p, 0b010_111)),
            Err(Unregistrable::PartialRotation)
        );
    }

    #[test]
    fn rotations_are_checked_to_be_proper() {
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(proper_rotation(&id).is_ok());
        let mirror = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(proper_rotation(&mirror).unwrap_err().contains("reflection"));
        let sheared = [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(
            proper_rotation(&sheared)
                .unwrap_err()
                .contains("not a rotation")
        );
        let nan = [[f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(proper_rotation(&nan).unwrap_err().contains("not finite"));
    }
}
