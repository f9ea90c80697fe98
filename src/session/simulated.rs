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
//! Time: the trial is the assembly's component list (`session::assembly`) on the one
//! scheduler (`session::component::run`) with a [`SimClock`]. The release loop and the
//! time limit set the pace: each release-loop process either sends (it runs again at once,
//! no time passes) or asks for its next wake (a release or one poll period), exactly as the
//! release thread's absolute-deadline sleep; the clock jumps there and every other part
//! catches up to it in list order (camera arrivals, estimator updates, arm transitions,
//! platform cycles, each at its own time) before the next cycle reads its inputs. Nothing
//! wakes the real release thread early either, so this is the threaded run's order of events
//! without its scheduling noise. A trial ends with its last step (where the release loop's
//! last sleep ended); stopping holds the arm if a step is active.
//!
//! Decisions: the [`Supervisor`] hears each release-loop event and each completion the arm
//! reported (with the tip reported with it), scored against the simulated drives' FK at its
//! instant (always known here: the platform is simulated up to the present), and stops the
//! trial on the reasons of `session::supervisor`; this runtime adds the facts only it has: an
//! error the simulated arm raised, a simulated drive fault.

use std::cell::{Cell, RefCell};
use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use ringbuf::traits::{Consumer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};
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
use crate::motion::Profile;
use crate::record::channels::{ClockKind, PipelineMsg, RegistrationMsg, SessionMsg};
use crate::record::tap::Recorded;
use crate::record::{
    Channels, EstimatorItem, RecordError, RecordSummary, Recorder, SessionItem, Tap, Taps,
};
use crate::rt::clock::{Clock, NS_PER_S, SimClock, ns_to_s, s_to_ns};
use crate::session::adapters::{CompletionInbox, newer_pose};
use crate::session::assembly::{Deadline, Part, Parts, Release, StepClock, assemble};
use crate::session::component::{self, Component, ComponentError, Failure, Next};
use crate::session::measured::PoseBasis;
use crate::session::outcome::TrialResult;
use crate::session::supervisor::{PlatformAt, PlatformView, ReleaseFigures, Supervisor};
use crate::session::task::{Stopped, Task};
use crate::sim::camera::{CameraConfig, CameraModel};
use crate::sim::platform::SimPlatform;
use crate::sim::settings::SimSettings;
use crate::sync::{
    ArmCommand, ArmPort, ArmSendError, Inbox, MeasuredPose, Mode, ReleaseInputs, ReleaseLoop,
    ReleaseReport, Scheduler, Step, SyncConfig, SyncEvent,
};
use crate::vision::Observation;
use crate::vision::registration::Registration;

/// Simulated time of the profile's t = 0 (not 0: a zero arrival time means "never" to the
/// link).
const START_NS: u64 = NS_PER_S;

/// Why a trial could not be run.
#[derive(Debug, Error)]
pub enum SimError {
    #[error("{key}: {reason}")]
    Config { key: String, reason: String },
    #[error("an arm report could not be encoded: {0}")]
    Encode(#[from] EncodeError),
    #[error("the simulated platform: {0}")]
    Platform(String),
    #[error("{0}")]
    Component(#[from] ComponentError),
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
    /// The next observation to arrive (in the camera's frame), and when (from the start on).
    pending: Option<(u64, Observation)>,
    /// The ingest's camera-to-arm registration, applied on arrival as in `run`.
    registration: Registration,
    estimator: Estimator,
    idle_ns: u64,
    last_update_ns: u64,
    latest: &'a Cell<Option<Estimate>>,
    tap: Tap<EstimatorItem>,
    /// What the camera sees: FK of the simulated drives.
    platform: &'a RefCell<SimPlatform>,
}

impl Vision<'_> {
    /// The next detected frame's arrival time and observation (the camera thread's draws,
    /// in its order).
    fn next_observation(&mut self) -> (u64, Observation) {
        loop {
            let frame = self.camera.frame(self.start_ns, self.next_frame);
            self.next_frame += 1;
            if frame.detected {
                let truth = self.platform.borrow_mut().pose_at(frame.capture_ns);
                let obs = self.camera.observe(frame.capture_ns, &truth);
                return (frame.capture_ns + self.latency_ns, obs);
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
    fn catch_up(&mut self, t_ns: u64) -> Result<(), PushError> {
        while let Some((arrival, observation)) = self.pending {
            let idle_at = self.last_update_ns.saturating_add(self.idle_ns);
            if arrival.min(idle_at) > t_ns {
                break;
            }
            if arrival <= idle_at {
                // The ingest drops (and counts) what the registration cannot map; the
                // simulated camera reports every axis, so this never drops here.
                if let Ok(obs) = self.registration.apply(observation) {
                    self.tap.put(EstimatorItem::Observation {
                        arrival_ns: arrival,
                        raw: observation,
                    });
                    self.estimator.push(&obs)?;
                }
                self.update(arrival);
                self.pending = Some(self.next_observation());
            } else {
                self.update(idle_at);
            }
        }
        Ok(())
    }
}

impl Component for Vision<'_> {
    fn name(&self) -> &'static str {
        Part::Vision.name()
    }

    fn start(&mut self, _now_ns: u64) -> Result<Next, ComponentError> {
        self.pending = Some(self.next_observation());
        Ok(Next::EachStep)
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        self.catch_up(now_ns).map_err(|e| {
            ComponentError::fault(
                self.name(),
                format!("the estimator refused a camera observation: {e}"),
            )
        })?;
        Ok(Next::EachStep)
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        Ok(())
    }
}

/// The simulated arm as the release loop sees it: caught up to each step, its state
/// recorded and its health the release loop's ready flag.
struct ArmPart<'a> {
    arm: &'a RefCell<SimArm>,
    session: &'a RefCell<Tap<SessionItem>>,
    arm_ready: Arc<AtomicBool>,
}

impl Component for ArmPart<'_> {
    fn name(&self) -> &'static str {
        Part::Arm.name()
    }

    fn start(&mut self, _now_ns: u64) -> Result<Next, ComponentError> {
        Ok(Next::EachStep)
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        let mut a = self.arm.borrow_mut();
        if let Some(e) = a.encode_error.take() {
            return Err(ComponentError::fault(
                self.name(),
                format!("an arm report could not be encoded: {e}"),
            ));
        }
        a.catch_up(now_ns);
        self.session
            .borrow_mut()
            .put(SessionItem::Arm(*a.link.state()));
        self.arm_ready.store(
            health(a.link.state(), now_ns, a.link_timeout_ns).is_ok(),
            Ordering::Release,
        );
        Ok(Next::EachStep)
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        Ok(())
    }
}

/// Hands the commands the arm completed since the last look to the supervisor, which
/// scores them against the simulated drives' FK.
fn completions(
    arm: &RefCell<SimArm>,
    supervisor: &RefCell<Supervisor>,
    now_ns: u64,
    platform: &RefCell<SimPlatform>,
) -> Next {
    let mut supervisor = supervisor.borrow_mut();
    for (id, tip, at_ns) in arm.borrow_mut().done.drain(..) {
        supervisor.completed(id, tip, at_ns);
    }
    supervisor.settle(now_ns, &mut SimView(platform));
    if supervisor.over() {
        Next::Finished
    } else {
        Next::EachStep
    }
}

/// The contacts the arm completed → the task, before the release loop decides (a contact may
/// stop the trial).
struct Scorer<'a> {
    arm: &'a RefCell<SimArm>,
    supervisor: &'a RefCell<Supervisor>,
    platform: &'a RefCell<SimPlatform>,
}

impl Component for Scorer<'_> {
    fn name(&self) -> &'static str {
        Part::Scorer.name()
    }

    fn start(&mut self, _now_ns: u64) -> Result<Next, ComponentError> {
        Ok(Next::EachStep)
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        Ok(completions(
            self.arm,
            self.supervisor,
            now_ns,
            self.platform,
        ))
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        Ok(())
    }
}

/// The release loop's events and failed commands → the task; the arm's raised error stops it.
struct SupervisorPart<'a> {
    arm: &'a RefCell<SimArm>,
    supervisor: &'a RefCell<Supervisor>,
    platform: &'a RefCell<SimPlatform>,
    events: HeapCons<SyncEvent>,
    failures: HeapCons<CommandFailure>,
    session: &'a RefCell<Tap<SessionItem>>,
}

impl Component for SupervisorPart<'_> {
    fn name(&self) -> &'static str {
        Part::Supervisor.name()
    }

    fn start(&mut self, _now_ns: u64) -> Result<Next, ComponentError> {
        self.supervisor.borrow_mut().start();
        Ok(Next::EachStep)
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        while let Some(event) = self.events.try_pop() {
            self.session.borrow_mut().put(SessionItem::Decision(event));
            self.supervisor.borrow_mut().on_event(&event);
        }
        completions(self.arm, self.supervisor, now_ns, self.platform);
        let mut supervisor = self.supervisor.borrow_mut();
        if let Some(f) = self.failures.try_pop() {
            supervisor.stop(Stopped::ArmFailure(f.cause.to_string()));
        }
        if let Some(why) = self.arm.borrow().arm_error {
            supervisor.stop(Stopped::ArmFailure(format!(
                "the arm raised an error: {why}"
            )));
        }
        Ok(if supervisor.over() {
            Next::Finished
        } else {
            Next::EachStep
        })
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        Ok(())
    }
}

/// The simulated platform's drive faults stop the trial (the platform itself is simulated on
/// demand, up to the instant the camera or the scorer asks about).
struct PlatformPart<'a> {
    platform: &'a RefCell<SimPlatform>,
    supervisor: &'a RefCell<Supervisor>,
}

impl Component for PlatformPart<'_> {
    fn name(&self) -> &'static str {
        Part::Platform.name()
    }

    fn start(&mut self, _now_ns: u64) -> Result<Next, ComponentError> {
        Ok(Next::EachStep)
    }

    fn process(&mut self, _now_ns: u64) -> Result<Next, ComponentError> {
        let Some(fault) = self.platform.borrow().first_fault().map(|f| f.line.clone()) else {
            return Ok(Next::EachStep);
        };
        self.supervisor
            .borrow_mut()
            .stop(Stopped::PlatformFault(fault));
        Ok(Next::Finished)
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        Ok(())
    }
}

/// The recording: the session's header at the start, the taps drained at each step.
struct RecorderPart<'a> {
    recorder: &'a RefCell<Option<Recorder>>,
    session: Option<SessionMsg>,
}

impl Component for RecorderPart<'_> {
    fn name(&self) -> &'static str {
        Part::Recorder.name()
    }

    fn start(&mut self, _now_ns: u64) -> Result<Next, ComponentError> {
        if let (Some(r), Some(msg)) = (self.recorder.borrow_mut().as_mut(), self.session.take()) {
            r.session(&msg)
                .map_err(|e| ComponentError::fault(self.name(), e))?;
        }
        Ok(Next::EachStep)
    }

    fn process(&mut self, _now_ns: u64) -> Result<Next, ComponentError> {
        if let Some(r) = self.recorder.borrow_mut().as_mut() {
            r.drain()
                .map_err(|e| ComponentError::fault(self.name(), e))?;
        }
        Ok(Next::EachStep)
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        Ok(())
    }
}

/// The release loop of the simulated runtime.
type SimRelease<'a> = Release<
    Estimate,
    Recorded<LatestEstimate<'a>>,
    Recorded<CompletionInbox>,
    Recorded<HeapCons<Step>>,
    Recorded<LatestPose<'a>>,
    Recorded<InProcessPort<'a>>,
>;

/// What one simulated trial's components share (each borrows what it reads or drives).
struct SimTrial {
    clock: SimClock,
    platform: RefCell<SimPlatform>,
    arm: RefCell<SimArm>,
    supervisor: RefCell<Supervisor>,
    latest: Cell<Option<Estimate>>,
    arm_ready: Arc<AtomicBool>,
    session: RefCell<Tap<SessionItem>>,
    recorder: RefCell<Option<Recorder>>,
    report: Arc<OnceLock<ReleaseReport>>,
}

/// What the simulated parts are made of, each taken by the one part that owns it.
struct SimParts<'a> {
    t: &'a SimTrial,
    p: SimPieces<'a>,
}

/// The pieces of [`SimParts`] besides the shared state.
struct SimPieces<'a> {
    cfg: &'a FirmwareConfig,
    spec: TrialSpec,
    camera: Option<CameraConfig>,
    estimator: Option<Estimator>,
    scheduler: Option<Scheduler>,
    sync: SyncConfig,
    ready: ArmPose,
    taps: Taps,
    step_rx: Option<HeapCons<Step>>,
    completion_rx: Option<HeapCons<CompletionEvent>>,
    release_rings: Option<(HeapProd<SyncEvent>, HeapProd<CommandFailure>)>,
    supervisor_rings: Option<(HeapCons<SyncEvent>, HeapCons<CommandFailure>)>,
}

/// A part asked for twice.
fn made_twice(part: Part) -> ComponentError {
    ComponentError::fault(part.name(), "asked for twice")
}

impl<'a> SimParts<'a> {
    fn release(&mut self) -> Result<SimRelease<'a>, ComponentError> {
        let t = self.t;
        let twice = || made_twice(Part::Release);
        let (event_tx, failure_tx) = self.p.release_rings.take().ok_or_else(twice)?;
        let tap = &self.p.taps.release;
        let inputs = ReleaseInputs {
            forecasts: tap.around(LatestEstimate(&t.latest)),
            completions: tap.around(CompletionInbox {
                events: self.p.completion_rx.take().ok_or_else(twice)?,
                failures: failure_tx,
                failures_dropped: 0,
            }),
            steps: tap.around(self.p.step_rx.take().ok_or_else(twice)?),
            measured: tap.around(LatestPose {
                arm: &t.arm,
                seen_ns: 0,
            }),
            arm_ready: Arc::clone(&t.arm_ready),
            stop: Arc::new(AtomicBool::new(false)),
        };
        let port = tap.around(InProcessPort {
            arm: &t.arm,
            clock: &t.clock,
        });
        let step = Arc::new(StepClock::default());
        let clock = tap.clock(Arc::clone(&step), Arc::clone(&t.arm_ready));
        let lp = ReleaseLoop::new(
            self.p.scheduler.take().ok_or_else(twice)?,
            inputs,
            port,
            event_tx,
            self.p.sync.poll_period_s,
        );
        Ok(Release::new(lp, step, clock, Arc::clone(&t.report)))
    }
}

impl<'a> Parts<'a> for SimParts<'a> {
    fn part(&mut self, part: Part) -> Result<Box<dyn Component + 'a>, ComponentError> {
        let t = self.t;
        Ok(match part {
            Part::Deadline => Box::new(Deadline {
                supervisor: &t.supervisor,
            }),
            Part::Vision => {
                let twice = || made_twice(part);
                let camera = CameraModel::new(&self.p.camera.take().ok_or_else(twice)?);
                Box::new(Vision {
                    latency_ns: camera.latency_ns(),
                    camera,
                    start_ns: START_NS,
                    next_frame: 0,
                    pending: None,
                    registration: self.p.cfg.vision.registration,
                    estimator: self.p.estimator.take().ok_or_else(twice)?,
                    idle_ns: s_to_ns(self.p.cfg.estimator.missing_timeout_s / 4.0).max(1),
                    last_update_ns: START_NS,
                    latest: &t.latest,
                    tap: std::mem::replace(&mut self.p.taps.estimator, Tap::off()),
                    platform: &t.platform,
                })
            }
            Part::Arm => Box::new(ArmPart {
                arm: &t.arm,
                session: &t.session,
                arm_ready: Arc::clone(&t.arm_ready),
            }),
            Part::Scorer => Box::new(Scorer {
                arm: &t.arm,
                supervisor: &t.supervisor,
                platform: &t.platform,
            }),
            Part::Release => Box::new(self.release()?),
            Part::Supervisor => {
                let (events, failures) = self
                    .p
                    .supervisor_rings
                    .take()
                    .ok_or_else(|| made_twice(part))?;
                Box::new(SupervisorPart {
                    arm: &t.arm,
                    supervisor: &t.supervisor,
                    platform: &t.platform,
                    events,
                    failures,
                    session: &t.session,
                })
            }
            Part::Platform => Box::new(PlatformPart {
                platform: &t.platform,
                supervisor: &t.supervisor,
            }),
            Part::Recorder => Box::new(RecorderPart {
                recorder: &t.recorder,
                session: Some(SessionMsg {
                    command: format!(
                        "sim {:?} {:?} seed {}",
                        self.p.spec.task, self.p.spec.mode, self.p.spec.seed
                    )
                    .to_lowercase(),
                    clock: ClockKind::Simulated,
                    start_ns: START_NS,
                    pipeline: Some(PipelineMsg {
                        estimator: self.p.cfg.estimator.clone(),
                        sync: self.p.sync.clone(),
                        arm_start_m: self.p.ready.translation,
                        centre_m: t.supervisor.borrow().centre(),
                        registration: RegistrationMsg::of(&self.p.cfg.vision.registration),
                    }),
                }),
            }),
        })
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

/// The shared state of a trial of `spec` and the pieces its parts are made of, the
/// configuration checked.
fn prepare<'a>(
    cfg: &'a FirmwareConfig,
    sim: &SimSettings,
    spec: &TrialSpec,
    record: Option<&Path>,
    channels: Channels,
) -> Result<(SimTrial, SimPieces<'a>), SimError> {
    let TrialSpec {
        mode,
        seed,
        time_limit_s,
        ..
    } = *spec;
    // The platform: the commanded motion through the controller, CANopen master and drives.
    let mut platform = SimPlatform::new(cfg, &sim.drives, START_NS)
        .map_err(|e| SimError::Platform(e.to_string()))?;
    let TrialSim {
        arm: arm_cfg,
        camera,
        grasp_seed,
    } = trial_sim(sim, seed)?;
    // The arm and the client's receive core, the arm on and reporting from the start.
    let src = cfg
        .dvrk
        .streamer_addr()
        .map_err(|(k, r)| SimError::config(&format!("dvrk.{k}"), r))?;
    let (completion_tx, completion_rx) =
        HeapRb::<CompletionEvent>::new(cfg.dvrk.completion_capacity.max(16)).split();
    let mut arm = SimArm {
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
    };
    arm.catch_up(START_NS);
    if let Some(e) = arm.encode_error.take() {
        return Err(e.into());
    }
    let ready = arm.link.state().pose;
    arm.rotation = ready.rotation;

    let estimator =
        Estimator::new(cfg.estimator.clone()).map_err(|e| SimError::config("estimator", e))?;
    let (supervisor, step_rx) = Supervisor::new(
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
    let (event_tx, events) = HeapRb::<SyncEvent>::new(sync.queue_capacity.max(4096)).split();
    let (failure_tx, failures) = HeapRb::<CommandFailure>::new(16).split();
    let scheduler = Scheduler::new(&sync, ready.translation, supervisor.centre())
        .map_err(|e| SimError::config(&format!("sync.{}", e.key), &e.reason))?;
    let (recorder, mut taps) = Recorder::start(record)?;
    if channels == Channels::All {
        platform.record_into(&mut taps);
    }
    let trial = SimTrial {
        clock: SimClock::starting_at(START_NS),
        platform: RefCell::new(platform),
        arm: RefCell::new(arm),
        supervisor: RefCell::new(supervisor),
        latest: Cell::new(None),
        arm_ready: Arc::new(AtomicBool::new(true)),
        session: RefCell::new(std::mem::replace(&mut taps.session, Tap::off())),
        recorder: RefCell::new(recorder),
        report: Arc::new(OnceLock::new()),
    };
    let pieces = SimPieces {
        cfg,
        spec: *spec,
        camera: Some(camera),
        estimator: Some(estimator),
        scheduler: Some(scheduler),
        sync,
        ready,
        taps,
        step_rx: Some(step_rx),
        completion_rx: Some(completion_rx),
        release_rings: Some((event_tx, failure_tx)),
        supervisor_rings: Some((events, failures)),
    };
    Ok((trial, pieces))
}

/// The simulated runtime's component list for a trial, from the one assembly.
fn sim_list<'a>(
    trial: &'a SimTrial,
    pieces: SimPieces<'a>,
) -> Result<Vec<Box<dyn Component + 'a>>, ComponentError> {
    assemble(&mut SimParts {
        t: trial,
        p: pieces,
    })
}

/// The names of the components a simulated trial of `spec` runs, in their order (what
/// [`run_trial`] assembles; the real-time runtime's are `session::realtime::component_names`).
pub fn component_names(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    spec: &TrialSpec,
) -> Result<Vec<&'static str>, SimError> {
    let (trial, pieces) = prepare(cfg, sim, spec, None, Channels::All)?;
    let list = sim_list(&trial, pieces)?;
    Ok(list.iter().map(|c| c.name()).collect())
}

/// [`run_trial`], recorded to `record` (MCAP) when given, with `channels`.
pub fn run_trial_recorded(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    spec: &TrialSpec,
    record: Option<&Path>,
    channels: Channels,
) -> Result<(TrialResult, Option<RecordSummary>), SimError> {
    let (trial, pieces) = prepare(cfg, sim, spec, record, channels)?;
    let ended =
        sim_list(&trial, pieces).and_then(|mut list| component::run(&mut list, &trial.clock));
    let end_ns = match ended {
        Ok(ended) => ended.step_end_ns,
        Err(ComponentError {
            failure: Failure::Stop(why),
            ..
        }) => {
            trial.supervisor.borrow_mut().stop(why);
            trial.clock.now_ns()
        }
        Err(e) => return Err(e.into()),
    };
    let Some(release) = trial.report.get().copied() else {
        return Err(
            ComponentError::fault(Part::Release.name(), "stopped before it started").into(),
        );
    };
    let result = TrialResult::from(trial.supervisor.into_inner().finish(
        end_ns,
        ReleaseFigures {
            counters: release.counters,
            lateness: release.lateness,
            servo_delay: release.servo_delay,
        },
    ));
    let summary = trial
        .recorder
        .into_inner()
        .map(Recorder::finish)
        .transpose()?;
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
