//! The `[registration]` section: where the camera is, relative to the arm.
//!
//! Either the JSON file the dVRK camera-registration script writes (`file`, e.g.
//! `PSM1-registration-open-cv.json`: `{"base-frame": {"reference-frame": …, "transform":
//! 4×4}}`, the arm base in the camera frame; `convention = "dvrk"` for its `-dVRK.json`
//! twin, whose camera x and y are flipped) or the same 4×4 inline (`camera_from_base`), and
//! the marker's pose at the platform's home as the tracker sees it
//! (`marker_home_in_camera`). A relative `file` is read from the config file's directory.
//! Checked here, applied by [`crate::vision::registration`].

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::Deserialize;

use crate::vision::registration::{Registration, isometry_of_pose, proper_rotation};

/// Farthest a camera may sit from the arm's base, m.
const MAX_DISTANCE_M: f64 = 10.0;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Convention {
    /// OpenCV's camera frame (x right, y down, z forward): what a tracker measures in.
    #[default]
    Opencv,
    /// The dVRK's camera frame (x left, y up): OpenCV's with x and y negated.
    Dvrk,
}

/// The section as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRegistration {
    file: Option<PathBuf>,
    #[serde(default)]
    convention: Convention,
    camera_from_base: Option<[[f64; 4]; 4]>,
    marker_home_in_camera: Option<[f64; 6]>,
}

/// The dVRK registration file's content.
#[derive(Debug, Deserialize)]
struct RegistrationFile {
    #[serde(rename = "base-frame")]
    base_frame: BaseFrame,
}

#[derive(Debug, Deserialize)]
struct BaseFrame {
    transform: [[f64; 4]; 4],
}

type Issue = (String, String);

fn issue(path: &str, reason: impl Into<String>) -> Issue {
    (path.to_string(), reason.into())
}

/// A 4×4 homogeneous rigid transform: (reason) if it is not one.
fn rigid(m: &[[f64; 4]; 4]) -> Result<Isometry3<f64>, String> {
    if m[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!("its last row must be [0, 0, 0, 1], got {:?}", m[3]));
    }
    let rows = [
        [m[0][0], m[0][1], m[0][2]],
        [m[1][0], m[1][1], m[1][2]],
        [m[2][0], m[2][1], m[2][2]],
    ];
    let rotation = proper_rotation(&rows).map_err(|r| format!("its rotation {r}"))?;
    let t = [m[0][3], m[1][3], m[2][3]];
    if !t.iter().all(|v| v.is_finite())
        || t.iter().map(|v| v * v).sum::<f64>().sqrt() > MAX_DISTANCE_M
    {
        return Err(format!(
            "its translation {t:?} is not finite or farther than {MAX_DISTANCE_M} m"
        ));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_rotation_matrix(&rotation),
    ))
}

impl RawRegistration {
    /// The validated registration; `config_dir` resolves a relative `file`. (key path
    /// relative to `registration`, reason).
    pub(super) fn validate(&self, config_dir: Option<&Path>) -> Result<Registration, Issue> {
        let (key, origin, matrix) = match (&self.file, &self.camera_from_base) {
            (Some(_), Some(_)) => {
                return Err(issue(
                    "file",
                    "give either `file` or `camera_from_base`, not both",
                ));
            }
            (None, None) => {
                return Err(issue(
                    "file",
                    "is required (or `camera_from_base`): the registration transform",
                ));
            }
            (Some(file), None) => {
                let (shown, m) = read_file(file, config_dir)?;
                ("file", format!("{shown}: base-frame.transform: "), m)
            }
            (None, Some(m)) => ("camera_from_base", String::new(), *m),
        };
        let matrix = match self.convention {
            Convention::Opencv => matrix,
            // diag(−1, −1, 1, 1) · M turns the dVRK camera frame back into OpenCV's.
            Convention::Dvrk => {
                let mut m = matrix;
                for v in m[..2].iter_mut().flatten() {
                    *v = -*v;
                }
                m
            }
        };
        let camera_from_base = rigid(&matrix).map_err(|r| issue(key, format!("{origin}{r}")))?;
        let home = self.marker_home_in_camera.ok_or_else(|| {
            issue(
                "marker_home_in_camera",
                "is required: the marker's pose [x, y, z, roll, pitch, yaw] (m, rad) as the tracker sees it with the platform at home",
            )
        })?;
        if !home.iter().all(|v| v.is_finite())
            || home[..3].iter().map(|v| v * v).sum::<f64>().sqrt() > MAX_DISTANCE_M
        {
            return Err(issue(
                "marker_home_in_camera",
                format!("{home:?} is not finite or farther than {MAX_DISTANCE_M} m"),
            ));
        }
        Ok(Registration::new(camera_from_base, isometry_of_pose(&home)))
    }
}

/// The file's `base-frame.transform`, and the path it was read from (for messages).
fn read_file(file: &Path, config_dir: Option<&Path>) -> Result<(String, [[f64; 4]; 4]), Issue> {
    let path = match config_dir {
        Some(dir) if file.is_relative() => dir.join(file),
        _ => file.to_path_buf(),
    };
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(&path)
        .map_err(|e| issue("file", format!("{shown}: cannot read: {e}")))?;
    let parsed: RegistrationFile = serde_json::from_str(&text).map_err(|e| {
        issue(
            "file",
            format!("{shown}: not a dVRK registration (`base-frame` with a 4×4 `transform`): {e}"),
        )
    })?;
    Ok((shown, parsed.base_frame.transform))
}
