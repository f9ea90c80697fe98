//! The estimator on recorded patient motion: what `intersync bench estimator --traces DIR`
//! prints per trace.
//!
//! Owns the trace replay and its truth. A trace (IntERAct format: rows `t x y z rx ry rz`, mm
//! and degrees) is the noise-free motion of the marker, linearly interpolated between rows.
//! The synthetic camera ([`Camera::REFERENCE`]: 15 fps, jitter, drops, noise) observes it; the
//! estimator is updated and asked for its next extremum about once a second after a 60 s
//! warm-up, beside two baselines run on the same observations: a plain sine fit over the
//! fixed window (`baseline_config`) and a naive one-period local sine fit at that fit's
//! frequency ([`local_sine_next`]).
//!
//! Truth extrema: the noise-free target point (r = `target_offset_m`) projected on the
//! trace's principal direction (PCA of all its target points), sampled at the trace's rows;
//! a turning point counts only once the projection has moved back from it by more than
//! `PROMINENCE` of its 5–95 % range (zig-zag with hysteresis), so noise and wiggles are not
//! extrema; its time is refined by a parabola through the three rows around it. A predicted
//! extremum's timing error is its time minus the nearest truth extremum of the same kind;
//! its position error is its position minus the noise-free target point along the
//! estimator's direction at the predicted time (where the tool will meet the tissue).

use super::config::EstimatorConfig;
use super::model::ExtremumKind;
use super::montecarlo::{Camera, baseline_config, local_sine_next};
use super::target::target_point;
use super::{ConfigError, Estimator, LockState};
use crate::motion::{Origin, Playback, PlaybackFormat, PlaybackSpec, ProfileError, SignedAxis};
use crate::rt::clock::{ns_to_s, s_to_ns};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::f64::consts::TAU;
use std::io::BufRead;

/// A turning point must be this fraction of the 5–95 % range of the projection.
pub const PROMINENCE: f64 = 0.3;
/// Data before the first prediction, s; mean time between predictions, s.
const WARMUP_S: f64 = 60.0;
const PREDICT_EVERY_S: f64 = 1.0;
/// Predictions stop this long before the last truth extremum: after it the zig-zag cannot
/// confirm the trace's final turning points, and a prediction there would be judged against
/// the extremum before them (seconds of error that no predictor could avoid).
const TRUTH_MARGIN_S: f64 = 10.0;

/// One recorded trace: times (s) and poses (m, rad).
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    pub t: Vec<f64>,
    pub pose: Vec<[f64; 6]>,
}

/// Reads an IntERAct trace with the motion module's reader (so both report a bad row the
/// same way, naming `file` and the line), in the trace's own frame: units converted to m and
/// rad, no axis map, no origin removed.
pub fn read_interact(file: &str, input: impl BufRead) -> Result<Trace, ProfileError> {
    let spec = PlaybackSpec {
        axes: Some([SignedAxis::X, SignedAxis::Y, SignedAxis::Z]),
        origin: Some(Origin::None),
        ..PlaybackSpec::of(file, PlaybackFormat::Interact)
    };
    let (t, pose) = Playback::from_reader(file, &spec, input)?.samples().unzip();
    Ok(Trace { t, pose })
}

impl Trace {
    /// Linear interpolation at `t` (held at the ends).
    pub fn at(&self, t: f64) -> [f64; 6] {
        let n = self.t.len();
        let i = self.t.partition_point(|&x| x <= t);
        if i == 0 {
            return self.pose[0];
        }
        if i >= n {
            return self.pose[n - 1];
        }
        let (t0, t1) = (self.t[i - 1], self.t[i]);
        let u = (t - t0) / (t1 - t0);
        std::array::from_fn(|a| self.pose[i - 1][a] * (1.0 - u) + self.pose[i][a] * u)
    }

    pub fn duration_s(&self) -> f64 {
        self.t[self.t.len() - 1] - self.t[0]
    }

    /// Principal direction of the target points (unit, largest component positive).
    pub fn principal_direction(&self, r: &[f64; 3]) -> [f64; 3] {
        let n = self.pose.len() as f64;
        let pts: Vec<Vector3<f64>> = self
            .pose
            .iter()
            .map(|p| Vector3::from(target_point(p, r)))
            .collect();
        let mean = pts.iter().sum::<Vector3<f64>>() / n;
        let cov = pts
            .iter()
            .map(|p| (p - mean) * (p - mean).transpose())
            .sum::<Matrix3<f64>>()
            / n;
        let eig = SymmetricEigen::new(cov);
        let v = eig.eigenvectors.column(eig.eigenvalues.imax()).into_owned();
        let big = v.iamax();
        let s = if v[big] < 0.0 { -1.0 } else { 1.0 };
        [s * v[0], s * v[1], s * v[2]]
    }

    /// Truth extrema of the target along `d` (see the module documentation), time order.
    pub fn extrema(&self, r: &[f64; 3], d: &[f64; 3]) -> Vec<(f64, ExtremumKind)> {
        let y: Vec<f64> = self
            .pose
            .iter()
            .map(|p| {
                let q = target_point(p, r);
                d[0] * q[0] + d[1] * q[1] + d[2] * q[2]
            })
            .collect();
        let mut sorted = y.clone();
        sorted.sort_by(f64::total_cmp);
        let q = |f: f64| sorted[((sorted.len() - 1) as f64 * f) as usize];
        let h = PROMINENCE * (q(0.95) - q(0.05));
        let mut out = vec![];
        // Zig-zag: follow the running extreme; confirm it when the signal moves back by h.
        let (mut hi, mut lo) = (0usize, 0usize);
        let mut dir = 0i8;
        for i in 1..y.len() {
            if y[i] > y[hi] {
                hi = i;
            }
            if y[i] < y[lo] {
                lo = i;
            }
            // The first row is where the recording starts, not a turning point.
            if dir >= 0 && y[hi] - y[i] > h {
                if hi > 0 {
                    out.push((self.refine(&y, hi), ExtremumKind::Max));
                }
                dir = -1;
                lo = i;
            } else if dir <= 0 && y[i] - y[lo] > h {
                if lo > 0 {
                    out.push((self.refine(&y, lo), ExtremumKind::Min));
                }
                dir = 1;
                hi = i;
            }
        }
        out
    }

    fn refine(&self, y: &[f64], i: usize) -> f64 {
        if i == 0 || i + 1 >= y.len() {
            return self.t[i];
        }
        let (a, b, c) = (y[i - 1], y[i], y[i + 1]);
        let den = a - 2.0 * b + c;
        let u = if den.abs() > 0.0 {
            (0.5 * (a - c) / den).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        let dt = if u >= 0.0 {
            self.t[i + 1] - self.t[i]
        } else {
            self.t[i] - self.t[i - 1]
        };
        self.t[i] + u * dt
    }
}

/// One trace's figures. Errors are RMS over the prediction instants at which the estimator
/// was Locked with an extremum (the baselines at the same instants).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TraceReport {
    pub name: String,
    pub duration_s: f64,
    pub predictions: u32,
    /// Truth extrema in the trace and its median half-cycle, s.
    pub truth_extrema: usize,
    pub locked_fraction: f64,
    pub timing_rmse_s: f64,
    pub position_rmse_m: f64,
    pub fixed_timing_rmse_s: f64,
    pub fixed_position_rmse_m: f64,
    pub local_timing_rmse_s: f64,
    pub local_position_rmse_m: f64,
    /// RMS reported σ of the extremum time / timing RMSE (1 = calibrated).
    pub sigma_ratio: f64,
}

fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
    }
}

fn nearest(truth: &[(f64, ExtremumKind)], kind: ExtremumKind, t: f64) -> Option<f64> {
    let i = truth.partition_point(|e| e.0 < t);
    let lo = i.saturating_sub(2);
    let hi = (i + 2).min(truth.len());
    truth[lo..hi]
        .iter()
        .filter(|e| e.1 == kind)
        .map(|e| e.0)
        .min_by(|a, b| (a - t).abs().total_cmp(&(b - t).abs()))
}

/// Replay `trace` through `camera` into the estimator (`cfg`) and the two baselines.
pub fn run_trace(
    name: &str,
    trace: &Trace,
    cfg: &EstimatorConfig,
    camera: &Camera,
    seed: u64,
) -> Result<TraceReport, ConfigError> {
    let r = cfg.target_offset_m;
    let mut est = Estimator::new(cfg.clone())?;
    let mut base = Estimator::new(baseline_config(cfg))?;
    let truth = trace.extrema(&r, &trace.principal_direction(&r));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let t0 = trace.t[0];
    let mut obs = Vec::new();
    camera.observe(&mut rng, t0, trace.duration_s(), &|t| trace.at(t), &mut obs);
    let at_d = |d: &[f64; 3], t: f64| {
        let q = target_point(&trace.at(t), &r);
        d[0] * q[0] + d[1] * q[1] + d[2] * q[2]
    };
    let (mut et, mut ep, mut es) = (vec![], vec![], vec![]);
    let (mut bt, mut bp, mut lt, mut lp) = (vec![], vec![], vec![], vec![]);
    let (mut predictions, mut locked) = (0u32, 0u32);
    let mut next = t0 + WARMUP_S;
    let last_truth = truth.last().map_or(f64::NEG_INFINITY, |e| e.0);
    let mut recent = Vec::new();
    for (i, o) in obs.iter().enumerate() {
        let t = ns_to_s(o.t_ns);
        if t >= next && next + TRUTH_MARGIN_S <= last_truth {
            let now = s_to_ns(next);
            predictions += 1;
            let e = *est.update_whole(now);
            let b = *base.update_whole(now);
            if let (LockState::Locked, Some(x)) = (e.state, e.extrema().first()) {
                locked += 1;
                let tp = ns_to_s(x.t_ns);
                if let Some(tt) = nearest(&truth, x.kind, tp) {
                    et.push(tp - tt);
                    es.push(x.t_std_s);
                }
                ep.push(x.position - at_d(&e.dominant_direction, tp));
                if let Some(y) = b.extrema().first() {
                    let tb = ns_to_s(y.t_ns);
                    if let Some(tt) = nearest(&truth, y.kind, tb) {
                        bt.push(tb - tt);
                    }
                    bp.push(y.position - at_d(&b.dominant_direction, tb));
                }
                if b.frequency_hz > 0.0 {
                    let d = b.dominant_direction;
                    let period = 1.0 / b.frequency_hz;
                    recent.clear();
                    recent.extend(
                        obs[..i]
                            .iter()
                            .map(|o| {
                                let q = target_point(&o.pose, &r);
                                (ns_to_s(o.t_ns), d[0] * q[0] + d[1] * q[1] + d[2] * q[2])
                            })
                            .filter(|&(t, _)| t > next - period),
                    );
                    if let Some((tl, kind, v)) =
                        local_sine_next(&recent, TAU * b.frequency_hz, next)
                    {
                        if let Some(tt) = nearest(&truth, kind, tl) {
                            lt.push(tl - tt);
                        }
                        lp.push(v - at_d(&d, tl));
                    }
                }
            }
            next += PREDICT_EVERY_S * (0.5 + rng.random::<f64>());
        }
        // Synthetic stamps are increasing and finite by construction.
        let _ = est.push(o);
        let _ = base.push(o);
    }
    let trmse = rms(&et);
    Ok(TraceReport {
        name: name.to_string(),
        duration_s: trace.duration_s(),
        predictions,
        truth_extrema: truth.len(),
        locked_fraction: if predictions > 0 {
            f64::from(locked) / f64::from(predictions)
        } else {
            0.0
        },
        timing_rmse_s: trmse,
        position_rmse_m: rms(&ep),
        fixed_timing_rmse_s: rms(&bt),
        fixed_position_rmse_m: rms(&bp),
        local_timing_rmse_s: rms(&lt),
        local_position_rmse_m: rms(&lp),
        sigma_ratio: rms(&es) / trmse,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vendored(name: &str) -> Trace {
        let path = format!(
            "{}/tests/data/patient-motion/{name}.txt",
            env!("CARGO_MANIFEST_DIR")
        );
        let text = std::fs::read_to_string(&path).unwrap();
        read_interact(&path, text.as_bytes()).unwrap()
    }

    /// The bench's figures for a vendored trace (default configuration, reference camera).
    fn replay(name: &str, seed: u64) -> TraceReport {
        let cfg = EstimatorConfig::default();
        run_trace(name, &vendored(name), &cfg, &Camera::REFERENCE, seed).unwrap()
    }

    #[test]
    fn the_dominant_direction_of_a_rotation_heavy_trace_is_its_translation_s() {
        // sabr-high-motion: ~21 mm SI and up to 15° of rotation (0.26 rad "beats" 0.021 m as
        // numbers). The estimator's direction after 60 s is the principal axis of the
        // translation samples of the same 60 s, computed here independently (2-pass PCA).
        let tr = vendored("sabr-high-motion");
        let mut obs = vec![];
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        Camera::REFERENCE.observe(&mut rng, 0.0, 60.0, &|t| tr.at(t), &mut obs);
        let mut est = Estimator::new(EstimatorConfig::default()).unwrap();
        for o in &obs {
            est.push(o).unwrap();
        }
        let e = *est.refit_now(obs.last().unwrap().t_ns);
        assert!(e.dominant_axis < 3, "{}", e.dominant_axis);
        let rows: Vec<[f64; 3]> = (0..tr.t.len())
            .filter(|&i| tr.t[i] <= 60.0)
            .map(|i| [tr.pose[i][0], tr.pose[i][1], tr.pose[i][2]])
            .collect();
        let n = rows.len() as f64;
        let m: [f64; 3] = std::array::from_fn(|a| rows.iter().map(|r| r[a]).sum::<f64>() / n);
        let c = Matrix3::from_fn(|i, j| {
            rows.iter()
                .map(|r| (r[i] - m[i]) * (r[j] - m[j]))
                .sum::<f64>()
                / n
        });
        // Power iteration: the dominant eigenvector without an eigen-solver.
        let mut v = Vector3::new(1.0, 1.0, 1.0);
        for _ in 0..200 {
            v = (c * v).normalize();
        }
        let d = Vector3::from(e.dominant_direction);
        let cos = d.dot(&v).abs();
        assert!((d.norm() - 1.0).abs() < 1e-9);
        assert!(cos > 0.9986, "{d:?} vs {v:?}: {} rad", cos.acos()); // within 3°
        // It is the superior–inferior y of the trace, and the extrema are in metres.
        assert_eq!(e.dominant_axis, 1);
        assert!(e.extrema().iter().all(|x| x.position.abs() < 0.05));
    }

    #[test]
    fn on_a_patient_trace_the_predictor_beats_the_baselines() {
        // Measured (bench estimator --traces, seed 1): timing 0.213 s vs 0.503 fixed, 0.229
        // local; position 1.87 mm vs 3.38 fixed, 1.90 local (0.98×); σ ratio 1.29 (the
        // live-calibrated σ; 1.24 without the calibration).
        let r = replay("sabr-high-motion", 1);
        assert!(r.locked_fraction > 0.8, "{r:?}");
        assert!(r.timing_rmse_s < 0.8 * r.fixed_timing_rmse_s, "{r:?}");
        assert!(r.timing_rmse_s < 1.05 * r.local_timing_rmse_s, "{r:?}");
        assert!(r.position_rmse_m < 0.6 * r.fixed_position_rmse_m, "{r:?}");
        assert!(r.position_rmse_m < 1.0 * r.local_position_rmse_m, "{r:?}");
        assert!(r.sigma_ratio > 0.7 && r.sigma_ratio < 1.4, "{r:?}");
    }

    /// RMS over the reports of one field (each report's own RMS error).
    fn rms_over(reports: &[TraceReport], field: fn(&TraceReport) -> f64) -> f64 {
        let n = reports.len() as f64;
        (reports.iter().map(|r| field(r).powi(2)).sum::<f64>() / n).sqrt()
    }

    #[test]
    fn on_an_irregular_liver_trace_the_predictor_beats_the_one_period_fit() {
        // lark-mean-motion-2-111: ~25 mm SI, irregular depth and sharp end-inhale peaks.
        // One camera draw decides a few percent either way on this 314 s trace, so the
        // comparison is over seeds 1–8 (RMS over seeds, measured): timing 0.98× local,
        // 0.85× fixed; position 0.90× local, 0.62× fixed. σ ratio 0.74–0.90 per seed with the
        // live calibration (`bench estimator --traces tests/data/patient-motion --seed S`,
        // session 9; 0.49–0.56 before it): the goal's 0.7–1.4 band is asserted per seed.
        let reports: Vec<TraceReport> = (1..=8)
            .map(|seed| replay("lark-mean-motion-2-111", seed))
            .collect();
        for r in &reports {
            assert!(r.locked_fraction > 0.7, "{r:?}");
            assert!(r.sigma_ratio > 0.7 && r.sigma_ratio < 1.4, "{r:?}");
        }
        let t = rms_over(&reports, |r| r.timing_rmse_s);
        let (tf, tl) = (
            rms_over(&reports, |r| r.fixed_timing_rmse_s),
            rms_over(&reports, |r| r.local_timing_rmse_s),
        );
        let p = rms_over(&reports, |r| r.position_rmse_m);
        let (pf, pl) = (
            rms_over(&reports, |r| r.fixed_position_rmse_m),
            rms_over(&reports, |r| r.local_position_rmse_m),
        );
        assert!(
            t < 1.0 * tl && t < 0.9 * tf,
            "timing {t} vs local {tl}, fixed {tf}"
        );
        assert!(
            p < 0.95 * pl && p < 0.7 * pf,
            "position {p} vs local {pl}, fixed {pf}"
        );
    }

    #[test]
    fn motion_with_no_rhythm_is_almost_never_locked() {
        // prostate-erratic, seeds 1–8 (measured): 2, 1 and 1 locked predictions of 1272 on
        // seeds 1–3, none on seeds 4–8.
        let reports: Vec<TraceReport> = (1..=8)
            .map(|seed| replay("prostate-erratic", seed))
            .collect();
        let (mut locked, mut predictions) = (0.0, 0.0);
        for r in &reports {
            assert!(r.predictions > 1000, "{r:?}");
            let n = r.locked_fraction * f64::from(r.predictions);
            assert!(n <= 2.0 + 1e-9, "{r:?}");
            locked += n;
            predictions += f64::from(r.predictions);
        }
        assert!(
            locked / predictions < 1e-3,
            "{locked} of {predictions} locked"
        );
    }

    #[test]
    fn reads_the_format_in_its_own_frame_and_names_bad_lines() {
        let t = read_interact(
            "t.txt",
            "0 0 0 0 0 0 0\n0.2 1 2 3 90 0 0\n0.4 0 0 0 0 0 0\n".as_bytes(),
        )
        .unwrap();
        assert_eq!(t.t, vec![0.0, 0.2, 0.4]);
        assert!((t.pose[1][1] - 0.002).abs() < 1e-15);
        assert!((t.pose[1][3] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((t.at(0.1)[2] - 0.0015).abs() < 1e-15);
        let e = read_interact("t.txt", "0 0 0 0 0 0 0\n0.2 1 2 x 0 0 0\n".as_bytes()).unwrap_err();
        assert!(e.to_string().contains("t.txt: line 2"), "{e}");
    }

    #[test]
    fn truth_extrema_ignore_wiggles() {
        // A 4 s sine of 10 mm along y with a 0.5 mm, 1 s wiggle: one max and one min per cycle.
        let mut text = String::new();
        for k in 0..200 {
            let t = k as f64 * 0.2;
            let y = 10.0 * (TAU * t / 4.0).sin() + 0.5 * (TAU * t).sin();
            text += &format!("{t} 0 {y} 0 0 0 0\n");
        }
        let tr = read_interact("wiggle.txt", text.as_bytes()).unwrap();
        let d = tr.principal_direction(&[0.0; 3]);
        assert!((d[1] - 1.0).abs() < 1e-9, "{d:?}");
        let ex = tr.extrema(&[0.0; 3], &d);
        assert!((19..=20).contains(&ex.len()), "{}", ex.len());
        for w in ex.windows(2) {
            assert_ne!(w[0].1, w[1].1);
            assert!((w[1].0 - w[0].0 - 2.0).abs() < 0.3, "{w:?}");
        }
    }
}
