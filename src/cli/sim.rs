//! `intersync sim EXPERIMENT`: the paper's experiments on the simulated closed loop (cutting
//! and debridement also on a recording, `--motion`), and `patient` over a directory of
//! traces (`--traces`). Runs the trials on worker threads with a progress bar on stderr,
//! writes `NAME.md`, `NAME.json` and `NAME.svg` into `--out`, and prints the table and the
//! real-time factor.

use std::num::NonZero;
use std::path::PathBuf;
use std::time::Instant;

use clap::builder::PossibleValuesParser;
use indicatif::{ProgressBar, ProgressStyle};

use super::motion::MotionArgs;
use super::{Failure, load_config};
use crate::sim::closed_loop::SimError;
use crate::sim::experiments::config::MAX_TRIALS;
use crate::sim::experiments::{
    self, Experiment, ExperimentError, Options, Progress, TrialError, WriteError, prepare, write,
};

/// The name that runs every experiment in turn.
const ALL: &str = "all";

#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// The experiment to run, or `all` for each in turn.
    #[arg(value_parser = experiment_names())]
    experiment: String,
    /// Trials per condition (default: the experiment's `[experiments]` setting).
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

/// A bad config, recording, traces directory or option is the user's input; anything else
/// is the simulator's.
fn failure(e: ExperimentError) -> Failure {
    match &e {
        ExperimentError::Trial(TrialError::Sim {
            source: SimError::Config { .. },
            ..
        })
        | ExperimentError::Recording { .. }
        | ExperimentError::Traces(_)
        | ExperimentError::Options { .. } => Failure::input(e),
        _ => Failure::system(e),
    }
}

/// The output directory could not be made or written: the machine's failure.
fn out_failure(e: WriteError) -> Failure {
    Failure::system(format!("--out {e}"))
}

pub fn sim(args: &SimArgs) -> Result<(), Failure> {
    let cfg = load_config(args.config.as_deref())?;
    let chosen: Vec<Experiment> = match Experiment::from_name(&args.experiment) {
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
        record: args.record.clone(),
    };
    if let Some(dir) = &args.record {
        std::fs::create_dir_all(dir)
            .map_err(|e| Failure::system(format!("--record {}: {e}", dir.display())))?;
    }
    for experiment in chosen {
        let bar = TrialBar::new(experiment);
        let started = Instant::now();
        let outcome = experiments::run(&cfg, experiment, &options, &bar);
        bar.0.finish_and_clear();
        let report = outcome.map_err(failure)?;
        let wall_s = started.elapsed().as_secs_f64();
        let written = write(&args.out, experiment.name(), &report.rendered).map_err(out_failure)?;
        println!("{}", report.rendered.markdown);
        println!(
            "sim {}: {} trials, {:.0} simulated s in {:.2} s wall ({:.0}× real time)",
            experiment.name(),
            report.trials,
            report.simulated_s,
            wall_s,
            report.simulated_s / wall_s.max(1e-9),
        );
        let paths: Vec<String> = written.iter().map(|p| p.display().to_string()).collect();
        eprintln!("intersync sim: wrote {}", paths.join(", "));
    }
    if let Some(dir) = &args.record {
        eprintln!("intersync sim: recorded each trial into {}", dir.display());
    }
    Ok(())
}
