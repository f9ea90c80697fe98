//! `intersync sim EXPERIMENT`: the paper's experiments on the simulated closed loop (cutting
//! and debridement also on a recording, `--motion`), and `patient` over a directory of
//! traces (`--traces`). Runs the trials on worker threads with a progress bar on stderr,
//! writes `NAME.md`, `NAME.json` and `NAME.svg` into `--out`, and prints the table and the
//! real-time factor. With `--shard K/N` it runs one slice of the trials and writes
//! `NAME.shard-K-of-N.json` instead; `intersync sim merge` renders the slices' outputs.

use std::num::NonZero;
use std::path::PathBuf;
use std::time::Instant;

use clap::builder::PossibleValuesParser;
use indicatif::{ProgressBar, ProgressStyle};

use super::motion::MotionArgs;
use super::{Failure, SimConfigArg};
use crate::experiments::shard::{
    self, MergeRunError, RunConfigs, RunIdentity, Shard, ShardFile, gather,
};
use crate::experiments::{
    self, Experiment, ExperimentError, Options, Output, Progress, Trials, WriteError, prepare,
    write,
};
use crate::record::Channels;
use crate::sim::experiments_config::MAX_TRIALS;

/// The name that runs every experiment in turn.
const ALL: &str = "all";

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SimArgs {
    #[command(subcommand)]
    command: Option<SimCommand>,
    /// The experiment to run, or `all` for each in turn.
    #[arg(value_parser = experiment_names(), required = true)]
    experiment: Option<String>,
    /// Trials per condition (default: the experiment's `[experiments]` setting of the
    /// simulator's settings).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=i64::from(MAX_TRIALS)))]
    trials: Option<u32>,
    /// Run seed; each trial's seed is derived from it, the experiment, condition and trial.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Directory the tables, JSON and figures are written into.
    #[arg(long, default_value = "sim-out")]
    out: PathBuf,
    /// Firmware config (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    sim: SimConfigArg,
    /// Worker threads (default: the available parallelism).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=1024))]
    jobs: Option<u32>,
    /// cutting, debridement: the platform plays this recording, each trial from a seeded
    /// offset into it.
    #[command(flatten)]
    motion: MotionArgs,
    /// patient: the directory of patient traces (`*.txt`, IntERAct format).
    #[arg(long, value_name = "DIR")]
    traces: Option<PathBuf>,
    /// Record every trial as MCAP into DIR (`EXPERIMENT-CONDITION-TRIAL.mcap`; see
    /// `intersync replay`).
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// With `--record`: only the pipeline's channels (what `intersync replay` needs), not
    /// the platform's set-points, drive feedback, CAN frames, faults and safety state
    /// (about 20× smaller).
    #[arg(long, requires = "record")]
    record_pipeline_only: bool,
    /// Run only slice K of N of the trials (1 ≤ K ≤ N; every N-th trial from the K-th) and
    /// write `EXPERIMENT.shard-K-of-N.json` into `--out`; `intersync sim merge` joins the N
    /// slices. For batch engines: e.g. `--shard $((JOB_COMPLETION_INDEX+1))/N`.
    #[arg(long, value_name = "K/N", value_parser = clap::value_parser!(Shard))]
    shard: Option<Shard>,
}

#[derive(Debug, clap::Subcommand)]
enum SimCommand {
    /// Join the slices of a sharded run (`--shard K/N`) into the outputs one run writes.
    Merge(MergeArgs),
}

#[derive(Debug, clap::Args)]
struct MergeArgs {
    /// Directories holding the slices (`EXPERIMENT.shard-K-of-N.json`), of one or more
    /// experiments.
    #[arg(required = true, value_name = "DIR")]
    dirs: Vec<PathBuf>,
    /// Directory the tables, JSON and figures are written into.
    #[arg(long, default_value = "sim-out")]
    out: PathBuf,
}

fn experiment_names() -> PossibleValuesParser {
    PossibleValuesParser::new(
        Experiment::ALL
            .iter()
            .map(|e| e.name())
            .chain([Experiment::Patient.name(), ALL])
            .collect::<Vec<_>>(),
    )
}

/// The progress bar: trials done of the experiment's total (drawn only on a terminal).
struct TrialBar(ProgressBar);

impl TrialBar {
    fn new(experiment: Experiment) -> TrialBar {
        let bar = ProgressBar::new(0);
        if let Ok(style) =
            ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} trials ({elapsed})")
        {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_prefix(format!("sim {}", experiment.name()));
        TrialBar(bar)
    }
}

impl Progress for TrialBar {
    fn planned(&self, trials: usize) {
        self.0.set_length(trials as u64);
    }

    fn trial_done(&self) {
        self.0.inc(1);
    }
}

/// A bad config, recording, traces directory, option or slice is the user's input; anything
/// else is the simulator's.
fn failure(e: ExperimentError) -> Failure {
    if e.is_input() {
        Failure::input(e)
    } else {
        Failure::system(e)
    }
}

/// The output directory could not be made or written: the machine's failure.
fn out_failure(e: WriteError) -> Failure {
    Failure::system(format!("--out {e}"))
}

pub fn sim(args: &SimArgs) -> Result<(), Failure> {
    if let Some(SimCommand::Merge(merge_args)) = &args.command {
        return merge(merge_args);
    }
    let name = args.experiment.as_deref().unwrap_or(ALL);
    let configs = RunConfigs::load(args.config.as_deref(), args.sim.sim_config.as_deref())?;
    let (cfg, sim) = (&configs.cfg, &configs.sim);
    let chosen: Vec<Experiment> = match Experiment::from_name(name) {
        Some(e) => vec![e],
        None => Experiment::ALL.to_vec(),
    };
    let recording = args.motion.recording();
    // Checked before any experiment runs, so `sim all --motion` fails at once.
    if recording.is_some() && !chosen.iter().all(|e| e.plays_recordings()) {
        return Err(Failure::input(
            "--motion applies to `sim cutting` and `sim debridement` only",
        ));
    }
    if args.traces.is_some() != (chosen == [Experiment::Patient]) {
        return Err(Failure::input(
            "--traces DIR goes with `sim patient`, which needs it",
        ));
    }
    prepare(&args.out).map_err(out_failure)?;
    let jobs = args.jobs.map_or_else(
        || std::thread::available_parallelism().map_or(1, NonZero::get),
        |j| j as usize,
    );
    let options = Options {
        trials: args.trials,
        seed: args.seed,
        jobs,
        recording,
        traces: args.traces.clone(),
        record: args.record.clone().map(|dir| {
            let channels = if args.record_pipeline_only {
                Channels::Pipeline
            } else {
                Channels::All
            };
            (dir, channels)
        }),
    };
    if let Some(dir) = &args.record {
        std::fs::create_dir_all(dir)
            .map_err(|e| Failure::system(format!("--record {}: {e}", dir.display())))?;
    }
    let trials = args.shard.map_or(Trials::All, Trials::Shard);
    for experiment in chosen {
        let bar = TrialBar::new(experiment);
        let started = Instant::now();
        let outcome = experiments::run(cfg, sim, experiment, &options, &trials, &bar);
        bar.0.finish_and_clear();
        let report = outcome.map_err(failure)?;
        let wall_s = started.elapsed().as_secs_f64();
        let speed = format!(
            "{:.0} simulated s in {wall_s:.2} s wall ({:.0}× real time)",
            report.simulated_s,
            report.simulated_s / wall_s.max(1e-9),
        );
        let written = match report.output {
            Output::Rendered(rendered) => {
                println!("{}", rendered.markdown);
                println!(
                    "sim {}: {} trials, {speed}",
                    experiment.name(),
                    report.trials
                );
                write(&args.out, experiment.name(), &rendered).map_err(out_failure)?
            }
            Output::Shard {
                shard,
                planned,
                trials,
            } => {
                println!(
                    "sim {}: shard {shard}, {} of {planned} trials, {speed}",
                    experiment.name(),
                    report.trials
                );
                let run = RunIdentity::new(experiment, &options, &configs);
                let file = ShardFile::new(run, shard, planned, trials);
                vec![shard::write(&args.out, &file).map_err(out_failure)?]
            }
        };
        let paths: Vec<String> = written.iter().map(|p| p.display().to_string()).collect();
        eprintln!("intersync sim: wrote {}", paths.join(", "));
    }
    if let Some(dir) = &args.record {
        eprintln!("intersync sim: recorded each trial into {}", dir.display());
    }
    Ok(())
}

/// `intersync sim merge DIR... --out DIR`: per experiment found, its slices checked to be
/// one whole run, then rendered as that run renders them.
fn merge(args: &MergeArgs) -> Result<(), Failure> {
    let runs = gather(&args.dirs).map_err(Failure::input)?;
    prepare(&args.out).map_err(out_failure)?;
    for slices in runs {
        let merged = shard::merge(slices).map_err(|e| match e {
            MergeRunError::Slices(e) => Failure::input(e),
            MergeRunError::Config(e) => Failure::from(e),
            MergeRunError::Experiment(e) => failure(*e),
            MergeRunError::NotRendered(_) => Failure::system(e),
        })?;
        let name = merged.experiment.name();
        println!("{}", merged.rendered.markdown);
        println!(
            "sim merge {name}: {} trials from {} shards, {:.0} simulated s",
            merged.trials, merged.shards, merged.simulated_s
        );
        let written = write(&args.out, name, &merged.rendered).map_err(out_failure)?;
        let paths: Vec<String> = written.iter().map(|p| p.display().to_string()).collect();
        eprintln!("intersync sim merge: wrote {}", paths.join(", "));
    }
    Ok(())
}
