//! The real-time runtime: one trial of the assembly on threads and CLOCK_MONOTONIC. [`run`]
//! starts the platform's RT loop (`session::platform`) and, once it runs, the trial beside
//! it; then ramps the platform home. The trial is the assembly's component list
//! (`session::assembly`) on the one scheduler (`session::component::run`) on this thread,
//! every [`DRIVER_PERIOD`]: each part is a thin adapter over what talks to the real peer.
//! Starting them spawns the estimator service, the simulated camera (when configured), the
//! dVRK link and the release thread (the shared `Release` component through
//! `spawn_component`, SCHED_FIFO just below the platform loop, off its CPU); processing them
//! beats the pipeline threads' heartbeats ([`ProgressWatch`]), feeds the [`Supervisor`] the
//! arm's health, failed commands, the release loop's events and each contact (scored against
//! FK of the drives' feedback once it is in, [`MeasuredPlatform`]), and stops the trial on
//! what the supervisor decides or on what only this runtime has: a pipeline thread that
//! ended, the safety latch, a stop signal. The same release loop, task and supervisor run on
//! simulated time in `session::simulated`.
//!
//! Real-time rules: the release thread runs `Release::process` with non-blocking inboxes
//! and port (`session::adapters`); nothing here runs on it or on the platform's RT thread.
//! The supervisor thread is not real-time: it allocates, and shows its lines and the arm's
//! warnings through [`Show`] (the shell's console).

use std::cell::{Cell, RefCell};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ringbuf::traits::{Consumer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};

use crate::can::Backend;
use crate::can::config::SimFault;
use crate::config::{FirmwareConfig, PeerBackend};
use crate::counters::Counter;
use crate::dvrk::{self, ArmClient, ArmPose, CommandFailure, CounterReader, StateReader};
use crate::estimator::service::EstimatorService;
use crate::estimator::{Estimate, LockState};
use crate::kinematics::Pose;
use crate::motion::{Profile, Ramped};
use crate::record::channels::{ClockKind, PipelineMsg, RegistrationMsg, SessionMsg};
use crate::record::tap::Recorded;
use crate::record::{
    EstimatorItem, RecordSummary, Recorder, RecorderThread, ReleaseTap, SessionItem, Tap, Taps,
    sample_platform,
};
use crate::rt::clock::{Clock, MonotonicClock, NS_PER_S, duration_to_ns, ns_to_s, s_to_ns};
use crate::rt::controller::StopLevel;
use crate::rt::periodic::LoopCounters;
use crate::rt::setup::{RtReport, RtSettings};
use crate::rt::signals::PROCESS_STOP;
use crate::rt::sink::FeedbackReader;
use crate::safety::{Latch, ProgressWatch, Source};
use crate::session::adapters::{CompletionInbox, DvrkPort, EstimateInbox, PoseInbox};
use crate::session::assembly::{Deadline, Part, Parts, Release, StepClock, assemble};
use crate::session::component::{self, Component, ComponentError, Failure, Next, spawn_component};
use crate::session::error::TrialError;
use crate::session::measured::MeasuredPlatform;
use crate::session::outcome::{DvrkSummary, RunSummary};
use crate::session::platform::{
    MAX_LATENCY_US, PlatformOutcome, PlatformSpec, Shared, rt_settings, run_loop,
};
use crate::session::show::Show;
use crate::session::supervisor::{PlatformAt, PlatformView, ReleaseFigures, Supervisor};
use crate::session::task::{Contact, Stopped, Task};
use crate::sim::camera;
use crate::sim::settings::{SimParts, SimSettings};
use crate::sync::thread::Inbox;
use crate::sync::{ReleaseInputs, ReleaseLoop, ReleaseReport, Scheduler, Step, SyncEvent};
use crate::vision::validate::DropCounters;

/// How long the platform loop may take to boot the drives and start.
const PLATFORM_START_TIMEOUT: Duration = Duration::from_secs(15);
/// How often the supervisor looks at events, the arm's health and the clock.
pub const DRIVER_PERIOD: Duration = Duration::from_millis(5);
/// The shortest heartbeat timeout of a pipeline thread; each gets at least four of its own
/// iteration periods (SAFETY.md, "Supervisor").
const MIN_STALL_TIMEOUT_S: f64 = 1.0;

/// What the trial does.
#[derive(Debug, Clone, Copy)]
struct TrialSpec {
    task: Task,
    /// Wall seconds after which an unfinished trial is stopped.
    time_limit_s: f64,
    /// The CAN backend is the simulated bus (`[drives] inject` applies).
    simulated_bus: bool,
}

/// The platform as the trial sees it: the commanded motion, and the drives' feedback when
/// the link publishes it (canopen-csp).
struct Platform<'a> {
    commanded: &'a Arc<Ramped>,
    feedback: Option<FeedbackReader>,
}

/// The release thread's forecast inbox, counting its polls: the release loop takes from it
/// at least once per `sync.poll_period_s`, so the count is the thread's progress for the
/// supervisor. An injected `release-stall` (`[drives] inject`, sim backend) blocks the
/// thread here, from `at_s` after the profile's t = 0 for `for_s`, or until the trial stops.
struct Polled<I> {
    inner: I,
    polls: Arc<Counter>,
    stall: Option<(u64, u64)>,
    stop: Arc<AtomicBool>,
}

impl<F, I: Inbox<F>> Inbox<F> for Polled<I> {
    fn take(&mut self) -> Option<F> {
        self.polls.incr();
        if let Some((from, until)) = self.stall
            && MonotonicClock.now_ns() >= from
        {
            self.stall = None;
            while MonotonicClock.now_ns() < until && !self.stop.load(Ordering::Acquire) {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        self.inner.take()
    }
}

/// An injected stall (`[drives] inject`, sim backend) of the std thread named `thread`:
/// from `from` until `until` (CLOCK_MONOTONIC ns).
#[derive(Debug, Clone, Copy)]
struct ThreadStall {
    thread: &'static str,
    from: u64,
    until: u64,
}

/// The clock of the estimator service's threads and the dVRK receiver: CLOCK_MONOTONIC,
/// except that a thread a [`ThreadStall`] names blocks in the first read that falls in the
/// stall's window, until its end or until the trial stops. The stalls are fixed at start and
/// the thread's name is looked at only inside a window: a read allocates nothing.
#[derive(Clone)]
struct PipelineClock {
    stalls: Arc<[ThreadStall]>,
    stop: Arc<AtomicBool>,
}

impl PipelineClock {
    fn now_ns(&self) -> u64 {
        let t = MonotonicClock.now_ns();
        for s in self.stalls.iter() {
            if (s.from..s.until).contains(&t) && std::thread::current().name() == Some(s.thread) {
                while MonotonicClock.now_ns() < s.until && !self.stop.load(Ordering::Acquire) {
                    std::thread::sleep(Duration::from_millis(10));
                }
                return MonotonicClock.now_ns();
            }
        }
        t
    }
}

/// The drives' feedback as the supervisor scores against it: FK of it around the instant
/// once it is in, the commanded pose where it cannot be had.
struct MeasuredView<'a, F: Fn(u64) -> Pose> {
    measured: &'a mut MeasuredPlatform,
    commanded: F,
}

impl<F: Fn(u64) -> Pose> PlatformView for MeasuredView<'_, F> {
    fn at(&mut self, at_ns: u64, now_ns: u64) -> Option<PlatformAt> {
        if !self.measured.settled(at_ns, now_ns) {
            return None;
        }
        let commanded = (self.commanded)(at_ns);
        let (pose, basis) = self.measured.pose_at(at_ns, commanded);
        Some(PlatformAt {
            pose,
            basis,
            commanded,
        })
    }
}

/// What `intersync run` runs: `profile` on the platform and one trial of `task`, stopped after `time_limit_s` wall
/// seconds, on the CAN backend `can` (the configured one when `None`), recorded to `record`
/// (MCAP) when given.
pub struct RunSpec<'a> {
    /// The checked profile (`session::platform::checked_profile`).
    pub profile: Ramped,
    pub task: Task,
    pub time_limit_s: f64,
    pub can: Option<&'a Backend>,
    /// Refuse to start without SCHED_FIFO and mlockall (or `rt.require_rt`).
    pub require_rt: bool,
    pub record: Option<&'a Path>,
    /// The simulator's settings the simulated parts (drives, camera, arm, the debridement
    /// grasp) read ([`crate::sim::settings::SimSource::parts`]); a real part reads none.
    pub sim: &'a SimParts,
}

/// What a run produced: how the platform ran, and the trial's summary (with what was
/// recorded) or why the trial could not be run.
pub struct RunReport {
    pub platform: PlatformOutcome,
    pub trial: Result<RunSummary, TrialError>,
    pub recorded: Option<RecordSummary>,
}

/// `intersync run`: starts the platform loop (its own thread, SCHED_FIFO on the RT CPU,
/// every other thread kept off that CPU), waits until it runs, runs one trial beside it on
/// the process's one safety latch (the loop ramps home, or quick-stops for a drive-side
/// source, when it trips), then asks the platform to ramp home and joins it. Lines and the
/// status go to `show`. Fails when the platform could not be run (or the recording not
/// started); a trial that could not be run is in [`RunReport::trial`], after the platform
/// went home.
pub fn run(
    cfg: &FirmwareConfig,
    spec: RunSpec<'_>,
    show: &'static dyn Show,
) -> Result<RunReport, TrialError> {
    let RunSpec {
        profile,
        task,
        time_limit_s,
        can,
        require_rt,
        record,
        sim,
    } = spec;
    // The commanded motion, for scoring and for the simulated camera (the builds are
    // deterministic: the same profile the platform runs).
    let truth = Arc::new(cfg.motion.build(None, None).map_err(TrialError::input)?);
    let counters = LoopCounters::default();
    let settings = rt_settings(cfg, require_rt);
    let latch = Arc::new(Latch::new());
    // The RT CPU carries only the RT loop: every thread started from here inherits this.
    if let Some(cpu) = settings.cpu {
        crate::rt::setup::keep_current_thread_off_cpu(cpu);
    }
    let (recorder, mut taps) = Recorder::start(record).map_err(TrialError::system)?;
    let mut platform_tap = std::mem::replace(&mut taps.platform, Tap::off());
    let link_taps = taps.can_link();
    let sampled = AtomicBool::new(false);
    let feedback = OnceLock::new();
    let trial_spec = TrialSpec {
        task,
        time_limit_s,
        simulated_bus: *can.unwrap_or(&cfg.can.backend) == Backend::Sim,
    };
    let (platform, trial) = std::thread::scope(|scope| {
        let sampler = recorder.is_some().then(|| {
            scope.spawn(|| sample_platform(&counters, &latch, &mut platform_tap, &sampled))
        });
        let platform = scope.spawn(|| {
            run_loop(
                cfg,
                PlatformSpec {
                    profile,
                    can,
                    drives: &sim.drives,
                    settings,
                    period_ns: cfg.rt.period_ns(),
                    max_latency_us: MAX_LATENCY_US,
                },
                Shared {
                    counters: &counters,
                    latch: latch.clone(),
                    feedback: Some(&feedback),
                    link: link_taps,
                },
                show,
            )
        });
        let started = Instant::now();
        while counters.start_ns.load(Ordering::Acquire) == 0
            && !platform.is_finished()
            && started.elapsed() < PLATFORM_START_TIMEOUT
        {
            std::thread::sleep(DRIVER_PERIOD);
        }
        let start_ns = counters.start_ns.load(Ordering::Acquire);
        let trial = if start_ns == 0 {
            Err(TrialError::system("the platform loop did not start"))
        } else {
            trial(
                cfg,
                sim,
                &trial_spec,
                Platform {
                    commanded: &truth,
                    feedback: feedback.get().cloned(),
                },
                settings,
                start_ns,
                &latch,
                (recorder, taps),
                show,
            )
        };
        // The trial is over: ramp home. Never a second request, which would quick-stop.
        PROCESS_STOP.request_ramp();
        let outcome = platform
            .join()
            .map_err(|_| TrialError::system("the platform thread panicked"))?;
        sampled.store(true, Ordering::Release);
        let sampler = sampler.map_or(Ok(()), |s| {
            s.join()
                .map_err(|_| TrialError::system("the platform sampler panicked"))
        });
        Ok::<_, TrialError>((outcome?, sampler.and(trial)))
    })?;
    let (trial, recorded) = match trial {
        Ok((mut summary, Some(r))) => match r.finish() {
            Ok(recorded) => {
                summary.recorded = Some(recorded.stats);
                (Ok(summary), Some(recorded))
            }
            Err(e) => (Err(TrialError::system(e)), None),
        },
        Ok((summary, None)) => (Ok(summary), None),
        Err(e) => (Err(e), None),
    };
    Ok(RunReport {
        platform,
        trial,
        recorded,
    })
}

/// What the parts of one real-time trial share; they all run on the supervisor thread
/// (the release loop's own thread runs the shared [`Release`] component, through
/// [`spawn_component`]).
struct RtTrial<'a> {
    cfg: &'a FirmwareConfig,
    sim: &'a SimParts,
    spec: &'a TrialSpec,
    /// The profile's t = 0.
    start_ns: u64,
    platform_rt: RtSettings,
    truth: Platform<'a>,
    latch: &'a Latch,
    show: &'a dyn Show,
    supervisor: RefCell<Supervisor>,
    /// Ends the release thread, and any injected stall.
    stop: Arc<AtomicBool>,
    /// The pipeline threads' clock (with the injected stalls).
    clock: PipelineClock,
    arm_ready: Arc<AtomicBool>,
    session: RefCell<Tap<SessionItem>>,
    /// The vision part's estimator service, once started.
    service: RefCell<Option<EstimatorService>>,
    /// The arm part's client (until the release part takes it), its state and ready pose.
    client: RefCell<Option<ArmClient>>,
    arm_state: RefCell<Option<StateReader>>,
    ready: Cell<Option<ArmPose>>,
    report: Arc<OnceLock<ReleaseReport>>,
    vision: Cell<Option<DropCounters>>,
    dvrk: RefCell<Option<DvrkSummary>>,
    recorder: RefCell<Option<Recorder>>,
    recorder_thread: RefCell<Option<RecorderThread>>,
}

impl RtTrial<'_> {
    fn measured_platform(&self) -> MeasuredPlatform {
        MeasuredPlatform::new(
            self.truth.feedback.clone(),
            &self.cfg.platform,
            &self.cfg.can.canopen_csp,
            self.cfg.rt.period_ns(),
        )
    }

    /// From `at_s` after the profile's t = 0, for `for_s` or to the end: the injected `fault`
    /// (`[drives] inject`, sim backend).
    fn stall_window(&self, fault: SimFault) -> Option<(u64, u64)> {
        stall_window(self.sim, self.spec, self.start_ns, fault)
    }

    fn watch(
        &self,
        source: Source,
        timeout_ns: u64,
        now_ns: u64,
    ) -> Result<ProgressWatch<'_>, ComponentError> {
        ProgressWatch::new(self.latch, source, timeout_ns, now_ns).ok_or_else(|| {
            ComponentError::fault("heartbeat", "no free heartbeat slot in the safety latch")
        })
    }
}

/// From `at_s` after the profile's t = 0 (`start_ns`), for `for_s` or to the end: the
/// injected `fault` (`[drives] inject`, sim backend only).
fn stall_window(
    sim: &SimParts,
    spec: &TrialSpec,
    start_ns: u64,
    fault: SimFault,
) -> Option<(u64, u64)> {
    sim.drives
        .inject
        .iter()
        .find(|i| spec.simulated_bus && i.fault == fault)
        .map(|i| {
            let from = start_ns.saturating_add(s_to_ns(i.at_s));
            (
                from,
                i.for_s
                    .map_or(u64::MAX, |d| from.saturating_add(s_to_ns(d))),
            )
        })
}

/// The heartbeat timeout of a pipeline thread iterating every `period_s`.
fn stall_timeout(period_s: f64) -> u64 {
    s_to_ns((4.0 * period_s).max(MIN_STALL_TIMEOUT_S))
}

/// The supervisor thread's next look.
fn next_look(now_ns: u64) -> Next {
    Next::At(now_ns.saturating_add(duration_to_ns(DRIVER_PERIOD)))
}

/// A pipeline thread that ended early (a panic: none ends on its own) trips the latch and
/// stops the trial.
fn ended(
    latch: &Latch,
    part: Part,
    source: Source,
    line: &'static str,
    thread: &str,
) -> ComponentError {
    latch.raise(source, line);
    ComponentError::stop(part.name(), Stopped::ThreadEnded(thread.into()))
}

/// The estimator service (ingest socket and estimator threads) and, when configured, the
/// simulated camera sending to it: thin adapters over their threads.
struct RtVision<'a> {
    t: &'a RtTrial<'a>,
    tap: Option<Tap<EstimatorItem>>,
    camera: Option<camera::CameraThread>,
    watches: Vec<ProgressWatch<'a>>,
}

impl Component for RtVision<'_> {
    fn name(&self) -> &'static str {
        Part::Vision.name()
    }

    fn start(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        let t = self.t;
        let clock = t.clock.clone();
        let service = EstimatorService::spawn_recorded(
            &t.cfg.vision,
            &t.cfg.estimator,
            move || clock.now_ns(),
            10_000,
            Box::new(self.tap.take().unwrap_or_else(Tap::off)),
        )
        .map_err(|e| ComponentError::fault(self.name(), e))?;
        let ingest = service
            .local_addr()
            .ok_or_else(|| ComponentError::fault(self.name(), "the ingest socket is not bound"))?;
        *t.service.borrow_mut() = Some(service);
        // The simulated camera sees the platform as the drives last reported it (the command
        // until they have), as the simulator's camera sees FK of the drives' positions.
        if t.cfg.vision.backend == PeerBackend::Sim {
            let commanded = Arc::clone(t.truth.commanded);
            let seen = RefCell::new(t.measured_platform());
            let start_ns = t.start_ns;
            self.camera = Some(
                camera::spawn(
                    &t.sim.camera,
                    MonotonicClock,
                    start_ns,
                    ingest,
                    move |at: u64| {
                        let mut seen = seen.borrow_mut();
                        seen.sample();
                        let command = commanded.pose_at(ns_to_s(at.saturating_sub(start_ns)));
                        seen.pose_at(at, command).0
                    },
                )
                .map_err(|e| {
                    ComponentError::fault(self.name(), format!("simulated camera: {e}"))
                })?,
            );
        }
        self.watches = vec![
            t.watch(
                Source::Estimator,
                stall_timeout(t.cfg.estimator.missing_timeout_s / 4.0),
                now_ns,
            )?,
            t.watch(
                Source::Camera,
                stall_timeout(t.cfg.vision.poll_interval_ms as f64 * 1e-3),
                now_ns,
            )?,
        ];
        Ok(next_look(now_ns))
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        let service = self.t.service.borrow();
        let Some(service) = service.as_ref() else {
            return Err(ComponentError::fault(self.name(), "not started"));
        };
        let progress = [
            service.reader().version(),
            service.ingest_progress().unwrap_or(0),
        ];
        for (w, p) in self.watches.iter_mut().zip(progress) {
            w.observe(p, now_ns);
        }
        if let Some(thread) = service.ended_thread() {
            return Err(ended(
                self.t.latch,
                Part::Vision,
                Source::Estimator,
                "an estimator-service thread ended early",
                &format!("{thread} thread"),
            ));
        }
        if self
            .camera
            .as_ref()
            .is_some_and(camera::CameraThread::is_finished)
        {
            return Err(ended(
                self.t.latch,
                Part::Vision,
                Source::Camera,
                "the simulated camera ended early",
                "simulated camera",
            ));
        }
        Ok(next_look(now_ns))
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        for w in self.watches.drain(..) {
            w.retire();
        }
        if let Some(cam) = self.camera.take() {
            cam.stop().map_err(|e| {
                ComponentError::fault(self.name(), format!("simulated camera: {e}"))
            })?;
        }
        if let Some(service) = self.t.service.borrow_mut().take() {
            let summary = service
                .stop()
                .map_err(|e| ComponentError::fault(self.name(), e))?;
            self.t.vision.set(Some(summary.ingest));
        }
        Ok(())
    }
}

/// The dVRK link (the client's receive thread and, with the sim backend, the simulated arm):
/// its health to the release loop and the supervisor, its warnings, its failed commands.
struct RtArm<'a> {
    t: &'a RtTrial<'a>,
    failures: HeapCons<CommandFailure>,
    link: Option<(
        CounterReader,
        HeapCons<dvrk::ArmText>,
        Option<dvrk::SimArmHandle>,
    )>,
    watch: Option<ProgressWatch<'a>>,
}

impl Component for RtArm<'_> {
    fn name(&self) -> &'static str {
        Part::Arm.name()
    }

    fn start(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        let t = self.t;
        let clock = t.clock.clone();
        let dvrk::DvrkLink { mut client, sim } =
            dvrk::start(&t.cfg.dvrk, &t.sim.arm, move || clock.now_ns())
                .map_err(|e| ComponentError::fault(self.name(), e))?;
        // The peer's first state: the arm's pose the scheduler starts from.
        let ready = client
            .wait_ready(5_000_000_000, || MonotonicClock.now_ns())
            .map_err(|e| ComponentError::fault(self.name(), e))?;
        t.ready.set(Some(ready.pose));
        *t.arm_state.borrow_mut() = Some(client.state_reader());
        self.link = Some((client.counter_reader(), client.take_warnings(), sim));
        *t.client.borrow_mut() = Some(client);
        self.watch = Some(t.watch(
            Source::Dvrk,
            stall_timeout(t.cfg.dvrk.poll_interval_ms as f64 * 1e-3),
            now_ns,
        )?);
        Ok(next_look(now_ns))
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        let t = self.t;
        let Some((counters, warnings, _)) = self.link.as_mut() else {
            return Err(ComponentError::fault(self.name(), "not started"));
        };
        if let Some(w) = self.watch.as_mut() {
            w.observe(counters.polls(), now_ns);
        }
        let state = t.arm_state.borrow().as_ref().and_then(StateReader::read);
        if let Some(state) = state {
            t.session.borrow_mut().put(SessionItem::Arm(state));
            let timeout_ns = s_to_ns(t.cfg.dvrk.link_timeout_s);
            let health = dvrk::link::health(&state, now_ns, timeout_ns);
            let ready = t.supervisor.borrow_mut().arm_health(&health);
            t.arm_ready.store(ready, Ordering::Release);
            // The platform ramps home on an arm fault.
            if let Err(dvrk::ArmError::Fault | dvrk::ArmError::Latched(_)) = health {
                t.latch.raise(Source::Dvrk, "arm fault or dVRK link fault");
            }
        }
        while let Some(w) = warnings.try_pop() {
            t.show.message(&format!("dVRK arm warning: {w}"));
        }
        if let Some(f) = self.failures.try_pop() {
            t.latch.raise(Source::Dvrk, "a dVRK command failed");
            t.supervisor
                .borrow_mut()
                .stop(Stopped::ArmFailure(f.cause.to_string()));
        }
        Ok(next_look(now_ns))
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        if let Some(w) = self.watch.take() {
            w.retire();
        }
        let Some((counters, _, sim)) = self.link.take() else {
            return Ok(());
        };
        if let Some(arm) = sim {
            arm.stop()
                .map_err(|e| ComponentError::fault(self.name(), e))?;
        }
        *self.t.dvrk.borrow_mut() = Some(DvrkSummary {
            streamer: counters.peer().map(|a| a.to_string()),
            link: counters.link(),
            send: counters.send(),
        });
        Ok(())
    }
}

/// Contacts → the task, each scored against FK of the drives' feedback once it is in around
/// the contact's instant; one line per contact.
struct RtScorer<'a> {
    t: &'a RtTrial<'a>,
    measured: MeasuredPlatform,
}

impl Component for RtScorer<'_> {
    fn name(&self) -> &'static str {
        Part::Scorer.name()
    }

    fn start(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        Ok(next_look(now_ns))
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        let t = self.t;
        self.measured.sample();
        let mut supervisor = t.supervisor.borrow_mut();
        let before = supervisor.contacts().len();
        let start_ns = t.start_ns;
        let commanded = t.truth.commanded;
        let mut view = MeasuredView {
            measured: &mut self.measured,
            commanded: |at: u64| commanded.pose_at(ns_to_s(at.saturating_sub(start_ns))),
        };
        supervisor.settle(now_ns, &mut view);
        show_contacts(t.show, &supervisor, before);
        Ok(if supervisor.over() {
            Next::Finished
        } else {
            next_look(now_ns)
        })
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        Ok(())
    }
}

/// The release loop of the real-time runtime, on its own thread.
type RtReleaseLoop = Release<
    Estimate,
    Polled<Recorded<EstimateInbox>>,
    Recorded<CompletionInbox>,
    Recorded<HeapCons<Step>>,
    Recorded<PoseInbox>,
    Recorded<DvrkPort>,
>;

/// What the release part wires when it starts (the arm's client and pose are known then).
struct ReleaseWiring {
    tap: ReleaseTap,
    steps: HeapCons<Step>,
    events: HeapProd<SyncEvent>,
    failures: HeapProd<CommandFailure>,
}

/// The release thread: the shared [`Release`] component on its own thread (SCHED_FIFO just
/// below the platform loop, off its CPU), through [`spawn_component`]; here, its heartbeat
/// and whether it ended.
struct RtRelease<'a> {
    t: &'a RtTrial<'a>,
    wiring: Option<ReleaseWiring>,
    polls: Arc<Counter>,
    thread: Option<JoinHandle<Result<(RtReleaseLoop, RtReport), ComponentError>>>,
    watch: Option<ProgressWatch<'a>>,
}

impl RtRelease<'_> {
    /// The loop, wired to the arm's client and the estimator's snapshots (both started).
    fn release(&mut self) -> Result<RtReleaseLoop, ComponentError> {
        let t = self.t;
        let name = Part::Release.name();
        let (Some(w), Some(mut client), Some(ready), Some(estimates)) = (
            self.wiring.take(),
            t.client.borrow_mut().take(),
            t.ready.get(),
            t.service.borrow().as_ref().map(EstimatorService::reader),
        ) else {
            return Err(ComponentError::fault(
                name,
                "started before the arm and the estimator",
            ));
        };
        let scheduler = Scheduler::new(
            &t.cfg.sync,
            ready.translation,
            t.supervisor.borrow().centre(),
        )
        .map_err(|e| ComponentError::input(name, e))?;
        let inputs = ReleaseInputs {
            forecasts: Polled {
                inner: w.tap.around(EstimateInbox {
                    reader: estimates,
                    seen: 0,
                }),
                polls: Arc::clone(&self.polls),
                stall: t.stall_window(SimFault::ReleaseStall),
                stop: Arc::clone(&t.stop),
            },
            completions: w.tap.around(CompletionInbox {
                events: client.take_completions(),
                failures: w.failures,
                failures_dropped: 0,
            }),
            steps: w.tap.around(w.steps),
            measured: w.tap.around(PoseInbox {
                reader: client.state_reader(),
                seen_ns: 0,
            }),
            arm_ready: Arc::clone(&t.arm_ready),
            stop: Arc::clone(&t.stop),
        };
        let port = w.tap.around(DvrkPort {
            client,
            rotation: ready.rotation,
        });
        let step = Arc::new(StepClock::default());
        let clock = w.tap.clock(Arc::clone(&step), Arc::clone(&t.arm_ready));
        let lp = ReleaseLoop::new(scheduler, inputs, port, w.events, t.cfg.sync.poll_period_s);
        Ok(Release::new(lp, step, clock, Arc::clone(&t.report)))
    }
}

impl Component for RtRelease<'_> {
    fn name(&self) -> &'static str {
        Part::Release.name()
    }

    fn start(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        let t = self.t;
        let release = self.release()?;
        // Just below the platform loop, off its CPU (issue 13 §8: the RT CPU carries only the
        // RT loop), where another CPU exists.
        let online = std::thread::available_parallelism().map_or(1, |n| n.get());
        let rt = RtSettings {
            priority: (t.platform_rt.priority - 1).max(1),
            cpu: t
                .platform_rt
                .cpu
                .map(|c| if online > 1 { (c + 1) % online } else { c }),
            ..t.platform_rt
        };
        self.thread = Some(
            spawn_component(
                "intersync-release",
                release,
                Arc::new(MonotonicClock),
                Some(rt),
                Arc::clone(&t.stop),
            )
            .map_err(|e| {
                ComponentError::fault(self.name(), format!("cannot start the release thread: {e}"))
            })?,
        );
        self.watch = Some(t.watch(
            Source::Release,
            stall_timeout(t.cfg.sync.poll_period_s),
            now_ns,
        )?);
        Ok(next_look(now_ns))
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        if let Some(w) = self.watch.as_mut() {
            w.observe(self.polls.get(), now_ns);
        }
        if self.thread.as_ref().is_none_or(JoinHandle::is_finished) {
            return Err(ended(
                self.t.latch,
                Part::Release,
                Source::Release,
                "the release thread ended early",
                "release thread",
            ));
        }
        Ok(next_look(now_ns))
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        if let Some(w) = self.watch.take() {
            w.retire();
        }
        self.t.stop.store(true, Ordering::Release);
        let Some(thread) = self.thread.take() else {
            return Ok(());
        };
        thread
            .join()
            .map_err(|_| ComponentError::fault(self.name(), "the release thread panicked"))?
            .map(|_| ())
    }
}

/// The release loop's events → the task (and the latch, for a refused goal or an arm that
/// does not follow); the status line.
struct RtSupervisor<'a> {
    t: &'a RtTrial<'a>,
    events: HeapCons<SyncEvent>,
    iterations: u64,
    watch: Option<ProgressWatch<'a>>,
    next_status_ns: u64,
}

impl Component for RtSupervisor<'_> {
    fn name(&self) -> &'static str {
        Part::Supervisor.name()
    }

    fn start(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        self.t.supervisor.borrow_mut().start();
        self.watch = Some(self.t.watch(
            Source::Supervisor,
            s_to_ns(MIN_STALL_TIMEOUT_S),
            now_ns,
        )?);
        self.next_status_ns = now_ns;
        Ok(next_look(now_ns))
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        let t = self.t;
        self.iterations += 1;
        if let Some(w) = self.watch.as_mut() {
            w.observe(self.iterations, now_ns);
        }
        let mut supervisor = t.supervisor.borrow_mut();
        while let Some(event) = self.events.try_pop() {
            t.session.borrow_mut().put(SessionItem::Decision(event));
            match event {
                // The tip and its time as the client holds them when the supervisor hears.
                SyncEvent::Completed { completion, .. } => {
                    if let Some(state) = t.arm_state.borrow().as_ref().and_then(StateReader::read) {
                        supervisor.completed(completion.id, state.pose.translation, state.pose_ns);
                    }
                }
                SyncEvent::GoalRefused { .. } => {
                    t.latch.raise(Source::Release, "an arm goal was refused");
                }
                SyncEvent::TrackingLost { .. } => {
                    t.latch
                        .raise(Source::Release, "the arm does not follow its set-points");
                }
                _ => {}
            }
            if let Some(line) = supervisor.on_event(&event) {
                t.show.line(line);
            }
        }
        if now_ns >= self.next_status_ns {
            if let Some(service) = t.service.borrow().as_ref() {
                status(t.show, &supervisor, t.spec.task, service, now_ns);
            }
            self.next_status_ns = self.next_status_ns.saturating_add(NS_PER_S);
        }
        Ok(if supervisor.over() {
            Next::Finished
        } else {
            next_look(now_ns)
        })
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        self.t.show.end_status();
        if let Some(w) = self.watch.take() {
            w.retire();
        }
        Ok(())
    }
}

/// The platform's RT loop runs on its own thread around the trial (it starts before and
/// ramps home after, `run`); here, what it tells the trial: the safety latch tripped, or the
/// process was asked to stop.
struct RtPlatform<'a> {
    t: &'a RtTrial<'a>,
}

impl Component for RtPlatform<'_> {
    fn name(&self) -> &'static str {
        Part::Platform.name()
    }

    fn start(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        Ok(next_look(now_ns))
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        if let Some(trip) = self.t.latch.state() {
            return Err(ComponentError::stop(
                self.name(),
                Stopped::Latched(trip.line()),
            ));
        }
        if PROCESS_STOP.level() != StopLevel::None {
            return Err(ComponentError::stop(self.name(), Stopped::StopRequested));
        }
        Ok(next_look(now_ns))
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        Ok(())
    }
}

/// The recording: the session's header, then its own thread drains the taps (`run` finishes
/// it after the platform went home).
struct RtRecorder<'a> {
    t: &'a RtTrial<'a>,
}

impl Component for RtRecorder<'_> {
    fn name(&self) -> &'static str {
        Part::Recorder.name()
    }

    fn start(&mut self, _now_ns: u64) -> Result<Next, ComponentError> {
        let t = self.t;
        let Some(mut r) = t.recorder.borrow_mut().take() else {
            return Ok(Next::At(u64::MAX));
        };
        let ready = t.ready.get().map_or([0.0; 3], |p| p.translation);
        r.session(&SessionMsg {
            command: "run".into(),
            clock: ClockKind::Monotonic,
            start_ns: t.start_ns,
            pipeline: Some(PipelineMsg {
                estimator: t.cfg.estimator.clone(),
                sync: t.cfg.sync.clone(),
                arm_start_m: ready,
                centre_m: t.supervisor.borrow().centre(),
                registration: RegistrationMsg::of(&t.cfg.vision.registration),
            }),
        })
        .map_err(|e| ComponentError::fault(self.name(), e))?;
        *t.recorder_thread.borrow_mut() = Some(r.spawn().map_err(|e| {
            ComponentError::fault(
                self.name(),
                format!("cannot start the recorder thread: {e}"),
            )
        })?);
        Ok(Next::At(u64::MAX))
    }

    fn process(&mut self, _now_ns: u64) -> Result<Next, ComponentError> {
        Ok(Next::At(u64::MAX))
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        Ok(())
    }
}

/// What the real-time parts are made of, each taken by the one part that owns it.
struct RtPieces {
    taps: Taps,
    steps: Option<HeapCons<Step>>,
    event_tx: Option<HeapProd<SyncEvent>>,
    events: Option<HeapCons<SyncEvent>>,
    failure_tx: Option<HeapProd<CommandFailure>>,
    failures: Option<HeapCons<CommandFailure>>,
}

struct RtParts<'a> {
    t: &'a RtTrial<'a>,
    p: RtPieces,
}

impl<'a> Parts<'a> for RtParts<'a> {
    fn part(&mut self, part: Part) -> Result<Box<dyn Component + 'a>, ComponentError> {
        let t = self.t;
        let p = &mut self.p;
        let twice = || ComponentError::fault(part.name(), "asked for twice");
        Ok(match part {
            Part::Deadline => Box::new(Deadline {
                supervisor: &t.supervisor,
            }),
            Part::Vision => Box::new(RtVision {
                t,
                tap: Some(std::mem::replace(&mut p.taps.estimator, Tap::off())),
                camera: None,
                watches: Vec::new(),
            }),
            Part::Arm => Box::new(RtArm {
                t,
                failures: p.failures.take().ok_or_else(twice)?,
                link: None,
                watch: None,
            }),
            Part::Scorer => Box::new(RtScorer {
                t,
                measured: t.measured_platform(),
            }),
            Part::Release => Box::new(RtRelease {
                t,
                wiring: Some(ReleaseWiring {
                    tap: p.taps.release.clone(),
                    steps: p.steps.take().ok_or_else(twice)?,
                    events: p.event_tx.take().ok_or_else(twice)?,
                    failures: p.failure_tx.take().ok_or_else(twice)?,
                }),
                polls: Arc::new(Counter::new()),
                thread: None,
                watch: None,
            }),
            Part::Supervisor => Box::new(RtSupervisor {
                t,
                events: p.events.take().ok_or_else(twice)?,
                iterations: 0,
                watch: None,
                next_status_ns: 0,
            }),
            Part::Platform => Box::new(RtPlatform { t }),
            Part::Recorder => Box::new(RtRecorder { t }),
        })
    }
}

/// One trial of `spec.task` on a running platform (RT settings `platform_rt`) whose
/// profile's t = 0 is `start_ns`, stopping on `latch` (and raising it on a fault), recorded
/// to `recorder` through `taps`; the simulated parts (`sim`) read their sections of the
/// simulator's settings. The trial is the assembly's list (`session::assembly`) on the one
/// scheduler (`session::component::run`) on CLOCK_MONOTONIC, on this thread.
#[allow(clippy::too_many_arguments)]
fn trial(
    cfg: &FirmwareConfig,
    sim: &SimParts,
    spec: &TrialSpec,
    truth: Platform<'_>,
    platform_rt: RtSettings,
    start_ns: u64,
    latch: &Latch,
    (recorder, taps): (Option<Recorder>, Taps),
    show: &dyn Show,
) -> Result<(RunSummary, Option<RecorderThread>), TrialError> {
    let (trial, pieces) = prepare(
        cfg,
        sim,
        spec,
        truth,
        platform_rt,
        start_ns,
        latch,
        (recorder, taps),
        show,
    );
    let ended =
        rt_list(&trial, pieces).and_then(|mut list| component::run(&mut list, &MonotonicClock));
    let end_ns = match ended {
        Ok(ended) => ended.at_ns,
        Err(ComponentError {
            failure: Failure::Stop(why),
            ..
        }) => {
            trial.supervisor.borrow_mut().stop(why);
            MonotonicClock.now_ns()
        }
        Err(
            e @ ComponentError {
                failure: Failure::Input(_),
                ..
            },
        ) => return Err(TrialError::input(e)),
        Err(e) => return Err(TrialError::system(e)),
    };
    let (Some(report), Some(dvrk)) = (trial.report.get().copied(), trial.dvrk.borrow_mut().take())
    else {
        return Err(TrialError::system(
            "the release loop or the arm stopped before it started",
        ));
    };
    let outcome = trial.supervisor.into_inner().finish(
        end_ns,
        ReleaseFigures {
            counters: report.counters,
            lateness: report.lateness,
            servo_delay: report.servo_delay,
        },
    );
    let summary = RunSummary::new(&outcome, trial.vision.get().unwrap_or_default(), dvrk);
    Ok((summary, trial.recorder_thread.into_inner()))
}

/// The trial's shared state and the pieces its parts are made of.
#[allow(clippy::too_many_arguments)]
fn prepare<'a>(
    cfg: &'a FirmwareConfig,
    sim: &'a SimParts,
    spec: &'a TrialSpec,
    truth: Platform<'a>,
    platform_rt: RtSettings,
    start_ns: u64,
    latch: &'a Latch,
    (recorder, mut taps): (Option<Recorder>, Taps),
    show: &'a dyn Show,
) -> (RtTrial<'a>, RtPieces) {
    let stop = Arc::new(AtomicBool::new(false));
    // The threads' names, as their modules spawn them.
    let stalls: Vec<ThreadStall> = [
        (SimFault::EstimatorStall, "estimator"),
        (SimFault::IngestStall, "vision-ingest"),
        (SimFault::DvrkStall, "dvrk-client-rx"),
    ]
    .into_iter()
    .filter_map(|(fault, thread)| {
        stall_window(sim, spec, start_ns, fault).map(|(from, until)| ThreadStall {
            thread,
            from,
            until,
        })
    })
    .collect();
    let (supervisor, steps) = Supervisor::new(
        spec.task,
        cfg.sync.mode,
        &cfg.tasks,
        &sim.grasp,
        sim.grasp.seed,
        start_ns,
        (MonotonicClock.now_ns(), spec.time_limit_s),
    );
    let (event_tx, events) = HeapRb::<SyncEvent>::new(cfg.sync.queue_capacity.max(4096)).split();
    let (failure_tx, failures) = HeapRb::<CommandFailure>::new(16).split();
    let session = std::mem::replace(&mut taps.session, Tap::off());
    let trial = RtTrial {
        cfg,
        sim,
        spec,
        start_ns,
        platform_rt,
        truth,
        latch,
        show,
        supervisor: RefCell::new(supervisor),
        clock: PipelineClock {
            stalls: stalls.into(),
            stop: Arc::clone(&stop),
        },
        stop,
        arm_ready: Arc::new(AtomicBool::new(true)),
        session: RefCell::new(session),
        service: RefCell::new(None),
        client: RefCell::new(None),
        arm_state: RefCell::new(None),
        ready: Cell::new(None),
        report: Arc::new(OnceLock::new()),
        vision: Cell::new(None),
        dvrk: RefCell::new(None),
        recorder: RefCell::new(recorder),
        recorder_thread: RefCell::new(None),
    };
    let pieces = RtPieces {
        taps,
        steps: Some(steps),
        event_tx: Some(event_tx),
        events: Some(events),
        failure_tx: Some(failure_tx),
        failures: Some(failures),
    };
    (trial, pieces)
}

/// The names of the components a real-time trial of `task` runs, in their order (what
/// `run` assembles; the simulated runtime's are `session::simulated::component_names`).
/// Nothing starts: no thread, socket or platform.
pub fn component_names(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    task: Task,
    show: &dyn Show,
) -> Result<Vec<&'static str>, TrialError> {
    let sim = &SimParts::from(sim);
    let commanded = Arc::new(cfg.motion.build(None, None).map_err(TrialError::input)?);
    let spec = TrialSpec {
        task,
        time_limit_s: 1.0,
        simulated_bus: true,
    };
    let latch = Latch::new();
    let (trial, pieces) = prepare(
        cfg,
        sim,
        &spec,
        Platform {
            commanded: &commanded,
            feedback: None,
        },
        rt_settings(cfg, false),
        MonotonicClock.now_ns(),
        &latch,
        (None, Taps::off()),
        show,
    );
    let list = rt_list(&trial, pieces).map_err(TrialError::system)?;
    Ok(list.iter().map(|c| c.name()).collect())
}

/// The real-time runtime's component list, from the one assembly.
fn rt_list<'a>(
    trial: &'a RtTrial<'a>,
    pieces: RtPieces,
) -> Result<Vec<Box<dyn Component + 'a>>, ComponentError> {
    assemble(&mut RtParts {
        t: trial,
        p: pieces,
    })
}

/// One line per contact scored since the `before`th.
fn show_contacts(show: &dyn Show, supervisor: &Supervisor, before: usize) {
    let contacts = supervisor.contacts();
    for (i, c) in contacts.iter().enumerate().skip(before) {
        let against = if c.at.pose.is_measured() {
            String::new()
        } else {
            format!(" (against {})", c.at.pose.line())
        };
        // Contacts of one trial are all cuts or all grasps: the index is the contact's.
        let n = i + 1;
        show.line(&match c.contact {
            Contact::Cut(cut) => format!(
                "increment {n:2}: error {:.2} mm at t = {:.2} s{against}",
                cut.error_mm, cut.t_s
            ),
            Contact::Grasp(g) => format!(
                "grasp {n:2}: inclusion {}, error {:.2} mm at t = {:.2} s, {}{against}",
                g.inclusion,
                g.error_mm,
                g.t_s,
                if g.success { "held" } else { "missed" }
            ),
        });
    }
}

/// The status line: time since the trial began, the estimator's state, the task's progress.
fn status(
    show: &dyn Show,
    supervisor: &Supervisor,
    task: Task,
    service: &EstimatorService,
    now_ns: u64,
) {
    let lock = service
        .reader()
        .latest()
        .map_or(LockState::Acquiring, |p| p.estimate.state);
    let planned = supervisor.planned();
    let contacts = supervisor.contacts();
    let progress = match task {
        Task::Cutting => format!("{}/{planned} increments", contacts.len()),
        Task::Debridement => format!(
            "{} grasps ({} held) of {planned} inclusions",
            contacts.len(),
            contacts
                .iter()
                .filter(|c| matches!(c.contact, Contact::Grasp(g) if g.success))
                .count()
        ),
    };
    let elapsed = supervisor.elapsed_s(now_ns);
    show.status(
        &format!("run: {elapsed:5.1} s, estimator {lock:?}, {progress}"),
        &format!("{lock:?} {progress}"),
    );
}
