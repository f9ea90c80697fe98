//! Initial frequency: the peak of the floating-mean (generalised) Lomb–Scargle periodogram,
//! summed over axes, on the actual uneven sample times.
//!
//! Owns the cold-start frequency search. Each axis contributes its normalised power
//! p(f) = 1 − χ²(f)/χ²₀ ∈ [0, 1] (Zechmeister & Kürster 2009), so axes in metres and radians
//! add without units and a noise-only axis adds almost nothing. Only samples where every
//! used axis is valid take part.
//!
//! **Fast path** (Press & Rybicki 1989). The power needs the sums Σ w e^{iωt}, Σ w e^{2iωt}
//! and Σ y_a e^{iωt}. Each sample is "extirpolated" onto a uniform time grid: spread over
//! its [`SPREAD`] nearest grid points with Lagrange weights (the reverse of interpolation, so
//! Σ over the grid of e^{iωt_j} times the spread values reproduces e^{iωt} to about 1e-3 at
//! [`GRID_PER_CYCLE`] grid points per cycle). One inverse FFT per pair of axes (as real and
//! imaginary part) and one for the weights, on a grid twice as fine for 2ω, then give the
//! sums at every frequency k·df, df = 1/(K · span) with K ≥ [`COARSE_OVERSAMPLING`]. The
//! highest local maxima are refined by a parabola through the logarithm of the power at
//! three bins (for a sinc²-shaped peak at K = 2: within 1 % of a lobe in frequency and 7 % in
//! power); when more than one candidate comes within [`AMBIGUITY`] of the best, each is
//! evaluated exactly at its refined frequency on the sample times and the highest wins.
//! Last, a parabola through the exact power at the winner and ± [`POLISH`] lobe polishes
//! it (to about a thousandth of a lobe), so the batch fit starts within about a standard
//! error of its optimum.
//!
//! **Direct path**, when that grid would not fit the preallocated FFT (more than
//! 2^[`MAX_GRID_LOG2`] / 32 cycles of the band's upper edge in the window): the periodogram
//! is evaluated on the sample times, on a grid of step 1/(oversampling · span) over the band,
//! in two passes: a coarse pass with step 1/(2 · span) finds the [`CANDIDATES`] highest local
//! maxima (a spectral peak's main lobe is ±1/span wide, so its summit is within a quarter lobe
//! of a coarse point, which keeps ≥ 80 % of its power), then the fine grid is evaluated over
//! ±1 coarse step around each of them and its highest point wins, refined by a parabola
//! through its fine neighbours. The phasors e^{iωt_k} advance from one frequency to the next
//! by a complex multiplication (trig recurrence), so the inner loops have no sin/cos.

use super::fit::FitData;
use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};
use std::f64::consts::TAU;
use std::sync::Arc;

/// Local maxima refined (fast path) or evaluated on the fine grid (direct path).
const CANDIDATES: usize = 3;
/// Least bins per 1/span: the direct path's coarse step and the fast path's smallest K.
const COARSE_OVERSAMPLING: f64 = 2.0;
/// Most fine-grid points around one candidate on the direct path (oversampling ≤ 100:
/// ±50 points, plus the parabola's neighbours).
const MAX_FINE: usize = 104;
/// Grid points per sample in the extirpolation (Lagrange order + 1).
const SPREAD: usize = 6;
/// Grid points per cycle of the highest frequency a grid carries (f_hi for the axes, 2·f_hi
/// for the weights).
const GRID_PER_CYCLE: f64 = 8.0;
/// Grid points before the first sample, so that no spread reaches below index 0.
const GRID_OFFSET: f64 = 3.0;
/// Smallest axes grid and largest weights grid, as powers of two (the weights grid is twice
/// the axes grid).
const MIN_GRID_LOG2: u32 = 6;
const MAX_GRID_LOG2: u32 = 14;
/// Half-width of the final exact parabola, in lobes (1/span).
const POLISH: f64 = 0.05;
/// Candidates whose interpolated power is within this fraction of the best one's are
/// evaluated exactly (covers the interpolation's 7 % and the extirpolation's 0.1 %).
const AMBIGUITY: f64 = 0.2;

/// The inverse FFTs of every grid size, planned at construction.
#[derive(Clone)]
struct Plans(Vec<Arc<dyn Fft<f64>>>);

impl std::fmt::Debug for Plans {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Plans({} inverse FFTs)", self.0.len())
    }
}

/// Scratch for both paths, sized at construction.
#[derive(Debug, Clone)]
pub(super) struct PeriodogramScratch {
    zr: Vec<f64>,
    zi: Vec<f64>,
    dr: Vec<f64>,
    di: Vec<f64>,
    w: Vec<f64>,
    /// Centred values of the used axes, zero where a sample does not take part.
    yc: [Vec<f64>; 6],
    fine: Vec<f64>,
    plans: Plans,
    fft_scratch: Vec<Complex64>,
    /// Extirpolated weights (the fine grid).
    grid_w: Vec<Complex64>,
    /// Extirpolated axis pairs (axis 2q real, axis 2q + 1 imaginary).
    grid_y: [Vec<Complex64>; 3],
    /// Per bin: (cc, ss, cs, 1/det) of the weights, zero 1/det where ill-conditioned.
    norm: Vec<[f64; 4]>,
    /// Per bin: summed power.
    power: Vec<f64>,
}

impl PeriodogramScratch {
    pub(super) fn new(capacity: usize) -> Self {
        let v = || vec![0.0; capacity];
        let mut planner = FftPlanner::new();
        let plans: Vec<_> = (MIN_GRID_LOG2..=MAX_GRID_LOG2)
            .map(|b| planner.plan_fft_inverse(1 << b))
            .collect();
        let scratch = plans
            .iter()
            .map(|p| p.get_inplace_scratch_len())
            .max()
            .unwrap_or(0);
        let grid = |n: usize| vec![Complex64::default(); n];
        let half = 1 << (MAX_GRID_LOG2 - 1);
        // Bins up to f_hi + 1: n_y / GRID_PER_CYCLE + 2.
        let bins = half / GRID_PER_CYCLE as usize + 2;
        PeriodogramScratch {
            zr: v(),
            zi: v(),
            dr: v(),
            di: v(),
            w: v(),
            yc: [v(), v(), v(), v(), v(), v()],
            fine: vec![0.0; MAX_FINE],
            plans: Plans(plans),
            fft_scratch: grid(scratch),
            grid_w: grid(1 << MAX_GRID_LOG2),
            grid_y: [grid(half), grid(half), grid(half)],
            norm: vec![[0.0; 4]; bins],
            power: vec![0.0; bins],
        }
    }
}

/// The samples' weight total and the used axes' variances, for the power formula.
struct Prepared {
    n: usize,
    wsum: f64,
    axes: usize,
    yy: [f64; 6],
    /// Time of the first used sample, s.
    t_lo: f64,
    /// Time from the first to the last used sample, s.
    span: f64,
}

/// Weighted-mean-free normalisation terms of the power at one frequency, from
/// c = Σw cos ωt, s = Σw sin ωt, c2 = Σw cos 2ωt, s2 = Σw sin 2ωt (all divided by Σw):
/// (cc, ss, cs, 1/det), with 1/det = 0 when the fit at this frequency is ill-conditioned.
fn normalisation(c: f64, s: f64, c2: f64, s2: f64) -> [f64; 4] {
    let cc = 0.5 * (1.0 + c2) - c * c;
    let ss = 0.5 * (1.0 - c2) - s * s;
    let cs = 0.5 * s2 - c * s;
    let det = cc * ss - cs * cs;
    [cc, ss, cs, if det > 1e-12 { 1.0 / det } else { 0.0 }]
}

/// One axis' normalised power from its (Σ y cos ωt, Σ y sin ωt) / Σw and variance `yy`.
fn axis_power(n: &[f64; 4], yc: f64, ys: f64, yy: f64) -> f64 {
    let [cc, ss, cs, inv_det] = *n;
    (ss * yc * yc + cc * ys * ys - 2.0 * cs * yc * ys) * inv_det / yy
}

/// Summed normalised power at `count` frequencies `f0 + j·df` Hz on the sample times, passed
/// to `out(j, power)`.
fn sweep(
    t: &[f64],
    s: &mut PeriodogramScratch,
    p: &Prepared,
    f0: f64,
    df: f64,
    count: usize,
    mut out: impl FnMut(usize, f64),
) {
    let n = p.n;
    let (w0, dw) = (TAU * f0, TAU * df);
    for i in 0..n {
        let (si, ci) = (w0 * t[i]).sin_cos();
        s.zr[i] = ci;
        s.zi[i] = si;
        let (sd, cd) = (dw * t[i]).sin_cos();
        s.dr[i] = cd;
        s.di[i] = sd;
    }
    let na = p.axes;
    for j in 0..count {
        let (mut c, mut sn, mut c2, mut s2) = (0.0, 0.0, 0.0, 0.0);
        let mut yc = [0.0; 6];
        let mut ys = [0.0; 6];
        for i in 0..n {
            let (zr, zi) = (s.zr[i], s.zi[i]);
            let (wr, wi) = (s.w[i] * zr, s.w[i] * zi);
            c += wr;
            sn += wi;
            c2 += wr * zr - wi * zi;
            s2 += 2.0 * wr * zi;
            for a in 0..na {
                let y = s.yc[a][i];
                yc[a] += y * zr;
                ys[a] += y * zi;
            }
            let (dr, di) = (s.dr[i], s.di[i]);
            s.zr[i] = zr * dr - zi * di;
            s.zi[i] = zr * di + zi * dr;
        }
        let k = 1.0 / p.wsum;
        let norm = normalisation(c * k, sn * k, c2 * k, s2 * k);
        let power = (0..na)
            .map(|a| axis_power(&norm, yc[a] * k, ys[a] * k, p.yy[a]))
            .sum();
        out(j, power);
    }
}

/// Weights, centred values and variances of the used axes; `None` without enough samples.
fn prepare(d: &FitData, s: &mut PeriodogramScratch, axes: [bool; 6]) -> Option<Prepared> {
    let n = d.n;
    let used: u8 = (0..6).filter(|&a| axes[a]).fold(0, |m, a| m | (1 << a));
    if used == 0 || n < 4 {
        return None;
    }
    let mut wsum = 0.0;
    let mut mean = [0.0; 6];
    let mut t_lo = f64::INFINITY;
    let mut t_hi = f64::NEG_INFINITY;
    for i in 0..n {
        let w = if d.mask[i] & used == used { 1.0 } else { 0.0 };
        s.w[i] = w;
        if w > 0.0 {
            wsum += 1.0;
            t_lo = t_lo.min(d.t[i]);
            t_hi = t_hi.max(d.t[i]);
            for a in 0..6 {
                mean[a] += d.y[a][i];
            }
        }
    }
    if wsum < 4.0 || t_hi <= t_lo {
        return None;
    }
    let mut p = Prepared {
        n,
        wsum,
        axes: 0,
        yy: [0.0; 6],
        t_lo,
        span: t_hi - t_lo,
    };
    for a in (0..6).filter(|&a| axes[a]) {
        let m = mean[a] / wsum;
        let k = p.axes;
        let mut yy = 0.0;
        for i in 0..n {
            let e = s.w[i] * (d.y[a][i] - m);
            s.yc[k][i] = e;
            yy += e * e;
        }
        if yy > 0.0 {
            p.yy[k] = yy / wsum;
            p.axes += 1;
        }
    }
    Some(p)
}

/// The summed-periodogram peak in `[f_lo, f_hi]` Hz, in rad/s, with its summed power; `None`
/// when no frequency gives a well-conditioned fit. `oversampling` sets the direct path's
/// grid; the fast path's interpolated peak is finer than that grid for any oversampling up
/// to 50.
pub(super) fn peak(
    d: &FitData,
    s: &mut PeriodogramScratch,
    axes: [bool; 6],
    band_hz: [f64; 2],
    oversampling: f64,
) -> Option<(f64, f64)> {
    let p = prepare(d, s, axes)?;
    if p.axes == 0 {
        return None;
    }
    match layout(p.span, band_hz) {
        Some(l) => peak_fast(d, s, &p, band_hz, &l),
        None => peak_direct(d, s, &p, band_hz, oversampling),
    }
}

/// The fast path's grids for one search.
#[derive(Debug, Clone, Copy)]
struct Layout {
    /// Axes grid points (the weights grid has twice as many, at half the step).
    n_y: usize,
    /// Axes grid step, s.
    step_y: f64,
    /// Bin spacing, Hz.
    df: f64,
    /// First and last bin inside the band.
    k_lo: usize,
    k_hi: usize,
}

/// `None` when the weights grid would exceed 2^`MAX_GRID_LOG2` points or the band holds no bin.
fn layout(span: f64, band_hz: [f64; 2]) -> Option<Layout> {
    let f_hi = band_hz[1];
    let need = GRID_PER_CYCLE * COARSE_OVERSAMPLING * span * f_hi;
    if !(need <= (1usize << (MAX_GRID_LOG2 - 1)) as f64) {
        return None;
    }
    let n_y = (need.ceil() as usize)
        .next_power_of_two()
        .max(1 << MIN_GRID_LOG2);
    let step_y = 1.0 / (GRID_PER_CYCLE * f_hi);
    let df = 1.0 / (n_y as f64 * step_y);
    let k_lo = ((band_hz[0] / df).ceil() as usize).max(1);
    let k_hi = (f_hi / df).floor() as usize;
    (k_lo <= k_hi).then_some(Layout {
        n_y,
        step_y,
        df,
        k_lo,
        k_hi,
    })
}

/// First grid index and the [`SPREAD`] Lagrange weights of a sample at grid coordinate
/// `x ≥ GRID_OFFSET`: the nodes are ⌊x⌋ − 2 … ⌊x⌋ + 3.
#[inline]
fn lagrange(x: f64) -> (usize, [f64; SPREAD]) {
    /// 1 / Π_{m≠k} (k − m) for the nodes 0..6.
    const INV_DEN: [f64; SPREAD] = [
        -1.0 / 120.0,
        1.0 / 24.0,
        -1.0 / 12.0,
        1.0 / 12.0,
        -1.0 / 24.0,
        1.0 / 120.0,
    ];
    // x > 0, so truncation is the floor (and no libm call on the baseline target).
    let j = x as usize;
    let u = x - j as f64 + 2.0;
    let d: [f64; SPREAD] = std::array::from_fn(|m| u - m as f64);
    let mut pre = [1.0; SPREAD];
    let mut suf = [1.0; SPREAD];
    for k in 1..SPREAD {
        pre[k] = pre[k - 1] * d[k - 1];
        suf[SPREAD - 1 - k] = suf[SPREAD - k] * d[SPREAD - k];
    }
    (j - 2, std::array::from_fn(|k| pre[k] * suf[k] * INV_DEN[k]))
}

fn inverse_fft(plans: &Plans, buf: &mut [Complex64], scratch: &mut [Complex64]) {
    let plan = &plans.0[(buf.len().trailing_zeros() - MIN_GRID_LOG2) as usize];
    let need = plan.get_inplace_scratch_len();
    plan.process_with_scratch(buf, &mut scratch[..need]);
}

/// Fast path: all bins by extirpolation and FFT, then the refined best local maximum.
fn peak_fast(
    d: &FitData,
    s: &mut PeriodogramScratch,
    p: &Prepared,
    band_hz: [f64; 2],
    l: &Layout,
) -> Option<(f64, f64)> {
    let (n_y, n_w) = (l.n_y, 2 * l.n_y);
    let pairs = p.axes.div_ceil(2);
    if p.axes % 2 == 1 {
        // The odd axis pairs with zeros.
        s.yc[p.axes][..p.n].fill(0.0);
    }
    s.grid_w[..n_w].fill(Complex64::default());
    for g in &mut s.grid_y[..pairs] {
        g[..n_y].fill(Complex64::default());
    }
    let inv_step = 1.0 / l.step_y;
    for i in 0..p.n {
        let w = s.w[i];
        if w == 0.0 {
            continue;
        }
        let x = (d.t[i] - p.t_lo) * inv_step + GRID_OFFSET;
        let (j, lw) = lagrange(2.0 * x);
        for (g, lk) in s.grid_w[j..j + SPREAD].iter_mut().zip(lw) {
            g.re += w * lk;
        }
        let (j, ly) = lagrange(x);
        for q in 0..pairs {
            let (re, im) = (s.yc[2 * q][i], s.yc[2 * q + 1][i]);
            for (g, lk) in s.grid_y[q][j..j + SPREAD].iter_mut().zip(ly) {
                g.re += re * lk;
                g.im += im * lk;
            }
        }
    }
    // Bins k_lo − 1 ..= k_hi + 1: the band and the parabola's neighbours at its edges (bin 0,
    // the mean, has power 0).
    let (lo, hi) = (l.k_lo - 1, l.k_hi + 1);
    let k = 1.0 / p.wsum;
    inverse_fft(&s.plans, &mut s.grid_w[..n_w], &mut s.fft_scratch);
    for b in lo..=hi {
        let (w1, w2) = (s.grid_w[b], s.grid_w[2 * b]);
        s.norm[b] = normalisation(w1.re * k, w1.im * k, w2.re * k, w2.im * k);
        s.power[b] = 0.0;
    }
    for q in 0..pairs {
        let g = &mut s.grid_y[q][..n_y];
        inverse_fft(&s.plans, g, &mut s.fft_scratch);
        let (a, second) = (2 * q, 2 * q + 1 < p.axes);
        for b in lo..=hi {
            let (zk, zm) = (g[b], g[(n_y - b) % n_y].conj());
            // Z = Σ (y_a + i·y_b) e^{iωt}: y_a's sum is (Z_k + Z̄_{−k})/2, y_b's (Z_k − Z̄_{−k})/2i.
            let ya = (zk + zm) * 0.5;
            let mut pw = axis_power(&s.norm[b], ya.re * k, ya.im * k, p.yy[a]);
            if second {
                let yb = (zk - zm) * Complex64::new(0.0, -0.5);
                pw += axis_power(&s.norm[b], yb.re * k, yb.im * k, p.yy[a + 1]);
            }
            s.power[b] += pw;
        }
    }
    // The highest local maxima inside the band (its edges count), refined, best first.
    let mut cand = [(f64::NEG_INFINITY, 0.0); CANDIDATES];
    for b in l.k_lo..=l.k_hi {
        let pw = s.power[b];
        let left = if b > l.k_lo {
            s.power[b - 1]
        } else {
            f64::NEG_INFINITY
        };
        let right = if b < l.k_hi {
            s.power[b + 1]
        } else {
            f64::NEG_INFINITY
        };
        if !(pw > left && pw >= right && pw > 0.0) {
            continue;
        }
        let (f, pr) = refine(l.df, b, [s.power[b - 1], pw, s.power[b + 1]]);
        let c = (pr, f.clamp(band_hz[0], band_hz[1]));
        if let Some(i) = cand.iter().position(|x| c.0 > x.0) {
            cand.copy_within(i..CANDIDATES - 1, i + 1);
            cand[i] = c;
        }
    }
    let (mut power, mut f) = cand[0];
    if !(power > 0.0) {
        return None;
    }
    let close = cand
        .iter()
        .filter(|c| c.0 >= (1.0 - AMBIGUITY) * power)
        .count();
    let t = &d.t[..p.n];
    if close > 1 {
        (power, f) = (f64::NEG_INFINITY, f);
        for &(_, fc) in &cand[..close] {
            let mut exact = 0.0;
            sweep(t, s, p, fc, 0.0, 1, |_, pw| exact = pw);
            if exact > power {
                (power, f) = (exact, fc);
            }
        }
    }
    // Polish: a parabola through the exact power at f and f ± POLISH / span (the summit is
    // within a few hundredths of a lobe of f, where the peak is nearly quadratic).
    let h = POLISH / p.span;
    let mut at = [0.0; 3];
    sweep(t, s, p, f - h, h, 3, |j, pw| at[j] = pw);
    let [pm, p0, pp] = at;
    let den = pm - 2.0 * p0 + pp;
    if den < 0.0 && p0 > 0.0 {
        let u = (0.5 * (pm - pp) / den).clamp(-1.0, 1.0);
        (f, power) = (
            (f + u * h).clamp(band_hz[0], band_hz[1]),
            p0 - 0.25 * (pm - pp) * u,
        );
    }
    (power > 0.0).then_some((TAU * f, power))
}

/// Peak of the parabola through the logarithm of the power at bins b − 1, b, b + 1 (within
/// half a bin of b): (frequency Hz, power).
fn refine(df: f64, b: usize, [pm, p0, pp]: [f64; 3]) -> (f64, f64) {
    let f = b as f64 * df;
    if !(pm > 0.0 && pp > 0.0) {
        return (f, p0);
    }
    let (lm, l0, lp) = (pm.ln(), p0.ln(), pp.ln());
    let den = lm - 2.0 * l0 + lp;
    if !(den < 0.0) {
        return (f, p0);
    }
    let u = (0.5 * (lm - lp) / den).clamp(-0.5, 0.5);
    (f + u * df, (l0 - 0.25 * (lm - lp) * u).exp())
}

/// Direct path: the two-pass grid search on the sample times.
fn peak_direct(
    d: &FitData,
    s: &mut PeriodogramScratch,
    p: &Prepared,
    band_hz: [f64; 2],
    oversampling: f64,
) -> Option<(f64, f64)> {
    let t = &d.t[..p.n];
    let df = 1.0 / (oversampling * p.span);
    let nf = ((band_hz[1] - band_hz[0]) / df).floor() as usize + 1;
    let dfc = 1.0 / (COARSE_OVERSAMPLING * p.span);
    let nc = ((band_hz[1] - band_hz[0]) / dfc).floor() as usize + 1;
    // Coarse pass: the highest local maxima (band edges count), best first.
    let mut cand = [(f64::NEG_INFINITY, 0usize); CANDIDATES];
    let mut prev = [f64::NEG_INFINITY; 2];
    let mut consider = |power: f64, j: usize| {
        if let Some(k) = cand.iter().position(|c| power > c.0) {
            cand.copy_within(k..CANDIDATES - 1, k + 1);
            cand[k] = (power, j);
        }
    };
    sweep(t, s, p, band_hz[0], dfc, nc, |j, power| {
        if j >= 1 && prev[1] > prev[0] && prev[1] >= power {
            consider(prev[1], j - 1);
        }
        prev = [prev[1], power];
    });
    if prev[1] > prev[0] {
        consider(prev[1], nc - 1);
    }
    // Fine pass around each candidate, with one extra point each side for the parabola.
    let half = (dfc / df).ceil() as usize + 1;
    let mut best = (f64::NEG_INFINITY, 0usize, [f64::NAN; 3]);
    for &(cp, jc) in &cand {
        if !(cp > 0.0) {
            continue;
        }
        let centre = ((jc as f64 * dfc) / df).round() as usize;
        let lo = centre.saturating_sub(half);
        let hi = (centre + half).min(nf - 1);
        let count = (hi - lo + 1).min(MAX_FINE);
        let mut fine = std::mem::take(&mut s.fine);
        sweep(
            t,
            s,
            p,
            band_hz[0] + lo as f64 * df,
            df,
            count,
            |j, power| {
                fine[j] = power;
            },
        );
        for j in 0..count {
            if fine[j] > best.0 {
                let at = |k: Option<usize>| k.filter(|&k| k < count).map_or(f64::NAN, |k| fine[k]);
                best = (
                    fine[j],
                    lo + j,
                    [at(j.checked_sub(1)), fine[j], at(Some(j + 1))],
                );
            }
        }
        s.fine = fine;
    }
    let (power, j, [pm, p0, pp]) = best;
    if !(power > 0.0) {
        return None;
    }
    let mut f = band_hz[0] + j as f64 * df;
    if pm.is_finite() && pp.is_finite() {
        let den = pm - 2.0 * p0 + pp;
        if den < 0.0 {
            f += df * (0.5 * (pm - pp) / den).clamp(-0.5, 0.5);
        }
    }
    Some((TAU * f, power))
}

#[cfg(test)]
mod tests {
    use super::super::window::SampleWindow;
    use super::*;
    use crate::estimator::montecarlo::gaussian;
    use crate::rt::clock::s_to_ns;
    use nalgebra::{Matrix3, Vector3};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn load(samples: &[(f64, [f64; 6], u8)]) -> FitData {
        let mut win = SampleWindow::new(samples.len());
        for &(t, y, valid) in samples {
            win.push(s_to_ns(t), y, valid);
        }
        let mut d = FitData::new(samples.len());
        d.load(&win);
        d
    }

    /// The summed power at `f` Hz evaluated the straightforward way: per used axis, the
    /// least-squares fit of offset + cos + sin by its 3 × 3 normal equations, 1 − χ²/χ²₀.
    fn reference_power(d: &FitData, axes: [bool; 6], f: f64) -> f64 {
        let used: u8 = (0..6).filter(|&a| axes[a]).fold(0, |m, a| m | (1 << a));
        let mut total = 0.0;
        for a in (0..6).filter(|&a| axes[a]) {
            let (mut m, mut r) = (Matrix3::zeros(), Vector3::zeros());
            let (mut sy, mut syy, mut n) = (0.0, 0.0, 0.0);
            for i in (0..d.n).filter(|&i| d.mask[i] & used == used) {
                let (s, c) = (TAU * f * d.t[i]).sin_cos();
                let (b, y) = (Vector3::new(1.0, c, s), d.y[a][i]);
                m += b * b.transpose();
                r += b * y;
                (sy, syy, n) = (sy + y, syy + y * y, n + 1.0);
            }
            let chi0 = syy - sy * sy / n;
            if let (true, Some(ch)) = (chi0 > 0.0, m.cholesky()) {
                total += 1.0 - (syy - ch.solve(&r).dot(&r)) / chi0;
            }
        }
        total
    }

    /// The reference peak: the best point of a grid of step 1/(32 · span) over the band,
    /// refined by golden-section search over ± one step.
    fn reference_peak(d: &FitData, axes: [bool; 6], band: [f64; 2], span: f64) -> f64 {
        let step = 1.0 / (32.0 * span);
        let count = ((band[1] - band[0]) / step) as usize + 1;
        let at = |j: usize| band[0] + j as f64 * step;
        let best = (0..count)
            .map(|j| (reference_power(d, axes, at(j)), at(j)))
            .fold(
                (f64::NEG_INFINITY, 0.0),
                |b, x| if x.0 > b.0 { x } else { b },
            );
        let g = 0.5 * (5f64.sqrt() - 1.0);
        let (mut lo, mut hi) = ((best.1 - step).max(band[0]), (best.1 + step).min(band[1]));
        while hi - lo > 1e-4 * step {
            let (x1, x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
            if reference_power(d, axes, x1) > reference_power(d, axes, x2) {
                hi = x2;
            } else {
                lo = x1;
            }
        }
        0.5 * (lo + hi)
    }

    /// (time s, the six values, validity bits) per sample.
    type Samples = Vec<(f64, [f64; 6], u8)>;

    const BAND: [f64; 2] = [0.05, 2.0];
    const ALL: [bool; 6] = [true; 6];
    const Z_ONLY: [bool; 6] = [false, false, true, false, false, false];

    /// 15 fps with ±2 ms jitter over 60 s, `drop` of the frames missing and no frames over
    /// `gap` (s); `f(t, rng)` gives the six values.
    fn camera(
        rng: &mut ChaCha8Rng,
        drop: f64,
        gap: (f64, f64),
        valid: u8,
        mut f: impl FnMut(f64, &mut ChaCha8Rng) -> [f64; 6],
    ) -> Samples {
        let mut out = Vec::new();
        for k in 0..900 {
            let t = k as f64 / 15.0 + 0.004 * (rng.random::<f64>() - 0.5);
            let y = f(t, rng);
            if rng.random::<f64>() >= drop && !(gap.0..gap.1).contains(&t) {
                out.push((t, y, valid));
            }
        }
        out
    }

    /// The fast path lands on the reference peak, within 0.5 % of a spectral lobe (1/span), on
    /// single and multi-axis signals, near-equal tones, a harmonic-rich shape with a gap,
    /// outliers, and irregular sample times.
    #[test]
    fn fast_path_finds_the_reference_peak() {
        let mut cases: Vec<(String, Samples, [bool; 6])> = Vec::new();
        for seed in 0..4u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let (f1, f2) = (
                0.1 + 1.5 * rng.random::<f64>(),
                0.1 + 1.5 * rng.random::<f64>(),
            );
            let s = camera(&mut rng, 0.0, (0.0, 0.0), 0b100, |t, rng| {
                let z = 0.02 * (TAU * f1 * t).sin()
                    + 0.019 * (TAU * f2 * t + 1.0).cos()
                    + 0.005 * gaussian(rng);
                [0.0, 0.0, z, 0.0, 0.0, 0.0]
            });
            cases.push((format!("two tones, seed {seed}"), s, Z_ONLY));
        }
        for seed in 10..14u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let f0 = 0.1 + 1.5 * rng.random::<f64>();
            let s = camera(&mut rng, 0.1, (0.0, 0.0), 0b11_1111, |t, rng| {
                let ph = TAU * f0 * t;
                let spike = if rng.random::<f64>() < 0.02 {
                    0.02
                } else {
                    0.0
                };
                let n = |rng: &mut ChaCha8Rng| 0.001 * gaussian(rng);
                [
                    0.005 * (ph + 0.7).sin() + n(rng),
                    0.002 * ph.cos() + n(rng),
                    0.025 * ph.sin() + spike + n(rng),
                    0.2 * (ph - 0.3).sin() + n(rng),
                    n(rng),
                    n(rng),
                ]
            });
            cases.push((format!("six axes with outliers, seed {seed}"), s, ALL));
        }
        for seed in 20..23u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let tau = 2.5 + 3.0 * rng.random::<f64>();
            let s = camera(&mut rng, 0.1, (22.0, 28.0), 0b100, |t, rng| {
                let z = -0.01 * (std::f64::consts::PI * t / tau).cos().powi(4);
                [0.0, 0.0, z + 0.0005 * gaussian(rng), 0.0, 0.0, 0.0]
            });
            cases.push((
                format!("cos⁴ breathing with a 6 s gap, seed {seed}"),
                s,
                Z_ONLY,
            ));
        }
        for seed in 30..33u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let f0 = 0.1 + 1.8 * rng.random::<f64>();
            let mut t: Vec<f64> = (0..500).map(|_| 60.0 * rng.random::<f64>()).collect();
            t.sort_by(f64::total_cmp);
            let s = t
                .iter()
                .map(|&t| {
                    let z = 0.01 * (TAU * f0 * t).sin() + 0.003 * gaussian(&mut rng);
                    (t, [0.0, 0.0, z, 0.0, 0.0, 0.0], 0b100)
                })
                .collect();
            cases.push((format!("random sample times, seed {seed}"), s, Z_ONLY));
        }
        for (name, samples, axes) in &cases {
            let d = load(samples);
            let mut s = PeriodogramScratch::new(samples.len());
            let span = prepare(&d, &mut s, *axes).unwrap().span;
            assert!(layout(span, BAND).is_some(), "{name}: not on the fast path");
            let (w, _) = peak(&d, &mut s, *axes, BAND, 8.0).unwrap();
            let f_ref = reference_peak(&d, *axes, BAND, span);
            let err = (w / TAU - f_ref).abs() * span;
            assert!(
                err <= 0.005,
                "{name}: {} Hz vs reference {f_ref} Hz ({err:.4} of a lobe)",
                w / TAU
            );
        }
    }

    /// The direct path's two passes land on the same fine-grid point as evaluating the whole
    /// fine grid, for two tones of nearly equal power and uneven sample times.
    #[test]
    fn direct_two_passes_find_the_full_grid_peak() {
        for seed in 0..20u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let (f1, f2) = (
                0.1 + 1.5 * rng.random::<f64>(),
                0.1 + 1.5 * rng.random::<f64>(),
            );
            let samples = camera(&mut rng, 0.0, (0.0, 0.0), 0b100, |t, rng| {
                let z = 0.02 * (TAU * f1 * t).sin()
                    + 0.019 * (TAU * f2 * t + 1.0).cos()
                    + 0.01 * (rng.random::<f64>() - 0.5);
                [0.0, 0.0, z, 0.0, 0.0, 0.0]
            });
            let d = load(&samples);
            let mut s = PeriodogramScratch::new(samples.len());
            let os = 8.0;
            let p = prepare(&d, &mut s, Z_ONLY).unwrap();
            let (w, _) = peak_direct(&d, &mut s, &p, BAND, os).unwrap();
            let df = 1.0 / (os * p.span);
            let nf = ((BAND[1] - BAND[0]) / df).floor() as usize + 1;
            let mut full = (f64::NEG_INFINITY, 0);
            sweep(&d.t[..p.n], &mut s, &p, BAND[0], df, nf, |j, power| {
                if power > full.0 {
                    full = (power, j);
                }
            });
            let f_full = BAND[0] + full.1 as f64 * df;
            assert!(
                (w / TAU - f_full).abs() <= 0.5 * df + 1e-12,
                "seed {seed}: {} Hz vs full grid {f_full} Hz",
                w / TAU
            );
        }
    }

    /// A band too wide for the preallocated grid takes the direct path and still finds the tone.
    #[test]
    fn a_wide_band_falls_back_to_the_direct_path() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (f0, band) = (12.3, [0.5, 40.0]);
        let samples: Vec<_> = (0..3000)
            .map(|k| {
                let t = k as f64 / 100.0 + 0.001 * rng.random::<f64>();
                let z = 0.01 * (TAU * f0 * t).sin() + 0.002 * gaussian(&mut rng);
                (t, [0.0, 0.0, z, 0.0, 0.0, 0.0], 0b100)
            })
            .collect();
        let d = load(&samples);
        let mut s = PeriodogramScratch::new(samples.len());
        let span = prepare(&d, &mut s, Z_ONLY).unwrap().span;
        assert!(layout(span, band).is_none());
        let (w, _) = peak(&d, &mut s, Z_ONLY, band, 8.0).unwrap();
        assert!((w / TAU - f0).abs() * span < 0.1, "{} Hz", w / TAU);
    }
}
