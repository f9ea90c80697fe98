//! The paper's experiments on the simulated closed loop (`intersync sim`): Table I's
//! cutting, the frequency sweep, the multi-axis table, debridement, and a latency-variability
//! sweep the paper argues from but does not tabulate; cutting and debridement also on a
//! recorded motion (`--motion`), and cutting over a directory of patient traces (`patient`).
//!
//! Owns: how a condition changes the config
//! ([`setup`]), the per-trial seeds ([`seed`]) and offsets into a recording ([`recording`]),
//! running trials on worker threads ([`runner`]), splitting a run into shards and merging
//! them ([`shard`]), and each experiment's tables, JSON and figure (one file each). Their setups
//! are the simulator's `[experiments]` settings ([`crate::sim::experiments_config`]). May not
//! touch the closed loop itself (the simulated runtime, [`crate::session::simulated`]), which
//! it only calls; nothing under `sim` or `session` imports this module.

mod cutting;
mod debridement;
mod frequency_sweep;
mod latency;
mod markdown;
mod multi_axis;
mod patient;
mod plot;
mod recording;
mod report;
mod runner;
mod seed;
mod setup;
pub mod shard;
mod stats;
mod summary;

use std::collections::HashMap;
use std::path::PathBuf;

use thiserror::Error;

pub use crate::sim::experiments_config::ExperimentsConfig;
pub use patient::TracesError;
pub use recording::RecordingError;
pub use report::{Rendered, WriteError, prepare, write};
pub use runner::{Progress, TrialError};

use crate::config::FirmwareConfig;
use crate::motion::PlaybackSpec;
use crate::record::Channels;
use crate::session::TrialResult;
use crate::sim::settings::SimSettings;
use crate::sync::Mode;
use report::RenderError;
use runner::{Condition, TrialId};
use shard::{Shard, ShardTrial};

/// One of the experiments.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Experiment {
    Cutting,
    FrequencySweep,
    MultiAxis,
    Debridement,
    Latency,
    /// Cutting over a directory of patient traces; not part of [`Experiment::ALL`] (it needs
    /// the directory).
    Patient,
}

impl Experiment {
    /// Every experiment of the paper, in its order (what `sim all` runs).
    pub const ALL: [Experiment; 5] = [
        Experiment::Cutting,
        Experiment::FrequencySweep,
        Experiment::MultiAxis,
        Experiment::Debridement,
        Experiment::Latency,
    ];

    /// The command-line name, also the output files' stem.
    pub fn name(self) -> &'static str {
        match self {
            Experiment::Cutting => "cutting",
            Experiment::FrequencySweep => "frequency-sweep",
            Experiment::MultiAxis => "multi-axis",
            Experiment::Debridement => "debridement",
            Experiment::Latency => "latency",
            Experiment::Patient => "patient",
        }
    }

    pub fn from_name(name: &str) -> Option<Experiment> {
        Experiment::ALL
            .into_iter()
            .chain([Experiment::Patient])
            .find(|e| e.name() == name)
    }

    /// Whether it can run on a recording (`--motion`).
    pub fn plays_recordings(self) -> bool {
        matches!(self, Experiment::Cutting | Experiment::Debridement)
    }
}

/// How to run an experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// Trials per condition instead of the configured number.
    pub trials: Option<u32>,
    /// The run seed every trial's seed is derived from.
    pub seed: u64,
    /// Worker threads.
    pub jobs: usize,
    /// Cutting or debridement on this recording instead of the experiment's sine.
    pub recording: Option<PlaybackSpec>,
    /// The traces of `patient`.
    pub traces: Option<PathBuf>,
    /// Record each trial to `DIR/EXPERIMENT-CONDITION-TRIAL.mcap`, with these channels.
    pub record: Option<(PathBuf, Channels)>,
}

/// Which of an experiment's trials a call of [`run`] runs.
#[derive(Debug, Clone, PartialEq)]
pub enum Trials {
    /// Every one; the outputs are rendered.
    All,
    /// Shard K of N (`--shard K/N`): its trials' results come back, not rendered.
    Shard(Shard),
    /// None: each planned trial's result is given (the slices of a sharded run, `sim
    /// merge`), each exactly once; the outputs are rendered as by [`Trials::All`].
    Merged(Vec<ShardTrial>),
}

/// What a call of [`run`] leaves.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// The tables, JSON and figure ([`Trials::All`], [`Trials::Merged`]).
    Rendered(Rendered),
    /// Shard `shard`'s trials, in (condition, trial) order, of `planned` in the whole run.
    Shard {
        shard: Shard,
        planned: usize,
        trials: Vec<ShardTrial>,
    },
}

/// An experiment's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    pub experiment: Experiment,
    pub output: Output,
    /// Trials run (or merged) by this call.
    pub trials: usize,
    /// Their simulated time together, s.
    pub simulated_s: f64,
}

/// Why an experiment could not be completed.
#[derive(Debug, Error)]
pub enum ExperimentError {
    #[error(transparent)]
    Trial(#[from] TrialError),
    #[error("sim {experiment}: {source}")]
    Recording {
        experiment: &'static str,
        #[source]
        source: RecordingError,
    },
    #[error(transparent)]
    Traces(#[from] TracesError),
    #[error("sim {experiment}: {reason}")]
    Options {
        experiment: &'static str,
        reason: &'static str,
    },
    #[error("sim merge {experiment}: condition `{condition}`, trial {trial}: {problem}")]
    Slices {
        experiment: &'static str,
        condition: String,
        trial: u32,
        problem: &'static str,
    },
    #[error("sim {experiment}: {source}")]
    Render {
        experiment: &'static str,
        #[source]
        source: RenderError,
    },
}

impl ExperimentError {
    /// Whether the user's input is at fault: a bad config, recording, traces directory, option
    /// or slice; anything else is the simulator's.
    pub fn is_input(&self) -> bool {
        matches!(
            self,
            ExperimentError::Trial(TrialError::Sim {
                source: crate::session::SimError::Config { .. },
                ..
            }) | ExperimentError::Recording { .. }
                | ExperimentError::Traces(_)
                | ExperimentError::Options { .. }
                | ExperimentError::Slices { .. }
        )
    }
}

/// Plans `experiment` for the box `cfg` simulated by `sim`, runs the trials `trials` says
/// (or takes them as given), and renders its outputs unless it ran a shard.
pub fn run(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    experiment: Experiment,
    options: &Options,
    trials: &Trials,
    progress: &dyn Progress,
) -> Result<Report, ExperimentError> {
    let run = Run {
        experiment,
        cfg,
        sim,
        options,
        trials,
        progress,
    };
    let name = experiment.name();
    let options_error = |reason| ExperimentError::Options {
        experiment: name,
        reason,
    };
    if options.recording.is_some() && !experiment.plays_recordings() {
        return Err(options_error(
            "--motion applies to cutting and debridement only",
        ));
    }
    if options.traces.is_some() && experiment != Experiment::Patient {
        return Err(options_error("--traces DIR applies to patient only"));
    }
    let recording = |trials: u32| -> Result<Option<recording::Recording>, ExperimentError> {
        options
            .recording
            .as_ref()
            .map(|spec| {
                let trials = options.trials.unwrap_or(trials);
                let tail_s = sim.experiments.recording_tail_s;
                recording::Recording::load(cfg, tail_s, spec, name, options.seed, trials).map_err(
                    |source| ExperimentError::Recording {
                        experiment: name,
                        source,
                    },
                )
            })
            .transpose()
    };
    match experiment {
        Experiment::Cutting => match recording(sim.experiments.cutting.trials)? {
            Some(r) => run.execute(|c, s, t| cutting::plan_on(c, s, t, &r), cutting::render),
            None => run.execute(cutting::plan, cutting::render),
        },
        Experiment::FrequencySweep => run.execute(frequency_sweep::plan, frequency_sweep::render),
        Experiment::MultiAxis => run.execute(multi_axis::plan, multi_axis::render),
        Experiment::Debridement => match recording(sim.experiments.debridement.trials)? {
            Some(r) => run.execute(
                |c, s, t| debridement::plan_on(c, s, t, &r),
                debridement::render,
            ),
            None => run.execute(debridement::plan, debridement::render),
        },
        Experiment::Latency => run.execute(latency::plan, latency::render),
        Experiment::Patient => {
            let Some(dir) = options.traces.as_deref() else {
                return Err(options_error(
                    "needs --traces DIR, a directory of patient traces",
                ));
            };
            let trials = options.trials.unwrap_or(sim.experiments.patient.trials);
            let (recordings, skipped) = patient::load(cfg, sim, dir, options.seed, trials)?;
            run.execute(
                |c, s, t| patient::plan(c, s, t, &recordings),
                |conditions, results| patient::render(conditions, results, &skipped),
            )
        }
    }
}

/// One call of [`run`]: what every experiment is run with.
struct Run<'a> {
    experiment: Experiment,
    cfg: &'a FirmwareConfig,
    sim: &'a SimSettings,
    options: &'a Options,
    trials: &'a Trials,
    progress: &'a dyn Progress,
}

impl Run<'_> {
    /// Plans the experiment's conditions under the config (each run the configured number
    /// of trials unless told otherwise), runs or takes their trials, and renders them per
    /// condition (or returns a shard's).
    fn execute<P: Sync>(
        &self,
        plan: impl FnOnce(&FirmwareConfig, &SimSettings, Option<u32>) -> Vec<Condition<P>>,
        render: impl FnOnce(&[Condition<P>], &[Vec<TrialResult>]) -> Result<Rendered, RenderError>,
    ) -> Result<Report, ExperimentError> {
        let name = self.experiment.name();
        let conditions = plan(self.cfg, self.sim, self.options.trials);
        let every = runner::every_trial(&conditions);
        let results = match self.trials {
            Trials::All => self.run_trials(&conditions, &every)?,
            Trials::Merged(given) => self.given(&conditions, &every, given)?,
            Trials::Shard(shard) => {
                let work: Vec<TrialId> = (every.iter().enumerate())
                    .filter(|(i, _)| shard.takes(*i))
                    .map(|(_, id)| *id)
                    .collect();
                let results = self.run_trials(&conditions, &work)?;
                let simulated_s = results.iter().fold(0.0, |s, r| s + r.time_s);
                let trials: Vec<ShardTrial> = work
                    .iter()
                    .zip(results)
                    .map(|(&(c, trial), result)| ShardTrial {
                        condition: conditions[c].key.clone(),
                        trial,
                        result,
                    })
                    .collect();
                return Ok(Report {
                    experiment: self.experiment,
                    trials: trials.len(),
                    simulated_s,
                    output: Output::Shard {
                        shard: *shard,
                        planned: every.len(),
                        trials,
                    },
                });
            }
        };
        let simulated_s = results.iter().fold(0.0, |s, r| s + r.time_s);
        let trials = results.len();
        let mut per_condition: Vec<Vec<TrialResult>> = conditions
            .iter()
            .map(|c| Vec::with_capacity(c.trials as usize))
            .collect();
        for (&(c, _), r) in every.iter().zip(results) {
            per_condition[c].push(r);
        }
        let rendered =
            render(&conditions, &per_condition).map_err(|source| ExperimentError::Render {
                experiment: name,
                source,
            })?;
        Ok(Report {
            experiment: self.experiment,
            output: Output::Rendered(rendered),
            trials,
            simulated_s,
        })
    }

    /// Runs the trials `work` of `conditions`; their results in that order.
    fn run_trials<P: Sync>(
        &self,
        conditions: &[Condition<P>],
        work: &[TrialId],
    ) -> Result<Vec<TrialResult>, ExperimentError> {
        Ok(runner::run_all(
            self.experiment.name(),
            conditions,
            work,
            self.options.seed,
            self.sim.experiments.time_limit_s,
            self.options.jobs,
            self.progress,
            self.options.record.as_ref().map(|(d, c)| (d.as_path(), *c)),
        )?)
    }

    /// The results of the trials `every` of `conditions` from `given`, which must hold each
    /// of them once and nothing else.
    fn given<P>(
        &self,
        conditions: &[Condition<P>],
        every: &[TrialId],
        given: &[ShardTrial],
    ) -> Result<Vec<TrialResult>, ExperimentError> {
        let problem = |condition: &str, trial, problem| ExperimentError::Slices {
            experiment: self.experiment.name(),
            condition: condition.to_string(),
            trial,
            problem,
        };
        let mut by_id: HashMap<(&str, u32), &TrialResult> = HashMap::with_capacity(given.len());
        for t in given {
            if by_id.insert((&t.condition, t.trial), &t.result).is_some() {
                return Err(problem(&t.condition, t.trial, "given twice"));
            }
        }
        let results = every
            .iter()
            .map(|&(c, trial)| {
                let key = conditions[c].key.as_str();
                by_id
                    .remove(&(key, trial))
                    .cloned()
                    .ok_or_else(|| problem(key, trial, "missing from the slices"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        // Name order, so that the error does not depend on the hash.
        if let Some(&(condition, trial)) = by_id.keys().min() {
            return Err(problem(condition, trial, "not a trial of this run's plan"));
        }
        Ok(results)
    }
}

/// A mode's name in keys and JSON (as `[sync] mode` spells it).
fn mode_key(mode: Mode) -> &'static str {
    match mode {
        Mode::None => "none",
        Mode::Full => "full",
        Mode::Intermittent => "intermittent",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for e in Experiment::ALL {
            assert_eq!(Experiment::from_name(e.name()), Some(e));
        }
        assert_eq!(Experiment::from_name("patient"), Some(Experiment::Patient));
        assert!(!Experiment::ALL.contains(&Experiment::Patient));
        assert_eq!(Experiment::from_name("all"), None);
        for m in [Mode::None, Mode::Full, Mode::Intermittent] {
            assert_eq!(
                serde_json::to_value(m).unwrap(),
                serde_json::Value::from(mode_key(m))
            );
        }
    }

    #[test]
    fn options_and_slices_are_the_users_input_a_panicked_worker_is_not() {
        let options = ExperimentError::Options {
            experiment: "cutting",
            reason: "--motion applies to cutting and debridement only",
        };
        let slices = ExperimentError::Slices {
            experiment: "cutting",
            condition: "full".into(),
            trial: 1,
            problem: "is missing",
        };
        let panicked = ExperimentError::Trial(TrialError::Panicked {
            experiment: "cutting".into(),
        });
        assert!(options.is_input() && slices.is_input());
        assert!(!panicked.is_input());
    }
}
