//! `intersync bench sync`: the release thread's timing alone (see [`crate::bench::lateness`]).

use super::Failure;
use super::run::parse_mode;
use crate::bench::lateness::{BenchError, LatenessBench, run_lateness_bench};
use crate::rt::setup::RtSettings;
use crate::sync::config::Mode;

#[derive(Debug, clap::Args)]
pub struct SyncBenchArgs {
    /// Synchronisation mode: none, full or intermittent.
    #[arg(long, value_parser = parse_mode, default_value = "intermittent")]
    mode: Mode,
    /// Seconds to measure.
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// SCHED_FIFO priority of the release thread.
    #[arg(long, default_value_t = 80)]
    prio: i32,
    /// CPU to pin the release thread to.
    #[arg(long)]
    cpu: Option<usize>,
    /// Run the release thread as a normal thread (no SCHED_FIFO, pinning or memory lock).
    #[arg(long)]
    no_rt: bool,
}

/// Runs the lateness bench and prints its summary line and any RT-setup warnings.
pub fn sync(args: &SyncBenchArgs) -> Result<(), Failure> {
    let mut b = LatenessBench {
        duration_s: args.duration,
        rt: (!args.no_rt).then_some(RtSettings {
            cpu: args.cpu,
            priority: args.prio,
            require_rt: false,
        }),
        ..LatenessBench::default()
    };
    b.sync.mode = args.mode;
    let report = run_lateness_bench(&b).map_err(|e| match e {
        BenchError::Config(_) | BenchError::Invalid(_) | BenchError::Rt(_) => Failure::input(e),
        BenchError::Spawn(_) | BenchError::Panicked => Failure::system(e),
    })?;
    for w in &report.rt.warnings {
        eprintln!("warning: {w}");
    }
    println!("{}", report.line());
    Ok(())
}
