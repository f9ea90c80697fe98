//! Playback of a recorded pose trajectory, in one of two formats, each read with
//! [`crate::table`] so every error keeps its file and line:
//!
//! - `csv` (the default): a CSV `t,x,y,z,roll,pitch,yaw` (seconds, metres, radians,
//!   relative to home, the platform's frame);
//! - `interact`: the IntERAct phantom trace format, headerless whitespace-separated rows
//!   `t x y z rx ry rz` (seconds, millimetres, degrees), converted to m and rad.
//!
//! Each sample is then turned into the platform's frame by the axis map (a signed
//! permutation with determinant +1, a proper rotation M of the frame: translations become
//! M·t and orientations M·R·Mᵀ, with R = Rz(yaw)·Ry(pitch)·Rx(roll) in both frames, so a 6-DoF
//! trace stays a rigid motion), and taken relative to an origin pose (the mean pose, the
//! first pose, or none): T − T₀ and R₀ᵀ·R.
//!
//! Between samples the pose follows a monotone piecewise-cubic Hermite interpolant (PCHIP,
//! Fritsch–Carlson): C¹, through every sample, and never overshooting the samples. The
//! sample at `start_s` into the recording (the first row's time being 0) plays at t = 0;
//! before it and after the last row the pose holds, and the end slopes are zero so the hold
//! joins without a velocity step.

use std::io::BufRead;
use std::path::Path;

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use super::error::{Issue, issue};
use super::{Profile, ProfileError, finite_or_home};
use crate::kinematics::{Pose, Twist};
use crate::table::{TimeOrder, read_rows, read_whitespace_rows};

/// The required CSV header, in column order.
pub const HEADER: [&str; 7] = ["t", "x", "y", "z", "roll", "pitch", "yaw"];

/// The columns of an IntERAct trace, in order (it has no header).
pub const INTERACT_COLUMNS: [&str; 7] = ["t", "x", "y", "z", "rx", "ry", "rz"];

/// How a recording is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlaybackFormat {
    /// CSV `t,x,y,z,roll,pitch,yaw` with that header; s, m, rad.
    #[default]
    Csv,
    /// IntERAct: whitespace-separated `t x y z rx ry rz`, no header; s, mm, degrees.
    Interact,
}

impl PlaybackFormat {
    /// The names, as `format` and `--motion-format` spell them.
    pub const NAMES: [&str; 2] = ["csv", "interact"];

    pub fn from_name(name: &str) -> Option<PlaybackFormat> {
        match name {
            "csv" => Some(PlaybackFormat::Csv),
            "interact" => Some(PlaybackFormat::Interact),
            _ => None,
        }
    }

    /// The default axis map: CSV is already in the platform's frame; an IntERAct trace's
    /// superior–inferior y (the breathing direction) goes onto the platform's x, its
    /// left–right x onto −y and its anterior–posterior z onto z (up, for a supine patient),
    /// which makes the map a proper rotation (90° about z).
    pub fn default_axes(self) -> [SignedAxis; 3] {
        match self {
            PlaybackFormat::Csv => [SignedAxis::X, SignedAxis::Y, SignedAxis::Z],
            PlaybackFormat::Interact => [SignedAxis::Y, SignedAxis::X.negated(), SignedAxis::Z],
        }
    }

    /// The default origin: a CSV is relative to home already; a patient trace is removed
    /// of its mean pose, so the platform moves about home.
    pub fn default_origin(self) -> Origin {
        match self {
            PlaybackFormat::Csv => Origin::None,
            PlaybackFormat::Interact => Origin::Mean,
        }
    }

    /// (metres, radians) per recorded unit of translation and angle.
    fn units(self) -> (f64, f64) {
        match self {
            PlaybackFormat::Csv => (1.0, 1.0),
            PlaybackFormat::Interact => (1e-3, std::f64::consts::PI / 180.0),
        }
    }
}

/// Which pose of the recording plays as home.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Origin {
    /// The mean translation and the orientation of the mean angles, over the whole file.
    Mean,
    /// The first row's pose.
    First,
    /// The recorded values as they are.
    None,
}

/// A recorded axis, possibly negated: one entry of the axis map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct SignedAxis {
    /// 0, 1, 2 for the recording's x, y, z.
    index: usize,
    negative: bool,
}

impl SignedAxis {
    pub const X: SignedAxis = SignedAxis {
        index: 0,
        negative: false,
    };
    pub const Y: SignedAxis = SignedAxis {
        index: 1,
        negative: false,
    };
    pub const Z: SignedAxis = SignedAxis {
        index: 2,
        negative: false,
    };

    pub const fn negated(self) -> SignedAxis {
        SignedAxis {
            index: self.index,
            negative: !self.negative,
        }
    }
}

impl TryFrom<String> for SignedAxis {
    type Error = String;

    fn try_from(text: String) -> Result<SignedAxis, String> {
        let (negative, name) = match text.strip_prefix('-') {
            Some(rest) => (true, rest),
            None => (false, text.strip_prefix('+').unwrap_or(&text)),
        };
        let index = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => {
                return Err(format!(
                    "`{text}` is not a recorded axis: x, y or z, optionally with a sign (\"-x\")"
                ));
            }
        };
        Ok(SignedAxis { index, negative })
    }
}

impl From<SignedAxis> for String {
    fn from(a: SignedAxis) -> String {
        format!(
            "{}{}",
            if a.negative { "-" } else { "" },
            ["x", "y", "z"][a.index]
        )
    }
}

/// Playback parameters, as written under `[motion.profiles.NAME]` with `kind = "playback"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaybackSpec {
    /// The recording; a relative path is taken from the working directory.
    pub path: String,
    /// How it is written.
    #[serde(default)]
    pub format: PlaybackFormat,
    /// The recorded axis each of the platform's x, y, z follows, e.g. `["y", "-x", "z"]`
    /// (default: [`PlaybackFormat::default_axes`]). Rotations follow the same map.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axes: Option<[SignedAxis; 3]>,
    /// Which pose plays as home (default: [`PlaybackFormat::default_origin`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin: Option<Origin>,
    /// Seconds into the recording (from its first row) that play at t = 0.
    #[serde(default)]
    pub start_s: f64,
}

impl PlaybackSpec {
    /// A playback of `path` in `format` with every default.
    pub fn of(path: &str, format: PlaybackFormat) -> PlaybackSpec {
        PlaybackSpec {
            path: path.to_string(),
            format,
            axes: None,
            origin: None,
            start_s: 0.0,
        }
    }

    pub fn axes(&self) -> [SignedAxis; 3] {
        self.axes.unwrap_or(self.format.default_axes())
    }

    pub fn origin(&self) -> Origin {
        self.origin.unwrap_or(self.format.default_origin())
    }

    pub fn validate(&self) -> Result<(), Issue> {
        if self.path.trim().is_empty() {
            return Err(issue("path", "must name a recording"));
        }
        if !(self.start_s.is_finite() && self.start_s >= 0.0) {
            return Err(issue(
                "start_s",
                format!("must be a finite number ≥ 0, got {}", self.start_s),
            ));
        }
        let axes = self.axes();
        if axes[0].index == axes[1].index
            || axes[1].index == axes[2].index
            || axes[0].index == axes[2].index
        {
            return Err(issue("axes", "must name each of x, y and z once"));
        }
        if axis_matrix(axes).determinant() < 0.0 {
            return Err(issue(
                "axes",
                "is a reflection, not a rotation of the frame: negate one axis",
            ));
        }
        Ok(())
    }
}

/// M with (M·v)ᵢ = ±v[axes[i]]: recorded frame → platform frame.
fn axis_matrix(axes: [SignedAxis; 3]) -> Matrix3<f64> {
    let mut m = Matrix3::zeros();
    for (row, a) in axes.iter().enumerate() {
        m[(row, a.index)] = if a.negative { -1.0 } else { 1.0 };
    }
    m
}

/// A recorded trajectory with its interpolant.
#[derive(Debug, Clone, PartialEq)]
pub struct Playback {
    /// Sample times shifted so the first is 0, s; strictly increasing.
    t_s: Vec<f64>,
    /// The recording's time played at t = 0, s.
    start_s: f64,
    pose: Vec<[f64; 6]>,
    /// dpose/dt at each sample (the PCHIP slopes).
    slope: Vec<[f64; 6]>,
}

impl Playback {
    /// Reads and converts the recording `spec` names (`spec` must be valid).
    pub fn from_spec(spec: &PlaybackSpec) -> Result<Playback, ProfileError> {
        let file = spec.path.clone();
        let f =
            std::fs::File::open(Path::new(&spec.path)).map_err(|e| ProfileError::PlaybackFile {
                file: file.clone(),
                reason: format!("cannot read: {e}"),
            })?;
        Playback::from_reader(&file, spec, std::io::BufReader::new(f))
    }

    /// The converted samples: time from the first row (s) and pose (m, rad).
    pub fn samples(&self) -> impl Iterator<Item = (f64, [f64; 6])> + '_ {
        self.t_s.iter().copied().zip(self.pose.iter().copied())
    }

    /// Reads the recording from `input` as `spec` describes it; `file` names it in errors.
    pub fn from_reader(
        file: &str,
        spec: &PlaybackSpec,
        input: impl BufRead,
    ) -> Result<Playback, ProfileError> {
        let at = |source| ProfileError::Playback {
            file: file.to_string(),
            source,
        };
        let rows = match spec.format {
            PlaybackFormat::Csv => read_rows(input, &HEADER, TimeOrder::Increasing),
            PlaybackFormat::Interact => {
                read_whitespace_rows(input, &INTERACT_COLUMNS, TimeOrder::Increasing)
            }
        }
        .map_err(at)?;
        let columns = match spec.format {
            PlaybackFormat::Csv => &HEADER,
            PlaybackFormat::Interact => &INTERACT_COLUMNS,
        };
        let (metre, radian) = spec.format.units();
        let m = axis_matrix(spec.axes());
        let mut t_s = Vec::with_capacity(rows.len());
        let mut frames = Vec::with_capacity(rows.len());
        for row in &rows {
            let v = row.complete(columns).map_err(at)?;
            t_s.push(v[0]);
            let translation = m * Vector3::new(v[1], v[2], v[3]) * metre;
            let r = Rotation3::from_euler_angles(v[4] * radian, v[5] * radian, v[6] * radian);
            let rotation = m * r.matrix() * m.transpose();
            frames.push((translation, Rotation3::from_matrix_unchecked(rotation)));
        }
        if rows.len() < 2 {
            return Err(ProfileError::PlaybackFile {
                file: file.to_string(),
                reason: "needs at least two data rows to play, found 1".into(),
            });
        }
        let t0 = t_s[0];
        t_s.iter_mut().for_each(|t| *t -= t0);
        let end = t_s[t_s.len() - 1];
        if spec.start_s >= end {
            return Err(ProfileError::PlaybackFile {
                file: file.to_string(),
                reason: format!(
                    "start_s {} s is not before the recording's end, {end} s",
                    spec.start_s
                ),
            });
        }
        let (t_origin, r_origin) = origin_of(spec.origin(), &frames);
        let pose = frames
            .iter()
            .map(|(t, r)| {
                let t = t - t_origin;
                let (roll, pitch, yaw) = (r_origin.inverse() * r).euler_angles();
                [t.x, t.y, t.z, roll, pitch, yaw]
            })
            .collect::<Vec<_>>();
        let slope = pchip_slopes(&t_s, &pose);
        Ok(Playback {
            t_s,
            start_s: spec.start_s,
            pose,
            slope,
        })
    }

    /// The recording's length from its first row to its last, s (whatever `start_s`).
    pub fn recording_s(&self) -> f64 {
        self.t_s[self.t_s.len() - 1]
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// Always false: a playback has at least two samples.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// (value, rate) per axis at `t_s` after the start (holding before it).
    fn evaluate(&self, t_s: f64) -> ([f64; 6], [f64; 6]) {
        if !t_s.is_finite() {
            return ([0.0; 6], [0.0; 6]);
        }
        if t_s <= 0.0 {
            return (self.at_recording(self.start_s).0, [0.0; 6]);
        }
        self.at_recording(self.start_s + t_s)
    }

    /// (value, rate) per axis at `t_s` into the recording.
    fn at_recording(&self, t_s: f64) -> ([f64; 6], [f64; 6]) {
        let last = self.t_s.len() - 1;
        if t_s <= 0.0 {
            return (self.pose[0], [0.0; 6]);
        }
        if t_s >= self.t_s[last] {
            return (self.pose[last], [0.0; 6]);
        }
        let k = self
            .t_s
            .partition_point(|&s| s <= t_s)
            .saturating_sub(1)
            .min(last - 1);
        let h = self.t_s[k + 1] - self.t_s[k];
        let s = (t_s - self.t_s[k]) / h;
        let (s2, s3) = (s * s, s * s * s);
        let (h00, h10, h01, h11) = (
            2.0 * s3 - 3.0 * s2 + 1.0,
            s3 - 2.0 * s2 + s,
            -2.0 * s3 + 3.0 * s2,
            s3 - s2,
        );
        let (d00, d10, d01, d11) = (
            6.0 * s2 - 6.0 * s,
            3.0 * s2 - 4.0 * s + 1.0,
            -6.0 * s2 + 6.0 * s,
            3.0 * s2 - 2.0 * s,
        );
        let (y0, y1, m0, m1) = (
            &self.pose[k],
            &self.pose[k + 1],
            &self.slope[k],
            &self.slope[k + 1],
        );
        (
            std::array::from_fn(|i| h00 * y0[i] + h10 * h * m0[i] + h01 * y1[i] + h11 * h * m1[i]),
            std::array::from_fn(|i| (d00 * y0[i] + d01 * y1[i]) / h + d10 * m0[i] + d11 * m1[i]),
        )
    }
}

/// The origin's translation and rotation over `frames`.
fn origin_of(
    origin: Origin,
    frames: &[(Vector3<f64>, Rotation3<f64>)],
) -> (Vector3<f64>, Rotation3<f64>) {
    match origin {
        Origin::None => (Vector3::zeros(), Rotation3::identity()),
        Origin::First => frames[0],
        Origin::Mean => {
            let n = frames.len() as f64;
            let t = frames.iter().map(|f| f.0).sum::<Vector3<f64>>() / n;
            let a = frames
                .iter()
                .map(|f| {
                    let (r, p, y) = f.1.euler_angles();
                    Vector3::new(r, p, y)
                })
                .sum::<Vector3<f64>>()
                / n;
            (t, Rotation3::from_euler_angles(a.x, a.y, a.z))
        }
    }
}

/// Fritsch–Carlson slopes: zero at local extrema and at both ends, else the weighted
/// harmonic mean of the neighbouring secants (as in SciPy's `PchipInterpolator`).
fn pchip_slopes(t: &[f64], y: &[[f64; 6]]) -> Vec<[f64; 6]> {
    let n = t.len();
    let mut d = vec![[0.0; 6]; n];
    for k in 1..n - 1 {
        let (h0, h1) = (t[k] - t[k - 1], t[k + 1] - t[k]);
        for i in 0..6 {
            let s0 = (y[k][i] - y[k - 1][i]) / h0;
            let s1 = (y[k + 1][i] - y[k][i]) / h1;
            if s0 * s1 > 0.0 {
                let (w1, w2) = (2.0 * h1 + h0, h1 + 2.0 * h0);
                d[k][i] = (w1 + w2) / (w1 / s0 + w2 / s1);
            }
        }
    }
    d
}

impl Profile for Playback {
    fn pose_at(&self, t_s: f64) -> Pose {
        finite_or_home(Pose::from_array(self.evaluate(t_s).0))
    }

    fn twist_at(&self, t_s: f64) -> Twist {
        finite_or_home(Pose::from_array(self.evaluate(t_s).1))
    }

    /// From `start_s` to the last sample.
    fn duration_s(&self) -> Option<f64> {
        Some(self.recording_s() - self.start_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::TableError;

    const CSV: &str = "t,x,y,z,roll,pitch,yaw\n\
        10.0, 0.000, 0, 0.001, 0, 0, 0\n\
        10.5, 0.004, 0, 0.003, 0, 0, 0.01\n\
        11.0, 0.010, 0, 0.002, 0, 0, 0.02\n\
        \n\
        12.0, 0.011, 0, -0.004, 0, 0.1, 0.00\n\
        12.2, 0.011, 0, 0.000, 0, 0.1, -0.01\n";

    fn load(text: &str) -> Result<Playback, ProfileError> {
        Playback::from_reader(
            "rec.csv",
            &PlaybackSpec::of("rec.csv", PlaybackFormat::Csv),
            text.as_bytes(),
        )
    }

    #[test]
    fn passes_through_every_sample_and_holds_at_the_ends() {
        let p = load(CSV).unwrap();
        assert_eq!(p.len(), 5);
        assert!((p.duration_s().unwrap() - 2.2).abs() < 1e-12);
        let expect = [
            (0.0, [0.0, 0.0, 0.001, 0.0, 0.0, 0.0]),
            (0.5, [0.004, 0.0, 0.003, 0.0, 0.0, 0.01]),
            (1.0, [0.010, 0.0, 0.002, 0.0, 0.0, 0.02]),
            (2.0, [0.011, 0.0, -0.004, 0.0, 0.1, 0.0]),
            (2.2, [0.011, 0.0, 0.0, 0.0, 0.1, -0.01]),
        ];
        for (t, pose) in expect {
            let got = p.pose_at(t).to_array();
            for i in 0..6 {
                assert!((got[i] - pose[i]).abs() < 1e-15, "t = {t}, axis {i}");
            }
        }
        assert_eq!(p.pose_at(-3.0).to_array(), expect[0].1);
        assert_eq!(p.pose_at(9.0).to_array(), expect[4].1);
        assert_eq!(p.twist_at(9.0), Pose::ZERO);
        assert_eq!(p.twist_at(-1.0), Pose::ZERO);
    }

    #[test]
    fn smooth_between_samples_without_overshoot() {
        let p = load(CSV).unwrap();
        let (dt, h) = (1e-4, 1e-7);
        let mut previous = p.twist_at(-dt);
        for k in 0..=23_000 {
            let t = k as f64 * dt;
            let v = p.twist_at(t);
            let fd = p.pose_at(t + h).add_scaled(p.pose_at(t - h), -1.0);
            for i in 0..6 {
                let (a, b) = (v.to_array()[i], fd.to_array()[i] / (2.0 * h));
                assert!((a - b).abs() < 1e-5, "t = {t}, axis {i}: {a} vs {b}");
                // C¹: the velocity changes by a bounded amount per step, knots included.
                assert!(
                    (a - previous.to_array()[i]).abs() < 0.01,
                    "velocity step at {t}"
                );
            }
            previous = v;
            // Monotone data (x rises from 0 to 0.011) never leaves the sample range.
            let x = p.pose_at(t).x;
            assert!((-1e-15..=0.011 + 1e-15).contains(&x), "x = {x} at {t}");
        }
    }

    #[test]
    fn bad_csv_errors_keep_their_line_numbers() {
        let msg = |text: &str| load(text).unwrap_err().to_string();
        assert_eq!(
            msg("t,x,y,z,roll,pitch,yaw\n0,0,0,0,0,0,0\n\n0.1,abc,0,0,0,0,0\n"),
            "rec.csv: line 4: column `x`: `abc` is not a number"
        );
        assert_eq!(
            msg("t,x,y,z,roll,pitch,yaw\n0,0,0,0,0,0,0\n0.1,0,,0,0,0,0\n"),
            "rec.csv: line 3: column `y`: value is missing"
        );
        assert_eq!(
            msg("t,x,y,z,roll,pitch,yaw\n0,0,0,0,0,0,0\n0,0,0,0,0,0,0\n"),
            "rec.csv: line 3: t = 0 does not increase (previous 0)"
        );
        assert!(matches!(
            load("t,x,y,z\n0,0,0,0\n"),
            Err(ProfileError::Playback {
                source: TableError::BadHeader { .. },
                ..
            })
        ));
        assert_eq!(
            msg("t,x,y,z,roll,pitch,yaw\n0,0,0,0,0,0,0\n"),
            "rec.csv: needs at least two data rows to play, found 1"
        );
    }

    #[test]
    fn reads_a_file_and_names_a_missing_one() {
        let path =
            std::env::temp_dir().join(format!("intersync-playback-{}.csv", std::process::id()));
        std::fs::write(&path, CSV).unwrap();
        let spec = PlaybackSpec::of(&path.display().to_string(), PlaybackFormat::Csv);
        let p = Playback::from_spec(&spec).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(p, load(CSV).unwrap());
        let err = Playback::from_spec(&PlaybackSpec::of(
            "/nonexistent/rec.csv",
            PlaybackFormat::Csv,
        ))
        .unwrap_err();
        assert!(
            err.to_string()
                .starts_with("/nonexistent/rec.csv: cannot read: "),
            "{err}"
        );
    }

    fn interact(text: &str, spec: &PlaybackSpec) -> Result<Playback, ProfileError> {
        Playback::from_reader("trace.txt", spec, text.as_bytes())
    }

    fn spec_with(origin: Origin) -> PlaybackSpec {
        PlaybackSpec {
            origin: Some(origin),
            ..PlaybackSpec::of("trace.txt", PlaybackFormat::Interact)
        }
    }

    #[test]
    fn interact_rows_map_superior_inferior_onto_x_in_metres_and_radians() {
        let text = "0 1 2 3 0 0 0\n0.2 -1 4 0 0 0 0\n0.4 0 0 0 0 0 0\n";
        let p = interact(text, &spec_with(Origin::None)).unwrap();
        assert_eq!(p.len(), 3);
        let a = p.pose_at(0.0).to_array();
        // platform x = trace y, y = −trace x, z = trace z; mm → m.
        for (got, want) in a.iter().zip([0.002, -0.001, 0.003, 0.0, 0.0, 0.0]) {
            assert!((got - want).abs() < 1e-15, "{a:?}");
        }
        assert!((p.pose_at(0.2).x - 0.004).abs() < 1e-15);
        assert!((p.pose_at(0.2).y - 0.001).abs() < 1e-15);
        // One rotation at a time: about the trace's x (→ −y), y (→ x), z (→ z); deg → rad.
        let one = |rx: f64, ry: f64, rz: f64| {
            let text = format!("0 0 0 0 {rx} {ry} {rz}\n1 0 0 0 0 0 0\n");
            interact(&text, &spec_with(Origin::None))
                .unwrap()
                .pose_at(0.0)
        };
        let d = 10f64.to_radians();
        let near = |p: Pose, want: [f64; 6]| {
            let a = p.to_array();
            assert!(
                a.iter().zip(want).all(|(x, w)| (x - w).abs() < 1e-12),
                "{a:?} vs {want:?}"
            );
        };
        near(one(10.0, 0.0, 0.0), [0.0, 0.0, 0.0, 0.0, -d, 0.0]);
        near(one(0.0, 10.0, 0.0), [0.0, 0.0, 0.0, d, 0.0, 0.0]);
        near(one(0.0, 0.0, 10.0), [0.0, 0.0, 0.0, 0.0, 0.0, d]);
    }

    #[test]
    fn a_six_dof_trace_stays_the_same_rigid_motion() {
        // Any recorded point r moves to R·r + t in the trace's frame; in the platform's frame
        // the same point (M·r) must move to the same place (M·(R·r + t)).
        let text = "0 3 -7 2 4 -9 12\n0.2 0 0 0 0 0 0\n";
        let p = interact(text, &spec_with(Origin::None))
            .unwrap()
            .pose_at(0.0);
        let m = axis_matrix(PlaybackFormat::Interact.default_axes());
        assert!((m.determinant() - 1.0).abs() < 1e-15);
        let r_trace = Rotation3::from_euler_angles(
            4f64.to_radians(),
            (-9f64).to_radians(),
            12f64.to_radians(),
        );
        let t_trace = Vector3::new(0.003, -0.007, 0.002);
        for r in [
            Vector3::new(0.01, 0.0, 0.0),
            Vector3::new(-0.02, 0.03, 0.05),
        ] {
            let want = m * (r_trace * r + t_trace);
            let got = p.rotation() * (m * r) + p.translation();
            assert!((got - want).norm() < 1e-15, "{got} vs {want}");
        }
    }

    #[test]
    fn the_origin_is_the_mean_the_first_or_no_pose() {
        let text = "0 1 2 3 1 0 0\n0.2 1 4 3 3 0 0\n0.4 1 6 3 2 0 0\n";
        assert_eq!(
            PlaybackSpec::of("f", PlaybackFormat::Interact).origin(),
            Origin::Mean
        );
        assert_eq!(
            PlaybackSpec::of("f", PlaybackFormat::Csv).origin(),
            Origin::None
        );
        let mean = interact(
            text,
            &PlaybackSpec::of("trace.txt", PlaybackFormat::Interact),
        )
        .unwrap();
        let at = |p: &Playback, t: f64| p.pose_at(t).to_array();
        let sum: Vec<f64> = (0..6)
            .map(|i| [0.0, 0.2, 0.4].iter().map(|&t| at(&mean, t)[i]).sum())
            .collect();
        assert!(sum.iter().all(|s| s.abs() < 1e-15), "mean removed: {sum:?}");
        assert!((at(&mean, 0.0)[0] + 0.002).abs() < 1e-15);
        // rx 1° below its mean: about the trace's x, the platform's −y, so pitch +1°.
        assert!((at(&mean, 0.0)[4] - 1f64.to_radians()).abs() < 1e-12);
        let first = interact(text, &spec_with(Origin::First)).unwrap();
        assert!(at(&first, 0.0).iter().all(|v| v.abs() < 1e-15));
        assert!((at(&first, 0.4)[0] - 0.004).abs() < 1e-15);
        assert!((at(&first, 0.4)[4] + 1f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn start_s_plays_from_inside_the_recording() {
        let text = "0 0 0 0 0 0 0\n1 0 5 0 0 0 0\n2 0 10 0 0 0 0\n3 0 8 0 0 0 0\n";
        let whole = interact(text, &spec_with(Origin::None)).unwrap();
        let late = interact(
            text,
            &PlaybackSpec {
                start_s: 1.0,
                ..spec_with(Origin::None)
            },
        )
        .unwrap();
        assert_eq!(whole.duration_s(), Some(3.0));
        assert_eq!(late.duration_s(), Some(2.0));
        assert_eq!(late.recording_s(), 3.0);
        for t in [0.0, 0.3, 1.0, 1.7, 2.0] {
            assert_eq!(late.pose_at(t), whole.pose_at(t + 1.0), "t = {t}");
            if t > 0.0 {
                assert_eq!(late.twist_at(t), whole.twist_at(t + 1.0), "t = {t}");
            }
        }
        // At and before t = 0 it holds still, so the start ramp joins without a step.
        assert_eq!(late.twist_at(0.0), Pose::ZERO);
        assert_eq!(late.pose_at(-1.0), whole.pose_at(1.0));
        assert_eq!(late.twist_at(-1.0), Pose::ZERO);
        let past = PlaybackSpec {
            start_s: 3.0,
            ..spec_with(Origin::None)
        };
        assert_eq!(
            interact(text, &past).unwrap_err().to_string(),
            "trace.txt: start_s 3 s is not before the recording's end, 3 s"
        );
    }

    #[test]
    fn bad_interact_rows_name_the_file_and_line() {
        let msg = |text: &str| {
            interact(
                text,
                &PlaybackSpec::of("trace.txt", PlaybackFormat::Interact),
            )
            .unwrap_err()
            .to_string()
        };
        assert_eq!(
            msg("0 0 0 0 0 0 0\n0.2 0 0 0 0 0\n"),
            "trace.txt: line 2: expected 7 fields, found 6"
        );
        assert_eq!(
            msg("0 0 0 0 0 0 0\n\n0.2 0 0 x 0 0 0\n"),
            "trace.txt: line 3: column `z`: `x` is not a number"
        );
        assert_eq!(
            msg("0 0 0 0 0 0 0\n0.2 0 0 0 0 inf 0\n"),
            "trace.txt: line 2: column `ry`: value is not finite"
        );
        assert_eq!(
            msg("0 0 0 0 0 0 0\n0.2 0 0 0 0 0 0\n0.2 0 0 0 0 0 0\n"),
            "trace.txt: line 3: t = 0.2 does not increase (previous 0.2)"
        );
        assert_eq!(
            msg("t x y z rx ry rz\n0 0 0 0 0 0 0\n"),
            "trace.txt: line 1: column `t`: `t` is not a number"
        );
        assert_eq!(msg(""), "trace.txt: no data rows after the header");
    }

    #[test]
    fn axis_maps_must_be_rotations() {
        let spec = |axes: [&str; 3]| -> Result<PlaybackSpec, String> {
            let axes = axes.map(|a| SignedAxis::try_from(a.to_string()));
            let axes = [axes[0].clone()?, axes[1].clone()?, axes[2].clone()?];
            Ok(PlaybackSpec {
                axes: Some(axes),
                ..PlaybackSpec::of("f", PlaybackFormat::Interact)
            })
        };
        assert_eq!(spec(["y", "-x", "z"]).unwrap().validate(), Ok(()));
        assert_eq!(spec(["+x", "-y", "-z"]).unwrap().validate(), Ok(()));
        assert_eq!(
            spec(["y", "x", "z"]).unwrap().validate().unwrap_err(),
            issue(
                "axes",
                "is a reflection, not a rotation of the frame: negate one axis"
            )
        );
        assert_eq!(
            spec(["y", "y", "z"]).unwrap().validate().unwrap_err().0,
            "axes"
        );
        assert!(
            spec(["y", "w", "z"])
                .unwrap_err()
                .contains("`w` is not a recorded axis")
        );
        assert_eq!(String::from(SignedAxis::X.negated()), "-x");
        let late = PlaybackSpec {
            start_s: -1.0,
            ..PlaybackSpec::of("f", PlaybackFormat::Csv)
        };
        assert_eq!(late.validate().unwrap_err().0, "start_s");
    }
}
