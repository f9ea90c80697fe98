//! Sweeps split over a batch engine (`sim EXPERIMENT --shard K/N`, `sim merge`): which
//! trials shard K of N runs, the partial result it leaves (`EXPERIMENT.shard-K-of-N.json`),
//! and putting the slices of a run back together, refusing any that are missing, repeated
//! or from another run.
//!
//! A shard takes every N-th trial of the experiment's (condition, trial) order, starting at
//! the K-th, so each shard gets a share of every condition. A trial's seed comes from its
//! identity (run seed, experiment, condition, trial; see [`super::seed`]), never from its
//! shard, so a merged run is the single run, trial for trial.
//!
//! Also what a sharded run is made of on either side: the configs as written
//! ([`RunConfigs`]), the identity a slice carries ([`RunIdentity::new`]), and the merge that
//! renders the slices as the single run renders its trials ([`gather`], [`merge`]).

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::{Experiment, ExperimentError, Options, Output, Rendered, Trials};
use crate::config::{ConfigError, DEFAULT_NAME, DEFAULT_TOML, FirmwareConfig};
use crate::motion::PlaybackSpec;
use crate::session::TrialResult;
use crate::sim::settings::{SIM_NAME, SIM_TOML, SimSettings};

/// What a partial result's `format` field says.
const FORMAT: &str = "intersync-sim-shard/1";

/// Shard `index` (1-based) of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl Shard {
    /// Whether the trial at `position` (0-based, in (condition, trial) order) is this
    /// shard's.
    pub fn takes(self, position: usize) -> bool {
        position % self.count as usize == (self.index - 1) as usize
    }

    /// `EXPERIMENT.shard-K-of-N.json`.
    pub fn file_name(self, experiment: &str) -> String {
        format!("{experiment}.shard-{}-of-{}.json", self.index, self.count)
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = String;

    /// `K/N` with 1 ≤ K ≤ N.
    fn from_str(text: &str) -> Result<Shard, String> {
        let (k, n) = text
            .split_once('/')
            .ok_or_else(|| format!("`{text}` is not K/N (e.g. 2/8)"))?;
        let number = |part: &str, what: &str| {
            part.trim()
                .parse::<u32>()
                .map_err(|e| format!("`{text}`: {what} `{part}` is not a whole number: {e}"))
        };
        let (index, count) = (number(k, "K")?, number(n, "N")?);
        if count == 0 {
            return Err(format!("`{text}`: N must be at least 1"));
        }
        if index == 0 || index > count {
            return Err(format!("`{text}`: K must be from 1 to N ({count})"));
        }
        Ok(Shard { index, count })
    }
}

/// One trial's result, named by its identity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardTrial {
    /// The condition's key (`"full"`, `"0.25hz"`, `"TRACE:intermittent"`).
    pub condition: String,
    /// 1-based within the condition.
    pub trial: u32,
    pub result: TrialResult,
}

/// A config a run used (the firmware's or the simulator's settings), as written, so that the
/// merge plans the same trials.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfigText {
    /// Where it came from (a path, or the embedded default's name).
    pub source: String,
    pub text: String,
}

impl ConfigText {
    /// The file at `path` as written, or the embedded `(name, text)`.
    pub fn read(
        path: Option<&Path>,
        (name, text): (&str, &str),
    ) -> Result<ConfigText, ConfigError> {
        Ok(match path {
            Some(p) => ConfigText {
                source: p.display().to_string(),
                text: std::fs::read_to_string(p).map_err(|e| ConfigError::Io {
                    file: p.display().to_string(),
                    reason: e.to_string(),
                })?,
            },
            None => ConfigText {
                source: name.to_string(),
                text: text.to_string(),
            },
        })
    }
}

/// The firmware config and the simulator's settings of a run, as written (what a slice
/// carries) and validated (what the trials run on).
#[derive(Debug, Clone)]
pub struct RunConfigs {
    pub config: ConfigText,
    pub cfg: FirmwareConfig,
    pub sim_config: ConfigText,
    pub sim: SimSettings,
}

impl RunConfigs {
    /// The firmware config at `path` (or the embedded default) and the simulator's settings
    /// at `sim_path` (or the embedded ones).
    pub fn load(path: Option<&Path>, sim_path: Option<&Path>) -> Result<RunConfigs, ConfigError> {
        let config = ConfigText::read(path, (DEFAULT_NAME, DEFAULT_TOML))?;
        let sim_config = ConfigText::read(sim_path, (SIM_NAME, SIM_TOML))?;
        RunConfigs::parse(config, sim_config)
    }

    /// `config` and `sim_config` validated.
    fn parse(config: ConfigText, sim_config: ConfigText) -> Result<RunConfigs, ConfigError> {
        let cfg = FirmwareConfig::parse(&config.source, &config.text)?;
        let sim = SimSettings::parse(&sim_config.source, &sim_config.text, &cfg)?;
        Ok(RunConfigs {
            config,
            cfg,
            sim_config,
            sim,
        })
    }
}

/// Everything that decides an experiment's trials: slices fit together only if these are
/// equal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunIdentity {
    pub experiment: String,
    /// The `intersync` version that ran it.
    pub version: String,
    pub seed: u64,
    /// `--trials`, if given.
    pub trials: Option<u32>,
    pub config: ConfigText,
    /// The simulator's settings (`--sim-config`, or the embedded ones).
    pub sim_config: ConfigText,
    /// `--motion` (cutting, debridement).
    pub motion: Option<PlaybackSpec>,
    /// `--traces` (patient).
    pub traces: Option<String>,
}

impl RunIdentity {
    /// `experiment` run by this `intersync` with `options` on `configs`.
    pub fn new(experiment: Experiment, options: &Options, configs: &RunConfigs) -> RunIdentity {
        RunIdentity {
            experiment: experiment.name().to_string(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            seed: options.seed,
            trials: options.trials,
            config: configs.config.clone(),
            sim_config: configs.sim_config.clone(),
            motion: options.recording.clone(),
            traces: options.traces.as_ref().map(|d| d.display().to_string()),
        }
    }
}

/// `EXPERIMENT.shard-K-of-N.json`: shard K's trials of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardFile {
    pub format: String,
    pub run: RunIdentity,
    pub shard: Shard,
    /// Trials of the whole run, all shards together.
    pub planned: usize,
    /// This shard's, in (condition, trial) order.
    pub trials: Vec<ShardTrial>,
}

impl ShardFile {
    pub fn new(run: RunIdentity, shard: Shard, planned: usize, trials: Vec<ShardTrial>) -> Self {
        ShardFile {
            format: FORMAT.to_string(),
            run,
            shard,
            planned,
            trials,
        }
    }
}

/// Why slices cannot be merged.
#[derive(Debug, Error)]
pub enum MergeError {
    #[error("sim merge: {path}: {reason}")]
    Unreadable { path: String, reason: String },
    #[error("sim merge: no shard results (*.shard-K-of-N.json) in {dirs}")]
    Empty { dirs: String },
    #[error("sim merge {experiment}: shard {shard} is missing (have {have})")]
    Missing {
        experiment: String,
        shard: Shard,
        have: String,
    },
    #[error("sim merge {experiment}: shard {shard} is given twice: {first} and {second}")]
    Duplicate {
        experiment: String,
        shard: Shard,
        first: String,
        second: String,
    },
    #[error("sim merge {experiment}: {path} is from another run than {first}: its {field} differs")]
    Mismatch {
        experiment: String,
        path: String,
        first: String,
        field: &'static str,
    },
    #[error("sim merge: unknown experiment `{0}` in the slices")]
    Unknown(String),
    #[error("sim merge {experiment}: the slices were made by intersync {made}, this is {this}")]
    Version {
        experiment: String,
        made: String,
        this: &'static str,
    },
}

/// Why a run's slices could not be rendered.
#[derive(Debug, Error)]
pub enum MergeRunError {
    /// The slices do not make a run this program can merge.
    #[error(transparent)]
    Slices(#[from] MergeError),
    /// The configs the slices carry.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Boxed: an experiment's error is large beside the others.
    #[error(transparent)]
    Experiment(Box<ExperimentError>),
    #[error("sim merge {0}: the merge rendered no output")]
    NotRendered(String),
}

impl From<ExperimentError> for MergeRunError {
    fn from(e: ExperimentError) -> MergeRunError {
        MergeRunError::Experiment(Box::new(e))
    }
}

/// One experiment's run merged from its slices.
#[derive(Debug, Clone, PartialEq)]
pub struct Merged {
    pub experiment: Experiment,
    pub rendered: Rendered,
    /// Trials merged, and the shards they came from.
    pub trials: usize,
    pub shards: u32,
    /// The trials' simulated time together, s.
    pub simulated_s: f64,
}

/// The slices in `dirs`, per experiment, checked to fit together, in the order `sim all`
/// runs the experiments (patient last).
pub fn gather(dirs: &[PathBuf]) -> Result<Vec<Slices>, MergeError> {
    let mut runs = assemble(read(dirs)?)?;
    let order = |name: &str| {
        Experiment::ALL
            .iter()
            .chain(&[Experiment::Patient])
            .position(|e| e.name() == name)
    };
    runs.sort_by_key(|r| order(&r.run.experiment));
    Ok(runs)
}

/// Renders `slices` as the single run renders its trials, on the configs they carry, after
/// checking they are of an experiment this version knows and made by it.
pub fn merge(slices: Slices) -> Result<Merged, MergeRunError> {
    let run = &slices.run;
    let experiment = Experiment::from_name(&run.experiment)
        .ok_or_else(|| MergeError::Unknown(run.experiment.clone()))?;
    let this = env!("CARGO_PKG_VERSION");
    if run.version != this {
        return Err(MergeError::Version {
            experiment: run.experiment.clone(),
            made: run.version.clone(),
            this,
        }
        .into());
    }
    let configs = RunConfigs::parse(run.config.clone(), run.sim_config.clone())?;
    let options = Options {
        trials: run.trials,
        seed: run.seed,
        jobs: 1,
        recording: run.motion.clone(),
        traces: run.traces.as_ref().map(PathBuf::from),
        record: None,
    };
    let report = super::run(
        &configs.cfg,
        &configs.sim,
        experiment,
        &options,
        &Trials::Merged(slices.trials),
        &(),
    )?;
    let Output::Rendered(rendered) = report.output else {
        return Err(MergeRunError::NotRendered(run.experiment.clone()));
    };
    Ok(Merged {
        experiment,
        rendered,
        trials: report.trials,
        shards: slices.count,
        simulated_s: report.simulated_s,
    })
}

/// The slices of one experiment's run, checked to fit together.
#[derive(Debug, Clone, PartialEq)]
pub struct Slices {
    pub run: RunIdentity,
    /// N.
    pub count: u32,
    /// Every shard's trials.
    pub trials: Vec<ShardTrial>,
}

/// Writes `file` into `dir`; returns its path.
pub fn write(dir: &Path, file: &ShardFile) -> Result<PathBuf, super::WriteError> {
    let path = dir.join(file.shard.file_name(&file.run.experiment));
    let text = super::report::json(file).map_err(|e| super::WriteError {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    std::fs::write(&path, text).map_err(|e| super::WriteError {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    Ok(path)
}

/// Whether a file name looks like a partial result (`NAME.shard-K-of-N.json`).
fn is_shard_file(name: &str) -> bool {
    name.strip_suffix(".json")
        .and_then(|stem| stem.rsplit_once(".shard-"))
        .and_then(|(_, kn)| kn.split_once("-of-"))
        .is_some_and(|(k, n)| k.parse::<u32>().is_ok() && n.parse::<u32>().is_ok())
}

/// Reads every partial result in `dirs` (sorted by path).
pub fn read(dirs: &[PathBuf]) -> Result<Vec<(PathBuf, ShardFile)>, MergeError> {
    let unreadable = |path: &Path, reason: String| MergeError::Unreadable {
        path: path.display().to_string(),
        reason,
    };
    let mut paths = Vec::new();
    for dir in dirs {
        let entries =
            std::fs::read_dir(dir).map_err(|e| unreadable(dir, format!("cannot read: {e}")))?;
        for entry in entries {
            let path = entry
                .map_err(|e| unreadable(dir, format!("cannot read: {e}")))?
                .path();
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
            if path.is_file() && name.as_deref().is_some_and(is_shard_file) {
                paths.push(path);
            }
        }
    }
    paths.sort();
    if paths.is_empty() {
        let dirs: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
        return Err(MergeError::Empty {
            dirs: dirs.join(", "),
        });
    }
    paths
        .into_iter()
        .map(|path| {
            let text = std::fs::read_to_string(&path)
                .map_err(|e| unreadable(&path, format!("cannot read: {e}")))?;
            let file: ShardFile = serde_json::from_str(&text)
                .map_err(|e| unreadable(&path, format!("not a shard result: {e}")))?;
            if file.format != FORMAT {
                return Err(unreadable(
                    &path,
                    format!("format `{}`, expected `{FORMAT}`", file.format),
                ));
            }
            Ok((path, file))
        })
        .collect()
}

/// The field in which two runs differ first, if any.
fn differing_field(a: &RunIdentity, b: &RunIdentity) -> Option<&'static str> {
    [
        ("experiment", a.experiment == b.experiment),
        ("version", a.version == b.version),
        ("seed", a.seed == b.seed),
        ("trials", a.trials == b.trials),
        ("config", a.config.text == b.config.text),
        ("sim_config", a.sim_config.text == b.sim_config.text),
        ("motion", a.motion == b.motion),
        ("traces", a.traces == b.traces),
    ]
    .into_iter()
    .find(|(_, same)| !same)
    .map(|(field, _)| field)
}

/// Groups `files` by experiment and checks each group is shards 1..=N of one run, each once
/// (that every planned trial is there once is the merge's check, which knows the plan).
/// Experiments come out in name order.
pub fn assemble(files: Vec<(PathBuf, ShardFile)>) -> Result<Vec<Slices>, MergeError> {
    let mut by_experiment: BTreeMap<String, Vec<(PathBuf, ShardFile)>> = BTreeMap::new();
    for (path, file) in files {
        by_experiment
            .entry(file.run.experiment.clone())
            .or_default()
            .push((path, file));
    }
    by_experiment
        .into_iter()
        .map(|(experiment, group)| assemble_one(&experiment, group))
        .collect()
}

fn assemble_one(experiment: &str, group: Vec<(PathBuf, ShardFile)>) -> Result<Slices, MergeError> {
    let (first_path, first) = &group[0];
    let shown = |p: &Path| p.display().to_string();
    let mut seen: BTreeMap<u32, &Path> = BTreeMap::new();
    for (path, file) in &group {
        let mismatch = |field| MergeError::Mismatch {
            experiment: experiment.to_string(),
            path: shown(path),
            first: shown(first_path),
            field,
        };
        if let Some(field) = differing_field(&first.run, &file.run) {
            return Err(mismatch(field));
        }
        if file.shard.count != first.shard.count {
            return Err(mismatch("shard count N"));
        }
        if file.planned != first.planned {
            return Err(mismatch("number of planned trials"));
        }
        if let Some(other) = seen.insert(file.shard.index, path) {
            return Err(MergeError::Duplicate {
                experiment: experiment.to_string(),
                shard: file.shard,
                first: shown(other),
                second: shown(path),
            });
        }
    }
    let count = first.shard.count;
    if let Some(index) = (1..=count).find(|k| !seen.contains_key(k)) {
        let have: Vec<String> = seen.keys().map(|k| format!("{k}/{count}")).collect();
        return Err(MergeError::Missing {
            experiment: experiment.to_string(),
            shard: Shard { index, count },
            have: if have.is_empty() {
                "none".to_string()
            } else {
                have.join(", ")
            },
        });
    }
    let run = first.run.clone();
    let trials = group.into_iter().flat_map(|(_, f)| f.trials).collect();
    Ok(Slices { run, count, trials })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn k_of_n_parses_and_bad_input_says_why() {
        assert_eq!("2/8".parse::<Shard>(), Ok(Shard { index: 2, count: 8 }));
        assert_eq!("1/1".parse::<Shard>(), Ok(Shard { index: 1, count: 1 }));
        for (bad, why) in [
            ("3", "is not K/N"),
            ("0/3", "K must be from 1 to N"),
            ("4/3", "K must be from 1 to N"),
            ("1/0", "N must be at least 1"),
            ("a/3", "K `a` is not a whole number"),
            ("1/-2", "N `-2` is not a whole number"),
        ] {
            let err = bad.parse::<Shard>().unwrap_err();
            assert!(err.contains(why), "{bad}: {err}");
        }
    }

    #[test]
    fn the_shards_of_a_run_take_each_trial_once() {
        for count in 1..=5 {
            for position in 0..17 {
                let takers = (1..=count)
                    .filter(|&index| Shard { index, count }.takes(position))
                    .count();
                assert_eq!(takers, 1, "position {position} of {count} shards");
            }
        }
    }

    #[test]
    fn only_shard_file_names_are_read() {
        assert!(is_shard_file("cutting.shard-2-of-3.json"));
        assert!(is_shard_file("frequency-sweep.shard-10-of-10.json"));
        assert!(!is_shard_file("cutting.json"));
        assert!(!is_shard_file("cutting.shard-2-of-x.json"));
        assert!(!is_shard_file("cutting.shard-2-of-3.md"));
    }
}
