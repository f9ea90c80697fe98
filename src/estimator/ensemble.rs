//! The short-horizon predictor for irregular (quasi-periodic) motion: an ensemble of local fits
//! of the batch shape, weighted by each member's recent prediction error, with an empirically
//! calibrated phase uncertainty.
//!
//! Owns the ensemble. Breathing changes period, depth and baseline from cycle to cycle, so the
//! latest cycles predict the next one better than a 60 s average does; how many of them is best
//! depends on the trace. Each member fits the channel's batch shape f to its own span of the
//! latest data as `c + a·f(θ + δ)` (baseline c, depth a, phase shift δ, θ the batch phase
//! law): spans of ½ and 1 period with the phase refined on the whole shape, ½ and 1
//! period with the fundamental's phase (a plain local sine fit), and the batch fit itself
//! (δ = 0, a = 1). The weights grow with the inverse recent mean-square errors of each
//! member's prediction half a period ahead (phase errors for δ, value errors for c and a),
//! measured by backtests at the latest origins in the window (the same every time, so the
//! offline and the online estimate agree). The same backtests give the empirical phase error
//! of the ensemble, which is its reported uncertainty (it grows with the horizon as a random
//! walk, half of it present at once). This is the local circular/phase-model family of the
//! respiratory-motion-prediction literature (CyberKnife Synchrony's per-cycle models; Ernst
//! et al.'s comparisons, where local and adaptive models beat global ones), combined online
//! by error as in expert-weighting schemes. Pure, no allocation.

use super::linalg::MAX_M;
use super::model::PhaseModel;
use super::window::SampleWindow;
use crate::rt::clock::{elapsed_s, s_to_ns_f64};
use std::f64::consts::{PI, TAU};

/// The local members: span (periods) and whether the phase is refined on the whole shape
/// (else it is the fundamental's phase, as a plain local sine fit's). The batch member comes
/// after them.
const SPANS: [(f64, bool); 5] = [
    (0.5, true),
    (1.0, true),
    (2.0, true),
    (0.5, false),
    (1.0, false),
];
/// Members: the local fits and the batch fit.
pub(super) const MEMBERS: usize = SPANS.len() + 1;
/// Backtest origins, spaced by `ORIGIN_STEP` periods back from one horizon before now.
const ORIGINS: usize = 6;
const ORIGIN_STEP: f64 = 0.25;
/// Prediction horizon of the backtests, periods.
const HORIZON: f64 = 0.5;
/// Weight of origin j is DECAY^j (the most recent counts most).
const DECAY: f64 = 0.8;
/// Weights ∝ MSE^−SHARPNESS: sharper than inverse-variance weighting, because the members'
/// errors are strongly correlated (measured: 1 → 0.49, 3 → 0.48 of the fixed fit's timing
/// error on Lujan 5 %, 0.36 → 0.34 at 10 %).
const SHARPNESS: i32 = 3;
/// Gauss–Newton steps on the phase shift.
const STEPS: usize = 2;
/// A local fit with fewer samples than this, or a depth outside this range of the batch
/// depth, is not used.
const MIN_SAMPLES: usize = 8;
const DEPTH_RANGE: (f64, f64) = (0.2, 5.0);
/// Mean-square errors below this (1 µm²) count as this: a noiseless member does not take
/// an infinite weight.
const MSE_FLOOR: f64 = 1e-12;
/// The same for phase errors, rad² (1 mrad²).
const PHASE_FLOOR: f64 = 1e-6;

/// The channel shape the members share.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Shape {
    /// Channel coefficients `[c, p1, q1, …]` in θ = ψ − φ_c.
    pub(super) coef: [f64; MAX_M],
    pub(super) terms: usize,
    pub(super) phi_c: f64,
    /// The batch phase law ψ(t).
    pub(super) phase: PhaseModel,
    /// Channel weights over the six axes and the axes they need.
    pub(super) weights: [f64; 6],
    pub(super) mask: u8,
}

/// One member's fit: the channel is `c + a·f(ψ(t) + δ − φ_c)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Local {
    pub(super) delta: f64,
    pub(super) c: f64,
    pub(super) a: f64,
}

/// The ensemble's prediction made at `t_ns`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Ensemble {
    pub(super) t_ns: u64,
    pub(super) fit: Local,
    /// Member weights (sum 1).
    pub(super) weights: [f64; MEMBERS],
    /// Recent RMS prediction error of the ensemble half a period ahead (channel units).
    pub(super) value_rms: f64,
    /// Empirical phase error variance a quarter period ahead, rad² (the backtests' phase
    /// errors plus the phase equivalent of their value errors).
    pub(super) phase_var: f64,
    /// Backtests that contributed.
    pub(super) origins: usize,
}

/// Values per prefix row for `m` basis functions: the upper triangle of their Gram matrix,
/// their products with the channel, the channel squared.
const fn stride(m: usize) -> usize {
    m * (m + 1) / 2 + m + 1
}

/// Prefix sums, over the latest samples of the window, of the products of the harmonic basis
/// `[1, cos θ, sin θ, cos 2θ, …]` (θ the batch phase law) with itself and with the channel.
/// Every member's fit and every backtest error is then a difference of two rows and a few
/// small matrix products: one pass over the data per recompute instead of one per member,
/// step and origin. Allocated once, for the configured number of harmonics.
#[derive(Debug, Clone)]
pub(super) struct Sums {
    m: usize,
    /// Window index of the first summed sample; rows in use.
    first: usize,
    len: usize,
    /// The channel is summed relative to this (the batch offset), against cancellation.
    y_ref: f64,
    rows: Vec<f64>,
}

/// One span's sums: basis Gram matrix, basis · (y − y_ref), Σ (y − y_ref)²; `m` basis
/// functions in use (the rest of the arrays is zero).
struct Moments {
    m: usize,
    g: [[f64; MAX_M]; MAX_M],
    by: [f64; MAX_M],
    yy: f64,
}

impl Sums {
    /// For a window of `capacity` samples and a shape of `terms` harmonics.
    pub(super) fn new(capacity: usize, terms: usize) -> Self {
        let m = (1 + 2 * terms).min(MAX_M);
        Sums {
            m,
            first: 0,
            len: 0,
            y_ref: 0.0,
            rows: vec![0.0; (capacity + 1) * stride(m)],
        }
    }

    /// Sum the window's samples from index `from` on.
    fn load(&mut self, s: &Shape, win: &SampleWindow, from: usize) {
        let w = stride(self.m);
        let n = win.len().saturating_sub(from).min(self.rows.len() / w - 1);
        self.first = from;
        self.len = n + 1;
        self.y_ref = s.coef[0];
        self.rows[..w].fill(0.0);
        for k in 0..n {
            let (prev, cur) = (k * w, (k + 1) * w);
            self.rows.copy_within(prev..cur, cur);
            let Some((t, y)) = s.channel(win, from + k) else {
                continue;
            };
            let b = basis(s.theta(t), s.terms);
            let y = y - self.y_ref;
            let row = &mut self.rows[cur..cur + w];
            let mut idx = 0;
            for j in 0..self.m {
                for l in j..self.m {
                    row[idx] += b[j] * b[l];
                    idx += 1;
                }
            }
            for j in 0..self.m {
                row[idx + j] += b[j] * y;
            }
            row[idx + self.m] += y * y;
        }
    }

    /// The sums over window indices `i0..i1` (clamped to the summed samples).
    fn moments(&self, i0: usize, i1: usize) -> Moments {
        let last = self.first + self.len - 1;
        let (i0, i1) = (i0.clamp(self.first, last), i1.clamp(self.first, last));
        let w = stride(self.m);
        let (r0, r1) = ((i0 - self.first) * w, (i1.max(i0) - self.first) * w);
        let d = |k: usize| self.rows[r1 + k] - self.rows[r0 + k];
        let mut mo = Moments {
            m: self.m,
            g: [[0.0; MAX_M]; MAX_M],
            by: [0.0; MAX_M],
            yy: 0.0,
        };
        let mut idx = 0;
        for j in 0..self.m {
            for l in j..self.m {
                mo.g[j][l] = d(idx);
                mo.g[l][j] = mo.g[j][l];
                idx += 1;
            }
        }
        for j in 0..self.m {
            mo.by[j] = d(idx + j);
        }
        mo.yy = d(idx + self.m);
        mo
    }
}

impl Moments {
    fn count(&self) -> f64 {
        self.g[0][0]
    }

    /// uᵀ G v (over the `m` basis functions in use).
    fn form(&self, u: &[f64; MAX_M], v: &[f64; MAX_M]) -> f64 {
        let mut s = 0.0;
        for j in 0..self.m {
            if u[j] != 0.0 {
                s += u[j] * (0..self.m).map(|l| self.g[j][l] * v[l]).sum::<f64>();
            }
        }
        s
    }

    fn dot_y(&self, u: &[f64; MAX_M]) -> f64 {
        (0..self.m).map(|j| u[j] * self.by[j]).sum()
    }

    /// Σ (y − β·basis)² for the basis coefficients β (in y − y_ref).
    fn sse(&self, beta: &[f64; MAX_M]) -> f64 {
        (self.yy - 2.0 * self.dot_y(beta) + self.form(beta, beta)).max(0.0)
    }
}

/// `[1, cos θ, sin θ, cos 2θ, sin 2θ, …]` up to harmonic `terms`.
fn basis(theta: f64, terms: usize) -> [f64; MAX_M] {
    let mut b = [0.0; MAX_M];
    b[0] = 1.0;
    let (s1, c1) = theta.sin_cos();
    let (mut ch, mut sh) = (c1, s1);
    for h in 0..terms {
        b[1 + 2 * h] = ch;
        b[2 + 2 * h] = sh;
        let nc = ch * c1 - sh * s1;
        sh = sh * c1 + ch * s1;
        ch = nc;
    }
    b
}

impl Shape {
    fn theta(&self, t_ns: u64) -> f64 {
        self.phase.psi(elapsed_s(self.phase.t0_ns, t_ns)) - self.phi_c
    }

    fn period_ns(&self) -> f64 {
        s_to_ns_f64(TAU / self.phase.omega)
    }

    /// Sample `i` of the window as (time, channel value), when it has the channel's axes.
    pub(super) fn channel(&self, win: &SampleWindow, i: usize) -> Option<(u64, f64)> {
        let (t, y, valid) = win.get(i);
        (valid & self.mask == self.mask).then(|| (t, (0..6).map(|a| self.weights[a] * y[a]).sum()))
    }

    /// The basis coefficients of f(θ + δ) and of its slope f′(θ + δ).
    fn rotated(&self, delta: f64) -> ([f64; MAX_M], [f64; MAX_M]) {
        let (mut f, mut d) = ([0.0; MAX_M], [0.0; MAX_M]);
        for h in 0..self.terms {
            let k = (h + 1) as f64;
            let (sn, cs) = (k * delta).sin_cos();
            let (p, q) = (self.coef[1 + 2 * h], self.coef[2 + 2 * h]);
            f[1 + 2 * h] = p * cs + q * sn;
            f[2 + 2 * h] = q * cs - p * sn;
            let (dp, dq) = (k * q, -k * p);
            d[1 + 2 * h] = dp * cs + dq * sn;
            d[2 + 2 * h] = dq * cs - dp * sn;
        }
        (f, d)
    }

    /// The basis coefficients (in y − y_ref) of a member's prediction.
    fn beta(&self, l: &Local, y_ref: f64) -> [f64; MAX_M] {
        let (f, _) = self.rotated(l.delta);
        let mut b = f.map(|v| l.a * v);
        b[0] = l.c - y_ref;
        b
    }

    /// Fit `c + a·f(θ + δ)` to the samples with t in (t0, t1].
    fn fit(
        &self,
        win: &SampleWindow,
        sums: &Sums,
        t0: u64,
        t1: u64,
        refine: bool,
    ) -> Option<Local> {
        let mo = sums.moments(
            win.first_at_or_after(t0.saturating_add(1)),
            win.first_at_or_after(t1.saturating_add(1)),
        );
        if mo.count() < MIN_SAMPLES as f64 - 0.5 {
            return None;
        }
        // Start from the fundamental alone, whose phase is unambiguous at any shift: the
        // data's c + P cos θ + Q sin θ against the shape's p₁ cos θ + q₁ sin θ.
        let n: [[f64; 3]; 3] = std::array::from_fn(|j| std::array::from_fn(|k| mo.g[j][k]));
        let x = solve3(n, [mo.by[0], mo.by[1], mo.by[2]])?;
        let (p1, q1) = (self.coef[1], self.coef[2]);
        let alpha = p1.hypot(q1);
        if !(alpha > 0.0) {
            return None;
        }
        let mut l = Local {
            delta: wrap(x[1].atan2(x[2]) - p1.atan2(q1)),
            c: x[0] + sums.y_ref,
            a: x[1].hypot(x[2]) / alpha,
        };
        for _ in 0..if refine { STEPS } else { 0 } {
            // Normal equations of y ≈ c + a·f + b·f′ at θ + δ.
            let (f, d) = self.rotated(l.delta);
            let mut e0 = [0.0; MAX_M];
            e0[0] = 1.0;
            let g = [&e0, &f, &d];
            let n: [[f64; 3]; 3] =
                std::array::from_fn(|j| std::array::from_fn(|k| mo.form(g[j], g[k])));
            let x = solve3(n, std::array::from_fn(|j| mo.dot_y(g[j])))?;
            // a·f + b·f′ ≈ √(a² + b²)·f(θ + atan2(b, a)), exact for a sine.
            let a = x[1].hypot(x[2]);
            if !(x[1] > 0.0 && a > DEPTH_RANGE.0 && a < DEPTH_RANGE.1) {
                return None;
            }
            l = Local {
                delta: l.delta + x[2].atan2(x[1]),
                c: x[0] + sums.y_ref,
                a,
            };
        }
        Some(l)
    }

    /// The members fitted on the data up to `t_ns` (`None`: not enough data).
    fn members(&self, win: &SampleWindow, sums: &Sums, t_ns: u64) -> [Option<Local>; MEMBERS] {
        let p = self.period_ns();
        let mut m = [None; MEMBERS];
        for (k, &(span, refine)) in SPANS.iter().enumerate() {
            let t0 = t_ns.saturating_sub((span * p) as u64);
            m[k] = self.fit(win, sums, t0, t_ns, refine);
        }
        m[SPANS.len()] = Some(Local {
            delta: 0.0,
            c: self.coef[0],
            a: 1.0,
        });
        m
    }
}

/// Solve a symmetric 3×3 system by Cramer's rule; `None` when singular.
fn solve3(n: [[f64; 3]; 3], r: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(n);
    let scale = n[0][0] * n[1][1] * n[2][2];
    if !(d.abs() > 1e-12 * scale.abs()) {
        return None;
    }
    let mut x = [0.0; 3];
    for (j, xj) in x.iter_mut().enumerate() {
        let mut m = n;
        for i in 0..3 {
            m[i][j] = r[i];
        }
        *xj = det(m) / d;
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

fn wrap(x: f64) -> f64 {
    (x + PI).rem_euclid(TAU) - PI
}

/// Weights ∝ (mean-square error)^−`SHARPNESS` over the members with errors, summing to 1.
fn inverse_weights(
    sse: &[f64; MEMBERS],
    cnt: &[f64; MEMBERS],
    floor: f64,
) -> Option<[f64; MEMBERS]> {
    let mut w = [0.0; MEMBERS];
    for k in 0..MEMBERS {
        if cnt[k] > 0.0 {
            w[k] = (sse[k] / cnt[k]).max(floor).powi(-SHARPNESS);
        }
    }
    let total: f64 = w.iter().sum();
    (total > 0.0 && total.is_finite()).then(|| w.map(|v| v / total))
}

/// Combine `members` (some may be missing): the phase shift with `phase_weights`, baseline
/// and depth with `weights` (each renormalised over the present members).
fn combine(
    members: &[Option<Local>; MEMBERS],
    phase_weights: &[f64; MEMBERS],
    weights: &[f64; MEMBERS],
) -> Option<Local> {
    let reference = members.iter().flatten().next()?.delta;
    let (mut sp, mut sw, mut d, mut c, mut a) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for k in 0..MEMBERS {
        if let Some(l) = &members[k] {
            sp += phase_weights[k];
            d += phase_weights[k] * wrap(l.delta - reference);
            sw += weights[k];
            c += weights[k] * l.c;
            a += weights[k] * l.a;
        }
    }
    (sp > 0.0 && sw > 0.0).then(|| Local {
        delta: reference + d / sp,
        c: c / sw,
        a: a / sw,
    })
}

/// The ensemble at `now_ns` on the window's data: backtests, weights, the combined fit.
/// `None` when not one backtest origin has enough data.
pub(super) fn predict(
    s: &Shape,
    win: &SampleWindow,
    sums: &mut Sums,
    now_ns: u64,
) -> Option<Ensemble> {
    let p = s.period_ns();
    let h = (HORIZON * p) as u64;
    let span_max = SPANS.iter().map(|x| x.0).fold(0.0, f64::max);
    let oldest = now_ns
        .saturating_sub(h + ((ORIGINS - 1) as f64 * ORIGIN_STEP * p) as u64)
        .saturating_sub((span_max * p) as u64);
    sums.load(s, win, win.first_at_or_after(oldest.saturating_add(1)));
    // Per origin: each member's fit and squared errors over the horizon, and the phase the
    // data showed over that horizon.
    let mut sse = [0.0f64; MEMBERS];
    let mut cnt = [0.0f64; MEMBERS];
    let mut pse = [0.0f64; MEMBERS];
    let mut pcnt = [0.0f64; MEMBERS];
    let mut deltas = [[None::<Local>; MEMBERS]; ORIGINS];
    let mut real = [None::<f64>; ORIGINS];
    let mut wj = [0.0f64; ORIGINS];
    let mut origins = 0;
    for j in 0..ORIGINS {
        let back = h + (j as f64 * ORIGIN_STEP * p) as u64;
        let Some(t0) = now_ns.checked_sub(back) else {
            break;
        };
        let m = s.members(win, sums, t0);
        if m[..SPANS.len()].iter().all(Option::is_none) {
            continue;
        }
        let ahead = sums.moments(
            win.first_at_or_after(t0.saturating_add(1)),
            win.first_at_or_after(t0 + h + 1),
        );
        let w = DECAY.powi(j as i32);
        for k in 0..MEMBERS {
            if let Some(l) = &m[k] {
                sse[k] += w * ahead.sse(&s.beta(l, sums.y_ref));
                cnt[k] += w * ahead.count();
            }
        }
        let r = s.fit(win, sums, t0, t0 + h, true).map(|l| l.delta);
        if let Some(r) = r {
            for k in 0..MEMBERS {
                if let Some(l) = &m[k] {
                    let d = wrap(l.delta - r);
                    pse[k] += w * d * d;
                    pcnt[k] += w;
                }
            }
        }
        deltas[j] = m;
        real[j] = r;
        wj[j] = w;
        origins += 1;
    }
    if origins == 0 {
        return None;
    }
    let weights = inverse_weights(&sse, &cnt, MSE_FLOOR)?;
    let phase_weights = inverse_weights(&pse, &pcnt, PHASE_FLOOR).unwrap_or(weights);
    // The ensemble's own backtest errors: value (for the residual) and phase (for σ).
    let (mut pv, mut pw) = (0.0, 0.0);
    for j in 0..ORIGINS {
        if let (Some(e), Some(r)) = (combine(&deltas[j], &phase_weights, &weights), real[j]) {
            let d = wrap(e.delta - r);
            pv += wj[j] * d * d;
            pw += wj[j];
        }
    }
    let value_mse = (0..MEMBERS)
        .map(|k| weights[k] * if cnt[k] > 0.0 { sse[k] / cnt[k] } else { 0.0 })
        .sum::<f64>();
    let fit = combine(&s.members(win, sums, now_ns), &phase_weights, &weights)?;
    // Irregular cycles move their turning points beyond what a phase shift of the shape
    // shows: the value error's phase equivalent (error / fundamental amplitude) adds to the
    // phase error measured directly.
    let alpha = s.coef[1].hypot(s.coef[2]) * fit.a;
    let shape_var = if alpha > 0.0 {
        value_mse / (alpha * alpha)
    } else {
        0.0
    };
    Some(Ensemble {
        t_ns: now_ns,
        fit,
        weights,
        value_rms: value_mse.sqrt(),
        phase_var: if pw > 0.0 { pv / pw } else { 0.0 } + shape_var,
        origins,
    })
}

impl Ensemble {
    /// The ensemble's phase law from `t_ns` on: the batch frequency, its phase shifted by δ,
    /// and the empirical phase variance growing with the horizon (half of it at once, the
    /// other half as a random walk reaching it a quarter period ahead).
    pub(super) fn phase_model(&self, s: &Shape) -> PhaseModel {
        let dt = elapsed_s(s.phase.t0_ns, self.t_ns);
        let quarter = 0.25 * TAU / s.phase.omega;
        PhaseModel {
            t0_ns: self.t_ns,
            psi0: s.phase.psi(dt) + self.fit.delta,
            omega: s.phase.omega,
            omega_mean: s.phase.omega,
            tau_c: 0.0,
            sigma_omega2: 0.0,
            cov: [[0.5 * self.phase_var, 0.0], [0.0, 0.0]],
            diffusion: 0.5 * self.phase_var / quarter,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::model::shape;
    use super::*;
    use crate::rt::clock::{ns_to_s, s_to_ns};

    fn sine_shape(omega: f64) -> Shape {
        let mut coef = [0.0; MAX_M];
        coef[2] = 0.01;
        Shape {
            coef,
            terms: 1,
            phi_c: 0.0,
            phase: PhaseModel {
                t0_ns: 0,
                psi0: 0.0,
                omega,
                omega_mean: omega,
                tau_c: 0.0,
                sigma_omega2: 0.0,
                cov: [[0.0; 2]; 2],
                diffusion: 0.0,
            },
            weights: [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            mask: 0b100,
        }
    }

    #[test]
    fn a_phase_jump_is_followed_by_the_local_members() {
        // The batch law says sin(ωt); since 15 s the motion runs 0.6 rad ahead, 20 % deeper
        // and 2 mm higher. The local members see it, the batch member does not, and the
        // weights say so.
        let w = TAU * 0.25;
        let s = sine_shape(w);
        let mut win = SampleWindow::new(2000);
        let y = |t: f64| {
            if t < 15.0 {
                0.01 * (w * t).sin()
            } else {
                0.002 + 0.012 * (w * t + 0.6).sin()
            }
        };
        for k in 0..600u64 {
            let t = k as f64 / 15.0;
            win.push(s_to_ns(t), [0.0, 0.0, y(t), 0.0, 0.0, 0.0], 0b100);
        }
        let now = win.newest_t().unwrap();
        let mut sums = Sums::new(win.capacity(), s.terms);
        let e = predict(&s, &win, &mut sums, now).unwrap();
        assert!((e.fit.delta - 0.6).abs() < 1e-3, "{e:?}");
        assert!(
            (e.fit.a - 1.2).abs() < 1e-3 && (e.fit.c - 0.002).abs() < 1e-5,
            "{e:?}"
        );
        assert!(e.weights[MEMBERS - 1] < 1e-3, "{e:?}");
        assert_eq!(e.origins, ORIGINS);
        // Noiseless and steady since long before the origins: no phase error.
        assert!(e.phase_var < 1e-6 && e.value_rms < 1e-5, "{e:?}");
        // Prediction through the phase model: exact half a period on.
        let ph = e.phase_model(&s);
        let t = ns_to_s(now) + 2.0;
        let th = ph.psi(2.0) - s.phi_c;
        let v = e.fit.c + e.fit.a * shape(&s.coef, s.terms, th);
        assert!((v - y(t)).abs() < 1e-5, "{v} vs {}", y(t));
    }
}
