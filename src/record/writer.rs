//! The recorder: drains the taps into an MCAP file (zstd chunks), off the pipeline's timed
//! threads. `sim` drains it on its one thread after each step; `run` and `platform` give it
//! a thread of its own ([`Recorder::spawn`]).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;
use thiserror::Error;

use ringbuf::HeapCons;
use ringbuf::traits::Consumer;

use super::channels::{
    self, ArmCommandMsg, ArmStateMsg, CallMsg, CanFrameMsg, CycleMsg, CyclesMsg, DecisionMsg,
    EstimateMsg, FeedbackMsg, ObservationMsg, PlatformDropsMsg, PlatformFaultMsg, RecordStatsMsg,
    RtStatsMsg, SafetyMsg, SessionMsg, SetpointMsg,
};
use super::tap::{
    EstimatorItem, PlatformDrops, PlatformItem, PlatformTap, ReleaseCall, ReleaseRing, ReleaseTap,
    SessionItem, Tap, TapOut, platform_tap, tap,
};
use crate::can::link::LinkTaps;
use crate::rt::clock::{Clock, MonotonicClock};
use crate::rt::periodic::LoopCounters;
use crate::safety::Latch;

/// Ring sizes: a second of camera and estimator traffic, and of 1 kHz release cycles (about
/// five calls each), with room to spare for a writer that falls behind.
const ESTIMATOR_CAPACITY: usize = 4096;
const RELEASE_CAPACITY: usize = 16_384;
const SESSION_CAPACITY: usize = 4096;
const PLATFORM_CAPACITY: usize = 256;
/// Each CAN link tap: about 1.5 s of a 1 kHz cycle's setpoints and frames (the RT thread's:
/// a setpoint and eight frames a cycle; the monitor's: six TPDOs, six reports, heartbeats),
/// far beyond the recorder's drain period.
const LINK_CAPACITY: usize = 16_384;
/// Release cycles go out in batches spanning this much of the loop's clock.
const CYCLE_BATCH_NS: u64 = 100_000_000;
/// How often the platform sampler looks at the latch.
const SAMPLE_PERIOD: Duration = Duration::from_millis(20);
/// How often the recorder's thread drains the taps.
const DRAIN_PERIOD: Duration = Duration::from_millis(10);

/// Why a recording could not be written.
#[derive(Debug, Error)]
pub enum RecordError {
    #[error("--record {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("--record {path}: MCAP: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("--record: the recorder thread panicked")]
    Panicked,
}

/// The pipeline's ends of the taps.
pub struct Taps {
    pub estimator: Tap<EstimatorItem>,
    pub release: ReleaseTap,
    /// The task driver's: decisions and the arm.
    pub session: Tap<SessionItem>,
    /// The platform sampler's: RT statistics and the safety state ([`sample_platform`]).
    pub platform: Tap<SessionItem>,
    /// The CAN link's RT-thread tap (setpoints, frames sent); in `sim`, the simulated
    /// platform's one tap ([`crate::sim::platform::SimPlatform::record_into`]).
    pub can_rt: PlatformTap,
    /// The CAN link's monitor-thread tap (frames received, drive feedback, faults).
    pub can_monitor: PlatformTap,
}

impl Taps {
    /// Taps that record nothing.
    pub fn off() -> Taps {
        Taps {
            estimator: Tap::off(),
            release: ReleaseTap::off(),
            session: Tap::off(),
            platform: Tap::off(),
            can_rt: PlatformTap::off(),
            can_monitor: PlatformTap::off(),
        }
    }

    /// The CAN link's taps, taken out of these (for `CanLink::start`).
    pub fn can_link(&mut self) -> LinkTaps {
        LinkTaps {
            sink: std::mem::replace(&mut self.can_rt, PlatformTap::off()).boxed(),
            monitor: std::mem::replace(&mut self.can_monitor, PlatformTap::off()).boxed(),
        }
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSummary {
    pub path: PathBuf,
    pub stats: RecordStatsMsg,
    /// What the platform taps dropped, per channel.
    pub platform: PlatformDropsMsg,
}

impl std::fmt::Display for RecordSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (s, p) = (&self.stats, &self.platform);
        write!(
            f,
            "recorded {} messages to {} (dropped: estimator {}, release {}, session {}, \
             setpoints {}, CAN frames {}, feedback {}, faults {})",
            s.messages,
            self.path.display(),
            s.dropped_estimator,
            s.dropped_release,
            s.dropped_session,
            p.dropped_setpoints,
            p.dropped_can_frames,
            p.dropped_feedback,
            p.dropped_faults
        )
    }
}

/// An open recording.
pub struct Recorder {
    path: PathBuf,
    out: mcap::Writer<BufWriter<File>>,
    ids: BTreeMap<&'static str, u16>,
    estimator: TapOut<EstimatorItem>,
    release: Arc<ReleaseRing>,
    session: TapOut<SessionItem>,
    platform: TapOut<SessionItem>,
    can_rt: HeapCons<PlatformItem>,
    can_monitor: HeapCons<PlatformItem>,
    platform_drops: Arc<PlatformDrops>,
    /// The round of drive reports being assembled (see [`channels::FEEDBACK`]) and which
    /// drives reported in it.
    feedback: FeedbackMsg,
    reported: [bool; 6],
    /// The release cycle being assembled (its calls on the absolute clock), and the batch
    /// of cycles it goes into.
    cycle: Vec<ReleaseCall>,
    batch: Vec<CycleMsg>,
    last_now_ns: u64,
    last_arm_ns: u64,
    messages: u64,
}

impl Recorder {
    /// A recording to `path` when given, else taps that record nothing. The session is
    /// described with [`Recorder::session`] once it is known.
    pub fn start(path: Option<&Path>) -> Result<(Option<Recorder>, Taps), RecordError> {
        match path {
            Some(p) => Recorder::create(p).map(|(r, t)| (Some(r), t)),
            None => Ok((None, Taps::off())),
        }
    }

    /// Writes the session's description (what replay rebuilds the pipeline from).
    pub fn session(&mut self, session: &SessionMsg) -> Result<(), RecordError> {
        self.write(channels::SESSION, session.start_ns, session)
    }

    /// Creates `path` with every channel.
    pub fn create(path: &Path) -> Result<(Recorder, Taps), RecordError> {
        let io = |source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mcap_err = |source| RecordError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let file = File::create(path).map_err(io)?;
        let mut out = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("intersync ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        let mut ids = BTreeMap::new();
        for (topic, name, schema) in channels::all() {
            let schema_id = out
                .add_schema(name, "jsonschema", schema.as_bytes())
                .map_err(mcap_err)?;
            let id = out
                .add_channel(schema_id, topic, "json", &BTreeMap::new())
                .map_err(mcap_err)?;
            ids.insert(topic, id);
        }
        let (estimator, estimator_out) = tap(ESTIMATOR_CAPACITY);
        let release = ReleaseRing::new(RELEASE_CAPACITY);
        let (session_tap, session_out) = tap(SESSION_CAPACITY);
        let (sampler_tap, platform_out) = tap(PLATFORM_CAPACITY);
        let platform_drops = Arc::new(PlatformDrops::default());
        let (can_rt, can_rt_out) = platform_tap(LINK_CAPACITY, &platform_drops);
        let (can_monitor, can_monitor_out) = platform_tap(LINK_CAPACITY, &platform_drops);
        let recorder = Recorder {
            path: path.to_path_buf(),
            out,
            ids,
            estimator: estimator_out,
            release: Arc::clone(&release),
            session: session_out,
            platform: platform_out,
            can_rt: can_rt_out,
            can_monitor: can_monitor_out,
            platform_drops,
            feedback: FeedbackMsg {
                t_ns: 0,
                position_counts: [0; 6],
                statusword: [0; 6],
                at_ns: [0; 6],
            },
            reported: [false; 6],
            cycle: Vec::with_capacity(16),
            batch: Vec::new(),
            last_now_ns: 0,
            last_arm_ns: 0,
            messages: 0,
        };
        let taps = Taps {
            estimator,
            release: ReleaseTap::of(&release),
            session: session_tap,
            platform: sampler_tap,
            can_rt,
            can_monitor,
        };
        Ok((recorder, taps))
    }

    fn write<T: Serialize>(
        &mut self,
        topic: &'static str,
        log_ns: u64,
        msg: &T,
    ) -> Result<(), RecordError> {
        // Every message type serialises (no maps with non-string keys).
        let data = serde_json::to_vec(msg).map_err(|e| RecordError::Io {
            path: self.path.clone(),
            source: e.into(),
        })?;
        let header = mcap::records::MessageHeader {
            channel_id: self.ids[topic],
            sequence: self.messages as u32,
            log_time: log_ns,
            publish_time: log_ns,
        };
        self.out
            .write_to_known_channel(&header, &data)
            .map_err(|source| RecordError::Mcap {
                path: self.path.clone(),
                source,
            })?;
        self.messages += 1;
        Ok(())
    }

    /// Writes everything the taps hold.
    pub fn drain(&mut self) -> Result<(), RecordError> {
        while let Some(item) = self.estimator.pop() {
            match item {
                EstimatorItem::Observation { arrival_ns, raw } => self.write(
                    channels::OBSERVATION,
                    arrival_ns,
                    &ObservationMsg::of(arrival_ns, &raw),
                )?,
                EstimatorItem::Estimate(e) => {
                    self.write(channels::ESTIMATE, e.t_ns, &EstimateMsg::of(&e))?
                }
            }
        }
        while let Some(call) = self.release.pop() {
            self.on_call(call)?;
        }
        while let Some(item) = self.session.pop().or_else(|| self.platform.pop()) {
            match item {
                SessionItem::Decision(e) => {
                    let msg = DecisionMsg::of(&e);
                    self.write(channels::DECISION, msg.t_ns, &msg)?;
                }
                SessionItem::Arm(s) if s.pose_ns != self.last_arm_ns => {
                    self.last_arm_ns = s.pose_ns;
                    self.write(channels::ARM_STATE, s.pose_ns, &ArmStateMsg::of(&s))?;
                }
                SessionItem::Arm(_) => {}
                SessionItem::Rt {
                    t_ns,
                    counters,
                    profile_start_ns,
                } => self.write(
                    channels::RT_STATS,
                    t_ns,
                    &RtStatsMsg {
                        profile_start_ns,
                        ..RtStatsMsg::of(t_ns, &counters)
                    },
                )?,
                SessionItem::Safety { t_ns, trip } => {
                    self.write(channels::SAFETY, t_ns, &SafetyMsg::of(t_ns, trip.as_ref()))?
                }
            }
        }
        while let Some(item) = self.can_rt.try_pop().or_else(|| self.can_monitor.try_pop()) {
            self.on_platform(item)?;
        }
        Ok(())
    }

    fn on_platform(&mut self, item: PlatformItem) -> Result<(), RecordError> {
        match item {
            PlatformItem::Setpoints {
                t_ns,
                position,
                targets,
            } => self.write(
                channels::SETPOINT,
                t_ns,
                &SetpointMsg {
                    t_ns,
                    position,
                    target_counts: targets,
                },
            ),
            PlatformItem::Frame { t_ns, frame, sent } => self.write(
                channels::CAN_FRAME,
                t_ns,
                &CanFrameMsg::of(t_ns, &frame, sent),
            ),
            PlatformItem::Feedback {
                t_ns,
                drive,
                statusword,
                position_counts,
            } => {
                let i = drive.min(5);
                if self.reported[i] {
                    self.write_feedback()?;
                }
                let f = &mut self.feedback;
                f.t_ns = f.t_ns.max(t_ns);
                f.position_counts[i] = position_counts;
                f.statusword[i] = statusword;
                f.at_ns[i] = t_ns;
                self.reported[i] = true;
                Ok(())
            }
            PlatformItem::Fault {
                t_ns,
                kind,
                node,
                code,
            } => self.write(
                channels::PLATFORM_FAULT,
                t_ns,
                &PlatformFaultMsg {
                    t_ns,
                    kind: format!("{kind:?}"),
                    reason: kind.reason().to_string(),
                    node,
                    code,
                },
            ),
            PlatformItem::Safety { t_ns, trip } => {
                self.write(channels::SAFETY, t_ns, &SafetyMsg::of(t_ns, trip.as_ref()))
            }
        }
    }

    /// Writes the round of drive reports, if it has any.
    fn write_feedback(&mut self) -> Result<(), RecordError> {
        if !self.reported.contains(&true) {
            return Ok(());
        }
        self.reported = [false; 6];
        let msg = self.feedback;
        self.write(channels::FEEDBACK, msg.t_ns, &msg)
    }

    /// Assembles release cycles: a cycle opens with a clock read and closes with its sleep
    /// or a successful send (the loop's two ways out of `cycle`).
    fn on_call(&mut self, call: ReleaseCall) -> Result<(), RecordError> {
        if let ReleaseCall::Now { t_ns, .. } = call {
            self.last_now_ns = t_ns;
        }
        self.cycle.push(call);
        let closes = match call {
            ReleaseCall::Sleep(_) => true,
            ReleaseCall::Send { cmd, result } => {
                let t_ns = self.last_now_ns;
                self.write(
                    channels::ARM_COMMAND,
                    t_ns,
                    &ArmCommandMsg {
                        t_ns,
                        command: cmd.into(),
                        result: result.into(),
                    },
                )?;
                result.is_ok()
            }
            _ => false,
        };
        if closes {
            self.close_cycle()?;
        }
        Ok(())
    }

    /// Moves the cycle into the batch; writes the batch when it spans 100 ms.
    fn close_cycle(&mut self) -> Result<(), RecordError> {
        if self.cycle.is_empty() {
            return Ok(());
        }
        let t_ns = match self.cycle[0] {
            ReleaseCall::Now { t_ns, .. } => t_ns,
            _ => self.last_now_ns,
        };
        let calls = self
            .cycle
            .drain(..)
            .map(|c| CallMsg::of(&c, t_ns))
            .collect();
        self.batch.push(CycleMsg { t_ns, calls });
        if t_ns.saturating_sub(self.batch[0].t_ns) >= CYCLE_BATCH_NS {
            self.write_batch()?;
        }
        Ok(())
    }

    fn write_batch(&mut self) -> Result<(), RecordError> {
        let Some(t_ns) = self.batch.first().map(|c| c.t_ns) else {
            return Ok(());
        };
        let msg = CyclesMsg {
            cycles: std::mem::take(&mut self.batch),
        };
        self.write(channels::CYCLE, t_ns, &msg)
    }

    /// Drains what is left, writes the drop counts (a last message and the file's
    /// `intersync.record` metadata) and closes the file.
    pub fn finish(mut self) -> Result<RecordSummary, RecordError> {
        self.drain()?;
        self.close_cycle()?;
        self.write_batch()?;
        self.write_feedback()?;
        let d = self.platform_drops.snapshot();
        let platform = PlatformDropsMsg {
            dropped_setpoints: d.setpoints,
            dropped_can_frames: d.frames,
            dropped_feedback: d.feedback,
            dropped_faults: d.faults,
        };
        let end_ns = self.last_now_ns.max(self.feedback.t_ns);
        self.write(channels::PLATFORM_RECORD_STATS, end_ns, &platform)?;
        let mut stats = RecordStatsMsg {
            messages: self.messages + 1,
            dropped_estimator: self.estimator.dropped(),
            dropped_release: self.release.dropped(),
            dropped_session: self.session.dropped() + self.platform.dropped(),
        };
        self.write(channels::RECORD_STATS, end_ns, &stats)?;
        stats.messages = self.messages;
        let mcap_err = |path: &Path, source| RecordError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let metadata = mcap::records::Metadata {
            name: "intersync.record".into(),
            metadata: BTreeMap::from([
                ("messages".to_string(), stats.messages.to_string()),
                (
                    "dropped_estimator".to_string(),
                    stats.dropped_estimator.to_string(),
                ),
                (
                    "dropped_release".to_string(),
                    stats.dropped_release.to_string(),
                ),
                (
                    "dropped_session".to_string(),
                    stats.dropped_session.to_string(),
                ),
                (
                    "dropped_setpoints".to_string(),
                    platform.dropped_setpoints.to_string(),
                ),
                (
                    "dropped_can_frames".to_string(),
                    platform.dropped_can_frames.to_string(),
                ),
                (
                    "dropped_feedback".to_string(),
                    platform.dropped_feedback.to_string(),
                ),
                (
                    "dropped_faults".to_string(),
                    platform.dropped_faults.to_string(),
                ),
            ]),
        };
        self.out
            .write_metadata(&metadata)
            .map_err(|e| mcap_err(&self.path, e))?;
        self.out.finish().map_err(|e| mcap_err(&self.path, e))?;
        Ok(RecordSummary {
            path: self.path,
            stats,
            platform,
        })
    }

    /// Runs the recorder on a thread of its own, draining every 10 ms until
    /// [`RecorderThread::finish`].
    pub fn spawn(mut self) -> std::io::Result<RecorderThread> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("intersync-record".into())
            .spawn(move || {
                while !flag.load(Ordering::Acquire) {
                    self.drain()?;
                    std::thread::sleep(DRAIN_PERIOD);
                }
                self.finish()
            })?;
        Ok(RecorderThread { handle, stop })
    }
}

/// A recorder on its own thread.
pub struct RecorderThread {
    handle: JoinHandle<Result<RecordSummary, RecordError>>,
    stop: Arc<AtomicBool>,
}

impl RecorderThread {
    /// Whether the thread has ended (a write failed).
    pub fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }

    /// Drains the rest, closes the file and reports what it holds.
    pub fn finish(self) -> Result<RecordSummary, RecordError> {
        self.stop.store(true, Ordering::Release);
        self.handle.join().map_err(|_| RecordError::Panicked)?
    }
}

/// Until `done`: the platform loop's counters once a second, and the safety latch at the
/// start, on each change and at the end, onto `tap` (on a thread of its own, beside the
/// platform loop; it only reads their atomics).
pub fn sample_platform(
    counters: &LoopCounters,
    latch: &Latch,
    tap: &mut Tap<SessionItem>,
    done: &AtomicBool,
) {
    let now = || MonotonicClock.now_ns();
    let mut trip = latch.state();
    tap.put(SessionItem::Safety { t_ns: now(), trip });
    let mut next_stats = Instant::now();
    loop {
        let finished = done.load(Ordering::Acquire);
        if Instant::now() >= next_stats || finished {
            tap.put(SessionItem::Rt {
                t_ns: now(),
                counters: counters.snapshot(),
                profile_start_ns: counters.start_ns.load(Ordering::Acquire),
            });
            next_stats += Duration::from_secs(1);
        }
        let state = latch.state();
        if state != trip || finished {
            trip = state;
            tap.put(SessionItem::Safety { t_ns: now(), trip });
        }
        if finished {
            return;
        }
        std::thread::sleep(SAMPLE_PERIOD);
    }
}

/// `platform --record`: runs `body` (the platform loop on `counters` and `latch`, handed the
/// CAN link's taps) with the platform sampler recording into `path` beside it; without a
/// path, just `body` with taps that record nothing.
pub fn record_platform<T>(
    path: Option<&Path>,
    counters: &LoopCounters,
    latch: &Latch,
    body: impl FnOnce(LinkTaps) -> T,
) -> Result<(T, Option<RecordSummary>), RecordError> {
    let Some(path) = path else {
        return Ok((body(LinkTaps::default()), None));
    };
    let (mut recorder, mut taps) = Recorder::create(path)?;
    recorder.session(&SessionMsg {
        command: "platform".into(),
        clock: channels::ClockKind::Monotonic,
        start_ns: MonotonicClock.now_ns(),
        pipeline: None,
    })?;
    let recorder = recorder.spawn().map_err(|source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let link = taps.can_link();
    let done = AtomicBool::new(false);
    let out = std::thread::scope(|scope| {
        let sampler = scope.spawn(|| sample_platform(counters, latch, &mut taps.platform, &done));
        let out = body(link);
        done.store(true, Ordering::Release);
        sampler.join().map(|()| out)
    })
    .map_err(|_| RecordError::Panicked)?;
    Ok((out, Some(recorder.finish()?)))
}
