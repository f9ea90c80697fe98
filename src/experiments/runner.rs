//! Runs an experiment's trials (all, or a shard's) on worker threads: each worker takes the
//! next trial from a shared atomic index until none is left, and the results are put back in
//! (condition, trial) order, so the outcome for a seed does not depend on the number of
//! workers.
//!
//! A trial that fails stops the workers from taking new ones; the failure reported is the
//! first in (condition, trial) order among those that failed.

use std::borrow::Cow;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use thiserror::Error;

use super::mode_key;
use super::recording::{Recording, describe, on_recording};
use super::seed::trial_seed;
use super::setup::{lateral, with_motion};
use super::stats::round3;
use crate::config::FirmwareConfig;
use crate::record::Channels;
use crate::session::{SimError, Task, TrialResult, TrialSpec, run_trial_recorded};
use crate::sim::settings::SimSettings;
use crate::sync::Mode;

/// One setting of an experiment, run `trials` times.
#[derive(Debug, Clone)]
pub struct Condition<P> {
    /// Stable name, part of every trial's seed and of error messages (`"full"`, `"0.25hz"`).
    pub key: String,
    /// What the experiment varies here (a frequency, a spread, a motion), for its report.
    pub param: P,
    /// The config with this condition's motion applied.
    pub cfg: FirmwareConfig,
    /// The simulator's settings with this condition's arm applied.
    pub sim: SimSettings,
    pub task: Task,
    pub mode: Mode,
    pub trials: u32,
    /// When the platform plays a recording: each trial starts at its own offset into it.
    pub recording: Option<Recording>,
}

impl<P> Condition<P> {
    /// A cutting condition of `mode` on `cfg` and `sim` as given (not on a recording).
    pub fn cutting(
        key: String,
        param: P,
        cfg: FirmwareConfig,
        sim: SimSettings,
        mode: Mode,
        trials: u32,
    ) -> Self {
        Condition {
            key,
            param,
            cfg,
            sim,
            task: Task::Cutting,
            mode,
            trials,
            recording: None,
        }
    }

    /// On a recording: seconds into it trial `index` (0-based) starts at, rounded for the
    /// reports.
    pub fn offset_s(&self, index: usize) -> Option<f64> {
        self.recording
            .as_ref()
            .map(|rec| round3(rec.offset_s(index as u32 + 1)))
    }

    /// How a table names the motion: the recording, or `sine` (the experiment's own).
    pub fn motion_text(&self, sine: impl FnOnce() -> String) -> String {
        self.recording.as_ref().map_or_else(sine, describe)
    }
}

/// The motion a per-controller experiment (cutting, debridement) runs under.
#[derive(Debug, Clone, Copy)]
pub enum Moving<'a> {
    /// Its sine along x: amplitude, m, and frequency, Hz.
    Lateral(f64, f64),
    /// A recording (`--motion`).
    Recording(&'a Recording),
}

impl Condition<()> {
    /// One condition per controller in `modes`, as [`Condition::per_mode`], under `motion`.
    pub fn per_mode_moving(
        cfg: &FirmwareConfig,
        sim: &SimSettings,
        modes: &[Mode],
        task: Task,
        trials: u32,
        motion: Moving,
    ) -> Vec<Self> {
        match motion {
            Moving::Lateral(amplitude_m, frequency_hz) => Condition::per_mode(
                &with_motion(cfg, lateral(amplitude_m, frequency_hz)),
                sim,
                modes,
                task,
                trials,
            ),
            Moving::Recording(r) => {
                on_recording(Condition::per_mode(cfg, sim, modes, task, trials), r)
            }
        }
    }

    /// One condition per controller in `modes`, each keyed by its mode, all under `cfg` and
    /// `sim`.
    pub fn per_mode(
        cfg: &FirmwareConfig,
        sim: &SimSettings,
        modes: &[Mode],
        task: Task,
        trials: u32,
    ) -> Vec<Self> {
        modes
            .iter()
            .map(|&mode| Condition {
                key: mode_key(mode).to_string(),
                param: (),
                cfg: cfg.clone(),
                sim: sim.clone(),
                task,
                mode,
                trials,
                recording: None,
            })
            .collect()
    }
}

/// Told as the trials progress (a progress bar, or nothing).
pub trait Progress: Sync {
    /// Before the first trial: how many there are.
    fn planned(&self, trials: usize);
    /// After each trial.
    fn trial_done(&self);
}

/// Told nothing (a merge runs no trial).
impl Progress for () {
    fn planned(&self, _: usize) {}

    fn trial_done(&self) {}
}

/// A trial that could not be run.
#[derive(Debug, Error)]
pub enum TrialError {
    #[error("sim {experiment}: condition `{condition}`, trial {trial}: {source}")]
    Sim {
        experiment: String,
        condition: String,
        trial: u32,
        #[source]
        source: SimError,
    },
    #[error("sim {experiment}: a worker thread panicked")]
    Panicked { experiment: String },
}

/// A trial of an experiment: (index of its condition, 1-based trial within it).
pub type TrialId = (usize, u32);

/// Every trial of `conditions`, in (condition, trial) order.
pub fn every_trial<P>(conditions: &[Condition<P>]) -> Vec<TrialId> {
    conditions
        .iter()
        .enumerate()
        .flat_map(|(c, cond)| (1..=cond.trials).map(move |t| (c, t)))
        .collect()
}

/// Runs the trials `work` of `conditions` on `jobs` threads (at least one), each recorded
/// into `record` when given; returns their results in the order of `work`.
#[allow(clippy::too_many_arguments)]
pub fn run_all<P: Sync>(
    experiment: &str,
    conditions: &[Condition<P>],
    work: &[TrialId],
    run_seed: u64,
    time_limit_s: f64,
    jobs: usize,
    progress: &dyn Progress,
    record: Option<(&Path, Channels)>,
) -> Result<Vec<TrialResult>, TrialError> {
    progress.planned(work.len());
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let worker = || {
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= work.len() || failed.load(Ordering::Relaxed) {
                return done;
            }
            let (c, trial) = work[i];
            let cond = &conditions[c];
            let (cfg, time_limit_s) = match &cond.recording {
                Some(r) => {
                    let (cfg, limit) = r.trial(&cond.cfg, trial, time_limit_s);
                    (Cow::Owned(cfg), limit)
                }
                None => (Cow::Borrowed(&cond.cfg), time_limit_s),
            };
            let spec = TrialSpec {
                task: cond.task,
                mode: cond.mode,
                seed: trial_seed(run_seed, experiment, &cond.key, trial),
                time_limit_s,
            };
            let file = record.map(|(dir, channels)| {
                let name = format!("{experiment}-{}-{trial}.mcap", cond.key);
                (dir.join(name), channels)
            });
            let (path, channels) = file.map_or((None, Channels::All), |(p, c)| (Some(p), c));
            let result = run_trial_recorded(&cfg, &cond.sim, &spec, path.as_deref(), channels)
                .map(|(r, _)| r);
            if result.is_err() {
                failed.store(true, Ordering::Relaxed);
            }
            progress.trial_done();
            done.push((i, result));
        }
    };
    let mut finished = std::thread::scope(|s| {
        let handles: Vec<_> = (0..jobs.clamp(1, work.len().max(1)))
            .map(|_| s.spawn(worker))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join())
            .collect::<Result<Vec<_>, _>>()
    })
    .map_err(|_| TrialError::Panicked {
        experiment: experiment.to_string(),
    })?
    .into_iter()
    .flatten()
    .collect::<Vec<_>>();
    finished.sort_by_key(|(i, _)| *i);
    finished
        .into_iter()
        .map(|(i, result)| {
            let (c, trial) = work[i];
            result.map_err(|source| TrialError::Sim {
                experiment: experiment.to_string(),
                condition: conditions[c].key.clone(),
                trial,
                source,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{LinearSine, ProfileSpec, SineSpec};

    #[derive(Default)]
    struct Count(AtomicUsize, AtomicUsize);

    impl Progress for Count {
        fn planned(&self, trials: usize) {
            self.0.store(trials, Ordering::Relaxed);
        }

        fn trial_done(&self) {
            self.1.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn condition(key: &str, cfg: FirmwareConfig, trials: u32) -> Condition<()> {
        Condition {
            key: key.into(),
            param: (),
            sim: SimSettings::embedded(&cfg).unwrap(),
            cfg,
            task: Task::Cutting,
            mode: Mode::Intermittent,
            trials,
            recording: None,
        }
    }

    #[test]
    fn a_failed_trial_is_named_by_experiment_condition_and_trial() {
        let good = FirmwareConfig::embedded_default().unwrap();
        // A motion the config loader would refuse, so the trial itself fails.
        let mut bad = good.clone();
        bad.motion.profiles.insert(
            "broken".into(),
            ProfileSpec::Sine(SineSpec {
                x: Some(LinearSine {
                    amplitude_m: -1.0,
                    frequency_hz: 0.2,
                    phase_rad: 0.0,
                }),
                ..SineSpec::default()
            }),
        );
        bad.motion.profile = "broken".into();
        let conditions = [condition("good", good, 1), condition("bad", bad, 2)];
        let progress = Count::default();
        let work = every_trial(&conditions);
        assert_eq!(work, [(0, 1), (1, 1), (1, 2)]);
        let err = run_all("cutting", &conditions, &work, 1, 60.0, 2, &progress, None).unwrap_err();
        let TrialError::Sim {
            condition, trial, ..
        } = &err
        else {
            panic!("{err}")
        };
        assert_eq!((condition.as_str(), *trial), ("bad", 1), "{err}");
        let text = err.to_string();
        assert!(
            text.starts_with("sim cutting: condition `bad`, trial 1: "),
            "{text}"
        );
        assert!(text.contains("motion.profiles.broken"), "{text}");
        assert_eq!(progress.0.load(Ordering::Relaxed), 3);
    }
}
