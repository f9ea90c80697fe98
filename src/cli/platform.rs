//! `intersync platform` and `intersync bench latency`: the RT platform loop on its own,
//! for hardware-in-the-loop tests of the platform and for latency measurements.

use std::path::PathBuf;

use super::console::CONSOLE;
use super::motion::MotionArgs;
use super::{Failure, SimConfigArg, announce_parts, load_config};
use crate::can::Backend;
use crate::can::config::SimDrivesConfig;
use crate::can::link::{CanLink, LinkReport, LinkTaps};
use crate::config::FirmwareConfig;
use crate::motion::{Profile, Ramped};
use crate::record::record_platform;
use crate::rt::clock::{MonotonicClock, s_to_ns};
use crate::rt::controller::{ControllerTiming, PlatformController, StopReason};
use crate::rt::periodic::{LoopCounters, LoopEnd, StopSignal};
use crate::rt::runner::{PlatformRun, RunSummary};
use crate::rt::setup::{DmaLatencyGuard, RtSettings};
use crate::rt::signals::install_stop_handlers;
use crate::rt::sink::FeedbackReader;
use crate::safety::{ExitStatus, Latch, Trip};
use std::sync::{Arc, OnceLock};

/// How far ahead an endless profile is checked against the platform before it starts.
const CHECK_HORIZON_S: f64 = 300.0;
/// Profile check resolution.
const CHECK_STEP_S: f64 = 1e-3;
/// Wake-up latency histogram range, µs, unless `bench latency --histogram` sets it.
pub(super) const MAX_LATENCY_US: usize = 10_000;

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

/// The profile `name` (or the configured one), checked against the platform's workspace
/// and velocity limits over its whole run (or [`CHECK_HORIZON_S`] when it never ends).
pub(super) fn checked_profile(
    cfg: &FirmwareConfig,
    name: Option<&str>,
    duration_s: Option<f64>,
) -> Result<Ramped, Failure> {
    let profile = cfg.motion.build(name, duration_s).map_err(Failure::input)?;
    let horizon = profile.duration_s().unwrap_or(CHECK_HORIZON_S);
    crate::motion::validate(&profile, &cfg.platform, &cfg.limits, horizon, CHECK_STEP_S).map_err(
        |e| {
            Failure::input(format!(
                "profile `{}`: {e}",
                name.unwrap_or(&cfg.motion.profile)
            ))
        },
    )?;
    Ok(profile)
}

/// What the loop shares with the rest of the process while it runs: its counters
/// (`start_ns` is the profile's t = 0), the process's safety latch and, when asked for, the
/// drives' feedback once the link is up (set before the loop starts; canopen-csp only).
pub(super) struct Shared<'a> {
    pub counters: &'a LoopCounters,
    pub latch: Arc<Latch>,
    pub feedback: Option<&'a OnceLock<FeedbackReader>>,
    /// `--record`: the CAN link's taps.
    pub link: LinkTaps,
}

/// What a platform run produced: the loop's summary, the CAN link's report and the
/// safety latch's trip, if any.
pub(super) struct PlatformOutcome {
    pub run: RunSummary,
    pub can: LinkReport,
    pub can_name: String,
    pub trip: Option<Trip>,
    /// Raises of the latch after the first (ignored, counted).
    pub later_trips: u64,
}

impl PlatformOutcome {
    /// What happened at the end, in words: how the platform stopped and why.
    pub fn end_line(&self) -> String {
        let trip = self
            .trip
            .map_or_else(|| "no fault latched".to_string(), |t| t.line());
        match self.run.end {
            LoopEnd::Completed => "completed, ramped home".into(),
            LoopEnd::Stopped(StopReason::Requested) => "stopped on request, ramped home".into(),
            LoopEnd::Stopped(StopReason::Immediate) => {
                "quick-stopped (second stop request), not ramped".into()
            }
            LoopEnd::Stopped(StopReason::PersistentIkFault) => {
                "stopped: IK kept failing, ramped home".into()
            }
            LoopEnd::Stopped(StopReason::DriveFault) => format!("quick-stopped: {trip}"),
            LoopEnd::Stopped(StopReason::SafetyFault) => format!("stopped: {trip}; ramped home"),
        }
    }

    /// The documented exit status (SAFETY.md, "Supervisor") and its one-line reason, when
    /// the run must fail.
    pub fn failure(&self) -> Option<Failure> {
        let status = match self.run.end {
            LoopEnd::Completed
            | LoopEnd::Stopped(StopReason::Requested | StopReason::Immediate) => return None,
            LoopEnd::Stopped(StopReason::PersistentIkFault | StopReason::SafetyFault) => {
                ExitStatus::FaultRampedHome
            }
            LoopEnd::Stopped(StopReason::DriveFault) => ExitStatus::FaultQuickStop,
        };
        Some(Failure {
            status: status as u8,
            message: format!("platform stopped on a fault: {}", self.end_line()),
        })
    }
}

/// Runs the platform loop with its CAN link until the profile ends or a stop request (a
/// signal, or `StopSignal::request` on [`PROCESS_STOP`] from another thread) ramps it home.
/// `counters` are published as it runs (its `start_ns` is the profile's t = 0). `drives` are
/// the simulated drives, read only with the sim backend.
#[allow(clippy::too_many_arguments)]
pub(super) fn run_loop(
    cfg: &FirmwareConfig,
    profile: Ramped,
    can: Option<&Backend>,
    drives: &SimDrivesConfig,
    settings: RtSettings,
    period_ns: u64,
    max_latency_us: usize,
    shared: Shared<'_>,
) -> Result<PlatformOutcome, Failure> {
    let Shared {
        counters,
        latch,
        feedback,
        link: link_taps,
    } = shared;
    let timing = ControllerTiming::of(&cfg.rt, period_ns);
    let duration_ns = profile.duration_s().map(s_to_ns);
    let controller = PlatformController::new(cfg.platform.clone(), cfg.limits, timing, move |t| {
        profile.pose_at(t)
    })
    .map_err(|e| Failure::input(format!("home pose: {e}")))?;
    let stop: &'static StopSignal = install_stop_handlers()
        .map_err(|e| Failure::system(format!("cannot install signal handlers: {e}")))?;
    let mut can_cfg = cfg.can.clone();
    if let Some(backend) = can {
        can_cfg.backend = backend.clone();
    }
    // Nothing but the RT loop on the RT CPU: the threads started from here on (the CAN
    // monitor with the simulated drives, slcan, candump, the loop's monitor) inherit this.
    if let Some(cpu) = settings.cpu {
        crate::rt::setup::keep_current_thread_off_cpu(cpu);
    }
    let drive_limits = can_cfg
        .canopen_csp
        .drive_limits(cfg.platform.actuator.range(), cfg.limits.max_velocity_per_s);
    let (sink, link) = CanLink::start(
        &can_cfg,
        drives,
        period_ns,
        &drive_limits,
        latch.clone(),
        link_taps,
        |fault| CONSOLE.err(&fault.line),
    )
    .map_err(Failure::system)?;
    for (node, code) in &link.cleared_faults {
        CONSOLE.err(&format!(
            "warning: CAN node {node} was in Fault at boot with 0x{code:04X} ({}); fault-reset as allowed (--clear-faults / can.canopen_csp.clear_faults_at_boot)",
            crate::can::canopen::emcy_meaning(*code)
        ));
    }
    if let (Some(cell), Some(reader)) = (feedback, &link.feedback) {
        let _ = cell.set(reader.clone());
    }
    // Boot read each drive's actual position: the loop ramps from there to home.
    let controller = match link.actual {
        Some(actual) => match controller.starting_at(&actual) {
            Ok(c) => c,
            Err(e) => {
                drop(sink);
                link.finish();
                return Err(Failure::system(format!(
                    "platform start refused: {e} (the drives hold their positions)"
                )));
            }
        },
        None => controller,
    };
    let run = PlatformRun {
        clock: &MonotonicClock,
        settings,
        period_ns,
        duration_ns,
        stop,
        counters,
        latch: &latch,
        quick_stop_cycles: (cfg.rt.stop_ramp_s * 1e9 / period_ns as f64).ceil() as u64,
        max_latency_us,
    };
    let result = run.run(controller, sink, |line| CONSOLE.err(line));
    let can_name = link.name.clone();
    let can = link.finish();
    Ok(PlatformOutcome {
        run: result.map_err(Failure::system)?,
        can,
        can_name,
        trip: latch.state(),
        later_trips: latch.later_raises(),
    })
}

pub(super) fn rt_settings(cfg: &FirmwareConfig, require_rt: bool) -> RtSettings {
    RtSettings {
        cpu: cfg.rt.cpu,
        priority: cfg.rt.priority,
        require_rt: require_rt || cfg.rt.require_rt,
    }
}

pub fn platform(args: &PlatformArgs) -> Result<(), Failure> {
    let mut cfg = load_config(args.config.as_deref())?;
    args.motion.apply(&mut cfg);
    cfg.can.canopen_csp.clear_faults_at_boot |= args.clear_faults;
    let profile = checked_profile(&cfg, args.profile.as_deref(), args.duration)?;
    // The platform job uses only the CAN part.
    let sim = args.sim.load(&cfg)?;
    announce_parts(&cfg, &cfg.parts(args.can.as_ref())[..1])?;
    let settings = rt_settings(&cfg, args.require_rt);
    let (counters, latch) = (LoopCounters::default(), Arc::new(Latch::new()));
    let (outcome, recorded) = record_platform(args.record.as_deref(), &counters, &latch, |link| {
        run_loop(
            &cfg,
            profile,
            args.can.as_ref(),
            &sim.drives,
            settings,
            cfg.rt.period_ns(),
            MAX_LATENCY_US,
            Shared {
                counters: &counters,
                latch: latch.clone(),
                feedback: None,
                link,
            },
        )
    })
    .map_err(Failure::system)?;
    let outcome = outcome?;
    if let Some(r) = recorded {
        eprintln!("platform: {r}");
    }
    print!("{}", summary_text(&outcome));
    println!("{}", can_text(&outcome));
    outcome.failure().map_or(Ok(()), Err)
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
    let _dma = DmaLatencyGuard::request_zero()
        .map_err(|e| eprintln!("warning: {e}; C-states are not held off"))
        .ok();
    let max_us = args.histogram.unwrap_or(MAX_LATENCY_US);
    let sim = args.sim.load(&cfg)?;
    let outcome = run_loop(
        &cfg,
        profile,
        args.can.as_ref(),
        &sim.drives,
        settings,
        period_ns,
        max_us,
        Shared {
            counters: &LoopCounters::default(),
            latch: Arc::new(Latch::new()),
            feedback: None,
            link: LinkTaps::default(),
        },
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
