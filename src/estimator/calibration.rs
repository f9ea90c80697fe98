//! Live calibration of the extremum-time uncertainty from the estimator's own predictions.
//!
//! Owns the prediction history. Every next-extremum prediction the estimator publishes while
//! Locked on the ensemble is later confirmed or refuted by the data: once the motion has gone
//! half a period past the predicted time, the turning point the window then shows (a local
//! midpoint of the smoothed channel's crossings of a level near the extreme) gives the prediction's error, out of
//! sample by construction (the prediction was made before the data existed). The reported σ
//! is scaled by the running RMS of the standardized errors e/σ, with a prior of a calibrated
//! σ (scale 1) that dominates until a few predictions are confirmed. In-window backtests
//! cannot do this: their shape and phase law were fitted on the data they are judged on, and
//! they err less than live predictions (README, *The estimator on patient traces*). Fixed
//! size, no allocation; time is a parameter.

use super::ensemble::Shape;
use super::model::{Extremum, ExtremumKind};
// A turning point must be left by this fraction of the channel's peak-to-peak: the bench's
// truth's rule, so the live calibration confirms what the bench would.
use super::traces::PROMINENCE;
use super::window::SampleWindow;
use crate::rt::clock::{elapsed_s, s_to_ns_f64};

/// Predictions waiting for their turning point.
const PENDING: usize = 32;
/// At most one prediction is recorded per this interval, s (an estimate is published much
/// more often than its prediction changes).
const RECORD_EVERY_S: f64 = 0.25;
/// A prediction is judged once the data runs this many periods past its time; the turning
/// point is searched within as many periods either side of it.
const SEARCH: f64 = 0.75;
/// Running mean over 2·SMOOTH + 1 samples.
const SMOOTH: usize = 2;
/// Weight of the standardized errors: each new one multiplies the old ones by this.
const FORGET: f64 = 0.97;
/// The prior: this many standardized errors of 1.
const PRIOR: f64 = 5.0;
/// A standardized error counts at most this much (a missed turning point is one outlier,
/// not a verdict on the σ).
const Z_MAX: f64 = 10.0;
/// The scale stays within this range.
const SCALE_RANGE: (f64, f64) = (0.5, 4.0);

#[derive(Debug, Clone, Copy)]
struct Pending {
    t_ns: u64,
    std_s: f64,
    kind: ExtremumKind,
    period_ns: f64,
}

/// The history of published predictions and the running calibration.
#[derive(Debug, Clone, Copy)]
pub(super) struct Calibration {
    pending: [Option<Pending>; PENDING],
    last_record_ns: Option<u64>,
    /// Σ λ^k z_k² and Σ λ^k over the confirmed predictions.
    z2: f64,
    weight: f64,
    confirmed: u64,
}

impl Calibration {
    pub(super) const NEW: Calibration = Calibration {
        pending: [None; PENDING],
        last_record_ns: None,
        z2: 0.0,
        weight: 0.0,
        confirmed: 0,
    };

    /// Factor applied to the model's σ of an extremum time.
    pub(super) fn scale(&self) -> f64 {
        ((PRIOR + self.z2) / (PRIOR + self.weight))
            .sqrt()
            .clamp(SCALE_RANGE.0, SCALE_RANGE.1)
    }

    /// Predictions confirmed so far.
    #[cfg(test)]
    pub(super) fn confirmed(&self) -> u64 {
        self.confirmed
    }

    /// Remember the published next extremum `ex` (its unscaled σ) made at `now_ns`.
    pub(super) fn record(&mut self, now_ns: u64, ex: &Extremum, period_s: f64) {
        if !(ex.t_std_s > 0.0 && period_s > 0.0) || ex.t_ns <= now_ns {
            return;
        }
        if self
            .last_record_ns
            .is_some_and(|t| now_ns >= t && ((now_ns - t) as f64) < s_to_ns_f64(RECORD_EVERY_S))
        {
            return;
        }
        self.last_record_ns = Some(now_ns);
        let p = Pending {
            t_ns: ex.t_ns,
            std_s: ex.t_std_s,
            kind: ex.kind,
            period_ns: s_to_ns_f64(period_s),
        };
        // A free slot, else the oldest prediction gives way.
        let slot = self
            .pending
            .iter()
            .position(Option::is_none)
            .unwrap_or_else(|| {
                (0..PENDING)
                    .min_by_key(|&k| self.pending[k].map_or(0, |q| q.t_ns))
                    .unwrap_or(0)
            });
        self.pending[slot] = Some(p);
    }

    /// Judge every prediction whose turning point the window now shows.
    /// `ptp`: the channel's peak-to-peak, in its units.
    pub(super) fn resolve(&mut self, now_ns: u64, win: &SampleWindow, shape: &Shape, ptp: f64) {
        let oldest = win.oldest_t().unwrap_or(u64::MAX);
        for k in 0..PENDING {
            let Some(p) = self.pending[k] else {
                continue;
            };
            let reach = (SEARCH * p.period_ns) as u64;
            if now_ns < p.t_ns.saturating_add(reach) {
                continue;
            }
            self.pending[k] = None;
            if p.t_ns.saturating_sub(reach) < oldest {
                continue;
            }
            let span = [p.t_ns - reach, p.t_ns + reach];
            let Some(t) = turning_point(win, shape, p.kind, span, p.t_ns, PROMINENCE * ptp) else {
                continue;
            };
            let z = (elapsed_s(t, p.t_ns) / p.std_s).clamp(-Z_MAX, Z_MAX);
            self.z2 = FORGET * self.z2 + z * z;
            self.weight = FORGET * self.weight + 1.0;
            self.confirmed += 1;
        }
    }
}

/// The time of the `kind` turning point of the channel within `[lo, hi]` nearest `t_ns`.
/// Turning points are those of a running mean of the channel that it leaves by more than
/// `prominence` (zig-zag with hysteresis: wiggles and noise are not turning points); each is
/// timed as the midpoint of the two crossings of the level half that far from it (the flanks
/// are steep where a breath's dwell is flat, so noise moves these times least; the extreme's
/// own sample when one side does not cross). `None` when the span shows none of that kind.
fn turning_point(
    win: &SampleWindow,
    shape: &Shape,
    kind: ExtremumKind,
    [lo, hi]: [u64; 2],
    t_ns: u64,
    prominence: f64,
) -> Option<u64> {
    let sign = match kind {
        ExtremumKind::Max => 1.0,
        ExtremumKind::Min => -1.0,
    };
    let (i0, i1) = (win.first_at_or_after(lo), win.first_at_or_after(hi));
    // Sample i's time and the signed running mean around it.
    let smooth = |i: usize| {
        let (t, _) = shape.channel(win, i)?;
        let (mut s, mut n) = (0.0, 0.0);
        for j in i.saturating_sub(SMOOTH).max(i0)..(i + SMOOTH + 1).min(i1) {
            if let Some((_, y)) = shape.channel(win, j) {
                s += y;
                n += 1.0;
            }
        }
        Some((t, sign * s / n))
    };
    // The time the signed mean first drops below `level` walking from `from` by `step`
    // (linear between that sample and the previous one).
    let crossing = |from: usize, level: f64, step: isize| {
        let mut prev = smooth(from)?;
        let mut i = from as isize + step;
        while i >= i0 as isize && i < i1 as isize {
            if let Some(cur) = smooth(i as usize) {
                if cur.1 < level {
                    let u = (prev.1 - level) / (prev.1 - cur.1);
                    return Some(prev.0 as f64 + u * (cur.0 as f64 - prev.0 as f64));
                }
                prev = cur;
            }
            i += step;
        }
        None
    };
    // Zig-zag on the signed mean: `top` the running extreme of our kind, `bottom` the other.
    let (mut top, mut bottom) = (None::<(usize, f64)>, None::<(usize, f64)>);
    let mut rising = None::<bool>;
    let mut found = None::<u64>;
    for i in i0..i1 {
        let Some((_, v)) = smooth(i) else {
            continue;
        };
        if top.is_none_or(|b| v > b.1) {
            top = Some((i, v));
        }
        if bottom.is_none_or(|b| v < b.1) {
            bottom = Some((i, v));
        }
        let (Some((it, vt)), Some((_, vb))) = (top, bottom) else {
            continue;
        };
        if rising != Some(false) && vt - v > prominence {
            // A turning point of our kind at `it`, unless it is where the span starts.
            if it > i0 {
                let level = vt - 0.5 * prominence;
                let t = match (crossing(it, level, -1), crossing(it, level, 1)) {
                    (Some(a), Some(b)) => (0.5 * (a + b)).round() as u64,
                    _ => win.get(it).0,
                };
                if found.is_none_or(|f| t.abs_diff(t_ns) < f.abs_diff(t_ns)) {
                    found = Some(t);
                }
            }
            rising = Some(false);
            bottom = Some((i, v));
        } else if rising != Some(true) && v - vb > prominence {
            rising = Some(true);
            top = Some((i, v));
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::super::model::PhaseModel;
    use super::*;
    use crate::estimator::linalg::MAX_M;
    use crate::rt::clock::{ns_to_s, s_to_ns};
    use std::f64::consts::TAU;

    fn z_shape() -> Shape {
        let mut coef = [0.0; MAX_M];
        coef[2] = 1.0;
        Shape {
            coef,
            terms: 1,
            phi_c: 0.0,
            phase: PhaseModel {
                t0_ns: 0,
                psi0: 0.0,
                omega: 1.0,
                omega_mean: 1.0,
                tau_c: 0.0,
                sigma_omega2: 0.0,
                cov: [[0.0; 2]; 2],
                diffusion: 0.0,
            },
            weights: [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            mask: 0b100,
        }
    }

    fn ex(t_s: f64, std_s: f64, kind: ExtremumKind) -> Extremum {
        Extremum {
            t_ns: s_to_ns(t_s),
            kind,
            position: 0.0,
            t_std_s: std_s,
            window_ns: [0, 0],
        }
    }

    /// A 4 s sine on z sampled at 15 fps from 0 to `until` s: maxima at 1 + 4k s.
    fn sine_window(until: f64) -> SampleWindow {
        let mut win = SampleWindow::new(4096);
        let mut t = 0.0;
        while t <= until {
            let y = (TAU * t / 4.0).sin();
            win.push(s_to_ns(t), [0.0, 0.0, y, 0.0, 0.0, 0.0], 0b100);
            t += 1.0 / 15.0;
        }
        win
    }

    #[test]
    fn the_scale_follows_the_confirmed_errors() {
        // Every prediction is 0.2 s late with σ = 0.05 s: z = 4, so the scale moves from 1
        // towards 4 as they are confirmed; predictions not yet due are not judged.
        let win = sine_window(60.0);
        let s = z_shape();
        let mut c = Calibration::NEW;
        assert_eq!(c.scale(), 1.0);
        for k in 2..12 {
            let t_max = 1.0 + 4.0 * k as f64;
            c.record(
                s_to_ns(t_max - 1.0),
                &ex(t_max + 0.2, 0.05, ExtremumKind::Max),
                4.0,
            );
            c.resolve(s_to_ns(t_max - 0.5), &win, &s, 2.0);
        }
        assert_eq!(c.confirmed(), 9);
        let want = ((PRIOR + 16.0 * (0..9).map(|k| FORGET.powi(k)).sum::<f64>())
            / (PRIOR + (0..9).map(|k| FORGET.powi(k)).sum::<f64>()))
        .sqrt();
        assert!((c.scale() - want).abs() < 0.05, "{} vs {want}", c.scale());
        assert!(c.scale() > 3.0);
        // Exact predictions pull it back down.
        for k in 12..14 {
            let t_max = 1.0 + 4.0 * k as f64;
            c.record(
                s_to_ns(t_max - 1.0),
                &ex(t_max, 0.05, ExtremumKind::Max),
                4.0,
            );
        }
        let before = c.scale();
        c.resolve(60e9 as u64, &win, &s, 2.0);
        assert_eq!(c.confirmed(), 12);
        assert!(c.scale() < before, "{} vs {before}", c.scale());
    }

    #[test]
    fn a_turning_point_is_found_where_the_motion_turns_and_nowhere_else() {
        let win = sine_window(20.0);
        let s = z_shape();
        let ns = s_to_ns;
        // The minimum at 7 s, searched for within ±2 s of 7.3 s.
        let t = turning_point(
            &win,
            &s,
            ExtremumKind::Min,
            [ns(5.3), ns(9.3)],
            ns(7.3),
            0.6,
        );
        assert!((ns_to_s(t.unwrap()) - 7.0).abs() < 0.02, "{t:?}");
        // The nearest of two maxima (1 and 5 s) to 3.5 s.
        let t = turning_point(
            &win,
            &s,
            ExtremumKind::Max,
            [ns(0.0), ns(7.0)],
            ns(3.5),
            0.6,
        );
        assert!((ns_to_s(t.unwrap()) - 5.0).abs() < 0.02, "{t:?}");
        // Within 7.5–8.8 s the sine only rises; a wiggle smaller than the prominence is none.
        assert!(
            turning_point(
                &win,
                &s,
                ExtremumKind::Max,
                [ns(7.5), ns(8.8)],
                ns(8.0),
                0.6
            )
            .is_none()
        );
        assert!(
            turning_point(
                &win,
                &s,
                ExtremumKind::Max,
                [ns(0.0), ns(20.0)],
                ns(9.0),
                2.5
            )
            .is_none()
        );
    }
}
