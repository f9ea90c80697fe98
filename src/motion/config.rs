//! The `[motion]` config section: which profile runs (a preset or a named custom
//! definition), the ramp time and the seed; its validation with key paths; and the builder
//! that turns it into a ready-to-run [`Ramped`] profile.
//!
//! Custom profiles live under `[motion.profiles.NAME.KIND]` with KIND one of `sine`,
//! `breathing`, `heartbeat`, `playback` or `sum` (an externally tagged enum, so serde's
//! errors keep the full key path and line). Sums and breathing modulation refer to other
//! profiles by name (preset or custom); a custom name may not shadow a preset.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::breathing::{Breathing, BreathingSpec};
use super::error::{Issue, issue, join_path, positive};
use super::heartbeat::{Heartbeat, HeartbeatSpec};
use super::playback::{Playback, PlaybackSpec};
use super::sine::{Sine, SineSpec};
use super::sum::Sum;
use super::{Profile, ProfileError, Ramped};

/// Built-in profile names, in the order they are listed in messages.
pub const PRESETS: [&str; 9] = [
    "x",
    "3d",
    "6d",
    "debridement",
    "still",
    "breathing",
    "heartbeat",
    "heartbeat-modulated",
    "breathing-heartbeat",
];

/// Depth of the breathing modulation in the `heartbeat-modulated` preset.
const PRESET_MODULATION_DEPTH: f64 = 0.3;

/// A profile definition: a table with exactly one key, its kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum ProfileSpec {
    Sine(SineSpec),
    Breathing(BreathingSpec),
    Heartbeat(HeartbeatSpec),
    Playback(PlaybackSpec),
    Sum(SumSpec),
}

/// The sum of other profiles, named.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SumSpec {
    pub parts: Vec<String>,
}

impl ProfileSpec {
    /// The built-in definition of a preset.
    pub fn preset(name: &str) -> Option<ProfileSpec> {
        Some(match name {
            "still" => ProfileSpec::Sine(SineSpec::default()),
            "x" => ProfileSpec::Sine(SineSpec::preset_x()),
            "3d" => ProfileSpec::Sine(SineSpec::preset_3d()),
            "6d" => ProfileSpec::Sine(SineSpec::preset_6d()),
            "debridement" => ProfileSpec::Sine(SineSpec::preset_debridement()),
            "breathing" => ProfileSpec::Breathing(BreathingSpec::default()),
            "heartbeat" => ProfileSpec::Heartbeat(HeartbeatSpec::default()),
            "heartbeat-modulated" => ProfileSpec::Heartbeat(HeartbeatSpec {
                modulation_depth: PRESET_MODULATION_DEPTH,
                modulated_by: Some("breathing".into()),
                ..HeartbeatSpec::default()
            }),
            "breathing-heartbeat" => ProfileSpec::Sum(SumSpec {
                parts: vec!["breathing".into(), "heartbeat-modulated".into()],
            }),
            _ => return None,
        })
    }

    /// The key its parameters sit under.
    pub fn kind(&self) -> &'static str {
        match self {
            ProfileSpec::Sine(_) => "sine",
            ProfileSpec::Breathing(_) => "breathing",
            ProfileSpec::Heartbeat(_) => "heartbeat",
            ProfileSpec::Playback(_) => "playback",
            ProfileSpec::Sum(_) => "sum",
        }
    }

    /// Checks the values (not the names it refers to); paths are relative to the kind.
    pub fn validate(&self) -> Result<(), Issue> {
        match self {
            ProfileSpec::Sine(s) => s.validate(),
            ProfileSpec::Breathing(b) => b.validate(),
            ProfileSpec::Heartbeat(h) => h.validate(),
            ProfileSpec::Playback(p) => p.validate(),
            ProfileSpec::Sum(s) if s.parts.is_empty() => {
                Err(issue("parts", "must name at least one profile"))
            }
            ProfileSpec::Sum(_) => Ok(()),
        }
    }

    /// (key relative to the kind, name) of every profile it refers to.
    fn references(&self) -> Vec<(String, &str)> {
        match self {
            ProfileSpec::Sum(s) => s
                .parts
                .iter()
                .enumerate()
                .map(|(i, p)| (format!("parts[{i}]"), p.as_str()))
                .collect(),
            ProfileSpec::Heartbeat(HeartbeatSpec {
                modulated_by: Some(b),
                ..
            }) => vec![("modulated_by".into(), b.as_str())],
            _ => Vec::new(),
        }
    }
}

/// The `[motion]` section. Every key has a default; unknown keys are an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionConfig {
    /// The profile to run: a preset (see [`PRESETS`]) or a name under `profiles`.
    pub profile: String,
    /// Length of the smooth ramp at the start (and at the end of a finite run), s.
    pub ramp_s: f64,
    /// Seed of every random choice (breathing cycles) unless a profile sets its own.
    pub seed: u64,
    /// Custom profiles by name.
    pub profiles: BTreeMap<String, ProfileSpec>,
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig {
            profile: "breathing".into(),
            ramp_s: 2.0,
            seed: 1,
            profiles: BTreeMap::new(),
        }
    }
}

impl MotionConfig {
    /// Every valid profile name: the presets, then the custom profiles.
    pub fn names(&self) -> Vec<&str> {
        PRESETS
            .iter()
            .copied()
            .chain(self.profiles.keys().map(String::as_str))
            .collect()
    }

    /// The definition behind `name`, preset or custom.
    pub fn resolve(&self, name: &str) -> Option<ProfileSpec> {
        ProfileSpec::preset(name).or_else(|| self.profiles.get(name).cloned())
    }

    fn unknown(&self, name: &str) -> String {
        format!(
            "unknown profile `{name}`; valid names: {}",
            self.names().join(", ")
        )
    }

    /// Checks every key; on failure returns (key path relative to `[motion]`, reason).
    pub fn validate(&self) -> Result<(), Issue> {
        positive("ramp_s", self.ramp_s)?;
        if self.resolve(&self.profile).is_none() {
            return Err(issue("profile", self.unknown(&self.profile)));
        }
        for (name, spec) in &self.profiles {
            let at = join_path("profiles", name);
            if name.trim().is_empty() {
                return Err(issue(&at, "a profile name may not be empty"));
            }
            if PRESETS.contains(&name.as_str()) {
                return Err(issue(&at, "is a preset name; choose another"));
            }
            let at = join_path(&at, spec.kind());
            spec.validate().map_err(|(p, r)| (join_path(&at, &p), r))?;
            for (key, target) in spec.references() {
                let path = join_path(&at, &key);
                match self.resolve(target) {
                    None => return Err(issue(&path, self.unknown(target))),
                    Some(ProfileSpec::Breathing(_)) => {}
                    Some(_) if key == "modulated_by" => {
                        return Err(issue(
                            &path,
                            format!("`{target}` is not a breathing profile"),
                        ));
                    }
                    Some(_) => {}
                }
            }
            self.check_acyclic(&mut vec![name.as_str()])?;
        }
        Ok(())
    }

    /// Fails if following the references of `chain`'s last profile leads back into `chain`.
    fn check_acyclic<'a>(&'a self, chain: &mut Vec<&'a str>) -> Result<(), Issue> {
        let Some(&current) = chain.last() else {
            return Ok(());
        };
        let Some(spec) = self.profiles.get(current) else {
            return Ok(()); // presets never refer to custom profiles
        };
        for (key, target) in spec.references() {
            if chain.contains(&target) {
                let mut cycle = chain.join(" → ");
                cycle.push_str(&format!(" → {target}"));
                return Err(issue(
                    &join_path(
                        &join_path("profiles", current),
                        &join_path(spec.kind(), &key),
                    ),
                    format!("refers back to `{target}` ({cycle})"),
                ));
            }
            chain.push(target);
            self.check_acyclic(chain)?;
            chain.pop();
        }
        Ok(())
    }

    /// Makes `spec` the profile to run, registered under its path (the CLI's `--motion`;
    /// a custom profile of that name is replaced).
    pub fn play(&mut self, spec: PlaybackSpec) {
        self.profile = spec.path.clone();
        self.profiles
            .insert(spec.path.clone(), ProfileSpec::Playback(spec));
    }

    /// Validates the section and builds the profile `name_override` (the CLI's
    /// `--profile`) or, without one, the configured profile, with its ramp. The run lasts
    /// `duration_s` if given, else the profile's natural duration (a playback's length),
    /// else for ever. Playback files are read here.
    pub fn build(
        &self,
        name_override: Option<&str>,
        duration_s: Option<f64>,
    ) -> Result<Ramped, ProfileError> {
        self.validate()
            .map_err(|i| ProfileError::invalid_at("", i))?;
        if let Some(d) = duration_s
            && !(d.is_finite() && d > 0.0)
        {
            return Err(ProfileError::Duration(d));
        }
        let name = name_override.unwrap_or(&self.profile);
        let inner = self.build_named(name, duration_s)?;
        let duration = duration_s.or(inner.duration_s());
        Ramped::new(inner, self.ramp_s, duration)
    }

    /// Builds `name` without a ramp. The config must have been validated (so references
    /// resolve and there are no cycles).
    fn build_named(
        &self,
        name: &str,
        horizon_s: Option<f64>,
    ) -> Result<Box<dyn Profile>, ProfileError> {
        let spec = self
            .resolve(name)
            .ok_or_else(|| ProfileError::UnknownProfile {
                name: name.to_string(),
                valid: self.names().join(", "),
            })?;
        let at = if ProfileSpec::preset(name).is_some() {
            String::new()
        } else {
            join_path(&join_path("profiles", name), spec.kind())
        };
        let located = |e: ProfileError| match e {
            ProfileError::Invalid { path, reason } => ProfileError::Invalid {
                path: join_path(&at, &path),
                reason,
            },
            other => other,
        };
        Ok(match spec {
            ProfileSpec::Sine(s) => Box::new(Sine::new(&s).map_err(located)?),
            ProfileSpec::Breathing(b) => Box::new(self.breathing(&b, horizon_s).map_err(located)?),
            ProfileSpec::Heartbeat(h) => {
                let modulation = match &h.modulated_by {
                    Some(b) => match self.resolve(b) {
                        Some(ProfileSpec::Breathing(spec)) => {
                            Some(self.breathing(&spec, horizon_s)?)
                        }
                        _ => {
                            return Err(ProfileError::Invalid {
                                path: join_path(&at, "modulated_by"),
                                reason: format!("`{b}` is not a breathing profile"),
                            });
                        }
                    },
                    None => None,
                };
                Box::new(Heartbeat::new(&h, modulation).map_err(located)?)
            }
            ProfileSpec::Playback(p) => Box::new(Playback::from_spec(&p)?),
            ProfileSpec::Sum(s) => {
                let parts = s
                    .parts
                    .iter()
                    .map(|p| self.build_named(p, horizon_s))
                    .collect::<Result<Vec<_>, _>>()?;
                Box::new(Sum::new(parts).map_err(located)?)
            }
        })
    }

    fn breathing(
        &self,
        spec: &BreathingSpec,
        horizon_s: Option<f64>,
    ) -> Result<Breathing, ProfileError> {
        Breathing::new(spec, self.seed, horizon_s)
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::config::FirmwareConfig;
    use crate::kinematics::Pose;
    use crate::motion::check::validate;
    use crate::motion::tests::{measure_amplitude, measure_period};
    use crate::motion::{Origin, PlaybackFormat, SignedAxis};

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        motion: MotionConfig,
    }

    fn parse(text: &str) -> Result<MotionConfig, String> {
        toml::from_str::<File>(text)
            .map(|f| f.motion)
            .map_err(|e| e.message().to_string())
    }

    /// The example given for firmware_cfg/default.toml.
    const EXAMPLE: &str = r#"
[motion]
profile = "breathing"
ramp_s = 2.0
seed = 1

[motion.profiles.slow-breath.breathing]
axis = "z"
period_s = 5.0
amplitude_m = 0.008
exponent_n = 2
period_spread = 0.05
amplitude_spread = 0.10
drift_m = 0.001
drift_period_s = 90.0

[motion.profiles.wobble.sine]
x = { amplitude_m = 0.010, frequency_hz = 0.25 }
yaw = { amplitude_rad = 0.05, frequency_hz = 0.25, phase_rad = 1.5707963267948966 }

[motion.profiles.pulse.heartbeat]
rate_hz = 1.1
sin_m = [0.0008, 0.0003]
cos_m = [0.0, 0.0001]
modulation_depth = 0.2
modulated_by = "slow-breath"

[motion.profiles.patient.sum]
parts = ["slow-breath", "pulse"]
"#;

    #[test]
    fn the_example_parses_validates_and_builds_every_profile() {
        let cfg = parse(EXAMPLE).unwrap();
        cfg.validate().unwrap();
        assert_eq!(cfg.profiles.len(), 4);
        assert!(matches!(
            cfg.profiles["wobble"],
            ProfileSpec::Sine(SineSpec {
                x: Some(_),
                yaw: Some(_),
                y: None,
                ..
            })
        ));
        let platform = FirmwareConfig::embedded_default().unwrap();
        for name in cfg.names() {
            let p = cfg.build(Some(name), Some(30.0)).unwrap();
            assert_eq!(p.pose_at(0.0), Pose::ZERO, "{name}");
            assert_eq!(p.twist_at(0.0), Pose::ZERO, "{name}");
            assert_eq!(p.pose_at(30.0), Pose::ZERO, "{name}");
            validate(&p, &platform.platform, &platform.limits, 30.0, 1e-3)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        // The empty section is the default, which is the breathing preset.
        let default = parse("[motion]\n").unwrap();
        assert_eq!(default, MotionConfig::default());
        default.validate().unwrap();
    }

    #[test]
    fn presets_have_their_period_and_amplitude_after_the_ramp() {
        let cfg = MotionConfig::default();
        let dt = 1e-3;
        let axis = |name: &str, axis: usize, span_s: f64| -> Vec<f64> {
            let p = cfg.build(Some(name), None).unwrap();
            (0..(span_s / dt) as usize)
                .map(|k| p.pose_at(cfg.ramp_s + k as f64 * dt).to_array()[axis])
                .collect()
        };
        let x = axis("x", 0, 20.0);
        assert!((measure_period(&x, dt) - 5.0).abs() < 1e-3);
        assert!((measure_amplitude(&x) - 0.025).abs() < 1e-6);
        let z = axis("3d", 2, 20.0);
        assert!((measure_amplitude(&z) - 0.025 / 3f64.sqrt()).abs() < 1e-6);
        let yaw = axis("6d", 5, 20.0);
        assert!((measure_amplitude(&yaw) - 15f64.to_radians() / 3f64.sqrt()).abs() < 1e-6);
        let d = axis("debridement", 0, 10.0);
        assert!((measure_period(&d, dt) - 2.0).abs() < 1e-3);
        assert!((measure_amplitude(&d) - 0.0125).abs() < 1e-6);
        let b = axis("breathing", 2, 200.0);
        assert!((measure_period(&b, dt) - 4.0).abs() < 0.15);
        let h = axis("heartbeat", 2, 10.0);
        assert!((measure_period(&h, dt) - 1.0 / 1.2).abs() < 2e-3);
    }

    #[test]
    fn the_override_wins_and_unknown_names_list_the_valid_ones() {
        let cfg = parse(EXAMPLE).unwrap();
        let run = cfg.build(Some("x"), None).unwrap();
        assert!(run.pose_at(10.0).x.abs() > 0.0 && run.pose_at(10.0).z == 0.0);
        assert_eq!(run.duration_s(), None);
        let err = cfg.build(Some("nope"), None).unwrap_err();
        assert_eq!(
            err.to_string(),
            "unknown profile `nope`; valid names: x, 3d, 6d, debridement, still, breathing, heartbeat, \
             heartbeat-modulated, breathing-heartbeat, patient, pulse, slow-breath, wobble"
        );
        let cfg = MotionConfig {
            profile: "nope".into(),
            ..MotionConfig::default()
        };
        let (path, reason) = cfg.validate().unwrap_err();
        assert_eq!(path, "profile");
        assert!(reason.starts_with("unknown profile `nope`; valid names: x, 3d"));
        assert!(
            cfg.build(Some("x"), None).is_err(),
            "an invalid section never builds"
        );
    }

    #[test]
    fn the_same_seed_gives_the_same_motion() {
        let a = MotionConfig::default().build(None, None).unwrap();
        let b = MotionConfig::default().build(None, None).unwrap();
        let c = MotionConfig {
            seed: 2,
            ..MotionConfig::default()
        }
        .build(None, None)
        .unwrap();
        let sample = |p: &Ramped| {
            (0..5000)
                .map(|k| p.pose_at(k as f64 * 0.0173).z)
                .collect::<Vec<_>>()
        };
        assert_eq!(sample(&a), sample(&b));
        assert_ne!(sample(&a), sample(&c));
    }

    #[test]
    fn modulated_heartbeat_shares_the_breathing_cycles() {
        let cfg = MotionConfig::default();
        let both = cfg.build(Some("breathing-heartbeat"), None).unwrap();
        let breathing = cfg.build(Some("breathing"), None).unwrap();
        let heart = cfg.build(Some("heartbeat-modulated"), None).unwrap();
        for k in 0..1000 {
            let t = k as f64 * 0.09;
            let sum = breathing.pose_at(t).z + heart.pose_at(t).z;
            assert!((both.pose_at(t).z - sum).abs() < 1e-15);
        }
    }

    #[test]
    fn bad_values_and_references_name_their_key() {
        let key = |text: &str| parse(text).unwrap().validate().unwrap_err().0;
        assert_eq!(key("[motion]\nramp_s = 0\n"), "ramp_s");
        assert_eq!(
            key("[motion.profiles.a.breathing]\nperiod_spread = 0.9\n"),
            "profiles.a.breathing.period_spread"
        );
        assert_eq!(
            key("[motion.profiles.a.sine]\nz = { amplitude_m = 0.01, frequency_hz = -1 }\n"),
            "profiles.a.sine.z.frequency_hz"
        );
        assert_eq!(
            key("[motion.profiles.a.sum]\nparts = []\n"),
            "profiles.a.sum.parts"
        );
        assert_eq!(
            key("[motion.profiles.a.sum]\nparts = [\"x\", \"missing\"]\n"),
            "profiles.a.sum.parts[1]"
        );
        assert_eq!(
            key("[motion.profiles.h.heartbeat]\nmodulation_depth = 0.2\nmodulated_by = \"x\"\n"),
            "profiles.h.heartbeat.modulated_by"
        );
        assert_eq!(
            key("[motion.profiles.x.sum]\nparts = [\"3d\"]\n"),
            "profiles.x"
        );
        assert_eq!(
            key("[motion.profiles.p.playback]\npath = \" \"\n"),
            "profiles.p.playback.path"
        );
        let cyclic = parse(
            "[motion.profiles.a.sum]\nparts = [\"x\", \"b\"]\n\
             [motion.profiles.b.sum]\nparts = [\"a\"]\n",
        )
        .unwrap();
        assert_eq!(
            cyclic.validate().unwrap_err(),
            (
                "profiles.b.sum.parts[0]".into(),
                "refers back to `a` (a → b → a)".into()
            )
        );
    }

    #[test]
    fn unknown_keys_and_kinds_are_rejected_when_parsing() {
        assert!(
            parse("[motion]\nramp = 2.0\n")
                .unwrap_err()
                .contains("unknown field `ramp`")
        );
        let e = parse("[motion.profiles.a.breathing]\nperod_s = 4.0\n").unwrap_err();
        assert!(e.contains("unknown field `perod_s`"), "{e}");
        let e = parse("[motion.profiles.a.sine]\nx = { amplitude = 0.01, frequency_hz = 1 }\n")
            .unwrap_err();
        assert!(e.contains("unknown field `amplitude`"), "{e}");
        let e = parse("[motion.profiles.a.wave]\n").unwrap_err();
        assert!(e.contains("unknown variant `wave`"), "{e}");
        let e = parse("[motion.profiles.a.breathing]\naxis = \"roll\"\n").unwrap_err();
        assert!(e.contains("unknown variant `roll`"), "{e}");
    }

    #[test]
    fn playback_keys_parse_and_bad_axis_maps_name_their_key() {
        let cfg = parse(
            "[motion.profiles.p.playback]\npath = \"t.txt\"\nformat = \"interact\"\n\
             axes = [\"-y\", \"x\", \"z\"]\norigin = \"first\"\nstart_s = 5.0\n",
        )
        .unwrap();
        cfg.validate().unwrap();
        let ProfileSpec::Playback(p) = &cfg.profiles["p"] else {
            panic!("{:?}", cfg.profiles["p"])
        };
        assert_eq!(p.format, PlaybackFormat::Interact);
        assert_eq!(
            p.axes(),
            [SignedAxis::Y.negated(), SignedAxis::X, SignedAxis::Z]
        );
        assert_eq!(p.origin(), Origin::First);
        assert_eq!(p.start_s, 5.0);
        let key = |text: &str| parse(text).unwrap().validate().unwrap_err().0;
        assert_eq!(
            key("[motion.profiles.p.playback]\npath = \"t\"\naxes = [\"y\", \"x\", \"z\"]\n"),
            "profiles.p.playback.axes"
        );
        let e =
            parse("[motion.profiles.p.playback]\npath = \"t\"\nformat = \"tsv\"\n").unwrap_err();
        assert!(e.contains("unknown variant `tsv`"), "{e}");
        let e = parse("[motion.profiles.p.playback]\npath = \"t\"\naxes = [\"y\", \"q\", \"z\"]\n")
            .unwrap_err();
        assert!(e.contains("`q` is not a recorded axis"), "{e}");
        let mut played = MotionConfig::default();
        played.play(PlaybackSpec::of("rec.txt", PlaybackFormat::Interact));
        assert_eq!(played.profile, "rec.txt");
        assert!(matches!(
            played.resolve("rec.txt"),
            Some(ProfileSpec::Playback(_))
        ));
    }

    #[test]
    fn playback_builds_from_a_file_and_keeps_line_numbers() {
        let dir = std::env::temp_dir();
        let good = dir.join(format!("intersync-motion-good-{}.csv", std::process::id()));
        let bad = dir.join(format!("intersync-motion-bad-{}.csv", std::process::id()));
        std::fs::write(
            &good,
            "t,x,y,z,roll,pitch,yaw\n0,0,0,0,0,0,0\n4,0.01,0,0,0,0,0\n8,0,0,0,0,0,0\n",
        )
        .unwrap();
        std::fs::write(&bad, "t,x,y,z,roll,pitch,yaw\n0,0,0,0,0,0,0\n1,0,0,0,0,0\n").unwrap();
        let cfg = |path: &Path| MotionConfig {
            profile: "rec".into(),
            ramp_s: 1.0,
            profiles: BTreeMap::from([(
                "rec".to_string(),
                ProfileSpec::Playback(PlaybackSpec::of(
                    &path.display().to_string(),
                    PlaybackFormat::Csv,
                )),
            )]),
            ..MotionConfig::default()
        };
        let run = cfg(&good).build(None, None);
        let err = cfg(&bad).build(None, None).unwrap_err().to_string();
        std::fs::remove_file(&good).unwrap();
        std::fs::remove_file(&bad).unwrap();
        let run = run.unwrap();
        assert_eq!(
            run.duration_s(),
            Some(8.0),
            "a playback lasts as long as its recording"
        );
        assert!((run.pose_at(4.0).x - 0.01).abs() < 1e-15);
        assert_eq!(run.pose_at(8.0), Pose::ZERO);
        assert_eq!(
            err,
            format!("{}: line 3: expected 7 fields, found 6", bad.display())
        );
    }

    #[test]
    fn bad_duration_is_rejected() {
        let cfg = MotionConfig::default();
        assert_eq!(
            cfg.build(None, Some(0.0)).unwrap_err(),
            ProfileError::Duration(0.0)
        );
        assert!(matches!(
            cfg.build(None, Some(f64::NAN)),
            Err(ProfileError::Duration(_))
        ));
    }
}
