//! Stillness: a marker that has not moved enough to need synchronising.
//!
//! A motion whose peak-to-peak excursion is within the low-velocity tolerance δ stays inside
//! its own low-velocity window the whole cycle, so every instant is as good as an extremum; with no
//! motion at all there is no sinusoid to fit and the estimator would never lock. Over the last
//! `still.span_s` of samples, the translation's variance is measured per axis and the white
//! camera noise (from successive differences, as the fit's noise estimate) is taken out; the
//! remainder, as the amplitude of a sinusoid with that variance, must not exceed
//! `still.max_amplitude_m`. A window holding a non-finite or overflowing sample is never
//! still (every comparison is written so that NaN fails it).

use serde::{Deserialize, Serialize};

use super::window::SampleWindow;
use crate::rt::clock::s_to_ns;

/// When the marker counts as still (`[estimator.still]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StillConfig {
    /// Largest amplitude (m) of a motion treated as no motion: 1 mm, so that the whole
    /// excursion fits the embedded default's 2 mm `extremum_tolerance_m`.
    pub max_amplitude_m: f64,
    /// The marker must have been still this long, s.
    pub span_s: f64,
}

impl Default for StillConfig {
    fn default() -> Self {
        StillConfig {
            max_amplitude_m: 0.001,
            span_s: 10.0,
        }
    }
}

/// Fewest valid samples per axis over the span for a verdict.
const MIN_SAMPLES: usize = 30;

/// Whether the window's last `cfg.span_s` of translation samples show no motion, and if so
/// where the marker rests: the mean pose over the last `cfg.span_s` (an axis without
/// samples in it, 0), or `None` when the marker is not still. The mean of the span, not of the
/// whole window, so a slow drift moves it.
pub(super) fn rest_pose(window: &SampleWindow, cfg: &StillConfig) -> Option<[f64; 6]> {
    let (Some(oldest), Some(newest)) = (window.oldest_t(), window.newest_t()) else {
        return None;
    };
    let span_ns = s_to_ns(cfg.span_s);
    if newest.saturating_sub(oldest) < span_ns {
        return None;
    }
    let from = newest - span_ns;
    // One pass over the span (found by bisection: the rest of the window is older), every
    // axis's sums in sample order.
    let (mut n, mut sum, mut sum2) = ([0usize; 6], [0.0f64; 6], [0.0f64; 6]);
    let (mut diffs, mut diff2, mut last) = ([0usize; 6], [0.0f64; 6], [None::<f64>; 6]);
    for i in window.first_at_or_after(from)..window.len() {
        let (_, y, valid) = window.get(i);
        for axis in 0..6 {
            if valid & (1u8 << axis) == 0 {
                continue;
            }
            let v = y[axis];
            n[axis] += 1;
            sum[axis] += v;
            sum2[axis] += v * v;
            if axis < 3 {
                if let Some(prev) = last[axis] {
                    diffs[axis] += 1;
                    diff2[axis] += (v - prev) * (v - prev);
                }
                last[axis] = Some(v);
            }
        }
    }
    let mut signal_var = 0.0;
    let mut rest = [0.0; 6];
    for axis in 0..6 {
        if axis >= 3 {
            // Rotations do not decide stillness; they only place the rest pose.
            if n[axis] > 0 {
                rest[axis] = sum[axis] / n[axis] as f64;
            }
            continue;
        }
        if n[axis] < MIN_SAMPLES {
            return None;
        }
        let mean = sum[axis] / n[axis] as f64;
        let var = sum2[axis] / n[axis] as f64 - mean * mean;
        let noise_var = diff2[axis] / (2.0 * diffs[axis] as f64);
        // A huge or non-finite sample makes these inf or NaN (inf − inf): never still.
        if !(var.is_finite() && noise_var.is_finite()) {
            return None;
        }
        signal_var += var - noise_var;
        rest[axis] = mean;
    }
    // A sinusoid of amplitude A has variance A²/2. Written so that NaN fails (a negative
    // excess, noise above the measured variance, passes as no motion).
    (2.0 * signal_var <= cfg.max_amplitude_m * cfg.max_amplitude_m
        && rest.iter().all(|v| v.is_finite()))
    .then_some(rest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::montecarlo::gaussian;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn window(amplitude_m: f64, noise_m: f64, seconds: f64) -> SampleWindow {
        let mut w = SampleWindow::new(2048);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = (seconds * 15.0) as u64;
        for k in 0..n {
            let t = k as f64 / 15.0;
            let x = amplitude_m * (std::f64::consts::TAU * 0.2 * t).sin();
            let y = [
                x + noise_m * gaussian(&mut rng),
                noise_m * gaussian(&mut rng),
                -0.1 + noise_m * gaussian(&mut rng),
                0.0,
                0.0,
                0.0,
            ];
            w.push(1_000_000_000 + s_to_ns(t), y, 0b111);
        }
        w
    }

    #[test]
    fn no_motion_under_camera_noise_is_still_and_real_motion_is_not() {
        let cfg = StillConfig::default();
        let rest = rest_pose(&window(0.0, 0.001, 20.0), &cfg).expect("still");
        // It rests where it is: z at −0.1 m, the rest at 0, to within the noise of the mean.
        for (axis, want) in [0.0, 0.0, -0.1, 0.0, 0.0, 0.0].iter().enumerate() {
            assert!((rest[axis] - want).abs() < 3e-4, "axis {axis}: {rest:?}");
        }
        assert!(rest_pose(&window(0.0003, 0.001, 20.0), &cfg).is_some());
        assert!(rest_pose(&window(0.0025, 0.001, 20.0), &cfg).is_none());
        assert!(rest_pose(&window(0.005, 0.0, 20.0), &cfg).is_none());
    }

    #[test]
    fn a_verdict_needs_the_whole_span() {
        let cfg = StillConfig::default();
        assert!(rest_pose(&window(0.0, 0.001, 9.0), &cfg).is_none());
        assert!(rest_pose(&SampleWindow::new(8), &cfg).is_none());
    }

    #[test]
    fn a_huge_or_non_finite_sample_is_never_still() {
        let cfg = StillConfig::default();
        for bad in [1e300, -1e300, 1e160, f64::INFINITY, f64::NAN] {
            let mut w = window(0.0, 0.001, 20.0);
            let t = w.newest_t().unwrap() + 66_000_000;
            w.push(t, [bad, 0.0, -0.1, 0.0, 0.0, 0.0], 0b111);
            assert!(rest_pose(&w, &cfg).is_none(), "{bad}");
        }
    }
}
