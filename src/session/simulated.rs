//! The simulated runtime: one trial (cutting or debridement) of the assembly on simulated
//! time, single-threaded and deterministic for a seed, as fast as the CPU allows: the same
//! release loop, task and [`Supervisor`] as the real-time runtime (`session::realtime`), and
//! none of its threads or sockets.
//!
//! Wiring (as in `session::realtime`, minus the threads and UDP): the truth is a [`SimPlatform`], the
//! configured motion through the real platform controller, CANopen master and simulated
//! drives, its pose the forward kinematics of the drives' positions. A [`CameraModel`] samples
//! that pose and its observations reach an [`Estimator`] at their arrival time (capture +
//! latency), which is updated at each arrival and, without data, every
//! `missing_timeout_s / 4`, as the estimator service does. The arm is a [`SimArmModel`] whose
//! reports (periodic at the simulator's `arm.rate_hz`, and at every transition, as the UDP shell sends
//! them) are encoded and fed to the client's own receive core ([`LinkCore`]), which keeps the
//! arm state and turns busy → idle transitions into completions. The [`ReleaseLoop`] runs on a
//! [`SimClock`] with an in-process [`ArmPort`] that forwards each command to the model at the
//! send time (with the client's health check and id bookkeeping), and its inputs are the
//! latest estimate, the completion stream (through the same [`CompletionInbox`] as
//! `intersync run`), the task's steps and the arm's measured pose as the receive core took it
//! (full mode learns its servo delay from it).
//!
//! Time: the release loop owns the clock. Each [`ReleaseLoop::cycle`] either sends (no time
//! passes) or sleeps to its next wake (a release or one poll period), exactly as the release
//! thread's absolute-deadline sleep; the driver then replays everything that happened during
//! the sleep, platform cycles, camera arrivals, estimator updates and arm transitions, each at
//! its own time, before the next cycle reads its inputs. Nothing wakes the real release thread
//! early either, so this is the threaded run's order of events without its scheduling noise.
//!
//! Decisions: the [`Supervisor`] hears each release-loop event and each completion the arm
//! reported (with the tip reported with it), scored against the simulated drives' FK at its
//! instant (always known here: the platform is simulated up to the present), and stops the
//! trial on the reasons of `session::supervisor`; this runtime adds the facts only it has: an
//! error the simulated arm raised, a simulated drive fault.

use std::cell::{Cell, RefCell};
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use ringbuf::traits::{Consumer, Producer, Split};
use ringbuf::{HeapProd, HeapRb};
use thiserror::Error;

use crate::config::FirmwareConfig;
use crate::dvrk::codec::{encode_jaw_measured_js, encode_measured_cp, encode_operating_state};
use crate::dvrk::link::{LinkCore, Sent, SentUpdate, health};
use crate::dvrk::sim_model::Transition;
use crate::dvrk::{
    ArmError, ArmPose, Command, CommandFailure, CommandKind, CompletionEvent, EncodeError,
    MAX_DATAGRAM, SimArmConfig, SimArmModel,
};
use crate::estimator::{Estimate, Estimator, PushError};
use crate::kinematics::Pose;
use crate::motion::Profile;
use crate::record::channels::{ClockKind, PipelineMsg, SessionMsg};
use crate::record::{
    Channels, EstimatorItem, RecordError, RecordSummary, Recorder, SessionItem, Tap,
};
use crate::rt::clock::{Clock, SimClock, ns_to_s, s_to_ns};
use crate::session::adapters::{CompletionInbox, newer_pose};
use crate::session::measured::PoseBasis;
use crate::session::outcome::TrialResult;
use crate::session::supervisor::{PlatformAt, PlatformView, ReleaseFigures, Supervisor};
use crate::session::task::{Stopped, Task};
use crate::sim::camera::{CameraConfig, CameraModel};
use crate::sim::platform::SimPlatform;
use crate::sim::settings::SimSettings;
use crate::sync::{
    ArmCommand, ArmPort, ArmSendError, Inbox, MeasuredPose, Mode, ReleaseInputs, ReleaseLoop,
    Scheduler, SyncEvent,
};
use crate::vision::Observation;
use crate::vision::registration::Registration;

/// Simulated time of the profile's t = 0 (not 0: a zero arrival time means "never" to the
/// link).
const START_NS: u64 = 1_000_000_000;
/// Cycles in a row without simulated time passing before the trial counts as stalled.
const MAX_CYCLES_WITHOUT_TIME: u32 = 10_000;

/// Why a trial could not be run.
#[derive(Debug, Error)]
pub enum SimError {
    #[error("{key}: {reason}")]
    Config { key: String, reason: String },
    #[error("the estimator refused a camera observation: {0}")]
    Observation(#[from] PushError),
    #[error("an arm report could not be encoded: {0}")]
    Encode(#[from] EncodeError),
    #[error("the simulated platform: {0}")]
    Platform(String),
    #[error("simulated time stopped advancing at {t_ns} ns")]
    Stalled { t_ns: u64 },
    #[error("{0}")]
    Record(#[from] RecordError),
}

impl SimError {
    fn config(key: &str, reason: impl std::fmt::Display) -> SimError {
        SimError::Config {
            key: key.to_string(),
            reason: reason.to_string(),
        }
    }
}

/// What one trial runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialSpec {
    pub task: Task,
    pub mode: Mode,
    /// Mixed into the camera's, the arm's and the task's seeds (0 keeps the configured ones).
    pub seed: u64,
    /// Simulated seconds after which an unfinished trial is stopped.
    pub time_limit_s: f64,
}

/// Mixes the trial seed into a configured seed (trial seed 0 keeps the configured one).
fn mix(config_seed: u64, trial_seed: u64) -> u64 {
    config_seed ^ trial_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// The simulator's settings as one trial uses them, read in this one place ([`trial_sim`]):
/// the simulated arm, the camera model and the grasp model's seed, each seed mixed with the
/// trial's.
struct TrialSim {
    arm: SimArmConfig,
    camera: CameraConfig,
    grasp_seed: u64,
}

/// The simulator's settings `sim` for the trial seed `seed`, checked.
fn trial_sim(sim: &SimSettings, seed: u64) -> Result<TrialSim, SimError> {
    let mut arm = sim.arm.clone();
    arm.seed = mix(arm.seed, seed);
    arm.validate()
        .map_err(|(k, r)| SimError::config(&format!("arm.{k}"), r))?;
    let mut camera = sim.camera.clone();
    camera.seed = mix(camera.seed, seed);
    camera
        .validate()
        .map_err(|(k, r)| SimError::config(&format!("camera.{k}"), r))?;
    Ok(TrialSim {
        arm,
        camera,
        grasp_seed: mix(sim.grasp.seed, seed),
    })
}

/// The simulated arm with the client's receive core listening to it.
struct SimArm {
    model: SimArmModel,
    link: LinkCore,
    /// Where the reports come from (the streamer's address).
    src: SocketAddr,
    arm: String,
    t0_ns: u64,
    period_ns: u64,
    next_report_ns: u64,
    link_timeout_ns: u64,
    rotation: [[f64; 3]; 3],
    next_id: u64,
    buf: [u8; MAX_DATAGRAM],
    completions: HeapProd<CompletionEvent>,
    /// Completed commands since the driver last looked: id, tip reported with the
    /// completion, and its arrival time.
    done: Vec<(u64, [f64; 3], u64)>,
    encode_error: Option<EncodeError>,
    /// The first error the arm raised (the streamer forwards it; the task stops on it).
    arm_error: Option<&'static str>,
}

impl SimArm {
    fn feed(&mut self, encoded: Result<usize, EncodeError>, at_ns: u64) {
        let n = match encoded {
            Ok(n) => n,
            Err(e) => {
                self.encode_error.get_or_insert(e);
                return;
            }
        };
        // Dropped datagrams are counted by the core, as on the wire.
        if let crate::dvrk::link::Handled::Accepted(Some(ev)) =
            self.link.on_datagram(&self.buf[..n], self.src, at_ns)
        {
            self.deliver(ev);
        }
    }

    fn deliver(&mut self, ev: CompletionEvent) {
        if let Ok(c) = &ev {
            let s = self.link.state();
            self.done
                .push((c.command_id, s.pose.translation, s.pose_ns));
        }
        if self.completions.try_push(ev).is_err() {
            self.link.count_ring_full();
        }
    }

    fn stamp(&self, t_ns: u64) -> f64 {
        ns_to_s(t_ns.saturating_sub(self.t0_ns))
    }

    fn report_pose(&mut self, t_ns: u64) {
        let n = encode_measured_cp(
            &self.arm,
            &self.model.measured_cp(),
            self.stamp(t_ns),
            &mut self.buf,
        );
        self.feed(n, t_ns);
    }

    fn report_transition(&mut self, tr: &Transition) {
        if !self.model.is_answering() {
            return;
        }
        if let Some(why) = tr.error {
            self.arm_error.get_or_insert(why);
        }
        self.report_pose(tr.at_ns);
        let n = encode_operating_state(&tr.state, self.stamp(tr.at_ns), &mut self.buf);
        self.feed(n, tr.at_ns);
    }

    fn report_periodic(&mut self, t_ns: u64) {
        if !self.model.is_answering() {
            return;
        }
        self.report_pose(t_ns);
        let os = self.model.operating_state();
        let n = encode_operating_state(&os, self.stamp(t_ns), &mut self.buf);
        self.feed(n, t_ns);
        let n = encode_jaw_measured_js(
            self.model.jaw_rad(),
            self.model.jaw_velocity_rad_per_s(),
            self.stamp(t_ns),
            &mut self.buf,
        );
        self.feed(n, t_ns);
    }

    fn tick(&mut self, t_ns: u64) {
        if let Some(ev) = self.link.on_tick(t_ns) {
            self.deliver(ev);
        }
    }

    /// Everything the arm did and reported up to `t_ns`, in time order (transitions before
    /// a periodic report due at the same instant).
    fn catch_up(&mut self, t_ns: u64) {
        loop {
            let transition = self.model.next_transition_ns();
            let due = transition.map_or(self.next_report_ns, |a| a.min(self.next_report_ns));
            if due > t_ns {
                break;
            }
            if transition == Some(due) {
                if let Some(tr) = self.model.advance(due) {
                    self.report_transition(&tr);
                }
            } else {
                self.model.advance(due);
                self.report_periodic(due);
                self.next_report_ns += self.period_ns;
            }
            self.tick(due);
        }
        while let Some(tr) = self.model.advance(t_ns) {
            self.report_transition(&tr);
        }
        self.tick(t_ns);
    }

    /// What `ArmClient::send_as` does, with the datagram reaching the arm at once.
    fn send(&mut self, cmd: &ArmCommand, now_ns: u64) -> Result<(), ArmSendError> {
        let frame = |goal: [f64; 3]| ArmPose {
            rotation: self.rotation,
            translation: goal,
        };
        let (command, id) = match *cmd {
            ArmCommand::MoveCp { goal, id } => (Command::MoveCp(frame(goal)), id),
            ArmCommand::ServoCp { goal, id } => (Command::ServoCp(frame(goal)), id),
            ArmCommand::Jaw { angle_rad, id } => (Command::JawMoveJp(angle_rad), id),
            ArmCommand::Hold => (Command::Hold, self.next_id),
        };
        let kind = command.kind();
        if kind != CommandKind::Hold
            && let Err(e) = health(self.link.state(), now_ns, self.link_timeout_ns)
        {
            return Err(match e {
                ArmError::NotConnected | ArmError::NoPose | ArmError::LinkTimeout { .. } => {
                    ArmSendError::Disconnected
                }
                _ => ArmSendError::Rejected,
            });
        }
        self.next_id = self.next_id.max(id.saturating_add(1));
        if kind.is_tracked() {
            self.link
                .on_sent(SentUpdate::Sent(Sent::of(&command, id, now_ns)));
        }
        // The driver has caught the model up to `now_ns` before the cycle that sends.
        // The streamer does not answer a refused command; the model counts the refusal.
        if let Ok(Some(tr)) = self.model.command(command, now_ns) {
            self.report_transition(&tr);
        }
        Ok(())
    }
}

/// The release loop's arm: forwards to the simulated arm at the simulated time.
struct InProcessPort<'a> {
    arm: &'a RefCell<SimArm>,
    clock: &'a SimClock,
}

impl ArmPort for InProcessPort<'_> {
    fn send(&mut self, cmd: &ArmCommand) -> Result<(), ArmSendError> {
        self.arm.borrow_mut().send(cmd, self.clock.now_ns())
    }
}

/// Each new measured pose the client's receive core accepted, at its arrival time (the
/// client's arm state, in-process; as `session::adapters::PoseInbox`).
struct LatestPose<'a> {
    arm: &'a RefCell<SimArm>,
    seen_ns: u64,
}

impl Inbox<MeasuredPose> for LatestPose<'_> {
    fn take(&mut self) -> Option<MeasuredPose> {
        newer_pose(self.arm.borrow().link.state(), &mut self.seen_ns)
    }
}

/// The latest estimate, each once (the estimator service's seqlock, in-process).
struct LatestEstimate<'a>(&'a Cell<Option<Estimate>>);

impl Inbox<Estimate> for LatestEstimate<'_> {
    fn take(&mut self) -> Option<Estimate> {
        self.0.take()
    }
}

/// The camera and the estimator it feeds.
struct Vision<'a> {
    camera: CameraModel,
    start_ns: u64,
    latency_ns: u64,
    next_frame: u64,
    /// The next observation to arrive (in the camera's frame), and when.
    pending: (u64, Observation),
    /// The ingest's camera-to-arm registration, applied on arrival as in `run`.
    registration: Registration,
    estimator: Estimator,
    idle_ns: u64,
    last_update_ns: u64,
    latest: &'a Cell<Option<Estimate>>,
    tap: Tap<EstimatorItem>,
}

impl Vision<'_> {
    /// The next detected frame's arrival time and observation (the camera thread's draws,
    /// in its order).
    fn next_observation(
        camera: &mut CameraModel,
        start_ns: u64,
        latency_ns: u64,
        next_frame: &mut u64,
        truth: &impl Fn(u64) -> Pose,
    ) -> (u64, Observation) {
        loop {
            let frame = camera.frame(start_ns, *next_frame);
            *next_frame += 1;
            if frame.detected {
                let obs = camera.observe(frame.capture_ns, &truth(frame.capture_ns));
                return (frame.capture_ns + latency_ns, obs);
            }
        }
    }

    fn update(&mut self, t_ns: u64) {
        let estimate = *self.estimator.update(t_ns);
        self.tap.put(EstimatorItem::Estimate(estimate));
        self.latest.set(Some(estimate));
        self.last_update_ns = t_ns;
    }

    /// Arrivals and updates up to `t_ns`, in time order.
    fn catch_up(&mut self, t_ns: u64, truth: &impl Fn(u64) -> Pose) -> Result<(), PushError> {
        loop {
            let arrival = self.pending.0;
            let idle_at = self.last_update_ns.saturating_add(self.idle_ns);
            if arrival.min(idle_at) > t_ns {
                return Ok(());
            }
            if arrival <= idle_at {
                // The ingest drops (and counts) what the registration cannot map; the
                // simulated camera reports every axis, so this never drops here.
                if let Ok(obs) = self.registration.apply(self.pending.1) {
                    self.tap.put(EstimatorItem::Observation {
                        arrival_ns: arrival,
                        obs,
                    });
                    self.estimator.push(&obs)?;
                }
                self.update(arrival);
                self.pending = Self::next_observation(
                    &mut self.camera,
                    self.start_ns,
                    self.latency_ns,
                    &mut self.next_frame,
                    truth,
                );
            } else {
                self.update(idle_at);
            }
        }
    }
}

/// Runs one trial of the box `cfg` on simulated time, its parts simulated by `sim`.
pub fn run_trial(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    spec: &TrialSpec,
) -> Result<TrialResult, SimError> {
    run_trial_recorded(cfg, sim, spec, None, Channels::All).map(|(r, _)| r)
}

/// [`run_trial`], recorded to `record` (MCAP) when given, with `channels`.
pub fn run_trial_recorded(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    spec: &TrialSpec,
    record: Option<&Path>,
    channels: Channels,
) -> Result<(TrialResult, Option<RecordSummary>), SimError> {
    let TrialSpec {
        mode,
        seed,
        time_limit_s,
        ..
    } = *spec;
    // The platform: the commanded motion through the controller, CANopen master and drives.
    let platform = RefCell::new(
        SimPlatform::new(cfg, &sim.drives, START_NS)
            .map_err(|e| SimError::Platform(e.to_string()))?,
    );
    let pose_at = |t_ns: u64| platform.borrow_mut().pose_at(t_ns);
    let clock = SimClock::starting_at(START_NS);

    let TrialSim {
        arm: arm_cfg,
        camera: camera_cfg,
        grasp_seed,
    } = trial_sim(sim, seed)?;
    // The arm and the client's receive core.
    let src = cfg
        .dvrk
        .streamer_addr()
        .map_err(|(k, r)| SimError::config(&format!("dvrk.{k}"), r))?;
    let (completion_tx, completion_rx) =
        HeapRb::<CompletionEvent>::new(cfg.dvrk.completion_capacity.max(16)).split();
    let arm = RefCell::new(SimArm {
        model: SimArmModel::new(&arm_cfg, START_NS),
        link: LinkCore::new(src.ip(), s_to_ns(cfg.dvrk.command_timeout_s)),
        src,
        arm: cfg.dvrk.arm.clone(),
        t0_ns: START_NS,
        period_ns: s_to_ns(1.0 / arm_cfg.rate_hz).max(1),
        next_report_ns: START_NS,
        link_timeout_ns: s_to_ns(cfg.dvrk.link_timeout_s),
        rotation: ArmPose::from_translation([0.0; 3]).rotation,
        next_id: 1,
        buf: [0u8; MAX_DATAGRAM],
        completions: completion_tx,
        done: Vec::with_capacity(16),
        encode_error: None,
        arm_error: None,
    });
    let ready = {
        let mut a = arm.borrow_mut();
        a.catch_up(START_NS);
        if let Some(e) = a.encode_error.take() {
            return Err(e.into());
        }
        let pose = a.link.state().pose;
        a.rotation = pose.rotation;
        pose
    };

    // The camera and the estimator.
    let latest = Cell::new(None);
    let mut camera = CameraModel::new(&camera_cfg);
    let latency_ns = camera.latency_ns();
    let mut next_frame = 0;
    let pending =
        Vision::next_observation(&mut camera, START_NS, latency_ns, &mut next_frame, &pose_at);
    let mut vision = Vision {
        camera,
        start_ns: START_NS,
        latency_ns,
        next_frame,
        pending,
        registration: cfg.vision.registration,
        estimator: Estimator::new(cfg.estimator.clone())
            .map_err(|e| SimError::config("estimator", e))?,
        idle_ns: s_to_ns(cfg.estimator.missing_timeout_s / 4.0).max(1),
        last_update_ns: START_NS,
        latest: &latest,
        tap: Tap::off(),
    };

    // The task and the release loop.
    let (mut supervisor, step_rx) = Supervisor::new(
        spec.task,
        mode,
        &cfg.tasks,
        &sim.grasp,
        grasp_seed,
        START_NS,
        (START_NS, time_limit_s),
    );
    let mut sync = cfg.sync.clone();
    sync.mode = mode;
    supervisor.start();
    let (event_tx, mut events) = HeapRb::<SyncEvent>::new(sync.queue_capacity.max(4096)).split();
    let (failure_tx, mut failures) = HeapRb::<CommandFailure>::new(16).split();
    let arm_ready = Arc::new(AtomicBool::new(true));
    let scheduler = Scheduler::new(&sync, ready.translation, supervisor.centre())
        .map_err(|e| SimError::config(&format!("sync.{}", e.key), &e.reason))?;
    let (mut recorder, mut taps) = Recorder::start(record)?;
    if channels == Channels::All {
        platform.borrow_mut().record_into(&mut taps);
    }
    if let Some(r) = recorder.as_mut() {
        r.session(&SessionMsg {
            command: format!("sim {:?} {:?} seed {}", spec.task, mode, seed).to_lowercase(),
            clock: ClockKind::Simulated,
            start_ns: START_NS,
            pipeline: Some(PipelineMsg {
                estimator: cfg.estimator.clone(),
                sync: sync.clone(),
                arm_start_m: ready.translation,
                centre_m: supervisor.centre(),
            }),
        })?;
    }
    vision.tap = std::mem::replace(&mut taps.estimator, Tap::off());
    let inputs = ReleaseInputs {
        forecasts: taps.release.around(LatestEstimate(&latest)),
        completions: taps.release.around(CompletionInbox {
            events: completion_rx,
            failures: failure_tx,
            failures_dropped: 0,
        }),
        steps: taps.release.around(step_rx),
        measured: taps.release.around(LatestPose {
            arm: &arm,
            seen_ns: 0,
        }),
        arm_ready: Arc::clone(&arm_ready),
        stop: Arc::new(AtomicBool::new(false)),
    };
    let port = taps.release.around(InProcessPort {
        arm: &arm,
        clock: &clock,
    });
    let release_clock = taps.release.clock(&clock, Arc::clone(&arm_ready));
    let mut release = ReleaseLoop::<Estimate, _, _, _, _, _>::new(
        scheduler,
        inputs,
        port,
        event_tx,
        sync.poll_period_s,
    );

    let mut still = 0u32;
    while !supervisor.over() {
        let t = clock.now_ns();
        if supervisor.check_time(t) {
            break;
        }
        vision.catch_up(t, &pose_at)?;
        {
            let mut a = arm.borrow_mut();
            a.catch_up(t);
            taps.session.put(SessionItem::Arm(*a.link.state()));
            arm_ready.store(
                health(a.link.state(), t, a.link_timeout_ns).is_ok(),
                Ordering::Release,
            );
        }
        completions(&arm, &mut supervisor, t, &platform);
        if supervisor.over() {
            break;
        }
        release.cycle(&release_clock);
        while let Some(event) = events.try_pop() {
            taps.session.put(SessionItem::Decision(event));
            supervisor.on_event(&event);
        }
        completions(&arm, &mut supervisor, clock.now_ns(), &platform);
        if let Some(f) = failures.try_pop() {
            supervisor.stop(Stopped::ArmFailure(f.cause.to_string()));
        }
        if let Some(why) = arm.borrow().arm_error {
            supervisor.stop(Stopped::ArmFailure(format!(
                "the arm raised an error: {why}"
            )));
        }
        if let Some(fault) = platform.borrow().first_fault() {
            supervisor.stop(Stopped::PlatformFault(fault.line.clone()));
        }
        if let Some(e) = arm.borrow_mut().encode_error.take() {
            return Err(e.into());
        }
        if let Some(r) = recorder.as_mut() {
            r.drain()?;
        }
        still = if clock.now_ns() == t { still + 1 } else { 0 };
        if still > MAX_CYCLES_WITHOUT_TIME {
            return Err(SimError::Stalled { t_ns: t });
        }
    }
    let result = TrialResult::from(supervisor.finish(
        clock.now_ns(),
        ReleaseFigures {
            counters: *release.scheduler().counters(),
            lateness: release.lateness(),
            servo_delay: release.scheduler().servo_delay().summary(),
        },
    ));
    let summary = recorder.map(Recorder::finish).transpose()?;
    Ok((result, summary))
}

/// The simulated platform as the supervisor scores against it: FK of the simulated drives'
/// positions at the instant (always known: the platform is simulated up to the present).
struct SimView<'a>(&'a RefCell<SimPlatform>);

impl PlatformView for SimView<'_> {
    fn at(&mut self, at_ns: u64, _now_ns: u64) -> Option<PlatformAt> {
        let mut platform = self.0.borrow_mut();
        let since_start = ns_to_s(at_ns.saturating_sub(platform.start_ns()));
        Some(PlatformAt {
            pose: platform.pose_at(at_ns),
            basis: PoseBasis::DriveFeedback { age_ms: 0.0 },
            commanded: platform.profile().pose_at(since_start),
        })
    }
}

/// Hands the commands completed since the last look to the supervisor, which scores them.
fn completions(
    arm: &RefCell<SimArm>,
    supervisor: &mut Supervisor,
    now_ns: u64,
    platform: &RefCell<SimPlatform>,
) {
    for (id, tip, at_ns) in arm.borrow_mut().done.drain(..) {
        supervisor.completed(id, tip, at_ns);
    }
    supervisor.settle(now_ns, &mut SimView(platform));
}
