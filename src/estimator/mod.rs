//! The phase estimator: fits the rhythmic motion of the marker, tracks its phase and predicts
//! its next extrema (the low-velocity moments) with their uncertainty.
//!
//! Owns: the sliding window ([`window`]), the cold-start periodogram ([`periodogram`]), the
//! joint variable-projection fit with Huber IRLS ([`fit`]), the target point and its dominant
//! direction in metres ([`target`]), the phase tracker ([`tracker`]), the ensemble predictor
//! for quasi-periodic motion ([`ensemble`]) and the live calibration of its σ on its own
//! confirmed predictions ([`calibration`]), the motion model and extremum prediction
//! ([`model`]), the output snapshot ([`estimate`]), the Cramér–Rao bounds ([`crb`]), the
//! seeded Monte-Carlo benchmarks ([`montecarlo`]) and the replay of recorded traces
//! ([`traces`]);
//! and, as its imperative shell, the estimator thread ([`service`]) that drains the ingest ring
//! and publishes each snapshot through a seqlock ([`crate::seqlock`]) to real-time readers.
//! Everything but `service` is pure and deterministic: time is a parameter (`u64` ns CLOCK_MONOTONIC at the interface,
//! `f64` seconds from a reference inside the window for numerics), and after
//! [`Estimator::new`] nothing allocates. May not touch: I/O, clocks, the platform's commanded
//! trajectory (on hardware the tissue motion is unknown).
//!
//! Life of an estimator: [`Estimator::push`] every observation (cheap: window + tracker
//! update), [`Estimator::update`] whenever a fresh snapshot is wanted (refits every
//! `refit_period_s`; a refit warm-starts from the previous frequency and only runs the
//! periodogram when there is no locked model; either refit is spread over the following
//! updates, one bounded stage each, and published once converged and finished, while
//! [`Estimator::update_whole`] and [`Estimator::refit_now`] run it whole for offline use).

// The numeric kernels index several parallel arrays with one counter, as the formulas are
// written; iterator chains would hide them. `!(x > 0.0)` is deliberate: it also rejects NaN.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

mod calibration;
pub mod config;
pub mod crb;
mod ensemble;
pub mod estimate;
mod fit;
mod linalg;
mod model;
pub mod montecarlo;
pub mod offline;
mod periodogram;
pub mod service;
pub mod still;
mod target;
pub mod traces;
mod tracker;
mod window;

pub use config::{DominantMethod, EstimatorConfig, LockConfig, MAX_EXTREMA, TrackingMode};
pub use estimate::{
    AxisEstimate, Estimate, EstimateReport, LatestObservation, LockState, ModelSource,
};
pub use fit::FitFailure;
pub use model::{Extremum, ExtremumKind};

use crate::rt::clock::{elapsed_s, ns_to_s, s_to_ns, s_to_ns_f64};
use crate::vision::{AXIS_NAMES, Observation};
use fit::{BatchFit, FitData, FitParams};
use linalg::MAX_M;
use model::{MotionModel, PhaseModel, channel_coefs};
use periodogram::PeriodogramScratch;
use std::f64::consts::{PI, TAU};
use thiserror::Error;
use tracker::{Tracker, TrackerShape};
use window::SampleWindow;

/// A harmonic enters the model only when its amplitude exceeds this many standard errors
/// (a pure sine passes a spurious harmonic with probability e^{-8} ≈ 3·10⁻⁴ per axis).
const HARMONIC_SNR: f64 = 4.0;
/// A refit keeps the dominant direction unless the new one is further than this from it.
const DIRECTION_HYSTERESIS_RAD: f64 = 0.05;
/// A fitted frequency within this relative distance of an edge of `band_hz` does not lock.
const BAND_EDGE: f64 = 0.02;
/// The ensemble predictor is recomputed on the window at most this often, s.
const ENSEMBLE_PERIOD_S: f64 = 0.1;

/// A configuration key that failed validation.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("estimator.{key}: {reason}")]
pub struct ConfigError {
    pub key: String,
    pub reason: String,
}

/// An observation the estimator refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum PushError {
    #[error("observation at {t_ns} ns is not after the previous one at {last_ns} ns")]
    NotIncreasing { t_ns: u64, last_ns: u64 },
    #[error("axis `{axis}` is marked valid but is not finite")]
    NotFinite { axis: &'static str },
}

/// What the last successful refit established about the dominant channel.
#[derive(Debug, Clone, Copy)]
struct Channel {
    weights: [f64; 6],
    target: target::TargetChannel,
    axis: usize,
    mask: u8,
    amplitude: f64,
    amplitude_std: f64,
    sigma: f64,
    /// White-noise level of the channel.
    white: f64,
}

/// The estimator. See the module documentation for its life cycle.
#[derive(Debug, Clone)]
pub struct Estimator {
    cfg: EstimatorConfig,
    window: SampleWindow,
    data: FitData,
    pgram: PeriodogramScratch,
    fit: Option<BatchFit>,
    batch: Option<MotionModel>,
    channel: Option<Channel>,
    tracker: Option<Tracker>,
    use_tracker: bool,
    shape: Option<ensemble::Shape>,
    ensemble: Option<ensemble::Ensemble>,
    sums: ensemble::Sums,
    calib: calibration::Calibration,
    batch_nis: f64,
    last_t_ns: Option<u64>,
    last_seen_ns: Option<u64>,
    next_refit_ns: u64,
    /// The refit in progress, advanced by one bounded stage per [`Estimator::update`].
    refit: Option<RefitStage>,
    estimate: Estimate,
}

/// The next stage of a refit spread over several updates, on the samples `data` holds since
/// the refit began (the window's later samples wait for the next refit). A warm refit starts
/// at `Fit` (its start runs in the call where it is due); a cold one at `Periodogram`. Until
/// `Finish` installs the new fit, the estimate is the previous one.
// Boxing the fit's state would allocate on the update path; it lives inline in the
// estimator, allocated once.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
enum RefitStage {
    /// The periodogram for the starting frequency, then the fit's start.
    Periodogram,
    /// One Gauss–Newton/IRLS iteration of the batch fit.
    Fit { run: fit::FitRun, warm: bool },
    /// The converged fit finished (noise levels, covariance) and installed; the outputs of
    /// the same call are the new model's (with the ensemble recomputed on it).
    Finish { run: fit::FitRun, warm: bool },
}

fn wrap_pi(x: f64) -> f64 {
    let r = (x + PI).rem_euclid(TAU) - PI;
    if r <= -PI { r + TAU } else { r }
}

/// Quadratic form `jᵀ C j` on the (p1, q1) block of a coefficient covariance.
fn pq_form(c: &[[f64; MAX_M]; MAX_M], j: [f64; 2]) -> f64 {
    let v = j[0] * j[0] * c[1][1] + 2.0 * j[0] * j[1] * c[1][2] + j[1] * j[1] * c[2][2];
    v.max(0.0)
}

/// (amplitude, phase) of `p cos + q sin = α sin(· + φ)` and their gradients w.r.t. (p, q).
fn polar(p: f64, q: f64) -> (f64, f64, [f64; 2], [f64; 2]) {
    let a = p.hypot(q);
    if a == 0.0 {
        return (0.0, 0.0, [0.0; 2], [0.0; 2]);
    }
    (a, p.atan2(q), [p / a, q / a], [q / (a * a), -p / (a * a)])
}

impl Estimator {
    /// Validate the configuration and allocate every buffer.
    pub fn new(cfg: EstimatorConfig) -> Result<Self, ConfigError> {
        cfg.validate()
            .map_err(|(key, reason)| ConfigError { key, reason })?;
        let cap = cfg.capacity();
        Ok(Estimator {
            window: SampleWindow::new(cap),
            data: FitData::new(cap),
            pgram: PeriodogramScratch::new(cap),
            sums: ensemble::Sums::new(cap, 1 + cfg.harmonics),
            cfg,
            fit: None,
            batch: None,
            channel: None,
            tracker: None,
            use_tracker: false,
            shape: None,
            ensemble: None,
            calib: calibration::Calibration::NEW,
            batch_nis: 1.0,
            last_t_ns: None,
            last_seen_ns: None,
            next_refit_ns: 0,
            refit: None,
            estimate: Estimate::EMPTY,
        })
    }

    pub fn config(&self) -> &EstimatorConfig {
        &self.cfg
    }

    /// The last snapshot.
    pub fn estimate(&self) -> &Estimate {
        &self.estimate
    }

    /// Add one observation: stored in the window and, once a model exists, fed to the tracker.
    /// Times must strictly increase; valid axes must be finite.
    pub fn push(&mut self, obs: &Observation) -> Result<(), PushError> {
        if let Some(last) = self.last_t_ns
            && obs.t_ns <= last
        {
            return Err(PushError::NotIncreasing {
                t_ns: obs.t_ns,
                last_ns: last,
            });
        }
        let valid = obs.valid & crate::vision::ALL_AXES_VALID;
        let mut pose = [0.0; 6];
        for a in 0..6 {
            if valid & (1 << a) != 0 {
                if !obs.pose[a].is_finite() {
                    return Err(PushError::NotFinite {
                        axis: AXIS_NAMES[a],
                    });
                }
                pose[a] = obs.pose[a];
            }
        }
        let dt = self.last_t_ns.map_or(0.0, |l| ns_to_s(obs.t_ns - l));
        self.last_t_ns = Some(obs.t_ns);
        self.window.push(obs.t_ns, pose, valid);
        self.estimate.latest = Some(LatestObservation {
            t_ns: obs.t_ns,
            pose,
            valid,
        });
        match self.channel {
            None => {
                if valid != 0 {
                    self.last_seen_ns = Some(obs.t_ns);
                }
            }
            Some(ch) if valid & ch.mask == ch.mask => {
                self.last_seen_ns = Some(obs.t_ns);
                let y: f64 = (0..6).map(|a| ch.weights[a] * pose[a]).sum();
                if let Some(tr) = self.tracker.as_mut() {
                    tr.update(obs.t_ns, y);
                }
                if let (Some(b), Some(f)) = (&self.batch, &self.fit) {
                    let z = (y - b.channel_value(obs.t_ns)) / ch.sigma;
                    let alpha = 1.0 - (-dt * f.omega / TAU).exp();
                    self.batch_nis += alpha * (z * z - self.batch_nis);
                }
            }
            Some(_) => {}
        }
        Ok(())
    }

    /// Bring the estimate up to `now_ns`: slide the window, refit when due, recompute the
    /// outputs and the lock state. Bounded work per call, for the real-time loops that call
    /// it every frame: a refit runs one stage per call (see [`RefitStage`]: a warm one its
    /// start, then one fit iteration per call, then its finish; a cold one, with no locked
    /// model — acquisition, or after the lock was lost — the periodogram first), and its
    /// model is published only when the fit has converged and been finished, a few updates
    /// later.
    pub fn update(&mut self, now_ns: u64) -> &Estimate {
        self.update_with(now_ns, false)
    }

    /// [`Estimator::update`] with a due or pending refit run to its end in this call: for
    /// offline evaluation that asks for estimates at sparse instants (unbounded work).
    pub fn update_whole(&mut self, now_ns: u64) -> &Estimate {
        self.update_with(now_ns, true)
    }

    fn update_with(&mut self, now_ns: u64, whole: bool) -> &Estimate {
        self.window
            .evict_before(now_ns.saturating_sub(self.cfg.window_ns()));
        if let Some(stage) = self.refit.take() {
            self.advance_refit(stage);
        } else if now_ns >= self.next_refit_ns {
            self.schedule_refit(now_ns);
            self.begin_refit();
        }
        while whole && let Some(stage) = self.refit.take() {
            self.advance_refit(stage);
        }
        self.build(now_ns);
        self.mark_still();
        &self.estimate
    }

    /// Refit now regardless of the refit period (warm when locked), run to its end in this
    /// call (one unbounded call: for offline use), then rebuild the outputs.
    pub fn refit_now(&mut self, now_ns: u64) -> &Estimate {
        self.window
            .evict_before(now_ns.saturating_sub(self.cfg.window_ns()));
        self.schedule_refit(now_ns);
        self.refit = None;
        self.begin_refit();
        while let Some(stage) = self.refit.take() {
            self.advance_refit(stage);
        }
        self.build(now_ns);
        self.mark_still();
        &self.estimate
    }

    fn schedule_refit(&mut self, now_ns: u64) {
        self.next_refit_ns = now_ns.saturating_add(s_to_ns(self.cfg.refit_period_s));
    }

    /// A marker that has not moved overrides whatever the fit says.
    /// A still marker also rests somewhere: its axes' offsets become the rest pose of the
    /// still span, so the scheduler's goals follow a slow drift.
    fn mark_still(&mut self) {
        if let Some(rest) = still::rest_pose(&self.window, &self.cfg.still) {
            self.estimate.state = LockState::Still;
            for (axis, offset) in self.estimate.axes.iter_mut().zip(rest) {
                axis.observed = true;
                axis.offset = offset;
            }
        }
    }

    fn params(&self) -> FitParams {
        FitParams {
            terms: 1 + self.cfg.harmonics,
            huber_k: self.cfg.huber_k,
            max_iterations: self.cfg.max_iterations,
            omega_band: (TAU * self.cfg.band_hz[0], TAU * self.cfg.band_hz[1]),
        }
    }

    /// Load the window and begin a refit (see [`RefitStage`]): warm when locked, its start
    /// in this call; otherwise, or when the warm start fails, a cold refit on the same
    /// samples, its periodogram in this call unless the warm start ran in it.
    fn begin_refit(&mut self) {
        self.estimate.refits += 1;
        self.data.load(&self.window);
        let p = self.params();
        match (&self.fit, self.estimate.state) {
            (Some(f), LockState::Locked) => {
                self.refit = Some(
                    match fit::FitRun::start(&mut self.data, f.omega, &p, Some(f)) {
                        Ok(run) => RefitStage::Fit { run, warm: true },
                        Err(_) => RefitStage::Periodogram,
                    },
                );
            }
            _ => self.advance_refit(RefitStage::Periodogram),
        }
    }

    /// Run one stage of the refit; leaves the next one in `self.refit`, or installs the
    /// finished fit, or handles the failure: a failed warm refit leaves a cold one on the same
    /// samples to the next stage (the previous model stays published), a failed cold one
    /// drops the model and records the failure.
    fn advance_refit(&mut self, stage: RefitStage) {
        let p = self.params();
        let (result, warm) = match stage {
            RefitStage::Periodogram => {
                self.estimate.cold_refits += 1;
                let m = 1 + 2 * p.terms;
                let axes: [bool; 6] = std::array::from_fn(|a| self.data.valid_count[a] >= m + 3);
                let started = periodogram::peak(
                    &self.data,
                    &mut self.pgram,
                    axes,
                    self.cfg.band_hz,
                    self.cfg.periodogram_oversampling,
                )
                .ok_or(FitFailure::NoPeak)
                .and_then(|(w0, _)| fit::FitRun::start(&mut self.data, w0, &p, None))
                .map(|run| self.refit = Some(RefitStage::Fit { run, warm: false }));
                (started, false)
            }
            RefitStage::Fit { mut run, warm } => (
                run.iterate(&mut self.data).map(|converged| {
                    self.refit = Some(if converged {
                        RefitStage::Finish { run, warm }
                    } else {
                        RefitStage::Fit { run, warm }
                    });
                }),
                warm,
            ),
            RefitStage::Finish { run, warm } => {
                (run.finish(&mut self.data).map(|f| self.install(f)), warm)
            }
        };
        if result.is_err() && warm {
            self.refit = Some(RefitStage::Periodogram);
        } else if let Err(e) = result {
            self.estimate.fit_failures += 1;
            self.estimate.last_fit_failure = Some(e);
            self.fit = None;
            self.batch = None;
            self.tracker = None;
            self.shape = None;
            self.ensemble = None;
        }
    }

    /// The dominant channel: the target point along its principal direction when a
    /// translation is observed; else (rotations only: nothing moves in metres) the rotation
    /// axis of largest amplitude, with a zero direction.
    fn choose_channel(&self, f: &BatchFit) -> target::TargetChannel {
        let observed: [bool; 6] = std::array::from_fn(|a| f.axes[a].observed);
        if let Some(c) = target::dominant_channel(
            &self.window,
            &self.cfg.target_offset_m,
            observed,
            self.cfg.dominant,
        ) {
            // Keep the current direction while the new one is within DIRECTION_HYSTERESIS_RAD
            // of it: the tracker follows one channel across refits.
            return match self.channel {
                Some(ch)
                    if target::same_direction(&ch.target, &c, DIRECTION_HYSTERESIS_RAD)
                        && (0..6).all(|a| ch.target.weights[a] == 0.0 || observed[a]) =>
                {
                    ch.target
                }
                _ => c,
            };
        }
        let mut best = (f64::NEG_INFINITY, 0);
        for a in 0..6 {
            if f.axes[a].observed {
                let amp = f.axes[a].coef[1].hypot(f.axes[a].coef[2]);
                if amp > best.0 {
                    best = (amp, a);
                }
            }
        }
        let mut weights = [0.0; 6];
        weights[best.1] = 1.0;
        target::TargetChannel {
            direction: [0.0; 3],
            weights,
            shift: 0.0,
        }
    }

    fn install(&mut self, f: BatchFit) {
        let target = self.choose_channel(&f);
        let w = target.weights;
        let m = f.m();
        // Harmonics not significantly different from zero only add noise to the shape (and
        // to the extremum phases): leave them out of the model.
        let coefs: [[f64; MAX_M]; 6] = std::array::from_fn(|a| {
            let ax = &f.axes[a];
            let mut c = ax.coef;
            for h in 1..f.terms {
                let (i, j) = (1 + 2 * h, 2 + 2 * h);
                let var = 0.5 * (ax.cov[i][i] + ax.cov[j][j]);
                if c[i] * c[i] + c[j] * c[j] < HARMONIC_SNR * HARMONIC_SNR * var {
                    c[i] = 0.0;
                    c[j] = 0.0;
                }
            }
            c
        });
        let cc = channel_coefs(&coefs, &w);
        // Channel covariance: Σ w_a² (cov_a − u_a u_aᵀ var ω) + U Uᵀ var ω; cov(Θ_c, ω) = −U var ω.
        let mut cov = [[0.0; MAX_M]; MAX_M];
        let mut u = [0.0; MAX_M];
        for a in 0..6 {
            let ax = &f.axes[a];
            if w[a] == 0.0 || !ax.observed {
                continue;
            }
            for i in 0..m {
                u[i] += w[a] * ax.u[i];
                for j in 0..m {
                    cov[i][j] += w[a] * w[a] * (ax.cov[i][j] - ax.u[i] * ax.u[j] * f.omega_var);
                }
            }
        }
        for i in 0..m {
            for j in 0..m {
                cov[i][j] += u[i] * u[j] * f.omega_var;
            }
        }
        let (amp, phi_c, ja, jp) = polar(cc[1], cc[2]);
        let psi_var = pq_form(&cov, jp);
        let psi_omega = -(jp[0] * u[1] + jp[1] * u[2]) * f.omega_var;
        let phase = PhaseModel {
            t0_ns: f.t_ref_ns,
            psi0: phi_c,
            omega: f.omega,
            omega_mean: f.omega,
            tau_c: 0.0,
            sigma_omega2: 0.0,
            cov: [[psi_var, psi_omega], [psi_omega, f.omega_var]],
            diffusion: 0.0,
        };
        let mut batch = MotionModel::new(f.terms, coefs, phi_c, w, phase);
        if target.direction != [0.0; 3] {
            let d = target.direction;
            batch.offset_dir = [d[0], d[1], d[2], 0.0, 0.0, 0.0];
        }
        batch.position_shift = target.shift;
        let sq = |g: &dyn Fn(usize) -> f64| {
            (0..6)
                .map(|a| w[a] * w[a] * g(a) * g(a))
                .sum::<f64>()
                .sqrt()
        };
        let sigma = sq(&|a| f.axes[a].sigma);
        let white = sq(&|a| f.axes[a].sigma_white);
        let mask = (0..6)
            .filter(|&a| w[a] != 0.0)
            .fold(0u8, |mk, a| mk | (1 << a));
        let axis = if target.direction == [0.0; 3] {
            (0..6)
                .max_by(|&a, &b| w[a].abs().total_cmp(&w[b].abs()))
                .unwrap_or(0)
        } else {
            (0..3)
                .max_by(|&a, &b| {
                    target.direction[a]
                        .abs()
                        .total_cmp(&target.direction[b].abs())
                })
                .unwrap_or(0)
        };
        let channel = Channel {
            weights: w,
            target,
            axis,
            mask,
            amplitude: amp,
            amplitude_std: pq_form(&cov, ja).sqrt(),
            sigma,
            white,
        };
        // Von Neumann ratio of the channel (weights² average of the axes').
        let wsum: f64 = (0..6)
            .filter(|&a| f.axes[a].observed)
            .map(|a| w[a] * w[a])
            .sum();
        let ratio = if wsum > 0.0 {
            (0..6)
                .filter(|&a| f.axes[a].observed)
                .map(|a| w[a] * w[a] * f.axes[a].von_neumann)
                .sum::<f64>()
                / wsum
        } else {
            1.0
        };
        self.estimate.whiteness_ratio = ratio;
        self.use_tracker = match self.cfg.tracking {
            TrackingMode::Off => false,
            TrackingMode::Always => true,
            TrackingMode::Auto => ratio > self.cfg.whiteness_ratio,
        };
        let shape = TrackerShape {
            terms: f.terms,
            coef: cc,
            phi_c,
            omega_mean: f.omega,
            noise: white,
            amplitude: amp,
            variability: self.cfg.cycle_variability,
        };
        let same_channel = self.channel.is_some_and(|c| c.weights == w);
        let keep = self.estimate.state == LockState::Locked && same_channel;
        match self.tracker.as_mut() {
            Some(tr) if keep && !tr.diverged() => tr.rebase(shape),
            _ => {
                let t_last = self.window.newest_t().unwrap_or(f.t_ref_ns);
                let dt = elapsed_s(f.t_ref_ns, t_last);
                let c01 = psi_omega + dt * f.omega_var;
                self.tracker = Some(Tracker::new(
                    shape,
                    t_last,
                    phase.psi(dt),
                    f.omega,
                    [[phase.psi_var(dt), c01], [c01, f.omega_var]],
                    cov[0][0],
                    if amp > 0.0 {
                        (channel.amplitude_std / amp).powi(2)
                    } else {
                        1.0
                    },
                ));
            }
        }
        self.shape = Some(ensemble::Shape {
            coef: cc,
            terms: f.terms,
            phi_c,
            phase,
            weights: w,
            mask,
        });
        self.ensemble = None;
        self.batch_nis = 1.0;
        self.channel = Some(channel);
        self.batch = Some(batch);
        self.fit = Some(f);
        self.estimate.last_fit_failure = None;
        self.estimate.last_fit_iterations = f.iterations;
    }

    /// Recompute the ensemble on the window when the motion is quasi-periodic and the last
    /// one is older than `ENSEMBLE_PERIOD_S` (or the shape changed).
    fn refresh_ensemble(&mut self, now: u64) {
        let Some(shape) = self.shape.filter(|_| self.use_tracker) else {
            self.ensemble = None;
            return;
        };
        let fresh = self.ensemble.is_some_and(|en| {
            now >= en.t_ns && ((now - en.t_ns) as f64) < s_to_ns_f64(ENSEMBLE_PERIOD_S)
        });
        if !fresh {
            self.ensemble = ensemble::predict(&shape, &self.window, &mut self.sums, now);
        }
    }

    fn build(&mut self, now: u64) {
        self.refresh_ensemble(now);
        if let (Some(shape), Some(batch)) = (&self.shape, &self.batch) {
            let ex = &batch.extrema;
            let v = &ex.value[..ex.n];
            let ptp = v.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                - v.iter().copied().fold(f64::INFINITY, f64::min);
            if ptp > 0.0 {
                self.calib.resolve(now, &self.window, shape, ptp);
            }
        }
        let e = &mut self.estimate;
        e.t_ns = now;
        e.samples = self.window.len();
        e.span_s = match (self.window.oldest_t(), self.window.newest_t()) {
            (Some(a), Some(b)) => ns_to_s(b - a),
            _ => 0.0,
        };
        e.window_overwritten = self.window.overwritten();
        let (Some(f), Some(batch), Some(ch)) = (&self.fit, &self.batch, &self.channel) else {
            e.source = ModelSource::None;
            e.model = None;
            e.extrema_len = 0;
            e.axes = [AxisEstimate::EMPTY; 6];
            e.frequency_hz = 0.0;
            e.frequency_std_hz = 0.0;
            e.normalized_residual = 0.0;
            e.state = if e.state == LockState::Acquiring {
                LockState::Acquiring
            } else {
                LockState::Lost
            };
            return;
        };
        let tracked = self.tracker.filter(|t| self.use_tracker && !t.diverged());
        let ens = self.ensemble.zip(self.shape);
        let (model, omega, omega_std, nis) = match (ens, tracked) {
            (Some((en, sh)), _) => {
                let mut m = *batch;
                m.phase = en.phase_model(&sh);
                m.offset_shift = en.fit.c - sh.coef[0];
                m.scale = en.fit.a;
                // The tracker's innovations judge the fit while it runs; else the ensemble's
                // own backtest errors against the white noise.
                let nis = match tracked {
                    Some(tr) => tr.nis(),
                    None if ch.white > 0.0 => (en.value_rms / ch.white).powi(2),
                    None => self.batch_nis,
                };
                (m, f.omega, f.omega_var.sqrt(), nis)
            }
            (None, Some(tr)) => {
                let mut m = *batch;
                m.phase = tr.phase_model();
                (m.offset_shift, m.scale) = tr.offset_scale();
                (m, m.phase.omega, tr.omega_std(), tr.nis())
            }
            (None, None) => (*batch, f.omega, f.omega_var.sqrt(), self.batch_nis),
        };
        let adaptive = ens.is_some() || tracked.is_some();
        // Quasi-periodic motion locks only on the ensemble's verdict: its recent prediction
        // error must be small beside the amplitude (no rhythm, no lock).
        let predictable = match ens {
            Some((en, _)) => {
                en.value_rms <= self.cfg.lock.max_prediction_error * ch.amplitude * en.fit.a
            }
            None => !self.use_tracker,
        };
        e.source = if ens.is_some() {
            ModelSource::Ensemble
        } else if tracked.is_some() {
            ModelSource::Tracker
        } else {
            ModelSource::Batch
        };
        e.model = Some(model);
        e.frequency_hz = omega / TAU;
        e.frequency_std_hz = omega_std / TAU;
        e.dominant_axis = ch.axis;
        e.dominant_weights = ch.weights;
        e.dominant_direction = ch.target.direction;
        e.normalized_residual = nis.max(0.0).sqrt();
        let dt_now = elapsed_s(model.phase.t0_ns, now);
        let psi_now = model.phase.psi(dt_now);
        let dt_ref = elapsed_s(f.t_ref_ns, now);
        for a in 0..6 {
            let ax = &f.axes[a];
            if !ax.observed {
                e.axes[a] = AxisEstimate::EMPTY;
                continue;
            }
            let (amp, phi, ja, jp) = polar(ax.coef[1], ax.coef[2]);
            let phase_var_ref = pq_form(&ax.cov, jp);
            let phase_var = if adaptive {
                model.phase.psi_var(dt_now)
                    + if ch.weights[a] == 1.0 {
                        0.0
                    } else {
                        phase_var_ref
                    }
            } else {
                let c_po = -(jp[0] * ax.u[1] + jp[1] * ax.u[2]) * f.omega_var;
                phase_var_ref + dt_ref * dt_ref * f.omega_var + 2.0 * dt_ref * c_po
            };
            e.axes[a] = AxisEstimate {
                observed: true,
                amplitude: model.scale * amp,
                amplitude_std: model.scale * pq_form(&ax.cov, ja).sqrt(),
                frequency_hz: omega / TAU,
                frequency_std_hz: if ax.omega_info > 0.0 {
                    1.0 / (ax.omega_info.sqrt() * TAU)
                } else {
                    f64::INFINITY
                },
                phase_rad: wrap_pi(psi_now - model.phi_c + phi),
                phase_std_rad: phase_var.max(0.0).sqrt(),
                offset: ax.coef[0] + model.offset_shift * model.offset_dir[a],
                offset_std: ax.cov[0][0].max(0.0).sqrt(),
                residual_rms: ax.sigma,
                noise_std: ax.sigma_white,
            };
        }
        e.extrema_len = model.next_extrema(
            now,
            self.cfg.extrema_count,
            self.cfg.extremum_tolerance_m,
            &mut e.extrema,
        );
        let lock = &self.cfg.lock;
        let missing = self
            .last_seen_ns
            .is_none_or(|t| ns_to_s(now.saturating_sub(t)) > self.cfg.missing_timeout_s);
        let period = TAU / omega;
        // A frequency pinned to an edge of the band is no rhythm within it.
        let [lo, hi] = self.cfg.band_hz;
        let inside_band =
            f.omega > TAU * lo * (1.0 + BAND_EDGE) && f.omega < TAU * hi * (1.0 - BAND_EDGE);
        let good = !missing
            && e.span_s >= lock.min_cycles * period
            && ch.amplitude >= lock.min_amplitude_snr * ch.amplitude_std
            && f.omega_var.sqrt() <= lock.max_relative_frequency_std * f.omega
            && e.normalized_residual <= lock.max_normalized_residual
            && predictable
            && inside_band
            && e.extrema_len > 0;
        e.state = if good {
            LockState::Locked
        } else if e.state == LockState::Acquiring {
            LockState::Acquiring
        } else {
            LockState::Lost
        };
        // The ensemble's σ, scaled by how its published predictions have fared (the
        // history keeps the unscaled σ, so the scale never feeds on itself).
        if ens.is_some() {
            if e.state == LockState::Locked {
                self.calib.record(now, &e.extrema[0], period);
            }
            let k = self.calib.scale();
            for x in &mut e.extrema[..e.extrema_len] {
                x.t_std_s *= k;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::montecarlo::{
        BreathingScenario, Camera, StationaryScenario, run_breathing, run_stationary,
    };
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const T0: f64 = 1000.0;
    const Z_ONLY: u8 = 0b100;

    fn ns(t: f64) -> u64 {
        s_to_ns(t)
    }

    fn camera(noise: f64, axes: u8) -> Camera {
        Camera {
            noise,
            axes,
            ..Camera::REFERENCE
        }
    }

    fn observe(
        cam: Camera,
        seed: u64,
        dur: f64,
        truth: &dyn Fn(f64) -> [f64; 6],
    ) -> Vec<Observation> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut v = Vec::new();
        cam.observe(&mut rng, T0, dur, truth, &mut v);
        v
    }

    fn run(cfg: EstimatorConfig, obs: &[Observation]) -> (Estimator, Estimate) {
        let mut e = Estimator::new(cfg).unwrap();
        for o in obs {
            e.push(o).unwrap();
        }
        let now = obs.last().unwrap().t_ns;
        let est = *e.refit_now(now);
        (e, est)
    }

    #[test]
    fn a_marker_that_does_not_move_is_still_and_one_that_starts_moving_is_not() {
        let cam = camera(0.001, crate::vision::ALL_AXES_VALID);
        let rest = |_: f64| [0.01, -0.02, -0.1, 0.0, 0.0, 0.0];
        let (mut est, e) = run(EstimatorConfig::default(), &observe(cam, 3, 30.0, &rest));
        assert_eq!(e.state, LockState::Still);
        assert_eq!(
            crate::sync::MotionForecast::displacement(&e, e.t_ns),
            Some([0.0; 3])
        );
        // 25 mm at 0.2 Hz from then on: the last 10 s are no longer still.
        let moving = |t: f64| {
            [
                0.01 + 0.025 * (TAU * 0.2 * (t - T0 - 30.0)).sin(),
                -0.02,
                -0.1,
                0.0,
                0.0,
                0.0,
            ]
        };
        let mut obs = Vec::new();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        cam.observe(&mut rng, T0 + 30.0, 12.0, &moving, &mut obs);
        for o in &obs {
            est.push(o).unwrap();
        }
        let e = *est.refit_now(obs.last().unwrap().t_ns);
        assert_ne!(e.state, LockState::Still);
    }

    #[test]
    fn recovers_a_noiseless_multi_axis_signal_exactly() {
        let w = TAU * 0.3;
        let truth = |t: f64| {
            let th = w * (t - T0);
            [
                0.01 + 0.02 * (th + 0.4).sin(),
                -0.005 + 0.008 * (th - 1.0).sin() + 0.002 * (2.0 * th + 0.3).sin(),
                0.0,
                0.0,
                0.05 * (th + 2.0).sin(),
                0.0,
            ]
        };
        let obs = observe(camera(0.0, 0b01_0011), 1, 40.0, &truth);
        let (_, e) = run(EstimatorConfig::default(), &obs);
        assert_eq!(e.state, LockState::Locked);
        assert!((e.frequency_hz - 0.3).abs() < 1e-9, "{}", e.frequency_hz);
        let t = ns_to_s(e.t_ns);
        let th = w * (t - T0);
        let x = &e.axes[0];
        assert!((x.amplitude - 0.02).abs() < 1e-9 && (x.offset - 0.01).abs() < 1e-9);
        assert!(wrap_pi(x.phase_rad - (th + 0.4)).abs() < 1e-7);
        assert!((e.axes[1].amplitude - 0.008).abs() < 1e-9);
        assert!((e.axes[4].amplitude - 0.05).abs() < 1e-9);
        assert!(!e.axes[2].observed && !e.axes[3].observed);
        // The dominant direction is that of the translation (metres), never pitch (radians,
        // 0.05 > 0.02 as numbers): the principal axis of the (x, y) samples, computed here in
        // closed form from the truth at the camera's sample times.
        let (mut sxx, mut syy, mut sxy, mut mx, mut my) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for o in &obs {
            let q = truth(ns_to_s(o.t_ns));
            (mx, my) = (mx + q[0], my + q[1]);
        }
        let n = obs.len() as f64;
        (mx, my) = (mx / n, my / n);
        for o in &obs {
            let q = truth(ns_to_s(o.t_ns));
            let (dx, dy) = (q[0] - mx, q[1] - my);
            (sxx, syy, sxy) = (sxx + dx * dx, syy + dy * dy, sxy + dx * dy);
        }
        let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
        let d = e.dominant_direction;
        assert_eq!(e.dominant_axis, 0);
        assert!(
            (d[0] - angle.cos()).abs() < 1e-9 && (d[1] - angle.sin()).abs() < 1e-9 && d[2] == 0.0,
            "{d:?} vs {angle}"
        );
        assert_eq!(e.dominant_weights[3..], [0.0; 3]);
        for dt in [0.0, 0.7, 3.1] {
            let p = e.predict(ns(t + dt)).unwrap();
            let q = truth(t + dt);
            for a in [0, 1, 4] {
                assert!((p[a] - q[a]).abs() < 1e-8, "axis {a}: {} vs {}", p[a], q[a]);
            }
        }
        // Extrema of the target along d: the centre of the dwell (on this asymmetric shape a
        // hair off the stationary point: measured 0.3 % of the peak speed there), the right
        // curvature, the right position.
        let peak_speed = w * 0.02_f64.hypot(0.008 + 2.0 * 0.002);
        let along = |t: f64| {
            let q = truth(t);
            d[0] * q[0] + d[1] * q[1]
        };
        for x in e.extrema() {
            let tx = ns_to_s(x.t_ns);
            let h = 1e-3;
            let slope = (along(tx + h) - along(tx - h)) / (2.0 * h);
            let curv = along(tx + h) + along(tx - h) - 2.0 * along(tx);
            assert!(slope.abs() < 0.01 * peak_speed, "{x:?}: slope {slope}");
            assert_eq!(curv < 0.0, x.kind == ExtremumKind::Max, "{x:?}");
            assert!((x.position - along(tx)).abs() < 1e-9, "{x:?}");
            assert!(x.window_ns[0] < x.t_ns && x.t_ns < x.window_ns[1]);
        }
        assert_eq!(e.extrema().len(), 4);
    }

    #[test]
    fn frequency_and_extremum_errors_are_near_the_crb() {
        // Small but fixed-seed: 16 trials of the reference case on one axis.
        let s = StationaryScenario {
            camera: camera(0.001, Z_ONLY),
            ..StationaryScenario::REFERENCE
        };
        let r = run_stationary(&s, &EstimatorConfig::default(), 16, 7).unwrap();
        assert_eq!(r.locked_trials, 16);
        assert!((r.frequency_crb_std_hz - 1.8e-5).abs() < 0.2e-5, "{r:?}");
        assert!(r.frequency_ratio < 1.4 && r.frequency_ratio > 0.6, "{r:?}");
        assert!(r.extremum_ratio < 1.4 && r.extremum_ratio > 0.6, "{r:?}");
        // The reported standard errors are the Fisher ones: close to the bound.
        assert!(
            (r.frequency_reported_std_hz / r.frequency_crb_std_hz - 1.0).abs() < 0.15,
            "{r:?}"
        );
        assert!(
            (r.extremum_reported_std_s / r.extremum_crb_std_s - 1.0).abs() < 0.25,
            "{r:?}"
        );
    }

    #[test]
    fn outliers_are_downweighted() {
        let w = TAU * 0.25;
        let truth = |t: f64| [0.0, 0.0, 0.02 * (w * t).sin(), 0.0, 0.0, 0.0];
        let mut obs = observe(camera(0.001, Z_ONLY), 3, 60.0, &truth);
        let clean = run(EstimatorConfig::default(), &obs).1;
        for (i, o) in obs.iter_mut().enumerate() {
            if i % 17 == 0 {
                o.pose[2] += if i % 34 == 0 { 0.03 } else { -0.05 };
            }
        }
        let (_, e) = run(EstimatorConfig::default(), &obs);
        assert_eq!(e.state, LockState::Locked);
        let err = (e.frequency_hz - 0.25).abs();
        assert!(
            err < 4.0 * clean.frequency_std_hz,
            "{err} vs {}",
            clean.frequency_std_hz
        );
        assert!(
            (e.axes[2].amplitude - 0.02).abs() < 4e-4,
            "{}",
            e.axes[2].amplitude
        );
        // A plain least-squares fit (huge Huber threshold) is visibly worse on amplitude noise.
        let ls = EstimatorConfig {
            huber_k: 100.0,
            ..EstimatorConfig::default()
        };
        let (_, l) = run(ls, &obs);
        assert!(l.axes[2].residual_rms > 2.0 * e.axes[2].residual_rms);
    }

    #[test]
    fn zero_amplitude_axis_and_similar_axes() {
        let w = TAU * 0.2;
        let truth = |t: f64| {
            [
                0.020 * (w * t).sin(),
                0.022 * (w * t + 1.0).sin(),
                0.0,
                0.0,
                0.0,
                0.0,
            ]
        };
        let obs = observe(camera(0.001, 0b111), 5, 60.0, &truth);
        let (_, e) = run(EstimatorConfig::default(), &obs);
        assert_eq!(e.state, LockState::Locked);
        assert_eq!(e.dominant_axis, 1);
        let z = &e.axes[2];
        assert!(z.observed && z.amplitude < 4.0 * z.amplitude_std, "{z:?}");
        assert!(z.frequency_std_hz > 100.0 * e.frequency_std_hz);
        // Two informative axes: the joint frequency is better than either alone.
        assert!(e.frequency_std_hz < e.axes[0].frequency_std_hz);
        assert!(e.frequency_std_hz < e.axes[1].frequency_std_hz);
        assert!((e.frequency_hz - 0.2).abs() < 4.0 * e.frequency_std_hz);
        // Principal direction: the dominant channel lies in the x–y plane, mostly along y.
        let cfg = EstimatorConfig {
            dominant: DominantMethod::PrincipalDirection,
            ..EstimatorConfig::default()
        };
        let (_, p) = run(cfg, &obs);
        let d = p.dominant_weights;
        assert!(d[2].abs() < 0.05 && d[0] > 0.3 && d[1] > 0.6, "{d:?}");
        assert!(((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) - 1.0).abs() < 1e-9);
        assert_eq!(p.state, LockState::Locked);
    }

    #[test]
    fn marker_loss_is_lost_and_recovers() {
        let w = TAU * 0.25;
        let truth = |t: f64| [0.0, 0.0, 0.02 * (w * t).sin(), 0.0, 0.0, 0.0];
        let obs = observe(camera(0.001, Z_ONLY), 9, 40.0, &truth);
        let (mut est, e) = run(EstimatorConfig::default(), &obs);
        assert_eq!(e.state, LockState::Locked);
        let t_end = obs.last().unwrap().t_ns;
        // Frames keep arriving but without the marker.
        for k in 1..=15u64 {
            let t = t_end + k * 66_666_667;
            est.push(&Observation {
                seq: 0,
                t_ns: t,
                pose: [0.0; 6],
                valid: 0,
                quality: 0.0,
            })
            .unwrap();
            est.update(t);
        }
        assert_eq!(est.estimate().state, LockState::Lost);
        // The marker comes back; an update per frame, as the estimator thread does: the
        // cold refit spreads over a few of them, after at most one refit period.
        let back = observe(camera(0.001, Z_ONLY), 10, 5.0, &|t| truth(t + 42.0));
        let mut locked_after = None;
        for o in back {
            let o = Observation {
                t_ns: o.t_ns + ns(42.0),
                ..o
            };
            est.push(&o).unwrap();
            if est.update(o.t_ns).state == LockState::Locked && locked_after.is_none() {
                locked_after = Some(ns_to_s(o.t_ns - t_end) - 2.0);
            }
        }
        let wait = locked_after.expect("locks again");
        // The periodogram's frame, one per iteration, the finish's.
        let frames = 2.0 + est.config().max_iterations as f64;
        assert!(
            wait < 1.0 + frames / 15.0,
            "{wait} s after the marker's return"
        );
        assert_eq!(est.estimate().state, LockState::Locked);
    }

    /// A cold refit spread over updates: one stage per call (the periodogram, one fit
    /// iteration each, the finish), nothing published before the fit has finished, and then
    /// exactly the estimate of the same refit run whole.
    #[test]
    fn a_cold_refit_over_several_updates_publishes_the_whole_refit_once_converged() {
        let w = TAU * 0.27;
        let truth = |t: f64| {
            let s = (w * t).sin();
            [0.004 * s, 0.002 * s, 0.02 * s, 0.01 * s, 0.0, 0.003 * s]
        };
        let mut obs = observe(
            camera(0.001, crate::vision::ALL_AXES_VALID),
            21,
            60.0,
            &truth,
        );
        // Outliers, so that the IRLS has weights to move.
        for o in obs.iter_mut().step_by(37) {
            o.pose[2] += 0.015;
        }
        let mut whole = Estimator::new(EstimatorConfig::default()).unwrap();
        for o in &obs {
            whole.push(o).unwrap();
        }
        let mut steps = whole.clone();
        let now = obs.last().unwrap().t_ns;
        let want = *whole.refit_now(now);
        assert_eq!(want.state, LockState::Locked);
        assert!(
            want.last_fit_iterations >= 3,
            "{}",
            want.last_fit_iterations
        );
        let mut calls = 0;
        while steps.estimate().state != LockState::Locked && calls < 100 {
            let e = steps.update(now);
            calls += 1;
            if e.state != LockState::Locked {
                assert_eq!(e.model, None, "published before converging, call {calls}");
                assert_eq!(e.state, LockState::Acquiring);
            }
        }
        // The periodogram's call, one call per iteration, the finish's (which installs).
        assert_eq!(calls, 2 + want.last_fit_iterations);
        assert_eq!(*steps.estimate(), want);
        assert_eq!(want.refits, 1);
        assert_eq!(want.cold_refits, 1);
    }

    /// A warm refit spread over updates: the previous model stays published while it runs
    /// (its start in the call where it is due, one iteration per call, the finish), and then
    /// the estimate is exactly that of the same refit run whole.
    #[test]
    fn a_warm_refit_over_several_updates_publishes_the_whole_refit_once_finished() {
        let w = TAU * 0.27;
        let truth = |t: f64| {
            let s = (w * t).sin();
            [0.004 * s, 0.002 * s, 0.02 * s, 0.01 * s, 0.0, 0.003 * s]
        };
        let all = crate::vision::ALL_AXES_VALID;
        let mut obs = observe(camera(0.001, all), 22, 60.0, &truth);
        for o in obs.iter_mut().step_by(37) {
            o.pose[2] += 0.015;
        }
        let (mut est, first) = run(EstimatorConfig::default(), &obs);
        assert_eq!(first.state, LockState::Locked);
        // 3 s more of the same motion: the warm refit moves the fit a little.
        let later = observe(camera(0.001, all), 23, 3.0, &|t| truth(t + 60.0));
        for o in &later {
            est.push(&Observation {
                t_ns: o.t_ns + ns(60.0),
                ..*o
            })
            .unwrap();
        }
        let now = later.last().unwrap().t_ns + ns(60.0);
        let mut whole = est.clone();
        let want = *whole.refit_now(now);
        assert_eq!(
            (want.state, want.refits, want.cold_refits),
            (LockState::Locked, 2, 1)
        );
        let mut calls = 0;
        while (est.estimate().refits < 2 || est.estimate().model != want.model) && calls < 100 {
            let e = est.update(now);
            calls += 1;
            if e.model != want.model {
                // Still the first refit's model, rebuilt at `now`.
                assert_eq!(e.frequency_hz, first.frequency_hz, "call {calls}");
                assert_eq!(e.state, LockState::Locked);
            }
        }
        // The start's call, one call per iteration, the finish's (which installs).
        assert_eq!(calls, 2 + want.last_fit_iterations);
        assert_ne!(want.frequency_hz, first.frequency_hz);
        assert_eq!(*est.estimate(), want);
    }

    #[test]
    fn acquiring_until_enough_cycles() {
        let w = TAU * 0.25;
        let obs = observe(camera(0.001, Z_ONLY), 11, 6.0, &|t| {
            [0.0, 0.0, 0.02 * (w * t).sin(), 0.0, 0.0, 0.0]
        });
        let (_, e) = run(
            EstimatorConfig {
                lock: LockConfig {
                    min_cycles: 3.0,
                    ..LockConfig::default()
                },
                ..EstimatorConfig::default()
            },
            &obs,
        );
        assert_eq!(e.state, LockState::Acquiring);
        assert!(e.predict(0).is_some());
        let mut empty = Estimator::new(EstimatorConfig::default()).unwrap();
        let e = empty.update(ns(T0));
        assert_eq!(
            (e.state, e.source, e.extrema().len()),
            (LockState::Acquiring, ModelSource::None, 0)
        );
        assert!(e.predict(ns(T0)).is_none());
    }

    #[test]
    fn rejects_bad_observations_and_config() {
        let mut e = Estimator::new(EstimatorConfig::default()).unwrap();
        let o = Observation {
            seq: 0,
            t_ns: 10,
            pose: [0.0; 6],
            valid: 0x3f,
            quality: 1.0,
        };
        e.push(&o).unwrap();
        assert_eq!(
            e.push(&o),
            Err(PushError::NotIncreasing {
                t_ns: 10,
                last_ns: 10
            })
        );
        let mut bad = Observation { t_ns: 20, ..o };
        bad.pose[1] = f64::NAN;
        assert_eq!(e.push(&bad), Err(PushError::NotFinite { axis: "y" }));
        // An invalid axis may hold anything.
        bad.valid = 0b11_1101;
        assert!(e.push(&bad).is_ok());
        let err = Estimator::new(EstimatorConfig {
            window_s: 0.0,
            ..EstimatorConfig::default()
        })
        .unwrap_err();
        assert_eq!(err.key, "window_s");
        assert!(err.to_string().starts_with("estimator.window_s:"));
    }

    #[test]
    fn quasi_periodic_breathing_is_followed_better_than_by_a_fixed_fit_with_a_calibrated_sigma() {
        let s = BreathingScenario {
            camera: camera(0.001, Z_ONLY),
            duration_s: 60.0,
            predict_every_s: 1.5,
            ..BreathingScenario::REFERENCE
        };
        let r = run_breathing(&s, &EstimatorConfig::default(), 1, 3).unwrap();
        assert!(r.locked_fraction > 0.9, "{r:?}");
        assert!(r.tracker_fraction > 0.9, "{r:?}");
        assert!(r.improvement > 1.5, "{r:?}");
        // The ensemble's σ is calibrated (the old tracker's was 2.5–3.5× too small).
        assert!(r.sigma_ratio > 0.7 && r.sigma_ratio < 1.4, "{r:?}");
    }

    #[test]
    fn stationary_motion_stays_on_the_batch_fit() {
        let w = TAU * 0.25;
        let obs = observe(camera(0.001, Z_ONLY), 12, 60.0, &|t| {
            [0.0, 0.0, 0.02 * (w * t).sin(), 0.0, 0.0, 0.0]
        });
        let (_, e) = run(EstimatorConfig::default(), &obs);
        assert_eq!(e.source, ModelSource::Batch);
        assert!(e.whiteness_ratio < 1.15, "{}", e.whiteness_ratio);
        assert!(e.normalized_residual < 1.5);
    }
}
