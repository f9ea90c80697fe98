//! The recording's channels: each topic's name, its JSON message (the JSON Schema derived from
//! the same type, so Foxglove Studio and PlotJuggler can read the fields) and the conversions
//! from the pipeline's own types.
//!
//! Owns the file format. Messages are JSON (`json` message encoding, `jsonschema` schema
//! encoding); times are u64 ns on the recording's clock (CLOCK_MONOTONIC in `run` and
//! `platform`, the simulated clock in `sim`), and each message's log time is the time it
//! describes.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use schemars::{JsonSchema, schema_for};
use serde::{Deserialize, Serialize};

use super::tap::ReleaseCall;
use crate::dvrk::link::ArmState;
use crate::estimator::{Estimate, EstimatorConfig};
use crate::rt::periodic::CounterSnapshot;
use crate::safety::Trip;
use crate::sync::{
    ArmCommand, ArmSendError, Completion, MeasuredPose, Step, SyncConfig, SyncEvent,
};
use crate::vision::Observation;
use crate::vision::registration::Registration;

/// What was recorded and how to replay it (first message, log time = the session's start).
pub const SESSION: &str = "/session";
/// Each observation as received: the datagram's pose in the camera's frame, before the
/// registration ([`PipelineMsg::registration`]) maps it into the arm's base frame.
pub const OBSERVATION: &str = "/vision/observation";
/// Each estimate the estimator published, with its predicted extrema and windows.
pub const ESTIMATE: &str = "/estimator/estimate";
/// What the release loop read and did, cycle by cycle (its clock reads, inputs, send,
/// sleep), in batches of about 100 ms: the input replay feeds back.
pub const CYCLE: &str = "/sync/cycles";
/// Each scheduler decision: release, completion, deferral, hold, refusal, no window.
pub const DECISION: &str = "/sync/decision";
/// Each command handed to the arm, and whether the port took it.
pub const ARM_COMMAND: &str = "/arm/command";
/// The arm's state as the link last heard it (on each new pose).
pub const ARM_STATE: &str = "/arm/state";
/// The platform loop's counters, once a second.
pub const RT_STATS: &str = "/rt/stats";
/// The safety latch: its state at the start, on each change, and at the end.
pub const SAFETY: &str = "/safety/state";
/// The last message: what the taps dropped.
pub const RECORD_STATS: &str = "/record/stats";
/// Each cycle's platform setpoints as the RPDOs carried them (from the end of boot).
pub const SETPOINT: &str = "/platform/setpoint";
/// The drives' TPDO1 reports (statusword, actual position), one message per round of
/// reports: every drive's latest, written when a drive reports again.
pub const FEEDBACK: &str = "/platform/feedback";
/// Every CAN frame sent and received from the end of boot, one message each.
pub const CAN_FRAME: &str = "/can/frame";
/// Each fault the CAN monitor (or the simulated platform's) raised.
pub const PLATFORM_FAULT: &str = "/platform/fault";
/// After the last message: what the platform taps dropped, per channel.
pub const PLATFORM_RECORD_STATS: &str = "/record/platform_stats";

/// Every channel, with its schema's name and JSON Schema text.
pub fn all() -> Vec<(&'static str, &'static str, String)> {
    fn of<T: JsonSchema>(
        topic: &'static str,
        name: &'static str,
    ) -> (&'static str, &'static str, String) {
        let schema = serde_json::to_string(&schema_for!(T)).unwrap_or_default();
        (topic, name, schema)
    }
    vec![
        of::<SessionMsg>(SESSION, "intersync.Session"),
        of::<ObservationMsg>(OBSERVATION, "intersync.Observation"),
        of::<EstimateMsg>(ESTIMATE, "intersync.Estimate"),
        of::<CyclesMsg>(CYCLE, "intersync.ReleaseCycles"),
        of::<DecisionMsg>(DECISION, "intersync.Decision"),
        of::<ArmCommandMsg>(ARM_COMMAND, "intersync.ArmCommand"),
        of::<ArmStateMsg>(ARM_STATE, "intersync.ArmState"),
        of::<RtStatsMsg>(RT_STATS, "intersync.RtStats"),
        of::<SafetyMsg>(SAFETY, "intersync.SafetyState"),
        of::<RecordStatsMsg>(RECORD_STATS, "intersync.RecordStats"),
        of::<SetpointMsg>(SETPOINT, "intersync.PlatformSetpoint"),
        of::<FeedbackMsg>(FEEDBACK, "intersync.DriveFeedback"),
        of::<CanFrameMsg>(CAN_FRAME, "intersync.CanFrame"),
        of::<PlatformFaultMsg>(PLATFORM_FAULT, "intersync.PlatformFault"),
        of::<PlatformDropsMsg>(PLATFORM_RECORD_STATS, "intersync.PlatformRecordStats"),
    ]
}

/// Which clock the recording's times are on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ClockKind {
    Monotonic,
    Simulated,
}

/// The first message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SessionMsg {
    /// The command that recorded it (`run`, `platform`, `sim cutting full 1`).
    pub command: String,
    pub clock: ClockKind,
    pub start_ns: u64,
    /// What replay needs to rebuild the estimator and the scheduler (`None`: platform only).
    pub pipeline: Option<PipelineMsg>,
}

/// The estimator's and the scheduler's construction arguments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PipelineMsg {
    #[schemars(with = "serde_json::Value")]
    pub estimator: EstimatorConfig,
    /// `[sync]` with the mode the run used.
    #[schemars(with = "serde_json::Value")]
    pub sync: SyncConfig,
    /// The arm's tool tip when the scheduler was made, m.
    pub arm_start_m: [f64; 3],
    /// The task's centre of rotation, m.
    pub centre_m: [f64; 3],
    /// The camera-to-arm registration the ingest applied to each observation (identity when
    /// absent: recordings made before observations were kept as received).
    #[serde(default)]
    pub registration: RegistrationMsg,
}

/// A rigid transform: a translation and a unit quaternion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct IsometryMsg {
    pub translation_m: [f64; 3],
    /// x, y, z, w.
    pub rotation_xyzw: [f64; 4],
}

impl IsometryMsg {
    fn of(t: &Isometry3<f64>) -> IsometryMsg {
        let v = t.translation.vector;
        let q = t.rotation.coords;
        IsometryMsg {
            translation_m: [v.x, v.y, v.z],
            rotation_xyzw: [q.x, q.y, q.z, q.w],
        }
    }

    /// (reason) when the rotation is not a unit quaternion of finite values.
    fn isometry(&self) -> Result<Isometry3<f64>, String> {
        let [x, y, z, w] = self.rotation_xyzw;
        let q = Quaternion::new(w, x, y, z);
        let finite = self.rotation_xyzw.iter().chain(&self.translation_m);
        if !finite.into_iter().all(|v| v.is_finite()) || (q.norm() - 1.0).abs() > 1e-9 {
            return Err(format!(
                "rotation {:?} is not a unit quaternion",
                self.rotation_xyzw
            ));
        }
        let [tx, ty, tz] = self.translation_m;
        Ok(Isometry3::from_parts(
            Translation3::new(tx, ty, tz),
            UnitQuaternion::new_unchecked(q),
        ))
    }
}

/// A [`Registration`], transform by transform.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RegistrationMsg {
    /// ᵇT_c: the camera frame in the arm's base frame.
    pub base_from_camera: IsometryMsg,
    /// ᶜT_m0: the marker's pose at the platform's home, in the camera frame.
    pub marker_home_in_camera: IsometryMsg,
}

impl Default for RegistrationMsg {
    fn default() -> Self {
        RegistrationMsg::of(&Registration::default())
    }
}

impl RegistrationMsg {
    pub fn of(r: &Registration) -> RegistrationMsg {
        let (base_from_camera, marker_home_in_camera) = r.parts();
        RegistrationMsg {
            base_from_camera: IsometryMsg::of(&base_from_camera),
            marker_home_in_camera: IsometryMsg::of(&marker_home_in_camera),
        }
    }

    /// (reason) when a transform is not rigid.
    pub fn registration(&self) -> Result<Registration, String> {
        Ok(Registration::from_parts(
            self.base_from_camera
                .isometry()
                .map_err(|r| format!("base_from_camera: {r}"))?,
            self.marker_home_in_camera
                .isometry()
                .map_err(|r| format!("marker_home_in_camera: {r}"))?,
        ))
    }
}

/// An observation at its arrival.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ObservationMsg {
    pub arrival_ns: u64,
    pub seq: u64,
    /// Capture time, ns.
    pub t_ns: u64,
    /// x, y, z (m), roll, pitch, yaw (rad).
    pub pose: [f64; 6],
    /// Bit a: axis a was measured.
    pub valid: u8,
    pub quality: f64,
}

impl ObservationMsg {
    pub fn of(arrival_ns: u64, o: &Observation) -> ObservationMsg {
        ObservationMsg {
            arrival_ns,
            seq: o.seq,
            t_ns: o.t_ns,
            pose: o.pose,
            valid: o.valid,
            quality: f64::from(o.quality),
        }
    }

    pub fn observation(&self) -> Observation {
        Observation {
            seq: self.seq,
            t_ns: self.t_ns,
            pose: self.pose,
            valid: self.valid,
            // Recorded from an f32: exact.
            quality: self.quality as f32,
        }
    }
}

/// A predicted extremum and its low-velocity window.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct ExtremumMsg {
    pub t_ns: u64,
    /// `min` or `max`.
    pub kind: String,
    /// The target point along the dominant direction, m.
    pub position: f64,
    pub t_std_s: f64,
    pub window_ns: [u64; 2],
}

/// A published estimate (the fields a viewer plots and replay compares).
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct EstimateMsg {
    pub t_ns: u64,
    /// `acquiring`, `locked`, `lost` or `still`.
    pub state: String,
    /// `none`, `batch`, `tracker` or `ensemble`.
    pub source: String,
    pub frequency_hz: f64,
    pub frequency_std_hz: f64,
    pub dominant_direction: [f64; 3],
    /// Per axis x, y, z, roll, pitch, yaw.
    pub amplitude: [f64; 6],
    pub phase_rad: [f64; 6],
    pub offset: [f64; 6],
    pub extrema: Vec<ExtremumMsg>,
    pub normalized_residual: f64,
    pub whiteness_ratio: f64,
    pub samples: usize,
    pub span_s: f64,
    pub refits: u64,
    pub fit_failures: u64,
}

/// The name serde gives a unit enum variant (`"locked"`).
fn name_of<T: Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        other => format!("{other:?}"),
    }
}

impl EstimateMsg {
    pub fn of(e: &Estimate) -> EstimateMsg {
        let axis = |f: fn(&crate::estimator::AxisEstimate) -> f64| e.axes.each_ref().map(f);
        EstimateMsg {
            t_ns: e.t_ns,
            state: name_of(&e.state),
            source: name_of(&e.source),
            frequency_hz: e.frequency_hz,
            frequency_std_hz: e.frequency_std_hz,
            dominant_direction: e.dominant_direction,
            amplitude: axis(|a| a.amplitude),
            phase_rad: axis(|a| a.phase_rad),
            offset: axis(|a| a.offset),
            extrema: e.extrema[..e.extrema_len.min(e.extrema.len())]
                .iter()
                .map(|x| ExtremumMsg {
                    t_ns: x.t_ns,
                    kind: name_of(&x.kind),
                    position: x.position,
                    t_std_s: x.t_std_s,
                    window_ns: x.window_ns,
                })
                .collect(),
            normalized_residual: e.normalized_residual,
            whiteness_ratio: e.whiteness_ratio,
            samples: e.samples,
            span_s: e.span_s,
            refits: e.refits,
            fit_failures: e.fit_failures,
        }
    }
}

/// An arm command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum CommandMsg {
    MoveCp { goal: [f64; 3], id: u64 },
    ServoCp { goal: [f64; 3], id: u64 },
    Jaw { angle_rad: f64, id: u64 },
    Hold,
}

impl CommandMsg {
    pub fn command(self) -> ArmCommand {
        match self {
            CommandMsg::MoveCp { goal, id } => ArmCommand::MoveCp { goal, id },
            CommandMsg::ServoCp { goal, id } => ArmCommand::ServoCp { goal, id },
            CommandMsg::Jaw { angle_rad, id } => ArmCommand::Jaw { angle_rad, id },
            CommandMsg::Hold => ArmCommand::Hold,
        }
    }
}

impl From<ArmCommand> for CommandMsg {
    fn from(c: ArmCommand) -> CommandMsg {
        match c {
            ArmCommand::MoveCp { goal, id } => CommandMsg::MoveCp { goal, id },
            ArmCommand::ServoCp { goal, id } => CommandMsg::ServoCp { goal, id },
            ArmCommand::Jaw { angle_rad, id } => CommandMsg::Jaw { angle_rad, id },
            ArmCommand::Hold => CommandMsg::Hold,
        }
    }
}

/// What the arm port answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SendResult {
    Ok,
    WouldBlock,
    Disconnected,
    Rejected,
}

impl From<Result<(), ArmSendError>> for SendResult {
    fn from(r: Result<(), ArmSendError>) -> SendResult {
        match r {
            Ok(()) => SendResult::Ok,
            Err(ArmSendError::WouldBlock) => SendResult::WouldBlock,
            Err(ArmSendError::Disconnected) => SendResult::Disconnected,
            Err(ArmSendError::Rejected) => SendResult::Rejected,
        }
    }
}

impl SendResult {
    pub fn result(self) -> Result<(), ArmSendError> {
        match self {
            SendResult::Ok => Ok(()),
            SendResult::WouldBlock => Err(ArmSendError::WouldBlock),
            SendResult::Disconnected => Err(ArmSendError::Disconnected),
            SendResult::Rejected => Err(ArmSendError::Rejected),
        }
    }
}

/// A completion as the scheduler read it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct CompletionMsg {
    pub id: u64,
    pub sent_ns: u64,
    pub done_ns: u64,
}

impl From<Completion> for CompletionMsg {
    fn from(c: Completion) -> CompletionMsg {
        CompletionMsg {
            id: c.id,
            sent_ns: c.sent_ns,
            done_ns: c.done_ns,
        }
    }
}

impl From<CompletionMsg> for Completion {
    fn from(c: CompletionMsg) -> Completion {
        Completion {
            id: c.id,
            sent_ns: c.sent_ns,
            done_ns: c.done_ns,
        }
    }
}

/// A task step as the scheduler loaded it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StepMsg {
    Tissue {
        target: [f64; 3],
        jaw_rad: Option<f64>,
    },
    Fixed {
        goal: [f64; 3],
    },
    Offset {
        delta: [f64; 3],
    },
    Jaw {
        angle_rad: f64,
    },
}

impl From<Step> for StepMsg {
    fn from(s: Step) -> StepMsg {
        match s {
            Step::Tissue { target, jaw_rad } => StepMsg::Tissue { target, jaw_rad },
            Step::Fixed { goal } => StepMsg::Fixed { goal },
            Step::Offset { delta } => StepMsg::Offset { delta },
            Step::Jaw { angle_rad } => StepMsg::Jaw { angle_rad },
        }
    }
}

impl From<StepMsg> for Step {
    fn from(s: StepMsg) -> Step {
        match s {
            StepMsg::Tissue { target, jaw_rad } => Step::Tissue { target, jaw_rad },
            StepMsg::Fixed { goal } => Step::Fixed { goal },
            StepMsg::Offset { delta } => Step::Offset { delta },
            StepMsg::Jaw { angle_rad } => Step::Jaw { angle_rad },
        }
    }
}

/// One thing the release loop did, in its order within a cycle; times relative to the
/// cycle's first clock read.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum CallMsg {
    /// A clock read, with the arm-ready flag sampled with it.
    Now { dt_ns: i64, ready: bool },
    /// A look at the estimate inbox: the estimate taken (its time), or none.
    Forecast { t_ns: Option<u64> },
    /// A look at the completion inbox.
    Completion { completion: Option<CompletionMsg> },
    /// A look at the step queue.
    Step { step: Option<StepMsg> },
    /// A look at the arm's measured poses: the pose taken (its arrival time, the tip in m),
    /// or none.
    Measured { pose: Option<(u64, [f64; 3])> },
    /// A command handed to the port, and its answer.
    Send {
        command: CommandMsg,
        result: SendResult,
    },
    /// The sleep the cycle ended with (its deadline).
    Sleep { dt_ns: i64 },
}

impl CallMsg {
    /// `call` of a cycle that began at `cycle_ns`.
    pub fn of(call: &ReleaseCall, cycle_ns: u64) -> CallMsg {
        let dt = |t: u64| t.wrapping_sub(cycle_ns) as i64;
        match *call {
            ReleaseCall::Now { t_ns, ready } => CallMsg::Now {
                dt_ns: dt(t_ns),
                ready,
            },
            ReleaseCall::Forecast(t_ns) => CallMsg::Forecast { t_ns },
            ReleaseCall::Completion(c) => CallMsg::Completion {
                completion: c.map(CompletionMsg::from),
            },
            ReleaseCall::Step(s) => CallMsg::Step {
                step: s.map(StepMsg::from),
            },
            ReleaseCall::Measured(m) => CallMsg::Measured {
                pose: m.map(|m| (m.t_ns, m.position)),
            },
            ReleaseCall::Send { cmd, result } => CallMsg::Send {
                command: cmd.into(),
                result: result.into(),
            },
            ReleaseCall::Sleep(until_ns) => CallMsg::Sleep {
                dt_ns: dt(until_ns),
            },
        }
    }

    /// The call back, on the absolute clock.
    pub fn call(&self, cycle_ns: u64) -> ReleaseCall {
        let at = |dt: i64| cycle_ns.wrapping_add(dt as u64);
        match *self {
            CallMsg::Now { dt_ns, ready } => ReleaseCall::Now {
                t_ns: at(dt_ns),
                ready,
            },
            CallMsg::Forecast { t_ns } => ReleaseCall::Forecast(t_ns),
            CallMsg::Completion { completion } => {
                ReleaseCall::Completion(completion.map(Completion::from))
            }
            CallMsg::Step { step } => ReleaseCall::Step(step.map(Step::from)),
            CallMsg::Measured { pose } => {
                ReleaseCall::Measured(pose.map(|(t_ns, position)| MeasuredPose { t_ns, position }))
            }
            CallMsg::Send { command, result } => ReleaseCall::Send {
                cmd: command.command(),
                result: result.result(),
            },
            CallMsg::Sleep { dt_ns } => ReleaseCall::Sleep(at(dt_ns)),
        }
    }
}

/// One release-loop cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CycleMsg {
    /// Its first clock read.
    pub t_ns: u64,
    pub calls: Vec<CallMsg>,
}

/// Consecutive cycles (log time = the first one's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CyclesMsg {
    pub cycles: Vec<CycleMsg>,
}

/// One scheduler event, flat so each field plots on its own.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DecisionMsg {
    /// `sent`, `completed`, `deferred`, `step_done`, `held`, `goal_refused` or `no_window`.
    pub kind: String,
    pub step: u64,
    pub t_ns: u64,
    pub command: Option<CommandMsg>,
    pub due_ns: Option<u64>,
    /// The extremum the release or action aims at.
    pub extremum_ns: Option<u64>,
    /// Why it was deferred or found no window (`late`, `not_locked`, ...).
    pub reason: Option<String>,
    pub completion: Option<CompletionMsg>,
    /// The latency bin a completion was learned into.
    pub latency_bin: Option<usize>,
    /// The gate's measured miss, m.
    pub miss_m: Option<f64>,
    /// A refused goal and its correction, m.
    pub goal: Option<[f64; 3]>,
    pub correction_m: Option<f64>,
    pub since_ns: Option<u64>,
}

impl DecisionMsg {
    fn base(kind: &str, step: u64, t_ns: u64) -> DecisionMsg {
        DecisionMsg {
            kind: kind.to_string(),
            step,
            t_ns,
            command: None,
            due_ns: None,
            extremum_ns: None,
            reason: None,
            completion: None,
            latency_bin: None,
            miss_m: None,
            goal: None,
            correction_m: None,
            since_ns: None,
        }
    }

    pub fn of(e: &SyncEvent) -> DecisionMsg {
        match *e {
            SyncEvent::Sent {
                step,
                cmd,
                due_ns,
                sent_ns,
                extremum_ns,
            } => DecisionMsg {
                command: Some(cmd.into()),
                due_ns: Some(due_ns),
                extremum_ns,
                ..Self::base("sent", step, sent_ns)
            },
            SyncEvent::Completed {
                step,
                completion,
                bin,
            } => DecisionMsg {
                completion: Some(completion.into()),
                latency_bin: Some(bin),
                ..Self::base("completed", step, completion.done_ns)
            },
            SyncEvent::Deferred {
                step,
                reason,
                extremum_ns,
                t_ns,
            } => DecisionMsg {
                reason: Some(reason.name().to_string()),
                extremum_ns,
                ..Self::base("deferred", step, t_ns)
            },
            SyncEvent::StepDone { step, t_ns } => Self::base("step_done", step, t_ns),
            SyncEvent::Held {
                step,
                extremum_ns,
                miss_m,
                t_ns,
            } => DecisionMsg {
                extremum_ns,
                miss_m: Some(miss_m),
                ..Self::base("held", step, t_ns)
            },
            SyncEvent::GoalRefused {
                step,
                goal,
                correction_m,
                reason,
                t_ns,
            } => DecisionMsg {
                goal: Some(goal),
                correction_m: Some(correction_m),
                reason: Some(format!("{reason:?}")),
                ..Self::base("goal_refused", step, t_ns)
            },
            SyncEvent::TrackingHeld {
                step,
                residual_m,
                t_ns,
            } => DecisionMsg {
                miss_m: residual_m,
                ..Self::base("tracking_held", step, t_ns)
            },
            SyncEvent::TrackingLost {
                step,
                residual_m,
                t_ns,
                ..
            } => DecisionMsg {
                miss_m: residual_m,
                reason: e.refusal_line(),
                ..Self::base("tracking_lost", step, t_ns)
            },
            SyncEvent::NoWindow {
                step,
                since_ns,
                t_ns,
                reason,
            } => DecisionMsg {
                since_ns: Some(since_ns),
                reason: reason.map(|r| r.name().to_string()),
                ..Self::base("no_window", step, t_ns)
            },
        }
    }
}

/// A command handed to the arm (log time = the send's clock read).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ArmCommandMsg {
    pub t_ns: u64,
    pub command: CommandMsg,
    pub result: SendResult,
}

/// The arm as the link heard it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ArmStateMsg {
    /// When the pose was received.
    pub t_ns: u64,
    /// Tool tip, arm base frame, m.
    pub position_m: [f64; 3],
    /// `undefined`, `disabled`, `enabled`, `paused` or `fault`.
    pub mode: String,
    pub homed: bool,
    pub busy: bool,
    pub jaw_rad: f64,
    /// The link's first latched fault.
    pub fault: Option<String>,
}

impl ArmStateMsg {
    pub fn of(s: &ArmState) -> ArmStateMsg {
        ArmStateMsg {
            t_ns: s.pose_ns,
            position_m: s.pose.translation,
            mode: format!("{:?}", s.operating.mode).to_lowercase(),
            homed: s.operating.is_homed,
            busy: s.operating.is_busy,
            jaw_rad: s.jaw_rad,
            fault: s.fault.as_ref().map(ToString::to_string),
        }
    }
}

/// The platform loop's counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RtStatsMsg {
    pub t_ns: u64,
    pub cycles: u64,
    pub missed_deadlines: u64,
    pub ik_faults: u64,
    pub clamps: u64,
    pub queue_full: u64,
    pub bus_off: u64,
    pub rejected: u64,
    pub samples_dropped: u64,
    /// The profile's t = 0 on the recording's clock (0 while the legs still ramp in from
    /// where the drives powered on).
    pub profile_start_ns: u64,
}

impl RtStatsMsg {
    pub fn of(t_ns: u64, c: &CounterSnapshot) -> RtStatsMsg {
        RtStatsMsg {
            t_ns,
            cycles: c.cycles,
            missed_deadlines: c.missed_deadlines,
            ik_faults: c.ik_faults,
            clamps: c.clamps,
            queue_full: c.queue_full,
            bus_off: c.bus_off,
            rejected: c.rejected,
            samples_dropped: c.samples_dropped,
            profile_start_ns: 0,
        }
    }
}

/// The safety latch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SafetyMsg {
    pub t_ns: u64,
    /// `ok` or `tripped` (a State Transitions panel plots this).
    pub state: String,
    pub source: Option<String>,
    pub reason: Option<String>,
}

impl SafetyMsg {
    pub fn of(t_ns: u64, trip: Option<&Trip>) -> SafetyMsg {
        SafetyMsg {
            t_ns,
            state: if trip.is_some() { "tripped" } else { "ok" }.to_string(),
            source: trip.map(|t| t.source.name().to_string()),
            reason: trip.map(|t| t.reason.to_string()),
        }
    }
}

/// What the taps dropped (full rings), per tap; replay refuses a recording that lost any
/// estimator or release message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct RecordStatsMsg {
    pub messages: u64,
    pub dropped_estimator: u64,
    pub dropped_release: u64,
    pub dropped_session: u64,
}

/// One cycle's setpoints.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SetpointMsg {
    /// The cycle's deadline.
    pub t_ns: u64,
    /// Per actuator, the controller's setpoint: m (prismatic) or rad (rotary).
    pub position: [f64; 6],
    /// Per drive, the target its RPDO1 carried, counts (held during a quick stop; none for
    /// the raw profile).
    pub target_counts: Option<[i32; 6]>,
}

/// Every drive's latest TPDO1 report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct FeedbackMsg {
    /// The newest report's receive time.
    pub t_ns: u64,
    /// Per drive: actual position (0x6064), counts; statusword (0x6041); receive time (0:
    /// not reported yet).
    pub position_counts: [i32; 6],
    pub statusword: [u16; 6],
    pub at_ns: [u64; 6],
}

/// A CAN frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct CanFrameMsg {
    pub t_ns: u64,
    /// `tx` (queued by the master) or `rx`.
    pub direction: String,
    pub id: u32,
    pub extended: bool,
    pub rtr: bool,
    pub dlc: u8,
    pub data: Vec<u8>,
}

impl CanFrameMsg {
    pub fn of(t_ns: u64, f: &crate::can::frame::CanFrame, sent: bool) -> CanFrameMsg {
        CanFrameMsg {
            t_ns,
            direction: if sent { "tx" } else { "rx" }.to_string(),
            id: f.raw_id(),
            extended: f.extended(),
            rtr: f.rtr(),
            dlc: f.len() as u8,
            data: f.bytes().to_vec(),
        }
    }
}

/// A fault the platform's monitor raised.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct PlatformFaultMsg {
    pub t_ns: u64,
    /// What tripped (`Emcy`, `DriveFault`, `HeartbeatLost`, ...), and why, in words.
    pub kind: String,
    pub reason: String,
    pub node: Option<u8>,
    /// EMCY error code, statusword or NMT state, depending on `kind`.
    pub code: Option<u32>,
}

/// What the platform taps dropped (full rings), per channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct PlatformDropsMsg {
    pub dropped_setpoints: u64,
    pub dropped_can_frames: u64,
    pub dropped_feedback: u64,
    /// Faults and the simulated platform's safety state.
    pub dropped_faults: u64,
}
