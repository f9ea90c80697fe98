//! Seeded Monte-Carlo benchmarks of the estimator against synthetic camera data.
//!
//! Owns the synthetic camera (frame rate, timestamp jitter, dropped frames, Gaussian noise)
//! and two trial runners whose reports `intersync bench estimator` prints:
//! (a) a stationary sinusoid, comparing the frequency and next-extremum timing RMSE with the
//! Cramér–Rao bound at each trial's actual sample times; (b) quasi-periodic Lujan breathing
//! `z0 − b·cos^{2n}(πt/τ − φ)` whose period and depth vary cycle to cycle, comparing the
//! next-extremum timing error of the estimator (tracker) with a plain sinusoid fit over a fixed
//! window. Pure and deterministic for a given seed; the observation times the camera reports
//! are exact (jitter moves the capture instants, it does not corrupt the stamps).

use super::config::{EstimatorConfig, TrackingMode};
use super::crb::{SineModel, crb};
use super::model::ExtremumKind;
use super::{ConfigError, Estimator, LockState};
use crate::rt::clock::{ns_to_s, s_to_ns};
use crate::vision::{ALL_AXES_VALID, Observation};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Start of synthetic time, so that nanosecond stamps are far from zero.
const T_BASE_S: f64 = 1000.0;

/// The synthetic camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Camera {
    pub fps: f64,
    /// Capture instants move uniformly within ± this, s.
    pub jitter_s: f64,
    /// Fraction of frames dropped at random.
    pub drop_fraction: f64,
    /// Gaussian noise standard deviation on every observed axis (m or rad).
    pub noise: f64,
    /// Observed axes (validity bits).
    pub axes: u8,
}

impl Camera {
    /// 15 fps, ±2 ms jitter, 10 % dropped frames, 1 mm noise, all six axes.
    pub const REFERENCE: Camera = Camera {
        fps: 15.0,
        jitter_s: 0.002,
        drop_fraction: 0.1,
        noise: 0.001,
        axes: ALL_AXES_VALID,
    };

    /// Frames over `[t0_s, t0_s + duration_s)` of the motion `truth(t)`, appended to `out`.
    pub fn observe(
        &self,
        rng: &mut ChaCha8Rng,
        t0_s: f64,
        duration_s: f64,
        truth: &dyn Fn(f64) -> [f64; 6],
        out: &mut Vec<Observation>,
    ) {
        let frames = (duration_s * self.fps).floor() as u64;
        for k in 0..frames {
            let jitter = self.jitter_s * (2.0 * rng.random::<f64>() - 1.0);
            let t = t0_s + k as f64 / self.fps + jitter;
            if rng.random::<f64>() < self.drop_fraction {
                continue;
            }
            let clean = truth(t);
            let mut pose = [0.0; 6];
            for a in 0..6 {
                if self.axes & (1 << a) != 0 {
                    pose[a] = clean[a] + self.noise * gaussian(rng);
                }
            }
            out.push(Observation {
                seq: k,
                t_ns: s_to_ns(t),
                pose,
                valid: self.axes,
                quality: 1.0,
            });
        }
    }
}

/// Standard normal deviate (`rand_distr`'s ziggurat `StandardNormal`).
pub fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

fn trial_rng(seed: u64, trial: u32) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ (u64::from(trial) + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
    }
}

/// Case (a): a stationary sinusoid on one axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StationaryScenario {
    pub camera: Camera,
    pub amplitude: f64,
    pub frequency_hz: f64,
    pub duration_s: f64,
    /// The moving axis (0..6).
    pub axis: usize,
}

impl StationaryScenario {
    /// A = 25 mm, σ = 1 mm, 15 fps, 60 s, 0.2 Hz on z.
    pub const REFERENCE: StationaryScenario = StationaryScenario {
        camera: Camera::REFERENCE,
        amplitude: 0.025,
        frequency_hz: 0.2,
        duration_s: 60.0,
        axis: 2,
    };
}

/// Result of case (a). Ratios are RMSE / √(mean CRB variance); 1 is efficient.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StationaryReport {
    pub scenario: StationaryScenario,
    pub trials: u32,
    pub seed: u64,
    /// Trials that ended Locked with an extremum (the others are failures).
    pub locked_trials: u32,
    pub frequency_rmse_hz: f64,
    pub frequency_crb_std_hz: f64,
    pub frequency_ratio: f64,
    /// RMS of the estimator's own frequency standard error (calibration).
    pub frequency_reported_std_hz: f64,
    pub extremum_rmse_s: f64,
    pub extremum_crb_std_s: f64,
    pub extremum_ratio: f64,
    pub extremum_reported_std_s: f64,
}

/// Time of the `kind` extremum of `offset + A sin(ωt + φ)` nearest to `t`.
fn nearest_sine_extremum(omega: f64, phase: f64, kind: ExtremumKind, t: f64) -> f64 {
    let base = if kind == ExtremumKind::Max {
        FRAC_PI_2
    } else {
        -FRAC_PI_2
    };
    let m = ((omega * t + phase - base) / TAU).round();
    (base + TAU * m - phase) / omega
}

/// Run case (a) with `cfg` (window ≥ the scenario duration) for `trials` seeded trials.
pub fn run_stationary(
    s: &StationaryScenario,
    cfg: &EstimatorConfig,
    trials: u32,
    seed: u64,
) -> Result<StationaryReport, ConfigError> {
    let mut est = Estimator::new(cfg.clone())?;
    let mut obs = Vec::new();
    let mut times = Vec::new();
    let (mut ef, mut et, mut cf, mut ct, mut rf, mut rt) =
        (vec![], vec![], 0.0, 0.0, vec![], vec![]);
    let omega = TAU * s.frequency_hz;
    for trial in 0..trials {
        let mut rng = trial_rng(seed, trial);
        let phase = TAU * rng.random::<f64>();
        let truth = |t: f64| {
            let mut p = [0.0; 6];
            p[s.axis] = s.amplitude * (omega * t + phase).sin();
            p
        };
        obs.clear();
        s.camera
            .observe(&mut rng, T_BASE_S, s.duration_s, &truth, &mut obs);
        let Some(last) = obs.last().map(|o| o.t_ns) else {
            continue;
        };
        est = Estimator::new(est.config().clone())?;
        for o in &obs {
            // Synthetic stamps are increasing and finite by construction.
            let _ = est.push(o);
        }
        let e = *est.refit_now(last);
        let Some(x) = e.extrema().first() else {
            continue;
        };
        if e.state != LockState::Locked {
            continue;
        }
        times.clear();
        times.extend(obs.iter().map(|o| ns_to_s(o.t_ns)));
        let model = SineModel {
            offset: 0.0,
            amplitude: s.amplitude,
            frequency_hz: s.frequency_hz,
            phase_rad: phase,
        };
        let Ok(bound) = crb(&times, &model, s.camera.noise, ns_to_s(last)) else {
            continue;
        };
        let t_pred = ns_to_s(x.t_ns);
        let t_true = nearest_sine_extremum(omega, phase, x.kind, t_pred);
        ef.push(e.frequency_hz - s.frequency_hz);
        et.push(t_pred - t_true);
        rf.push(e.frequency_std_hz);
        rt.push(x.t_std_s);
        cf += bound.frequency_std_hz.powi(2);
        ct += bound.extremum_std_s.powi(2);
    }
    let n = ef.len().max(1) as f64;
    let (cf, ct) = ((cf / n).sqrt(), (ct / n).sqrt());
    let (frmse, trmse) = (rms(&ef), rms(&et));
    Ok(StationaryReport {
        scenario: *s,
        trials,
        seed,
        locked_trials: ef.len() as u32,
        frequency_rmse_hz: frmse,
        frequency_crb_std_hz: cf,
        frequency_ratio: if cf > 0.0 { frmse / cf } else { 0.0 },
        frequency_reported_std_hz: rms(&rf),
        extremum_rmse_s: trmse,
        extremum_crb_std_s: ct,
        extremum_ratio: if ct > 0.0 { trmse / ct } else { 0.0 },
        extremum_reported_std_s: rms(&rt),
    })
}

/// Case (b): Lujan breathing on z with cycle-to-cycle variability.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BreathingScenario {
    pub camera: Camera,
    /// Mean period τ, s.
    pub period_s: f64,
    /// Mean depth b, m.
    pub depth: f64,
    /// Exponent n of cos^{2n}.
    pub n: i32,
    /// Relative standard deviation of each cycle's period and depth (clipped at ±3).
    pub variability: f64,
    /// Data before the first prediction, s.
    pub warmup_s: f64,
    /// Prediction span after the warm-up, s.
    pub duration_s: f64,
    /// Mean time between predictions, s (each instant is jittered by up to half of it).
    pub predict_every_s: f64,
}

impl BreathingScenario {
    /// 4 s period, 10 mm depth, n = 2, 7.5 % variability, 60 s warm-up, 120 s of predictions.
    pub const REFERENCE: BreathingScenario = BreathingScenario {
        camera: Camera::REFERENCE,
        period_s: 4.0,
        depth: 0.010,
        n: 2,
        variability: 0.075,
        warmup_s: 60.0,
        duration_s: 120.0,
        predict_every_s: 1.0,
    };
}

/// Result of case (b). Errors are predicted next-extremum time minus the true time of the
/// nearest extremum of the same kind.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BreathingReport {
    pub scenario: BreathingScenario,
    pub trials: u32,
    pub seed: u64,
    pub predictions: u32,
    /// Fraction of prediction instants at which the estimator was Locked (only those count).
    pub locked_fraction: f64,
    /// Fraction of the locked instants at which the adaptive predictor (ensemble or tracker),
    /// not the batch fit, drove the output.
    pub tracker_fraction: f64,
    pub tracker_rmse_s: f64,
    /// RMS of error / reported standard deviation (1 = calibrated).
    pub tracker_z_rms: f64,
    pub baseline_rmse_s: f64,
    /// baseline RMSE / tracker RMSE (target ≥ 2).
    pub improvement: f64,
    /// The naive local baseline ([`local_sine_next`] over the last period at the fixed fit's
    /// frequency).
    pub local_rmse_s: f64,
    /// RMS of the reported σ / the estimator's RMSE (1 = calibrated).
    pub sigma_ratio: f64,
}

/// Cycle-by-cycle Lujan breathing and its true extrema.
struct Breathing {
    /// Cycle start times (plateau maxima) and their periods and depths.
    start: Vec<f64>,
    period: Vec<f64>,
    depth: Vec<f64>,
    n: i32,
}

impl Breathing {
    fn new(s: &BreathingScenario, rng: &mut ChaCha8Rng, t_end: f64) -> Self {
        let mut b = Breathing {
            start: vec![],
            period: vec![],
            depth: vec![],
            n: s.n,
        };
        let clip = |g: f64| g.clamp(-3.0, 3.0);
        let mut t = T_BASE_S - s.period_s * (1.0 + rng.random::<f64>());
        while t < t_end + 2.0 * s.period_s {
            let tau = s.period_s * (1.0 + s.variability * clip(gaussian(rng)));
            let depth = s.depth * (1.0 + s.variability * clip(gaussian(rng)));
            b.start.push(t);
            b.period.push(tau);
            b.depth.push(depth);
            t += tau;
        }
        b
    }

    /// A breathing motion drawn from `rng` up to `t_end`, and what `s.camera` sees of it from
    /// `T_BASE_S` (into `obs`, cleared first): the z axis carries the motion.
    fn observed(
        s: &BreathingScenario,
        rng: &mut ChaCha8Rng,
        t_end: f64,
        obs: &mut Vec<Observation>,
    ) -> Self {
        let motion = Breathing::new(s, rng, t_end);
        obs.clear();
        s.camera.observe(
            rng,
            T_BASE_S,
            t_end - T_BASE_S,
            &|t| [0.0, 0.0, motion.z(t), 0.0, 0.0, 0.0],
            obs,
        );
        motion
    }

    fn cycle(&self, t: f64) -> usize {
        self.start.partition_point(|&s| s <= t).saturating_sub(1)
    }

    fn z(&self, t: f64) -> f64 {
        let i = self.cycle(t);
        let x = -FRAC_PI_2 + PI * (t - self.start[i]) / self.period[i];
        -self.depth[i] * x.cos().powi(2 * self.n)
    }

    /// True time of the `kind` extremum nearest to `t`: maxima at cycle starts, minima at
    /// mid-cycle.
    fn nearest(&self, kind: ExtremumKind, t: f64) -> f64 {
        let i = self.cycle(t);
        let lo = i.saturating_sub(1);
        let hi = (i + 2).min(self.start.len() - 1);
        let at = |j: usize| match kind {
            ExtremumKind::Max => self.start[j],
            ExtremumKind::Min => self.start[j] + 0.5 * self.period[j],
        };
        (lo..=hi)
            .map(at)
            .min_by(|a, b| (a - t).abs().total_cmp(&(b - t).abs()))
            .unwrap_or(t)
    }
}

/// The naive local baseline: `c + A sin(ω(t − now) + φ)` fitted by least squares to the
/// samples `(t, y)` of the last period (ω given: the fixed fit's), and its first extremum
/// after `now`: (time, kind, value). `None` with fewer than 4 samples or a singular fit.
pub fn local_sine_next(
    samples: &[(f64, f64)],
    omega: f64,
    now: f64,
) -> Option<(f64, ExtremumKind, f64)> {
    if samples.len() < 4 || !(omega > 0.0) {
        return None;
    }
    let mut n = nalgebra::Matrix3::<f64>::zeros();
    let mut r = nalgebra::Vector3::<f64>::zeros();
    for &(t, y) in samples {
        let (sn, cs) = (omega * (t - now)).sin_cos();
        let g = nalgebra::Vector3::new(1.0, cs, sn);
        n += g * g.transpose();
        r += g * y;
    }
    let x = n.cholesky()?.solve(&r);
    let (c, p, q) = (x[0], x[1], x[2]);
    let amp = p.hypot(q);
    // p cos + q sin = A sin(· + φ), φ = atan2(p, q); extrema where ω dt + φ = π/2 + kπ.
    let phi = p.atan2(q);
    let dt = (FRAC_PI_2 - phi).rem_euclid(PI) / omega;
    let top = (omega * dt + phi).sin() > 0.0;
    let (kind, value) = if top {
        (ExtremumKind::Max, c + amp)
    } else {
        (ExtremumKind::Min, c - amp)
    };
    Some((now + dt, kind, value))
}

/// The plain baseline: one sinusoid over the fixed window, no harmonics, no tracking.
pub fn baseline_config(cfg: &EstimatorConfig) -> EstimatorConfig {
    EstimatorConfig {
        harmonics: 0,
        tracking: TrackingMode::Off,
        ..cfg.clone()
    }
}

/// Run case (b): the estimator with `cfg` against [`baseline_config`]`(cfg)`.
pub fn run_breathing(
    s: &BreathingScenario,
    cfg: &EstimatorConfig,
    trials: u32,
    seed: u64,
) -> Result<BreathingReport, ConfigError> {
    let base_cfg = baseline_config(cfg);
    Estimator::new(cfg.clone())?;
    Estimator::new(base_cfg.clone())?;
    let (mut et, mut ez, mut eb, mut el, mut es) = (vec![], vec![], vec![], vec![], vec![]);
    let mut recent = Vec::new();
    let (mut predictions, mut tracked) = (0u32, 0u32);
    let mut obs = Vec::new();
    for trial in 0..trials {
        let mut rng = trial_rng(seed, trial);
        let t_end = T_BASE_S + s.warmup_s + s.duration_s;
        let motion = Breathing::observed(s, &mut rng, t_end, &mut obs);
        let mut est = Estimator::new(cfg.clone())?;
        let mut base = Estimator::new(base_cfg.clone())?;
        let mut next_pred = T_BASE_S + s.warmup_s;
        for (i, o) in obs.iter().enumerate() {
            let t = ns_to_s(o.t_ns);
            if t >= next_pred {
                let now = s_to_ns(next_pred);
                predictions += 1;
                let e = *est.update_whole(now);
                let b = *base.update_whole(now);
                if let (LockState::Locked, Some(x)) = (e.state, e.extrema().first()) {
                    let tp = ns_to_s(x.t_ns);
                    let err = tp - motion.nearest(x.kind, tp);
                    et.push(err);
                    es.push(x.t_std_s);
                    if x.t_std_s > 0.0 {
                        ez.push(err / x.t_std_s);
                    }
                    if e.source != super::ModelSource::Batch {
                        tracked += 1;
                    }
                }
                if let Some(x) = b.extrema().first() {
                    let tp = ns_to_s(x.t_ns);
                    eb.push(tp - motion.nearest(x.kind, tp));
                }
                if b.frequency_hz > 0.0 {
                    let tn = next_pred;
                    let period = 1.0 / b.frequency_hz;
                    recent.clear();
                    recent.extend(
                        obs[..i]
                            .iter()
                            .map(|o| (ns_to_s(o.t_ns), o.pose[2]))
                            .filter(|&(t, _)| t > tn - period),
                    );
                    if let Some((tp, kind, _)) = local_sine_next(&recent, TAU * b.frequency_hz, tn)
                    {
                        el.push(tp - motion.nearest(kind, tp));
                    }
                }
                next_pred += s.predict_every_s * (0.5 + rng.random::<f64>());
            }
            // Synthetic stamps are increasing and finite by construction.
            let _ = est.push(o);
            let _ = base.push(o);
        }
    }
    let (tr, br) = (rms(&et), rms(&eb));
    Ok(BreathingReport {
        scenario: *s,
        trials,
        seed,
        predictions,
        locked_fraction: if predictions > 0 {
            et.len() as f64 / f64::from(predictions)
        } else {
            0.0
        },
        tracker_fraction: if et.is_empty() {
            0.0
        } else {
            f64::from(tracked) / et.len() as f64
        },
        tracker_rmse_s: tr,
        tracker_z_rms: rms(&ez),
        baseline_rmse_s: br,
        improvement: if tr > 0.0 { br / tr } else { 0.0 },
        local_rmse_s: rms(&el),
        sigma_ratio: if tr > 0.0 { rms(&es) / tr } else { 0.0 },
    })
}

/// Everything `intersync bench estimator` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchReport {
    pub config: EstimatorConfig,
    pub stationary: StationaryReport,
    pub breathing: Vec<BreathingReport>,
}

/// The reference cases with the default configuration: (a) stationary, (b) breathing at 5 %
/// and 10 % variability. `trials` applies to (a); (b) runs `max(trials / 50, 1)` trials of
/// 120 s of predictions each.
pub fn run_reference(trials: u32, seed: u64) -> Result<BenchReport, ConfigError> {
    let cfg = EstimatorConfig::default();
    let stationary = run_stationary(&StationaryScenario::REFERENCE, &cfg, trials, seed)?;
    let bt = (trials / 50).max(1);
    let breathing = [0.05, 0.10]
        .iter()
        .map(|&v| {
            let s = BreathingScenario {
                variability: v,
                ..BreathingScenario::REFERENCE
            };
            run_breathing(&s, &cfg, bt, seed)
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(BenchReport {
        config: cfg,
        stationary,
        breathing,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The `intersync estimate` path: a fresh estimator sees all the data up to t and is
    /// updated once, at 30 instants over 80 s of Lujan breathing (z only), in each of
    /// `trials` seeded trials. Returns (locked instants, instants, the estimator's RMS
    /// next-extremum error, the fixed fit's), pooled over the trials.
    fn offline_errors(variability: f64, seed: u64, trials: u32) -> (usize, usize, f64, f64) {
        let s = BreathingScenario {
            variability,
            camera: Camera {
                axes: 0b100,
                ..Camera::REFERENCE
            },
            ..BreathingScenario::REFERENCE
        };
        let cfg = EstimatorConfig::default();
        let (mut et, mut eb, mut obs) = (vec![], vec![], vec![]);
        let mut instants = 0;
        for trial in 0..trials {
            let mut rng = trial_rng(seed, trial);
            let t_end = T_BASE_S + 140.0;
            let motion = Breathing::observed(&s, &mut rng, t_end, &mut obs);
            for k in 0..30 {
                instants += 1;
                let now = T_BASE_S + 60.0 + 2.63 * k as f64;
                let now_ns = s_to_ns(now);
                let mut est = Estimator::new(cfg.clone()).unwrap();
                let mut base = Estimator::new(baseline_config(&cfg)).unwrap();
                for o in obs.iter().take_while(|o| o.t_ns <= now_ns) {
                    est.push(o).unwrap();
                    base.push(o).unwrap();
                }
                let e = *est.update_whole(now_ns);
                let b = *base.update_whole(now_ns);
                if let (LockState::Locked, Some(x), Some(y)) =
                    (e.state, e.extrema().first(), b.extrema().first())
                {
                    let (tx, ty) = (ns_to_s(x.t_ns), ns_to_s(y.t_ns));
                    et.push(tx - motion.nearest(x.kind, tx));
                    eb.push(ty - motion.nearest(y.kind, ty));
                }
            }
        }
        (et.len(), instants, rms(&et), rms(&eb))
    }

    #[test]
    fn offline_estimates_on_lujan_beat_the_fixed_fit() {
        // Pooled over 16 trials: one trial's 30 instants see one draw of the motion, and its
        // ratio swings with the draw; pooled over 16 trials it is issue 11's ≤ 0.5×.
        for (v, seed) in [(0.05, 1u64), (0.10, 2)] {
            let (locked, instants, r, rb) = offline_errors(v, seed, 16);
            assert!(
                locked * 6 >= instants * 5,
                "{v}: {locked}/{instants} locked"
            );
            assert!(r < 0.5 * rb, "{v}: {r} vs fixed {rb}");
        }
    }

    #[test]
    fn online_estimates_on_lujan_beat_the_fixed_and_the_one_period_fit() {
        // `bench estimator --trials 400` (8 trials of part (b)), seed 1, measured: 5 %
        // 0.129 s against 0.277 s fixed (0.47×) and 0.126 s one-period local fit; 10 %
        // 0.244 / 0.582 / 0.259 s (0.42×). With the turning points at the shape's stationary
        // points (before the dwell centre): 0.167 s at 5 % (0.60×, 1.32× local).
        let cfg = EstimatorConfig::default();
        for v in [0.05, 0.10] {
            let s = BreathingScenario {
                variability: v,
                ..BreathingScenario::REFERENCE
            };
            let r = run_breathing(&s, &cfg, 8, 1).unwrap();
            assert!(r.locked_fraction > 0.95, "{r:?}");
            assert!(r.tracker_rmse_s < 0.5 * r.baseline_rmse_s, "{r:?}");
            assert!(r.tracker_rmse_s < 1.05 * r.local_rmse_s, "{r:?}");
        }
    }
}
