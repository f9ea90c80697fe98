//! Full mode's servo delay, learned from the arm's measured pose: how long after a `servo_cp`
//! set-point is sent the arm's reported `measured_cp` is there (the command path, the
//! streamer's period and the arm's tracking lag together). A `servo_cp` has no completion,
//! so this is the only way to learn it.
//!
//! The model: the measured position m(t) (stamped at its arrival) is the commanded stream
//! c(t − d) plus a constant offset (tool calibration, sag) plus noise. c is the sent
//! set-points, linearly interpolated between ticks, held over a gap (a jaw move: the arm
//! stays at the last set-point), and held before the stream's first set-point (a stream
//! starts where the arm rests; a `move_cp` restarts it). For each of [`CANDIDATES`] delays
//! on a grid over `[min_s, max_s]` the learner keeps exponentially forgotten sums of the
//! residual e = m(t) − c(t − d) and of |e|²; the candidate with the least residual variance
//! (the offset removed) wins, refined by a parabola through its neighbours.
//!
//! Gates: a sample counts only when the set-points it is compared with span at least
//! `min_motion_m` (without motion every delay fits alike) and every candidate can be
//! evaluated (the kept set-points reach back `max_s`). The learned value is used once
//! `min_samples` such samples were taken and the best candidate's residual variance is below
//! [`CONTRAST`] of the measured pose's own variance (the stream explains the motion: an arm
//! that does not follow its set-points is not fitted); until then, the configured prior. Pure: time is a parameter; the buffers are allocated in
//! [`ServoDelay::new`] and never grow.
//!
//! The tracking monitor (SAFETY.md, *Arm goals*): one constant fitted over `window_s` cannot
//! follow a delay that changes within seconds, and the prior stays in use for an arm that
//! does not follow its set-points. So every informative sample is also judged against the
//! delay in use: the residual m(t) − c(t − d̂), its slow mean (the offset) removed, as an RMS
//! forgotten over [`TRACK_WINDOW_S`] ([`ServoDelay::tracking_residual_m`]). Full mode holds
//! its action while that is beyond `track_tolerance_m` and asks for a fresh fit
//! ([`ServoDelay::relearn`]: the sums restart, the value in use is kept until the new fit
//! takes over).
//!
//! A stream that stands still (its set-points over the delay range span less than
//! `min_motion_m`) teaches nothing, but it also makes a delay error harmless: any delay in the
//! range puts the arm within `min_motion_m` of the same place. Such a stretch is judged on
//! its own ([`ServoDelay::still_residual_m`]): the measured pose against the still set-point
//! and the offset last learned while the stream moved, so an arm that stands where its
//! set-points say counts as following and one that does not (frozen elsewhere) does not.

use super::config::{SERVO_SETPOINTS, ServoDelayConfig};
use crate::rt::clock::{ns_to_s, s_to_ns, s_to_ns_f64};

/// Candidate delays on the grid over `[min_s, max_s]`.
pub const CANDIDATES: usize = 101;
/// The best candidate's residual variance must be below this fraction of the measured
/// pose's variance for the fit to be used.
pub const CONTRAST: f64 = 0.25;
/// Time constant of the tracking monitor's residual RMS, s: short enough that a change shows
/// before the next cut, long enough that no single pose report decides.
pub const TRACK_WINDOW_S: f64 = 0.5;

/// One `measured_cp` as the release loop gets it: its arrival time and the tip position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasuredPose {
    pub t_ns: u64,
    pub position: [f64; 3],
}

/// What the learner holds, for reports (`intersync run`'s summary and `--json`).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ServoDelaySummary {
    /// The delay in use, s: learned, or the prior.
    pub delay_s: f64,
    /// Whether `delay_s` is learned.
    pub learned: bool,
    /// Informative samples taken.
    pub samples: u64,
    /// Full mode's tracking monitor: actions held because the residual was beyond
    /// `track_tolerance_m` (once per hold), and the largest residual judged at an action, mm.
    #[serde(default)]
    pub tracking_holds: u64,
    #[serde(default)]
    pub max_residual_mm: f64,
}

/// The servo-delay learner. See the module documentation.
#[derive(Debug, Clone)]
pub struct ServoDelay {
    learn: bool,
    prior_ns: u64,
    min_ns: u64,
    step_ns: u64,
    /// Two set-points further apart than this bound a gap (held, not interpolated).
    gap_ns: u64,
    window_ns: f64,
    min_samples: u64,
    min_motion_m: f64,
    /// Sent set-points (time, position), a ring: `len` entries ending before `next`.
    setpoints: Box<[(u64, [f64; 3])]>,
    len: usize,
    next: usize,
    /// The oldest kept set-point is the stream's first (nothing was overwritten since).
    from_start: bool,
    /// Per candidate: forgotten sums of the residual and of its square; their weight.
    sum: Box<[[f64; 3]]>,
    sum_sq: Box<[f64]>,
    /// The same of the measured position itself.
    measured_sum: [f64; 3],
    measured_sum_sq: f64,
    weight: f64,
    last_sample_ns: u64,
    /// c(t − d) of the sample being taken, per candidate (scratch).
    commanded: Box<[[f64; 3]]>,
    samples: u64,
    /// Informative samples since the sums last restarted ([`ServoDelay::relearn`]).
    fresh: u64,
    learned_ns: Option<u64>,
    /// The tracking monitor: forgotten sum of the squared residual at the delay in use and
    /// its weight, the samples since the last restart and the last one's time.
    track_window_ns: f64,
    track_sq: f64,
    track_weight: f64,
    track_last_ns: u64,
    holds: u64,
    max_residual_m: f64,
    /// The offset (m − c at the delay in use, its slow mean) at the last informative sample;
    /// kept over a re-learn, the reference a still stream is judged against.
    offset: [f64; 3],
    /// The current stretch of samples taken while the stream stood still: its first and last
    /// sample's time and the largest distance of the measured pose from the still set-point
    /// plus `offset`.
    still_since_ns: Option<u64>,
    still_last_ns: u64,
    still_max_m: f64,
}

impl ServoDelay {
    /// A learner over `cfg`'s range with `prior_s` until learned; `servo_period_ns` is the
    /// stream's tick. `cfg` must have passed [`ServoDelayConfig::validate`].
    pub fn new(cfg: &ServoDelayConfig, prior_s: f64, servo_period_ns: u64) -> ServoDelay {
        let min_ns = s_to_ns(cfg.min_s);
        let span_ns = s_to_ns(cfg.max_s).saturating_sub(min_ns);
        ServoDelay {
            learn: cfg.learn,
            prior_ns: s_to_ns(prior_s),
            min_ns,
            step_ns: (span_ns / (CANDIDATES as u64 - 1)).max(1),
            gap_ns: servo_period_ns.saturating_mul(3),
            window_ns: s_to_ns_f64(cfg.window_s),
            min_samples: u64::from(cfg.min_samples),
            min_motion_m: cfg.min_motion_m,
            setpoints: vec![(0, [0.0; 3]); SERVO_SETPOINTS].into_boxed_slice(),
            len: 0,
            next: 0,
            from_start: false,
            sum: vec![[0.0; 3]; CANDIDATES].into_boxed_slice(),
            sum_sq: vec![0.0; CANDIDATES].into_boxed_slice(),
            measured_sum: [0.0; 3],
            measured_sum_sq: 0.0,
            weight: 0.0,
            last_sample_ns: 0,
            commanded: vec![[0.0; 3]; CANDIDATES].into_boxed_slice(),
            samples: 0,
            fresh: 0,
            learned_ns: None,
            track_window_ns: s_to_ns_f64(TRACK_WINDOW_S),
            track_sq: 0.0,
            track_weight: 0.0,
            track_last_ns: 0,
            holds: 0,
            max_residual_m: 0.0,
            offset: [0.0; 3],
            still_since_ns: None,
            still_last_ns: 0,
            still_max_m: 0.0,
        }
    }

    /// The delay to lead by, ns: learned, or the prior.
    pub fn delay_ns(&self) -> u64 {
        self.learned_ns.unwrap_or(self.prior_ns)
    }

    /// Whether the delay in use is learned (not the prior).
    pub fn is_learned(&self) -> bool {
        self.learned_ns.is_some()
    }

    pub fn summary(&self) -> ServoDelaySummary {
        ServoDelaySummary {
            delay_s: ns_to_s(self.delay_ns()),
            learned: self.learned_ns.is_some(),
            samples: self.samples,
            tracking_holds: self.holds,
            max_residual_mm: self.max_residual_m * 1e3,
        }
    }

    /// The tracking residual at `now_ns`, m: the RMS of the measured pose against the stream
    /// delayed by the delay in use, its offset removed, over the last [`TRACK_WINDOW_S`].
    /// `None` while it cannot be judged: fewer than `min_samples` informative samples since
    /// the last restart, or none for four windows (the stream stood still: without motion a
    /// delay error moves nothing).
    pub fn tracking_residual_m(&self, now_ns: u64) -> Option<f64> {
        let stale = now_ns.saturating_sub(self.track_last_ns) as f64 > 4.0 * self.track_window_ns;
        (self.fresh >= self.min_samples && !stale && self.track_weight > 0.0)
            .then(|| (self.track_sq / self.track_weight).sqrt())
    }

    /// The still stream's residual at `now_ns`, m: when the stream has stood still (see the
    /// module documentation) for at least [`TRACK_WINDOW_S`] of samples up to one no older
    /// than four such windows, the largest distance over that stretch of the measured pose
    /// from the still set-point plus the offset last learned. `None` otherwise.
    pub fn still_residual_m(&self, now_ns: u64) -> Option<f64> {
        let since = self.still_since_ns?;
        let long = (self.still_last_ns - since) as f64 >= self.track_window_ns;
        let fresh =
            (now_ns.saturating_sub(self.still_last_ns) as f64) <= 4.0 * self.track_window_ns;
        (long && fresh).then_some(self.still_max_m)
    }

    /// An action was judged on `residual_m` (kept for the summary's largest).
    pub fn judged(&mut self, residual_m: f64) {
        self.max_residual_m = self.max_residual_m.max(residual_m);
    }

    /// An action is held on the residual: forget what was learned (the value in use is kept
    /// until a fit of the new samples replaces it) and count the hold.
    pub fn relearn(&mut self) {
        self.holds += 1;
        self.sum.fill([0.0; 3]);
        self.sum_sq.fill(0.0);
        self.measured_sum = [0.0; 3];
        self.measured_sum_sq = 0.0;
        self.weight = 0.0;
        self.fresh = 0;
        self.track_sq = 0.0;
        self.track_weight = 0.0;
    }

    /// The grid candidate nearest `delay_ns`.
    fn candidate_of(&self, delay_ns: u64) -> usize {
        let k = delay_ns.saturating_sub(self.min_ns) as f64 / self.step_ns as f64;
        (k.round() as usize).min(CANDIDATES - 1)
    }

    /// A `servo_cp` to `position` left at `t_ns`.
    pub fn on_setpoint(&mut self, t_ns: u64, position: [f64; 3]) {
        if self.len > 0 && self.at(self.len - 1).0 > t_ns {
            return;
        }
        if self.len == 0 {
            self.from_start = true;
        } else if self.len == self.setpoints.len() {
            self.from_start = false;
        }
        self.setpoints[self.next] = (t_ns, position);
        self.next = (self.next + 1) % self.setpoints.len();
        self.len = (self.len + 1).min(self.setpoints.len());
    }

    /// The arm was sent a trajectory (`move_cp`): the next stream starts afresh.
    pub fn restart(&mut self) {
        self.len = 0;
        self.from_start = false;
        self.still_since_ns = None;
    }

    /// The `k`-th kept set-point, oldest first.
    fn at(&self, k: usize) -> (u64, [f64; 3]) {
        let n = self.setpoints.len();
        self.setpoints[(self.next + n - self.len + k) % n]
    }

    /// The commanded position at `t_ns` from set-point index `j` (the newest at or before
    /// `t_ns`; `None`: before the oldest kept).
    fn commanded_at(&self, j: Option<usize>, t_ns: u64) -> Option<[f64; 3]> {
        let Some(j) = j else {
            return self.from_start.then(|| self.at(0).1);
        };
        let (t0, p0) = self.at(j);
        if j + 1 == self.len {
            return Some(p0);
        }
        let (t1, p1) = self.at(j + 1);
        if t1 - t0 > self.gap_ns || t1 == t0 {
            return Some(p0);
        }
        let u = (t_ns - t0) as f64 / (t1 - t0) as f64;
        Some(std::array::from_fn(|i| p0[i] + (p1[i] - p0[i]) * u))
    }

    /// Learns from one measured pose.
    pub fn on_measured(&mut self, m: MeasuredPose) {
        if self.len == 0 || m.t_ns <= self.last_sample_ns {
            return;
        }
        if !m.position.iter().all(|v| v.is_finite()) {
            return;
        }
        // c(t − d_k) for every candidate, walking the set-points back once (t − d_k falls).
        let mut j = Some(self.len - 1);
        for k in 0..CANDIDATES {
            let d = self.min_ns + k as u64 * self.step_ns;
            let Some(t) = m.t_ns.checked_sub(d) else {
                return;
            };
            while let Some(i) = j {
                if self.at(i).0 <= t {
                    break;
                }
                j = i.checked_sub(1);
            }
            match self.commanded_at(j, t) {
                Some(c) => self.commanded[k] = c,
                None => return,
            }
        }
        let c0 = self.commanded[0];
        let motion = self
            .commanded
            .iter()
            .map(|c| distance(c, &c0))
            .fold(0.0, f64::max);
        let k = self.candidate_of(self.delay_ns());
        if motion < self.min_motion_m {
            if m.t_ns > self.still_last_ns {
                let expected = add(&self.commanded[k], &self.offset);
                let r = distance(&m.position, &expected);
                match self.still_since_ns {
                    Some(_) => self.still_max_m = self.still_max_m.max(r),
                    None => {
                        self.still_since_ns = Some(m.t_ns);
                        self.still_max_m = r;
                    }
                }
                self.still_last_ns = m.t_ns;
            }
            return;
        }
        self.still_since_ns = None;
        let keep = if self.last_sample_ns == 0 {
            0.0
        } else {
            (-((m.t_ns - self.last_sample_ns) as f64) / self.window_ns).exp()
        };
        self.last_sample_ns = m.t_ns;
        self.weight = self.weight * keep + 1.0;
        for (s, v) in self.measured_sum.iter_mut().zip(m.position) {
            *s = *s * keep + v;
        }
        self.measured_sum_sq =
            self.measured_sum_sq * keep + m.position.iter().map(|v| v * v).sum::<f64>();
        for k in 0..CANDIDATES {
            let e: [f64; 3] = std::array::from_fn(|i| m.position[i] - self.commanded[k][i]);
            for (s, v) in self.sum[k].iter_mut().zip(e) {
                *s = *s * keep + v;
            }
            self.sum_sq[k] = self.sum_sq[k] * keep + e.iter().map(|v| v * v).sum::<f64>();
        }
        self.samples += 1;
        self.fresh += 1;
        // The monitor: the residual at the delay in use, its offset (the slow mean) removed.
        self.offset = self.sum[k].map(|v| v / self.weight);
        let r2: f64 = (0..3)
            .map(|i| (m.position[i] - self.commanded[k][i] - self.offset[i]).powi(2))
            .sum();
        let keep = if self.track_weight == 0.0 {
            0.0
        } else {
            (-(m.t_ns.saturating_sub(self.track_last_ns) as f64) / self.track_window_ns).exp()
        };
        self.track_sq = self.track_sq * keep + r2;
        self.track_weight = self.track_weight * keep + 1.0;
        self.track_last_ns = m.t_ns;
        if self.learn && self.fresh >= self.min_samples {
            self.refit();
        }
    }

    /// The variance of what `sum` and `sum_sq` hold, m².
    fn variance(&self, sum: &[f64; 3], sum_sq: f64) -> f64 {
        let w = self.weight;
        let mean_sq: f64 = sum.iter().map(|s| (s / w).powi(2)).sum();
        (sum_sq / w - mean_sq).max(0.0)
    }

    /// Residual variance of candidate `k` (the offset removed), m².
    fn residual(&self, k: usize) -> f64 {
        self.variance(&self.sum[k], self.sum_sq[k])
    }

    fn refit(&mut self) {
        let best = (0..CANDIDATES)
            .min_by(|&a, &b| self.residual(a).total_cmp(&self.residual(b)))
            .unwrap_or(0);
        let r = self.residual(best);
        if r > CONTRAST * self.variance(&self.measured_sum, self.measured_sum_sq) {
            return;
        }
        // A parabola through the neighbours places the minimum between grid points.
        let offset = if best > 0 && best + 1 < CANDIDATES {
            let (a, c) = (self.residual(best - 1), self.residual(best + 1));
            let curvature = a - 2.0 * r + c;
            if curvature > 0.0 {
                (0.5 * (a - c) / curvature).clamp(-0.5, 0.5)
            } else {
                0.0
            }
        } else {
            0.0
        };
        let d = (self.min_ns + best as u64 * self.step_ns) as f64 + offset * self.step_ns as f64;
        self.learned_ns = Some(d.max(self.min_ns as f64).round() as u64);
    }
}

fn add(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| a[i] + b[i])
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const PERIOD_NS: u64 = 10_000_000;

    /// A 0.2 Hz, 25 mm lateral motion, as the tissue moves.
    fn path(t_ns: u64) -> [f64; 3] {
        let t = ns_to_s(t_ns);
        [
            0.025 * (2.0 * std::f64::consts::PI * 0.2 * t).sin(),
            0.0,
            -0.1,
        ]
    }

    /// Streams `path` at 100 Hz for `seconds` and reports the arm at `path(t − delay)` every
    /// 10 ms (offset by 5 ms from the ticks) plus `noise_m` per axis and a fixed offset.
    fn learn(delay_s: f64, noise_m: f64, seconds: f64, motion: bool) -> ServoDelay {
        let cfg = ServoDelayConfig::default();
        let mut l = ServoDelay::new(&cfg, 0.358, PERIOD_NS);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let start = 2_000_000_000u64;
        let delay = s_to_ns(delay_s);
        let ticks = (seconds / 0.01) as u64;
        let at = |t: u64| if motion { path(t) } else { path(start) };
        for i in 0..ticks {
            let t = start + i * PERIOD_NS;
            l.on_setpoint(t, at(t));
            let tm = t + PERIOD_NS / 2;
            let truth = if tm >= start + delay {
                at(tm - delay)
            } else {
                at(start)
            };
            let mut p = truth;
            for v in p.iter_mut() {
                *v += 0.0005 + noise_m * (2.0 * rng.random::<f64>() - 1.0);
            }
            l.on_measured(MeasuredPose {
                t_ns: tm,
                position: p,
            });
        }
        l
    }

    #[test]
    fn a_known_delay_is_recovered() {
        for delay_s in [0.03, 0.2, 0.358, 0.6, 0.9] {
            let l = learn(delay_s, 0.0, 8.0, true);
            let s = l.summary();
            assert!(s.learned, "{delay_s}: {s:?}");
            assert!((s.delay_s - delay_s).abs() < 0.004, "{delay_s}: {s:?}");
        }
    }

    #[test]
    fn noise_moves_the_estimate_little() {
        let l = learn(0.1, 0.001, 8.0, true);
        let s = l.summary();
        assert!(s.learned && (s.delay_s - 0.1).abs() < 0.01, "{s:?}");
    }

    #[test]
    fn without_motion_it_stays_at_the_prior() {
        let l = learn(0.1, 0.0002, 8.0, false);
        let s = l.summary();
        assert!(!s.learned && s.samples == 0, "{s:?}");
        assert!((s.delay_s - 0.358).abs() < 1e-9, "{s:?}");
    }

    #[test]
    fn an_arm_that_does_not_follow_is_not_fitted() {
        // The measured pose is noise around a point: no delay explains it.
        let cfg = ServoDelayConfig::default();
        let mut l = ServoDelay::new(&cfg, 0.358, PERIOD_NS);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for i in 0..800u64 {
            let t = 1_000_000_000 + i * PERIOD_NS;
            l.on_setpoint(t, path(t));
            let p = [0.005 * rng.random::<f64>(), 0.0, -0.1];
            l.on_measured(MeasuredPose {
                t_ns: t + 1,
                position: p,
            });
        }
        let s = l.summary();
        assert!(s.samples > 50 && !s.learned, "{s:?}");
    }

    #[test]
    fn the_estimate_is_bounded_to_the_range() {
        // The arm lags 0.7 s but the range ends at 0.6 s: the best fit is the range's end.
        let cfg = ServoDelayConfig {
            max_s: 0.6,
            ..ServoDelayConfig::default()
        };
        let mut l = ServoDelay::new(&cfg, 0.3, PERIOD_NS);
        let start = 1_000_000_000;
        for i in 0..800u64 {
            let t = start + i * PERIOD_NS;
            l.on_setpoint(t, path(t));
            l.on_measured(MeasuredPose {
                t_ns: t,
                position: path(t.saturating_sub(700_000_000).max(start)),
            });
        }
        let s = l.summary();
        assert!(s.learned && (s.delay_s - 0.6).abs() < 1e-6, "{s:?}");
    }

    #[test]
    fn a_gap_holds_the_last_set_point_and_a_move_restarts_the_stream() {
        let cfg = ServoDelayConfig::default();
        let mut l = ServoDelay::new(&cfg, 0.358, PERIOD_NS);
        l.on_setpoint(100, [0.0; 3]);
        l.on_setpoint(200, [1.0, 0.0, 0.0]);
        l.on_setpoint(10_000_000_000, [5.0, 0.0, 0.0]);
        assert_eq!(l.commanded_at(Some(0), 150), Some([0.5, 0.0, 0.0]));
        assert_eq!(
            l.commanded_at(Some(1), 5_000_000_000),
            Some([1.0, 0.0, 0.0])
        );
        // Before the stream's first set-point: where the stream started.
        assert_eq!(l.commanded_at(None, 50), Some([0.0; 3]));
        l.restart();
        l.on_measured(MeasuredPose {
            t_ns: 20_000_000_000,
            position: [9.0; 3],
        });
        assert_eq!(l.summary().samples, 0);
    }

    #[test]
    fn a_delay_that_changes_shows_in_the_tracking_residual_and_is_learned_again() {
        // 0.2 s, learned; then the arm lags 0.6 s: the residual at 0.2 s grows beyond 2 mm
        // within a second, while the 5 s fit still lags far behind; after a restart of the
        // sums the new delay is fitted within a second and the residual falls back.
        let cfg = ServoDelayConfig::default();
        let mut l = ServoDelay::new(&cfg, 0.358, PERIOD_NS);
        let start = 1_000_000_000u64;
        let step = |l: &mut ServoDelay, i: u64, delay_ns: u64| {
            let t = start + i * PERIOD_NS;
            l.on_setpoint(t, path(t));
            l.on_measured(MeasuredPose {
                t_ns: t + 1,
                position: path(t.saturating_sub(delay_ns).max(start)),
            });
            t + 1
        };
        let mut t = 0;
        for i in 0..600 {
            t = step(&mut l, i, 200_000_000);
        }
        let r = l.tracking_residual_m(t).unwrap();
        assert!(r < 1e-4, "{r}");
        for i in 600..700 {
            t = step(&mut l, i, 600_000_000);
        }
        let r = l.tracking_residual_m(t).unwrap();
        assert!(r > 0.002, "{r}");
        assert!((l.summary().delay_s - 0.6).abs() > 0.2, "{:?}", l.summary());
        l.relearn();
        assert_eq!(
            l.tracking_residual_m(t),
            None,
            "not judged right after a restart"
        );
        for i in 700..800 {
            t = step(&mut l, i, 600_000_000);
        }
        let s = l.summary();
        assert!(s.learned && (s.delay_s - 0.6).abs() < 0.01, "{s:?}");
        assert_eq!(s.tracking_holds, 1);
        let r = l.tracking_residual_m(t).unwrap();
        assert!(r < 0.001, "{r}");
        // No informative sample for four windows: nothing to judge.
        assert_eq!(l.tracking_residual_m(t + 2_000_000_001), None);
    }

    #[test]
    fn learning_off_keeps_the_prior() {
        let cfg = ServoDelayConfig {
            learn: false,
            ..ServoDelayConfig::default()
        };
        let mut l = ServoDelay::new(&cfg, 0.2, PERIOD_NS);
        for i in 0..800u64 {
            let t = 1_000_000_000 + i * PERIOD_NS;
            l.on_setpoint(t, path(t));
            l.on_measured(MeasuredPose {
                t_ns: t,
                position: path(t),
            });
        }
        let s = l.summary();
        assert!(!s.learned && (s.delay_s - 0.2).abs() < 1e-9, "{s:?}");
    }
}
