//! `intersync replay FILE.mcap`: re-runs the estimator and the release scheduler on a
//! recording and says whether every estimate, release, target and deferral comes out the
//! same. Exit status 0: identical; 4: diverged (the first divergence is printed); 2: the file
//! cannot be replayed (truncated, wrong schema, missing channel, messages dropped); 1: it
//! cannot be read.

use std::path::PathBuf;

use super::Failure;
use crate::record::{ReplayError, replay};

/// Exit status of a replay that diverged.
pub const DIVERGED: u8 = 4;

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording (`--record` of `run` or `sim`).
    file: PathBuf,
}

pub fn run(args: &ReplayArgs) -> Result<(), Failure> {
    let report = replay(&args.file).map_err(|e| match e {
        ReplayError::Io { .. } => Failure::system(e),
        _ => Failure::input(e),
    })?;
    println!(
        "replay {} ({}): {} observations, {} estimates, {} release cycles, {} decisions ({} releases, {} deferrals, {} holds)",
        args.file.display(),
        report.command,
        report.observations,
        report.estimates,
        report.cycles,
        report.decisions,
        report.releases,
        report.deferrals,
        report.holds
    );
    match report.divergence {
        None => {
            println!("replay: identical");
            Ok(())
        }
        Some(d) => Err(Failure {
            status: DIVERGED,
            message: format!("replay diverged: {d}"),
        }),
    }
}
