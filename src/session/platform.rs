//! The platform on the real-time runtime: the checked profile, the RT loop (SCHED_FIFO,
//! CLOCK_MONOTONIC) on the platform controller, and its CAN link (the CiA 402 drives, real or
//! simulated behind the same `can::Backend`), from boot to the ramp home. `intersync
//! platform` and `bench latency` run it on its own, `intersync run` beside a trial
//! (`session::realtime::run`); the simulated runtime's platform is `sim::platform`.
//!
//! Real-time rules: the loop itself is `rt::runner::PlatformRun`; this module only starts
//! and joins it. Its monitor and the CAN monitor hand their lines to a [`Show`], which the
//! shell prints off the RT thread.

use std::path::Path;
use std::sync::{Arc, OnceLock};

use crate::can::Backend;
use crate::can::config::SimDrivesConfig;
use crate::can::link::{CanLink, LinkReport, LinkTaps};
use crate::config::FirmwareConfig;
use crate::motion::{Profile, Ramped};
use crate::record::{RecordSummary, record_platform};
use crate::rt::clock::{MonotonicClock, s_to_ns};
use crate::rt::controller::{ControllerTiming, PlatformController, StopReason};
use crate::rt::periodic::{LoopCounters, LoopEnd, StopSignal};
use crate::rt::runner::{PlatformRun, RunSummary};
use crate::rt::setup::{DmaLatencyGuard, RtSettings};
use crate::rt::signals::install_stop_handlers;
use crate::rt::sink::FeedbackReader;
use crate::safety::{ExitStatus, Latch, Trip};
use crate::session::error::TrialError;
use crate::session::show::Show;

/// How far ahead an endless profile is checked against the platform before it starts.
const CHECK_HORIZON_S: f64 = 300.0;
/// Profile check resolution.
const CHECK_STEP_S: f64 = 1e-3;
/// Wake-up latency histogram range, µs, unless `bench latency --histogram` sets it.
pub const MAX_LATENCY_US: usize = 10_000;

/// The profile `name` (or the configured one), checked against the platform's workspace
/// and velocity limits over its whole run (or [`CHECK_HORIZON_S`] when it never ends).
pub fn checked_profile(
    cfg: &FirmwareConfig,
    name: Option<&str>,
    duration_s: Option<f64>,
) -> Result<Ramped, TrialError> {
    let profile = cfg
        .motion
        .build(name, duration_s)
        .map_err(TrialError::input)?;
    let horizon = profile.duration_s().unwrap_or(CHECK_HORIZON_S);
    crate::motion::validate(&profile, &cfg.platform, &cfg.limits, horizon, CHECK_STEP_S).map_err(
        |e| {
            TrialError::input(format!(
                "profile `{}`: {e}",
                name.unwrap_or(&cfg.motion.profile)
            ))
        },
    )?;
    Ok(profile)
}

/// The RT settings of the configuration (`require_rt` from the command line or `rt`).
pub fn rt_settings(cfg: &FirmwareConfig, require_rt: bool) -> RtSettings {
    RtSettings {
        cpu: cfg.rt.cpu,
        priority: cfg.rt.priority,
        require_rt: require_rt || cfg.rt.require_rt,
    }
}

/// What the loop runs: the checked profile on the CAN backend `can` (the configured one
/// when `None`), at `period_ns` with `settings`, its wake-up latencies histogrammed up to
/// `max_latency_us`.
pub struct PlatformSpec<'a> {
    pub profile: Ramped,
    pub can: Option<&'a Backend>,
    /// The simulated drives (`[drives]` of the simulator's settings), read with the sim
    /// backend only.
    pub drives: &'a SimDrivesConfig,
    pub settings: RtSettings,
    pub period_ns: u64,
    pub max_latency_us: usize,
}

/// What the loop shares with the rest of the process while it runs: its counters
/// (`start_ns` is the profile's t = 0), the process's safety latch and, when asked for, the
/// drives' feedback once the link is up (set before the loop starts; canopen-csp only).
pub struct Shared<'a> {
    pub counters: &'a LoopCounters,
    pub latch: Arc<Latch>,
    pub feedback: Option<&'a OnceLock<FeedbackReader>>,
    /// `--record`: the CAN link's taps.
    pub link: LinkTaps,
}

/// What a platform run produced: the loop's summary, the CAN link's report and the
/// safety latch's trip, if any.
pub struct PlatformOutcome {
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
    pub fn failure(&self) -> Option<(ExitStatus, String)> {
        let status = match self.run.end {
            LoopEnd::Completed
            | LoopEnd::Stopped(StopReason::Requested | StopReason::Immediate) => return None,
            LoopEnd::Stopped(StopReason::PersistentIkFault | StopReason::SafetyFault) => {
                ExitStatus::FaultRampedHome
            }
            LoopEnd::Stopped(StopReason::DriveFault) => ExitStatus::FaultQuickStop,
        };
        Some((
            status,
            format!("platform stopped on a fault: {}", self.end_line()),
        ))
    }
}

/// Runs the platform loop with its CAN link until the profile ends or a stop request (a
/// signal, or `StopSignal::request` on `PROCESS_STOP` from another thread) ramps it home.
/// `shared.counters` are published as it runs (its `start_ns` is the profile's t = 0); the
/// monitors' lines go to `show`.
pub fn run_loop(
    cfg: &FirmwareConfig,
    spec: PlatformSpec<'_>,
    shared: Shared<'_>,
    show: &'static dyn Show,
) -> Result<PlatformOutcome, TrialError> {
    let PlatformSpec {
        profile,
        can,
        drives,
        settings,
        period_ns,
        max_latency_us,
    } = spec;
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
    .map_err(|e| TrialError::input(format!("home pose: {e}")))?;
    let stop: &'static StopSignal = install_stop_handlers()
        .map_err(|e| TrialError::system(format!("cannot install signal handlers: {e}")))?;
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
        |fault| show.message(&fault.line),
    )
    .map_err(TrialError::system)?;
    for (node, code) in &link.cleared_faults {
        show.message(&format!(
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
                return Err(TrialError::system(format!(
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
        quick_stop_cycles: s_to_ns(cfg.rt.stop_ramp_s).div_ceil(period_ns),
        max_latency_us,
    };
    let result = run.run(controller, sink, |line| show.message(line));
    let can_name = link.name.clone();
    let can = link.finish();
    Ok(PlatformOutcome {
        run: result.map_err(TrialError::system)?,
        can,
        can_name,
        trip: latch.state(),
        later_trips: latch.later_raises(),
    })
}

/// `intersync platform`: the loop on its own, on a fresh latch, recorded to `record` (MCAP)
/// when given.
pub fn run_platform(
    cfg: &FirmwareConfig,
    spec: PlatformSpec<'_>,
    record: Option<&Path>,
    show: &'static dyn Show,
) -> Result<(PlatformOutcome, Option<RecordSummary>), TrialError> {
    let (counters, latch) = (LoopCounters::default(), Arc::new(Latch::new()));
    let (outcome, recorded) = record_platform(record, &counters, &latch, |link| {
        run_loop(
            cfg,
            spec,
            Shared {
                counters: &counters,
                latch: latch.clone(),
                feedback: None,
                link,
            },
            show,
        )
    })
    .map_err(TrialError::system)?;
    Ok((outcome?, recorded))
}

/// `bench latency`: the loop on its own with the CPU's C-states held off while it runs
/// (a warning through `show` where they cannot be).
pub fn measure_latency(
    cfg: &FirmwareConfig,
    spec: PlatformSpec<'_>,
    show: &'static dyn Show,
) -> Result<PlatformOutcome, TrialError> {
    let _dma = DmaLatencyGuard::request_zero()
        .map_err(|e| show.message(&format!("warning: {e}; C-states are not held off")))
        .ok();
    run_loop(
        cfg,
        spec,
        Shared {
            counters: &LoopCounters::default(),
            latch: Arc::new(Latch::new()),
            feedback: None,
            link: LinkTaps::default(),
        },
        show,
    )
}
