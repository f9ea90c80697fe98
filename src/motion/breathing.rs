//! Breathing after Lujan et al.: m(t) = z0 + d(t) − b_k · cos²ⁿ(θ(t)) along one axis, with
//! the period τ_k and amplitude b_k drawn per cycle from a seeded RNG and an optional slow
//! baseline drift d(t) = D · sin(2π t / T_d).
//!
//! The phase θ is integrated continuously (θ̇ = π / τ_k) and a cycle runs between two zeros
//! of cos, so a change of period or amplitude happens where cos²ⁿ and its first derivative
//! are zero: position and velocity never jump. The cycle sequence is drawn once at
//! construction to cover the horizon; beyond it the sequence repeats (again at a zero).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::error::{Issue, finite, issue, positive, within};
use super::{AxisProfile, LinearAxis, ProfileError};

/// Cycles drawn at least cover this long, s, when the profile has no longer duration.
pub const DEFAULT_HORIZON_S: f64 = 3600.0;
/// At most this many cycles are stored; a longer run repeats the sequence.
pub const MAX_CYCLES: usize = 1 << 20;
/// Largest relative spread (standard deviation) of period and amplitude.
pub const MAX_SPREAD: f64 = 0.25;
/// Random deviations are truncated at this many standard deviations, so τ_k and b_k stay
/// positive (≥ 1 − 3 · 0.25 of nominal).
const TRUNCATE_SIGMAS: f64 = 3.0;

/// Breathing parameters, as written under `[motion.profiles.NAME]` with `kind = "breathing"`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BreathingSpec {
    /// The translation axis it moves along.
    pub axis: LinearAxis,
    /// Nominal period τ, s.
    pub period_s: f64,
    /// Nominal amplitude b (peak to trough), m.
    pub amplitude_m: f64,
    /// Shape exponent n of cos²ⁿ (1 = sinusoid; larger = longer rest at exhale), 1..=8.
    pub exponent_n: u32,
    /// z0, m: the exhale position. Default b / 2, which centres the nominal range on home.
    pub offset_m: Option<f64>,
    /// φ, rad: the phase at t = 0 is θ = −φ (0 starts at the trough, mid-cycle).
    pub phase_rad: f64,
    /// Relative standard deviation of τ from cycle to cycle, 0..=0.25.
    pub period_spread: f64,
    /// Relative standard deviation of b from cycle to cycle, 0..=0.25.
    pub amplitude_spread: f64,
    /// Baseline drift amplitude D, m (0 = none).
    pub drift_m: f64,
    /// Baseline drift period T_d, s.
    pub drift_period_s: f64,
    /// Seed for this profile's cycles; default: the `[motion]` seed.
    pub seed: Option<u64>,
}

impl Default for BreathingSpec {
    fn default() -> Self {
        BreathingSpec {
            axis: LinearAxis::Z,
            period_s: 4.0,
            amplitude_m: 0.010,
            exponent_n: 3,
            offset_m: None,
            phase_rad: 0.0,
            period_spread: 0.07,
            amplitude_spread: 0.07,
            drift_m: 0.0,
            drift_period_s: 60.0,
            seed: None,
        }
    }
}

impl BreathingSpec {
    pub fn validate(&self) -> Result<(), Issue> {
        within("period_s", self.period_s, 0.1, 600.0)?;
        positive("amplitude_m", self.amplitude_m)?;
        if !(1..=8).contains(&self.exponent_n) {
            return Err(issue(
                "exponent_n",
                format!("must lie in 1..=8, got {}", self.exponent_n),
            ));
        }
        if let Some(z0) = self.offset_m {
            finite("offset_m", z0)?;
        }
        finite("phase_rad", self.phase_rad)?;
        within("period_spread", self.period_spread, 0.0, MAX_SPREAD)?;
        within("amplitude_spread", self.amplitude_spread, 0.0, MAX_SPREAD)?;
        within("drift_m", self.drift_m, 0.0, f64::MAX)?;
        positive("drift_period_s", self.drift_period_s)?;
        Ok(())
    }
}

/// A breathing profile with its cycle sequence drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct Breathing {
    axis: LinearAxis,
    exponent_n: i32,
    offset_m: f64,
    drift_m: f64,
    drift_omega: f64,
    /// Start time of each cycle (the first is ≤ 0), s.
    start_s: Vec<f64>,
    period_s: Vec<f64>,
    amplitude_m: Vec<f64>,
    /// Length of the whole sequence, after which it repeats, s.
    repeat_s: f64,
}

/// A standard normal deviate (`rand_distr`), truncated at ±3.
fn truncated_normal(rng: &mut ChaCha8Rng) -> f64 {
    let g: f64 = StandardNormal.sample(rng);
    g.clamp(-TRUNCATE_SIGMAS, TRUNCATE_SIGMAS)
}

impl Breathing {
    /// Draws the cycles from `spec.seed`, or `seed` when it has none, covering at least
    /// `[0, max(horizon_s, 1 h)]` (capped at [`MAX_CYCLES`] cycles).
    pub fn new(
        spec: &BreathingSpec,
        seed: u64,
        horizon_s: Option<f64>,
    ) -> Result<Breathing, ProfileError> {
        spec.validate()
            .map_err(|i| ProfileError::invalid_at("", i))?;
        if let Some(h) = horizon_s
            && !(h.is_finite() && h > 0.0)
        {
            return Err(ProfileError::Duration(h));
        }
        let horizon = horizon_s.unwrap_or(0.0).max(DEFAULT_HORIZON_S);
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed.unwrap_or(seed));
        let mut draw =
            |nominal: f64, spread: f64| nominal * (1.0 + spread * truncated_normal(&mut rng));
        // θ(0) = −φ; with cycles spanning θ ∈ [−π/2, π/2] + kπ, t = 0 sits at fraction
        // u0 = 1/2 − φ/π (mod 1) of the first cycle.
        let u0 = (0.5 - spec.phase_rad / std::f64::consts::PI).rem_euclid(1.0);
        let (mut start_s, mut period_s, mut amplitude_m) = (Vec::new(), Vec::new(), Vec::new());
        let first = draw(spec.period_s, spec.period_spread);
        let mut start = -u0 * first;
        let mut tau = first;
        loop {
            start_s.push(start);
            period_s.push(tau);
            amplitude_m.push(draw(spec.amplitude_m, spec.amplitude_spread));
            start += tau;
            if start >= horizon || start_s.len() >= MAX_CYCLES {
                break;
            }
            tau = draw(spec.period_s, spec.period_spread);
        }
        Ok(Breathing {
            axis: spec.axis,
            exponent_n: spec.exponent_n as i32,
            offset_m: spec.offset_m.unwrap_or(0.5 * spec.amplitude_m),
            drift_m: spec.drift_m,
            drift_omega: 2.0 * std::f64::consts::PI / spec.drift_period_s,
            repeat_s: start - start_s[0],
            start_s,
            period_s,
            amplitude_m,
        })
    }

    pub fn axis(&self) -> LinearAxis {
        self.axis
    }

    /// (start time, period τ_k, amplitude b_k) of every drawn cycle.
    pub fn cycles(&self) -> impl Iterator<Item = (f64, f64, f64)> + '_ {
        self.start_s
            .iter()
            .zip(&self.period_s)
            .zip(&self.amplitude_m)
            .map(|((&s, &p), &a)| (s, p, a))
    }

    /// Length of the drawn sequence, after which the motion repeats, s.
    pub fn repeat_s(&self) -> f64 {
        self.repeat_s
    }

    /// The cycle index at `t_s` and the fraction u ∈ [0, 1] of it elapsed.
    fn locate(&self, t_s: f64) -> (usize, f64) {
        let first = self.start_s[0];
        let t = first + (t_s - first).rem_euclid(self.repeat_s);
        let k = self
            .start_s
            .partition_point(|&s| s <= t)
            .saturating_sub(1)
            .min(self.start_s.len() - 1);
        let u = ((t - self.start_s[k]) / self.period_s[k]).clamp(0.0, 1.0);
        (k, u)
    }

    /// The unit shape r = cos²ⁿ(θ) ∈ [0, 1] and its rate dr/dt, plus the cycle index.
    pub fn shape_at(&self, t_s: f64) -> (f64, f64, usize) {
        let (k, u) = self.locate(t_s);
        let psi = std::f64::consts::PI * (u - 0.5);
        let (s, c) = psi.sin_cos();
        let c = c.max(0.0);
        let n2 = 2 * self.exponent_n;
        let r = c.powi(n2);
        let dr = -(n2 as f64) * c.powi(n2 - 1) * s * std::f64::consts::PI / self.period_s[k];
        (r, dr, k)
    }
}

impl AxisProfile for Breathing {
    fn axis(&self) -> LinearAxis {
        self.axis
    }

    fn value_and_rate(&self, t_s: f64) -> (f64, f64) {
        let (r, dr, k) = self.shape_at(t_s);
        let (ds, dc) = (self.drift_omega * t_s).sin_cos();
        let b = self.amplitude_m[k];
        (
            self.offset_m + self.drift_m * ds - b * r,
            self.drift_m * self.drift_omega * dc - b * dr,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::Profile;
    use crate::motion::tests::{measure_amplitude, upward_crossings};

    fn z(b: &Breathing, t: f64) -> f64 {
        b.pose_at(t).z
    }

    #[test]
    fn mean_period_and_amplitude_match_the_nominal_values() {
        let spec = BreathingSpec::default();
        let b = Breathing::new(&spec, 7, None).unwrap();
        let dt = 1e-3;
        let samples: Vec<f64> = (0..400_000).map(|k| z(&b, k as f64 * dt)).collect();
        // Exhale position z0 = b/2 is the top; troughs reach z0 − b_k.
        let crossings = upward_crossings(&samples, dt, 0.0);
        let periods: Vec<f64> = crossings.windows(2).map(|w| w[1] - w[0]).collect();
        let mean = periods.iter().sum::<f64>() / periods.len() as f64;
        let sd = (periods.iter().map(|p| (p - mean).powi(2)).sum::<f64>()
            / (periods.len() - 1) as f64)
            .sqrt();
        assert!((mean - 4.0).abs() < 0.05, "mean period {mean}");
        // Crossing-to-crossing intervals average two neighbouring half-cycles of
        // independent τ, so their spread is about 0.07 · 4 / √2 ≈ 0.2 s.
        assert!((0.12..0.3).contains(&sd), "period spread {sd}");
        let top = samples.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        assert!((top - 0.005).abs() < 1e-9, "exhale position {top}");
        assert!((measure_amplitude(&samples) * 2.0 - 0.010).abs() < 0.003);
        // Every cycle's trough is z0 − b_k at its middle.
        for (s, p, a) in b.cycles().skip(1).take(50) {
            assert!((z(&b, s + 0.5 * p) - (0.005 - a)).abs() < 1e-12);
        }
    }

    #[test]
    fn no_position_or_velocity_jump_at_cycle_boundaries() {
        let b = Breathing::new(
            &BreathingSpec {
                exponent_n: 1,
                period_spread: 0.25,
                amplitude_spread: 0.25,
                ..BreathingSpec::default()
            },
            3,
            None,
        )
        .unwrap();
        let eps = 1e-9;
        let mut checked = 0;
        for (s, _, _) in b.cycles().skip(1).take(200) {
            let (before, after) = (b.pose_at(s - eps).z, b.pose_at(s + eps).z);
            assert!((before - after).abs() < 1e-12, "position jump at {s}");
            let (vb, va) = (b.twist_at(s - eps).z, b.twist_at(s + eps).z);
            assert!((vb - va).abs() < 1e-8, "velocity jump at {s}: {vb} vs {va}");
            checked += 1;
        }
        assert_eq!(checked, 200);
        // The wrap of the sequence is a boundary too.
        let end = b.cycles().next().unwrap().0 + b.repeat_s();
        assert!((b.pose_at(end - eps).z - b.pose_at(end + eps).z).abs() < 1e-12);
        assert!((b.twist_at(end - eps).z - b.twist_at(end + eps).z).abs() < 1e-8);
    }

    #[test]
    fn twist_matches_central_differences_everywhere() {
        let b = Breathing::new(
            &BreathingSpec {
                drift_m: 0.002,
                drift_period_s: 20.0,
                ..BreathingSpec::default()
            },
            11,
            None,
        )
        .unwrap();
        let h = 1e-6;
        for k in 0..20_000 {
            let t = k as f64 * 3.1e-3;
            let fd = (z(&b, t + h) - z(&b, t - h)) / (2.0 * h);
            assert!((b.twist_at(t).z - fd).abs() < 1e-6, "t = {t}");
        }
    }

    #[test]
    fn deterministic_for_a_seed_and_different_across_seeds() {
        let spec = BreathingSpec::default();
        let a = Breathing::new(&spec, 42, None).unwrap();
        let b = Breathing::new(&spec, 42, None).unwrap();
        let c = Breathing::new(&spec, 43, None).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        let own_seed = Breathing::new(
            &BreathingSpec {
                seed: Some(42),
                ..spec
            },
            0,
            None,
        )
        .unwrap();
        assert_eq!(own_seed, a);
        // Order of evaluation does not matter.
        let forward: Vec<f64> = (0..100).map(|k| z(&a, k as f64 * 0.37)).collect();
        let backward: Vec<f64> = (0..100).rev().map(|k| z(&a, k as f64 * 0.37)).collect();
        assert!(forward.iter().eq(backward.iter().rev()));
    }

    #[test]
    fn phase_and_axis_and_drift() {
        let b = Breathing::new(
            &BreathingSpec {
                axis: LinearAxis::X,
                period_spread: 0.0,
                amplitude_spread: 0.0,
                phase_rad: std::f64::consts::FRAC_PI_2,
                ..BreathingSpec::default()
            },
            0,
            None,
        )
        .unwrap();
        // φ = π/2: t = 0 is a zero of cos, the exhale position.
        assert!((b.pose_at(0.0).x - 0.005).abs() < 1e-15);
        assert_eq!(b.pose_at(1.0).z, 0.0);
        // Period exactly 4 s without spread.
        assert!((b.pose_at(1.3).x - b.pose_at(5.3).x).abs() < 1e-12);
        let drifting = Breathing::new(
            &BreathingSpec {
                drift_m: 0.003,
                drift_period_s: 400.0,
                period_spread: 0.0,
                amplitude_spread: 0.0,
                ..BreathingSpec::default()
            },
            0,
            None,
        )
        .unwrap();
        // A quarter of the drift period later, the same breathing phase sits 3 mm higher.
        assert!((drifting.pose_at(100.0).z - drifting.pose_at(0.0).z - 0.003).abs() < 1e-9);
    }

    #[test]
    fn horizon_covers_the_duration_and_repeats_beyond() {
        let b = Breathing::new(&BreathingSpec::default(), 1, Some(7200.0)).unwrap();
        assert!(b.cycles().next().unwrap().0 + b.repeat_s() >= 7200.0);
        let t = 123.456;
        assert!((b.pose_at(t).z - b.pose_at(t + b.repeat_s()).z).abs() < 1e-12);
    }

    #[test]
    fn rejects_bad_parameters_with_their_key() {
        let bad = |spec: BreathingSpec| match Breathing::new(&spec, 0, None) {
            Err(ProfileError::Invalid { path, .. }) => path,
            other => panic!("expected Invalid, got {other:?}"),
        };
        let d = BreathingSpec::default();
        assert_eq!(bad(BreathingSpec { period_s: 0.0, ..d }), "period_s");
        assert_eq!(
            bad(BreathingSpec {
                amplitude_m: -1.0,
                ..d
            }),
            "amplitude_m"
        );
        assert_eq!(bad(BreathingSpec { exponent_n: 0, ..d }), "exponent_n");
        assert_eq!(
            bad(BreathingSpec {
                period_spread: 0.5,
                ..d
            }),
            "period_spread"
        );
        assert_eq!(
            bad(BreathingSpec {
                offset_m: Some(f64::NAN),
                ..d
            }),
            "offset_m"
        );
        assert_eq!(
            bad(BreathingSpec {
                drift_period_s: f64::INFINITY,
                ..d
            }),
            "drift_period_s"
        );
        assert!(Breathing::new(&d, 0, Some(-1.0)).is_err());
    }
}
