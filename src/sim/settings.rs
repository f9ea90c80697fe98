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

use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde::de::IgnoredAny;

use crate::can::config::{Backend, SimDrivesConfig};
use crate::config::{ConfigError, FirmwareConfig, PeerBackend, deserialize};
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

/// The file's sections, one of them (or none) read: the others only skipped, so a simulated
/// part reads its own section and no other's. The section names are still checked.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Sections<C = IgnoredAny, A = IgnoredAny, D = IgnoredAny, G = IgnoredAny> {
    camera: Option<C>,
    arm: Option<A>,
    drives: Option<D>,
    grasp: Option<G>,
    /// Named so that the section is accepted; no real-time part reads it.
    #[allow(dead_code)]
    experiments: Option<IgnoredAny>,
}

/// Where the simulator's settings are (`--sim-config FILE`, else the embedded file), read
/// one section at a time by the simulated part that needs it: a run whose parts are all
/// real reads nothing.
#[derive(Debug, Clone, PartialEq)]
pub enum SimSource {
    Embedded,
    File(PathBuf),
}

impl SimSource {
    /// `path` if given, else the embedded settings.
    pub fn new(path: Option<&Path>) -> SimSource {
        path.map_or(SimSource::Embedded, |p| SimSource::File(p.to_path_buf()))
    }

    /// The name errors give, and the text.
    fn read(&self) -> Result<(String, String), ConfigError> {
        match self {
            SimSource::Embedded => Ok((SIM_NAME.to_string(), SIM_TOML.to_string())),
            SimSource::File(path) => {
                let source = path.display().to_string();
                let text =
                    std::fs::read_to_string(path).map_err(|e| ConfigError::io(&source, &e))?;
                Ok((source, text))
            }
        }
    }

    /// The whole file, validated (`intersync sim`, which simulates every part).
    pub fn settings(&self, cfg: &FirmwareConfig) -> Result<SimSettings, ConfigError> {
        let (source, text) = self.read()?;
        SimSettings::parse(&source, &text, cfg)
    }

    /// Section `name` of the file, read by `pick` from its [`Sections`], checked by `check`.
    fn section<T: Default, S: serde::de::DeserializeOwned>(
        &self,
        name: &str,
        pick: impl FnOnce(S) -> Option<T>,
        check: impl FnOnce(&T) -> Result<(), (String, String)>,
    ) -> Result<T, ConfigError> {
        let (source, text) = self.read()?;
        let value = pick(deserialize(&source, &text)?).unwrap_or_default();
        check(&value).map_err(|(p, r)| ConfigError::invalid(&source, &format!("{name}.{p}"), r))?;
        Ok(value)
    }

    /// `[camera]`, its `mount` set from the box's registration (when `vision.backend = "sim"`).
    pub fn camera(&self, cfg: &FirmwareConfig) -> Result<CameraConfig, ConfigError> {
        let mut camera = self.section(
            "camera",
            |s: Sections<CameraConfig>| s.camera,
            CameraConfig::validate,
        )?;
        camera.mount = cfg.vision.registration.perturbed(&camera.mount_error);
        Ok(camera)
    }

    /// `[arm]` (when `dvrk.backend = "sim"`).
    pub fn arm(&self) -> Result<SimArmConfig, ConfigError> {
        self.section(
            "arm",
            |s: Sections<IgnoredAny, SimArmConfig>| s.arm,
            SimArmConfig::validate,
        )
    }

    /// `[drives]` when the bus `backend` is simulated. A real bus reads no simulated drives:
    /// the file is not read and the defaults, which that bus never reads, are returned.
    pub fn drives(
        &self,
        cfg: &FirmwareConfig,
        backend: &Backend,
    ) -> Result<SimDrivesConfig, ConfigError> {
        if *backend != Backend::Sim {
            return Ok(SimDrivesConfig::default());
        }
        self.section(
            "drives",
            |s: Sections<IgnoredAny, IgnoredAny, SimDrivesConfig>| s.drives,
            |d| d.validate(&cfg.can.canopen_csp.node_ids),
        )
    }

    /// `[grasp]` (a debridement trial's grasp model).
    pub fn grasp(&self) -> Result<GraspConfig, ConfigError> {
        self.section(
            "grasp",
            |s: Sections<IgnoredAny, IgnoredAny, IgnoredAny, GraspConfig>| s.grasp,
            GraspConfig::validate,
        )
    }
}

/// What a real-time run's simulated parts read: each section only when its part is
/// simulated (the grasp only for a task that grasps). A real part's is the defaults, which
/// that part never reads: it reads no simulator settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SimParts {
    pub camera: CameraConfig,
    pub arm: SimArmConfig,
    pub drives: SimDrivesConfig,
    pub grasp: GraspConfig,
}

impl SimSource {
    /// The sections the simulated parts of the box `cfg` on the bus `bus` read, and the
    /// grasp model when the task `grasps`.
    pub fn parts(
        &self,
        cfg: &FirmwareConfig,
        bus: &Backend,
        grasps: bool,
    ) -> Result<SimParts, ConfigError> {
        let sim = |b: PeerBackend| b == PeerBackend::Sim;
        Ok(SimParts {
            camera: match sim(cfg.vision.backend) {
                true => self.camera(cfg)?,
                false => CameraConfig::default(),
            },
            arm: match sim(cfg.dvrk.backend) {
                true => self.arm()?,
                false => SimArmConfig::default(),
            },
            drives: self.drives(cfg, bus)?,
            grasp: match grasps {
                true => self.grasp()?,
                false => GraspConfig::default(),
            },
        })
    }
}

impl From<&SimSettings> for SimParts {
    fn from(s: &SimSettings) -> SimParts {
        SimParts {
            camera: s.camera.clone(),
            arm: s.arm.clone(),
            drives: s.drives.clone(),
            grasp: s.grasp.clone(),
        }
    }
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

    /// The embedded settings for the box `cfg`.
    pub fn embedded(cfg: &FirmwareConfig) -> Result<SimSettings, ConfigError> {
        SimSettings::parse(SIM_NAME, SIM_TOML, cfg)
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
    fn a_part_reads_only_its_own_section() {
        let cfg = boxed();
        let dir = std::env::temp_dir().join(format!("intersync-sections-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("s.toml");
        std::fs::write(&path, "[camera]\nfps = 0.0\n[arm]\nseed = 42\n").unwrap();
        let source = SimSource::new(Some(&path));
        assert_eq!(source.arm().unwrap().seed, 42);
        assert_eq!(source.grasp().unwrap(), GraspConfig::default());
        let e = source.camera(&cfg).unwrap_err();
        assert_eq!(e.path(), Some("camera.fps"), "{e}");
        // The whole file (`sim`) is checked whole.
        assert_eq!(
            source.settings(&cfg).unwrap_err().path(),
            Some("camera.fps")
        );
        // A real bus reads nothing: not even a file that is not there.
        let gone = SimSource::new(Some(&dir.join("missing.toml")));
        let real = Backend::SocketCan {
            iface: "can0".into(),
        };
        assert_eq!(
            gone.drives(&cfg, &real).unwrap(),
            SimDrivesConfig::default()
        );
        assert!(gone.drives(&cfg, &Backend::Sim).is_err());
        let _ = std::fs::remove_dir_all(&dir);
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
