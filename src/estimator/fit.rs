//! The batch fit: offset + harmonic series with one frequency shared by all axes, by variable
//! projection with Gauss–Newton on ω and Huber IRLS, on the actual uneven sample times.
//!
//! Owns the numerics of one refit over the window and the Fisher-information covariance of
//! its parameters. For a fixed ω each axis' offset and cos/sin coefficients are linear and
//! solved exactly; the ω step uses the variable-projection (Schur complement) Gauss–Newton
//! step summed over axes, each axis weighted by 1/σ². Works in `FitData`, scratch allocated
//! once by the estimator, so a refit does not allocate.

use super::linalg::{Cholesky, MAX_M, Mat, Vector};
use super::window::SampleWindow;
use crate::rt::clock::elapsed_s;
use serde::Serialize;
use std::f64::consts::{FRAC_PI_4, TAU};

/// Most harmonic terms (fundamental included).
pub(super) const MAX_TERMS: usize = (MAX_M - 1) / 2;
/// Smallest noise standard deviation assumed (1 nm / 1 nrad): keeps weights finite on
/// noiseless input.
pub(super) const SIGMA_FLOOR: f64 = 1e-9;
/// Gauss–Newton stops when the ω step is below this fraction of its standard error.
const STEP_TOLERANCE: f64 = 0.05;
/// Accepted step (in standard errors) at the iteration limit.
const LAST_STEP_TOLERANCE: f64 = 0.1;
/// IRLS stops when no Huber weight changes by more than this.
const WEIGHT_TOLERANCE: f64 = 5e-2;
/// MAD → standard deviation for Gaussian data.
const MAD_TO_SIGMA: f64 = 1.482_602_218_505_602;

/// Why a refit produced no model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FitFailure {
    /// Fewer valid samples (or less span) than the model has parameters.
    TooFewSamples,
    /// The periodogram found no peak in the band.
    NoPeak,
    /// The normal equations were not positive definite.
    Singular,
    /// The frequency iteration did not converge within `max_iterations`.
    NotConverged,
    /// The fitted frequency left the configured band.
    OutOfBand,
}

/// Scratch arrays for one refit, sized at construction.
#[derive(Debug, Clone)]
pub(super) struct FitData {
    pub(super) n: usize,
    pub(super) t_ref_ns: u64,
    pub(super) t: Vec<f64>,
    pub(super) mask: Vec<u8>,
    pub(super) y: [Vec<f64>; 6],
    pub(super) w: [Vec<f64>; 6],
    pub(super) r: [Vec<f64>; 6],
    pub(super) basis: Vec<[f64; 2 * MAX_TERMS]>,
    /// Bit patterns of non-negative values to take a median of (see [`median_of_bits`]).
    pub(super) tmp: Vec<u64>,
    pub(super) valid_count: [usize; 6],
}

impl FitData {
    pub(super) fn new(capacity: usize) -> Self {
        let v = || vec![0.0; capacity];
        FitData {
            n: 0,
            t_ref_ns: 0,
            t: v(),
            mask: vec![0; capacity],
            y: [v(), v(), v(), v(), v(), v()],
            w: [v(), v(), v(), v(), v(), v()],
            r: [v(), v(), v(), v(), v(), v()],
            basis: vec![[0.0; 2 * MAX_TERMS]; capacity],
            tmp: vec![0; capacity],
            valid_count: [0; 6],
        }
    }

    /// Copy the window in, with times in seconds relative to the middle of its span.
    pub(super) fn load(&mut self, win: &SampleWindow) {
        self.n = win.len().min(self.t.len());
        self.valid_count = [0; 6];
        let (Some(t0), Some(t1)) = (win.oldest_t(), win.newest_t()) else {
            return;
        };
        self.t_ref_ns = t0 + (t1 - t0) / 2;
        for i in 0..self.n {
            let (t_ns, y, valid) = win.get(i);
            self.t[i] = elapsed_s(self.t_ref_ns, t_ns);
            self.mask[i] = valid;
            for a in 0..6 {
                let seen = valid & (1 << a) != 0;
                // Zero where unseen, so the fit's sums need no branch on validity.
                self.y[a][i] = if seen { y[a] } else { 0.0 };
                self.valid_count[a] += usize::from(seen);
            }
        }
    }

    pub(super) fn span_s(&self) -> f64 {
        if self.n < 2 {
            0.0
        } else {
            self.t[self.n - 1] - self.t[0]
        }
    }

    fn fill_basis(&mut self, omega: f64, terms: usize) {
        for i in 0..self.n {
            let (s1, c1) = (omega * self.t[i]).sin_cos();
            harmonics(&mut self.basis[i], c1, s1, stored_harmonics(terms));
        }
    }

    /// The basis at ω + `step` from the basis at ω: each fundamental phasor turns by
    /// `step · t` (|step · t| ≤ π/4, a short series instead of a libm call).
    fn rotate_basis(&mut self, step: f64, terms: usize) {
        for i in 0..self.n {
            let (s, c) = sin_cos_small(step * self.t[i]);
            let b = &mut self.basis[i];
            let (c1, s1) = (b[0] * c - b[1] * s, b[1] * c + b[0] * s);
            harmonics(b, c1, s1, stored_harmonics(terms));
        }
    }
}

/// (sin x, cos x) for |x| ≤ π/4 by their Taylor series to x¹⁷ and x¹⁸ (truncation below
/// 1e-19), branch-free so that a loop over samples vectorises.
#[inline]
fn sin_cos_small(x: f64) -> (f64, f64) {
    let x2 = x * x;
    let mut s = 1.0;
    for k in [272.0, 210.0, 156.0, 110.0, 72.0, 42.0, 20.0, 6.0] {
        s = 1.0 - x2 / k * s;
    }
    let mut c = 1.0;
    for k in [306.0, 240.0, 182.0, 132.0, 90.0, 56.0, 30.0, 12.0, 2.0] {
        c = 1.0 - x2 / k * c;
    }
    (x * s, c)
}

/// Harmonics the basis holds for a model of `terms`: up to 2 · `terms` when they fit, so the
/// products of the model's harmonics are there as sums (see [`normal_equations_5`]).
fn stored_harmonics(terms: usize) -> usize {
    (2 * terms).min(MAX_TERMS)
}

/// `b` = [cos ωt, sin ωt, cos 2ωt, sin 2ωt, …] from the fundamental (c1, s1).
#[inline]
fn harmonics(b: &mut [f64; 2 * MAX_TERMS], c1: f64, s1: f64, terms: usize) {
    b[0] = c1;
    b[1] = s1;
    for h in 1..terms {
        let (c, s) = (b[2 * h - 2], b[2 * h - 1]);
        b[2 * h] = c * c1 - s * s1;
        b[2 * h + 1] = s * c1 + c * s1;
    }
}

/// Parameters of a refit.
#[derive(Debug, Clone, Copy)]
pub(super) struct FitParams {
    pub(super) terms: usize,
    pub(super) huber_k: f64,
    pub(super) max_iterations: usize,
    pub(super) omega_band: (f64, f64),
}

/// One axis of a batch fit. Coefficients are `[c, p1, q1, p2, q2, …]` of
/// `y = c + Σ_h p_h cos(h ω t) + q_h sin(h ω t)`, t in s from `BatchFit::t_ref_ns`.
#[derive(Debug, Clone, Copy)]
pub(super) struct AxisFit {
    pub(super) observed: bool,
    pub(super) n: usize,
    pub(super) coef: Vector,
    /// Covariance of `coef`, the frequency's uncertainty included.
    pub(super) cov: Mat,
    /// `cov(coef, ω) = −u · var(ω)`.
    pub(super) u: Vector,
    /// Weighted residual standard deviation.
    pub(super) sigma: f64,
    /// Noise standard deviation from successive residual differences (white part).
    pub(super) sigma_white: f64,
    /// This axis' own Fisher information on ω (rad/s)⁻².
    pub(super) omega_info: f64,
    /// Von Neumann ratio of the residuals: mean square over half the mean square successive
    /// difference; ≈ 1 for white residuals, large when a slow misfit dominates.
    pub(super) von_neumann: f64,
}

impl AxisFit {
    const EMPTY: AxisFit = AxisFit {
        observed: false,
        n: 0,
        coef: [0.0; MAX_M],
        cov: [[0.0; MAX_M]; MAX_M],
        u: [0.0; MAX_M],
        sigma: 0.0,
        sigma_white: 0.0,
        omega_info: 0.0,
        von_neumann: 0.0,
    };
}

/// The result of one refit.
#[derive(Debug, Clone, Copy)]
pub(super) struct BatchFit {
    pub(super) t_ref_ns: u64,
    pub(super) omega: f64,
    pub(super) omega_var: f64,
    pub(super) terms: usize,
    pub(super) iterations: usize,
    pub(super) axes: [AxisFit; 6],
}

impl BatchFit {
    pub(super) fn m(&self) -> usize {
        1 + 2 * self.terms
    }
}

/// Median of non-negative values given as their bit patterns (`f64::to_bits`; reorders
/// them). For x, y ≥ 0 the patterns order as the values do (NaN above everything, as in
/// `f64::total_cmp`), so the integer selection picks the same value, with cheaper
/// comparisons. `v` must not be empty.
fn median_of_bits(v: &mut [u64]) -> f64 {
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable(mid);
    f64::from_bits(*m)
}

fn robust_sigma(d: &mut FitData, a: usize) -> f64 {
    let mut k = 0;
    for i in 0..d.n {
        if d.mask[i] & (1 << a) != 0 {
            d.tmp[k] = d.r[a][i].abs().to_bits();
            k += 1;
        }
    }
    if k == 0 {
        return SIGMA_FLOOR;
    }
    (MAD_TO_SIGMA * median_of_bits(&mut d.tmp[..k])).max(SIGMA_FLOOR)
}

/// (robust white-noise σ from successive residual differences, von Neumann ratio).
fn whiteness(d: &mut FitData, a: usize) -> (f64, f64) {
    let mut k = 0;
    let mut prev: Option<f64> = None;
    let (mut sum_r2, mut sum_d2, mut nr) = (0.0, 0.0, 0usize);
    for i in 0..d.n {
        if d.mask[i] & (1 << a) != 0 {
            let r = d.r[a][i];
            sum_r2 += r * r;
            nr += 1;
            if let Some(p) = prev {
                d.tmp[k] = (r - p).abs().to_bits();
                sum_d2 += (r - p) * (r - p);
                k += 1;
            }
            prev = Some(r);
        }
    }
    if k == 0 {
        return (SIGMA_FLOOR, 1.0);
    }
    let sigma = (MAD_TO_SIGMA * median_of_bits(&mut d.tmp[..k]) / std::f64::consts::SQRT_2)
        .max(SIGMA_FLOOR);
    let floor = SIGMA_FLOOR * SIGMA_FLOOR;
    let ratio = (sum_r2 / nr as f64 + floor) / (0.5 * sum_d2 / k as f64 + floor);
    (sigma, ratio)
}

/// Huber weights from the residuals of a previous fit evaluated on the current samples.
/// Leaves the basis at the previous fit's frequency (its coefficients are moved to this
/// window's time reference instead of its phasors to the previous one's).
fn prior_weights(d: &mut FitData, f: &BatchFit, k: f64, active: &[bool; 6]) {
    let shift = elapsed_s(f.t_ref_ns, d.t_ref_ns);
    d.fill_basis(f.omega, f.terms);
    for a in (0..6).filter(|&a| active[a] && f.axes[a].observed) {
        let c = &f.axes[a].coef;
        let mut cs = [0.0; MAX_M];
        cs[0] = c[0];
        for h in 0..f.terms {
            // p cos hω(t+δ) + q sin hω(t+δ) = (pC + qS) cos hωt + (qC − pS) sin hωt.
            let (sn, cn) = ((h + 1) as f64 * f.omega * shift).sin_cos();
            let (pc, qc) = (c[1 + 2 * h], c[2 + 2 * h]);
            cs[1 + 2 * h] = pc * cn + qc * sn;
            cs[2 + 2 * h] = qc * cn - pc * sn;
        }
        let lim = k * f.axes[a].sigma.max(SIGMA_FLOOR);
        let bit = 1u8 << a;
        for i in 0..d.n {
            if d.mask[i] & bit != 0 {
                let b = &d.basis[i];
                let mut yhat = cs[0];
                for h in 0..f.terms {
                    yhat += cs[1 + 2 * h] * b[2 * h] + cs[2 + 2 * h] * b[2 * h + 1];
                }
                d.w[a][i] = huber(d.y[a][i] - yhat, lim);
            }
        }
    }
}

/// Huber weight of a residual `r` at clip level `clip`.
#[inline]
fn huber(r: f64, clip: f64) -> f64 {
    let r = r.abs();
    if r > clip { clip / r } else { 1.0 }
}

/// Set axis `a`'s Huber weights from its residuals; the largest weight change.
fn huber_weights(d: &mut FitData, a: usize, clip: f64) -> f64 {
    let mut change: f64 = 0.0;
    let bit = 1u8 << a;
    for i in 0..d.n {
        if d.mask[i] & bit != 0 {
            let w = huber(d.r[a][i], clip);
            change = change.max((w - d.w[a][i]).abs());
            d.w[a][i] = w;
        }
    }
    change
}

#[derive(Debug, Clone, Copy)]
struct AxisWork {
    chol: Cholesky,
    coef: Vector,
    u: Vector,
    s_raw: f64,
    gr: f64,
}

/// A fit in progress, starting at `omega0` (rad/s): [`FitRun::start`], then
/// [`FitRun::iterate`] until it converges, then [`FitRun::finish`]. It holds what one
/// Gauss–Newton/IRLS iteration hands to the next, so that a caller can spread the stages over
/// several calls (each a bounded amount of work: an iteration is one normal-equation pass and
/// one residual pass per axis). Holds no reference to the
/// [`FitData`]: the caller passes the same, unchanged data to every call.
#[derive(Debug, Clone, Copy)]
pub(super) struct FitRun {
    p: FitParams,
    active: [bool; 6],
    /// Huber scale per axis, once known (from the prior, or after the first solve).
    sigma: Option<[f64; 6]>,
    /// The frequency the basis holds, if any.
    basis_at: Option<f64>,
    max_step: f64,
    /// |t| ≤ t_max in the window, so a clamped step turns no phasor by more than π/4.
    t_max: f64,
    omega: f64,
    work: [Option<AxisWork>; 6],
    iterations: usize,
}

impl FitRun {
    /// Check the data and set the initial weights. A `prior` fit (warm start) sets the Huber
    /// scale and the initial Huber weights from its residuals on the new window, so the IRLS
    /// starts converged; without it the scale comes from the residual MAD after the first
    /// solve.
    pub(super) fn start(
        d: &mut FitData,
        omega0: f64,
        p: &FitParams,
        prior: Option<&BatchFit>,
    ) -> Result<FitRun, FitFailure> {
        let m = 1 + 2 * p.terms;
        let n = d.n;
        let span = d.span_s();
        let active: [bool; 6] = std::array::from_fn(|a| d.valid_count[a] >= m + 3);
        if span <= 0.0 || !active.contains(&true) {
            return Err(FitFailure::TooFewSamples);
        }
        for a in 0..6 {
            for i in 0..n {
                d.w[a][i] = f64::from((d.mask[i] >> a) & 1);
            }
        }
        let sigma = prior.map(|f| f.axes.map(|a| a.sigma.max(SIGMA_FLOOR)));
        let mut basis_at = None;
        if let Some(f) = prior {
            prior_weights(d, f, p.huber_k, &active);
            basis_at = (f.terms >= p.terms).then_some(f.omega);
        }
        Ok(FitRun {
            p: *p,
            active,
            sigma,
            basis_at,
            max_step: 0.25 * TAU / span,
            t_max: d.t[0].abs().max(d.t[n - 1].abs()),
            omega: omega0,
            work: [None; 6],
            iterations: 0,
        })
    }

    /// One iteration: every active axis solved at the current ω (and its Huber weights
    /// updated), then the ω step. `Ok(true)` once converged (call [`FitRun::finish`]),
    /// `Ok(false)` after a step; [`FitFailure::NotConverged`] after the last allowed one.
    pub(super) fn iterate(&mut self, d: &mut FitData) -> Result<bool, FitFailure> {
        let p = &self.p;
        let m = 1 + 2 * p.terms;
        self.iterations += 1;
        let omega = self.omega;
        match self.basis_at {
            Some(at) if at == omega => {}
            Some(at) if (omega - at).abs() * self.t_max <= FRAC_PI_4 => {
                d.rotate_basis(omega - at, p.terms);
            }
            _ => d.fill_basis(omega, p.terms),
        }
        self.basis_at = Some(omega);
        // With a known noise scale each solve also updates its axis' Huber weights.
        let mut weight_change: f64 = 0.0;
        for a in (0..6).filter(|&a| self.active[a]) {
            let clip = self.sigma.map(|s| p.huber_k * s[a]);
            let (wk, change) = solve_axis(d, a, m, clip)?;
            self.work[a] = Some(wk);
            weight_change = weight_change.max(change);
        }
        let sig = match self.sigma {
            Some(s) => s,
            None => {
                let s: [f64; 6] = std::array::from_fn(|a| {
                    if self.active[a] {
                        robust_sigma(d, a)
                    } else {
                        SIGMA_FLOOR
                    }
                });
                for a in (0..6).filter(|&a| self.active[a]) {
                    weight_change = weight_change.max(huber_weights(d, a, p.huber_k * s[a]));
                }
                self.sigma = Some(s);
                s
            }
        };
        let (mut info, mut num) = (0.0, 0.0);
        for a in 0..6 {
            if let Some(wk) = &self.work[a] {
                let s2 = sig[a] * sig[a];
                info += wk.s_raw / s2;
                num += wk.gr / s2;
            }
        }
        if !(info > 0.0 && info.is_finite()) {
            return Err(FitFailure::Singular);
        }
        let step = num / info;
        let z = step.abs() * info.sqrt();
        // On the last iteration a step below a tenth of a standard error is accepted even if
        // the IRLS weights still move (they can cycle on strongly non-sinusoidal residuals).
        if z < STEP_TOLERANCE && weight_change < WEIGHT_TOLERANCE
            || self.iterations == p.max_iterations && z < LAST_STEP_TOLERANCE
        {
            return Ok(true);
        }
        self.omega += step.clamp(-self.max_step, self.max_step);
        if !(self.omega > 0.0) {
            return Err(FitFailure::OutOfBand);
        }
        if self.iterations >= p.max_iterations {
            return Err(FitFailure::NotConverged);
        }
        Ok(false)
    }

    /// The fit at the converged point: final noise levels and covariance (weights from the
    /// last solve). Call only after [`FitRun::iterate`] returned `Ok(true)`.
    pub(super) fn finish(&self, d: &mut FitData) -> Result<BatchFit, FitFailure> {
        let (p, omega, n) = (&self.p, self.omega, d.n);
        let m = 1 + 2 * p.terms;
        if omega < p.omega_band.0 || omega > p.omega_band.1 {
            return Err(FitFailure::OutOfBand);
        }
        let mut axes = [AxisFit::EMPTY; 6];
        let mut info = 0.0;
        for a in 0..6 {
            let Some(wk) = &self.work[a] else { continue };
            let (mut swr, mut sw) = (0.0, 0.0);
            for i in 0..n {
                let w = d.w[a][i];
                swr += w * d.r[a][i] * d.r[a][i];
                sw += w;
            }
            let dof = (sw - m as f64).max(1.0);
            let s = (swr / dof).sqrt().max(SIGMA_FLOOR);
            let ax = &mut axes[a];
            ax.observed = true;
            ax.n = d.valid_count[a];
            ax.coef = wk.coef;
            ax.u = wk.u;
            ax.sigma = s;
            (ax.sigma_white, ax.von_neumann) = whiteness(d, a);
            ax.omega_info = wk.s_raw / (s * s);
            info += ax.omega_info;
        }
        if !(info > 0.0) {
            return Err(FitFailure::Singular);
        }
        let omega_var = 1.0 / info;
        for a in 0..6 {
            let Some(wk) = &self.work[a] else { continue };
            let ax = &mut axes[a];
            let inv = wk.chol.inverse();
            let s2 = ax.sigma * ax.sigma;
            for i in 0..m {
                for j in 0..m {
                    ax.cov[i][j] = s2 * inv[i][j] + ax.u[i] * ax.u[j] * omega_var;
                }
            }
        }
        Ok(BatchFit {
            t_ref_ns: d.t_ref_ns,
            omega,
            omega_var,
            terms: p.terms,
            iterations: self.iterations,
            axes,
        })
    }
}

/// Linear solve of one axis at the current basis, then its residuals and its variable
/// projection terms for the ω step (all unscaled by σ). With `clip`, the same pass sets the
/// axis' Huber weights for the next solve from the new residuals and returns the largest
/// weight change (else 0).
fn solve_axis(
    d: &mut FitData,
    a: usize,
    m: usize,
    clip: Option<f64>,
) -> Result<(AxisWork, f64), FitFailure> {
    // Monomorphised per system size (m = 1 + 2 · terms) so the inner loops have fixed bounds.
    match m {
        3 => solve_axis_m::<3>(d, a, clip),
        5 => solve_axis_m::<5>(d, a, clip),
        7 => solve_axis_m::<7>(d, a, clip),
        9 => solve_axis_m::<9>(d, a, clip),
        _ => solve_axis_m::<MAX_M>(d, a, clip),
    }
}

/// Lower triangles of Σ w b bᵀ and Σ w y b for b = [1, basis…] (M terms). The basis is read
/// in place (k = 0 folds away once the loops over M are unrolled).
fn normal_equations<const M: usize>(
    w: &[f64],
    y: &[f64],
    basis: &[[f64; 2 * MAX_TERMS]],
) -> ([[f64; M]; M], [f64; M]) {
    let mut acc = [[0.0; M]; M];
    let mut rhs = [0.0; M];
    for ((&wi, &yi), bi) in w.iter().zip(y).zip(basis) {
        let b = |k: usize| if k == 0 { 1.0 } else { bi[k - 1] };
        for r in 0..M {
            let wb = wi * b(r);
            rhs[r] += wb * yi;
            for c in 0..=r {
                acc[r][c] += wb * b(c);
            }
        }
    }
    (acc, rhs)
}

/// [`normal_equations`] for b = [1, cos θ, sin θ, cos 2θ, sin 2θ]: every product of two of
/// them is half a sum of harmonics up to 4θ (cos θ · cos 2θ = (cos θ + cos 3θ)/2, …), so the
/// 15 Gram sums come from the 9 sums Σ w cos kθ, Σ w sin kθ, k ≤ 4 (the basis holds them,
/// see [`stored_harmonics`]).
fn normal_equations_5(
    w: &[f64],
    y: &[f64],
    basis: &[[f64; 2 * MAX_TERMS]],
) -> ([[f64; 5]; 5], [f64; 5]) {
    // cs[2k - 2] = Σ w cos kθ, cs[2k - 1] = Σ w sin kθ.
    let mut cs = [0.0; 8];
    let (mut c0, mut rhs) = (0.0, [0.0; 5]);
    for ((&wi, &yi), bi) in w.iter().zip(y).zip(basis) {
        c0 += wi;
        for k in 0..8 {
            cs[k] += wi * bi[k];
        }
        let wy = wi * yi;
        rhs[0] += wy;
        for k in 0..4 {
            rhs[k + 1] += wy * bi[k];
        }
    }
    let [c1, s1, c2, s2, c3, s3, c4, s4] = cs;
    let acc = [
        [c0, 0.0, 0.0, 0.0, 0.0],
        [c1, 0.5 * (c0 + c2), 0.0, 0.0, 0.0],
        [s1, 0.5 * s2, 0.5 * (c0 - c2), 0.0, 0.0],
        [c2, 0.5 * (c1 + c3), 0.5 * (s3 - s1), 0.5 * (c0 + c4), 0.0],
        [
            s2,
            0.5 * (s1 + s3),
            0.5 * (c1 - c3),
            0.5 * s4,
            0.5 * (c0 - c4),
        ],
    ];
    (acc, rhs)
}

/// The residual pass of [`solve_axis_m`] at coefficients `coef`: stores the residuals,
/// returns the variable-projection sums (Σ w g b, Σ w g², Σ w g r) and, with `CLIP`, sets the
/// Huber weights at clip level `clip` from the new residuals and returns their largest change
/// (else 0). Monomorphised on `CLIP`, with no branch in the loop body.
fn residual_pass<const M: usize, const CLIP: bool>(
    d: &mut FitData,
    a: usize,
    coef: &Vector,
    clip: f64,
) -> ([f64; M], f64, f64, f64) {
    let n = d.n;
    let terms = (M - 1) / 2;
    let mut v = [0.0; M];
    let (mut gg, mut gr) = (0.0, 0.0);
    let mut change: f64 = 0.0;
    let bit = 1u8 << a;
    let samples = d.t[..n]
        .iter()
        .zip(&d.mask[..n])
        .zip(&d.y[a][..n])
        .zip(&d.basis[..n])
        .zip(&mut d.r[a][..n])
        .zip(&mut d.w[a][..n]);
    for (((((&ti, &mk), &yi), bi), r_out), w) in samples {
        let mut yhat = coef[0];
        let mut dphase = 0.0;
        for h in 0..terms {
            let (c, s) = (bi[2 * h], bi[2 * h + 1]);
            let (pc, qc) = (coef[1 + 2 * h], coef[2 + 2 * h]);
            yhat += pc * c + qc * s;
            dphase += (h + 1) as f64 * (qc * c - pc * s);
        }
        let seen = mk & bit != 0;
        let r = if seen { yi - yhat } else { 0.0 };
        *r_out = r;
        let wi = *w;
        let g = ti * dphase;
        let wg = wi * g;
        v[0] += wg;
        for k in 1..M {
            v[k] += wg * bi[k - 1];
        }
        gg += wg * g;
        gr += wg * r;
        if CLIP {
            let wn = if seen { huber(r, clip) } else { wi };
            change = change.max((wn - wi).abs());
            *w = wn;
        }
    }
    (v, gg, gr, change)
}

fn solve_axis_m<const M: usize>(
    d: &mut FitData,
    a: usize,
    clip: Option<f64>,
) -> Result<(AxisWork, f64), FitFailure> {
    let n = d.n;
    // Samples this axis does not see have weight 0 and value 0 (see `FitData::load`), so
    // they add nothing.
    let (w, y, basis) = (&d.w[a][..n], &d.y[a][..n], &d.basis[..n]);
    let mut mat: Mat = [[0.0; MAX_M]; MAX_M];
    let mut rhs_full: Vector = [0.0; MAX_M];
    if M == 5 {
        let (acc, rhs) = normal_equations_5(w, y, basis);
        for r in 0..M {
            mat[r][..M].copy_from_slice(&acc[r]);
        }
        rhs_full[..M].copy_from_slice(&rhs);
    } else {
        let (acc, rhs) = normal_equations::<M>(w, y, basis);
        for r in 0..M {
            mat[r][..M].copy_from_slice(&acc[r]);
        }
        rhs_full[..M].copy_from_slice(&rhs);
    }
    let chol = Cholesky::new(&mat, M).ok_or(FitFailure::Singular)?;
    let coef = chol.solve(&rhs_full);
    let (v, gg, gr, change) = match clip {
        Some(c) => residual_pass::<M, true>(d, a, &coef, c),
        None => residual_pass::<M, false>(d, a, &coef, 0.0),
    };
    let mut v_full: Vector = [0.0; MAX_M];
    v_full[..M].copy_from_slice(&v);
    let u = chol.solve(&v_full);
    let s_raw = gg - (0..M).map(|k| v[k] * u[k]).sum::<f64>();
    Ok((
        AxisWork {
            chol,
            coef,
            u,
            s_raw,
            gr,
        },
        change,
    ))
}

#[cfg(test)]
mod tests {
    use super::super::window::SampleWindow;
    use super::*;
    use crate::rt::clock::s_to_ns;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A 60 s window at ≈ 15 fps with jitter: z a two-harmonic signal plus noise and an
    /// outlier every 50 samples, y a weaker sine, the others unseen.
    fn window(rng: &mut ChaCha8Rng) -> FitData {
        let mut win = SampleWindow::new(1000);
        let w = TAU * 0.23;
        for i in 0..900 {
            let t = 1000.0 + i as f64 / 15.0 + rng.random_range(-0.002..0.002);
            let noise = 1e-3 * (rng.random::<f64>() - 0.5);
            let outlier = if i % 50 == 7 { 0.02 } else { 0.0 };
            let z = 0.02 * (w * t).sin() + 0.006 * (2.0 * w * t + 0.4).cos() + noise + outlier;
            let y = 0.004 * (w * t + 1.0).sin() + noise;
            win.push(s_to_ns(t), [0.0, y, z, 0.0, 0.0, 0.0], 0b110);
        }
        let mut d = FitData::new(1000);
        d.load(&win);
        d
    }

    #[test]
    fn the_median_of_bit_patterns_is_the_median_of_the_values() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for len in [1, 2, 7, 900] {
            // Ties and zeros included.
            let mut x: Vec<f64> = (0..len)
                .map(|i| {
                    if i % 5 == 0 {
                        0.0
                    } else {
                        (rng.random::<f64>() * 8.0).round() * 1e-3
                    }
                })
                .collect();
            let mut bits: Vec<u64> = x.iter().map(|v| v.to_bits()).collect();
            x.sort_by(f64::total_cmp);
            assert_eq!(median_of_bits(&mut bits), x[len / 2], "len {len}");
        }
    }

    #[test]
    fn the_two_harmonic_normal_equations_equal_the_direct_sums() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut d = window(&mut rng);
        d.fill_basis(TAU * 0.23, 2);
        let n = d.n;
        let w: Vec<f64> = (0..n).map(|_| rng.random_range(0.1..1.0)).collect();
        let (fast, fast_rhs) = normal_equations_5(&w, &d.y[2][..n], &d.basis[..n]);
        let (direct, direct_rhs) = normal_equations::<5>(&w, &d.y[2][..n], &d.basis[..n]);
        for r in 0..5 {
            assert!((fast_rhs[r] - direct_rhs[r]).abs() < 1e-12, "rhs {r}");
            for c in 0..=r {
                let scale = direct[0][0];
                assert!(
                    (fast[r][c] - direct[r][c]).abs() < 1e-10 * scale,
                    "[{r}][{c}]: {} vs {}",
                    fast[r][c],
                    direct[r][c]
                );
            }
        }
    }
}
