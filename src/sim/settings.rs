//! The simulator's settings: how the stand-ins for the box's parts behave, in their own file
//! (`firmware_cfg/sim.toml`, embedded; or `--sim-config FILE`), not in the firmware file,
//! which describes the box.
//!
//! Owns loading and validating that file: `[camera]` (the simulated camera, when
//! `vision.backend = "sim"`), `[arm]` (the simulated arm, when `dvrk.backend = "sim"`),
//! `[drives]` (the simulated drives and injected faults, when `can.backend = "sim"`, and
//! `sim`'s simulated platform), `[grasp]` (the debridement grasp model) and `[experiments]`
//! (`intersync sim`). Each simulated part reads its own section; a real part reads none.
//! Errors name the file and the key path, as the firmware config's do. Some checks need the
//! box (the drives' node ids, the camera's registration), so the settings load against a
//! validated [`FirmwareConfig`].

use std::path::Path;

use serde::Deserialize;

use crate::can::config::SimDrivesConfig;
use crate::config::{ConfigError, FirmwareConfig, deserialize};
use crate::dvrk::SimArmConfig;
use crate::sim::camera::CameraConfig;
use crate::sim::experiments_config::ExperimentsConfig;
use crate::sim::grasp::GraspConfig;

/// The embedded default: today's simulator, written out.
pub const SIM_TOML: &str = include_str!("../../firmware_cfg/sim.toml");
/// The name the embedded settings are reported under.
pub const SIM_NAME: &str = "firmware_cfg/sim.toml";

/// Validated simulator settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSettings {
    /// Where they came from, for messages.
    pub source: String,
    /// `[camera]`: the simulated camera (its `mount` set from the box's registration).
    pub camera: CameraConfig,
    /// `[arm]`: the simulated dVRK arm.
    pub arm: SimArmConfig,
    /// `[drives]`: the simulated drives' actuator and the faults injected into the bus.
    pub drives: SimDrivesConfig,
    /// `[grasp]`: whether a debridement grasp holds its inclusion.
    pub grasp: GraspConfig,
    /// `[experiments]`: what `intersync sim`'s experiments vary.
    pub experiments: ExperimentsConfig,
}

/// The file as written, before validation.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSettings {
    #[serde(default)]
    camera: CameraConfig,
    #[serde(default)]
    arm: SimArmConfig,
    #[serde(default)]
    drives: SimDrivesConfig,
    #[serde(default)]
    grasp: GraspConfig,
    #[serde(default)]
    experiments: ExperimentsConfig,
}

impl SimSettings {
    /// Parses and validates TOML text for the box `cfg`; `source` names it in errors.
    pub fn parse(
        source: &str,
        text: &str,
        cfg: &FirmwareConfig,
    ) -> Result<SimSettings, ConfigError> {
        let raw: RawSettings = deserialize(source, text)?;
        let section = |name: &str, checked: Result<(), (String, String)>| {
            checked.map_err(|(p, r)| ConfigError::invalid(source, &format!("{name}.{p}"), r))
        };
        section("camera", raw.camera.validate())?;
        section("arm", raw.arm.validate())?;
        section("drives", raw.drives.validate(&cfg.can.canopen_csp.node_ids))?;
        section("grasp", raw.grasp.validate())?;
        section("experiments", raw.experiments.validate())?;
        let mut camera = raw.camera;
        camera.mount = cfg.vision.registration.perturbed(&camera.mount_error);
        Ok(SimSettings {
            source: source.to_string(),
            camera,
            arm: raw.arm,
            drives: raw.drives,
            grasp: raw.grasp,
            experiments: raw.experiments,
        })
    }

    /// Reads and validates `path` for the box `cfg`.
    pub fn load(path: &Path, cfg: &FirmwareConfig) -> Result<SimSettings, ConfigError> {
        let source = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::io(&source, &e))?;
        SimSettings::parse(&source, &text, cfg)
    }

    /// The embedded settings for the box `cfg`.
    pub fn embedded(cfg: &FirmwareConfig) -> Result<SimSettings, ConfigError> {
        SimSettings::parse(SIM_NAME, SIM_TOML, cfg)
    }

    /// `path` (`--sim-config`) if given, else the embedded settings.
    pub fn load_or_default(
        path: Option<&Path>,
        cfg: &FirmwareConfig,
    ) -> Result<SimSettings, ConfigError> {
        match path {
            Some(p) => SimSettings::load(p, cfg),
            None => SimSettings::embedded(cfg),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn boxed() -> FirmwareConfig {
        FirmwareConfig::embedded_default().unwrap()
    }

    #[test]
    fn the_embedded_file_is_todays_defaults_written_out() {
        let cfg = boxed();
        let s = SimSettings::embedded(&cfg).unwrap();
        assert_eq!(s.source, SIM_NAME);
        let mut camera = CameraConfig::default();
        camera.mount = cfg.vision.registration.perturbed(&camera.mount_error);
        assert_eq!(s.camera, camera);
        assert_eq!(s.arm, SimArmConfig::default());
        assert_eq!(s.drives, SimDrivesConfig::default());
        assert_eq!(s.grasp, GraspConfig::default());
        assert_eq!(s.experiments, ExperimentsConfig::default());
        // The file writes every default out: an empty one means the same.
        let empty = SimSettings::parse("empty.toml", "", &cfg).unwrap();
        assert_eq!(
            SimSettings {
                source: SIM_NAME.into(),
                ..empty
            },
            s
        );
    }

    #[test]
    fn errors_name_the_file_and_the_key_path() {
        let cfg = boxed();
        let path = |text: &str| {
            let e = SimSettings::parse("s.toml", text, &cfg).unwrap_err();
            assert!(e.to_string().starts_with("s.toml: "), "{e}");
            e.path().map(str::to_string)
        };
        assert_eq!(path("[camera]\nfps = 0.0\n").as_deref(), Some("camera.fps"));
        assert_eq!(
            path("[arm]\nrate_hz = -1.0\n").as_deref(),
            Some("arm.rate_hz")
        );
        assert_eq!(
            path("[drives]\ninject = [{ node = 9, at_s = 1, fault = \"stall\" }]\n").as_deref(),
            Some("drives.inject[0].node")
        );
        assert_eq!(
            path("[drives.actuator]\ntime_constant_s = 0.0\n").as_deref(),
            Some("drives.actuator.time_constant_s")
        );
        assert_eq!(
            path("[grasp]\ngripper_throw_m = 0.001\n").as_deref(),
            Some("grasp.inclusion_size_m[1]")
        );
        assert_eq!(
            path("[experiments.cutting]\ntrials = 0\n").as_deref(),
            Some("experiments.cutting.trials")
        );
        assert_eq!(
            path("[arm]\nenabled = true\n").as_deref(),
            Some("arm.enabled")
        );
        assert_eq!(
            path("[platform]\nname = \"x\"\n").as_deref(),
            Some("platform")
        );
        let e = SimSettings::parse("s.toml", "[camera\n", &cfg).unwrap_err();
        assert!(matches!(e, ConfigError::Syntax { line: 1, .. }), "{e}");
    }

    #[test]
    fn a_file_overrides_only_what_it_names() {
        let cfg = boxed();
        let s = SimSettings::parse("s.toml", "[arm]\nseed = 42\n", &cfg).unwrap();
        assert_eq!(s.arm.seed, 42);
        assert_eq!(s.arm.rate_hz, SimArmConfig::default().rate_hz);
        assert_eq!(s.camera, SimSettings::embedded(&cfg).unwrap().camera);
    }
}
