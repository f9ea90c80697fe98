//! The real-time runtime: one trial of the assembly on threads and CLOCK_MONOTONIC. [`run`]
//! starts the platform's RT loop (`session::platform`) and, once it runs, the trial beside
//! it; then ramps the platform home. The trial spawns the estimator service, the simulated camera
//! (when configured), the dVRK link and the release thread (SCHED_FIFO just below the platform
//! loop, off its CPU), then supervises: every [`DRIVER_PERIOD`] it beats the pipeline threads'
//! heartbeats ([`ProgressWatch`]), feeds the [`Supervisor`] the arm's health, failed
//! commands, the release loop's events and each contact (scored against FK of the drives'
//! feedback once it is in, [`MeasuredPlatform`]), and stops on what the supervisor decides or
//! on what only this runtime has: a pipeline thread that ended, the safety latch, a stop
//! signal. The same release loop, task and supervisor run on simulated time in
//! `session::simulated`.
//!
//! Real-time rules: the release thread runs `ReleaseLoop::spawn` with non-blocking inboxes
//! and port (`session::adapters`); nothing here runs on it or on the platform's RT thread.
//! The supervisor loop is not real-time: it allocates, and shows its lines and the arm's
//! warnings through [`Show`] (the shell's console).

use std::cell::RefCell;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use crate::can::Backend;
use crate::can::config::SimFault;
use crate::config::{FirmwareConfig, PeerBackend};
use crate::counters::Counter;
use crate::dvrk::{self, CommandFailure};
use crate::estimator::service::EstimatorService;
use crate::estimator::{Estimate, LockState};
use crate::kinematics::Pose;
use crate::motion::{Profile, Ramped};
use crate::record::channels::{ClockKind, PipelineMsg, SessionMsg};
use crate::record::{
    RecordSummary, Recorder, RecorderThread, SessionItem, Tap, Taps, sample_platform,
};
use crate::rt::clock::{Clock, MonotonicClock, ns_to_s, s_to_ns};
use crate::rt::controller::StopLevel;
use crate::rt::periodic::LoopCounters;
use crate::rt::setup::RtSettings;
use crate::rt::signals::PROCESS_STOP;
use crate::rt::sink::FeedbackReader;
use crate::safety::{Latch, ProgressWatch, Source};
use crate::session::adapters::{CompletionInbox, DvrkPort, EstimateInbox, PoseInbox};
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
use crate::sim::settings::SimSettings;
use crate::sync::thread::Inbox;
use crate::sync::{ReleaseInputs, ReleaseLoop, Scheduler, SyncEvent};
use ringbuf::HeapRb;
use ringbuf::traits::{Consumer, Split};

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

/// Whose progress counter a pipeline heartbeat follows.
#[derive(Debug, Clone, Copy)]
enum Progress {
    Release,
    Estimator,
    Ingest,
    DvrkReceiver,
    Supervisor,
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
    /// The simulator's settings, read by the simulated parts (drives, camera, arm, grasp).
    pub sim: &'a SimSettings,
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

/// One trial of `spec.task` on a running platform (RT settings `platform_rt`) whose
/// profile's t = 0 is `start_ns`, stopping on `latch` (and raising it on a fault), recorded
/// to `recorder` through `taps`; the simulated parts (`sim`) read their sections of the
/// simulator's settings.
#[allow(clippy::too_many_arguments)]
fn trial(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    spec: &TrialSpec,
    truth: Platform<'_>,
    platform_rt: RtSettings,
    start_ns: u64,
    latch: &Latch,
    (mut recorder, mut taps): (Option<Recorder>, Taps),
    show: &dyn Show,
) -> Result<(RunSummary, Option<RecorderThread>), TrialError> {
    let now = || MonotonicClock.now_ns();
    let commanded = truth.commanded;
    let pose_at = |t_ns: u64| commanded.pose_at(ns_to_s(t_ns.saturating_sub(start_ns)));
    let measured_platform = || {
        MeasuredPlatform::new(
            truth.feedback.clone(),
            &cfg.platform,
            &cfg.can.canopen_csp,
            cfg.rt.period_ns(),
        )
    };
    let mut measured = measured_platform();
    let stop = Arc::new(AtomicBool::new(false));
    // From `at_s` after the profile's t = 0, for `for_s` or to the end.
    let stall_window = |fault| {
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
    };
    // The threads' names, as their modules spawn them.
    let stalls: Vec<ThreadStall> = [
        (SimFault::EstimatorStall, "estimator"),
        (SimFault::IngestStall, "vision-ingest"),
        (SimFault::DvrkStall, "dvrk-client-rx"),
    ]
    .into_iter()
    .filter_map(|(fault, thread)| {
        stall_window(fault).map(|(from, until)| ThreadStall {
            thread,
            from,
            until,
        })
    })
    .collect();
    let clock = PipelineClock {
        stalls: stalls.into(),
        stop: stop.clone(),
    };
    let pipeline_now = move || clock.now_ns();
    let estimator_tap = std::mem::replace(&mut taps.estimator, Tap::off());
    let service = EstimatorService::spawn_recorded(
        &cfg.vision,
        &cfg.estimator,
        pipeline_now.clone(),
        10_000,
        Box::new(estimator_tap),
    )
    .map_err(TrialError::system)?;
    let ingest = service
        .local_addr()
        .ok_or_else(|| TrialError::system("the ingest socket is not bound"))?;
    // The simulated camera sees the platform as the drives last reported it (the command
    // until they have), as the simulator's camera sees FK of the drives' positions.
    let camera = (cfg.vision.backend == PeerBackend::Sim)
        .then(|| {
            let commanded = Arc::clone(commanded);
            let seen = RefCell::new(measured_platform());
            camera::spawn(
                &sim.camera,
                MonotonicClock,
                start_ns,
                ingest,
                move |t: u64| {
                    let mut seen = seen.borrow_mut();
                    seen.sample();
                    let command = commanded.pose_at(ns_to_s(t.saturating_sub(start_ns)));
                    seen.pose_at(t, command).0
                },
            )
            .map_err(|e| TrialError::system(format!("simulated camera: {e}")))
        })
        .transpose()?;
    let dvrk::DvrkLink {
        mut client,
        sim: sim_arm,
    } = dvrk::start(&cfg.dvrk, &sim.arm, pipeline_now).map_err(TrialError::system)?;
    let ready = client
        .wait_ready(5_000_000_000, now)
        .map_err(TrialError::system)?;
    let link_counters = client.counter_reader();
    let mut arm_warnings = client.take_warnings();
    let link_timeout_ns = (cfg.dvrk.link_timeout_s * 1e9) as u64;
    let arm_state = client.state_reader();

    let (mut supervisor, step_rx) = Supervisor::new(
        spec.task,
        cfg.sync.mode,
        &cfg.tasks,
        &sim.grasp,
        sim.grasp.seed,
        start_ns,
        (now(), spec.time_limit_s),
    );
    let (event_tx, mut events) =
        HeapRb::<SyncEvent>::new(cfg.sync.queue_capacity.max(4096)).split();
    let (failure_tx, mut failures) = HeapRb::<CommandFailure>::new(16).split();
    let arm_ready = Arc::new(AtomicBool::new(true));
    let scheduler = Scheduler::new(&cfg.sync, ready.pose.translation, supervisor.centre())
        .map_err(TrialError::input)?;
    if let Some(r) = recorder.as_mut() {
        r.session(&SessionMsg {
            command: "run".into(),
            clock: ClockKind::Monotonic,
            start_ns,
            pipeline: Some(PipelineMsg {
                estimator: cfg.estimator.clone(),
                sync: cfg.sync.clone(),
                arm_start_m: ready.pose.translation,
                centre_m: supervisor.centre(),
            }),
        })
        .map_err(TrialError::system)?;
    }
    let recorder = recorder
        .map(Recorder::spawn)
        .transpose()
        .map_err(|e| TrialError::system(format!("cannot start the recorder thread: {e}")))?;
    let release_polls = Arc::new(Counter::new());
    let release_stall = stall_window(SimFault::ReleaseStall);
    let inputs = ReleaseInputs {
        forecasts: Polled {
            inner: taps.release.around(EstimateInbox {
                reader: service.reader(),
                seen: 0,
            }),
            polls: release_polls.clone(),
            stall: release_stall,
            stop: stop.clone(),
        },
        completions: taps.release.around(CompletionInbox {
            events: client.take_completions(),
            failures: failure_tx,
            failures_dropped: 0,
        }),
        steps: taps.release.around(step_rx),
        measured: taps.release.around(PoseInbox {
            reader: client.state_reader(),
            seen_ns: 0,
        }),
        arm_ready: arm_ready.clone(),
        stop: stop.clone(),
    };
    let port = taps.release.around(DvrkPort {
        client,
        rotation: ready.pose.rotation,
    });
    // Just below the platform loop, off its CPU (issue 13 §8: the RT CPU carries only the
    // RT loop), where another CPU exists.
    let online = std::thread::available_parallelism().map_or(1, |n| n.get());
    let release_rt = RtSettings {
        priority: (platform_rt.priority - 1).max(1),
        cpu: platform_rt
            .cpu
            .map(|c| if online > 1 { (c + 1) % online } else { c }),
        ..platform_rt
    };
    let release_clock = taps
        .release
        .clock(Arc::new(MonotonicClock), arm_ready.clone());
    let release = ReleaseLoop::<Estimate, _, _, _, _, _>::new(
        scheduler,
        inputs,
        port,
        event_tx,
        cfg.sync.poll_period_s,
    )
    .spawn(Arc::new(release_clock), Some(release_rt), None)
    .map_err(|e| TrialError::system(format!("cannot start the release thread: {e}")))?;
    supervisor.start();
    // Heartbeats of the pipeline threads, beaten here when a thread's progress counter
    // moved; the platform's monitor checks them with the RT loop's and raises the latch for
    // a thread that stalls (the platform ramps home, exit 3). The supervisor beats its own.
    let stall_timeout = |period_s: f64| s_to_ns((4.0 * period_s).max(MIN_STALL_TIMEOUT_S));
    let watch = |source, timeout_ns| {
        ProgressWatch::new(latch, source, timeout_ns, now())
            .ok_or_else(|| TrialError::system("no free heartbeat slot in the safety latch"))
    };
    let mut watches = [
        (
            watch(Source::Release, stall_timeout(cfg.sync.poll_period_s))?,
            Progress::Release,
        ),
        (
            watch(
                Source::Estimator,
                stall_timeout(cfg.estimator.missing_timeout_s / 4.0),
            )?,
            Progress::Estimator,
        ),
        (
            watch(
                Source::Camera,
                stall_timeout(cfg.vision.poll_interval_ms as f64 * 1e-3),
            )?,
            Progress::Ingest,
        ),
        (
            watch(
                Source::Dvrk,
                stall_timeout(cfg.dvrk.poll_interval_ms as f64 * 1e-3),
            )?,
            Progress::DvrkReceiver,
        ),
        (
            watch(Source::Supervisor, s_to_ns(MIN_STALL_TIMEOUT_S))?,
            Progress::Supervisor,
        ),
    ];
    let mut supervisor_iterations = 0u64;

    let began = Instant::now();
    let mut next_status = began;
    while !supervisor.over() {
        std::thread::sleep(DRIVER_PERIOD);
        let t = now();
        supervisor_iterations += 1;
        measured.sample();
        for (w, which) in &mut watches {
            let progress = match which {
                Progress::Release => release_polls.get(),
                Progress::Estimator => service.reader().version(),
                Progress::Ingest => service.ingest_progress().unwrap_or(0),
                Progress::DvrkReceiver => link_counters.polls(),
                Progress::Supervisor => supervisor_iterations,
            };
            w.observe(progress, t);
        }
        if let Some(state) = arm_state.read() {
            taps.session.put(SessionItem::Arm(state));
            let health = dvrk::link::health(&state, t, link_timeout_ns);
            arm_ready.store(supervisor.arm_health(&health), Ordering::Release);
            // The platform ramps home on an arm fault.
            if let Err(dvrk::ArmError::Fault | dvrk::ArmError::Latched(_)) = health {
                latch.raise(Source::Dvrk, "arm fault or dVRK link fault");
            }
        }
        while let Some(w) = arm_warnings.try_pop() {
            show.message(&format!("dVRK arm warning: {w}"));
        }
        if let Some(f) = failures.try_pop() {
            latch.raise(Source::Dvrk, "a dVRK command failed");
            supervisor.stop(Stopped::ArmFailure(f.cause.to_string()));
        }
        while let Some(event) = events.try_pop() {
            taps.session.put(SessionItem::Decision(event));
            match event {
                // The tip and its time as the client holds them when the supervisor hears.
                SyncEvent::Completed { completion, .. } => {
                    if let Some(state) = arm_state.read() {
                        supervisor.completed(completion.id, state.pose.translation, state.pose_ns);
                    }
                }
                SyncEvent::GoalRefused { .. } => {
                    latch.raise(Source::Release, "an arm goal was refused");
                }
                SyncEvent::TrackingLost { .. } => {
                    latch.raise(Source::Release, "the arm does not follow its set-points");
                }
                _ => {}
            }
            if let Some(line) = supervisor.on_event(&event) {
                show.line(line);
            }
        }
        let before = supervisor.contacts().len();
        let mut view = MeasuredView {
            measured: &mut measured,
            commanded: pose_at,
        };
        supervisor.settle(t, &mut view);
        show_contacts(show, &supervisor, before);
        supervisor.check_time(t);
        // A thread of the pipeline that died (a panic: none ends on its own) trips the latch.
        if release.is_finished() {
            latch.raise(Source::Release, "the release thread ended early");
            supervisor.stop(Stopped::ThreadEnded("release thread".into()));
        }
        if let Some(thread) = service.ended_thread() {
            latch.raise(Source::Estimator, "an estimator-service thread ended early");
            supervisor.stop(Stopped::ThreadEnded(format!("{thread} thread")));
        }
        if camera
            .as_ref()
            .is_some_and(camera::CameraThread::is_finished)
        {
            latch.raise(Source::Camera, "the simulated camera ended early");
            supervisor.stop(Stopped::ThreadEnded("simulated camera".into()));
        }
        if let Some(trip) = latch.state() {
            supervisor.stop(Stopped::Latched(trip.line()));
        } else if PROCESS_STOP.level() != StopLevel::None {
            supervisor.stop(Stopped::StopRequested);
        }
        if Instant::now() >= next_status {
            status(show, &supervisor, spec.task, &service, t);
            next_status += Duration::from_secs(1);
        }
    }
    let end_ns = now();
    show.end_status();
    // The threads stop on purpose from here.
    for (w, _) in watches {
        w.retire();
    }
    stop.store(true, Ordering::Release);
    let (report, _) = release
        .join()
        .map_err(|_| TrialError::system("the release thread panicked"))?
        .map_err(TrialError::system)?;
    if let Some(cam) = camera {
        cam.stop()
            .map_err(|e| TrialError::system(format!("simulated camera: {e}")))?;
    }
    let vision = service.stop().map_err(TrialError::system)?.ingest;
    if let Some(arm) = sim_arm {
        arm.stop().map_err(TrialError::system)?;
    }
    let dvrk = DvrkSummary {
        streamer: link_counters.peer().map(|a| a.to_string()),
        link: link_counters.link(),
        send: link_counters.send(),
    };

    let outcome = supervisor.finish(
        end_ns,
        ReleaseFigures {
            counters: report.counters,
            lateness: report.lateness,
            servo_delay: report.servo_delay,
        },
    );
    let summary = RunSummary::new(&outcome, vision, dvrk);
    Ok((summary, recorder))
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
