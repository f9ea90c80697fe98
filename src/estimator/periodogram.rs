//! Initial frequency: the peak of the floating-mean (generalised) Lomb–Scargle periodogram,
//! summed over axes, on the actual uneven sample times.
//!
//! Owns the cold-start frequency search. Each axis contributes its normalised power
//! p(f) = 1 − χ²(f)/χ²₀ ∈ [0, 1] (Zechmeister & Kürster 2009), so axes in metres and radians
//! add without units and a noise-only axis adds almost nothing. Only samples where every
//! used axis is valid take part. The grid step is 1/(oversampling · span) over the band; the
//! phasors e^{iωt_k} advance from one frequency to the next by a complex multiplication
//! (trig recurrence), so the inner loop has no sin/cos. The peak is refined by a parabola
//! through its neighbours; the batch fit then converges from there.

use super::fit::FitData;
use std::f64::consts::TAU;

/// Scratch for the phasor recurrences, sized at construction.
#[derive(Debug, Clone)]
pub(super) struct PeriodogramScratch {
    zr: Vec<f64>,
    zi: Vec<f64>,
    dr: Vec<f64>,
    di: Vec<f64>,
    w: Vec<f64>,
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
        }
    }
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
    let n = d.n;
    let used: u8 = (0..6).filter(|&a| axes[a]).fold(0, |m, a| m | (1 << a));
    if used == 0 || n < 4 {
        return None;
    }
    // Weights 1 where every used axis is valid, weighted means per axis.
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
    let mut yy = [0.0; 6];
    for a in 0..6 {
        mean[a] /= wsum;
        for i in 0..n {
            let e = d.y[a][i] - mean[a];
            yy[a] += s.w[i] * e * e;
        }
        yy[a] /= wsum;
    }
    let use_axis: [bool; 6] = std::array::from_fn(|a| axes[a] && yy[a] > 0.0);
    let df = 1.0 / (oversampling * (t_hi - t_lo));
    let nf = ((band_hz[1] - band_hz[0]) / df).floor() as usize + 1;
    let (w0, dw) = (TAU * band_hz[0], TAU * df);
    for i in 0..n {
        let (si, ci) = (w0 * d.t[i]).sin_cos();
        s.zr[i] = ci;
        s.zi[i] = si;
        let (sd, cd) = (dw * d.t[i]).sin_cos();
        s.dr[i] = cd;
        s.di[i] = sd;
    }
    let mut best = (f64::NEG_INFINITY, 0usize);
    let mut prev1 = f64::NAN;
    let mut around = [f64::NAN; 3];
    for j in 0..nf {
        let (mut c, mut sn, mut c2, mut s2) = (0.0, 0.0, 0.0, 0.0);
        let mut yc = [0.0; 6];
        let mut ys = [0.0; 6];
        for i in 0..n {
            let (zr, zi) = (s.zr[i], s.zi[i]);
            let w = s.w[i];
            if w > 0.0 {
                c += zr;
                sn += zi;
                c2 += zr * zr - zi * zi;
                s2 += 2.0 * zr * zi;
                for a in 0..6 {
                    let y = d.y[a][i];
                    yc[a] += y * zr;
                    ys[a] += y * zi;
                }
            }
            s.zr[i] = zr * s.dr[i] - zi * s.di[i];
            s.zi[i] = zr * s.di[i] + zi * s.dr[i];
        }
        let (c, sn) = (c / wsum, sn / wsum);
        let cc = 0.5 * (1.0 + c2 / wsum) - c * c;
        let ss = 0.5 * (1.0 - c2 / wsum) - sn * sn;
        let cs = 0.5 * s2 / wsum - c * sn;
        let det = cc * ss - cs * cs;
        let mut power = 0.0;
        if det > 1e-12 {
            for a in (0..6).filter(|&a| use_axis[a]) {
                let ych = yc[a] / wsum - mean[a] * c;
                let ysh = ys[a] / wsum - mean[a] * sn;
                let p = (ss * ych * ych + cc * ysh * ysh - 2.0 * cs * ych * ysh) / (yy[a] * det);
                power += p;
            }
        }
        if power > best.0 {
            best = (power, j);
            around = [prev1, power, f64::NAN];
        } else if j == best.1 + 1 {
            around[2] = power;
        }
        prev1 = power;
    }
    let (power, j) = best;
    if !(power > 0.0) {
        return None;
    }
    let mut f = band_hz[0] + j as f64 * df;
    let [pm, p0, pp] = around;
    if pm.is_finite() && pp.is_finite() {
        let den = pm - 2.0 * p0 + pp;
        if den < 0.0 {
            f += df * (0.5 * (pm - pp) / den).clamp(-0.5, 0.5);
        }
    }
    Some((TAU * f, power))
}
