//! Firmware configuration: one TOML file describes one platform controller box.
//!
//! Owns loading, validation with key paths, and the facts derived from a valid file. The
//! rest of the crate only ever sees the validated [`FirmwareConfig`]; nothing starts with
//! an invalid config.
//!
//! The file describes the box: which parts are real (`can.backend`, `vision.backend`,
//! `dvrk.backend`) and how the real ones are reached. How the simulator's stand-ins behave
//! (camera model, arm model, drives and their injected faults, grasp, experiments) is not
//! here but in the simulator's settings (`crate::sim::settings`, `--sim-config`); a
//! firmware file that still carries one of those sections is refused with its new home
//! ([`moved`]). This module imports nothing of `crate::sim`.

pub mod deployment;
mod error;
mod facts;
mod moved;
mod platform;
mod registration;

use std::path::Path;

use serde::Deserialize;

pub use crate::rt::limiter::ActuatorLimits;
pub use deployment::{DeploymentConfig, PeerBackend};
pub use error::{ConfigError, deserialize};
pub use facts::DerivedFacts;

use crate::can::CanConfig;
use crate::can::busload::BusLoad;
use crate::dvrk::DvrkConfig;
use crate::estimator::EstimatorConfig;
use crate::kinematics::Platform;
use crate::motion::MotionConfig;
use crate::rt::config::RtConfig;
use crate::sync::SyncConfig;
use crate::tasks::TasksConfig;
use crate::vision::config::VisionConfig;

/// The embedded default: the desktop rotary-servo platform, fully simulated.
pub const DEFAULT_TOML: &str = include_str!("../../firmware_cfg/default.toml");
/// The name the embedded default is reported under.
pub const DEFAULT_NAME: &str = "firmware_cfg/default.toml";

/// A validated controller-box configuration.
#[derive(Debug, Clone)]
pub struct FirmwareConfig {
    /// Where it came from, for messages.
    pub source: String,
    pub name: String,
    pub platform: Platform,
    pub limits: ActuatorLimits,
    pub rt: RtConfig,
    pub motion: MotionConfig,
    pub can: CanConfig,
    /// Worst-case CAN bus load of the configured traffic at `rt.rate_hz`.
    pub bus_load: BusLoad,
    pub vision: VisionConfig,
    pub estimator: EstimatorConfig,
    pub dvrk: DvrkConfig,
    pub sync: SyncConfig,
    pub tasks: TasksConfig,
    pub deployment: DeploymentConfig,
}

/// The file as written, before validation.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    platform: platform::RawPlatform,
    limits: platform::RawLimits,
    #[serde(default)]
    rt: RtConfig,
    #[serde(default)]
    motion: MotionConfig,
    #[serde(default)]
    can: CanConfig,
    #[serde(default)]
    vision: VisionConfig,
    #[serde(default)]
    estimator: EstimatorConfig,
    #[serde(default)]
    dvrk: DvrkConfig,
    #[serde(default)]
    sync: SyncConfig,
    #[serde(default)]
    tasks: TasksConfig,
    #[serde(default)]
    deployment: DeploymentConfig,
    registration: Option<registration::RawRegistration>,
}

impl FirmwareConfig {
    /// Reads and validates `path`.
    pub fn load(path: &Path) -> Result<FirmwareConfig, ConfigError> {
        let source = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::io(&source, &e))?;
        FirmwareConfig::parse(&source, &text)
    }

    /// The embedded default.
    pub fn embedded_default() -> Result<FirmwareConfig, ConfigError> {
        FirmwareConfig::parse(DEFAULT_NAME, DEFAULT_TOML)
    }

    /// `path` if given, else the embedded default.
    pub fn load_or_default(path: Option<&Path>) -> Result<FirmwareConfig, ConfigError> {
        match path {
            Some(p) => FirmwareConfig::load(p),
            None => FirmwareConfig::embedded_default(),
        }
    }

    /// The parts this config selects, real or simulated; `can` (a `--can` override) replaces
    /// `can.backend`.
    pub fn parts(&self, can: Option<&crate::can::Backend>) -> [deployment::PartStatus; 3] {
        deployment::parts(
            can.unwrap_or(&self.can.backend),
            self.vision.backend,
            &self.dvrk,
        )
    }

    /// Parses and validates TOML text; `source` names it in errors.
    pub fn parse(source: &str, text: &str) -> Result<FirmwareConfig, ConfigError> {
        moved::refuse(source, &error::deserialize::<toml::Table>(source, text)?)?;
        let raw: RawFile = error::deserialize(source, text)?;
        let at = |path: &str, reason: String| ConfigError::invalid(source, path, reason);
        let platform = raw
            .platform
            .validate()
            .map_err(|(p, r)| at(&format!("platform.{p}"), r))?;
        let limits = raw
            .limits
            .validate(&platform.actuator)
            .map_err(|(p, r)| at(&format!("limits.{p}"), r))?;
        let section = |name: &str, checked: Result<(), (String, String)>| {
            checked.map_err(|(p, r)| at(&format!("{name}.{p}"), r))
        };
        section("rt", raw.rt.validate())?;
        section("rt", raw.rt.validate_against(&platform, &limits))?;
        section("motion", raw.motion.validate())?;
        section("can", raw.can.validate())?;
        section(
            "can",
            raw.can
                .validate_range(platform.actuator.range(), limits.max_velocity_per_s),
        )?;
        let bus_load = crate::can::busload::compute(&raw.can, raw.rt.rate_hz)
            .map_err(|e| at("can", e.to_string()))?;
        section("vision", raw.vision.validate())?;
        let mut vision = raw.vision;
        let mut sync = raw.sync;
        if let Some(r) = &raw.registration {
            let config_dir = Path::new(source).parent();
            vision.registration = r
                .validate(config_dir)
                .map_err(|(p, r)| at(&format!("registration.{p}"), r))?;
            // The tissue turns about the marker's home origin, now known in the arm frame.
            sync.marker_origin_m = sync
                .marker_origin_m
                .or(Some(vision.registration.marker_home_in_base()));
        }
        section("estimator", raw.estimator.validate())?;
        section("dvrk", raw.dvrk.validate())?;
        section("sync", sync.validate())?;
        section("tasks", raw.tasks.validate())?;
        section("deployment", raw.deployment.validate())?;
        let parts = deployment::parts(&raw.can.backend, vision.backend, &raw.dvrk);
        section("deployment", raw.deployment.check(&parts))?;
        Ok(FirmwareConfig {
            source: source.to_string(),
            name: raw
                .platform
                .name
                .clone()
                .unwrap_or_else(|| source.to_string()),
            platform,
            limits,
            rt: raw.rt,
            motion: raw.motion,
            can: raw.can,
            bus_load,
            vision,
            estimator: raw.estimator,
            dvrk: raw.dvrk,
            sync,
            tasks: raw.tasks,
            deployment: raw.deployment,
        })
    }
}
