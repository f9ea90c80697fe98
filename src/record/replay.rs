//! Deterministic replay: re-runs the estimator and the release loop (the same [`Estimator`],
//! [`Scheduler`] and [`ReleaseLoop`] the pipeline runs) on a recording's observations,
//! completions, steps, arm-ready flag and clock reads, and compares what comes out, estimate
//! by estimate, call by call (sends and sleeps) and decision by decision, with what was
//! recorded. The first difference is the divergence reported.
//!
//! The release loop runs on a clock that answers each read with the recorded one; its
//! inboxes hand over the recorded inputs in the recorded order; its port checks each command
//! against the recorded one and answers as the arm port did. A recording that lost messages
//! on the estimator or release taps cannot be replayed exactly and is refused.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use ringbuf::HeapRb;
use ringbuf::traits::{Consumer, Split};
use serde::de::DeserializeOwned;
use thiserror::Error;

use super::channels::{
    self, CyclesMsg, DecisionMsg, EstimateMsg, ObservationMsg, RecordStatsMsg, SessionMsg,
};
use super::tap::ReleaseCall;
use crate::estimator::{Estimate, Estimator};
use crate::rt::clock::{Clock, ns_to_s};
use crate::sync::{
    ArmCommand, ArmPort, ArmSendError, Completion, Inbox, MeasuredPose, ReleaseInputs, ReleaseLoop,
    Scheduler, Step, SyncEvent,
};

/// The channels replay reads (each must be present, with this build's schema).
const NEEDED: [&str; 6] = [
    channels::SESSION,
    channels::OBSERVATION,
    channels::ESTIMATE,
    channels::CYCLE,
    channels::DECISION,
    channels::RECORD_STATS,
];

/// Why a file could not be replayed.
#[derive(Debug, Error)]
pub enum ReplayError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a complete MCAP file (truncated or corrupt): {reason}")]
    Corrupt { path: PathBuf, reason: String },
    #[error("{path}: no channel `{topic}` (not an intersync recording of the pipeline?)")]
    MissingChannel { path: PathBuf, topic: &'static str },
    #[error("{path}: channel `{topic}`: {reason}")]
    WrongSchema {
        path: PathBuf,
        topic: &'static str,
        reason: String,
    },
    #[error("{path}: channel `{topic}`, message {index}: {reason}")]
    BadMessage {
        path: PathBuf,
        topic: &'static str,
        index: usize,
        reason: String,
    },
    #[error("{path}: {reason}")]
    NotReplayable { path: PathBuf, reason: String },
}

/// Where replay and recording first differ.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// What differs: `estimate 12`, `release cycle 3401`, `decision 17`.
    pub at: String,
    /// When, s since the recording's start.
    pub t_s: f64,
    pub recorded: String,
    pub replayed: String,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} at t = {:.6} s: recorded {}, replayed {}",
            self.at, self.t_s, self.recorded, self.replayed
        )
    }
}

/// What replay went through and whether it matched.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    pub command: String,
    pub observations: usize,
    pub estimates: usize,
    pub cycles: usize,
    pub decisions: usize,
    pub releases: u64,
    pub deferrals: u64,
    pub holds: u64,
    /// `None`: every estimate, call and decision came out the same.
    pub divergence: Option<Divergence>,
}

/// A recording's estimator input, in order.
enum EstimatorRecord {
    Observation(ObservationMsg),
    Estimate { t_ns: u64, data: Vec<u8> },
}

/// What replay reads from a file.
struct Loaded {
    session: SessionMsg,
    estimator: Vec<EstimatorRecord>,
    /// Each cycle's first clock read and its calls.
    cycles: Vec<(u64, Vec<ReleaseCall>)>,
    decisions: Vec<(u64, Vec<u8>)>,
}

fn parse<T: DeserializeOwned>(
    path: &Path,
    topic: &'static str,
    index: usize,
    data: &[u8],
) -> Result<T, ReplayError> {
    serde_json::from_slice(data).map_err(|e| ReplayError::BadMessage {
        path: path.to_path_buf(),
        topic,
        index,
        reason: e.to_string(),
    })
}

/// Reads and checks `path`: complete MCAP, every needed channel with this build's schema,
/// every message readable, nothing dropped.
fn load(path: &Path) -> Result<Loaded, ReplayError> {
    let bytes = std::fs::read(path).map_err(|source| ReplayError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let corrupt = |reason: String| ReplayError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    let summary = mcap::Summary::read(&bytes)
        .map_err(|e| corrupt(e.to_string()))?
        .ok_or_else(|| corrupt("no summary section".into()))?;
    let expected = channels::all();
    let mut topics: HashMap<u16, &'static str> = HashMap::new();
    for topic in NEEDED {
        let Some(channel) = summary.channels.values().find(|c| c.topic == topic) else {
            return Err(ReplayError::MissingChannel {
                path: path.to_path_buf(),
                topic,
            });
        };
        let wrong = |reason: String| ReplayError::WrongSchema {
            path: path.to_path_buf(),
            topic,
            reason,
        };
        let (_, name, schema) = expected
            .iter()
            .find(|(t, ..)| *t == topic)
            .ok_or_else(|| wrong("unknown channel".into()))?;
        if channel.message_encoding != "json" {
            return Err(wrong(format!(
                "message encoding `{}`, expected `json`",
                channel.message_encoding
            )));
        }
        match &channel.schema {
            None => return Err(wrong("no schema".into())),
            Some(s) if s.name != *name || s.encoding != "jsonschema" => {
                return Err(wrong(format!(
                    "schema `{}` ({}), expected `{name}` (jsonschema)",
                    s.name, s.encoding
                )));
            }
            Some(s) if s.data.as_ref() != schema.as_bytes() => {
                return Err(wrong(format!(
                    "schema `{name}` differs from this build's (recorded by another version?)"
                )));
            }
            Some(_) => {}
        }
        topics.insert(channel.id, topic);
    }

    let mut session = None;
    let mut stats: Option<RecordStatsMsg> = None;
    let mut estimator = Vec::new();
    let mut cycles = Vec::new();
    let mut decisions = Vec::new();
    let mut counts: HashMap<&'static str, usize> = HashMap::new();
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| corrupt(e.to_string()))?;
    for message in stream {
        let message = message.map_err(|e| corrupt(e.to_string()))?;
        let Some(&topic) = topics.get(&message.channel.id) else {
            continue;
        };
        let n = counts.entry(topic).or_default();
        let index = *n;
        *n += 1;
        let data = message.data.as_ref();
        match topic {
            channels::SESSION => session = Some(parse::<SessionMsg>(path, topic, index, data)?),
            channels::OBSERVATION => estimator.push(EstimatorRecord::Observation(parse(
                path, topic, index, data,
            )?)),
            channels::ESTIMATE => estimator.push(EstimatorRecord::Estimate {
                t_ns: message.log_time,
                data: data.to_vec(),
            }),
            channels::CYCLE => {
                let batch: CyclesMsg = parse(path, topic, index, data)?;
                cycles.extend(batch.cycles.iter().map(|c| {
                    let calls = c.calls.iter().map(|k| k.call(c.t_ns)).collect();
                    (c.t_ns, calls)
                }));
            }
            channels::DECISION => {
                // Checked readable; compared as bytes.
                parse::<DecisionMsg>(path, topic, index, data)?;
                decisions.push((message.log_time, data.to_vec()));
            }
            _ => stats = Some(parse(path, topic, index, data)?),
        }
    }
    let not_replayable = |reason: String| ReplayError::NotReplayable {
        path: path.to_path_buf(),
        reason,
    };
    let session = session.ok_or_else(|| not_replayable("no /session message".into()))?;
    let stats = stats.ok_or_else(|| {
        not_replayable("no /record/stats message: the recording was not finished".into())
    })?;
    let lost = stats.dropped_estimator + stats.dropped_release + stats.dropped_session;
    if lost > 0 {
        return Err(not_replayable(format!(
            "the recording dropped messages (estimator {}, release {}, session {}): replay cannot be exact",
            stats.dropped_estimator, stats.dropped_release, stats.dropped_session
        )));
    }
    if session.pipeline.is_none() {
        return Err(not_replayable(format!(
            "recorded by `{}` without the estimator and scheduler: nothing to replay",
            session.command
        )));
    }
    Ok(Loaded {
        session,
        estimator,
        cycles,
        decisions,
    })
}

/// Replays `path`; `Ok` with a divergence when the replay differs.
pub fn replay(path: &Path) -> Result<ReplayReport, ReplayError> {
    let rec = load(path)?;
    let bad_session = |reason: String| ReplayError::BadMessage {
        path: path.to_path_buf(),
        topic: channels::SESSION,
        index: 0,
        reason,
    };
    let pipeline = rec
        .session
        .pipeline
        .as_ref()
        .ok_or_else(|| bad_session("no pipeline".into()))?;
    let start_ns = rec.session.start_ns;
    let since = |t_ns: u64| ns_to_s(t_ns.saturating_sub(start_ns));
    let json = |data: &[u8]| String::from_utf8_lossy(data).into_owned();

    // The estimator, on the recorded arrivals and update times, each observation (recorded
    // as received) registered as the ingest did.
    let registration = pipeline
        .registration
        .registration()
        .map_err(|r| bad_session(format!("registration.{r}")))?;
    let mut estimator =
        Estimator::new(pipeline.estimator.clone()).map_err(|e| bad_session(e.to_string()))?;
    let mut estimates: Vec<Estimate> = Vec::new();
    let mut by_time: HashMap<u64, usize> = HashMap::new();
    let mut observations = 0;
    let mut divergence = None;
    for record in &rec.estimator {
        match record {
            EstimatorRecord::Observation(o) => {
                // Only what the registration mapped was delivered, and so recorded.
                let obs =
                    registration
                        .apply(o.observation())
                        .map_err(|e| ReplayError::BadMessage {
                            path: path.to_path_buf(),
                            topic: channels::OBSERVATION,
                            index: observations,
                            reason: format!("the registration cannot map it ({e:?})"),
                        })?;
                observations += 1;
                // A refused observation was refused when recorded too (the tap is before
                // the push); the estimates that follow tell.
                let _ = estimator.push(&obs);
            }
            EstimatorRecord::Estimate { t_ns, data } => {
                let e = *estimator.update(*t_ns);
                let replayed = serde_json::to_vec(&EstimateMsg::of(&e)).unwrap_or_default();
                if divergence.is_none() && replayed != *data {
                    divergence = Some(Divergence {
                        at: format!("estimate {}", estimates.len()),
                        t_s: since(*t_ns),
                        recorded: json(data),
                        replayed: json(&replayed),
                    });
                }
                by_time.insert(*t_ns, estimates.len());
                estimates.push(e);
            }
        }
    }

    // The release loop, on the recorded calls.
    let scheduler = Scheduler::new(&pipeline.sync, pipeline.arm_start_m, pipeline.centre_m)
        .map_err(|e| bad_session(e.to_string()))?;
    let calls: Vec<(usize, ReleaseCall)> = rec
        .cycles
        .iter()
        .enumerate()
        .flat_map(|(i, (_, c))| c.iter().map(move |call| (i, *call)))
        .collect();
    let cursor = Arc::new(Mutex::new(Cursor {
        calls,
        pos: 0,
        cycle_ns: rec.cycles.iter().map(|(t, _)| *t).collect(),
        start_ns,
        divergence: None,
    }));
    let ready = Arc::new(AtomicBool::new(true));
    let (event_tx, mut events) = HeapRb::<SyncEvent>::new(1 << 16).split();
    let inputs = ReleaseInputs {
        forecasts: Replayed {
            cursor: Arc::clone(&cursor),
            estimates: &estimates,
            by_time: &by_time,
        },
        completions: Replayed {
            cursor: Arc::clone(&cursor),
            estimates: &estimates,
            by_time: &by_time,
        },
        steps: Replayed {
            cursor: Arc::clone(&cursor),
            estimates: &estimates,
            by_time: &by_time,
        },
        measured: Replayed {
            cursor: Arc::clone(&cursor),
            estimates: &estimates,
            by_time: &by_time,
        },
        arm_ready: Arc::clone(&ready),
        stop: Arc::new(AtomicBool::new(false)),
    };
    let port = Replayed {
        cursor: Arc::clone(&cursor),
        estimates: &estimates,
        by_time: &by_time,
    };
    let clock = ReplayClock {
        cursor: Arc::clone(&cursor),
        ready,
        last_ns: AtomicU64::new(start_ns),
    };
    let mut release = ReleaseLoop::<Estimate, _, _, _, _, _>::new(
        scheduler,
        inputs,
        port,
        event_tx,
        pipeline.sync.poll_period_s,
    );
    let mut decisions = 0;
    let mut compare = |e: SyncEvent, divergence: &mut Option<Divergence>| {
        let msg = DecisionMsg::of(&e);
        let replayed = serde_json::to_vec(&msg).unwrap_or_default();
        match rec.decisions.get(decisions) {
            Some((_, data)) if *data == replayed => {}
            recorded if divergence.is_none() => {
                *divergence = Some(Divergence {
                    at: format!("decision {decisions}"),
                    t_s: since(recorded.map_or(msg.t_ns, |(t, _)| *t)),
                    recorded: recorded.map_or("nothing more".into(), |(_, d)| json(d)),
                    replayed: json(&replayed),
                });
            }
            _ => {}
        }
        decisions += 1;
    };
    loop {
        let next = lock(&cursor).peek();
        let diverged = divergence.is_some() || lock(&cursor).divergence.is_some();
        match next {
            Some(ReleaseCall::Now { .. }) if !diverged => {
                release.cycle(&clock);
                while let Some(e) = events.try_pop() {
                    compare(e, &mut divergence);
                }
            }
            // `ReleaseLoop::run` ends with a hold when a step is still active.
            Some(ReleaseCall::Send {
                cmd: ArmCommand::Hold,
                ..
            }) if !diverged => {
                let mut c = lock(&cursor);
                if release.scheduler().is_idle() {
                    c.diverge("hold at the end", "no hold (the scheduler is idle)".into());
                } else {
                    c.pos += 1;
                }
            }
            Some(_) if !diverged => {
                let mut c = lock(&cursor);
                let (i, call) = c.calls[c.pos];
                c.diverge(&format!("{call:?} (cycle {i})"), "a new cycle".into());
            }
            _ => break,
        }
    }
    let cursor_divergence = lock(&cursor).divergence.clone();
    divergence = divergence.or(cursor_divergence);
    if divergence.is_none()
        && let Some((t_ns, data)) = rec.decisions.get(decisions)
    {
        divergence = Some(Divergence {
            at: format!("decision {decisions}"),
            t_s: since(*t_ns),
            recorded: json(data),
            replayed: "nothing more".into(),
        });
    }
    let counters = *release.scheduler().counters();
    Ok(ReplayReport {
        command: rec.session.command.clone(),
        observations,
        estimates: estimates.len(),
        cycles: rec.cycles.len(),
        decisions: rec.decisions.len(),
        releases: counters.releases,
        deferrals: counters.total_deferrals(),
        holds: counters.holds,
        divergence,
    })
}

fn lock(cursor: &Mutex<Cursor>) -> MutexGuard<'_, Cursor> {
    cursor.lock().unwrap_or_else(|e| e.into_inner())
}

/// The recorded release calls and how far replay has got.
struct Cursor {
    calls: Vec<(usize, ReleaseCall)>,
    pos: usize,
    cycle_ns: Vec<u64>,
    start_ns: u64,
    divergence: Option<Divergence>,
}

impl Cursor {
    fn peek(&self) -> Option<ReleaseCall> {
        self.calls.get(self.pos).map(|(_, c)| *c)
    }

    /// The first divergence wins.
    fn diverge(&mut self, recorded: &str, replayed: String) {
        if self.divergence.is_some() {
            return;
        }
        let cycle = self
            .calls
            .get(self.pos)
            .map_or(self.cycle_ns.len(), |(i, _)| *i);
        let t_ns = self.cycle_ns.get(cycle).copied().unwrap_or(self.start_ns);
        self.divergence = Some(Divergence {
            at: format!("release cycle {cycle}"),
            t_s: ns_to_s(t_ns.saturating_sub(self.start_ns)),
            recorded: recorded.to_string(),
            replayed,
        });
    }

    /// The next recorded call when it is the kind the replay just made (`is`), else the
    /// divergence (`replayed` describes the replay's call).
    fn take(
        &mut self,
        is: fn(&ReleaseCall) -> bool,
        replayed: impl FnOnce() -> String,
    ) -> Option<ReleaseCall> {
        if self.divergence.is_some() {
            return None;
        }
        match self.peek() {
            Some(call) if is(&call) => {
                self.pos += 1;
                Some(call)
            }
            other => {
                let recorded =
                    other.map_or("the end of the recording".into(), |c| format!("{c:?}"));
                self.diverge(&recorded, replayed());
                None
            }
        }
    }
}

/// The release loop's inboxes and port during replay.
struct Replayed<'a> {
    cursor: Arc<Mutex<Cursor>>,
    estimates: &'a [Estimate],
    by_time: &'a HashMap<u64, usize>,
}

impl Inbox<Estimate> for Replayed<'_> {
    fn take(&mut self) -> Option<Estimate> {
        let mut c = lock(&self.cursor);
        let Some(ReleaseCall::Forecast(t_ns)) = c.take(
            |k| matches!(k, ReleaseCall::Forecast(_)),
            || "a look at the estimate inbox".into(),
        ) else {
            return None;
        };
        let t_ns = t_ns?;
        match self.by_time.get(&t_ns) {
            Some(&i) => Some(self.estimates[i]),
            None => {
                c.diverge(
                    &format!("the estimate of t = {t_ns} ns"),
                    "no such estimate".into(),
                );
                None
            }
        }
    }
}

impl Inbox<Completion> for Replayed<'_> {
    fn take(&mut self) -> Option<Completion> {
        match lock(&self.cursor).take(
            |k| matches!(k, ReleaseCall::Completion(_)),
            || "a look at the completion inbox".into(),
        ) {
            Some(ReleaseCall::Completion(c)) => c,
            _ => None,
        }
    }
}

impl Inbox<Step> for Replayed<'_> {
    fn take(&mut self) -> Option<Step> {
        match lock(&self.cursor).take(
            |k| matches!(k, ReleaseCall::Step(_)),
            || "a look at the step queue".into(),
        ) {
            Some(ReleaseCall::Step(s)) => s,
            _ => None,
        }
    }
}

impl Inbox<MeasuredPose> for Replayed<'_> {
    fn take(&mut self) -> Option<MeasuredPose> {
        match lock(&self.cursor).take(
            |k| matches!(k, ReleaseCall::Measured(_)),
            || "a look at the measured poses".into(),
        ) {
            Some(ReleaseCall::Measured(m)) => m,
            _ => None,
        }
    }
}

impl ArmPort for Replayed<'_> {
    fn send(&mut self, cmd: &ArmCommand) -> Result<(), ArmSendError> {
        let replayed = || format!("Send {{ cmd: {cmd:?} }}");
        let mut c = lock(&self.cursor);
        match c.take(|k| matches!(k, ReleaseCall::Send { .. }), replayed) {
            Some(ReleaseCall::Send {
                cmd: recorded,
                result,
            }) => {
                if recorded != *cmd {
                    c.pos -= 1;
                    let recorded = format!("{:?}", c.calls[c.pos].1);
                    c.diverge(&recorded, replayed());
                    return Err(ArmSendError::Rejected);
                }
                result
            }
            _ => Err(ArmSendError::Rejected),
        }
    }
}

/// The recorded clock: each read answers the recorded one (and sets the arm-ready flag as
/// it was then); each sleep must ask for the recorded deadline.
struct ReplayClock {
    cursor: Arc<Mutex<Cursor>>,
    ready: Arc<AtomicBool>,
    last_ns: AtomicU64,
}

impl Clock for ReplayClock {
    fn now_ns(&self) -> u64 {
        match lock(&self.cursor).take(
            |k| matches!(k, ReleaseCall::Now { .. }),
            || "a clock read".into(),
        ) {
            Some(ReleaseCall::Now { t_ns, ready }) => {
                self.ready.store(ready, Ordering::Release);
                self.last_ns.store(t_ns, Ordering::Relaxed);
                t_ns
            }
            _ => self.last_ns.load(Ordering::Relaxed),
        }
    }

    fn sleep_until(&self, deadline_ns: u64) {
        let replayed = || format!("{:?}", ReleaseCall::Sleep(deadline_ns));
        let mut c = lock(&self.cursor);
        if let Some(ReleaseCall::Sleep(until_ns)) =
            c.take(|k| matches!(k, ReleaseCall::Sleep(_)), replayed)
            && until_ns != deadline_ns
        {
            c.pos -= 1;
            let recorded = format!("{:?}", c.calls[c.pos].1);
            c.diverge(&recorded, replayed());
        }
    }
}
