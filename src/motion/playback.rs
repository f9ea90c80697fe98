//! Playback of a recorded pose trajectory: a CSV `t,x,y,z,roll,pitch,yaw` (seconds, metres,
//! radians, relative to home) read with [`crate::table`], so every error keeps its line.
//!
//! Between samples the pose follows a monotone piecewise-cubic Hermite interpolant (PCHIP,
//! Fritsch–Carlson): C¹, through every sample, and never overshooting the samples. The
//! first row plays at t = 0; before it and after the last row the pose holds, and the end
//! slopes are zero so the hold joins without a velocity step.

use std::io::BufRead;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::error::{Issue, issue};
use super::{Profile, ProfileError, finite_or_home};
use crate::kinematics::{Pose, Twist};
use crate::table::{TimeOrder, read_rows};

/// The required header, in column order.
pub const HEADER: [&str; 7] = ["t", "x", "y", "z", "roll", "pitch", "yaw"];

/// Playback parameters, as written under `[motion.profiles.NAME]` with `kind = "playback"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaybackSpec {
    /// The CSV file; a relative path is taken from the working directory.
    pub path: String,
}

impl PlaybackSpec {
    pub fn validate(&self) -> Result<(), Issue> {
        if self.path.trim().is_empty() {
            return Err(issue("path", "must name a CSV file"));
        }
        Ok(())
    }
}

/// A recorded trajectory with its interpolant.
#[derive(Debug, Clone, PartialEq)]
pub struct Playback {
    /// Sample times shifted so the first is 0, s; strictly increasing.
    t_s: Vec<f64>,
    pose: Vec<[f64; 6]>,
    /// dpose/dt at each sample (the PCHIP slopes).
    slope: Vec<[f64; 6]>,
}

impl Playback {
    /// Reads `path`.
    pub fn from_file(path: &Path) -> Result<Playback, ProfileError> {
        let file = path.display().to_string();
        let f = std::fs::File::open(path).map_err(|e| ProfileError::PlaybackFile {
            file: file.clone(),
            reason: format!("cannot read: {e}"),
        })?;
        Playback::from_reader(&file, std::io::BufReader::new(f))
    }

    /// Reads CSV text from `input`; `file` names it in errors.
    pub fn from_reader(file: &str, input: impl BufRead) -> Result<Playback, ProfileError> {
        let at = |source| ProfileError::Playback {
            file: file.to_string(),
            source,
        };
        let rows = read_rows(input, &HEADER, TimeOrder::Increasing).map_err(at)?;
        let mut t_s = Vec::with_capacity(rows.len());
        let mut pose = Vec::with_capacity(rows.len());
        for row in &rows {
            let v = row.complete(&HEADER).map_err(at)?;
            t_s.push(v[0]);
            pose.push([v[1], v[2], v[3], v[4], v[5], v[6]]);
        }
        if rows.len() < 2 {
            return Err(ProfileError::PlaybackFile {
                file: file.to_string(),
                reason: "needs at least two data rows to play, found 1".into(),
            });
        }
        let t0 = t_s[0];
        t_s.iter_mut().for_each(|t| *t -= t0);
        let slope = pchip_slopes(&t_s, &pose);
        Ok(Playback { t_s, pose, slope })
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// Always false: a playback has at least two samples.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// (value, rate) per axis at `t_s`.
    fn evaluate(&self, t_s: f64) -> ([f64; 6], [f64; 6]) {
        let last = self.t_s.len() - 1;
        if !t_s.is_finite() {
            return ([0.0; 6], [0.0; 6]);
        }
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

    /// From the first to the last sample.
    fn duration_s(&self) -> Option<f64> {
        self.t_s.last().copied()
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
        Playback::from_reader("rec.csv", text.as_bytes())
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
        let p = Playback::from_file(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(p, load(CSV).unwrap());
        let err = Playback::from_file(Path::new("/nonexistent/rec.csv")).unwrap_err();
        assert!(
            err.to_string()
                .starts_with("/nonexistent/rec.csv: cannot read: "),
            "{err}"
        );
    }
}
