//! The simulated Stewart platform: the commanded motion passed through the simulated drives,
//! on simulated time, single-threaded and deterministic.
//!
//! [`SimPlatform`] runs the same parts as `intersync platform` on the sim backend, minus its
//! threads, sleeps and clock:
//!
//! - **Boot**: the real CANopen boot state machine ([`Boot`]) against six simulated CiA 402
//!   drives ([`SimNetwork`]): NMT reset, boot-up wait, SDO configuration, NMT start and the
//!   walk to Operation enabled. It is stepped every [`BOOT_STEP_NS`] (one received frame per
//!   step, as the blocking `master::boot` shell reads them) and timed so that it ends one
//!   loop period before the profile's t = 0, as the real loop starts one period after boot.
//!   The drives power on at `[drives.actuator] initial_position_counts`, the sim backend's
//!   key (unset: at the controller's home position, the platform parked there; the sim
//!   backend powers them on at 0 counts instead).
//! - **Start**: as on the real boot path, boot reads each drive's actual position and the
//!   controller ramps from there to home within the velocity and acceleration limits
//!   ([`PlatformController::starting_at`]) before the profile's t = 0, which then comes
//!   after `start_ns` ([`SimPlatform::profile_start_ns`]); drives at home start the profile
//!   at `start_ns`.
//! - **Cycles**, every `rt.period_ns()` from `start_ns` (the time of the first SYNC):
//!   [`PlatformController::step`] (ramp in, or profile → IK → clamp and rate
//!   limit), [`CspCycle::encode_cycle`] (SYNC + six RPDOs + the master heartbeat when due)
//!   and [`CspCycle::send`] into a transmit queue of [`TX_RING`] frames, which the bus
//!   drains into the drives at the cycle's time (an RPDO only to the drive consuming its
//!   COB-ID, which changes nothing but the cost); then the drives tick (heartbeats, actuator
//!   motion). A drive latches its RPDO at the next SYNC (one cycle of latency) and follows
//!   it with the `[drives.actuator]` actuator: a first-order response (`time_constant_s`,
//!   3 ms by default) with a velocity limit and a following-error fault.
//! - **Monitoring**: every frame the drives send after boot goes to the real [`Monitor`]
//!   (heartbeats, EMCY, TPDO statuswords); its first fault raises the [`FaultFlag`], so
//!   the encoder commands Quick stop and the controller ramps home, exactly as in the
//!   threaded run, and [`PlatformReport::faults`] carries the monitor's line. Faults under
//!   `[drives] inject` are injected at their `at_s` after the first SYNC, as the sim
//!   backend does (whatever `can.backend` says: this platform is always the simulated one).
//! - **Truth**: the drives' actual positions (counts → actuator units through
//!   `can.canopen_csp.counts_per_unit` and `offset_counts`) are kept for every cycle over
//!   the last [`HISTORY_S`]. [`SimPlatform::pose_at`] interpolates them linearly between the
//!   two cycles around the requested time and runs forward kinematics on demand, from the
//!   previous result as the guess (FK is far dearer than a cycle, so it never runs per
//!   cycle). A time before the oldest kept cycle gets the oldest cycle's pose (counted in
//!   [`PlatformReport::stale_queries`]); a time before `start_ns` gets the pose at rest
//!   before the motion starts. An FK failure (counted) returns the previous pose. The
//!   guess moves the result only within FK's tolerance (1e-12), so the same queries in the
//!   same order give the same bits.
//!
//! When the loop stops (a finite profile's end and ramp home, or a drive fault's ramp) the
//! bus goes quiet, as when `intersync platform` exits: the drives hold their last positions
//! and are no longer simulated.
//!
//! Time: all `*_ns` arguments are on the caller's simulated clock, the profile's t = 0 being
//! `start_ns`. `advance` runs every cycle due; time never goes back (a query for an earlier
//! time reads the history).

use std::collections::VecDeque;
use std::sync::Arc;

use thiserror::Error;

use crate::can::bus::{BusEvent, CanTx, TxError};
use crate::can::canopen::NmtState;
use crate::can::cia402::State;
use crate::can::config::{CspConfig, DriveLimits, ProfileKind, SimDriveConfig, SimDrivesConfig};
use crate::can::cycle::{CycleEncoder, CycleFrames};
use crate::can::frame::CanFrame;
use crate::can::link::{LinkTap, tap_feedback};
use crate::can::master::{
    Boot, BootError, Booted, CspCycle, FaultFlag, FaultKind, FaultReport, Monitor,
    send_fault_report,
};
use crate::can::sim::{Injections, TX_RING};
use crate::can::sim_drive::{SimDrive, SimNetwork};
use crate::config::FirmwareConfig;
use crate::kinematics::{Actuators, FkParams, LEGS, Platform, Pose};
use crate::motion::{Profile, ProfileError, Ramped};
use crate::record::{PlatformItem, PlatformTap, Taps};
use crate::rt::clock::{NS_PER_S, ns_to_s, s_to_ns};
use crate::rt::controller::{
    ControllerCounts, ControllerTiming, LoopState, PlatformController, StartError, StopLevel,
    StopReason,
};

/// How long the drive positions are kept for queries in the past.
pub const HISTORY_S: f64 = 4.0;
/// Boot's time step: one frame received (and the answers sent) per step, about the round
/// trip of an SDO on a 1 Mbit/s bus.
pub const BOOT_STEP_NS: u64 = 100_000;
/// Simulated time after which a boot that neither finished nor failed counts as stalled
/// (the boot machine's own timeouts end it long before).
const MAX_BOOT_NS: u64 = 600 * NS_PER_S;

/// Why the simulated platform could not be built.
#[derive(Debug, Error)]
pub enum PlatformSimError {
    /// A config value the simulated platform cannot work with (key path, reason).
    #[error("{key}: {reason}")]
    Config { key: String, reason: String },
    #[error("{0}")]
    Motion(#[from] ProfileError),
    #[error("platform: the home pose has no valid actuator values: {0}")]
    Home(crate::kinematics::IkError),
    #[error("CANopen boot of the simulated drives failed {after_ms:.1} ms into boot: {source}")]
    Boot {
        after_ms: f64,
        #[source]
        source: BootError,
    },
    #[error(
        "booting the simulated drives takes {needed_ms:.1} ms (plus one {period_ms:.3} ms loop period), \
         but the motion starts {available_ms:.1} ms after simulated time 0"
    )]
    BootTooLong {
        needed_ms: f64,
        period_ms: f64,
        available_ms: f64,
    },
    #[error("CANopen boot of the simulated drives neither finished nor failed in {0:.0} s")]
    BootStalled(f64),
    #[error("platform start refused: {0} (drives.actuator.initial_position_counts)")]
    Start(#[from] StartError),
}

fn config_error(key: &str, reason: impl std::fmt::Display) -> PlatformSimError {
    PlatformSimError::Config {
        key: key.to_string(),
        reason: reason.to_string(),
    }
}

/// One drive's state, for the report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveStatus {
    pub node: u8,
    /// CiA 402 power state.
    pub state: State,
    pub nmt: NmtState,
    /// Actual position, counts.
    pub position_counts: f64,
}

/// How the boot went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BootSummary {
    /// Simulated times of the first boot step and of the step that finished it.
    pub start_ns: u64,
    pub end_ns: u64,
    /// Frames the master sent (NMT, SDO requests) and the drives sent back.
    pub frames_sent: u64,
    pub frames_received: u64,
    /// What boot found: the drives' positions when they were enabled.
    pub actual_counts: [i32; 6],
}

/// What the simulated platform did so far.
#[derive(Debug, Clone, PartialEq)]
pub struct PlatformReport {
    pub boot: BootSummary,
    /// Loop cycles run (each one controller step and, while running, one bus cycle).
    pub cycles: u64,
    /// Simulated time of the last cycle run (`None` before the first).
    pub last_cycle_ns: Option<u64>,
    pub loop_state: LoopState,
    /// IK faults and clamp counts of the controller.
    pub controller: ControllerCounts,
    /// The latched fault, if any (the monitor's or the transmit path's).
    pub fault: Option<FaultKind>,
    /// One report per fault raised, with the line `intersync platform` would log.
    pub faults: Vec<FaultReport>,
    pub drives: [DriveStatus; 6],
    /// Largest |setpoint − actual| per leg over all cycles, actuator units (m or rad),
    /// setpoint and actual taken at the same cycle (so it includes the drives' lag).
    pub max_tracking_error: Actuators,
    /// Frames queued by the master after boot, refused by the full transmit queue, and
    /// received from the drives after boot.
    pub frames_sent: u64,
    pub frames_refused: u64,
    pub frames_received: u64,
    /// Setpoints that did not fit i32 counts (saturated by the encoder).
    pub saturated: u64,
    /// Cycles in which the encoder refused the setpoints (nothing was sent).
    pub rejected_cycles: u64,
    /// Frames the monitor could not decode.
    pub malformed: u64,
    /// Forward-kinematics evaluations and failures (a failure returns the previous pose).
    pub fk_evaluations: u64,
    pub fk_failures: u64,
    /// Queries older than the history, answered with its oldest pose.
    pub stale_queries: u64,
}

/// The master's transmit queue: bounded like the sim backend's ring, drained by the bus.
struct TxQueue {
    frames: VecDeque<CanFrame>,
    refused: u64,
}

impl CanTx for TxQueue {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        if self.frames.len() >= TX_RING {
            self.refused += 1;
            return Err(TxError::QueueFull);
        }
        self.frames.push_back(*frame);
        Ok(())
    }
}

/// The motion the controller follows.
type Motion = Box<dyn Fn(f64) -> Pose + Send + Sync>;

/// The platform loop, the CANopen master and six simulated drives on simulated time; see the
/// module documentation.
pub struct SimPlatform {
    profile: Arc<Ramped>,
    platform: Platform,
    period_ns: u64,
    start_ns: u64,
    /// The profile's end (ns since start), when it has one: the loop then ramps home.
    duration_ns: Option<u64>,
    scale: [f64; 6],
    offset: [f64; 6],
    controller: PlatformController<Motion>,
    csp: CspCycle,
    fault: Arc<FaultFlag>,
    monitor: Monitor,
    net: SimNetwork,
    /// RPDO COB-ID → the one drive consuming it, as boot configured them (see `route`).
    rpdo_routes: [Option<(u32, usize)>; 6],
    /// Deliver every frame to every drive (the routing's reference, for tests).
    broadcast_all: bool,
    queue: TxQueue,
    frames: CycleFrames,
    replies: Vec<CanFrame>,
    injections: Injections,
    /// The loop still runs (false once the controller stopped).
    running: bool,
    ramp_requested: bool,
    drive_fault_seen: bool,
    /// Index of the next cycle (its time is `start_ns + next_cycle · period_ns`).
    next_cycle: u64,
    /// Actual positions (actuator units) of cycles `history_first ..`.
    history: VecDeque<Actuators>,
    history_first: u64,
    history_cycles: usize,
    /// FK's guess (the last pose computed) and the last query answered.
    guess: Pose,
    last_query: Option<(u64, Pose)>,
    boot: BootSummary,
    faults: Vec<FaultReport>,
    max_tracking_error: Actuators,
    frames_sent: u64,
    frames_received: u64,
    rejected_cycles: u64,
    fk_evaluations: u64,
    fk_failures: u64,
    stale_queries: u64,
    /// `--record` ([`SimPlatform::record_into`]): setpoints, frames, drive reports, faults
    /// and the safety state; and the report times the tap has seen.
    tap: PlatformTap,
    tapped_feedback: [u64; 6],
}

/// Drive counts for a value in actuator units, if it fits i32.
fn counts(value: f64, scale: f64, offset: i32) -> Option<i32> {
    let c = (value * scale).round() + f64::from(offset);
    (c.is_finite() && c >= f64::from(i32::MIN) && c <= f64::from(i32::MAX)).then_some(c as i32)
}

/// The six drives with the `[drives.actuator]` actuator, powered on at `initial` counts.
fn network(csp: &CspConfig, drive: &SimDriveConfig, initial: [i32; 6]) -> SimNetwork {
    SimNetwork {
        drives: csp
            .node_ids
            .iter()
            .zip(initial)
            .map(|(&node, initial_position)| SimDrive::new(node, drive.params(initial_position)))
            .collect(),
    }
}

/// A finished boot: what it found, its last step's time, the frames it exchanged and the
/// drives' frames it left unread (for the monitor).
struct BootRun {
    booted: Booted,
    end_ns: u64,
    sent: u64,
    received: u64,
    unread: VecDeque<CanFrame>,
}

/// Runs [`Boot`] against `net` with steps at `t0_ns`, `t0_ns + BOOT_STEP_NS`, …, after
/// powering the drives on at `t0_ns`.
fn run_boot(
    csp: &CspConfig,
    cycle_ns: u64,
    limits: &DriveLimits,
    net: &mut SimNetwork,
    t0_ns: u64,
) -> Result<BootRun, PlatformSimError> {
    let mut boot = Boot::new(csp, cycle_ns, limits);
    let mut pending = VecDeque::new();
    let mut out = Vec::new();
    let mut replies = Vec::new();
    net.tick(t0_ns, &mut replies);
    let (mut sent, mut received) = (0u64, replies.len() as u64);
    pending.extend(replies.drain(..));
    let mut t = t0_ns;
    while t - t0_ns <= MAX_BOOT_NS {
        t += BOOT_STEP_NS;
        let frame = pending.pop_front();
        out.clear();
        let done =
            boot.step(t, frame.as_ref(), &mut out)
                .map_err(|source| PlatformSimError::Boot {
                    after_ms: (t - t0_ns) as f64 * 1e-6,
                    source,
                })?;
        sent += out.len() as u64;
        for f in &out {
            net.deliver(f, t, &mut replies);
        }
        net.tick(t, &mut replies);
        received += replies.len() as u64;
        pending.extend(replies.drain(..));
        if let Some(booted) = done {
            return Ok(BootRun {
                booted,
                end_ns: t,
                sent,
                received,
                unread: pending,
            });
        }
    }
    Err(PlatformSimError::BootStalled(ns_to_s(MAX_BOOT_NS)))
}

impl SimPlatform {
    /// Builds the platform of `cfg` with its configured motion profile
    /// (`cfg.motion.build(None, None)`), boots the drives so that boot ends one loop period
    /// before `start_ns`, and makes `start_ns` the first cycle's time (and the profile's
    /// t = 0 for drives that power on at home; else the legs ramp in first). Fails when the
    /// config cannot be simulated (a `raw` CAN profile, counts that do not fit), the
    /// profile cannot be built, boot fails, the drives power on outside the actuator range,
    /// or boot needs more time than `start_ns` leaves (the error says how long boot takes: about 20 ms on the embedded
    /// default; [`PlatformReport::boot`] has its times).
    /// `drives` are the simulator's `[drives]`: the drives' actuator and injected faults.
    pub fn new(
        cfg: &FirmwareConfig,
        drives: &SimDrivesConfig,
        start_ns: u64,
    ) -> Result<SimPlatform, PlatformSimError> {
        let profile = cfg.motion.build(None, None)?;
        SimPlatform::with_profile(cfg, drives, profile, start_ns)
    }

    /// As [`SimPlatform::new`], following `profile` instead of the configured one.
    pub fn with_profile(
        cfg: &FirmwareConfig,
        drives: &SimDrivesConfig,
        profile: Ramped,
        start_ns: u64,
    ) -> Result<SimPlatform, PlatformSimError> {
        if cfg.can.profile != ProfileKind::CanopenCsp {
            return Err(config_error(
                "can.profile",
                "the simulated platform speaks canopen-csp only (its drives are CiA 402)",
            ));
        }
        let period_ns = cfg.rt.period_ns();
        if period_ns == 0 {
            return Err(config_error(
                "rt.rate_hz",
                format!("{} Hz gives a zero loop period", cfg.rt.rate_hz),
            ));
        }
        // The rules loaded configs have passed (scales, injections naming drives).
        cfg.can
            .validate()
            .map_err(|(k, r)| config_error(&format!("can.{k}"), r))?;
        let csp = &cfg.can.canopen_csp;
        drives
            .validate(&csp.node_ids)
            .map_err(|(k, r)| config_error(&format!("drives.{k}"), r))?;
        let drive = &drives.actuator;

        let profile = Arc::new(profile);
        let duration_ns = profile.duration_s().map(s_to_ns);
        let timing = ControllerTiming::of(&cfg.rt, period_ns);
        let motion: Motion = {
            let profile = Arc::clone(&profile);
            Box::new(move |t| profile.pose_at(t))
        };
        let controller = PlatformController::new(cfg.platform.clone(), cfg.limits, timing, motion)
            .map_err(PlatformSimError::Home)?;
        let home = *controller.home();
        let mut at_home = [0i32; 6];
        for (i, slot) in at_home.iter_mut().enumerate() {
            let scale = csp.counts_per_unit[i];
            *slot = counts(home[i], scale, csp.offset_counts[i]).ok_or_else(|| {
                let key = if counts(home[i], scale, 0).is_some() {
                    "offset_counts"
                } else {
                    "counts_per_unit"
                };
                config_error(
                    &format!("can.canopen_csp.{key}[{i}]"),
                    format!(
                        "the home position {} of actuator {} × {scale} counts + {} does not fit \
                         i32 drive counts",
                        home[i],
                        i + 1,
                        csp.offset_counts[i]
                    ),
                )
            })?;
        }
        let initial = drive.initial_position_counts.unwrap_or(at_home);

        // Boot is deterministic and independent of when it starts: a dry run measures it,
        // the real one ends one period before the first cycle.
        let limits = csp.drive_limits(cfg.platform.actuator.range(), cfg.limits.max_velocity_per_s);
        let dry = run_boot(
            csp,
            period_ns,
            &limits,
            &mut network(csp, drive, initial),
            0,
        )?;
        let needed_ns = dry.end_ns + period_ns;
        if needed_ns > start_ns {
            return Err(PlatformSimError::BootTooLong {
                needed_ms: dry.end_ns as f64 * 1e-6,
                period_ms: period_ns as f64 * 1e-6,
                available_ms: start_ns as f64 * 1e-6,
            });
        }
        let boot_start_ns = start_ns - needed_ns;
        let mut net = network(csp, drive, initial);
        let run = run_boot(csp, period_ns, &limits, &mut net, boot_start_ns)?;

        let fault = Arc::new(FaultFlag::default());
        let csp_cycle = CspCycle::new(csp, period_ns, &run.booted, Arc::clone(&fault));
        // Boot read each drive's actual position: the loop ramps from there to home.
        let actual = std::array::from_fn(|i| csp_cycle.to_units(i, run.booted.actual_counts[i]));
        let controller = controller.starting_at(&actual)?;
        let monitor = Monitor::new(csp, Arc::clone(&fault), run.end_ns);
        let scale = csp.counts_per_unit;
        let offset = csp.offset_counts.map(f64::from);
        let history_cycles = (s_to_ns(HISTORY_S).div_ceil(period_ns) as usize).max(2);
        let mut sim = SimPlatform {
            platform: cfg.platform.clone(),
            profile,
            period_ns,
            start_ns,
            duration_ns,
            scale,
            offset,
            controller,
            csp: csp_cycle,
            fault,
            monitor,
            rpdo_routes: rpdo_routes(&net),
            broadcast_all: false,
            net,
            queue: TxQueue {
                frames: VecDeque::with_capacity(TX_RING),
                refused: 0,
            },
            frames: CycleFrames::default(),
            replies: Vec::with_capacity(64),
            injections: Injections::new(&drives.inject),
            running: true,
            ramp_requested: false,
            drive_fault_seen: false,
            next_cycle: 0,
            history: VecDeque::with_capacity(history_cycles + 1),
            history_first: 0,
            history_cycles,
            guess: Pose::ZERO,
            last_query: None,
            boot: BootSummary {
                start_ns: boot_start_ns,
                end_ns: run.end_ns,
                frames_sent: run.sent,
                frames_received: run.received,
                actual_counts: run.booted.actual_counts,
            },
            faults: Vec::new(),
            max_tracking_error: [0.0; LEGS],
            frames_sent: 0,
            frames_received: 0,
            rejected_cycles: 0,
            fk_evaluations: 0,
            fk_failures: 0,
            stale_queries: 0,
            tap: PlatformTap::off(),
            tapped_feedback: [0; 6],
        };
        // What the drives sent during boot's last steps reaches the monitor first.
        let end_ns = run.end_ns;
        for frame in run.unread {
            sim.frames_received += 1;
            sim.on_monitor(end_ns, |m| {
                m.on_event(&BusEvent::Frame {
                    t_ns: end_ns,
                    frame,
                })
            });
        }
        sim.tapped_feedback = sim.monitor.feedback_ns;
        Ok(sim)
    }

    /// Records from now on into `taps` (it takes their `can_rt` tap): each cycle's
    /// setpoints, every frame on the bus, the drives' reports, each fault, and the safety
    /// state (now, and the trip of the first fault), as `run` and `platform` record them.
    pub fn record_into(&mut self, taps: &mut Taps) {
        self.tap = std::mem::replace(&mut taps.can_rt, PlatformTap::off());
        self.tap.put(PlatformItem::Safety {
            t_ns: self.now_ns(),
            trip: self.faults.first().map(trip_of),
        });
    }

    /// The first drive fault the monitor saw, if any (cheaper than [`SimPlatform::report`]).
    pub fn first_fault(&self) -> Option<&FaultReport> {
        self.faults.first()
    }

    /// The commanded motion (ground truth for tests and reports only: the estimator must
    /// never see it).
    pub fn profile(&self) -> &Ramped {
        &self.profile
    }

    /// The first cycle's time on the simulated clock (the first SYNC).
    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }

    /// The profile's t = 0 on the simulated clock: `start_ns` for drives that powered on
    /// at home, later after a ramp in; `None` while the legs still ramp in.
    pub fn profile_start_ns(&self) -> Option<u64> {
        self.controller
            .profile_start_ns()
            .map(|p| self.start_ns.saturating_add(p))
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Simulated time up to which the cycles have run (`start_ns − period` before the
    /// first).
    pub fn now_ns(&self) -> u64 {
        (self.start_ns + self.next_cycle * self.period_ns).saturating_sub(self.period_ns)
    }

    /// The simulated drives, for tests (e.g. to inject a fault with
    /// [`SimDrive::inject`]); frames a drive sends from here are not seen by the monitor.
    pub fn network_mut(&mut self) -> &mut SimNetwork {
        &mut self.net
    }

    /// Runs every cycle due up to and including `t_ns` (nothing for a time already run;
    /// a far-future time costs the whole simulation up to it).
    pub fn advance(&mut self, t_ns: u64) {
        while let Some(t) = self.cycle_time(self.next_cycle)
            && t <= t_ns
        {
            self.cycle(t);
        }
    }

    fn cycle_time(&self, k: u64) -> Option<u64> {
        k.checked_mul(self.period_ns)?.checked_add(self.start_ns)
    }

    /// The top plate's pose at `t_ns`: forward kinematics of the drives' actual positions,
    /// interpolated between the cycles around `t_ns` (running the cycles up to it first).
    /// See the module documentation for times before the history.
    pub fn pose_at(&mut self, t_ns: u64) -> Pose {
        if let Some((t, pose)) = self.last_query
            && t == t_ns
        {
            return pose;
        }
        self.advance(t_ns.saturating_add(self.period_ns - 1));
        let q = self.actuators_at(t_ns);
        self.fk_evaluations += 1;
        let pose = match self.platform.forward(&q, &self.guess, FkParams::default()) {
            Ok(p) => {
                self.guess = p;
                p
            }
            Err(_) => {
                self.fk_failures += 1;
                self.guess
            }
        };
        self.last_query = Some((t_ns, pose));
        pose
    }

    /// The drives' actual positions (actuator units) at `t_ns`, interpolated in the
    /// history (the cycles must have run to `t_ns` or beyond).
    pub fn actuators_at(&mut self, t_ns: u64) -> Actuators {
        let (Some(oldest), Some(newest)) = (self.history.front(), self.history.back()) else {
            return self.actual_positions();
        };
        let rel = t_ns.saturating_sub(self.start_ns);
        let k = rel / self.period_ns;
        let frac = (rel % self.period_ns) as f64 / self.period_ns as f64;
        if k < self.history_first {
            self.stale_queries += 1;
            return *oldest;
        }
        let i = (k - self.history_first) as usize;
        match (self.history.get(i), self.history.get(i + 1)) {
            (Some(a), Some(b)) => std::array::from_fn(|j| a[j] + frac * (b[j] - a[j])),
            (Some(a), None) => *a,
            _ => *newest,
        }
    }

    /// The drives' actual positions now, actuator units.
    fn actual_positions(&self) -> Actuators {
        std::array::from_fn(|i| {
            self.net
                .drives
                .get(i)
                .map_or(0.0, |d| (d.position() - self.offset[i]) / self.scale[i])
        })
    }

    /// Passes a monitor verdict at `t_ns` on: the drive reports it took are tapped, a new
    /// fault is kept with its line.
    fn on_monitor(&mut self, t_ns: u64, f: impl FnOnce(&mut Monitor) -> Option<FaultReport>) {
        let verdict = f(&mut self.monitor);
        let tap = self.tap.is_on().then_some(&mut self.tap);
        tap_feedback(&self.monitor, &mut self.tapped_feedback, tap);
        if let Some(r) = verdict {
            self.fault_found(t_ns, r);
        }
    }

    /// Keeps a fault's report; the first one trips the (recorded) safety state.
    fn fault_found(&mut self, t_ns: u64, r: FaultReport) {
        if self.tap.is_on() {
            self.tap.fault(t_ns, &r);
            if self.faults.is_empty() {
                self.tap.put(PlatformItem::Safety {
                    t_ns,
                    trip: Some(trip_of(&r)),
                });
            }
        }
        self.faults.push(r);
    }

    /// One loop cycle at `t_ns`, the time of cycle `self.next_cycle`.
    fn cycle(&mut self, t_ns: u64) {
        let k = self.next_cycle;
        self.next_cycle += 1;
        if self.running {
            self.run_cycle(k, t_ns);
        }
        self.history.push_back(self.actual_positions());
        if self.history.len() > self.history_cycles {
            self.history.pop_front();
            self.history_first += 1;
        }
    }

    fn run_cycle(&mut self, k: u64, t_ns: u64) {
        let loop_ns = k * self.period_ns;
        let t_s = ns_to_s(loop_ns);
        // The periodic loop's stop conditions: the profile's end, a drive fault.
        if !self.ramp_requested
            && let Some(p) = self.controller.profile_start_ns()
            && self
                .duration_ns
                .is_some_and(|d| loop_ns >= p.saturating_add(d))
        {
            self.ramp_requested = true;
            self.controller.stop(t_s, StopReason::Requested);
        }
        if !self.drive_fault_seen && self.fault.is_set() {
            self.drive_fault_seen = true;
            self.controller.stop(t_s, StopReason::DriveFault);
        }
        let setpoints = self.controller.step(loop_ns, StopLevel::None);
        if let Some(sp) = setpoints {
            if self.csp.encode_cycle(&sp, &mut self.frames).is_ok() {
                let before = self.queue.refused;
                let tx_was_ok = !self.fault.is_set();
                self.csp.send(&mut self.queue, &self.frames);
                self.frames_sent += self.frames.len() as u64 - (self.queue.refused - before);
                self.tap.setpoints(t_ns, &sp, Some(&self.csp.targets()));
                if tx_was_ok
                    && let Some(report) = self
                        .fault
                        .get()
                        .and_then(|kind| send_fault_report(kind, self.csp.max_tx_fail_cycles()))
                {
                    self.fault_found(t_ns, report);
                }
            } else {
                self.rejected_cycles += 1;
            }
        }
        self.bus(t_ns);
        if let Some(sp) = setpoints {
            let actual = self.actual_positions();
            for (m, (s, a)) in self
                .max_tracking_error
                .iter_mut()
                .zip(sp.iter().zip(actual))
            {
                *m = m.max((s - a).abs());
            }
        }
        if let LoopState::Stopped(_) = self.controller.state() {
            self.running = false;
        }
    }

    /// The bus at `t_ns`: injections due, the queued frames to the drives, the drives'
    /// tick, and everything they sent to the monitor.
    fn bus(&mut self, t_ns: u64) {
        self.replies.clear();
        // `at_s` counts from the first SYNC, at `start_ns`.
        self.injections
            .apply_due(self.start_ns, t_ns, &mut self.net, &mut self.replies);
        let stalled = self.injections.bus_stalled(t_ns);
        if !stalled {
            while let Some(f) = self.queue.frames.pop_front() {
                self.tap.frame(t_ns, &f, true);
                match self.route(&f).and_then(|i| self.net.drives.get_mut(i)) {
                    Some(drive) => drive.on_frame(&f, t_ns, &mut self.replies),
                    None => self.net.deliver(&f, t_ns, &mut self.replies),
                }
            }
            self.net.tick(t_ns, &mut self.replies);
        }
        self.frames_received += self.replies.len() as u64;
        for i in 0..self.replies.len() {
            let frame = self.replies[i];
            self.tap.frame(t_ns, &frame, false);
            self.on_monitor(t_ns, |m| m.on_event(&BusEvent::Frame { t_ns, frame }));
        }
        self.on_monitor(t_ns, |m| m.poll(t_ns));
    }

    /// The only drive a frame concerns, when that is certain: an RPDO whose COB-ID one
    /// drive consumes (every other drive ignores it, and the cycle's SYNC, delivered
    /// first, has already brought them all to this time). Everything else goes to every
    /// drive. This spares five of six drives the RPDOs of the others: a third of the cost.
    fn route(&self, f: &CanFrame) -> Option<usize> {
        if self.broadcast_all || f.extended() || f.rtr() {
            return None;
        }
        let id = f.raw_id();
        self.rpdo_routes
            .iter()
            .flatten()
            .find(|(cob, _)| *cob == id)
            .map(|&(_, i)| i)
    }

    /// What the simulated platform did so far.
    pub fn report(&self) -> PlatformReport {
        let drives = std::array::from_fn(|i| match self.net.drives.get(i) {
            Some(d) => DriveStatus {
                node: d.node(),
                state: d.state(),
                nmt: d.nmt(),
                position_counts: d.position(),
            },
            None => DriveStatus {
                node: 0,
                state: State::NotReadyToSwitchOn,
                nmt: NmtState::BootUp,
                position_counts: 0.0,
            },
        });
        PlatformReport {
            boot: self.boot,
            cycles: self.next_cycle,
            last_cycle_ns: self
                .next_cycle
                .checked_sub(1)
                .and_then(|k| self.cycle_time(k)),
            loop_state: self.controller.state(),
            controller: self.controller.counts(),
            fault: self.fault.get(),
            faults: self.faults.clone(),
            drives,
            max_tracking_error: self.max_tracking_error,
            frames_sent: self.frames_sent,
            frames_refused: self.queue.refused,
            frames_received: self.frames_received,
            saturated: self.csp.saturated,
            rejected_cycles: self.rejected_cycles,
            malformed: self.monitor.malformed,
            fk_evaluations: self.fk_evaluations,
            fk_failures: self.fk_failures,
            stale_queries: self.stale_queries,
        }
    }
}

/// The safety latch's trip for a platform fault (every one is the CAN monitor's, as in the
/// threaded runs).
fn trip_of(r: &FaultReport) -> crate::safety::Trip {
    crate::safety::Trip {
        source: crate::safety::Source::CanMonitor,
        reason: r.kind.reason(),
    }
}

/// Each drive's valid RPDO1 COB-ID, when it lies in the PDO range (clear of NMT, SYNC,
/// EMCY, SDO and heartbeat ids) and no other drive uses it.
fn rpdo_routes(net: &SimNetwork) -> [Option<(u32, usize)>; 6] {
    let cob = |d: &SimDrive| {
        d.read(0x1400, 1)
            .filter(|c| c & 0x8000_0000 == 0)
            .map(|c| c & 0x7FF)
            .filter(|c| (0x181..=0x57F).contains(c))
    };
    let cobs: Vec<Option<u32>> = net.drives.iter().map(cob).collect();
    std::array::from_fn(|i| {
        let c = (*cobs.get(i)?)?;
        (cobs.iter().filter(|&&o| o == Some(c)).count() == 1).then_some((c, i))
    })
}

// The closed loop runs trials on worker threads.
const _: () = {
    const fn send<T: Send>() {}
    send::<SimPlatform>();
};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::config::{SimFault, SimInjection};

    #[test]
    fn routing_rpdos_to_their_drive_changes_nothing() {
        let cfg = FirmwareConfig::embedded_default().unwrap();
        let drives = SimDrivesConfig {
            inject: vec![SimInjection {
                node: Some(2),
                at_s: 3.0,
                fault: SimFault::Emcy,
                code: None,
                for_s: None,
            }],
            ..SimDrivesConfig::default()
        };
        let start = NS_PER_S;
        let mut routed = SimPlatform::new(&cfg, &drives, start).unwrap();
        let mut broadcast = SimPlatform::new(&cfg, &drives, start).unwrap();
        broadcast.broadcast_all = true;
        assert_eq!(
            routed.rpdo_routes,
            std::array::from_fn(|i| Some((0x201 + i as u32, i)))
        );
        for k in 0..400u64 {
            let t = start + k * 12_345_678;
            assert_eq!(routed.pose_at(t), broadcast.pose_at(t), "at {t}");
        }
        assert_eq!(routed.report(), broadcast.report());
        assert_eq!(routed.report().fault, Some(FaultKind::Emcy));
    }
}
