//! Debridement physics: whether a grasp holds the inclusion, from where the gripper is when its
//! jaws close.
//!
//! The paper's inclusions are rice seeds, 5 mm long and 2 mm across, placed in random
//! orientations; the robot positions the gripper over each seed's registered centre with the
//! jaws closing across the seed's long axis, and the registration alone is off by 2.25 mm. The
//! model follows that geometry in the tissue's frame at the instant the jaws finish closing:
//! with the gripper's offset from the seed's true centre split into the closing direction
//! (across the seed) and the jaw direction (along it), the jaws hold the seed when
//! - across: the seed lies between the opened jaws, |offset| ≤ (throw − seed width) / 2;
//! - along: the seed's centre lies within the jaws' length, |offset| ≤ jaw length / 2;
//! - height: the jaw tips reach the seed, |offset| ≤ the seed's height.
//!
//! Nothing here is a success probability: the odds come out of the registration error drawn
//! for each attempt, the seeds' random orientations and the motion error the controller leaves.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::estimator::montecarlo::gaussian;
use crate::validate::{positive_up_to, within};

/// The simulated grasp (the simulator's `[grasp]`); lengths in m.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspConfig {
    /// Opening of the jaws (the paper: 7 mm).
    pub gripper_throw_m: f64,
    /// Length of the jaws, along which the seed may lie anywhere (not in the paper: 10 mm,
    /// the jaw of a dVRK large needle driver).
    pub jaw_length_m: f64,
    /// The inclusion's size: long axis, across, height (the paper: 5 × 2 × 2 mm).
    pub inclusion_size_m: [f64; 3],
    /// RMS horizontal error of the registration of each seed, drawn anew for each attempt
    /// (the paper: 2.25 mm from chessboard experiments).
    pub registration_error_m: f64,
    /// Seed of the seeds' orientations and the registration errors.
    pub seed: u64,
}

impl Default for GraspConfig {
    fn default() -> Self {
        GraspConfig {
            gripper_throw_m: 0.007,
            jaw_length_m: 0.010,
            inclusion_size_m: [0.005, 0.002, 0.002],
            registration_error_m: 0.00225,
            seed: 11,
        }
    }
}

impl GraspConfig {
    /// Check every key; (key relative to `grasp`, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        positive_up_to("gripper_throw_m", self.gripper_throw_m, 0.1)?;
        positive_up_to("jaw_length_m", self.jaw_length_m, 0.1)?;
        for (i, &v) in self.inclusion_size_m.iter().enumerate() {
            positive_up_to(&format!("inclusion_size_m[{i}]"), v, 0.1)?;
        }
        let width = self.inclusion_size_m[1];
        if width >= self.gripper_throw_m {
            return Err((
                "inclusion_size_m[1]".into(),
                format!(
                    "the inclusion ({width} m across) does not fit the gripper's throw ({} m)",
                    self.gripper_throw_m
                ),
            ));
        }
        within("registration_error_m", self.registration_error_m, 0.0, 0.1)
    }

    /// Whether the jaws hold an inclusion whose long axis is at `yaw_rad` (about z in the
    /// tissue frame), closing at `offset` (gripper minus the inclusion's true centre, tissue
    /// frame, m).
    pub fn holds(&self, offset: &[f64; 3], yaw_rad: f64) -> bool {
        let (s, c) = yaw_rad.sin_cos();
        let along = offset[0] * c + offset[1] * s;
        let across = -offset[0] * s + offset[1] * c;
        let [_, width, height] = self.inclusion_size_m;
        across.abs() <= 0.5 * (self.gripper_throw_m - width)
            && along.abs() <= 0.5 * self.jaw_length_m
            && offset[2].abs() <= height
    }
}

/// Seeded draws of one trial's phantom: the inclusions' orientations and each attempt's
/// registration error.
#[derive(Debug, Clone)]
pub struct Phantom {
    rng: ChaCha8Rng,
    sigma_m: f64,
    yaw_rad: Vec<f64>,
}

impl Phantom {
    /// `count` inclusions with uniformly random orientations.
    pub fn new(cfg: &GraspConfig, count: usize, seed: u64) -> Phantom {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let yaw_rad = (0..count)
            .map(|_| std::f64::consts::PI * rng.random::<f64>())
            .collect();
        Phantom {
            rng,
            // RMS of a 2-D isotropic Gaussian is σ√2.
            sigma_m: cfg.registration_error_m / std::f64::consts::SQRT_2,
            yaw_rad,
        }
    }

    /// The orientation of inclusion `k` (0 for one beyond the layout).
    pub fn yaw_rad(&self, k: usize) -> f64 {
        self.yaw_rad.get(k).copied().unwrap_or(0.0)
    }

    /// Where the vision system registers an inclusion at `centre`, for one attempt.
    pub fn register(&mut self, centre: &[f64; 3]) -> [f64; 3] {
        let dx = self.sigma_m * gaussian(&mut self.rng);
        let dy = self.sigma_m * gaussian(&mut self.rng);
        [centre[0] + dx, centre[1] + dy, centre[2]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_jaws_hold_within_the_throw_across_and_the_jaw_along() {
        let g = GraspConfig::default();
        // Seed along x: across is y, with (7 − 2) / 2 = 2.5 mm either side.
        assert!(g.holds(&[0.0, 0.0024, 0.0], 0.0));
        assert!(!g.holds(&[0.0, 0.0026, 0.0], 0.0));
        // Along the seed, the jaws' half length: 5 mm.
        assert!(g.holds(&[0.0049, 0.0, 0.0], 0.0));
        assert!(!g.holds(&[0.0051, 0.0, 0.0], 0.0));
        // The same offsets turn with the seed.
        let q = std::f64::consts::FRAC_PI_2;
        assert!(!g.holds(&[0.0026, 0.0, 0.0], q));
        assert!(g.holds(&[0.0, 0.0049, 0.0], q));
        // Too high above (or pressed too deep into) the phantom.
        assert!(!g.holds(&[0.0, 0.0, 0.0021], 0.0));
        assert!(!g.holds(&[0.0, 0.0, -0.0021], 0.0));
    }

    #[test]
    fn registration_error_has_the_configured_rms_and_is_seeded() {
        let g = GraspConfig::default();
        let mut p = Phantom::new(&g, 10, 3);
        let n = 20_000;
        let ms: f64 = (0..n)
            .map(|_| {
                let r = p.register(&[0.0, 0.0, -0.1]);
                r[0] * r[0] + r[1] * r[1]
            })
            .sum::<f64>()
            / n as f64;
        assert!((ms.sqrt() - 0.00225).abs() < 0.00005, "rms {}", ms.sqrt());
        let (a, b) = (Phantom::new(&g, 10, 3), Phantom::new(&g, 10, 3));
        assert_eq!(a.yaw_rad, b.yaw_rad);
        assert!(
            a.yaw_rad
                .iter()
                .all(|y| (0.0..std::f64::consts::PI).contains(y))
        );
    }

    #[test]
    fn a_seed_wider_than_the_throw_is_refused() {
        let mut g = GraspConfig::default();
        g.inclusion_size_m[1] = 0.008;
        assert_eq!(g.validate().unwrap_err().0, "inclusion_size_m[1]");
        let g = GraspConfig {
            registration_error_m: -1.0,
            ..GraspConfig::default()
        };
        assert_eq!(g.validate().unwrap_err().0, "registration_error_m");
    }
}
