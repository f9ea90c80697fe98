//! The estimator's output: a fixed-size `Copy` snapshot, safe to publish through a seqlock to a
//! real-time thread, and its JSON report for the CLI.
//!
//! Owns the meaning of every output field and the lock state. Nothing downstream should act
//! on an estimate whose state is not [`LockState::Locked`].

use super::config::MAX_EXTREMA;
use super::fit::FitFailure;
use super::model::{Extremum, ExtremumKind, MotionModel};
use crate::rt::clock::ns_to_s;
use crate::vision::AXIS_NAMES;
use serde::Serialize;

/// Lock state of the estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LockState {
    /// No usable model yet.
    Acquiring,
    /// The model passes every lock test: predictions may be acted on.
    Locked,
    /// Was locked, and now the marker is missing too long, the residual is too large or the
    /// model failed.
    Lost,
    /// The marker is not moving (see `estimator::still`): act at any time, no offset.
    Still,
}

/// Which model produced the outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelSource {
    None,
    /// The batch fit over the window (stationary motion).
    Batch,
    /// The phase tracker on the batch shape (quasi-periodic motion, before the ensemble has
    /// enough data).
    Tracker,
    /// The ensemble of local fits of the batch shape (quasi-periodic motion).
    Ensemble,
}

/// Per-axis fundamental: `offset + amplitude · sin(2π·frequency·(t − t_ns) + phase)` plus
/// harmonics. Standard errors come from the Fisher information at the actual sample times.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AxisEstimate {
    /// The axis had enough valid samples to be fitted.
    pub observed: bool,
    pub amplitude: f64,
    pub amplitude_std: f64,
    /// The shared frequency (one motion), Hz.
    pub frequency_hz: f64,
    /// Standard error the frequency would have from this axis alone, Hz.
    pub frequency_std_hz: f64,
    /// Phase of the fundamental at the estimate's `t_ns`, rad in (−π, π].
    pub phase_rad: f64,
    pub phase_std_rad: f64,
    pub offset: f64,
    pub offset_std: f64,
    /// Weighted residual RMS of the batch fit.
    pub residual_rms: f64,
    /// White-noise level from successive residual differences.
    pub noise_std: f64,
}

impl AxisEstimate {
    pub(super) const EMPTY: AxisEstimate = AxisEstimate {
        observed: false,
        amplitude: 0.0,
        amplitude_std: 0.0,
        frequency_hz: 0.0,
        frequency_std_hz: 0.0,
        phase_rad: 0.0,
        phase_std_rad: 0.0,
        offset: 0.0,
        offset_std: 0.0,
        residual_rms: 0.0,
        noise_std: 0.0,
    };
}

/// The newest observation pushed into the estimator, as the camera captured it: for checking
/// the prediction against the measurement just before an action (the scheduler's gate).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatestObservation {
    /// Capture time, ns CLOCK_MONOTONIC (not the arrival time: the camera latency is behind it).
    pub t_ns: u64,
    /// x, y, z (m), roll, pitch, yaw (rad); an axis whose `valid` bit is clear holds 0.
    pub pose: [f64; 6],
    /// Bit `a` set: axis `a` was measured.
    pub valid: u8,
}

/// The snapshot returned by `Estimator::update`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    /// Time of the update this snapshot describes (phases refer to it), ns CLOCK_MONOTONIC.
    pub t_ns: u64,
    pub state: LockState,
    pub source: ModelSource,
    /// Shared frequency, Hz, and its standard error.
    pub frequency_hz: f64,
    pub frequency_std_hz: f64,
    /// The translation axis nearest `dominant_direction` (its largest component); a rotation
    /// axis only when no translation is observed.
    pub dominant_axis: usize,
    /// Unit vector (x, y, z; arm/base frame) along which the target point moves most over the
    /// window, m; the extrema are those of the target point along it. Zero when no
    /// translation is observed.
    pub dominant_direction: [f64; 3],
    /// Unit weights of the dominant channel over (x, y, z, roll, pitch, yaw).
    pub dominant_weights: [f64; 6],
    pub axes: [AxisEstimate; 6],
    /// The next `extrema_count` extrema of the dominant channel (first `extrema_len` valid).
    pub extrema: [Extremum; MAX_EXTREMA],
    pub extrema_len: usize,
    /// RMS of residual / expected noise over about the last period (≈ 1 when the model fits).
    pub normalized_residual: f64,
    /// Residual variance / white-noise variance of the last batch fit on the dominant channel
    /// (≈ 1 for stationary motion, large for quasi-periodic motion).
    pub whiteness_ratio: f64,
    /// Samples in the window and their span, s.
    pub samples: usize,
    pub span_s: f64,
    /// Refits done, of which cold (periodogram) ones, and failed ones.
    pub refits: u64,
    pub cold_refits: u64,
    pub fit_failures: u64,
    pub last_fit_failure: Option<FitFailure>,
    /// Gauss–Newton/IRLS iterations of the last successful refit.
    pub last_fit_iterations: usize,
    /// Observations lost because the window was full.
    pub window_overwritten: u64,
    /// The newest observation pushed (set by `Estimator::push`), `None` before the first.
    pub latest: Option<LatestObservation>,
    #[serde(skip)]
    pub(super) model: Option<MotionModel>,
}

impl Estimate {
    pub(super) const EMPTY: Estimate = Estimate {
        t_ns: 0,
        state: LockState::Acquiring,
        source: ModelSource::None,
        frequency_hz: 0.0,
        frequency_std_hz: 0.0,
        dominant_axis: 0,
        dominant_weights: [0.0; 6],
        dominant_direction: [0.0; 3],
        axes: [AxisEstimate::EMPTY; 6],
        extrema: [Extremum::EMPTY; MAX_EXTREMA],
        extrema_len: 0,
        normalized_residual: 0.0,
        whiteness_ratio: 0.0,
        samples: 0,
        span_s: 0.0,
        refits: 0,
        cold_refits: 0,
        fit_failures: 0,
        last_fit_failure: None,
        last_fit_iterations: 0,
        window_overwritten: 0,
        latest: None,
        model: None,
    };

    /// Predicted marker pose at `t_ns` (for full synchronisation); `None` without a model.
    pub fn predict(&self, t_ns: u64) -> Option<[f64; 6]> {
        self.model.map(|m| m.predict(t_ns))
    }

    /// The valid extrema.
    pub fn extrema(&self) -> &[Extremum] {
        &self.extrema[..self.extrema_len]
    }

    /// The JSON report printed by `intersync estimate` (times in seconds).
    pub fn report(&self) -> EstimateReport {
        let axis = |a: usize| {
            let e = &self.axes[a];
            e.observed.then_some(AxisReport {
                amplitude: e.amplitude,
                amplitude_std: e.amplitude_std,
                frequency_hz: e.frequency_hz,
                phase_rad: e.phase_rad,
                phase_std_rad: e.phase_std_rad,
                offset: e.offset,
                offset_std: e.offset_std,
                residual_rms: e.residual_rms,
            })
        };
        EstimateReport {
            t: ns_to_s(self.t_ns),
            state: self.state,
            source: self.source,
            dominant_axis: AXIS_NAMES[self.dominant_axis.min(5)],
            dominant_direction: self.dominant_direction,
            frequency_hz: self.frequency_hz,
            frequency_std_hz: self.frequency_std_hz,
            normalized_residual: self.normalized_residual,
            samples: self.samples,
            span_s: self.span_s,
            axes: AxesReport {
                x: axis(0),
                y: axis(1),
                z: axis(2),
                roll: axis(3),
                pitch: axis(4),
                yaw: axis(5),
            },
            extrema: self
                .extrema()
                .iter()
                .map(|e| ExtremumReport {
                    t: ns_to_s(e.t_ns),
                    kind: e.kind,
                    position: e.position,
                    std_s: e.t_std_s,
                    window: [ns_to_s(e.window_ns[0]), ns_to_s(e.window_ns[1])],
                })
                .collect(),
        }
    }
}

/// CLI report of one axis.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AxisReport {
    pub amplitude: f64,
    pub amplitude_std: f64,
    pub frequency_hz: f64,
    pub phase_rad: f64,
    pub phase_std_rad: f64,
    pub offset: f64,
    pub offset_std: f64,
    pub residual_rms: f64,
}

/// CLI report of the axes; unobserved axes are omitted.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AxesReport {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub x: Option<AxisReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y: Option<AxisReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub z: Option<AxisReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub roll: Option<AxisReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pitch: Option<AxisReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub yaw: Option<AxisReport>,
}

/// CLI report of one extremum (times in seconds).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExtremumReport {
    pub t: f64,
    pub kind: ExtremumKind,
    pub position: f64,
    pub std_s: f64,
    pub window: [f64; 2],
}

/// The JSON object printed by `intersync estimate`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EstimateReport {
    pub t: f64,
    pub state: LockState,
    pub source: ModelSource,
    pub dominant_axis: &'static str,
    pub dominant_direction: [f64; 3],
    pub frequency_hz: f64,
    pub frequency_std_hz: f64,
    pub normalized_residual: f64,
    /// Samples in the window and their span, s.
    pub samples: usize,
    pub span_s: f64,
    pub axes: AxesReport,
    pub extrema: Vec<ExtremumReport>,
}
