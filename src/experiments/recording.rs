//! Trials on a recorded motion (`sim cutting --motion`, `sim patient`): the recording is
//! loaded and checked against the platform once, and each trial plays it from its own seeded
//! offset, at least `[experiments] recording_tail_s` before its end, stopping when the
//! recording ends.
//!
//! The offset of trial k comes from (run seed, experiment, recording, k) alone, so the three
//! controllers of trial k see the same stretch of the recording (a paired comparison) and
//! the output does not depend on `--jobs`.

use thiserror::Error;

use super::runner::Condition;
use super::seed::trial_seed;
use crate::config::FirmwareConfig;
use crate::motion::{Playback, PlaybackSpec, Profile, ProfileError, validate};

/// Resolution of the check of a recording against the platform, s: 40 checks in each 0.2 s
/// step of the patient traces, between which the interpolant is one cubic (`intersync
/// platform` checks every 1 ms, five times the work, which for a 1600 s trace is seconds).
const CHECK_STEP_S: f64 = 5e-3;

/// A recording that cannot be played in an experiment.
#[derive(Debug, Error)]
pub enum RecordingError {
    /// Unreadable, malformed, or beyond the platform's workspace or velocity limits.
    #[error("{}", named(file, source))]
    Motion {
        file: String,
        #[source]
        source: ProfileError,
    },
    #[error("{file}: {length_s:.1} s long; trials need at least {tail_s} s of it")]
    TooShort {
        file: String,
        length_s: f64,
        tail_s: f64,
    },
}

/// `source`, prefixed with `file` unless it names the file already (a read error does).
fn named(file: &str, source: &ProfileError) -> String {
    match source {
        ProfileError::Playback { .. } | ProfileError::PlaybackFile { .. } => source.to_string(),
        _ => format!("{file}: {source}"),
    }
}

/// A checked recording and the offset of each trial into it.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The playback, from its start.
    pub spec: PlaybackSpec,
    /// Its name in tables (the file name).
    pub name: String,
    /// From its first row to its last, s.
    pub length_s: f64,
    /// Seconds into the recording that trial k (1-based) starts at: `offsets_s[k − 1]`.
    pub offsets_s: Vec<f64>,
}

impl Recording {
    /// Loads `spec` (its `start_s` ignored), checks the whole of it, ramps included, against
    /// `cfg`'s platform, and draws `trials` offsets for `experiment` under `run_seed`, each
    /// at least `tail_s` (the simulator's `experiments.recording_tail_s`) before its end.
    pub fn load(
        cfg: &FirmwareConfig,
        tail_s: f64,
        spec: &PlaybackSpec,
        experiment: &str,
        run_seed: u64,
        trials: u32,
    ) -> Result<Recording, RecordingError> {
        let spec = PlaybackSpec {
            start_s: 0.0,
            ..spec.clone()
        };
        let file = spec.path.clone();
        let motion = |source| RecordingError::Motion {
            file: file.clone(),
            source,
        };
        spec.validate()
            .map_err(|(key, reason)| motion(ProfileError::Invalid { path: key, reason }))?;
        let length_s = Playback::from_spec(&spec).map_err(motion)?.recording_s();
        let mut played = cfg.motion.clone();
        played.play(spec.clone());
        let profile = played.build(None, None).map_err(motion)?;
        let duration = profile.duration_s().unwrap_or(length_s);
        validate(&profile, &cfg.platform, &cfg.limits, duration, CHECK_STEP_S).map_err(motion)?;
        if length_s < tail_s {
            return Err(RecordingError::TooShort {
                file,
                length_s,
                tail_s,
            });
        }
        let name = std::path::Path::new(&spec.path)
            .file_name()
            .map_or(spec.path.clone(), |n| n.to_string_lossy().into_owned());
        let offsets_s = (1..=trials)
            .map(|k| {
                let seed = trial_seed(run_seed, experiment, &format!("offset:{name}"), k);
                // 53 random bits → [0, 1).
                let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
                u * (length_s - tail_s)
            })
            .collect();
        Ok(Recording {
            spec,
            name,
            length_s,
            offsets_s,
        })
    }

    /// Whether trial `trial` stopping at `time_s` was the recording's end, not the
    /// experiment's time limit `time_limit_s`.
    pub fn ended(&self, trial: u32, time_s: f64, time_limit_s: f64) -> bool {
        let left = self.length_s - self.offset_s(trial);
        left < time_limit_s && time_s >= left - 1e-6
    }

    /// `cfg` playing the recording from trial `trial`'s offset, and how long that trial may
    /// run: `time_limit_s`, or less if the recording ends first.
    pub fn trial(
        &self,
        cfg: &FirmwareConfig,
        trial: u32,
        time_limit_s: f64,
    ) -> (FirmwareConfig, f64) {
        let start_s = self.offset_s(trial);
        let mut cfg = cfg.clone();
        cfg.motion.play(PlaybackSpec {
            start_s,
            ..self.spec.clone()
        });
        (cfg, time_limit_s.min(self.length_s - start_s))
    }

    /// The offset of trial `trial` (1-based), s.
    pub fn offset_s(&self, trial: u32) -> f64 {
        let index = (trial as usize).saturating_sub(1);
        self.offsets_s.get(index).copied().unwrap_or(0.0)
    }
}

/// `conditions`, each with `cfg` playing `recording` and trials starting at its offsets.
pub fn on_recording<P>(
    mut conditions: Vec<Condition<P>>,
    recording: &Recording,
) -> Vec<Condition<P>> {
    for c in &mut conditions {
        c.cfg.motion.play(recording.spec.clone());
        c.recording = Some(recording.clone());
    }
    conditions
}

/// How a table names the motion it ran under a recording.
pub fn describe(r: &Recording) -> String {
    format!(
        "recording `{}` ({:.0} s; each trial from a seeded offset, {})",
        r.name,
        r.length_s,
        offsets_text(r)
    )
}

/// "offsets 12.3, 45.6 s".
fn offsets_text(r: &Recording) -> String {
    let list: Vec<String> = r.offsets_s.iter().map(|o| format!("{o:.1}")).collect();
    format!("offsets {} s", list.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::PlaybackFormat;

    const LIVER: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/patient-motion/lark-mean-motion-2-111.txt"
    );

    /// The embedded settings' tail.
    const TAIL_S: f64 = 120.0;

    fn liver(cfg: &FirmwareConfig, seed: u64, trials: u32) -> Recording {
        let spec = PlaybackSpec::of(LIVER, PlaybackFormat::Interact);
        Recording::load(cfg, TAIL_S, &spec, "cutting", seed, trials).unwrap()
    }

    #[test]
    fn offsets_are_seeded_and_leave_the_tail() {
        let cfg = FirmwareConfig::embedded_default().unwrap();
        let r = liver(&cfg, 1, 20);
        assert_eq!(r.name, "lark-mean-motion-2-111.txt");
        assert!((r.length_s - 313.8).abs() < 1e-9, "{}", r.length_s);
        let tail = TAIL_S;
        assert!(
            r.offsets_s
                .iter()
                .all(|o| (0.0..=r.length_s - tail).contains(o))
        );
        let spread = r.offsets_s.iter().fold(0.0f64, |m, o| m.max(*o))
            - r.offsets_s.iter().fold(f64::INFINITY, |m, o| m.min(*o));
        assert!(spread > 0.5 * (r.length_s - tail), "spread {spread}");
        assert_eq!(liver(&cfg, 1, 20), r);
        assert_ne!(liver(&cfg, 2, 20).offsets_s, r.offsets_s);
        // The first offsets do not depend on how many trials there are.
        assert_eq!(liver(&cfg, 1, 3).offsets_s, r.offsets_s[..3]);
    }

    #[test]
    fn a_trial_plays_from_its_offset_until_the_recording_ends() {
        let cfg = FirmwareConfig::embedded_default().unwrap();
        let r = liver(&cfg, 1, 3);
        let (trial_cfg, limit) = r.trial(&cfg, 2, 1e4);
        let Some(crate::motion::ProfileSpec::Playback(p)) =
            trial_cfg.motion.resolve(&trial_cfg.motion.profile)
        else {
            panic!("{:?}", trial_cfg.motion.profile)
        };
        assert_eq!(p.start_s, r.offset_s(2));
        assert!((limit - (r.length_s - r.offset_s(2))).abs() < 1e-9);
        assert_eq!(r.trial(&cfg, 2, 30.0).1, 30.0);
        assert!(r.ended(2, limit, 1e4));
        assert!(!r.ended(2, limit - 1.0, 1e4));
        assert!(
            !r.ended(2, limit, limit),
            "the experiment's own limit came first"
        );
    }

    #[test]
    fn a_short_recording_and_a_bad_one_are_named() {
        let cfg = FirmwareConfig::embedded_default().unwrap();
        let spec = PlaybackSpec::of(LIVER, PlaybackFormat::Interact);
        let err = Recording::load(&cfg, 400.0, &spec, "cutting", 1, 1).unwrap_err();
        assert!(
            err.to_string().ends_with(
                "lark-mean-motion-2-111.txt: 313.8 s long; trials need at least 400 s of it"
            ),
            "{err}"
        );
        let csv = PlaybackSpec::of(LIVER, PlaybackFormat::Csv);
        let err = Recording::load(&cfg, TAIL_S, &csv, "cutting", 1, 1).unwrap_err();
        assert!(matches!(err, RecordingError::Motion { .. }), "{err}");
        assert_eq!(
            err.to_string(),
            format!(
                "{LIVER}: line 1: expected header `t,x,y,z,roll,pitch,yaw`, found `0 0 0 0 0 -0 -0`"
            )
        );
    }
}
