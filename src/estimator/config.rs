//! The `[estimator]` configuration section: window, band, fit and tracker parameters, lock
//! thresholds and extremum output.
//!
//! Owns the keys, their units, their defaults and their validation, which returns the key
//! path relative to the section and the reason.

use super::still::StillConfig;
use crate::rt::clock::s_to_ns;
use crate::validate::within;
use serde::{Deserialize, Serialize};

/// Most extra harmonics the model may carry beyond the fundamental.
pub const MAX_HARMONICS: usize = 4;
/// Most extrema an [`Estimate`](super::Estimate) can hold.
pub const MAX_EXTREMA: usize = 8;
/// Largest |component| of `target_offset_m` accepted, m (a target beyond 1 m from the marker
/// is a registration error, not anatomy).
pub const MAX_TARGET_OFFSET_M: f64 = 1.0;
/// Largest sample buffer (`window_s · max_rate_hz`) accepted.
pub const MAX_SAMPLES: usize = 1 << 20;

/// How the dominant motion channel is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DominantMethod {
    /// The translation axis (x, y or z) along which the target point moves most, in metres.
    LargestAmplitude,
    /// The principal direction of the target point's displacement over the window, in metres:
    /// the extrema are those of the target point projected on it.
    PrincipalDirection,
}

/// When the phase tracker, rather than the batch fit, produces the outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackingMode {
    /// The tracker takes over when the batch residual is not white (von Neumann ratio above
    /// `whiteness_ratio`): the motion is quasi-periodic.
    Auto,
    /// Always report the tracker once it is initialised.
    Always,
    /// Never: report the batch fit only (a plain fixed-window fit).
    Off,
}

/// Thresholds deciding `Locked`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LockConfig {
    /// The samples must span at least this many periods of the fitted frequency.
    pub min_cycles: f64,
    /// Dominant amplitude divided by its standard error must reach this.
    pub min_amplitude_snr: f64,
    /// The batch fit's frequency standard error divided by the frequency must stay below this
    /// (the tracker's instantaneous frequency wanders by `cycle_variability` by design).
    pub max_relative_frequency_std: f64,
    /// RMS of the normalised residual (residual / noise) must stay below this.
    pub max_normalized_residual: f64,
    /// The ensemble's recent RMS error half a period ahead, over the channel's fundamental
    /// amplitude, must stay below this: motion with no rhythm predicts badly and must not lock.
    pub max_prediction_error: f64,
}

impl Default for LockConfig {
    fn default() -> Self {
        LockConfig {
            min_cycles: 2.0,
            min_amplitude_snr: 10.0,
            max_relative_frequency_std: 0.05,
            max_normalized_residual: 3.0,
            max_prediction_error: 0.8,
        }
    }
}

/// Estimator configuration. Every key has a default; unknown keys are an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Sliding window length, s.
    pub window_s: f64,
    /// Highest observation rate the sample buffer is sized for, Hz (buffer = window × rate;
    /// beyond it the oldest samples are overwritten and counted).
    pub max_rate_hz: f64,
    /// Frequency band searched by the periodogram and allowed for the fit, Hz.
    pub band_hz: [f64; 2],
    /// Periodogram grid step is 1 / (oversampling · span); at least 5.
    pub periodogram_oversampling: f64,
    /// Time between batch refits, s.
    pub refit_period_s: f64,
    /// Extra harmonics beyond the fundamental (0 = pure sine), at most 4.
    pub harmonics: usize,
    /// Huber threshold in robust standard deviations (IRLS).
    pub huber_k: f64,
    /// Iteration limit of the frequency (Gauss–Newton) and IRLS loop.
    pub max_iterations: usize,
    /// When the tracker drives the outputs.
    pub tracking: TrackingMode,
    /// Von Neumann ratio (residual variance / successive-difference variance) above which the
    /// batch residual counts as not white.
    pub whiteness_ratio: f64,
    /// Expected cycle-to-cycle relative variability of period, amplitude and offset; sets the
    /// tracker's process noise.
    pub cycle_variability: f64,
    /// Lock thresholds.
    pub lock: LockConfig,
    /// When the marker counts as still (no motion to synchronise with).
    pub still: StillConfig,
    /// The state becomes `Lost` when the dominant channel has not been observed for this long, s.
    pub missing_timeout_s: f64,
    /// δ: half-height of an extremum's low-velocity window, in the dominant channel's unit
    /// (metres for a translation).
    pub extremum_tolerance_m: f64,
    /// K: how many upcoming extrema to predict, 1..=8.
    pub extrema_count: usize,
    /// How the dominant channel is chosen.
    pub dominant: DominantMethod,
    /// r: the target point's offset from the marker frame, m, in the marker frame. The target
    /// moves as p(t) = T(t) + R(t)·r (T, R: the marker pose).
    pub target_offset_m: [f64; 3],
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            window_s: 60.0,
            max_rate_hz: 60.0,
            band_hz: [0.05, 2.0],
            periodogram_oversampling: 8.0,
            refit_period_s: 1.0,
            harmonics: 1,
            huber_k: 1.5,
            max_iterations: 12,
            tracking: TrackingMode::Auto,
            whiteness_ratio: 1.25,
            cycle_variability: 0.07,
            lock: LockConfig::default(),
            still: StillConfig::default(),
            missing_timeout_s: 0.5,
            extremum_tolerance_m: 0.001,
            extrema_count: 4,
            dominant: DominantMethod::PrincipalDirection,
            target_offset_m: [0.0; 3],
        }
    }
}

fn positive(key: &str, v: f64) -> Result<(), (String, String)> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err((key.to_string(), format!("{v} must be a finite number > 0")))
    }
}

impl EstimatorConfig {
    /// Check every key; on failure return (key path relative to the section, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        within("window_s", self.window_s, 1.0, 3600.0)?;
        within(
            "still.max_amplitude_m",
            self.still.max_amplitude_m,
            0.0,
            0.1,
        )?;
        within("still.span_s", self.still.span_s, 1.0, self.window_s)?;
        within("max_rate_hz", self.max_rate_hz, 1.0, 10_000.0)?;
        if self.capacity() > MAX_SAMPLES {
            return Err((
                "max_rate_hz".into(),
                format!(
                    "window_s × max_rate_hz = {} samples exceeds {MAX_SAMPLES}",
                    self.capacity()
                ),
            ));
        }
        let [lo, hi] = self.band_hz;
        positive("band_hz[0]", lo)?;
        positive("band_hz[1]", hi)?;
        if lo >= hi {
            return Err((
                "band_hz".into(),
                format!("lower edge {lo} Hz is not below upper edge {hi} Hz"),
            ));
        }
        if lo * self.window_s < 1.0 {
            return Err((
                "band_hz[0]".into(),
                format!(
                    "{lo} Hz is below 1 / window_s = {} Hz: not one cycle fits the window",
                    1.0 / self.window_s
                ),
            ));
        }
        if hi > self.max_rate_hz / 2.0 {
            return Err((
                "band_hz[1]".into(),
                format!(
                    "{hi} Hz is above half of max_rate_hz ({} Hz)",
                    self.max_rate_hz / 2.0
                ),
            ));
        }
        within(
            "periodogram_oversampling",
            self.periodogram_oversampling,
            5.0,
            100.0,
        )?;
        within("refit_period_s", self.refit_period_s, 0.001, self.window_s)?;
        if self.harmonics > MAX_HARMONICS {
            return Err((
                "harmonics".into(),
                format!("{} is above {MAX_HARMONICS}", self.harmonics),
            ));
        }
        within("huber_k", self.huber_k, 0.5, 100.0)?;
        if !(2..=100).contains(&self.max_iterations) {
            return Err((
                "max_iterations".into(),
                format!("{} is outside 2..=100", self.max_iterations),
            ));
        }
        within("whiteness_ratio", self.whiteness_ratio, 1.0, 1000.0)?;
        within("cycle_variability", self.cycle_variability, 0.0, 0.5)?;
        positive("lock.min_cycles", self.lock.min_cycles)?;
        positive("lock.min_amplitude_snr", self.lock.min_amplitude_snr)?;
        positive(
            "lock.max_relative_frequency_std",
            self.lock.max_relative_frequency_std,
        )?;
        positive(
            "lock.max_normalized_residual",
            self.lock.max_normalized_residual,
        )?;
        positive("lock.max_prediction_error", self.lock.max_prediction_error)?;
        positive("missing_timeout_s", self.missing_timeout_s)?;
        positive("extremum_tolerance_m", self.extremum_tolerance_m)?;
        for (i, &r) in self.target_offset_m.iter().enumerate() {
            within(
                &format!("target_offset_m[{i}]"),
                r,
                -MAX_TARGET_OFFSET_M,
                MAX_TARGET_OFFSET_M,
            )?;
        }
        if !(1..=MAX_EXTREMA).contains(&self.extrema_count) {
            return Err((
                "extrema_count".into(),
                format!("{} is outside 1..={MAX_EXTREMA}", self.extrema_count),
            ));
        }
        Ok(())
    }

    /// Sample buffer capacity.
    pub fn capacity(&self) -> usize {
        (self.window_s * self.max_rate_hz).ceil().max(16.0) as usize
    }

    /// Window length in ns.
    pub fn window_ns(&self) -> u64 {
        s_to_ns(self.window_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        assert_eq!(EstimatorConfig::default().validate(), Ok(()));
        assert_eq!(EstimatorConfig::default().capacity(), 3600);
    }

    #[test]
    fn parses_partial_and_rejects_unknown_keys() {
        let c: EstimatorConfig = serde_json::from_str(
            r#"{"window_s": 30, "lock": {"min_cycles": 3}, "dominant": "principal_direction"}"#,
        )
        .unwrap();
        assert_eq!((c.window_s, c.lock.min_cycles, c.harmonics), (30.0, 3.0, 1));
        assert_eq!(c.dominant, DominantMethod::PrincipalDirection);
        assert!(serde_json::from_str::<EstimatorConfig>(r#"{"windows": 3}"#).is_err());
        assert!(serde_json::from_str::<EstimatorConfig>(r#"{"lock": {"snr": 3}}"#).is_err());
    }

    #[test]
    fn bad_values_name_their_key() {
        let key = |c: EstimatorConfig| c.validate().unwrap_err().0;
        let d = EstimatorConfig::default;
        assert_eq!(
            key(EstimatorConfig {
                window_s: f64::NAN,
                ..d()
            }),
            "window_s"
        );
        assert_eq!(
            key(EstimatorConfig {
                band_hz: [1.0, 0.5],
                ..d()
            }),
            "band_hz"
        );
        assert_eq!(
            key(EstimatorConfig {
                band_hz: [0.01, 1.0],
                ..d()
            }),
            "band_hz[0]"
        );
        assert_eq!(
            key(EstimatorConfig {
                band_hz: [0.1, 40.0],
                ..d()
            }),
            "band_hz[1]"
        );
        assert_eq!(
            key(EstimatorConfig {
                harmonics: 5,
                ..d()
            }),
            "harmonics"
        );
        assert_eq!(
            key(EstimatorConfig {
                extrema_count: 9,
                ..d()
            }),
            "extrema_count"
        );
        assert_eq!(
            key(EstimatorConfig {
                periodogram_oversampling: 2.0,
                ..d()
            }),
            "periodogram_oversampling"
        );
        assert_eq!(
            key(EstimatorConfig {
                max_rate_hz: 10_000.0,
                window_s: 3600.0,
                ..d()
            }),
            "max_rate_hz"
        );
        assert_eq!(
            key(EstimatorConfig {
                target_offset_m: [0.0, f64::NAN, 0.0],
                ..d()
            }),
            "target_offset_m[1]"
        );
        assert_eq!(
            key(EstimatorConfig {
                target_offset_m: [0.0, 0.0, -2.0],
                ..d()
            }),
            "target_offset_m[2]"
        );
        let mut c = d();
        c.lock.max_normalized_residual = -1.0;
        assert_eq!(key(c), "lock.max_normalized_residual");
    }
}
