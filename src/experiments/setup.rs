//! How an experiment sets up a condition: a clone of the firmware config with the platform
//! motion replaced, and of the simulator's settings with the arm's command latency replaced.
//! Nothing else about the physics changes.

use crate::config::FirmwareConfig;
use crate::dvrk::LatencyConfig;
use crate::motion::{AngularSine, LinearSine, ProfileSpec, SineSpec};
use crate::sim::settings::SimSettings;

/// The name the experiment's motion is registered under in `motion.profiles`.
const PROFILE: &str = "sim-experiment";

/// `cfg` with the platform running `motion`.
pub fn with_motion(cfg: &FirmwareConfig, motion: SineSpec) -> FirmwareConfig {
    let mut cfg = cfg.clone();
    cfg.motion
        .profiles
        .insert(PROFILE.to_string(), ProfileSpec::Sine(motion));
    cfg.motion.profile = PROFILE.to_string();
    cfg
}

/// A sine of `amplitude_m` at `frequency_hz` along x; no motion at 0 Hz.
pub fn lateral(amplitude_m: f64, frequency_hz: f64) -> SineSpec {
    if frequency_hz > 0.0 {
        SineSpec::translation(0, amplitude_m, frequency_hz)
    } else {
        SineSpec::default()
    }
}

/// Every translation axis at `amplitude_m / √3` and every rotation axis at
/// `rotation_rad / √3`, in phase at `frequency_hz`: amplitude norms `amplitude_m` and
/// `rotation_rad` (no rotation axes when it is 0).
pub fn all_axes(amplitude_m: f64, rotation_rad: f64, frequency_hz: f64) -> SineSpec {
    let linear = Some(LinearSine {
        amplitude_m: amplitude_m / 3f64.sqrt(),
        frequency_hz,
        phase_rad: 0.0,
    });
    let angular = (rotation_rad > 0.0).then_some(AngularSine {
        amplitude_rad: rotation_rad / 3f64.sqrt(),
        frequency_hz,
        phase_rad: 0.0,
    });
    SineSpec {
        x: linear,
        y: linear,
        z: linear,
        roll: angular,
        pitch: angular,
        yaw: angular,
    }
}

/// The command latency uniform over `mean_s ± spread_s / 2` on both the move and the servo
/// path. Full mode's servo delay keeps its configured prior: it is learned from the arm's
/// measured pose, as on a real arm, not set to the condition's latency.
pub fn with_latency(sim: &SimSettings, mean_s: f64, spread_s: f64) -> SimSettings {
    let mut sim = sim.clone();
    let (min_s, max_s) = latency_range(mean_s, spread_s);
    let latency = LatencyConfig::Uniform { min_s, max_s };
    sim.arm.latency = latency;
    sim.arm.servo_latency = latency;
    sim
}

/// The ends of `mean_s ± spread_s / 2`, s, the lower kept at 0 or above.
pub fn latency_range(mean_s: f64, spread_s: f64) -> (f64, f64) {
    ((mean_s - spread_s / 2.0).max(0.0), mean_s + spread_s / 2.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_multi_axis_motions_are_the_motion_presets() {
        // The presets are the paper's cases: 25 mm (norm) at 0.2 Hz, 15° (norm) for 6-D.
        let deg15 = 15f64.to_radians();
        assert_eq!(lateral(0.025, 0.2), SineSpec::preset_x());
        assert_eq!(all_axes(0.025, 0.0, 0.2), SineSpec::preset_3d());
        assert_eq!(all_axes(0.025, deg15, 0.2), SineSpec::preset_6d());
        assert_eq!(lateral(0.0125, 0.5), SineSpec::preset_debridement());
        let axes = all_axes(0.025, deg15, 0.2).axes();
        let norm = |r: std::ops::Range<usize>| r.map(|i| axes[i].0.powi(2)).sum::<f64>().sqrt();
        assert!((norm(0..3) - 0.025).abs() < 1e-12);
        assert!((norm(3..6) - deg15).abs() < 1e-12);
        assert_eq!(lateral(0.005, 0.0), SineSpec::default());
    }

    #[test]
    fn the_configured_motion_and_latency_are_replaced() {
        let base = FirmwareConfig::embedded_default().unwrap();
        let cfg = with_motion(&base, lateral(0.005, 0.3));
        assert_eq!(cfg.motion.validate(), Ok(()));
        assert_eq!(
            cfg.motion.resolve(&cfg.motion.profile),
            Some(ProfileSpec::Sine(lateral(0.005, 0.3)))
        );
        let sim = SimSettings::embedded(&base).unwrap();
        let arm = with_latency(&sim, 0.338, 0.576);
        let LatencyConfig::Uniform { min_s, max_s } = arm.arm.servo_latency else {
            panic!("{:?}", arm.arm.servo_latency)
        };
        assert!((min_s - 0.05).abs() < 1e-12 && (max_s - 0.626).abs() < 1e-12);
        assert_eq!(arm.arm.latency, arm.arm.servo_latency);
        // Only the arm changes.
        assert_eq!(
            SimSettings {
                arm: sim.arm.clone(),
                ..arm
            },
            sim
        );
        let (min_s, max_s) = latency_range(0.2, 0.4);
        assert!((0.0..1e-12).contains(&min_s) && (max_s - 0.4).abs() < 1e-12);
    }
}
