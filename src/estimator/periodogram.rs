//! Initial frequency: the peak of the floating-mean (generalised) Lomb–Scargle periodogram,
//! summed over axes, on the actual uneven sample times.
//!
//! Owns the cold-start frequency search. Each axis contributes its normalised power
//! p(f) = 1 − χ²(f)/χ²₀ ∈ [0, 1] (Zechmeister & Kürster 2009), so axes in metres and radians
//! add without units and a noise-only axis adds almost nothing. Only samples where every
//! used axis is valid take part. The search grid has step 1/(oversampling · span) over the
//! band. It is searched in two passes: a coarse pass with step 1/(2 · span) finds the
//! [`CANDIDATES`] highest local maxima (a spectral peak's main lobe is ±1/span wide, so its
//! summit is within a quarter lobe of a coarse point, which keeps ≥ 80 % of its power), then
//! the fine grid is evaluated over ±1 coarse step around each of them and its highest point
//! wins. The phasors e^{iωt_k} advance from one frequency to the next by a complex
//! multiplication (trig recurrence), so the inner loops have no sin/cos and no branch. The
//! peak is refined by a parabola through its fine neighbours; the batch fit then converges
//! from there.

use super::fit::FitData;
use std::f64::consts::TAU;

/// Coarse-pass local maxima refined on the fine grid.
const CANDIDATES: usize = 3;
/// Coarse grid step = 1 / (COARSE_OVERSAMPLING · span).
const COARSE_OVERSAMPLING: f64 = 2.0;
/// Most fine-grid points around one candidate (oversampling ≤ 100: ±50 points, plus the
/// parabola's neighbours).
const MAX_FINE: usize = 104;

/// Scratch for the phasor recurrences, sized at construction.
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
}

impl PeriodogramScratch {
    pub(super) fn new(capacity: usize) -> Self {
        let v = || vec![0.0; capacity];
        PeriodogramScratch {
            zr: v(),
            zi: v(),
            dr: v(),
            di: v(),
            w: v(),
            yc: [v(), v(), v(), v(), v(), v()],
            fine: vec![0.0; MAX_FINE],
        }
    }
}

/// The samples' weight total and the used axes' variances, for the power formula.
struct Prepared {
    n: usize,
    wsum: f64,
    axes: usize,
    yy: [f64; 6],
}

/// Summed normalised power at `count` frequencies `f0 + j·df` Hz, passed to `out(j, power)`.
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
        let (c, sn) = (c / p.wsum, sn / p.wsum);
        let cc = 0.5 * (1.0 + c2 / p.wsum) - c * c;
        let ss = 0.5 * (1.0 - c2 / p.wsum) - sn * sn;
        let cs = 0.5 * s2 / p.wsum - c * sn;
        let det = cc * ss - cs * cs;
        let mut power = 0.0;
        if det > 1e-12 {
            for a in 0..na {
                let ych = yc[a] / p.wsum;
                let ysh = ys[a] / p.wsum;
                power += (ss * ych * ych + cc * ysh * ysh - 2.0 * cs * ych * ysh) / (p.yy[a] * det);
            }
        }
        out(j, power);
    }
}

/// Weights, centred values and variances of the used axes; `None` without enough samples.
fn prepare(d: &FitData, s: &mut PeriodogramScratch, axes: [bool; 6]) -> Option<(Prepared, f64)> {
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
    Some((p, t_hi - t_lo))
}

/// The summed-periodogram peak in `[f_lo, f_hi]` Hz, in rad/s, with its summed power; `None`
/// when no frequency gives a well-conditioned fit.
pub(super) fn peak(
    d: &FitData,
    s: &mut PeriodogramScratch,
    axes: [bool; 6],
    band_hz: [f64; 2],
    oversampling: f64,
) -> Option<(f64, f64)> {
    let (p, span) = prepare(d, s, axes)?;
    let t = &d.t[..p.n];
    let df = 1.0 / (oversampling * span);
    let nf = ((band_hz[1] - band_hz[0]) / df).floor() as usize + 1;
    let dfc = 1.0 / (COARSE_OVERSAMPLING * span);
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
    sweep(t, s, &p, band_hz[0], dfc, nc, |j, power| {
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
            &p,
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
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The two-pass search lands on the same fine-grid point as evaluating the whole fine grid,
    /// for two tones of nearly equal power and uneven sample times.
    #[test]
    fn two_passes_find_the_full_grid_peak() {
        for seed in 0..20u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let (f1, f2) = (
                0.1 + 1.5 * rng.random::<f64>(),
                0.1 + 1.5 * rng.random::<f64>(),
            );
            let mut win = SampleWindow::new(900);
            for k in 0..900u64 {
                let t = k as f64 / 15.0 + 0.002 * rng.random::<f64>();
                let y = 0.02 * (TAU * f1 * t).sin()
                    + 0.019 * (TAU * f2 * t + 1.0).cos()
                    + 0.01 * (rng.random::<f64>() - 0.5);
                win.push((t * 1e9) as u64, [0.0, 0.0, y, 0.0, 0.0, 0.0], 0b100);
            }
            let mut d = FitData::new(900);
            d.load(&win);
            let mut s = PeriodogramScratch::new(900);
            let axes = [false, false, true, false, false, false];
            let (band, os) = ([0.05, 2.0], 8.0);
            let (w, _) = peak(&d, &mut s, axes, band, os).unwrap();
            let (p, span) = prepare(&d, &mut s, axes).unwrap();
            let df = 1.0 / (os * span);
            let nf = ((band[1] - band[0]) / df).floor() as usize + 1;
            let mut full = (f64::NEG_INFINITY, 0);
            sweep(&d.t[..p.n], &mut s, &p, band[0], df, nf, |j, power| {
                if power > full.0 {
                    full = (power, j);
                }
            });
            let f_full = band[0] + full.1 as f64 * df;
            assert!(
                (w / TAU - f_full).abs() <= 0.5 * df + 1e-12,
                "seed {seed}: {} Hz vs full grid {f_full} Hz",
                w / TAU
            );
        }
    }
}
