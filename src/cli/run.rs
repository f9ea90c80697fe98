//! `intersync run`: the main job. Starts the platform loop (CAN drives), the camera, the
//! estimator, the dVRK link and the release scheduler, performs one trial (`--task cutting`
//! or `debridement`, the same task driver as `sim`: `session::task`) in real time, and
//! reports each contact's error against the platform's measured pose: FK of the drives'
//! feedback at the instant of the cut or grasp, as `sim` scores (the commanded pose only
//! where the feedback cannot be had, and the summary says so).

use std::cell::RefCell;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use ringbuf::HeapRb;
use ringbuf::traits::{Consumer, Split};
use serde::Serialize;

use super::console::CONSOLE;
use super::motion::MotionArgs;
use super::platform::{
    MAX_LATENCY_US, Shared, can_text, checked_profile, rt_settings, run_loop, summary_text,
};
use super::{Failure, announce_parts, load_config};
use crate::can::Backend;
use crate::can::config::SimFault;
use crate::config::FirmwareConfig;
use crate::dvrk::{self, CommandFailure};
use crate::estimator::service::EstimatorService;
use crate::estimator::{Estimate, LockState};
use crate::motion::Profile;
use crate::record::channels::{ClockKind, PipelineMsg, RecordStatsMsg, SessionMsg};
use crate::record::{Recorder, RecorderThread, SessionItem, Tap, Taps, sample_platform};
use crate::rt::clock::{Clock, MonotonicClock, ns_to_s, s_to_ns};
use crate::rt::controller::StopLevel;
use crate::rt::periodic::LoopCounters;
use crate::rt::setup::RtSettings;
use crate::rt::signals::PROCESS_STOP;
use crate::rt::sink::FeedbackReader;
use crate::safety::{Latch, ProgressWatch, Source};
use crate::session::adapters::{CompletionInbox, DvrkPort, EstimateInbox, PoseInbox};
use crate::session::measured::{MeasuredPlatform, PoseBasis, offset_m, position_m};
use crate::session::scoring::CutLine;
use crate::session::task::{self, Contact, Grasp, Task};
use crate::sim::camera;
use crate::sync::thread::Inbox;
use crate::sync::{
    Mode, ReleaseInputs, ReleaseLoop, Scheduler, ServoDelaySummary, Step, SyncEvent,
};
use crate::tasks::{cut_count, cutting_steps};
use crate::vision::validate::DropCounters;

/// How often the driver looks at events, the arm's health and the clock.
const DRIVER_PERIOD: Duration = Duration::from_millis(5);
/// How long the loop may take to boot the drives and start.
const PLATFORM_START_TIMEOUT: Duration = Duration::from_secs(15);
/// The shortest heartbeat timeout of a pipeline thread; each gets at least four of its own
/// iteration periods (SAFETY.md, "Supervisor").
const MIN_STALL_TIMEOUT_S: f64 = 1.0;

/// The release thread's forecast inbox, counting its polls: the release loop takes from it
/// at least once per `sync.poll_period_s`, so the count is the thread's progress for the
/// supervisor. An injected `release-stall` (`[can.sim] inject`, sim backend) blocks the
/// thread here, from `at_s` after the profile's t = 0 for `for_s`, or until the trial stops.
struct Polled<I> {
    inner: I,
    polls: Arc<AtomicU64>,
    stall: Option<(u64, u64)>,
    stop: Arc<AtomicBool>,
}

impl<F, I: Inbox<F>> Inbox<F> for Polled<I> {
    fn take(&mut self) -> Option<F> {
        self.polls.fetch_add(1, Ordering::Relaxed);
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

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Firmware config (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Synchronisation mode (default: sync.mode).
    #[arg(long, value_parser = parse_mode)]
    mode: Option<Mode>,
    /// The task: cutting (`[tasks.cutting]`) or debridement (`[tasks.debridement]`).
    #[arg(long, value_parser = Task::parse, default_value = "cutting")]
    task: Task,
    /// Write the summary as JSON to PATH.
    #[arg(long)]
    json: Option<PathBuf>,
    /// CAN backend: socketcan:IFACE, slcan:PATH or sim (default: can.backend).
    #[arg(long, value_name = "BACKEND")]
    can: Option<Backend>,
    /// Give up on the trial after this many seconds.
    #[arg(long, default_value_t = 85.0)]
    time_limit: f64,
    /// Refuse to start without SCHED_FIFO and mlockall.
    #[arg(long)]
    require_rt: bool,
    /// Fault-reset drives found in Fault at boot (reported with their error codes).
    #[arg(long)]
    clear_faults: bool,
    #[command(flatten)]
    motion: MotionArgs,
    /// Record the session as MCAP (see `intersync replay` and the README).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
}

pub(super) fn parse_mode(s: &str) -> Result<Mode, String> {
    match s {
        "none" => Ok(Mode::None),
        "full" => Ok(Mode::Full),
        "intermittent" => Ok(Mode::Intermittent),
        _ => Err(format!("`{s}` is not a mode: none, full or intermittent")),
    }
}

/// Release lateness in ms.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LatenessMs {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// The platform pose a contact was scored against.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ScoredAt {
    /// What the error is against: FK of the drives' feedback, or the commanded pose (why).
    pub pose: PoseBasis,
    /// How far the measured platform was from its commanded position (`None`: not measured).
    pub platform_offset_mm: Option<f64>,
    /// The platform's position the error is against, m.
    pub platform_m: [f64; 3],
}

/// One cut: when it happened, how far the tip was from the line and against which pose of
/// the platform.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Cut {
    pub increment: usize,
    pub t_s: f64,
    /// Against the pose `pose` says.
    pub error_mm: f64,
    /// The same cut against the commanded pose, for comparison.
    pub commanded_error_mm: f64,
    #[serde(flatten)]
    pub at: ScoredAt,
}

/// One grasp attempt (debridement): inclusion, time, the gripper's distance from the
/// inclusion in the tissue frame, whether it held, and against which pose of the platform.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct GraspScore {
    #[serde(flatten)]
    pub grasp: Grasp,
    #[serde(flatten)]
    pub at: ScoredAt,
}

#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub task: Task,
    pub mode: Mode,
    /// Cutting: every planned cut made. Debridement: every inclusion removed within the
    /// attempt budget. Never when the trial stopped.
    pub finished: bool,
    /// Why the trial ended early, if it did.
    pub stopped: Option<String>,
    /// Cutting only: cuts made and planned.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub increments: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub planned_increments: Option<usize>,
    pub cuts: Vec<Cut>,
    /// Debridement only: each grasp attempt.
    pub grasps: Vec<GraspScore>,
    /// Debridement only: grasp attempts, those that held, inclusions and removed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grasp_attempts: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grasp_successes: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inclusions: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub removed: Option<usize>,
    /// What the errors are against: `drive-feedback` (every contact against FK of the
    /// drives' feedback), `commanded` (none), `mixed`, or `none` without contacts.
    pub errors_against: &'static str,
    /// Over the cuts (cutting) or the grasps (debridement: the gripper's distance from the
    /// inclusion), mm.
    pub max_error_mm: Option<f64>,
    pub mean_error_mm: Option<f64>,
    pub duration_s: f64,
    pub releases: u64,
    pub deferred: u64,
    /// Actions the gate held (beam hold).
    pub holds: u64,
    /// Arm goals refused before sending (workspace box, maximum correction).
    pub goals_refused: u64,
    pub release_lateness_ms: LatenessMs,
    /// Full mode's servo delay at the end: learned from the measured pose, or the prior.
    pub servo_delay: ServoDelaySummary,
    /// The vision ingest counters (every drop reason, the pinned and first other sender).
    pub vision: DropCounters,
    /// The dVRK link's counters (every drop reason, link faults, arm messages, sends).
    pub dvrk: DvrkSummary,
    /// `--record`: messages written and dropped per tap.
    pub recorded: Option<RecordStatsMsg>,
}

/// The dVRK link at the end of the trial.
#[derive(Debug, Clone, Serialize)]
pub struct DvrkSummary {
    /// The streamer address commands went to (configured or pinned at first contact).
    pub streamer: Option<String>,
    pub link: dvrk::LinkCounters,
    pub send: dvrk::SendCounters,
}

pub fn run(args: &RunArgs) -> Result<(), Failure> {
    let mut cfg = load_config(args.config.as_deref())?;
    args.motion.apply(&mut cfg);
    cfg.can.canopen_csp.clear_faults_at_boot |= args.clear_faults;
    if let Some(mode) = args.mode {
        cfg.sync.mode = mode;
    }
    if !(args.time_limit.is_finite() && args.time_limit > 0.0) {
        return Err(Failure::input(format!(
            "--time-limit must be greater than 0 s, got {}",
            args.time_limit
        )));
    }
    let profile = checked_profile(&cfg, None, None)?;
    announce_parts(&cfg, &cfg.parts(args.can.as_ref()))?;
    // The commanded motion, for scoring and for the simulated camera (the builds are
    // deterministic: the same profile the platform runs).
    let truth = Arc::new(cfg.motion.build(None, None).map_err(Failure::input)?);
    let counters = LoopCounters::default();
    let settings = rt_settings(&cfg, args.require_rt);
    // The process's one safety latch: the platform loop stops on it (ramp home, or quick
    // stop for a drive-side source); the trial stops on it too.
    let latch = Arc::new(Latch::new());
    // The RT CPU carries only the RT loop: every thread started from here inherits this.
    if let Some(cpu) = settings.cpu {
        crate::rt::setup::keep_current_thread_off_cpu(cpu);
    }
    let (recorder, mut taps) = Recorder::start(args.record.as_deref()).map_err(Failure::system)?;
    let mut platform_tap = std::mem::replace(&mut taps.platform, Tap::off());
    let sampled = AtomicBool::new(false);
    let feedback = OnceLock::new();
    let (mut summary, platform_failure, recorder) = std::thread::scope(|scope| {
        let sampler = recorder.is_some().then(|| {
            scope.spawn(|| sample_platform(&counters, &latch, &mut platform_tap, &sampled))
        });
        let platform = scope.spawn(|| {
            run_loop(
                &cfg,
                profile,
                args.can.as_ref(),
                settings,
                cfg.rt.period_ns(),
                MAX_LATENCY_US,
                Shared {
                    counters: &counters,
                    latch: latch.clone(),
                    feedback: Some(&feedback),
                },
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
            Err(Failure::system("the platform loop did not start"))
        } else {
            trial(
                &cfg,
                args,
                Truth {
                    commanded: &truth,
                    feedback: feedback.get().cloned(),
                },
                settings,
                start_ns,
                &latch,
                (recorder, taps),
            )
        };
        // The trial is over: ramp home. Never a second request, which would quick-stop.
        PROCESS_STOP.request_ramp();
        let outcome = platform
            .join()
            .map_err(|_| Failure::system("the platform thread panicked"))??;
        eprint!("{}", summary_text(&outcome));
        eprintln!("{}", can_text(&outcome));
        sampled.store(true, Ordering::Release);
        if let Some(s) = sampler {
            s.join()
                .map_err(|_| Failure::system("the platform sampler panicked"))?;
        }
        trial.map(|(t, r)| (t, outcome.failure(), r))
    })?;
    if let Some(r) = recorder {
        let recorded = r.finish().map_err(Failure::system)?;
        eprintln!("run: {recorded}");
        summary.recorded = Some(recorded.stats);
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&summary).map_err(Failure::system)?;
        std::fs::write(path, text + "\n")
            .map_err(|e| Failure::system(format!("{}: {e}", path.display())))?;
    }
    print!("{}", summary_lines(&summary));
    platform_failure.map_or(Ok(()), Err)
}

fn summary_lines(s: &RunSummary) -> String {
    let mm = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.2} mm"));
    let progress = match s.task {
        Task::Cutting => format!(
            "{}/{} increments",
            s.increments.unwrap_or(0),
            s.planned_increments.unwrap_or(0)
        ),
        Task::Debridement => format!(
            "{}/{} inclusions removed, {} grasp attempts ({} held)",
            s.removed.unwrap_or(0),
            s.inclusions.unwrap_or(0),
            s.grasp_attempts.unwrap_or(0),
            s.grasp_successes.unwrap_or(0)
        ),
    };
    let mut out = format!(
        "run: mode {:?}, {} in {:.1} s: {progress}, max error {}, mean error {}\n",
        s.mode,
        if s.finished {
            "finished"
        } else {
            "not finished"
        },
        s.duration_s,
        mm(s.max_error_mm),
        mm(s.mean_error_mm)
    );
    if let Some(why) = &s.stopped {
        out.push_str(&format!("run: stopped: {why}\n"));
    }
    let scored: Vec<ScoredAt> = s
        .cuts
        .iter()
        .map(|c| c.at)
        .chain(s.grasps.iter().map(|g| g.at))
        .collect();
    let commanded: Vec<f64> = s.cuts.iter().map(|c| c.commanded_error_mm).collect();
    out.push_str(&basis_line(&scored, &commanded));
    let l = s.release_lateness_ms;
    out.push_str(&format!(
        "run: {} releases, {} deferred, {} held at the gate; release lateness p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms\n",
        s.releases, s.deferred, s.holds, l.p50, l.p99, l.max
    ));
    let d = s.servo_delay;
    out.push_str(&format!(
        "run: servo delay {:.3} s ({} from {} measured poses); tracking residual at the actions up to {:.2} mm, {} held on it\n",
        d.delay_s,
        if d.learned {
            "learned"
        } else {
            "the prior, not learned"
        },
        d.samples,
        d.max_residual_mm,
        d.tracking_holds
    ));
    out.push_str(&vision_lines(&s.vision));
    out.push_str(&dvrk_lines(&s.dvrk));
    out
}

/// What the errors are against: how many contacts against FK of the drives' feedback, why
/// the others were not; the cuts' errors against the commanded pose (`commanded`), and how
/// far the platform was from its command.
fn basis_line(scored: &[ScoredAt], commanded: &[f64]) -> String {
    if scored.is_empty() {
        return String::new();
    }
    let measured = scored.iter().filter(|c| c.pose.is_measured()).count();
    let mut out = format!(
        "run: errors against the platform's measured pose (FK of drive feedback) for {measured}/{} {}",
        scored.len(),
        if commanded.is_empty() {
            "grasps"
        } else {
            "cuts"
        }
    );
    if let Some(other) = scored.iter().find(|c| !c.pose.is_measured()) {
        out.push_str(&format!(
            "; {} against {}",
            scored.len() - measured,
            other.pose.line()
        ));
    }
    if !commanded.is_empty() {
        out.push_str(&format!(
            "; against the commanded pose: max {:.2} mm, mean {:.2} mm",
            commanded.iter().copied().fold(0.0, f64::max),
            commanded.iter().sum::<f64>() / commanded.len() as f64
        ));
    }
    if let Some(off) = scored
        .iter()
        .filter_map(|c| c.platform_offset_mm)
        .reduce(f64::max)
    {
        out.push_str(&format!("; platform off its command by up to {off:.2} mm"));
    }
    out.push('\n');
    out
}

/// Every dVRK link counter on one line, then a warning for anything dropped or faulted.
fn dvrk_lines(d: &DvrkSummary) -> String {
    let join = |v: Vec<(&str, u64)>| {
        v.iter()
            .map(|(k, n)| format!("{k} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut out = format!(
        "run: dvrk: streamer {}; {}; sends: {}\n",
        d.streamer.as_deref().unwrap_or("never heard"),
        join(d.link.named()),
        join(d.send.named())
    );
    let l = &d.link;
    if l.dropped() + l.implausible_pose + l.arm_errors + l.idle_off_goal > 0 {
        out.push_str(&format!(
            "run: dvrk: WARNING dropped {} datagrams ({} from another host, {} from another port), {} implausible poses, {} arm errors, {} busy periods that ended off the goal\n",
            l.dropped(),
            l.wrong_source,
            l.wrong_port,
            l.implausible_pose,
            l.arm_errors,
            l.idle_off_goal
        ));
    }
    out
}

/// Every vision counter on one line, then one line per sender event worth an operator's eye.
fn vision_lines(v: &DropCounters) -> String {
    let counts: Vec<String> = v.named().iter().map(|(k, n)| format!("{k} {n}")).collect();
    let mut out = format!("run: vision: {}\n", counts.join(", "));
    if let (Some(other), Some(pinned)) = (v.first_other_sender, v.pinned_sender) {
        out.push_str(&format!(
            "run: vision: WARNING {} datagrams from a second sender (first {other}) dropped; pinned sender {pinned}\n",
            v.other_sender
        ));
    }
    if v.sender_switches > 0 {
        out.push_str(&format!(
            "run: vision: WARNING the sender changed {} times after the pinned one went silent\n",
            v.sender_switches
        ));
    }
    if v.time_jump
        + v.position_jump
        + v.out_of_range
        + v.bad_tag
        + v.unauthenticated
        + v.unverifiable
        > 0
    {
        out.push_str(&format!(
            "run: vision: WARNING dropped {} out-of-range, {} time-jump, {} position-jump ({} re-anchors), {} bad-tag, {} unauthenticated, {} unverifiable datagrams\n",
            v.out_of_range, v.time_jump, v.position_jump, v.reanchors, v.bad_tag, v.unauthenticated, v.unverifiable
        ));
    }
    out
}

/// An injected stall (`[can.sim] inject`, sim backend) of the std thread named `thread`:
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

/// The platform as the trial sees it: the commanded motion, and the drives' feedback when
/// the link publishes it (canopen-csp).
struct Truth<'a> {
    commanded: &'a Arc<crate::motion::Ramped>,
    feedback: Option<FeedbackReader>,
}

/// What the task driver is told, in the release loop's order: a contact is scored only once
/// the drives' feedback around its instant is in, and what came after it waits behind it.
#[derive(Debug, Clone, Copy)]
enum Deferred {
    /// Command `id` completed with the tip at `tip` at `at_ns`.
    Contact {
        id: u64,
        tip: [f64; 3],
        at_ns: u64,
    },
    StepDone(u64),
}

/// One trial of `args.task` on a running platform (RT settings `platform_rt`) whose
/// profile's t = 0 is `start_ns`.
fn trial(
    cfg: &FirmwareConfig,
    args: &RunArgs,
    truth: Truth<'_>,
    platform_rt: RtSettings,
    start_ns: u64,
    latch: &Latch,
    (mut recorder, mut taps): (Option<Recorder>, Taps),
) -> Result<(RunSummary, Option<RecorderThread>), Failure> {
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
    let simulated_bus = *args.can.as_ref().unwrap_or(&cfg.can.backend) == Backend::Sim;
    // From `at_s` after the profile's t = 0, for `for_s` or to the end.
    let stall_window = |fault| {
        cfg.can
            .sim
            .inject
            .iter()
            .find(|i| simulated_bus && i.fault == fault)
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
    .map_err(Failure::system)?;
    let ingest = service
        .local_addr()
        .ok_or_else(|| Failure::system("the ingest socket is not bound"))?;
    // The simulated camera sees the platform as the drives last reported it (the command
    // until they have), as the simulator's camera sees FK of the drives' positions.
    let camera = cfg
        .camera
        .simulated
        .then(|| {
            let commanded = Arc::clone(commanded);
            let seen = RefCell::new(measured_platform());
            camera::spawn(
                &cfg.camera,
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
            .map_err(|e| Failure::system(format!("simulated camera: {e}")))
        })
        .transpose()?;
    let dvrk::DvrkLink {
        mut client,
        sim: sim_arm,
    } = dvrk::start(&cfg.dvrk, pipeline_now).map_err(Failure::system)?;
    let ready = client
        .wait_ready(5_000_000_000, now)
        .map_err(Failure::system)?;
    let link_counters = client.counter_reader();
    let link_timeout_ns = (cfg.dvrk.link_timeout_s * 1e9) as u64;
    let arm_state = client.state_reader();

    let mut driver = task::driver(
        args.task,
        &cfg.tasks,
        cfg.tasks.debridement.grasp.seed,
        start_ns,
    );
    let planned = match args.task {
        Task::Cutting => cut_count(&cutting_steps(&cfg.tasks.cutting)),
        Task::Debridement => cfg.tasks.debridement.inclusions_m.len(),
    };
    let (mut step_tx, step_rx) = HeapRb::<Step>::new(driver.queue_capacity()).split();
    let (event_tx, mut events) =
        HeapRb::<SyncEvent>::new(cfg.sync.queue_capacity.max(4096)).split();
    let (failure_tx, mut failures) = HeapRb::<CommandFailure>::new(16).split();
    let arm_ready = Arc::new(AtomicBool::new(true));
    let scheduler = Scheduler::new(&cfg.sync, ready.pose.translation, driver.centre())
        .map_err(Failure::input)?;
    if let Some(r) = recorder.as_mut() {
        r.session(&SessionMsg {
            command: "run".into(),
            clock: ClockKind::Monotonic,
            start_ns,
            pipeline: Some(PipelineMsg {
                estimator: cfg.estimator.clone(),
                sync: cfg.sync.clone(),
                arm_start_m: ready.pose.translation,
                centre_m: driver.centre(),
            }),
        })
        .map_err(Failure::system)?;
    }
    let recorder = recorder
        .map(Recorder::spawn)
        .transpose()
        .map_err(|e| Failure::system(format!("cannot start the recorder thread: {e}")))?;
    let release_polls = Arc::new(AtomicU64::new(0));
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
    .map_err(|e| Failure::system(format!("cannot start the release thread: {e}")))?;
    driver.start(&mut step_tx);
    // Heartbeats of the pipeline threads, beaten here when a thread's progress counter
    // moved; the platform's monitor checks them with the RT loop's and raises the latch for
    // a thread that stalls (the platform ramps home, exit 3). The supervisor beats its own.
    let stall_timeout = |period_s: f64| s_to_ns((4.0 * period_s).max(MIN_STALL_TIMEOUT_S));
    let watch = |source, timeout_ns| {
        ProgressWatch::new(latch, source, timeout_ns, now())
            .ok_or_else(|| Failure::system("no free heartbeat slot in the safety latch"))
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

    let line = CutLine::of(&cfg.tasks.cutting);
    let began = Instant::now();
    let mut no_window_said = false;
    let mut cuts = Vec::with_capacity(planned);
    let mut grasps = Vec::new();
    let mut deferred: VecDeque<Deferred> = VecDeque::with_capacity(64);
    let mut stopped: Option<String> = None;
    let mut next_status = began;
    let mut done = false;
    while stopped.is_none() && !done {
        std::thread::sleep(DRIVER_PERIOD);
        let t = now();
        supervisor_iterations += 1;
        measured.sample();
        for (w, which) in &mut watches {
            let progress = match which {
                Progress::Release => release_polls.load(Ordering::Relaxed),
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
            arm_ready.store(health.is_ok(), Ordering::Release);
            // A FAULT, an arm error or an impossible pose stops the task, command in flight
            // or not, and trips the latch: the platform ramps home.
            if let Err(e @ (dvrk::ArmError::Fault | dvrk::ArmError::Latched(_))) = health {
                latch.raise(Source::Dvrk, "arm fault or dVRK link fault");
                stopped.get_or_insert_with(|| format!("arm: {e}"));
            }
        }
        if let Some(f) = failures.try_pop() {
            latch.raise(Source::Dvrk, "a dVRK command failed");
            stopped.get_or_insert_with(|| format!("arm: {}", f.cause));
        }
        while let Some(event) = events.try_pop() {
            taps.session.put(SessionItem::Decision(event));
            match event {
                SyncEvent::Sent { cmd, .. } => driver.on_sent(&cmd),
                SyncEvent::Completed { completion, .. } if driver.scores(completion.id) => {
                    let Some(state) = arm_state.read() else {
                        continue;
                    };
                    deferred.push_back(Deferred::Contact {
                        id: completion.id,
                        tip: state.pose.translation,
                        at_ns: state.pose_ns,
                    });
                }
                SyncEvent::StepDone { step, .. } => deferred.push_back(Deferred::StepDone(step)),
                SyncEvent::GoalRefused { .. } => {
                    latch.raise(Source::Release, "an arm goal was refused");
                    stopped = stopped.or_else(|| event.refusal_line());
                }
                SyncEvent::TrackingLost { .. } => {
                    latch.raise(Source::Release, "the arm does not follow its set-points");
                    stopped = stopped.or_else(|| event.refusal_line());
                }
                SyncEvent::NoWindow { .. } if !no_window_said => {
                    no_window_said = true;
                    if let Some(line) = event.no_window_line() {
                        CONSOLE.out(&line);
                    }
                }
                _ => {}
            }
        }
        // The task hears of each contact once the drives' feedback around its instant is in
        // (scored against FK of it), and of what followed only after that.
        while let Some(&next) = deferred.front() {
            match next {
                Deferred::Contact { at_ns, .. } if !measured.settled(at_ns, t) => break,
                Deferred::Contact { id, tip, at_ns } => {
                    let command = pose_at(at_ns);
                    let (pose, basis) = measured.pose_at(at_ns, command);
                    let at = ScoredAt {
                        pose: basis,
                        platform_offset_mm: basis
                            .is_measured()
                            .then(|| offset_m(&pose, &command) * 1e3),
                        platform_m: position_m(&pose),
                    };
                    let scored = driver.on_completion(id, &tip, at_ns, &pose);
                    let against = if basis.is_measured() {
                        String::new()
                    } else {
                        format!(" (against {})", basis.line())
                    };
                    match scored.contact {
                        Some(Contact::Cut(c)) => {
                            let cut = Cut {
                                increment: cuts.len() + 1,
                                t_s: c.t_s,
                                error_mm: c.error_mm,
                                commanded_error_mm: line.deviation(&tip, &command) * 1e3,
                                at,
                            };
                            CONSOLE.out(&format!(
                                "increment {:2}: error {:.2} mm at t = {:.2} s{against}",
                                cut.increment, cut.error_mm, cut.t_s
                            ));
                            cuts.push(cut);
                        }
                        Some(Contact::Grasp(g)) => {
                            CONSOLE.out(&format!(
                                "grasp {:2}: inclusion {}, error {:.2} mm at t = {:.2} s, {}{against}",
                                grasps.len() + 1,
                                g.inclusion,
                                g.error_mm,
                                g.t_s,
                                if g.success { "held" } else { "missed" }
                            ));
                            grasps.push(GraspScore { grasp: g, at });
                        }
                        None => {}
                    }
                    if let Some(stop) = scored.stop {
                        stopped.get_or_insert_with(|| stop.to_string());
                    }
                }
                Deferred::StepDone(step) => done |= driver.on_step_done(step, &mut step_tx),
            }
            deferred.pop_front();
        }
        let elapsed = began.elapsed().as_secs_f64();
        if elapsed > args.time_limit {
            stopped.get_or_insert_with(|| format!("time limit of {} s reached", args.time_limit));
        }
        // A thread of the pipeline that died (a panic: none ends on its own) trips the latch.
        if release.is_finished() {
            latch.raise(Source::Release, "the release thread ended early");
            stopped.get_or_insert_with(|| "the release thread ended early".into());
        }
        if let Some(thread) = service.ended_thread() {
            latch.raise(Source::Estimator, "an estimator-service thread ended early");
            stopped.get_or_insert_with(|| format!("the {thread} thread ended early"));
        }
        if camera
            .as_ref()
            .is_some_and(camera::CameraThread::is_finished)
        {
            latch.raise(Source::Camera, "the simulated camera ended early");
            stopped.get_or_insert_with(|| "the simulated camera ended early".into());
        }
        if let Some(trip) = latch.state() {
            stopped.get_or_insert_with(|| format!("the platform stopped: {}", trip.line()));
        } else if PROCESS_STOP.level() != StopLevel::None {
            stopped.get_or_insert_with(|| "stop requested".into());
        }
        if Instant::now() >= next_status {
            let lock = service
                .reader()
                .latest()
                .map_or(LockState::Acquiring, |p| p.estimate.state);
            let progress = match args.task {
                Task::Cutting => format!("{}/{planned} increments", cuts.len()),
                Task::Debridement => format!(
                    "{} grasps ({} held) of {planned} inclusions",
                    grasps.len(),
                    grasps
                        .iter()
                        .filter(|g: &&GraspScore| g.grasp.success)
                        .count()
                ),
            };
            CONSOLE.status(
                &format!("run: {elapsed:5.1} s, estimator {lock:?}, {progress}"),
                &format!("{lock:?} {progress}"),
            );
            next_status += Duration::from_secs(1);
        }
    }
    CONSOLE.end_status();
    // The threads stop on purpose from here.
    for (w, _) in watches {
        w.retire();
    }
    stop.store(true, Ordering::Release);
    let (report, _) = release
        .join()
        .map_err(|_| Failure::system("the release thread panicked"))?
        .map_err(Failure::system)?;
    if let Some(cam) = camera {
        cam.stop()
            .map_err(|e| Failure::system(format!("simulated camera: {e}")))?;
    }
    let vision = service.stop().map_err(Failure::system)?.ingest;
    if let Some(arm) = sim_arm {
        arm.stop().map_err(Failure::system)?;
    }
    let dvrk = DvrkSummary {
        streamer: link_counters.peer().map(|a| a.to_string()),
        link: link_counters.link(),
        send: link_counters.send(),
    };

    let outcome = driver.finish(stopped.is_some());
    let scored: Vec<&ScoredAt> = cuts
        .iter()
        .map(|c| &c.at)
        .chain(grasps.iter().map(|g| &g.at))
        .collect();
    let errors: Vec<f64> = cuts
        .iter()
        .map(|c| c.error_mm)
        .chain(grasps.iter().map(|g| g.grasp.error_mm))
        .collect();
    let on_feedback = scored.iter().filter(|c| c.pose.is_measured()).count();
    let errors_against = match on_feedback {
        _ if scored.is_empty() => "none",
        n if n == scored.len() => "drive-feedback",
        0 => "commanded",
        _ => "mixed",
    };
    let cutting = args.task == Task::Cutting;
    let debridement = |v: usize| (!cutting).then_some(v);
    let ms = |ns: u64| ns as f64 * 1e-6;
    let summary = RunSummary {
        task: args.task,
        mode: cfg.sync.mode,
        finished: outcome.finished,
        stopped,
        increments: cutting.then_some(cuts.len()),
        planned_increments: cutting.then_some(planned),
        grasp_attempts: debridement(grasps.len()),
        grasp_successes: debridement(grasps.iter().filter(|g| g.grasp.success).count()),
        inclusions: debridement(outcome.inclusions),
        removed: debridement(outcome.removed),
        max_error_mm: errors.iter().copied().reduce(f64::max),
        mean_error_mm: (!errors.is_empty())
            .then(|| errors.iter().sum::<f64>() / errors.len() as f64),
        cuts,
        grasps,
        errors_against,
        duration_s: began.elapsed().as_secs_f64(),
        releases: report.counters.releases,
        deferred: report.counters.total_deferrals(),
        holds: report.counters.holds,
        goals_refused: report.counters.goals_refused,
        release_lateness_ms: LatenessMs {
            p50: ms(report.lateness.p50_ns),
            p99: ms(report.lateness.p99_ns),
            max: ms(report.lateness.max_ns),
        },
        servo_delay: report.servo_delay,
        vision,
        dvrk,
        recorded: None,
    };
    Ok((summary, recorder))
}
