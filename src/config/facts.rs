//! Facts derived from a valid config, as printed by `intersync check-config`.

use serde::Serialize;

use super::FirmwareConfig;
use crate::kinematics::{Actuator, Workspace};

#[derive(Debug, Serialize)]
pub struct DerivedFacts {
    pub name: String,
    pub actuator: &'static str,
    pub base_anchors_m: [[f64; 3]; 6],
    pub platform_anchors_m: [[f64; 3]; 6],
    pub home_height_m: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rod_length_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub horn_length_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub horn_azimuth_rad: Option<[f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stroke_m: Option<[f64; 2]>,
    pub actuator_limits: ActuatorLimitFacts,
    pub workspace: Workspace,
    pub can_bus_load: BusLoadFacts,
}

/// Worst-case CAN bus load of the configured traffic (bit stuffing included).
#[derive(Debug, Serialize)]
pub struct BusLoadFacts {
    pub percent: f64,
    pub frames_per_cycle: u32,
    pub bits_per_cycle: f64,
    pub peak_bits_per_cycle: u32,
    pub bitrate_bps: u32,
    pub cycle_hz: f64,
}

/// Actuator range and rate limits, in the actuator's unit (`unit`).
#[derive(Debug, Serialize)]
pub struct ActuatorLimitFacts {
    pub unit: &'static str,
    pub range: [f64; 2],
    pub max_velocity_per_s: f64,
    pub max_acceleration_per_s2: f64,
}

impl DerivedFacts {
    pub fn of(cfg: &FirmwareConfig) -> DerivedFacts {
        let p = &cfg.platform;
        let (rod, horn, azimuth, stroke) = match &p.actuator {
            Actuator::Rotary(h) => (
                Some(h.rod_length_m()),
                Some(h.horn_length_m()),
                Some(*h.horn_azimuth_rad()),
                None,
            ),
            Actuator::Prismatic { stroke_m } => (None, None, None, Some(*stroke_m)),
        };
        DerivedFacts {
            name: cfg.name.clone(),
            actuator: p.actuator.kind_name(),
            base_anchors_m: p.base_anchors_m.map(|v| v.into()),
            platform_anchors_m: p.platform_anchors_m.map(|v| v.into()),
            home_height_m: p.home_height_m,
            rod_length_m: rod,
            horn_length_m: horn,
            horn_azimuth_rad: azimuth,
            stroke_m: stroke,
            actuator_limits: ActuatorLimitFacts {
                unit: p.actuator.unit(),
                range: p.actuator.range(),
                max_velocity_per_s: cfg.limits.max_velocity_per_s,
                max_acceleration_per_s2: cfg.limits.max_acceleration_per_s2,
            },
            workspace: p.workspace(),
            can_bus_load: BusLoadFacts {
                percent: cfg.bus_load.percent,
                frames_per_cycle: cfg.bus_load.peak_frames_per_cycle,
                bits_per_cycle: cfg.bus_load.mean_bits_per_cycle,
                peak_bits_per_cycle: cfg.bus_load.peak_bits_per_cycle,
                bitrate_bps: cfg.bus_load.bitrate_bps,
                cycle_hz: cfg.bus_load.cycle_hz,
            },
        }
    }
}

impl DerivedFacts {
    /// The human-readable form printed by `check-config` without `--json`.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let unit = self.actuator_limits.unit;
        let _ = writeln!(s, "config OK: {} ({} actuators)", self.name, self.actuator);
        let _ = writeln!(s, "home height: {:.6} m", self.home_height_m);
        if let (Some(rod), Some(horn)) = (self.rod_length_m, self.horn_length_m) {
            let _ = writeln!(s, "rod {rod} m, horn {horn} m");
        }
        if let Some(az) = self.horn_azimuth_rad {
            let _ = writeln!(s, "horn azimuths (rad): {}", join(&az));
        }
        if let Some([lo, hi]) = self.stroke_m {
            let _ = writeln!(s, "stroke: [{lo}, {hi}] m");
        }
        for (i, (b, p)) in self
            .base_anchors_m
            .iter()
            .zip(&self.platform_anchors_m)
            .enumerate()
        {
            let _ = writeln!(
                s,
                "leg {}: base [{}] m, platform [{}] m",
                i + 1,
                join(b),
                join(p)
            );
        }
        let l = &self.actuator_limits;
        let _ = writeln!(
            s,
            "actuator range [{}, {}] {unit}, max velocity {} {unit}/s, max acceleration {} {unit}/s²",
            l.range[0], l.range[1], l.max_velocity_per_s, l.max_acceleration_per_s2
        );
        let names = [
            "x (m)",
            "y (m)",
            "z (m)",
            "roll (rad)",
            "pitch (rad)",
            "yaw (rad)",
        ];
        for (name, [lo, hi]) in names.iter().zip(self.workspace.as_array()) {
            let _ = writeln!(s, "workspace {name}: [{lo:.4}, {hi:.4}]");
        }
        let b = &self.can_bus_load;
        let _ = writeln!(
            s,
            "CAN bus load: {:.1}% of {} bit/s at {} Hz ({} frames, {:.0} bits per cycle on average, {} at peak)",
            b.percent,
            b.bitrate_bps,
            b.cycle_hz,
            b.frames_per_cycle,
            b.bits_per_cycle,
            b.peak_bits_per_cycle
        );
        s
    }
}

fn join(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.6}"))
        .collect::<Vec<_>>()
        .join(", ")
}
