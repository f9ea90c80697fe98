//! The `[can]` configuration section: backend (`sim`, `slcan:PATH`,
//! `socketcan:IFACE`, also parsed from a `--can` CLI string), bitrate, the profile
//! (`canopen-csp` with node ids, scaling, heartbeat and PDO timing, or `raw` with frame
//! ids and scaling) and the optional candump log. Defaults give the embedded default: sim
//! backend, canopen-csp, nodes 1..6, 1 Mbit/s. `validate` names the offending key path
//! relative to the section.
//!
//! Also the simulated drives' settings for the sim backend ([`SimDrivesConfig`]: their
//! actuator and the faults to inject), which are the simulator's `[drives]`, not a
//! firmware key.

use crate::can::sim_drive::DriveParams;
use crate::validate::positive_up_to;
use serde::{Deserialize, Deserializer};
use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use thiserror::Error;

/// Where the frames go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Backend {
    /// In-process bus with six simulated CiA 402 drives.
    Sim,
    /// Lawicel ASCII adapter on a serial device or pty.
    Slcan { path: PathBuf },
    /// Linux SocketCAN interface (e.g. `can0`).
    SocketCan { iface: String },
}

/// A `--can` string that is not one of the three forms.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("invalid CAN backend {given:?}: {reason} (expected sim, slcan:PATH or socketcan:IFACE)")]
pub struct BackendParseError {
    pub given: String,
    pub reason: &'static str,
}

impl FromStr for Backend {
    type Err = BackendParseError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = |reason| BackendParseError {
            given: s.to_string(),
            reason,
        };
        let (kind, arg) = match s.split_once(':') {
            Some((k, a)) => (k, Some(a)),
            None => (s, None),
        };
        match (kind, arg) {
            ("sim", None) => Ok(Backend::Sim),
            ("sim", Some(_)) => Err(err("sim takes no argument")),
            ("slcan", Some(p)) if !p.is_empty() => Ok(Backend::Slcan {
                path: PathBuf::from(p),
            }),
            ("socketcan", Some(i)) if !i.is_empty() && i.len() < 16 && !i.contains('/') => {
                Ok(Backend::SocketCan {
                    iface: i.to_string(),
                })
            }
            ("slcan", _) => Err(err("slcan needs a device path")),
            ("socketcan", _) => Err(err("socketcan needs an interface name of 1..15 characters")),
            _ => Err(err("unknown backend kind")),
        }
    }
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Backend::Sim => write!(f, "sim"),
            Backend::Slcan { path } => write!(f, "slcan:{}", path.display()),
            Backend::SocketCan { iface } => write!(f, "socketcan:{iface}"),
        }
    }
}

impl<'de> Deserialize<'de> for Backend {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

/// Which traffic the platform sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum ProfileKind {
    #[serde(rename = "canopen-csp")]
    CanopenCsp,
    #[serde(rename = "raw")]
    Raw,
}

/// The `[can]` section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CanConfig {
    pub backend: Backend,
    pub bitrate_bps: u32,
    pub profile: ProfileKind,
    /// candump-format log of every frame sent and received, when set.
    pub candump_log: Option<PathBuf>,
    pub canopen_csp: CspConfig,
    pub raw: RawConfig,
}

impl Default for CanConfig {
    fn default() -> Self {
        Self {
            backend: Backend::Sim,
            bitrate_bps: 1_000_000,
            profile: ProfileKind::CanopenCsp,
            candump_log: None,
            canopen_csp: CspConfig::default(),
            raw: RawConfig::default(),
        }
    }
}

/// `[can.canopen_csp]`: six CiA 402 drives in cyclic synchronous position mode.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CspConfig {
    /// Node id of the drive of actuator i (1..=127, distinct).
    pub node_ids: [u8; 6],
    /// Drive position counts per actuator unit (m for prismatic, rad for rotary).
    pub counts_per_unit: [f64; 6],
    /// Counts added after scaling (drive position of actuator zero).
    pub offset_counts: [i32; 6],
    /// The master's own node id, used for its heartbeat that the drives consume.
    pub master_node_id: u8,
    /// Heartbeat period produced by each drive (0x1017) and by the master.
    pub producer_heartbeat_ms: u16,
    /// Heartbeat timeout: drives consume the master's (0x1016), the master the drives'.
    pub consumer_heartbeat_ms: u16,
    /// TPDO1 (statusword + position) every N SYNCs (transmission type N), staggered.
    pub tpdo_every_n_sync: u8,
    pub boot_timeout_s: f64,
    pub sdo_timeout_s: f64,
    /// Consecutive cycles whose frames could not all be queued before a fault.
    pub max_tx_fail_cycles: u32,
    /// Fault-reset drives found in Fault at boot (each is reported with its 0x603F error
    /// code either way); false refuses to start. `--clear-faults` sets it for one run.
    pub clear_faults_at_boot: bool,
    /// Written to each drive's following-error window (0x6065) at boot, counts: the
    /// drive faults by itself when its actual position lags the target by more.
    pub following_error_window_counts: u32,
}

/// What the drives get to protect the mechanism by themselves, written by SDO at boot
/// (CiA 402), per drive in counts: the actuator range as software position limits
/// (0x607D), the following-error window (0x6065) and `[limits]`' velocity with
/// [`DRIVE_VELOCITY_MARGIN`] as max profile velocity (0x607F, counts/s). 0x607F, not
/// 0x6080 (max motor speed): 0x6080 is in motor rpm, which needs the gearing, while
/// 0x607F is in the position units per second the master already commands; drives
/// apply it in CSP as the velocity limit of the position loop (those that apply it to
/// profile modes only still protect the mechanism by 0x607D and 0x6065).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveLimits {
    /// (min, max) counts: the actuator range through `counts_per_unit` and `offset_counts`.
    pub position_counts: [[i32; 2]; 6],
    pub following_error_window_counts: u32,
    pub max_velocity_counts_per_s: [u32; 6],
}

/// The drives' velocity limit over `[limits]`' (the platform's limiter never exceeds
/// that one; the margin leaves room for the drive's own position loop to catch up).
pub const DRIVE_VELOCITY_MARGIN: f64 = 1.2;

impl CspConfig {
    /// The drive-side limits for an actuator `range` (m or rad) and velocity limit (m/s or
    /// rad/s). Values beyond the objects' types saturate: `CanConfig::validate_range`
    /// refuses such configs at load.
    pub fn drive_limits(&self, range: [f64; 2], max_velocity_per_s: f64) -> DriveLimits {
        let counts = |i: usize, q: f64| {
            ((q * self.counts_per_unit[i]).round() + f64::from(self.offset_counts[i]))
                .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
        };
        DriveLimits {
            position_counts: std::array::from_fn(|i| {
                let (a, b) = (counts(i, range[0]), counts(i, range[1]));
                [a.min(b), a.max(b)]
            }),
            following_error_window_counts: self.following_error_window_counts,
            max_velocity_counts_per_s: std::array::from_fn(|i| {
                drive_velocity(max_velocity_per_s, self.counts_per_unit[i]).min(f64::from(u32::MAX))
                    as u32
            }),
        }
    }
}

/// 0x607F for a velocity limit and a scale, counts/s.
fn drive_velocity(max_velocity_per_s: f64, counts_per_unit: f64) -> f64 {
    (max_velocity_per_s * counts_per_unit.abs() * DRIVE_VELOCITY_MARGIN).round()
}

impl Default for CspConfig {
    fn default() -> Self {
        Self {
            node_ids: [1, 2, 3, 4, 5, 6],
            counts_per_unit: [1.0e6; 6],
            offset_counts: [0; 6],
            master_node_id: 127,
            producer_heartbeat_ms: 100,
            consumer_heartbeat_ms: 300,
            tpdo_every_n_sync: 20,
            boot_timeout_s: 5.0,
            sdo_timeout_s: 0.1,
            max_tx_fail_cycles: 3,
            clear_faults_at_boot: false,
            following_error_window_counts: 50_000,
        }
    }
}

/// `[can.raw]`: six int16 setpoints in two classic frames.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawConfig {
    /// Id of the frame carrying actuators 0..4 and of the one carrying 4..6.
    pub frame_ids: [u32; 2],
    pub extended_ids: bool,
    /// int16 counts per actuator unit; values beyond ±32767 saturate (counted).
    pub counts_per_unit: [f64; 6],
}

impl Default for RawConfig {
    fn default() -> Self {
        Self {
            frame_ids: [0x100, 0x101],
            extended_ids: false,
            counts_per_unit: [1.0e6; 6],
        }
    }
}

/// The simulator's `[drives]`: the simulated drives of the sim backend (and of `sim`'s
/// simulated platform), and what the simulated bus does besides behaving.
///
/// ```toml
/// [drives]
/// inject = [
///     { node = 3, at_s = 0.5, fault = "emcy", code = 0x2310 },
///     { node = 5, at_s = 1.0, fault = "heartbeat-stop" },
///     { node = 2, at_s = 1.0, fault = "stall" },
///     { at_s = 0.5, fault = "bus-stall", for_s = 0.2 },
/// ]
/// ```
///
/// `at_s` counts from the first SYNC, i.e. from the start of the platform loop. `emcy`
/// sends that EMCY code (default 0x1000, generic error) and puts the drive into Fault;
/// `heartbeat-stop` silences the drive's heartbeat (the master's consumer times out);
/// `stall` freezes the actuator, so its following error grows until the drive faults
/// with EMCY 0x8611; `bus-stall` (no `node`) stops the bus carrying frames for `for_s`
/// seconds (default: for good), so the transmit queue fills up; `rt-panic` (no `node`)
/// makes the RT thread panic inside its CAN send at that time (the bus's transmit half
/// runs on it), to test that a panic on the RT thread is caught and turned into a fault;
/// `rt-stall` (no `node`) blocks the RT thread there for `for_s` (default: for good) and
/// `release-stall`, `estimator-stall`, `ingest-stall` and `dvrk-stall` (no `node`,
/// `intersync run` only) block the release thread, the estimator thread, the vision-ingest
/// thread or the dVRK receiver for `for_s` (default: for good), counted from the trial's
/// t = 0, to test that a stalled thread's lost heartbeat stops the platform.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimDrivesConfig {
    pub inject: Vec<SimInjection>,
    /// The simulated drives' actuator (`[drives.actuator]`).
    pub actuator: SimDriveConfig,
}

/// The simulated actuator behind each drive: a first-order position response with a
/// velocity limit and a following-error fault. Not from the paper (its hobby servos are not
/// characterised there): a stiff position-controlled servo.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimDriveConfig {
    /// Time constant of the position response, s.
    pub time_constant_s: f64,
    /// Velocity limit, counts/s.
    pub max_velocity_counts_per_s: f64,
    /// |demand − actual| above this many counts is a following-error fault (EMCY 0x8611).
    pub following_error_window_counts: f64,
    /// Where each drive powers on, counts, on the sim bus and in `sim`'s simulated platform.
    /// Unset: the sim bus's drives power on at 0 (the encoder's zero), the simulated
    /// platform's at home (a platform parked there, as `sim`'s experiments assume). Drives
    /// that power on away from home are ramped there at start, never stepped.
    pub initial_position_counts: Option<[i32; 6]>,
    /// Per drive, an error code (0x603F) it is in Fault with at power-on, 0 for none (sim
    /// backend): boot then refuses to start unless faults may be cleared.
    pub power_on_fault_codes: [u16; 6],
}

impl Default for SimDriveConfig {
    fn default() -> Self {
        let d = DriveParams::default();
        SimDriveConfig {
            time_constant_s: d.tau_s,
            max_velocity_counts_per_s: d.max_velocity,
            following_error_window_counts: d.following_error_window,
            initial_position_counts: None,
            power_on_fault_codes: [0; 6],
        }
    }
}

impl SimDriveConfig {
    /// The drive model's parameters, starting at `initial_position` counts.
    pub fn params(&self, initial_position: i32) -> DriveParams {
        DriveParams {
            tau_s: self.time_constant_s,
            max_velocity: self.max_velocity_counts_per_s,
            following_error_window: self.following_error_window_counts,
            initial_position,
        }
    }
}

/// One fault to inject, see [`SimDrivesConfig`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimInjection {
    /// The drive's node id (drive faults only).
    #[serde(default)]
    pub node: Option<u8>,
    /// Seconds after the first SYNC.
    pub at_s: f64,
    pub fault: SimFault,
    /// EMCY error code (`emcy` only).
    #[serde(default)]
    pub code: Option<u16>,
    /// How long the stall lasts (`bus-stall`, `rt-stall`, the thread stalls; default: to the end).
    #[serde(default)]
    pub for_s: Option<f64>,
}

/// The kinds of injected fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SimFault {
    Emcy,
    HeartbeatStop,
    Stall,
    BusStall,
    RtPanic,
    /// The RT thread blocks inside its CAN send for `for_s` (its heartbeat stops).
    RtStall,
    /// `intersync run`'s release thread blocks for `for_s` (its heartbeat stops).
    ReleaseStall,
    /// `intersync run`'s estimator thread blocks for `for_s` (its heartbeat stops).
    EstimatorStall,
    /// `intersync run`'s vision-ingest thread blocks for `for_s` (its heartbeat stops).
    IngestStall,
    /// `intersync run`'s dVRK receiver thread blocks for `for_s` (its heartbeat stops).
    DvrkStall,
}

impl SimFault {
    /// Whether this stalls one of `intersync run`'s pipeline threads (not the bus or a drive).
    pub fn is_pipeline_stall(self) -> bool {
        matches!(
            self,
            SimFault::ReleaseStall
                | SimFault::EstimatorStall
                | SimFault::IngestStall
                | SimFault::DvrkStall
        )
    }
}

/// Bitrates an slcan adapter can be set to with `S0`..`S8`.
pub const SLCAN_BITRATES: [u32; 9] = [
    10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000,
];

impl CanConfig {
    /// Checks values serde cannot; the error is (key path in the section, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let e = |k: &str, r: String| Err((k.to_string(), r));
        if !(10_000..=1_000_000).contains(&self.bitrate_bps) {
            return e(
                "bitrate_bps",
                format!(
                    "{} is outside 10000..=1000000 (classic CAN)",
                    self.bitrate_bps
                ),
            );
        }
        if matches!(self.backend, Backend::Slcan { .. })
            && !SLCAN_BITRATES.contains(&self.bitrate_bps)
        {
            return e(
                "bitrate_bps",
                format!(
                    "{} is not an slcan bitrate (one of {SLCAN_BITRATES:?})",
                    self.bitrate_bps
                ),
            );
        }
        if let Some(p) = &self.candump_log
            && p.as_os_str().is_empty()
        {
            return e("candump_log", "empty path".into());
        }
        let c = &self.canopen_csp;
        for (i, &id) in c.node_ids.iter().enumerate() {
            if !(1..=127).contains(&id) {
                return e(
                    &format!("canopen_csp.node_ids[{i}]"),
                    format!("node id {id} is outside 1..=127"),
                );
            }
            if c.node_ids[..i].contains(&id) {
                return e(
                    &format!("canopen_csp.node_ids[{i}]"),
                    format!("node id {id} is used twice"),
                );
            }
        }
        if !(1..=127).contains(&c.master_node_id) || c.node_ids.contains(&c.master_node_id) {
            return e(
                "canopen_csp.master_node_id",
                format!(
                    "{} must be in 1..=127 and not a drive's id",
                    c.master_node_id
                ),
            );
        }
        check_scale("canopen_csp.counts_per_unit", &c.counts_per_unit)?;
        if c.producer_heartbeat_ms == 0 {
            return e("canopen_csp.producer_heartbeat_ms", "must be > 0".into());
        }
        if c.consumer_heartbeat_ms <= c.producer_heartbeat_ms {
            return e(
                "canopen_csp.consumer_heartbeat_ms",
                format!(
                    "{} must exceed producer_heartbeat_ms {}",
                    c.consumer_heartbeat_ms, c.producer_heartbeat_ms
                ),
            );
        }
        if !(1..=240).contains(&c.tpdo_every_n_sync) {
            return e(
                "canopen_csp.tpdo_every_n_sync",
                format!(
                    "{} is outside 1..=240 (CiA 301 transmission type)",
                    c.tpdo_every_n_sync
                ),
            );
        }
        for (k, v) in [
            ("canopen_csp.boot_timeout_s", c.boot_timeout_s),
            ("canopen_csp.sdo_timeout_s", c.sdo_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 600.0) {
                return e(k, format!("{v} must be in (0, 600] s"));
            }
        }
        if c.max_tx_fail_cycles == 0 {
            return e("canopen_csp.max_tx_fail_cycles", "must be ≥ 1".into());
        }
        if c.following_error_window_counts == 0 || c.following_error_window_counts == u32::MAX {
            return e(
                "canopen_csp.following_error_window_counts",
                format!(
                    "{} must be in 1..={} (0xFFFFFFFF would switch the drives' check off)",
                    c.following_error_window_counts,
                    u32::MAX - 1
                ),
            );
        }
        let r = &self.raw;
        let max = if r.extended_ids { 0x1FFF_FFFF } else { 0x7FF };
        for (i, &id) in r.frame_ids.iter().enumerate() {
            if id > max {
                return e(
                    &format!("raw.frame_ids[{i}]"),
                    format!("0x{id:X} exceeds 0x{max:X}"),
                );
            }
        }
        if r.frame_ids[0] == r.frame_ids[1] {
            return e("raw.frame_ids[1]", "both frames use the same id".into());
        }
        check_scale("raw.counts_per_unit", &r.counts_per_unit)
    }

    /// The active profile's scale against the actuator `range`: every setpoint in range
    /// must fit the drive's counts (int16 for `raw`, i32 for `canopen-csp`), else it
    /// would saturate; for `canopen-csp` the drives' velocity limit (0x607F, from
    /// `max_velocity_per_s`) must fit its UNSIGNED32.
    pub fn validate_range(
        &self,
        range: [f64; 2],
        max_velocity_per_s: f64,
    ) -> Result<(), (String, String)> {
        if self.profile == ProfileKind::CanopenCsp {
            for (i, &scale) in self.canopen_csp.counts_per_unit.iter().enumerate() {
                let v = drive_velocity(max_velocity_per_s, scale);
                if v > f64::from(u32::MAX) {
                    return Err((
                        format!("canopen_csp.counts_per_unit[{i}]"),
                        format!(
                            "{scale} counts per unit makes the drives' velocity limit (0x607F, {DRIVE_VELOCITY_MARGIN} × the limits' {max_velocity_per_s}/s) {v:.0} counts/s, beyond UNSIGNED32"
                        ),
                    ));
                }
            }
        }
        let (key, scale, offset, max) = match self.profile {
            ProfileKind::Raw => (
                "raw.counts_per_unit",
                self.raw.counts_per_unit,
                [0; 6],
                f64::from(i16::MAX),
            ),
            ProfileKind::CanopenCsp => (
                "canopen_csp.counts_per_unit",
                self.canopen_csp.counts_per_unit,
                self.canopen_csp.offset_counts,
                f64::from(i32::MAX),
            ),
        };
        for i in 0..6 {
            let worst = range
                .iter()
                .map(|q| (q * scale[i] + f64::from(offset[i])).abs())
                .fold(0.0, f64::max);
            if worst > max {
                return Err((
                    format!("{key}[{i}]"),
                    format!(
                        "{} counts per unit saturates at ±{max} counts: the actuator range [{}, {}] reaches {worst:.0} counts",
                        scale[i], range[0], range[1]
                    ),
                ));
            }
        }
        Ok(())
    }
}

impl SimDrivesConfig {
    /// Checks values serde cannot, each injection's node against the drives' `node_ids`
    /// (`can.canopen_csp.node_ids`); the error is (key path relative to `[drives]`, reason).
    pub fn validate(&self, node_ids: &[u8; 6]) -> Result<(), (String, String)> {
        let d = &self.actuator;
        positive_up_to("actuator.time_constant_s", d.time_constant_s, 10.0)?;
        positive_up_to(
            "actuator.max_velocity_counts_per_s",
            d.max_velocity_counts_per_s,
            1e12,
        )?;
        positive_up_to(
            "actuator.following_error_window_counts",
            d.following_error_window_counts,
            1e12,
        )?;
        for (i, inj) in self.inject.iter().enumerate() {
            let key = |k: &str| format!("inject[{i}].{k}");
            if !(inj.at_s.is_finite() && inj.at_s >= 0.0) {
                return Err((
                    key("at_s"),
                    format!("{} must be a finite number ≥ 0", inj.at_s),
                ));
            }
            let drive_fault = !(matches!(
                inj.fault,
                SimFault::BusStall | SimFault::RtPanic | SimFault::RtStall
            ) || inj.fault.is_pipeline_stall());
            match inj.node {
                None if drive_fault => {
                    return Err((
                        key("node"),
                        "a drive fault needs the drive's node id".into(),
                    ));
                }
                Some(n) if !drive_fault => {
                    return Err((
                        key("node"),
                        format!("{:?} is not a drive fault (node {n})", inj.fault),
                    ));
                }
                Some(n) if !node_ids.contains(&n) => {
                    return Err((
                        key("node"),
                        format!("{n} is not one of can.canopen_csp.node_ids {node_ids:?}"),
                    ));
                }
                _ => {}
            }
            if inj.code.is_some() && inj.fault != SimFault::Emcy {
                return Err((key("code"), "only an emcy fault takes a code".into()));
            }
            if inj.code == Some(0) {
                return Err((key("code"), "0x0000 means error reset, not a fault".into()));
            }
            match inj.for_s {
                Some(_) if drive_fault || inj.fault == SimFault::RtPanic => {
                    return Err((
                        key("for_s"),
                        "only a bus-stall, rt-stall or thread stall (release-, estimator-, ingest-, dvrk-stall) takes for_s".into(),
                    ));
                }
                Some(d) if !(d.is_finite() && d > 0.0) => {
                    return Err((key("for_s"), format!("{d} must be a finite number > 0")));
                }
                _ => {}
            }
        }
        Ok(())
    }
}

fn check_scale(key: &str, s: &[f64; 6]) -> Result<(), (String, String)> {
    for (i, v) in s.iter().enumerate() {
        if !v.is_finite() || *v == 0.0 {
            return Err((
                format!("{key}[{i}]"),
                format!("{v} must be finite and non-zero"),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {

    #[test]
    fn a_scale_that_saturates_within_the_actuator_range_is_refused() {
        let mut c = CanConfig {
            profile: ProfileKind::Raw,
            ..Default::default()
        };
        // the default 1e6 counts per rad saturates int16 beyond 32.8 mrad
        let (key, reason) = c.validate_range([-1.5, 1.5], 6.0).unwrap_err();
        assert_eq!(key, "raw.counts_per_unit[0]");
        assert!(reason.contains("saturates at ±32767 counts"), "{reason}");
        c.raw.counts_per_unit = [20_000.0; 6];
        assert_eq!(c.validate_range([-1.5, 1.5], 6.0), Ok(()));
        c.profile = ProfileKind::CanopenCsp;
        c.canopen_csp.offset_counts[3] = i32::MAX - 10;
        assert_eq!(
            c.validate_range([-1.5, 1.5], 6.0).unwrap_err().0,
            "canopen_csp.counts_per_unit[3]"
        );
    }

    use super::*;

    #[test]
    fn drive_limits_are_the_actuator_range_the_window_and_the_velocity_in_counts() {
        let mut c = CspConfig::default();
        c.counts_per_unit[1] = -2.0e5;
        c.offset_counts[1] = -250_000;
        c.following_error_window_counts = 5000;
        let l = c.drive_limits([0.25, 0.35], 0.1);
        assert_eq!(l.position_counts[0], [250_000, 350_000]);
        // a negative scale swaps the ends: 0.35 m is the lower count
        assert_eq!(l.position_counts[1], [-320_000, -300_000]);
        assert_eq!(l.following_error_window_counts, 5000);
        assert_eq!(l.max_velocity_counts_per_s[0], 120_000);
        assert_eq!(l.max_velocity_counts_per_s[1], 24_000);
    }

    #[test]
    fn a_window_that_is_off_or_a_velocity_beyond_u32_is_refused() {
        for bad in [0, u32::MAX] {
            let mut c = CanConfig::default();
            c.canopen_csp.following_error_window_counts = bad;
            let (key, reason) = c.validate().unwrap_err();
            assert_eq!(key, "canopen_csp.following_error_window_counts");
            assert!(reason.contains("must be in 1..=4294967294"), "{reason}");
        }
        let mut c = CanConfig::default();
        assert_eq!(c.validate_range([-1.5, 1.5], 6.0), Ok(()));
        c.canopen_csp.counts_per_unit[4] = 1.0e9;
        let (key, reason) = c.validate_range([-1.5, 1.5], 6.0).unwrap_err();
        assert_eq!(key, "canopen_csp.counts_per_unit[4]");
        assert!(
            reason.contains("0x607F") && reason.contains("UNSIGNED32"),
            "{reason}"
        );
    }

    #[test]
    fn defaults_are_sim_csp_nodes_1_to_6_at_1mbit_and_valid() {
        let c = CanConfig::default();
        assert_eq!(c.backend, Backend::Sim);
        assert_eq!(c.profile, ProfileKind::CanopenCsp);
        assert_eq!(c.canopen_csp.node_ids, [1, 2, 3, 4, 5, 6]);
        assert_eq!(c.bitrate_bps, 1_000_000);
        assert_eq!(c.validate(), Ok(()));
        let empty: CanConfig = toml::from_str("").unwrap();
        assert_eq!(empty, c);
    }

    #[test]
    fn backend_strings_parse_and_print() {
        assert_eq!("sim".parse(), Ok(Backend::Sim));
        assert_eq!(
            "slcan:/dev/pts/3".parse(),
            Ok(Backend::Slcan {
                path: "/dev/pts/3".into()
            })
        );
        assert_eq!(
            "socketcan:can0".parse(),
            Ok(Backend::SocketCan {
                iface: "can0".into()
            })
        );
        for bad in [
            "",
            "slcan",
            "slcan:",
            "socketcan:",
            "socketcan:a/b",
            "sim:x",
            "vcan:can0",
        ] {
            let e = bad.parse::<Backend>().unwrap_err();
            assert_eq!(e.given, bad);
        }
        assert_eq!(
            Backend::Slcan {
                path: "/dev/ttyACM0".into()
            }
            .to_string(),
            "slcan:/dev/ttyACM0"
        );
    }

    #[test]
    fn parses_toml_and_rejects_unknown_keys() {
        let c: CanConfig = toml::from_str(
            "backend = \"slcan:/dev/ttyACM0\"\nbitrate_bps = 500000\nprofile = \"raw\"\n[raw]\nframe_ids = [0x10, 0x11]\n",
        )
        .unwrap();
        assert_eq!(c.profile, ProfileKind::Raw);
        assert_eq!(c.raw.frame_ids, [0x10, 0x11]);
        assert!(toml::from_str::<CanConfig>("bitrate = 5").is_err());
        assert!(toml::from_str::<CanConfig>("[canopen_csp]\nnode_id = [1]").is_err());
        let e = toml::from_str::<CanConfig>("backend = \"serial\"").unwrap_err();
        assert!(e.to_string().contains("invalid CAN backend"), "{e}");
    }

    #[test]
    fn validate_names_key_paths() {
        let mut c = CanConfig::default();
        c.canopen_csp.node_ids[3] = 2;
        assert_eq!(c.validate().unwrap_err().0, "canopen_csp.node_ids[3]");
        let mut c = CanConfig::default();
        c.canopen_csp.node_ids[0] = 0;
        assert_eq!(c.validate().unwrap_err().0, "canopen_csp.node_ids[0]");
        let mut c = CanConfig::default();
        c.canopen_csp.counts_per_unit[5] = f64::NAN;
        assert_eq!(
            c.validate().unwrap_err().0,
            "canopen_csp.counts_per_unit[5]"
        );
        let mut c = CanConfig {
            backend: "slcan:/x".parse().unwrap(),
            bitrate_bps: 333_000,
            ..Default::default()
        };
        assert_eq!(c.validate().unwrap_err().0, "bitrate_bps");
        c.bitrate_bps = 800_000;
        assert_eq!(c.validate(), Ok(()));
        let mut c = CanConfig::default();
        c.canopen_csp.master_node_id = 3;
        assert_eq!(c.validate().unwrap_err().0, "canopen_csp.master_node_id");
        let mut c = CanConfig::default();
        c.canopen_csp.consumer_heartbeat_ms = 50;
        assert_eq!(
            c.validate().unwrap_err().0,
            "canopen_csp.consumer_heartbeat_ms"
        );
        let mut c = CanConfig::default();
        c.raw.frame_ids = [0x800, 0x1];
        assert_eq!(c.validate().unwrap_err().0, "raw.frame_ids[0]");
        c.raw.extended_ids = true;
        assert_eq!(c.validate(), Ok(()));
        let mut c = CanConfig::default();
        c.canopen_csp.tpdo_every_n_sync = 0;
        assert_eq!(c.validate().unwrap_err().0, "canopen_csp.tpdo_every_n_sync");
    }

    /// The default drives' node ids.
    const NODES: [u8; 6] = [1, 2, 3, 4, 5, 6];

    #[test]
    fn sim_injections_parse_and_validate() {
        let c: SimDrivesConfig = toml::from_str(
            "inject = [{ node = 3, at_s = 0.5, fault = \"emcy\", code = 0x2310 },\n  { at_s = 1, fault = \"bus-stall\", for_s = 0.2 },\n  { node = 1, at_s = 0, fault = \"heartbeat-stop\" }, { node = 2, at_s = 2, fault = \"stall\" }]\n",
        )
        .unwrap();
        assert_eq!(
            c.inject[0],
            SimInjection {
                node: Some(3),
                at_s: 0.5,
                fault: SimFault::Emcy,
                code: Some(0x2310),
                for_s: None
            }
        );
        assert_eq!(c.inject[1].fault, SimFault::BusStall);
        assert_eq!(c.validate(&NODES), Ok(()));
        assert!(
            toml::from_str::<SimDrivesConfig>("inject = [{ at_s = 1, fault = \"melt\" }]").is_err()
        );
        assert!(
            toml::from_str::<SimDrivesConfig>("inject = [{ at = 1, fault = \"stall\" }]").is_err()
        );
        let bad = |toml: &str| {
            let c: SimDrivesConfig = toml::from_str(toml).unwrap();
            c.validate(&NODES).unwrap_err().0
        };
        assert_eq!(
            bad("inject = [{ at_s = 1, fault = \"emcy\" }]"),
            "inject[0].node"
        );
        assert_eq!(
            bad("inject = [{ node = 9, at_s = 1, fault = \"emcy\" }]"),
            "inject[0].node"
        );
        assert_eq!(
            bad("inject = [{ node = 1, at_s = 1, fault = \"bus-stall\" }]"),
            "inject[0].node"
        );
        assert_eq!(
            bad("inject = [{ node = 1, at_s = -1, fault = \"stall\" }]"),
            "inject[0].at_s"
        );
        assert_eq!(
            bad("inject = [{ node = 1, at_s = 1, fault = \"stall\", code = 5 }]"),
            "inject[0].code"
        );
        assert_eq!(
            bad("inject = [{ node = 1, at_s = 1, fault = \"emcy\", code = 0 }]"),
            "inject[0].code"
        );
        assert_eq!(
            bad("inject = [{ at_s = 1, fault = \"bus-stall\", for_s = 0 }]"),
            "inject[0].for_s"
        );
        assert_eq!(
            bad("inject = [{ node = 1, at_s = 1, fault = \"stall\", for_s = 1 }]"),
            "inject[0].for_s"
        );
        assert_eq!(
            bad("inject = [{ at_s = 1, fault = \"rt-panic\", for_s = 1 }]"),
            "inject[0].for_s"
        );
        assert_eq!(
            bad("inject = [{ node = 2, at_s = 1, fault = \"release-stall\" }]"),
            "inject[0].node"
        );
        let c: SimDrivesConfig = toml::from_str(
            "inject = [{ at_s = 1, fault = \"rt-stall\", for_s = 3 }, { at_s = 2, fault = \"release-stall\" }]",
        )
        .unwrap();
        assert_eq!(c.validate(&NODES), Ok(()));
        assert_eq!(c.inject[1].fault, SimFault::ReleaseStall);
        let c: SimDrivesConfig = toml::from_str(
            "inject = [{ at_s = 1, fault = \"estimator-stall\", for_s = 3 }, { at_s = 1, fault = \"ingest-stall\" }, { at_s = 1, fault = \"dvrk-stall\", for_s = 2 }]",
        )
        .unwrap();
        c.validate(&NODES).unwrap();
        assert_eq!(
            c.inject.iter().map(|i| i.fault).collect::<Vec<_>>(),
            [
                SimFault::EstimatorStall,
                SimFault::IngestStall,
                SimFault::DvrkStall
            ]
        );
        for stall in ["estimator-stall", "ingest-stall", "dvrk-stall"] {
            assert_eq!(
                bad(&format!(
                    "inject = [{{ node = 2, at_s = 1, fault = \"{stall}\" }}]"
                )),
                "inject[0].node"
            );
            assert_eq!(
                bad(&format!(
                    "inject = [{{ at_s = 1, fault = \"{stall}\", for_s = -1 }}]"
                )),
                "inject[0].for_s"
            );
        }
    }
}
