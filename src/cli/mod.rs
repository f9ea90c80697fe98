//! The `intersync` command line: argument parsing and the shell around each command.
//!
//! Exit status: 0 on success, 2 for bad input (config, CSV, unreachable pose), 1 when the
//! machine itself fails (I/O, privileges).

mod bench;
mod console;
mod estimate;
mod kinematics;
mod motion;
mod platform;
mod replay;
mod run;
mod sim;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::config::{ConfigError, FirmwareConfig};
use crate::sim::settings::SimSource;

#[derive(Debug, Parser)]
#[command(
    name = "intersync",
    version,
    about = "Intermittent synchronisation of a dVRK arm with rhythmic platform motion"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Validate a firmware config and print its derived facts.
    CheckConfig {
        file: PathBuf,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Inverse kinematics: CSV `t,x,y,z,roll,pitch,yaw` in, CSV `t,a1..a6` out.
    Ik(kinematics::KinematicsArgs),
    /// Forward kinematics: CSV `t,a1..a6` in, CSV `t,x,y,z,roll,pitch,yaw` out.
    Fk(kinematics::KinematicsArgs),
    /// The main job: platform, camera, estimator, scheduler and arm; one cutting trial.
    Run(run::RunArgs),
    /// The paper's experiments on the simulated closed loop: tables, JSON and SVG figures.
    Sim(sim::SimArgs),
    /// Drive the platform alone: the RT loop with a motion profile, no vision or arm.
    Platform(platform::PlatformArgs),
    /// Re-run the estimator and scheduler on a recording (`--record`); exit 4 if they diverge.
    Replay(replay::ReplayArgs),
    /// Estimate motion, phase and upcoming extrema from a CSV of observations; one JSON object.
    Estimate(estimate::EstimateArgs),
    /// Measurements of the running system.
    #[command(subcommand)]
    Bench(Bench),
}

#[derive(Debug, Subcommand)]
enum Bench {
    /// The real RT loop's wake-up latency and compute time, in cyclictest's format.
    Latency(platform::LatencyArgs),
    /// Estimator accuracy vs the Cramér–Rao bound and end-to-end latency on loopback.
    Estimator(estimate::EstimatorBenchArgs),
    /// The release thread's lateness against a loopback arm on CLOCK_MONOTONIC.
    Sync(bench::SyncBenchArgs),
}

/// A command's failure: what to print and which exit status to return.
#[derive(Debug)]
pub struct Failure {
    pub status: u8,
    pub message: String,
}

impl Failure {
    /// Bad input from the user: exit status 2.
    pub fn input(message: impl std::fmt::Display) -> Failure {
        Failure {
            status: 2,
            message: message.to_string(),
        }
    }

    /// The machine failed (I/O, privileges): exit status 1.
    pub fn system(message: impl std::fmt::Display) -> Failure {
        Failure {
            status: 1,
            message: message.to_string(),
        }
    }
}

impl From<ConfigError> for Failure {
    fn from(e: ConfigError) -> Failure {
        match e {
            ConfigError::Io { .. } => Failure::system(e),
            _ => Failure::input(e),
        }
    }
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::CheckConfig { file, json } => check_config(&file, json),
        Command::Ik(args) => kinematics::ik(&args),
        Command::Fk(args) => kinematics::fk(&args),
        Command::Run(args) => run::run(&args),
        Command::Sim(args) => sim::sim(&args),
        Command::Platform(args) => platform::platform(&args),
        Command::Bench(Bench::Latency(args)) => platform::latency(&args),
        Command::Estimate(args) => estimate::estimate(&args),
        Command::Replay(args) => replay::run(&args),
        Command::Bench(Bench::Estimator(args)) => estimate::bench(&args),
        Command::Bench(Bench::Sync(args)) => bench::sync(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("intersync: {}", f.message);
            ExitCode::from(f.status)
        }
    }
}

fn check_config(file: &std::path::Path, json: bool) -> Result<(), Failure> {
    let cfg = FirmwareConfig::load(file)?;
    let facts = crate::config::DerivedFacts::of(&cfg);
    if json {
        let text = serde_json::to_string(&facts).map_err(Failure::system)?;
        println!("{text}");
    } else {
        print!("{}", facts.to_text());
    }
    Ok(())
}

/// Prints, at start, which of the `parts` a command uses are real and which simulated, and
/// refuses one the config's `[deployment] require_real` names but `parts` simulates (a
/// `--can` override included).
fn announce_parts(
    cfg: &FirmwareConfig,
    parts: &[crate::config::deployment::PartStatus],
) -> Result<(), Failure> {
    eprintln!("{}", crate::config::deployment::banner(parts));
    cfg.deployment.check(parts).map_err(|(key, reason)| {
        Failure::input(format!("{}: deployment.{key}: {reason}", cfg.source))
    })
}

/// `--sim-config FILE`, on the commands that simulate a part of the box.
#[derive(Debug, Clone, clap::Args)]
pub struct SimConfigArg {
    /// The simulator's settings: how the simulated parts behave ([camera], [arm], [drives],
    /// [grasp], [experiments]; default: the embedded firmware_cfg/sim.toml).
    #[arg(long, value_name = "FILE")]
    pub(super) sim_config: Option<PathBuf>,
}

impl SimConfigArg {
    /// The file, or the embedded settings; each simulated part reads its section.
    pub fn source(&self) -> SimSource {
        SimSource::new(self.sim_config.as_deref())
    }
}

/// The config at `path`, or the embedded default.
fn load_config(path: Option<&std::path::Path>) -> Result<FirmwareConfig, Failure> {
    Ok(FirmwareConfig::load_or_default(path)?)
}
