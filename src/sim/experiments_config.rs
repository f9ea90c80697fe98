//! The simulator's `[experiments]` section: every setup number of the paper's experiments
//! (amplitudes, frequencies, trial counts, latency spreads, the time limit), with the
//! paper's values as defaults.
//!
//! The task itself (line, increments, inclusions, attempt budget) stays in the firmware's
//! `[tasks]` and the arm in the simulator's `[arm]`; this section only says what each
//! experiment varies. Validation
//! returns the key path relative to the section and the reason.

use crate::validate::{Issue, positive_up_to, within};
use serde::{Deserialize, Serialize};

/// Most trials per condition.
pub const MAX_TRIALS: u32 = 1000;
/// Most values in one list (frequencies, spreads, motions).
const MAX_CONDITIONS: usize = 100;
/// Largest motion amplitude accepted, m.
const MAX_AMPLITUDE_M: f64 = 0.1;
/// Largest motion frequency accepted, Hz.
const MAX_FREQUENCY_HZ: f64 = 5.0;

/// Table I: cutting under lateral motion, each of the three modes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CuttingExperiment {
    /// Trials per mode (the paper: 4).
    pub trials: u32,
    /// Amplitude of the sine on x (lateral to the default cut line), m (the paper: 25 mm).
    pub amplitude_m: f64,
    /// The paper: 0.2 Hz.
    pub frequency_hz: f64,
}

impl Default for CuttingExperiment {
    fn default() -> Self {
        CuttingExperiment {
            trials: 4,
            amplitude_m: 0.025,
            frequency_hz: 0.2,
        }
    }
}

/// The frequency figure: intermittent cutting at one amplitude over a range of frequencies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrequencySweepExperiment {
    /// Trials per frequency (the paper: one point per trial).
    pub trials: u32,
    /// The paper: 5 mm.
    pub amplitude_m: f64,
    /// Frequencies, Hz; 0 means no motion.
    pub frequencies_hz: Vec<f64>,
}

impl Default for FrequencySweepExperiment {
    fn default() -> Self {
        FrequencySweepExperiment {
            trials: 3,
            amplitude_m: 0.005,
            frequencies_hz: vec![0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35],
        }
    }
}

/// A motion of the multi-axis table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum MultiAxisMotion {
    /// The platform holds still.
    #[serde(rename = "none")]
    None,
    /// `amplitude_m` on x alone.
    #[serde(rename = "x")]
    X,
    /// `amplitude_m` as the norm of equal, in-phase x, y and z amplitudes.
    #[serde(rename = "3d")]
    ThreeD,
    /// `3d` plus `rotation_rad` as the norm of equal, in-phase roll, pitch and yaw amplitudes.
    #[serde(rename = "6d")]
    SixD,
}

impl MultiAxisMotion {
    /// The name used in the config, the JSON and the tables.
    pub fn name(self) -> &'static str {
        match self {
            MultiAxisMotion::None => "none",
            MultiAxisMotion::X => "x",
            MultiAxisMotion::ThreeD => "3d",
            MultiAxisMotion::SixD => "6d",
        }
    }

    /// The paper's row label.
    pub fn label(self) -> &'static str {
        match self {
            MultiAxisMotion::None => "No Motion",
            MultiAxisMotion::X => "X Only",
            MultiAxisMotion::ThreeD => "3D Translation",
            MultiAxisMotion::SixD => "6D Trans. and Rot.",
        }
    }
}

/// The multi-axis table: intermittent cutting under motions in more degrees of freedom.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MultiAxisExperiment {
    /// Trials per motion (the paper: 5).
    pub trials: u32,
    pub motions: Vec<MultiAxisMotion>,
    /// Translation amplitude (norm), m (the paper: 25 mm).
    pub amplitude_m: f64,
    /// Rotation amplitude (norm) of `6d`, rad (the paper: 15°).
    pub rotation_rad: f64,
    /// The paper: 0.2 Hz, every axis in phase.
    pub frequency_hz: f64,
}

impl Default for MultiAxisExperiment {
    fn default() -> Self {
        MultiAxisExperiment {
            trials: 5,
            motions: vec![
                MultiAxisMotion::None,
                MultiAxisMotion::X,
                MultiAxisMotion::ThreeD,
                MultiAxisMotion::SixD,
            ],
            amplitude_m: 0.025,
            rotation_rad: 15f64.to_radians(),
            frequency_hz: 0.2,
        }
    }
}

/// The debridement table: no synchronisation against intermittent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DebridementExperiment {
    /// Trials per mode (the paper: 10).
    pub trials: u32,
    /// Amplitude of the sine on x, m (the paper: 12.5 mm along one axis).
    pub amplitude_m: f64,
    /// The paper: 0.5 Hz.
    pub frequency_hz: f64,
}

impl Default for DebridementExperiment {
    fn default() -> Self {
        DebridementExperiment {
            trials: 10,
            amplitude_m: 0.0125,
            frequency_hz: 0.5,
        }
    }
}

/// Full against intermittent as the arm's command latency varies more: a uniform latency
/// of fixed mean and growing spread, on both the move and the servo path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LatencyExperiment {
    /// Trials per mode and spread.
    pub trials: u32,
    /// Amplitude of the sine on x, m (default: Table I's 25 mm).
    pub amplitude_m: f64,
    /// Default: Table I's 0.2 Hz.
    pub frequency_hz: f64,
    /// Mean command latency, s (default: that of the simulated arm's default, 0.338 s).
    pub mean_s: f64,
    /// Width of the uniform latency, s (max − min; each at most 2 × `mean_s`). The paper's
    /// arm: 0.576 s.
    pub spreads_s: Vec<f64>,
}

impl Default for LatencyExperiment {
    fn default() -> Self {
        LatencyExperiment {
            trials: 4,
            amplitude_m: 0.025,
            frequency_hz: 0.2,
            mean_s: 0.338,
            spreads_s: vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.576, 0.676],
        }
    }
}

/// `sim patient`: cutting over every trace of a directory, each of the three modes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PatientExperiment {
    /// Trials per trace and mode.
    pub trials: u32,
}

impl Default for PatientExperiment {
    fn default() -> Self {
        PatientExperiment { trials: 3 }
    }
}

/// Least time a trial on a recording starts before the recording's end, s.
pub const MIN_RECORDING_TAIL_S: f64 = 60.0;

/// The simulator's `[experiments]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentsConfig {
    /// Simulated seconds after which an unfinished trial is stopped (the paper's slowest
    /// trials took about 210 s).
    pub time_limit_s: f64,
    /// On a recording (`--motion`, `sim patient`), each trial starts at a seeded offset at
    /// least this long before the recording's end (≥ 60 s), and stops when the recording
    /// ends if it has not finished by then.
    pub recording_tail_s: f64,
    pub cutting: CuttingExperiment,
    pub frequency_sweep: FrequencySweepExperiment,
    pub multi_axis: MultiAxisExperiment,
    pub debridement: DebridementExperiment,
    pub latency: LatencyExperiment,
    pub patient: PatientExperiment,
}

impl Default for ExperimentsConfig {
    fn default() -> Self {
        ExperimentsConfig {
            time_limit_s: 400.0,
            recording_tail_s: 120.0,
            cutting: CuttingExperiment::default(),
            frequency_sweep: FrequencySweepExperiment::default(),
            multi_axis: MultiAxisExperiment::default(),
            debridement: DebridementExperiment::default(),
            latency: LatencyExperiment::default(),
            patient: PatientExperiment::default(),
        }
    }
}

fn trials(key: &str, n: u32) -> Result<(), Issue> {
    if (1..=MAX_TRIALS).contains(&n) {
        Ok(())
    } else {
        Err((key.to_string(), format!("{n} is outside [1, {MAX_TRIALS}]")))
    }
}

fn list_length(key: &str, n: usize) -> Result<(), Issue> {
    if (1..=MAX_CONDITIONS).contains(&n) {
        Ok(())
    } else {
        Err((
            key.to_string(),
            format!("{n} values: must be 1..={MAX_CONDITIONS}"),
        ))
    }
}

/// A sine's amplitude and frequency under `prefix`.
fn sine(prefix: &str, amplitude_m: f64, frequency_hz: f64) -> Result<(), Issue> {
    positive_up_to(
        &format!("{prefix}.amplitude_m"),
        amplitude_m,
        MAX_AMPLITUDE_M,
    )?;
    positive_up_to(
        &format!("{prefix}.frequency_hz"),
        frequency_hz,
        MAX_FREQUENCY_HZ,
    )
}

impl ExperimentsConfig {
    /// Check every key; on failure return (key path relative to `[experiments]`, reason).
    pub fn validate(&self) -> Result<(), Issue> {
        positive_up_to("time_limit_s", self.time_limit_s, 86_400.0)?;
        within(
            "recording_tail_s",
            self.recording_tail_s,
            MIN_RECORDING_TAIL_S,
            86_400.0,
        )?;
        trials("patient.trials", self.patient.trials)?;

        let c = &self.cutting;
        trials("cutting.trials", c.trials)?;
        sine("cutting", c.amplitude_m, c.frequency_hz)?;

        let f = &self.frequency_sweep;
        trials("frequency_sweep.trials", f.trials)?;
        positive_up_to(
            "frequency_sweep.amplitude_m",
            f.amplitude_m,
            MAX_AMPLITUDE_M,
        )?;
        list_length("frequency_sweep.frequencies_hz", f.frequencies_hz.len())?;
        for (i, &hz) in f.frequencies_hz.iter().enumerate() {
            within(
                &format!("frequency_sweep.frequencies_hz[{i}]"),
                hz,
                0.0,
                MAX_FREQUENCY_HZ,
            )?;
        }

        let m = &self.multi_axis;
        trials("multi_axis.trials", m.trials)?;
        list_length("multi_axis.motions", m.motions.len())?;
        for (i, motion) in m.motions.iter().enumerate() {
            if m.motions[..i].contains(motion) {
                return Err((
                    format!("multi_axis.motions[{i}]"),
                    format!("`{}` is listed twice", motion.name()),
                ));
            }
        }
        sine("multi_axis", m.amplitude_m, m.frequency_hz)?;
        within("multi_axis.rotation_rad", m.rotation_rad, 0.0, 0.8)?;

        let d = &self.debridement;
        trials("debridement.trials", d.trials)?;
        sine("debridement", d.amplitude_m, d.frequency_hz)?;

        let l = &self.latency;
        trials("latency.trials", l.trials)?;
        sine("latency", l.amplitude_m, l.frequency_hz)?;
        positive_up_to("latency.mean_s", l.mean_s, 10.0)?;
        list_length("latency.spreads_s", l.spreads_s.len())?;
        for (i, &s) in l.spreads_s.iter().enumerate() {
            within(&format!("latency.spreads_s[{i}]"), s, 0.0, 2.0 * l.mean_s)
                .map_err(|(k, r)| (k, format!("{r} (the latency may not go below 0)")))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_and_validate() {
        let c = ExperimentsConfig::default();
        assert_eq!(c.validate(), Ok(()));
        assert_eq!(c.cutting.trials, 4);
        assert_eq!(c.multi_axis.trials, 5);
        assert_eq!(c.debridement.trials, 10);
        assert_eq!(c.frequency_sweep.frequencies_hz.len(), 8);
        assert_eq!(c.frequency_sweep.frequencies_hz[7], 0.35);
        assert!(c.latency.spreads_s.contains(&0.576));
    }

    #[test]
    fn errors_name_the_key() {
        let key = |edit: fn(&mut ExperimentsConfig)| {
            let mut c = ExperimentsConfig::default();
            edit(&mut c);
            c.validate().unwrap_err().0
        };
        assert_eq!(key(|c| c.time_limit_s = 0.0), "time_limit_s");
        assert_eq!(key(|c| c.recording_tail_s = 59.0), "recording_tail_s");
        assert_eq!(key(|c| c.patient.trials = 0), "patient.trials");
        assert_eq!(key(|c| c.cutting.trials = 0), "cutting.trials");
        assert_eq!(
            key(|c| c.cutting.frequency_hz = f64::NAN),
            "cutting.frequency_hz"
        );
        assert_eq!(
            key(|c| c.frequency_sweep.frequencies_hz[2] = -0.1),
            "frequency_sweep.frequencies_hz[2]"
        );
        assert_eq!(
            key(|c| c.multi_axis.motions.push(MultiAxisMotion::X)),
            "multi_axis.motions[4]"
        );
        assert_eq!(
            key(|c| c.latency.spreads_s[1] = 0.7),
            "latency.spreads_s[1]"
        );
        assert_eq!(
            key(|c| c.frequency_sweep.frequencies_hz.clear()),
            "frequency_sweep.frequencies_hz"
        );
    }

    #[test]
    fn parses_partial_sections_and_rejects_unknown_keys() {
        let c: ExperimentsConfig =
            toml::from_str("[multi_axis]\nmotions = [\"x\", \"6d\"]\n").unwrap();
        assert_eq!(
            c.multi_axis.motions,
            [MultiAxisMotion::X, MultiAxisMotion::SixD]
        );
        assert_eq!(c.cutting, CuttingExperiment::default());
        assert!(toml::from_str::<ExperimentsConfig>("[cutting]\ntrails = 2\n").is_err());
        assert!(toml::from_str::<ExperimentsConfig>("[multi_axis]\nmotions = [\"2d\"]\n").is_err());
    }
}
