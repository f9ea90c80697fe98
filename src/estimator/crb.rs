//! Cramér–Rao bounds of the offset + sine model at the actual sample times.
//!
//! Owns the reference against which the estimator is judged: for
//! `y_k = c + A sin(ω t_k + φ) + ε_k`, ε white Gaussian with standard deviation σ, the Fisher
//! information is `(1/σ²) Σ_k g_k g_kᵀ` with `g_k = [1, sin ψ_k, A t_k cos ψ_k, A cos ψ_k]`
//! over (c, A, ω, φ). Its inverse bounds the frequency variance, and propagating it through
//! `t_e = (π/2 + mπ − φ)/ω` bounds the time of the next extremum. Times are re-centred on
//! their mean internally for conditioning. Pure, no allocation.

use super::model::ExtremumKind;
use nalgebra::{Matrix4, Vector4};
use serde::Serialize;
use std::f64::consts::{FRAC_PI_2, PI, TAU};
use thiserror::Error;

/// `offset + amplitude · sin(2π · frequency_hz · t + phase_rad)`, t in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SineModel {
    pub offset: f64,
    pub amplitude: f64,
    pub frequency_hz: f64,
    pub phase_rad: f64,
}

impl SineModel {
    pub fn eval(&self, t: f64) -> f64 {
        self.offset + self.amplitude * (TAU * self.frequency_hz * t + self.phase_rad).sin()
    }
}

/// The bounds (as standard deviations).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Crb {
    pub frequency_std_hz: f64,
    /// The first extremum strictly after `after_s`.
    pub extremum_t_s: f64,
    pub extremum_kind: ExtremumKind,
    pub extremum_std_s: f64,
}

/// Why no bound could be computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum CrbError {
    #[error("need at least 4 sample times, got {0}")]
    TooFewSamples(usize),
    #[error(
        "model or noise is not finite and positive (amplitude, frequency and sigma must be > 0)"
    )]
    BadModel,
    #[error("the Fisher information is singular at these sample times")]
    Singular,
}

/// Bounds for `model` observed at `times_s` with noise `sigma`; the extremum is the first
/// after `after_s`.
pub fn crb(times_s: &[f64], model: &SineModel, sigma: f64, after_s: f64) -> Result<Crb, CrbError> {
    let n = times_s.len();
    if n < 4 {
        return Err(CrbError::TooFewSamples(n));
    }
    let ok = |v: f64| v.is_finite() && v > 0.0;
    if !(ok(model.amplitude)
        && ok(model.frequency_hz)
        && ok(sigma)
        && model.phase_rad.is_finite()
        && after_s.is_finite())
    {
        return Err(CrbError::BadModel);
    }
    let tc = times_s.iter().sum::<f64>() / n as f64;
    let w = TAU * model.frequency_hz;
    let a = model.amplitude;
    let phi_c = model.phase_rad + w * tc;
    let mut fim = Matrix4::<f64>::zeros();
    for &t in times_s {
        let tr = t - tc;
        let (s, c) = (w * tr + phi_c).sin_cos();
        let g = Vector4::new(1.0, s, a * tr * c, a * c);
        fim += g * g.transpose();
    }
    fim /= sigma * sigma;
    let cov = fim.try_inverse().ok_or(CrbError::Singular)?;
    if !(cov[(2, 2)] > 0.0) {
        return Err(CrbError::Singular);
    }
    // Extrema where ψ = ω (t − tc) + φ_c = π/2 + mπ; m even → maximum.
    let psi_after = w * (after_s - tc) + phi_c;
    let m = ((psi_after - FRAC_PI_2) / PI).floor() + 1.0;
    let te = tc + (FRAC_PI_2 + m * PI - phi_c) / w;
    let kind = if (m as i64).rem_euclid(2) == 0 {
        ExtremumKind::Max
    } else {
        ExtremumKind::Min
    };
    let grad = [-(te - tc) / w, -1.0 / w]; // over (ω, φ_c)
    let var_t = grad[0] * grad[0] * cov[(2, 2)]
        + 2.0 * grad[0] * grad[1] * cov[(2, 3)]
        + grad[1] * grad[1] * cov[(3, 3)];
    Ok(Crb {
        frequency_std_hz: cov[(2, 2)].sqrt() / TAU,
        extremum_t_s: te,
        extremum_kind: kind,
        extremum_std_s: var_t.max(0.0).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_closed_form_for_uniform_sampling() {
        // Uniform sampling: var(ω) ≈ 24 σ² / (A² N T²) (Rife & Boorstyn).
        let (fs, dur) = (15.0, 60.0);
        let n = (fs * dur) as usize;
        let times: Vec<f64> = (0..n).map(|k| k as f64 / fs).collect();
        let m = SineModel {
            offset: 0.1,
            amplitude: 0.025,
            frequency_hz: 0.2,
            phase_rad: 0.3,
        };
        let c = crb(&times, &m, 0.001, dur).unwrap();
        let t = n as f64 / fs;
        let closed = (24.0 * 1e-6 / (0.025f64.powi(2) * n as f64 * t * t)).sqrt() / TAU;
        assert!(
            (c.frequency_std_hz / closed - 1.0).abs() < 0.02,
            "{} vs {closed}",
            c.frequency_std_hz
        );
        // The reference case of the design brief: ≈ 1.7e-5 Hz and a few ms.
        assert!((c.frequency_std_hz - 1.7e-5).abs() < 0.1e-5);
        assert!(
            c.extremum_std_s > 1e-3 && c.extremum_std_s < 6e-3,
            "{}",
            c.extremum_std_s
        );
        assert!(c.extremum_t_s > dur && c.extremum_t_s <= dur + 2.5 + 1e-9);
        // The predicted extremum is one: |derivative| vanishes there.
        let d = m.amplitude * (TAU * 0.2 * c.extremum_t_s + 0.3).cos();
        assert!(d.abs() < 1e-12);
        let v = m.eval(c.extremum_t_s) - m.offset;
        assert_eq!(
            c.extremum_kind,
            if v > 0.0 {
                ExtremumKind::Max
            } else {
                ExtremumKind::Min
            }
        );
    }

    #[test]
    fn rejects_bad_input() {
        let m = SineModel {
            offset: 0.0,
            amplitude: 1.0,
            frequency_hz: 1.0,
            phase_rad: 0.0,
        };
        assert_eq!(
            crb(&[0.0, 1.0], &m, 1.0, 0.0),
            Err(CrbError::TooFewSamples(2))
        );
        assert_eq!(
            crb(&[0.0, 1.0, 2.0, 3.0], &m, 0.0, 0.0),
            Err(CrbError::BadModel)
        );
        assert_eq!(crb(&[0.0; 8], &m, 1.0, 0.0), Err(CrbError::Singular));
    }
}
