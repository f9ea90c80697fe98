//! `intersync platform` and `intersync bench latency`: the RT platform loop on its own
//! (`session::platform`), for hardware-in-the-loop tests of the platform and for latency
//! measurements. Parses the arguments and prints the summaries.

use std::path::PathBuf;

use super::console::CONSOLE;
use super::motion::MotionArgs;
use super::{Failure, SimConfigArg, announce_parts, load_config};
use crate::can::Backend;
use crate::rt::setup::RtSettings;
use crate::session::platform::{
    MAX_LATENCY_US, PlatformOutcome, PlatformSpec, checked_profile, measure_latency, rt_settings,
    run_platform,
};

#[derive(Debug, clap::Args)]
pub struct PlatformArgs {
    /// Firmware config (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Motion profile: a preset or a name under [motion.profiles] (default: motion.profile).
    #[arg(long, conflicts_with = "motion")]
    profile: Option<String>,
    #[command(flatten)]
    motion: MotionArgs,
    /// Seconds of motion, then the ramp home (default: until SIGINT/SIGTERM, or the
    /// recording's end).
    #[arg(long)]
    duration: Option<f64>,
    /// Refuse to start without SCHED_FIFO and mlockall.
    #[arg(long)]
    require_rt: bool,
    /// CAN backend: socketcan:IFACE, slcan:PATH or sim (default: can.backend).
    #[arg(long, value_name = "BACKEND")]
    can: Option<Backend>,
    /// Fault-reset drives found in Fault at boot (each is reported with its error code);
    /// without it (or can.canopen_csp.clear_faults_at_boot) boot refuses to start.
    #[arg(long)]
    clear_faults: bool,
    /// Record as MCAP: RT statistics (once a second), the safety state, each cycle's
    /// setpoints, the drives' feedback, every CAN frame and each drive fault.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// The simulated drives (`[drives]`, with the sim backend).
    #[command(flatten)]
    sim: SimConfigArg,
}

#[derive(Debug, clap::Args)]
pub struct LatencyArgs {
    /// Firmware config (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seconds to measure.
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// Loop period in µs (default: from rt.rate_hz).
    #[arg(long)]
    interval_us: Option<u64>,
    /// SCHED_FIFO priority (default: rt.priority).
    #[arg(long)]
    prio: Option<i32>,
    /// CPU to pin the loop to (default: rt.cpu).
    #[arg(long)]
    cpu: Option<usize>,
    /// Print cyclictest's histogram block with bins up to MAX_US.
    #[arg(long, value_name = "MAX_US")]
    histogram: Option<usize>,
    /// Motion profile (default: motion.profile).
    #[arg(long)]
    profile: Option<String>,
    /// CAN backend: socketcan:IFACE, slcan:PATH or sim (default: can.backend).
    #[arg(long, value_name = "BACKEND")]
    can: Option<Backend>,
    /// The simulated drives (`[drives]`, with the sim backend).
    #[command(flatten)]
    sim: SimConfigArg,
}

/// The platform's exit status and reason when its run must fail (SAFETY.md, "Supervisor").
pub(super) fn platform_failure(o: &PlatformOutcome) -> Option<Failure> {
    o.failure().map(|(status, message)| Failure {
        status: status as u8,
        message,
    })
}

pub fn platform(args: &PlatformArgs) -> Result<(), Failure> {
    let mut cfg = load_config(args.config.as_deref())?;
    args.motion.apply(&mut cfg);
    cfg.can.canopen_csp.clear_faults_at_boot |= args.clear_faults;
    let profile = checked_profile(&cfg, args.profile.as_deref(), args.duration)?;
    // The platform job uses only the CAN part.
    let drives = args
        .sim
        .source()
        .drives(&cfg, args.can.as_ref().unwrap_or(&cfg.can.backend))?;
    announce_parts(&cfg, &cfg.parts(args.can.as_ref())[..1])?;
    let (outcome, recorded) = run_platform(
        &cfg,
        PlatformSpec {
            profile,
            can: args.can.as_ref(),
            drives: &drives,
            settings: rt_settings(&cfg, args.require_rt),
            period_ns: cfg.rt.period_ns(),
            max_latency_us: MAX_LATENCY_US,
        },
        args.record.as_deref(),
        &*CONSOLE,
    )?;
    if let Some(r) = recorded {
        eprintln!("platform: {r}");
    }
    print!("{}", summary_text(&outcome));
    println!("{}", can_text(&outcome));
    platform_failure(&outcome).map_or(Ok(()), Err)
}

/// The CAN link's counters and the faults it raised.
pub(super) fn can_text(o: &PlatformOutcome) -> String {
    let c = &o.can.stats;
    let mut s = format!(
        "CAN {}: tx {} frames, queue full {}, tx errors {}, bus off {}, rx {} frames, rx dropped {}, malformed {}, bus errors {}, saturated setpoints {}",
        o.can_name,
        c.tx_frames,
        c.tx_queue_full,
        c.tx_errors,
        c.bus_off,
        c.rx_frames,
        c.rx_dropped,
        c.rx_malformed,
        c.bus_errors,
        o.can.saturated
    );
    if let Some((lines, dropped)) = o.can.candump {
        s.push_str(&format!("; candump {lines} lines, {dropped} dropped"));
    }
    for f in &o.can.faults {
        s.push_str(&format!("\n{f}"));
    }
    s
}

/// The end-of-run summary: how it ended, cycles, missed deadlines, clamps, faults,
/// latency percentiles.
pub(super) fn summary_text(o: &PlatformOutcome) -> String {
    let s = &o.run;
    let us = |ns: u64| ns as f64 / 1e3;
    let l = &s.stats.latency;
    let c = &s.counters;
    let end = o.end_line();
    let later = if o.later_trips > 0 {
        format!(" ({} later safety raises ignored)", o.later_trips)
    } else {
        String::new()
    };
    format!(
        "platform: {end}{later}\n\
         cycles {}, missed deadlines {}, clamps {}, IK faults {}, TX queue full {}, bus off {}, rejected {}, samples dropped {}\n\
         wake-up latency: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs\n\
         {}\n",
        c.cycles,
        c.missed_deadlines,
        c.clamps,
        c.ik_faults,
        c.queue_full,
        c.bus_off,
        c.rejected,
        c.samples_dropped,
        us(l.quantile_ns(0.5)),
        us(l.quantile_ns(0.99)),
        us(l.quantile_ns(0.999)),
        us(l.max_ns()),
        s.stats.compute_line()
    )
}

pub fn latency(args: &LatencyArgs) -> Result<(), Failure> {
    let cfg = load_config(args.config.as_deref())?;
    if !(args.duration.is_finite() && args.duration > 0.0) {
        return Err(Failure::input(format!(
            "--duration must be greater than 0 s, got {}",
            args.duration
        )));
    }
    let period_ns = match args.interval_us {
        Some(0) => return Err(Failure::input("--interval-us must be at least 1")),
        Some(us) => us * 1_000,
        None => cfg.rt.period_ns(),
    };
    let settings = RtSettings {
        cpu: args.cpu.or(cfg.rt.cpu),
        priority: args.prio.unwrap_or(cfg.rt.priority),
        require_rt: cfg.rt.require_rt,
    };
    let profile = checked_profile(&cfg, args.profile.as_deref(), Some(args.duration))?;
    let drives = args
        .sim
        .source()
        .drives(&cfg, args.can.as_ref().unwrap_or(&cfg.can.backend))?;
    let outcome = measure_latency(
        &cfg,
        PlatformSpec {
            profile,
            can: args.can.as_ref(),
            drives: &drives,
            settings,
            period_ns,
            max_latency_us: args.histogram.unwrap_or(MAX_LATENCY_US),
        },
        &*CONSOLE,
    )?;
    let summary = &outcome.run;
    println!(
        "{}",
        summary
            .stats
            .cyclictest_line(std::process::id(), settings.priority, period_ns / 1_000)
    );
    if args.histogram.is_some() {
        print!("{}", summary.stats.cyclictest_histogram());
    }
    println!("{}", summary.stats.compute_line());
    let c = summary.counters;
    println!(
        "cycles {}, missed deadlines {}, clamps {}, IK faults {}",
        c.cycles, c.missed_deadlines, c.clamps, c.ik_faults
    );
    println!("{}", can_text(&outcome));
    Ok(())
}
