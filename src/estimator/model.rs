//! The fitted motion as a fixed-size value: phase law, harmonic shape per axis, and the
//! extrema and low-velocity windows of the dominant channel derived from it.
//!
//! Owns prediction. Every axis is `c_a + s · Σ_h p_ah cos(hθ) + q_ah sin(hθ)` with
//! θ = ψ(t) − φ_c, where ψ is the phase of the dominant channel's fundamental
//! (channel fundamental = α sin ψ) and s a scale the tracker may adjust. ψ(t) either grows
//! linearly (batch fit) or follows the tracker's mean-reverting frequency (Ornstein–Uhlenbeck
//! around the batch frequency). Plain `Copy` data, so an `Estimate` can carry it.

use super::config::MAX_EXTREMA;
use super::fit::MAX_TERMS;
use super::linalg::MAX_M;
use crate::rt::clock::{elapsed_s, s_to_ns, s_to_ns_f64};
use serde::Serialize;
use std::f64::consts::TAU;

/// Adjacent shape extrema closer than this fraction of the peak-to-peak are a wiggle, not a
/// turning point of the motion, and are removed in pairs.
const PROMINENCE: f64 = 0.02;
/// A turning point is timed at the centre of its dwell: the midpoint of the shape's crossings
/// of the level this fraction of its smaller swing away from it. On a flat dwell (the
/// end-exhale plateau of cos⁴ breathing) the stationary point itself is ill-conditioned, a
/// small error in the fitted harmonics moving it far along the plateau, while the flanks are
/// steep; on a symmetric extremum the two agree. Measured (`bench estimator`, seed 1, Lujan
/// 5 %): 0.172 s next-extremum RMSE at the stationary point, 0.134 s at 0.1, 0.133 s at 0.25.
const DWELL_LEVEL: f64 = 0.1;
/// Samples per harmonic term when scanning the shape derivative for sign changes.
const SCAN_PER_TERM: usize = 48;
/// Fraction of a scan step by which the scan grid is shifted from θ = 0.
const SCAN_OFFSET: f64 = 0.377;
/// Bisection steps (2⁻⁶⁰ of the bracket).
const BISECTIONS: usize = 60;
/// Newton steps when inverting ψ(t).
const NEWTON_STEPS: usize = 8;
/// Most turning points of the shape in one cycle.
pub(super) const MAX_SHAPE_EXTREMA: usize = 2 * MAX_TERMS;

/// Minimum or maximum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ExtremumKind {
    Min,
    Max,
}

/// ψ(t) and its uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PhaseModel {
    pub(super) t0_ns: u64,
    pub(super) psi0: f64,
    pub(super) omega: f64,
    /// Frequency the tracker reverts to (= `omega` for a batch model).
    pub(super) omega_mean: f64,
    /// Reversion time constant, s; 0 for a constant frequency.
    pub(super) tau_c: f64,
    /// Stationary variance of the frequency deviation, (rad/s)²; 0 for a batch model.
    pub(super) sigma_omega2: f64,
    /// Covariance of (ψ0, ω).
    pub(super) cov: [[f64; 2]; 2],
    /// Phase random-walk rate after t0, rad²/s (the ensemble's empirical growth; 0 else).
    pub(super) diffusion: f64,
}

impl PhaseModel {
    /// ∂ψ(t0 + dt)/∂ω. Before t0 the law is extrapolated linearly at the current frequency.
    fn gain(&self, dt: f64) -> f64 {
        if self.tau_c > 0.0 && dt > 0.0 {
            self.tau_c * (1.0 - (-dt / self.tau_c).exp())
        } else {
            dt
        }
    }

    pub(super) fn psi(&self, dt: f64) -> f64 {
        if self.tau_c > 0.0 && dt > 0.0 {
            self.psi0 + self.omega_mean * dt + (self.omega - self.omega_mean) * self.gain(dt)
        } else {
            self.psi0 + self.omega * dt
        }
    }

    pub(super) fn rate(&self, dt: f64) -> f64 {
        if self.tau_c > 0.0 && dt > 0.0 {
            self.omega_mean + (self.omega - self.omega_mean) * (-dt / self.tau_c).exp()
        } else {
            self.omega
        }
    }

    /// Variance of ψ(t0 + dt): parameter uncertainty plus the tracker's future phase diffusion.
    pub(super) fn psi_var(&self, dt: f64) -> f64 {
        let g = self.gain(dt);
        let c = &self.cov;
        let mut v = c[0][0] + 2.0 * g * c[0][1] + g * g * c[1][1] + self.diffusion * dt.max(0.0);
        if self.tau_c > 0.0 && dt > 0.0 {
            let x = dt / self.tau_c;
            let e = (-x).exp();
            v += self.sigma_omega2 * self.tau_c * self.tau_c * (2.0 * x - 3.0 + 4.0 * e - e * e);
        }
        v.max(0.0)
    }

    /// Offset from t0 (s) at which ψ reaches `target`, starting the search at `guess`.
    pub(super) fn time_of(&self, target: f64, guess: f64) -> f64 {
        let mut dt = guess;
        for _ in 0..NEWTON_STEPS {
            let r = self.rate(dt).max(1e-9);
            dt -= (self.psi(dt) - target) / r;
        }
        dt
    }
}

/// Offset + harmonic shape per axis.
pub(super) type Coefs = [f64; MAX_M];

pub(super) fn shape(c: &Coefs, terms: usize, theta: f64) -> f64 {
    let (s1, c1) = theta.sin_cos();
    let (mut ch, mut sh) = (c1, s1);
    let mut v = 0.0;
    for h in 0..terms {
        v += c[1 + 2 * h] * ch + c[2 + 2 * h] * sh;
        let nc = ch * c1 - sh * s1;
        sh = sh * c1 + ch * s1;
        ch = nc;
    }
    v
}

/// The expected shape value at θ + ε for a phase error ε ~ N(0, `var`): harmonic h is
/// damped by exp(−h²·var/2), the characteristic function of the normal law.
pub(super) fn expected_shape(c: &Coefs, terms: usize, theta: f64, var: f64) -> f64 {
    let (s1, c1) = theta.sin_cos();
    let (mut ch, mut sh) = (c1, s1);
    let mut v = 0.0;
    for h in 0..terms {
        let k = (h + 1) as f64;
        v += (-0.5 * k * k * var).exp() * (c[1 + 2 * h] * ch + c[2 + 2 * h] * sh);
        let nc = ch * c1 - sh * s1;
        sh = sh * c1 + ch * s1;
        ch = nc;
    }
    v
}

pub(super) fn shape_slope(c: &Coefs, terms: usize, theta: f64) -> f64 {
    let (s1, c1) = theta.sin_cos();
    let (mut ch, mut sh) = (c1, s1);
    let mut v = 0.0;
    for h in 0..terms {
        v += (h + 1) as f64 * (c[2 + 2 * h] * ch - c[1 + 2 * h] * sh);
        let nc = ch * c1 - sh * s1;
        sh = sh * c1 + ch * s1;
        ch = nc;
    }
    v
}

/// Turning points of the channel shape within one cycle, ψ ascending in [ψ_base, ψ_base + 2π).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ShapeExtrema {
    pub(super) n: usize,
    pub(super) psi: [f64; MAX_SHAPE_EXTREMA],
    pub(super) kind: [ExtremumKind; MAX_SHAPE_EXTREMA],
    /// Shape value (without offset, unscaled).
    pub(super) value: [f64; MAX_SHAPE_EXTREMA],
}

impl ShapeExtrema {
    fn find(c: &Coefs, terms: usize, phi_c: f64) -> Self {
        let mut out = ShapeExtrema {
            n: 0,
            psi: [0.0; MAX_SHAPE_EXTREMA],
            kind: [ExtremumKind::Min; MAX_SHAPE_EXTREMA],
            value: [0.0; MAX_SHAPE_EXTREMA],
        };
        let steps = SCAN_PER_TERM * terms.max(1);
        let h = TAU / steps as f64;
        // Candidates, at most one per scan step: the list may hold more than the final cap.
        let mut cand = [(0.0f64, ExtremumKind::Min, 0.0f64); SCAN_PER_TERM * MAX_TERMS];
        let mut nc = 0;
        // Start off any symmetric point so a turning point never sits exactly on the grid.
        let start = SCAN_OFFSET * h;
        let mut d0 = shape_slope(c, terms, start);
        for i in 0..steps {
            let (a, b) = (start + i as f64 * h, start + (i + 1) as f64 * h);
            let d1 = shape_slope(c, terms, b);
            let kind = if d0 > 0.0 && d1 <= 0.0 {
                Some(ExtremumKind::Max)
            } else if d0 < 0.0 && d1 >= 0.0 {
                Some(ExtremumKind::Min)
            } else {
                None
            };
            if let Some(k) = kind {
                let (mut lo, mut hi) = (a, b);
                for _ in 0..BISECTIONS {
                    let mid = 0.5 * (lo + hi);
                    if (shape_slope(c, terms, mid) > 0.0) == (k == ExtremumKind::Max) {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                let th = 0.5 * (lo + hi);
                cand[nc] = (th, k, shape(c, terms, th));
                nc += 1;
            }
            d0 = d1;
        }
        // Remove adjacent (cyclic) pairs of low prominence; alternation is preserved.
        let (lo, hi) = cand[..nc]
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, u), e| {
                (l.min(e.2), u.max(e.2))
            });
        let p2p = hi - lo;
        if !(p2p > 0.0) {
            return out;
        }
        loop {
            if nc <= 2 {
                break;
            }
            let mut worst: Option<(usize, f64)> = None;
            for i in 0..nc {
                let d = (cand[i].2 - cand[(i + 1) % nc].2).abs();
                if d < PROMINENCE * p2p && worst.is_none_or(|(_, w)| d < w) {
                    worst = Some((i, d));
                }
            }
            let Some((i, _)) = worst else { break };
            let j = (i + 1) % nc;
            let (first, second) = if i < j { (i, j) } else { (j, i) };
            for k in second..nc - 1 {
                cand[k] = cand[k + 1];
            }
            nc -= 1;
            for k in first..nc - 1 {
                cand[k] = cand[k + 1];
            }
            nc -= 1;
        }
        let n = nc.min(MAX_SHAPE_EXTREMA);
        for i in 0..n {
            let th = if nc >= 2 {
                dwell_centre(c, terms, &cand[..nc], i, h, steps)
            } else {
                cand[i].0
            };
            out.psi[i] = th + phi_c;
            out.kind[i] = cand[i].1;
            out.value[i] = shape(c, terms, th);
        }
        out.n = n;
        out
    }
}

/// The time of turning point `i` of `cand` (θ, kind, value; cyclic, alternating): the midpoint
/// of the shape's crossings, on either side of it, of the level [`DWELL_LEVEL`] of its smaller
/// swing to a neighbour away from its value, each crossing the nearest one (scanned outwards in
/// steps of `h`, at most `steps` of them, then bisected).
fn dwell_centre(
    c: &Coefs,
    terms: usize,
    cand: &[(f64, ExtremumKind, f64)],
    i: usize,
    h: f64,
    steps: usize,
) -> f64 {
    let nc = cand.len();
    let (th, kind, v) = cand[i];
    let swing = (v - cand[(i + nc - 1) % nc].2)
        .abs()
        .min((v - cand[(i + 1) % nc].2).abs());
    let sign = if kind == ExtremumKind::Max { 1.0 } else { -1.0 };
    let level = v - sign * DWELL_LEVEL * swing;
    // Positive on the extremum's side of the level.
    let above = |x: f64| sign * (shape(c, terms, x) - level) > 0.0;
    let cross = |dir: f64| {
        let (mut a, mut b) = (th, th);
        for _ in 0..steps {
            b = a + dir * h;
            if !above(b) {
                break;
            }
            a = b;
        }
        for _ in 0..BISECTIONS {
            let mid = 0.5 * (a + b);
            if above(mid) {
                a = mid;
            } else {
                b = mid;
            }
        }
        0.5 * (a + b)
    };
    0.5 * (cross(-1.0) + cross(1.0))
}

/// A predicted extremum of the dominant channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Extremum {
    /// Predicted time, ns CLOCK_MONOTONIC.
    pub t_ns: u64,
    pub kind: ExtremumKind,
    /// The target point along the dominant direction expected at `t_ns`, m (for a
    /// rotation-only motion: the channel's value, rad): the turning point's value, drawn
    /// towards the mean by the phase uncertainty (see `expected_shape`).
    pub position: f64,
    /// Standard deviation of the predicted time, s (parameter covariance propagated, plus the
    /// tracker's phase diffusion up to that time).
    pub t_std_s: f64,
    /// Low-velocity window `[t0, t1]` (ns) around the extremum within which the channel stays
    /// within δ of `position`.
    pub window_ns: [u64; 2],
}

impl Extremum {
    pub(super) const EMPTY: Extremum = Extremum {
        t_ns: 0,
        kind: ExtremumKind::Min,
        position: 0.0,
        t_std_s: 0.0,
        window_ns: [0, 0],
    };
}

/// The whole motion model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct MotionModel {
    pub(super) terms: usize,
    /// Per axis `[c, p1, q1, …]` in θ = ψ − φ_c.
    pub(super) coef: [Coefs; 6],
    pub(super) phi_c: f64,
    /// Dominant channel weights (unit vector over the six axes).
    pub(super) channel: [f64; 6],
    /// The tracker's offset correction of the channel, and its amplitude scale.
    pub(super) offset_shift: f64,
    /// How an offset correction of the channel moves the axes (Σ_a channel_a·offset_dir_a = 1):
    /// along the dominant direction, never into the rotations.
    pub(super) offset_dir: [f64; 6],
    /// Added to the channel value to give the target point along the dominant direction
    /// (d·r, see `estimator::target`).
    pub(super) position_shift: f64,
    pub(super) scale: f64,
    pub(super) phase: PhaseModel,
    pub(super) extrema: ShapeExtrema,
}

/// Channel coefficients Σ_a w_a coef_a.
pub(super) fn channel_coefs(coef: &[Coefs; 6], w: &[f64; 6]) -> Coefs {
    let mut c = [0.0; MAX_M];
    for a in 0..6 {
        for (k, v) in c.iter_mut().enumerate() {
            *v += w[a] * coef[a][k];
        }
    }
    c
}

pub(super) fn ns_at(t0_ns: u64, dt_s: f64) -> u64 {
    let t = t0_ns as f64 + s_to_ns_f64(dt_s);
    if t <= 0.0 {
        0
    } else if t >= u64::MAX as f64 {
        u64::MAX
    } else if dt_s >= 0.0 {
        t0_ns.saturating_add(s_to_ns(dt_s))
    } else {
        t0_ns.saturating_sub(s_to_ns(-dt_s))
    }
}

impl MotionModel {
    pub(super) fn new(
        terms: usize,
        coef: [Coefs; 6],
        phi_c: f64,
        channel: [f64; 6],
        phase: PhaseModel,
    ) -> Self {
        let cc = channel_coefs(&coef, &channel);
        MotionModel {
            terms,
            coef,
            phi_c,
            channel,
            offset_shift: 0.0,
            offset_dir: channel,
            position_shift: 0.0,
            scale: 1.0,
            phase,
            extrema: ShapeExtrema::find(&cc, terms, phi_c),
        }
    }

    /// Predicted pose at `t_ns`.
    pub(super) fn predict(&self, t_ns: u64) -> [f64; 6] {
        let dt = elapsed_s(self.phase.t0_ns, t_ns);
        let theta = self.phase.psi(dt) - self.phi_c;
        std::array::from_fn(|a| {
            self.coef[a][0]
                + self.offset_shift * self.offset_dir[a]
                + self.scale * shape(&self.coef[a], self.terms, theta)
        })
    }

    /// The channel's value at `t_ns`.
    pub(super) fn channel_value(&self, t_ns: u64) -> f64 {
        let p = self.predict(t_ns);
        (0..6).map(|a| self.channel[a] * p[a]).sum()
    }

    /// Up to `k` extrema after `now_ns` with their windows of half-height `delta`.
    pub(super) fn next_extrema(
        &self,
        now_ns: u64,
        k: usize,
        delta: f64,
        out: &mut [Extremum; MAX_EXTREMA],
    ) -> usize {
        let ex = &self.extrema;
        if ex.n < 2 || !(self.scale > 0.0) {
            return 0;
        }
        let cc = channel_coefs(&self.coef, &self.channel);
        let offset = cc[0] + self.offset_shift + self.position_shift;
        // Phase half-widths of each shape extremum's δ-window, bounded by its neighbours.
        let mut half = [[0.0f64; 2]; MAX_SHAPE_EXTREMA];
        for i in 0..ex.n {
            let prev = if i == 0 {
                ex.psi[ex.n - 1] - TAU
            } else {
                ex.psi[i - 1]
            };
            let next = if i + 1 == ex.n {
                ex.psi[0] + TAU
            } else {
                ex.psi[i + 1]
            };
            for (side, gap) in [(0usize, ex.psi[i] - prev), (1, next - ex.psi[i])] {
                let sign = if side == 0 { -1.0 } else { 1.0 };
                let dev = |d: f64| {
                    let th = ex.psi[i] + sign * d - self.phi_c;
                    self.scale * (shape(&cc, self.terms, th) - ex.value[i]).abs()
                };
                half[i][side] = if dev(gap) <= delta {
                    gap
                } else {
                    let (mut lo, mut hi) = (0.0, gap);
                    for _ in 0..BISECTIONS {
                        let mid = 0.5 * (lo + hi);
                        if dev(mid) <= delta {
                            lo = mid
                        } else {
                            hi = mid
                        }
                    }
                    lo
                };
            }
        }
        let dt_now = elapsed_s(self.phase.t0_ns, now_ns);
        let psi_now = self.phase.psi(dt_now);
        let mut cycle = ((psi_now - ex.psi[0]) / TAU).floor() - 1.0;
        let mut count = 0;
        let mut guess = dt_now;
        let k = k.min(MAX_EXTREMA);
        while count < k {
            for i in 0..ex.n {
                if count == k {
                    break;
                }
                let target = ex.psi[i] + TAU * cycle;
                if target <= psi_now {
                    continue;
                }
                let dt = self.phase.time_of(target, guess);
                guess = dt;
                let t_lo = self.phase.time_of(target - half[i][0], dt);
                let t_hi = self.phase.time_of(target + half[i][1], dt);
                let var = self.phase.psi_var(dt);
                let std = var.sqrt() / self.phase.rate(dt).max(1e-9);
                // Where the target is expected at that time, given the phase uncertainty:
                // the turning point's value when the phase is certain, nearer the mean when
                // not (the least-squares prediction of the position the tool meets).
                let th = ex.psi[i] - self.phi_c;
                out[count] = Extremum {
                    t_ns: ns_at(self.phase.t0_ns, dt),
                    kind: ex.kind[i],
                    position: offset + self.scale * expected_shape(&cc, self.terms, th, var),
                    t_std_s: std,
                    window_ns: [ns_at(self.phase.t0_ns, t_lo), ns_at(self.phase.t0_ns, t_hi)],
                };
                count += 1;
            }
            cycle += 1.0;
        }
        count
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rt::clock::ns_to_s;
    use std::f64::consts::PI;

    fn sine_model(omega: f64, amplitude: f64) -> MotionModel {
        let mut coef = [[0.0; MAX_M]; 6];
        // y = amplitude · sin θ on x, with φ_c = 0.
        coef[0][2] = amplitude;
        let phase = PhaseModel {
            t0_ns: 1_000_000_000,
            psi0: 0.0,
            omega,
            omega_mean: omega,
            tau_c: 0.0,
            sigma_omega2: 0.0,
            cov: [[1e-6, 0.0], [0.0, 1e-8]],
            diffusion: 0.0,
        };
        MotionModel::new(1, coef, 0.0, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0], phase)
    }

    #[test]
    fn the_expected_shape_averages_over_the_phase_error() {
        // A fundamental and a second harmonic, averaged over a normal phase error by direct
        // quadrature (±8σ, 4001 nodes): the damping exp(−h²σ²/2) per harmonic.
        let mut c = [0.0; MAX_M];
        (c[1], c[2], c[3], c[4]) = (0.004, 0.01, -0.002, 0.003);
        for (theta, sd) in [(0.3, 0.0), (0.3, 0.4), (2.0, 1.1), (-1.0, 2.5)] {
            let n = 4001;
            let (mut num, mut den) = (0.0, 0.0);
            for k in 0..n {
                let e = if sd > 0.0 {
                    8.0 * sd * (2.0 * k as f64 / (n - 1) as f64 - 1.0)
                } else {
                    0.0
                };
                let w = if sd > 0.0 {
                    (-0.5 * (e / sd).powi(2)).exp()
                } else {
                    1.0
                };
                num += w * shape(&c, 2, theta + e);
                den += w;
            }
            let got = expected_shape(&c, 2, theta, sd * sd);
            assert!(
                (got - num / den).abs() < 1e-12,
                "{theta} {sd}: {got} vs {}",
                num / den
            );
        }
        // No uncertainty: the shape itself.
        assert_eq!(expected_shape(&c, 2, 0.7, 0.0), shape(&c, 2, 0.7));
    }

    #[test]
    fn sine_extrema_and_windows_are_exact() {
        let w = TAU * 0.25;
        let m = sine_model(w, 0.01);
        assert_eq!(m.extrema.n, 2);
        let mut out = [Extremum::EMPTY; MAX_EXTREMA];
        let n = m.next_extrema(1_000_000_000, 3, 0.001, &mut out);
        assert_eq!(n, 3);
        // Max at ψ = π/2 → 1 s after t0, min at 3 s, max at 5 s.
        let expect = [
            (2.0, ExtremumKind::Max, 0.01),
            (4.0, ExtremumKind::Min, -0.01),
            (6.0, ExtremumKind::Max, 0.01),
        ];
        for (e, (t, k, p)) in out[..n].iter().zip(expect) {
            assert!((ns_to_s(e.t_ns) - t).abs() < 1e-9, "{e:?}");
            assert_eq!(e.kind, k);
            // The turning point's value, damped by the phase uncertainty at that time.
            let var = m.phase.psi_var(t - 1.0);
            assert!(var > 0.0);
            assert!((e.position - p * (-0.5 * var).exp()).abs() < 1e-12, "{e:?}");
            // |A cos(ω d)| … deviation from the peak is A(1 − cos ωd) = δ.
            let d = (1.0f64 - 0.1).acos() / w;
            assert!((ns_to_s(e.t_ns - e.window_ns[0]) - d).abs() < 1e-6);
            assert!((ns_to_s(e.window_ns[1] - e.t_ns) - d).abs() < 1e-6);
        }
        // Timing std: sqrt(var ψ)/ω with var ψ = 1e-6 + dt²·1e-8.
        let dt: f64 = 1.0;
        let want = (1e-6 + dt * dt * 1e-8).sqrt() / w;
        assert!((out[0].t_std_s - want).abs() < 1e-12);
    }

    #[test]
    fn harmonic_shape_keeps_true_turning_points_only() {
        // cos⁴ breathing: −cos⁴x = −3/8 − cos2x/2 − cos4x/8 in θ = 2x; the flat plateau is one
        // maximum even though the derivative nearly vanishes around it.
        let mut coef = [[0.0; MAX_M]; 6];
        coef[2][1] = -0.5;
        coef[2][3] = -0.125;
        let mut m = sine_model(1.0, 0.0);
        m = MotionModel::new(2, coef, 0.0, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0], m.phase);
        assert_eq!(m.extrema.n, 2);
        let kinds: Vec<_> = m.extrema.kind[..2].to_vec();
        assert!(kinds.contains(&ExtremumKind::Max) && kinds.contains(&ExtremumKind::Min));
    }

    #[test]
    fn a_flat_dwell_is_timed_at_its_centre_despite_a_small_shape_error() {
        // cos⁴ breathing with a 1 % error in one second-harmonic coefficient: the plateau's
        // stationary point moves (8·0.01)^⅓ ≈ 0.43 rad from θ = π (the slope there is
        // −ε³/4 + 0.02), the plateau's flanks hardly move.
        let mut coef = [[0.0; MAX_M]; 6];
        coef[2][1] = -0.5;
        coef[2][3] = -0.125;
        coef[2][4] = 0.01;
        let m = MotionModel::new(
            2,
            coef,
            0.0,
            [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            sine_model(1.0, 0.0).phase,
        );
        let ex = &m.extrema;
        let max = (0..ex.n)
            .find(|&i| ex.kind[i] == ExtremumKind::Max)
            .unwrap();
        let off = (ex.psi[max] - PI).rem_euclid(TAU);
        let off = off.min(TAU - off);
        assert!(off < 0.05, "maximum at {} rad, {off} from π", ex.psi[max]);
        // The sharp end-inhale minimum stays where the shape turns.
        let min = (0..ex.n)
            .find(|&i| ex.kind[i] == ExtremumKind::Min)
            .unwrap();
        let off = ex.psi[min].rem_euclid(TAU);
        assert!(off.min(TAU - off) < 0.05, "minimum at {}", ex.psi[min]);
        // The reported value is the shape's there.
        assert!(
            (ex.value[max] - shape(&channel_coefs(&m.coef, &m.channel), 2, ex.psi[max])).abs()
                < 1e-12
        );
    }

    #[test]
    fn reverting_phase_law_is_consistent() {
        let p = PhaseModel {
            t0_ns: 0,
            psi0: 0.5,
            omega: 1.2,
            omega_mean: 1.0,
            tau_c: 3.0,
            sigma_omega2: 0.01,
            cov: [[0.0; 2]; 2],
            diffusion: 0.0,
        };
        let dt = 2.0;
        let h = 1e-6;
        let num_rate = (p.psi(dt + h) - p.psi(dt - h)) / (2.0 * h);
        assert!((num_rate - p.rate(dt)).abs() < 1e-6);
        let t = p.time_of(p.psi(dt), 0.0);
        assert!((t - dt).abs() < 1e-9);
        assert!(p.psi_var(dt) > 0.0 && p.psi_var(2.0 * dt) > p.psi_var(dt));
    }
}
