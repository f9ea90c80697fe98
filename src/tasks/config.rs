//! The `[tasks]` configuration section: the cutting line and the debridement layout.
//!
//! Positions are the tool tip in the arm's base frame, m; tissue points are where the point
//! is when the motion sits at its mean. Validation returns the key path relative to the
//! section and the reason.

use crate::validate::within;
use serde::{Deserialize, Serialize};

/// Most inclusions a debridement may list.
pub const MAX_INCLUSIONS: usize = 256;

/// Pattern cutting: a straight line cut in increments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CuttingConfig {
    /// Start of the line on the tissue, m.
    pub start_m: [f64; 3],
    /// Direction of the line (normalised on use; must not be zero).
    pub direction: [f64; 3],
    /// Line length, m (the paper: 50 mm).
    pub length_m: f64,
    /// Advance per cut, m.
    pub increment_m: f64,
    pub jaw_open_rad: f64,
    pub jaw_closed_rad: f64,
    /// A cut this far (m) from the line means the scissors left the gauze: the trial fails.
    pub disengage_m: f64,
}

impl Default for CuttingConfig {
    fn default() -> Self {
        CuttingConfig {
            start_m: [0.0, -0.025, -0.1],
            direction: [0.0, 1.0, 0.0],
            length_m: 0.05,
            increment_m: 0.0025,
            jaw_open_rad: 0.6,
            jaw_closed_rad: 0.0,
            disengage_m: 0.01,
        }
    }
}

/// Debridement: grasp each inclusion, lift it and drop it at a fixed place.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DebridementConfig {
    /// Inclusion positions on the tissue, m.
    pub inclusions_m: Vec<[f64; 3]>,
    /// Most grasp attempts in all (the paper: 20 for 10 inclusions).
    pub max_attempts: u32,
    /// Lift after a grasp, m, straight up (+z).
    pub lift_m: f64,
    /// Drop-off point, m (fixed, off the tissue).
    pub drop_m: [f64; 3],
    pub jaw_open_rad: f64,
    pub jaw_closed_rad: f64,
}

impl Default for DebridementConfig {
    fn default() -> Self {
        // Ten inclusions on a 5 × 2 grid, 10 mm apart, around (0, 0, −0.1).
        let inclusions_m = (0..10)
            .map(|i| {
                [
                    -0.005 + 0.01 * (i / 5) as f64,
                    -0.02 + 0.01 * (i % 5) as f64,
                    -0.1,
                ]
            })
            .collect();
        DebridementConfig {
            inclusions_m,
            max_attempts: 20,
            lift_m: 0.02,
            drop_m: [0.04, 0.0, -0.08],
            jaw_open_rad: 0.6,
            jaw_closed_rad: 0.0,
        }
    }
}

/// The `[tasks]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct TasksConfig {
    pub cutting: CuttingConfig,
    pub debridement: DebridementConfig,
}

fn finite3(key: &str, v: &[f64; 3]) -> Result<(), (String, String)> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err((key.to_string(), format!("{v:?} is not finite")))
    }
}

fn jaw(prefix: &str, open: f64, closed: f64) -> Result<(), (String, String)> {
    within(&format!("{prefix}.jaw_open_rad"), open, -1.6, 1.6)?;
    within(&format!("{prefix}.jaw_closed_rad"), closed, -1.6, 1.6)?;
    if open <= closed {
        return Err((
            format!("{prefix}.jaw_open_rad"),
            format!("{open} must be above jaw_closed_rad ({closed})"),
        ));
    }
    Ok(())
}

impl CuttingConfig {
    /// The unit direction of the line (`None` when it is zero or not finite).
    pub fn unit_direction(&self) -> Option<[f64; 3]> {
        let d = self.direction;
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        (n.is_finite() && n > 1e-12).then(|| [d[0] / n, d[1] / n, d[2] / n])
    }

    /// The line's midpoint, m: the task's centre, about which the simulated tissue turns
    /// (a direction that cannot be normalised is refused by `validate`; y is the fallback).
    pub fn centre(&self) -> [f64; 3] {
        let d = self.unit_direction().unwrap_or([0.0, 1.0, 0.0]);
        std::array::from_fn(|i| self.start_m[i] + 0.5 * self.length_m * d[i])
    }

    /// Check every key; on failure return (key path relative to `[tasks]`, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        finite3("cutting.start_m", &self.start_m)?;
        if self.unit_direction().is_none() {
            return Err((
                "cutting.direction".into(),
                format!("{:?} must be a finite, non-zero vector", self.direction),
            ));
        }
        within("cutting.length_m", self.length_m, 1e-4, 1.0)?;
        within("cutting.increment_m", self.increment_m, 1e-4, self.length_m)?;
        if self.length_m / self.increment_m > 10_000.0 {
            return Err((
                "cutting.increment_m".into(),
                "more than 10000 increments".into(),
            ));
        }
        within("cutting.disengage_m", self.disengage_m, 1e-4, 1.0)?;
        jaw("cutting", self.jaw_open_rad, self.jaw_closed_rad)
    }
}

impl DebridementConfig {
    /// The centroid of the inclusions, m: the task's centre, about which the simulated tissue
    /// turns (the origin for an empty layout, which `validate` refuses).
    pub fn centre(&self) -> [f64; 3] {
        let n = self.inclusions_m.len().max(1) as f64;
        std::array::from_fn(|i| self.inclusions_m.iter().map(|p| p[i]).sum::<f64>() / n)
    }

    /// Check every key; on failure return (key path relative to `[tasks]`, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let n = self.inclusions_m.len();
        if n == 0 || n > MAX_INCLUSIONS {
            return Err((
                "debridement.inclusions_m".into(),
                format!("{n} inclusions: must be 1..={MAX_INCLUSIONS}"),
            ));
        }
        for (i, p) in self.inclusions_m.iter().enumerate() {
            finite3(&format!("debridement.inclusions_m[{i}]"), p)?;
        }
        if !(1..=10_000).contains(&self.max_attempts) {
            return Err((
                "debridement.max_attempts".into(),
                format!("{} is outside [1, 10000]", self.max_attempts),
            ));
        }
        within("debridement.lift_m", self.lift_m, 0.0, 0.2)?;
        finite3("debridement.drop_m", &self.drop_m)?;
        jaw("debridement", self.jaw_open_rad, self.jaw_closed_rad)
    }
}

impl TasksConfig {
    /// Check every key; on failure return (key path relative to `[tasks]`, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        self.cutting.validate()?;
        self.debridement.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_errors_name_the_key() {
        assert_eq!(TasksConfig::default().validate(), Ok(()));
        assert_eq!(DebridementConfig::default().inclusions_m.len(), 10);
        let mut c = TasksConfig::default();
        c.cutting.direction = [0.0; 3];
        assert_eq!(c.validate().unwrap_err().0, "cutting.direction");
        let mut c = TasksConfig::default();
        c.debridement.inclusions_m[3][1] = f64::INFINITY;
        assert_eq!(c.validate().unwrap_err().0, "debridement.inclusions_m[3]");
        let mut c = TasksConfig::default();
        c.cutting.jaw_closed_rad = 1.0;
        assert_eq!(c.validate().unwrap_err().0, "cutting.jaw_open_rad");
        assert!(toml::from_str::<TasksConfig>("[cutting]\nlenght_m = 0.1\n").is_err());
        let c: TasksConfig = toml::from_str("[debridement]\nmax_attempts = 5\n").unwrap();
        assert_eq!(c.debridement.max_attempts, 5);
    }
}
