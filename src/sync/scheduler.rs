//! The release scheduler's pure core: given the active step, the latest motion forecast, the
//! arm's readiness and the time, decide what to send and when. Time is a parameter; nothing
//! here reads a clock, blocks or allocates after [`Scheduler::new`].
//!
//! One step is active at a time. A decision is two-phase: [`Scheduler::poll`] says what is
//! due ([`Decision`]), the shell sends it, and [`Scheduler::sent`] commits it (or
//! [`Scheduler::send_failed`] drops it and the next poll re-plans). Every poll re-plans from
//! the forecast it is given, so each new estimate moves the planned release.
//!
//! Intermittent mode, for a tissue step with target g: for each upcoming extremum s (in time
//! order, of the configured kinds, with window [w0, w1]) the goal is u = g − C[s] (see
//! [`forecast`](super::forecast)), L̂ the learned execution time of a move of |u − last goal|,
//! the arrival a = s − L̂_jaw (the jaw has closed at the extremum), the release time a − L̂,
//! and the slack: the error model's, how long after s the predicted tissue point stays
//! within `action_tolerance_m` of where it is at s (the jaw may close that late; closing and
//! opening may spill outside the estimator's window). The first extremum whose release is
//! still ahead, or behind by no more than its slack, is chosen; a release found behind by
//! more than its slack is deferred to the next extremum, never sent. After the move
//! completes, the jaw command is sent at max(now, s − L̂_jaw) if it is predicted to close
//! within the slack; otherwise the step goes back to planning and the move is redone at a
//! later extremum. Nothing synchronised is sent unless the forecast is locked and fresh, and
//! nothing at all unless the arm is ready.
//!
//! Full mode, for a tissue step: tracking in the arm's position mode, never a `move_cp` that
//! corrections would cancel. `servo_cp` set-points every servo period along a smoothstep
//! ramp (speed and acceleration bounded) from the last goal onto the target carried by the
//! motion predicted `lead` ahead: the servo delay, or for a step that acts, the jaw's
//! execution time (the jaw's trajectory takes over from position mode, so the arm waits where
//! the point will be when the jaw has closed). A servo_cp has no completion: the step is on
//! the target one servo delay after the ramp; then the jaw is sent (no set-point while it
//! moves) or the step is done. The servo delay is learned from the arm's measured pose
//! against the set-points sent ([`ServoDelay`], fed by [`Scheduler::on_measured`]), with
//! `servo_lookahead_s` as its prior; lead and settling follow the current estimate.
//!
//! The tracking monitor, full mode: when a step would act, the servo delay's tracking
//! residual (the measured pose against the stream delayed by the delay in use,
//! [`ServoDelay::tracking_residual_m`]) must be within `servo_delay.track_tolerance_m`;
//! beyond it the jaw is not sent, the stream goes on, the delay is re-learned from fresh
//! samples ([`SyncEvent::TrackingHeld`], once per hold; the jaw's lead is its own learned
//! time plus the delay, so it follows), and the action goes once the
//! residual is back inside (after a hold, only on a judged residual). A stretch where the
//! stream stood still is judged too ([`ServoDelay::still_residual_m`], when
//! `servo_delay.min_motion_m` is within the tolerance: then no delay in the range can move
//! the arm by more): there a delay error is harmless, and the arm standing on its still
//! set-point is following. A hold that lasts
//! `track_timeout_s` halts the scheduler ([`SyncEvent::TrackingLost`]): the arm does not
//! follow its set-points, and a cut would lead or trail the tissue.
//!
//! Bounds: every `move_cp` and `servo_cp` goal must lie in the workspace box and within
//! `max_correction_m` of the step's target; otherwise it is refused before it is sent
//! ([`SyncEvent::GoalRefused`], counted) and the scheduler halts.
//!
//! Goals are 6-D: u is the target carried by the predicted tissue motion (rotation included)
//! about the pivot, `[sync] marker_origin_m` or the task's centre (see
//! [`forecast`](super::forecast)).
//!
//! The gate (beam hold), intermittent mode: just before the jaw command, the target as the
//! latest observations measured it is compared with the goal the arm went to. Observations
//! are stamped with their capture time, so the camera latency is accounted for by carrying
//! them forward with the prediction: m = p̂(t_a) + mean over the last 0.3 s of
//! (obs(t_i) − p̂(t_i)) (all as target points, t_a the predicted end of the action, when the
//! jaw has closed; the mean of about five frames keeps the camera noise from deciding). When |m − u| exceeds
//! `gate_tolerance_m` the action is held (counted once per window, [`SyncEvent::Held`]);
//! it is sent as soon as a later observation is back inside, and when the window can no longer
//! hold the action the step goes back to planning ([`DeferReason::GateHeld`]). A forecast
//! without an observation is not gated.
//!
//! The touch-up, intermittent mode with `touchup_max_m` set: the move arrives one servo delay
//! earlier; one servo delay before the jaw's start the gate's measured target (without the
//! departure's growth) is compared with the goal, and a departure in (0.5 mm,
//! `touchup_max_m`] is corrected by one `servo_cp`, the jaw waiting for the measured pose on
//! it (see [`Scheduler::touch_up`]).
//!
//! A synchronised step that has found no usable window for `no_window_report_s` is reported
//! once ([`SyncEvent::NoWindow`]) with the last reason it was held back.
//!
//! Acting on the measured target (intermittent): when the estimate has been neither Locked
//! nor Still for `observed_after_s`, or `observed_after_s` after the first poll has been
//! Locked or Still less than [`RHYTHM_SHARE`] of the time (exponentially forgotten over
//! `observed_after_s`: an estimate that locks for moments only) (motion with no rhythm), or a tissue step has waited that
//! long for a window and passed over three windows, the step moves to the target as the latest observation measured it once that target is slow
//! (speed over the last 0.4 s of observations below `slow_speed_m_per_s`), and acts once it
//! is still slow and within `observed_tolerance_m` of the goal; otherwise the action is held
//! (counted) and the move redone. The scheduler keeps the last [`SEEN`] observations it was
//! given (a fixed ring) for the speed.

use super::arm::{ArmCommand, Completion};
use super::config::{ExtremaUsed, Mode, SyncConfig, TargetReference};
use super::forecast::{MotionForecast, TissueMotion};
use super::latency::LatencyModel;
use super::servo_delay::{MeasuredPose, ServoDelay};
use super::step::Step;
use crate::estimator::{Extremum, ExtremumKind, MAX_EXTREMA};
use crate::rt::clock::{ns_to_s, s_to_ns};
use thiserror::Error;

/// A `[sync]` key that failed validation.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("sync.{key}: {reason}")]
pub struct SyncConfigError {
    pub key: String,
    pub reason: String,
}

/// Why a step was refused by [`Scheduler::load`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum LoadError {
    #[error("a step is already active")]
    Busy,
    #[error("the step holds a value that is not finite")]
    NotFinite,
}

/// What the shell should do now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decision {
    /// Send `cmd` now. It was due at `due_ns` (≤ now); `timed` marks a release planned for a
    /// moment (its lateness is measured), as opposed to one sent as soon as possible.
    Send {
        cmd: ArmCommand,
        due_ns: u64,
        timed: bool,
    },
    /// Nothing is due before this time; poll again then, or when an input arrives.
    WaitUntil(u64),
    /// Nothing is planned: waiting for a step, a completion, a lock or the arm.
    Wait,
}

/// Why a planned release, or a step, was held back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeferReason {
    /// The release would have been later than the window's slack.
    Late,
    /// The forecast was missing or not locked.
    NotLocked,
    /// The forecast was older than `max_estimate_age_s`.
    StaleEstimate,
    /// The arm was not ready.
    ArmNotReady,
    /// The move completed too late for the jaw action to finish inside the window.
    ActionMissedWindow,
    /// The gate held the action (the measured target was off the goal) until the window
    /// ended.
    GateHeld,
    /// The window's expected error (how far the predicted target moves from its extremum
    /// position over the extremum time's uncertainty) exceeded `window_tolerance_m`.
    Uncertain,
}

impl DeferReason {
    pub const ALL: [DeferReason; 7] = [
        DeferReason::Late,
        DeferReason::NotLocked,
        DeferReason::StaleEstimate,
        DeferReason::ArmNotReady,
        DeferReason::ActionMissedWindow,
        DeferReason::GateHeld,
        DeferReason::Uncertain,
    ];

    fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            DeferReason::Late => "late",
            DeferReason::NotLocked => "not_locked",
            DeferReason::StaleEstimate => "stale_estimate",
            DeferReason::ArmNotReady => "arm_not_ready",
            DeferReason::ActionMissedWindow => "action_missed_window",
            DeferReason::GateHeld => "gate_held",
            DeferReason::Uncertain => "uncertain_window",
        }
    }
}

/// What happened, for telemetry and for whoever drives the task (`step` counts the steps
/// loaded, from 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SyncEvent {
    Sent {
        step: u64,
        cmd: ArmCommand,
        due_ns: u64,
        sent_ns: u64,
        /// The extremum an intermittent move or action aims at.
        extremum_ns: Option<u64>,
    },
    Completed {
        step: u64,
        completion: Completion,
        /// The latency bin the duration was learned into.
        bin: usize,
    },
    Deferred {
        step: u64,
        reason: DeferReason,
        extremum_ns: Option<u64>,
        t_ns: u64,
    },
    StepDone {
        step: u64,
        t_ns: u64,
    },
    /// The gate held the action of `step` at its window: the measured target was `miss_m`
    /// from the goal (once per window).
    Held {
        step: u64,
        extremum_ns: Option<u64>,
        miss_m: f64,
        t_ns: u64,
    },
    /// A goal of `step` was refused before it was sent: outside the workspace box, or
    /// `correction_m` from the step's target (beyond `max_correction_m`). The scheduler sends
    /// nothing more; whoever drives the task stops it with [`SyncEvent::refusal_line`].
    GoalRefused {
        step: u64,
        goal: [f64; 3],
        correction_m: f64,
        reason: GoalRefusal,
        t_ns: u64,
    },
    /// Full mode held the action of `step`: the tracking residual was `residual_m` (`None`:
    /// not yet judged again since an earlier hold), beyond `servo_delay.track_tolerance_m`.
    /// Once per hold; the servo delay is re-learned.
    TrackingHeld {
        step: u64,
        residual_m: Option<f64>,
        t_ns: u64,
    },
    /// Full mode held the action of `step` on its tracking residual for `held_ns` without
    /// it coming back within `tolerance_m`: the scheduler sends nothing more and whoever
    /// drives the task stops it with [`SyncEvent::refusal_line`].
    TrackingLost {
        step: u64,
        residual_m: Option<f64>,
        tolerance_m: f64,
        held_ns: u64,
        t_ns: u64,
    },
    /// The synchronised `step`, ready since `since_ns`, has found no window it could use for
    /// `no_window_report_s`; `reason` is the last one it was held back for (`None`: the
    /// forecast predicted no extremum ahead). Once per step.
    NoWindow {
        step: u64,
        since_ns: u64,
        t_ns: u64,
        reason: Option<DeferReason>,
    },
}

/// Why a goal was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GoalRefusal {
    /// Outside `[sync] workspace_min_m` .. `workspace_max_m`.
    OutsideWorkspace,
    /// Farther from the step's target than `[sync] max_correction_m`.
    CorrectionTooLarge,
}

impl SyncEvent {
    /// The one-line reason the scheduler halted: a [`SyncEvent::GoalRefused`] or a
    /// [`SyncEvent::TrackingLost`] (`None` for other events).
    pub fn refusal_line(&self) -> Option<String> {
        if let SyncEvent::TrackingLost {
            step,
            residual_m,
            tolerance_m,
            held_ns,
            ..
        } = *self
        {
            let held_s = ns_to_s(held_ns);
            let tolerance_mm = tolerance_m * 1e3;
            return Some(match residual_m {
                Some(r) => format!(
                    "step {step}: the arm does not follow its servo_cp set-points: tracking residual {:.1} mm, beyond sync.servo_delay.track_tolerance_m = {tolerance_mm:.1} mm for {held_s:.1} s",
                    r * 1e3
                ),
                None => format!(
                    "step {step}: the arm does not follow its servo_cp set-points as far as can be judged: after a hold its tracking residual could not be judged again (too few moving set-points) for {held_s:.1} s (sync.servo_delay.track_tolerance_m = {tolerance_mm:.1} mm)"
                ),
            });
        }
        let SyncEvent::GoalRefused {
            step,
            goal,
            correction_m,
            reason,
            ..
        } = *self
        else {
            return None;
        };
        let g = goal.map(|v| v * 1e3);
        let why = match reason {
            GoalRefusal::OutsideWorkspace => {
                "outside the arm workspace (sync.workspace_min_m/max_m)"
            }
            GoalRefusal::CorrectionTooLarge => "a correction beyond sync.max_correction_m",
        };
        Some(format!(
            "step {step}: goal ({:.1}, {:.1}, {:.1}) mm refused before sending: {why} (correction {:.1} mm)",
            g[0],
            g[1],
            g[2],
            correction_m * 1e3
        ))
    }

    /// The one-line explanation of a [`SyncEvent::NoWindow`] (`None` for other events).
    pub fn no_window_line(&self) -> Option<String> {
        let SyncEvent::NoWindow {
            step,
            since_ns,
            t_ns,
            reason,
        } = *self
        else {
            return None;
        };
        let why = reason.map_or("no extremum predicted ahead", DeferReason::name);
        Some(format!(
            "step {step}: no usable window for {:.0} s (last reason: {why})",
            ns_to_s(t_ns.saturating_sub(since_ns))
        ))
    }
}

/// Counts of everything the scheduler did and refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SyncCounters {
    /// Moves of tissue steps sent.
    pub releases: u64,
    /// Jaw actions of tissue steps sent.
    pub actions: u64,
    /// Commands of unsynchronised steps sent.
    pub unsynchronised: u64,
    /// Full mode `servo_cp` corrections sent, and ticks skipped (not locked, arm not ready,
    /// or fallen behind).
    pub servo_sent: u64,
    pub servo_skipped: u64,
    pub completions: u64,
    /// Completions that matched no command in flight, or ended before they started.
    pub unmatched_completions: u64,
    pub send_failures: u64,
    /// Extrema passed over because the step became ready too late to reach them.
    pub skipped_unreachable: u64,
    pub steps_done: u64,
    /// Actions the gate held (once per window).
    pub holds: u64,
    /// Steps reported as finding no window (`SyncEvent::NoWindow`).
    pub no_window: u64,
    /// Goals refused before sending (`SyncEvent::GoalRefused`): the scheduler then halts.
    pub goals_refused: u64,
    /// Intermittent touch-ups sent, and those refused (no time left in the window for one,
    /// or a goal outside the workspace box or `max_correction_m`).
    pub touchups: u64,
    pub touchups_refused: u64,
    deferrals: [u64; DeferReason::ALL.len()],
}

impl SyncCounters {
    pub fn deferrals(&self, reason: DeferReason) -> u64 {
        self.deferrals[reason.index()]
    }

    pub fn total_deferrals(&self) -> u64 {
        self.deferrals.iter().sum()
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Nothing of the step is in flight.
    Ready,
    Moving {
        id: u64,
        bin: usize,
        window: Option<Extremum>,
    },
    /// Full mode: streaming `servo_cp` set-points along a ramp from `from` onto the tracked
    /// target; on it one servo delay (as learned at each tick) after the ramp's end.
    Tracking {
        since_ns: u64,
        from: [f64; 3],
        ramp_ns: u64,
    },
    /// The move is done; the jaw action is next.
    ActionReady {
        window: Option<Extremum>,
        since_ns: u64,
        /// The gate has held the action in this window.
        held: bool,
    },
    Acting {
        id: u64,
        bin: usize,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Active {
    step: Step,
    /// The resolved goal: the tissue target, the fixed goal, or last goal + offset.
    goal: [f64; 3],
    phase: Phase,
    /// When the step last became ready to release.
    ready_ns: u64,
    /// Intermittent: extrema at or before this time are no longer candidates.
    not_before_ns: u64,
    /// Intermittent: the last release planned under a usable forecast.
    planned: Option<(Extremum, u64)>,
    /// Full mode: next servo tick.
    servo_next_ns: Option<u64>,
    /// Reasons already counted for an as-soon-as-possible release of this step.
    blocked: u8,
    /// When the step was loaded.
    loaded_ns: u64,
    /// The step moves and acts on the measured target (see the module documentation).
    observed: bool,
    /// Windows the step has passed over (deferred or out of reach).
    windows_missed: u32,
    /// The last reason the step was held back, and whether its lack of a window was reported.
    last_reason: Option<DeferReason>,
    reported: bool,
    /// Full mode: since when the action is held on the tracking residual.
    track_held_since: Option<u64>,
    /// Intermittent: the touch-up of the move just made.
    touch: TouchUp,
}

/// Intermittent: where the touch-up before the jaw stands (see [`SyncConfig::touchup_max_m`]).
#[derive(Debug, Clone, Copy, PartialEq)]
enum TouchUp {
    /// Not yet decided for this move.
    Due,
    /// Sent at `sent_ns` to `goal`; the jaw waits for the arm's measured pose on it.
    Sent { goal: [f64; 3], sent_ns: u64 },
    /// Decided: made, not needed or refused.
    Settled,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum PendingKind {
    Move {
        bin: usize,
        goal: [f64; 3],
        window: Option<Extremum>,
    },
    Jaw {
        bin: usize,
        window: Option<Extremum>,
    },
    Servo {
        goal: [f64; 3],
    },
    TouchUp {
        goal: [f64; 3],
    },
}

/// What the touch-up leaves to do (see [`Scheduler::touch_up`]).
enum Touch {
    /// This first (its set-point sent, or a wait).
    First(Decision),
    /// On to the jaw.
    Go,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Pending {
    cmd: ArmCommand,
    due_ns: u64,
    kind: PendingKind,
}

/// The release scheduler. See the module documentation.
#[derive(Debug, Clone)]
pub struct Scheduler {
    mode: Mode,
    extrema_used: ExtremaUsed,
    max_age_ns: u64,
    servo_period_ns: u64,
    /// Full mode's servo delay: learned from the measured pose, `servo_lookahead_s` before.
    servo_delay: ServoDelay,
    servo_speed: f64,
    servo_accel: f64,
    action_tolerance_m: f64,
    window_tolerance_m: f64,
    workspace: [[f64; 3]; 2],
    max_correction_m: f64,
    touchup_max_m: f64,
    /// The arm's latest measured pose.
    arm_at: Option<MeasuredPose>,
    /// Full mode's tracking monitor: the tolerance (0: off), the longest hold, and whether
    /// the last judgement was beyond it (then an unjudged residual holds too).
    track_tolerance_m: f64,
    track_timeout_ns: u64,
    track_tripped: bool,
    /// A still stream may be judged: `servo_delay.min_motion_m` ≤ the tolerance.
    track_still: bool,
    /// A goal was refused, or the arm lost its tracking: nothing more is sent.
    halted: bool,
    /// The refusal still to be reported by the current poll.
    refusal: Option<(GoalRefusal, [f64; 3], f64)>,
    /// The last slack found: (step, forecast made, extremum) and the slack, ns.
    slack_cache: Option<((u64, u64, u64), u64)>,
    /// The marker frame's origin at the zero pose (the 6-D correction's pivot), m.
    pivot: [f64; 3],
    reference: TargetReference,
    gate_m: f64,
    no_window_ns: u64,
    observed_after_ns: u64,
    slow_m_per_s: f64,
    observed_m: f64,
    seen: Seen,
    /// The first poll, and the last one given a Locked or Still forecast.
    first_poll_ns: Option<u64>,
    rhythm_ns: u64,
    /// The share of time the forecast was Locked or Still, exponentially forgotten over
    /// `observed_after_s` (1 before the first poll).
    locked_share: f64,
    latency: LatencyModel,
    last_goal: [f64; 3],
    next_id: u64,
    step_index: u64,
    active: Option<Active>,
    pending: Option<Pending>,
    counters: SyncCounters,
    /// Times of the latest and the previous [`Scheduler::poll`].
    latest_poll_ns: u64,
    previous_poll_ns: u64,
}

/// Observations kept for the measured target's speed.
pub const SEEN: usize = 16;
/// Baseline of the measured target's speed, ns.
const SPEED_BASELINE_NS: u64 = 400_000_000;
/// A step that waits `observed_after_s` acts on the measured target only once it has also
/// passed over this many windows (slow rhythms have long gaps between windows).
const WINDOWS_BEFORE_OBSERVED: u32 = 3;
/// An observation older than this is not acted on, ns.
const OBSERVATION_MAX_AGE_NS: u64 = 250_000_000;
/// The gate averages the measurement's departure from the prediction over the observations
/// of this span before the newest (about five frames at 15 fps: the camera's noise, 1 mm per
/// axis in one frame, would otherwise hold good actions and pass bad ones), ns.
const GATE_SPAN_NS: u64 = 300_000_000;
/// Below this share of the time Locked or Still, the motion has no rhythm to synchronise
/// with (see the module documentation).
const RHYTHM_SHARE: f64 = 0.25;
/// The touch-up corrects departures above this (the five-frame mean of the camera's noise is
/// about 0.45 mm per axis), m.
const TOUCHUP_MIN_M: f64 = 0.0005;
/// The touch-up is done when the arm's measured pose is this close to its set-point, m.
const TOUCHUP_ARRIVED_M: f64 = 0.0003;
/// Valid bits of x, y and z.
const TRANSLATION_AXES: u8 = 0b111;

/// The last observations the scheduler was given: capture time and pose, oldest first from
/// `next` (a ring).
#[derive(Debug, Clone, Copy)]
struct Seen {
    obs: [(u64, [f64; 6]); SEEN],
    len: usize,
    next: usize,
}

impl Seen {
    fn push(&mut self, t_ns: u64, pose: [f64; 6]) {
        if self.len > 0 && self.obs[(self.next + SEEN - 1) % SEEN].0 >= t_ns {
            return;
        }
        self.obs[self.next] = (t_ns, pose);
        self.next = (self.next + 1) % SEEN;
        self.len = (self.len + 1).min(SEEN);
    }

    /// The newest capture time not after `until_ns`, and the mean of `value(capture time,
    /// pose)` over the observations captured within `span_ns` before it; `None` when there is
    /// none or when `value` is `None` for one of them.
    fn mean_over(
        &self,
        until_ns: u64,
        span_ns: u64,
        value: impl Fn(u64, &[f64; 6]) -> Option<[f64; 3]>,
    ) -> Option<(u64, [f64; 3])> {
        let at = |k: usize| self.obs[(self.next + SEEN - 1 - k) % SEEN];
        let mut taken = (0..self.len)
            .map(at)
            .skip_while(|&(t, _)| t > until_ns)
            .peekable();
        let newest = taken.peek()?.0;
        let mut sum = [0.0; 3];
        let mut count = 0usize;
        for (t, pose) in taken {
            if newest - t > span_ns {
                break;
            }
            let v = value(t, &pose)?;
            count += 1;
            for i in 0..3 {
                sum[i] += v[i];
            }
        }
        Some((newest, sum.map(|v| v / count as f64)))
    }

    /// The newest capture time, and the mean of `point` over the observations of the last
    /// baseline and over the baseline before (for the speed); `None` until both hold one.
    fn means(&self, point: impl Fn(&[f64; 6]) -> Option<[f64; 3]>) -> Option<(u64, [[f64; 3]; 2])> {
        if self.len == 0 {
            return None;
        }
        let at = |k: usize| self.obs[(self.next + SEEN - 1 - k) % SEEN];
        let newest = at(0).0;
        let mut sums = [[0.0; 3]; 2];
        let mut counts = [0usize; 2];
        for (t, pose) in (0..self.len).map(at) {
            let w = (newest - t) / SPEED_BASELINE_NS;
            if w > 1 {
                break;
            }
            let p = point(&pose)?;
            let w = w as usize;
            counts[w] += 1;
            for i in 0..3 {
                sums[w][i] += p[i];
            }
        }
        if counts.contains(&0) {
            return None;
        }
        Some((
            newest,
            std::array::from_fn(|w| std::array::from_fn(|i| sums[w][i] / counts[w] as f64)),
        ))
    }
}

/// The error model's search: the longest slack considered, and its resolution, ns.
const SLACK_MAX_NS: u64 = 1_000_000_000;
const SLACK_RESOLUTION_NS: u64 = 5_000_000;

/// Duration of a smoothstep ramp (3u² − 2u³) over `d` m whose peak speed (1.5 d/T) and
/// peak acceleration (6 d/T²) stay within `v` and `a`, s.
fn ramp_duration_s(d: f64, v: f64, a: f64) -> f64 {
    (1.5 * d / v).max((6.0 * d / a).sqrt())
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn add(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn extremum_ns(w: &Option<Extremum>) -> Option<u64> {
    w.map(|e| e.t_ns)
}

impl Scheduler {
    /// A scheduler whose arm starts with its tool at `start_goal` (m, base frame), for a task
    /// centred on `task_centre` (the pivot unless `marker_origin_m` is set).
    pub fn new(
        cfg: &SyncConfig,
        start_goal: [f64; 3],
        task_centre: [f64; 3],
    ) -> Result<Scheduler, SyncConfigError> {
        cfg.validate()
            .map_err(|(key, reason)| SyncConfigError { key, reason })?;
        for (key, v) in [("start_goal", start_goal), ("task_centre", task_centre)] {
            if !v.iter().all(|x| x.is_finite()) {
                return Err(SyncConfigError {
                    key: key.into(),
                    reason: format!("{v:?} is not finite"),
                });
            }
        }
        Ok(Scheduler {
            mode: cfg.mode,
            extrema_used: cfg.extrema,
            max_age_ns: s_to_ns(cfg.max_estimate_age_s),
            servo_period_ns: cfg.servo_period_ns(),
            servo_delay: ServoDelay::new(
                &cfg.servo_delay,
                cfg.servo_lookahead_s,
                cfg.servo_period_ns(),
            ),
            servo_speed: cfg.servo_speed_m_per_s,
            servo_accel: cfg.servo_acceleration_m_per_s2,
            action_tolerance_m: cfg.action_tolerance_m,
            window_tolerance_m: cfg.window_tolerance_m,
            workspace: [cfg.workspace_min_m, cfg.workspace_max_m],
            max_correction_m: cfg.max_correction_m,
            touchup_max_m: cfg.touchup_max_m,
            arm_at: None,
            track_tolerance_m: cfg.servo_delay.track_tolerance_m,
            track_timeout_ns: s_to_ns(cfg.servo_delay.track_timeout_s),
            track_tripped: false,
            track_still: cfg.servo_delay.min_motion_m <= cfg.servo_delay.track_tolerance_m,
            halted: false,
            refusal: None,
            slack_cache: None,
            pivot: cfg.pivot(task_centre),
            reference: cfg.target_reference,
            gate_m: cfg.gate_tolerance_m,
            no_window_ns: s_to_ns(cfg.no_window_report_s),
            observed_after_ns: s_to_ns(cfg.observed_after_s),
            slow_m_per_s: cfg.slow_speed_m_per_s,
            observed_m: cfg.observed_tolerance_m,
            first_poll_ns: None,
            rhythm_ns: 0,
            locked_share: 1.0,
            seen: Seen {
                obs: [(0, [0.0; 6]); SEEN],
                len: 0,
                next: 0,
            },
            latency: LatencyModel::new(&cfg.latency),
            last_goal: start_goal,
            next_id: 1,
            step_index: 0,
            active: None,
            pending: None,
            counters: SyncCounters::default(),
            latest_poll_ns: 0,
            previous_poll_ns: 0,
        })
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn counters(&self) -> &SyncCounters {
        &self.counters
    }

    pub fn latency(&self) -> &LatencyModel {
        &self.latency
    }

    /// Full mode's servo delay, learned or its prior.
    pub fn servo_delay(&self) -> &ServoDelay {
        &self.servo_delay
    }

    /// The arm's measured pose arrived: full mode learns its servo delay from it.
    pub fn on_measured(&mut self, m: MeasuredPose) {
        self.servo_delay.on_measured(m);
        if self.arm_at.is_none_or(|a| m.t_ns > a.t_ns) && m.position.iter().all(|v| v.is_finite()) {
            self.arm_at = Some(m);
        }
    }

    /// Whether no step is active (the next one may be loaded).
    pub fn is_idle(&self) -> bool {
        self.active.is_none()
    }

    /// Index of the active step, or of the next one when idle.
    pub fn step_index(&self) -> u64 {
        self.step_index
    }

    /// Makes `step` the active step; it becomes ready to release at `now_ns`.
    pub fn load(&mut self, step: Step, now_ns: u64) -> Result<(), LoadError> {
        if self.active.is_some() {
            return Err(LoadError::Busy);
        }
        let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
        let goal = match step {
            Step::Tissue { target, jaw_rad } => {
                if !finite(&target) || !jaw_rad.is_none_or(f64::is_finite) {
                    return Err(LoadError::NotFinite);
                }
                target
            }
            Step::Fixed { goal } if finite(&goal) => goal,
            Step::Offset { delta } if finite(&delta) => add(&self.last_goal, &delta),
            Step::Jaw { angle_rad } if angle_rad.is_finite() => self.last_goal,
            _ => return Err(LoadError::NotFinite),
        };
        self.active = Some(Active {
            step,
            goal,
            phase: Phase::Ready,
            ready_ns: now_ns,
            not_before_ns: 0,
            planned: None,
            servo_next_ns: None,
            blocked: 0,
            loaded_ns: now_ns,
            observed: false,
            windows_missed: 0,
            last_reason: None,
            reported: false,
            track_held_since: None,
            touch: TouchUp::Due,
        });
        self.pending = None;
        Ok(())
    }

    fn take_id(&mut self) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        id
    }

    fn usable<'f, F: MotionForecast>(
        &self,
        forecast: Option<&'f F>,
        now_ns: u64,
    ) -> Result<&'f F, DeferReason> {
        let f = forecast.ok_or(DeferReason::NotLocked)?;
        if !f.is_locked() {
            Err(DeferReason::NotLocked)
        } else if now_ns.saturating_sub(f.made_ns()) > self.max_age_ns {
            Err(DeferReason::StaleEstimate)
        } else {
            Ok(f)
        }
    }

    fn defer(
        &mut self,
        reason: DeferReason,
        extremum: Option<&Extremum>,
        now_ns: u64,
        events: &mut impl FnMut(SyncEvent),
    ) {
        self.counters.deferrals[reason.index()] += 1;
        let step = self.step_index;
        if let Some(a) = self.active.as_mut() {
            a.last_reason = Some(reason);
            if let Some(e) = extremum {
                a.windows_missed += 1;
                a.not_before_ns = a.not_before_ns.max(e.t_ns.max(e.window_ns[1]));
                a.planned = None;
            }
        }
        events(SyncEvent::Deferred {
            step,
            reason,
            extremum_ns: extremum.map(|e| e.t_ns),
            t_ns: now_ns,
        });
    }

    /// Counts an as-soon-as-possible step held back for `reason`, once per step and reason.
    fn block(&mut self, reason: DeferReason, now_ns: u64, events: &mut impl FnMut(SyncEvent)) {
        let bit = 1u8 << reason.index();
        if let Some(a) = self.active.as_mut()
            && a.blocked & bit == 0
        {
            a.blocked |= bit;
            self.defer(reason, None, now_ns, events);
        }
    }

    /// `timed`: the thread had the chance to sleep until `due_ns` (it lay ahead at the
    /// previous poll), so its lateness measures the release timing. A release that
    /// re-planning moved into the past is sent at once and not counted as late.
    /// A goal outside the workspace box, or a correction beyond the maximum, is refused
    /// (the scheduler halts) instead.
    fn send(&mut self, cmd: ArmCommand, due_ns: u64, timed: bool, kind: PendingKind) -> Decision {
        if let PendingKind::Move { goal, .. }
        | PendingKind::Servo { goal }
        | PendingKind::TouchUp { goal } = kind
        {
            let target = self.active.map_or(goal, |a| a.goal);
            let correction = distance(&goal, &target);
            let [lo, hi] = self.workspace;
            let inside = (0..3).all(|i| goal[i] >= lo[i] && goal[i] <= hi[i]);
            let reason = if !inside {
                Some(GoalRefusal::OutsideWorkspace)
            } else if correction.is_nan() || correction > self.max_correction_m {
                Some(GoalRefusal::CorrectionTooLarge)
            } else {
                None
            };
            if let Some(reason) = reason {
                self.halted = true;
                self.counters.goals_refused += 1;
                self.refusal = Some((reason, goal, correction));
                return Decision::Wait;
            }
        }
        self.pending = Some(Pending { cmd, due_ns, kind });
        Decision::Send { cmd, due_ns, timed }
    }

    /// Whether a goal was refused or the arm lost its tracking (nothing more is sent).
    pub fn is_halted(&self) -> bool {
        self.halted
    }

    /// A `move_cp` to `goal`, its execution time learned into `bin`.
    fn send_move(
        &mut self,
        goal: [f64; 3],
        bin: usize,
        due_ns: u64,
        timed: bool,
        window: Option<Extremum>,
    ) -> Decision {
        let id = self.take_id();
        let kind = PendingKind::Move { bin, goal, window };
        self.send(ArmCommand::MoveCp { goal, id }, due_ns, timed, kind)
    }

    /// A jaw command to `angle_rad`, its execution time learned into the jaw bin.
    fn send_jaw(
        &mut self,
        angle_rad: f64,
        due_ns: u64,
        timed: bool,
        window: Option<Extremum>,
    ) -> Decision {
        let id = self.take_id();
        let bin = self.latency.jaw_bin();
        let kind = PendingKind::Jaw { bin, window };
        self.send(ArmCommand::Jaw { angle_rad, id }, due_ns, timed, kind)
    }

    /// Decides what is due at `now_ns`. Call it whenever an input arrives and at the time the
    /// previous decision named.
    pub fn poll<F: MotionForecast>(
        &mut self,
        now_ns: u64,
        forecast: Option<&F>,
        arm_ready: bool,
        events: &mut impl FnMut(SyncEvent),
    ) -> Decision {
        if self.halted {
            self.pending = None;
            return Decision::Wait;
        }
        let d = self.decide(now_ns, forecast, arm_ready, events);
        if let Some((reason, goal, correction_m)) = self.refusal.take() {
            events(SyncEvent::GoalRefused {
                step: self.step_index,
                goal,
                correction_m,
                reason,
                t_ns: now_ns,
            });
        }
        d
    }

    fn decide<F: MotionForecast>(
        &mut self,
        now_ns: u64,
        forecast: Option<&F>,
        arm_ready: bool,
        events: &mut impl FnMut(SyncEvent),
    ) -> Decision {
        self.pending = None;
        self.previous_poll_ns = std::mem::replace(&mut self.latest_poll_ns, now_ns);
        let first = *self.first_poll_ns.get_or_insert(now_ns);
        let locked = forecast.is_some_and(|f| f.is_locked());
        if locked {
            self.rhythm_ns = now_ns;
        }
        self.rhythm_ns = self.rhythm_ns.max(first);
        if self.observed_after_ns > 0 {
            let dt = now_ns.saturating_sub(self.previous_poll_ns.max(first)) as f64;
            let keep = (-dt / self.observed_after_ns as f64).exp();
            self.locked_share =
                keep * self.locked_share + (1.0 - keep) * f64::from(u8::from(locked));
        }
        // An observation without the marker's position (lost marker) measures nothing.
        if let Some(f) = forecast
            && let Some(obs) = f.latest()
            && obs.valid & TRANSLATION_AXES == TRANSLATION_AXES
        {
            let mean = f.mean_pose();
            let pose = std::array::from_fn(|k| {
                if obs.valid & (1 << k) != 0 {
                    obs.pose[k]
                } else {
                    mean[k]
                }
            });
            self.seen.push(obs.t_ns, pose);
        }
        let Some(a) = self.active else {
            return Decision::Wait;
        };
        match a.phase {
            Phase::Ready => match (a.step, self.mode) {
                (Step::Tissue { .. }, Mode::Intermittent) => {
                    self.plan_intermittent(now_ns, forecast, arm_ready, events)
                }
                (Step::Tissue { .. }, Mode::Full) => {
                    let f = match self.usable(forecast, now_ns) {
                        Ok(f) => f,
                        Err(reason) => {
                            self.block(reason, now_ns, events);
                            return Decision::Wait;
                        }
                    };
                    if !arm_ready {
                        self.block(DeferReason::ArmNotReady, now_ns, events);
                        return Decision::Wait;
                    }
                    // Track: a ramp of servo_cp set-points from the last goal onto the target
                    // carried by the motion predicted one servo delay ahead.
                    let lead_ns = self.track_lead_ns(&a.step);
                    let Some(track) = self.carried(f, &a.goal, now_ns.saturating_add(lead_ns))
                    else {
                        return Decision::Wait;
                    };
                    let ramp_ns = s_to_ns(ramp_duration_s(
                        distance(&track, &self.last_goal),
                        self.servo_speed,
                        self.servo_accel,
                    ));
                    if let Some(act) = self.active.as_mut() {
                        act.phase = Phase::Tracking {
                            since_ns: now_ns,
                            from: self.last_goal,
                            ramp_ns,
                        };
                        act.servo_next_ns = Some(now_ns);
                    }
                    self.counters.releases += 1;
                    self.servo(now_ns, forecast, arm_ready, events)
                }
                (Step::Jaw { angle_rad }, _) => {
                    if !arm_ready {
                        self.block(DeferReason::ArmNotReady, now_ns, events);
                        return Decision::Wait;
                    }
                    self.send_jaw(angle_rad, now_ns, false, None)
                }
                _ => self.send_unsynchronised(a.goal, arm_ready, now_ns, events),
            },
            Phase::ActionReady {
                window,
                since_ns,
                held,
            } => {
                let Some(angle_rad) = a.step.action_jaw_rad() else {
                    return Decision::Wait;
                };
                match (self.mode, window) {
                    (Mode::Intermittent, None) if a.observed => {
                        self.act_observed(angle_rad, since_ns, forecast, arm_ready, now_ns, events)
                    }
                    (Mode::Intermittent, Some(w)) => {
                        let f = match self.usable(forecast, now_ns) {
                            Ok(f) => f,
                            Err(reason) => {
                                self.back_to_planning(reason, &w, now_ns, events);
                                return Decision::Wait;
                            }
                        };
                        // The jaw closes at the extremum; it may start later as long as the
                        // error model keeps the closing moment within the tolerance.
                        let action_ns = self.latency.predict_ns(self.latency.jaw_bin());
                        let start = w.t_ns.saturating_sub(action_ns);
                        let due = now_ns.max(start);
                        let last_start = w
                            .t_ns
                            .saturating_add(self.slack_ns(f, &a.goal, w.t_ns))
                            .saturating_sub(action_ns);
                        if due > last_start {
                            let reason = if held {
                                DeferReason::GateHeld
                            } else {
                                DeferReason::ActionMissedWindow
                            };
                            self.back_to_planning(reason, &w, now_ns, events);
                            return Decision::Wait;
                        }
                        match self.touch_up(f, &a, start, last_start, action_ns, arm_ready, now_ns)
                        {
                            Touch::First(d) => return d,
                            Touch::Go => {}
                        }
                        if due > now_ns {
                            return Decision::WaitUntil(due);
                        }
                        if !arm_ready {
                            return Decision::Wait;
                        }
                        if let Some(miss_m) =
                            self.gate_miss(f, &a.goal, now_ns.saturating_add(action_ns))
                        {
                            if !held {
                                self.hold(&w, since_ns, miss_m, now_ns, events);
                            }
                            return Decision::WaitUntil(last_start.saturating_add(1));
                        }
                        // An action the gate held goes when the gate opens: not a timed
                        // release, so its delay is not counted as lateness.
                        let timed = start > since_ns && !held;
                        let due = if timed { start } else { since_ns };
                        self.send_jaw(angle_rad, due, timed, window)
                    }
                    _ => {
                        if !arm_ready {
                            self.block(DeferReason::ArmNotReady, now_ns, events);
                            return Decision::Wait;
                        }
                        self.send_jaw(angle_rad, now_ns, false, window)
                    }
                }
            }
            Phase::Tracking { .. } => self.servo(now_ns, forecast, arm_ready, events),
            Phase::Moving { .. } | Phase::Acting { .. } => Decision::Wait,
        }
    }

    /// A move to `goal` sent now, outside any window (unsynchronised steps, and tissue steps
    /// while the marker is still).
    fn send_unsynchronised(
        &mut self,
        goal: [f64; 3],
        arm_ready: bool,
        now_ns: u64,
        events: &mut impl FnMut(SyncEvent),
    ) -> Decision {
        if !arm_ready {
            self.block(DeferReason::ArmNotReady, now_ns, events);
            return Decision::Wait;
        }
        let bin = self.latency.move_bin(distance(&goal, &self.last_goal));
        self.send_move(goal, bin, now_ns, false, None)
    }

    /// Full mode: how long a jaw command sent at the end of a servo stream takes to close:
    /// the servo delay (the set-points still in flight ahead of it) plus the jaw's own time,
    /// learned net of that delay (its prior before), so that a delay that changes and is
    /// learned again moves the lead at once.
    fn action_lead_ns(&self) -> u64 {
        let jaw = self.latency.predict_ns(self.latency.jaw_bin());
        jaw.saturating_add(self.servo_delay.delay_ns())
    }

    /// Full mode: how far ahead the set-points of `step` aim: the servo delay, or for a step
    /// that acts, the jaw's execution time (the arm stops tracking when the jaw takes over,
    /// so it waits where the tissue point will be when the jaw has closed).
    fn track_lead_ns(&self, step: &Step) -> u64 {
        match step.action_jaw_rad() {
            Some(_) => self.action_lead_ns(),
            None => self.servo_delay.delay_ns(),
        }
    }

    /// Full mode, tracking: the next `servo_cp` set-point, if due; once on the target (a
    /// servo_cp has no completion: the ramp's end plus the servo delay), the jaw action, or
    /// the step is done.
    fn servo<F: MotionForecast>(
        &mut self,
        now_ns: u64,
        forecast: Option<&F>,
        arm_ready: bool,
        events: &mut impl FnMut(SyncEvent),
    ) -> Decision {
        let Some(a) = self.active else {
            return Decision::Wait;
        };
        let Phase::Tracking {
            since_ns,
            from,
            ramp_ns,
        } = a.phase
        else {
            return Decision::Wait;
        };
        let settled_ns = since_ns
            .saturating_add(ramp_ns)
            .saturating_add(self.servo_delay.delay_ns());
        let lead_ns = self.track_lead_ns(&a.step);
        let Some(next) = a.servo_next_ns else {
            return Decision::Wait;
        };
        let holding = now_ns >= settled_ns
            && a.step.action_jaw_rad().is_some()
            && self.tracking_hold(now_ns, events);
        if self.halted {
            return Decision::Wait;
        }
        // While held, the stream goes on at its ticks (the delay is re-learned from it).
        let until = |t: u64| if holding { t } else { t.min(settled_ns) };
        if now_ns >= settled_ns && !holding {
            if let Some(act) = self.active.as_mut() {
                act.servo_next_ns = None;
                act.phase = Phase::ActionReady {
                    window: None,
                    since_ns: now_ns,
                    held: false,
                };
            }
            if a.step.action_jaw_rad().is_some() {
                return self.decide(now_ns, forecast, arm_ready, events);
            }
            self.finish_step(now_ns, events);
            return Decision::Wait;
        }
        if now_ns < next {
            return Decision::WaitUntil(until(next));
        }
        let goal = match self.usable(forecast, now_ns) {
            Ok(f) if arm_ready => self
                .carried(f, &a.goal, now_ns.saturating_add(lead_ns))
                .map(|track| {
                    let u = if ramp_ns == 0 {
                        1.0
                    } else {
                        (now_ns.saturating_sub(since_ns) as f64 / ramp_ns as f64).min(1.0)
                    };
                    // Smoothstep: zero speed at both ends of the ramp.
                    let s = u * u * (3.0 - 2.0 * u);
                    add(&from, &sub(&track, &from).map(|d| d * s))
                }),
            _ => None,
        };
        match goal {
            Some(goal) => {
                let id = self.take_id();
                self.send(
                    ArmCommand::ServoCp { goal, id },
                    next,
                    true,
                    PendingKind::Servo { goal },
                )
            }
            None => {
                self.counters.servo_skipped += 1;
                let following = self.next_tick(next, now_ns);
                if let Some(a) = self.active.as_mut() {
                    a.servo_next_ns = Some(following);
                }
                Decision::WaitUntil(until(following))
            }
        }
    }

    /// Full mode, a step about to act: whether its action is held on the tracking residual
    /// (see the module documentation). Starts a hold (re-learning the delay) and halts the
    /// scheduler when one has lasted `track_timeout_s`.
    fn tracking_hold(&mut self, now_ns: u64, events: &mut impl FnMut(SyncEvent)) -> bool {
        if self.track_tolerance_m <= 0.0 {
            return false;
        }
        let residual = self.servo_delay.tracking_residual_m(now_ns).or_else(|| {
            self.track_still
                .then(|| self.servo_delay.still_residual_m(now_ns))
                .flatten()
        });
        let beyond = residual.map_or(self.track_tripped, |r| r > self.track_tolerance_m);
        let step = self.step_index;
        let Some(a) = self.active.as_mut() else {
            return false;
        };
        if !beyond {
            if let Some(r) = residual {
                self.servo_delay.judged(r);
            }
            self.track_tripped = false;
            a.track_held_since = None;
            return false;
        }
        self.track_tripped = true;
        match a.track_held_since {
            None => {
                a.track_held_since = Some(now_ns);
                self.servo_delay.relearn();
                events(SyncEvent::TrackingHeld {
                    step,
                    residual_m: residual,
                    t_ns: now_ns,
                });
            }
            Some(since) if now_ns.saturating_sub(since) >= self.track_timeout_ns => {
                self.halted = true;
                events(SyncEvent::TrackingLost {
                    step,
                    residual_m: residual,
                    tolerance_m: self.track_tolerance_m,
                    held_ns: now_ns - since,
                    t_ns: now_ns,
                });
            }
            Some(_) => {}
        }
        true
    }

    /// The tissue point `target` carried by the motion predicted at `t_ns`.
    fn carried<F: MotionForecast>(&self, f: &F, target: &[f64; 3], t_ns: u64) -> Option<[f64; 3]> {
        Some(
            f.motion(&self.reference_pose(f), t_ns)?
                .carry(target, &self.pivot),
        )
    }

    /// The error model: how long after the extremum at `s_ns` the tissue point `target` stays
    /// within `action_tolerance_m` of where it is at `s_ns` (so the jaw may close that late),
    /// found by bisection to [`SLACK_RESOLUTION_NS`] up to [`SLACK_MAX_NS`].
    /// Cached per (step, forecast, extremum): polls between estimates reuse it.
    fn slack_ns<F: MotionForecast>(&mut self, f: &F, target: &[f64; 3], s_ns: u64) -> u64 {
        let key = (self.step_index, f.made_ns(), s_ns);
        if let Some((k, slack)) = self.slack_cache
            && k == key
        {
            return slack;
        }
        let slack = self.find_slack_ns(f, target, s_ns);
        self.slack_cache = Some((key, slack));
        slack
    }

    fn find_slack_ns<F: MotionForecast>(&self, f: &F, target: &[f64; 3], s_ns: u64) -> u64 {
        let Some(u) = self.carried(f, target, s_ns) else {
            return 0;
        };
        let within = |dt: u64| {
            self.carried(f, target, s_ns.saturating_add(dt))
                .is_some_and(|p| distance(&p, &u) <= self.action_tolerance_m)
        };
        if within(SLACK_MAX_NS) {
            return SLACK_MAX_NS;
        }
        let (mut lo, mut hi) = (0, SLACK_MAX_NS);
        while hi - lo > SLACK_RESOLUTION_NS {
            let mid = lo + (hi - lo) / 2;
            if within(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }

    /// The window's expected error: how far the tissue point `target` is predicted to be from
    /// where it is at the extremum `e`, one standard deviation of the extremum's time before
    /// and after it (capped at [`SLACK_MAX_NS`]), m. Flat dwells score low, sharp peaks and
    /// vague forecasts high; infinite without a prediction.
    fn expected_error_m<F: MotionForecast>(&self, f: &F, target: &[f64; 3], e: &Extremum) -> f64 {
        let sigma_ns = if e.t_std_s.is_finite() {
            s_to_ns(e.t_std_s.max(0.0)).min(SLACK_MAX_NS)
        } else {
            SLACK_MAX_NS
        };
        let Some(u) = self.carried(f, target, e.t_ns) else {
            return f64::INFINITY;
        };
        [
            e.t_ns.saturating_sub(sigma_ns),
            e.t_ns.saturating_add(sigma_ns),
        ]
        .iter()
        .map(|&t| {
            self.carried(f, target, t)
                .map_or(f64::INFINITY, |p| distance(&p, &u))
        })
        .fold(0.0, f64::max)
    }

    /// The first tick after `now_ns` on the grid of `due_ns`; ticks passed over are skipped.
    fn next_tick(&mut self, due_ns: u64, now_ns: u64) -> u64 {
        let p = self.servo_period_ns;
        let next = due_ns.saturating_add(p);
        if next > now_ns {
            return next;
        }
        let behind = (now_ns - next) / p + 1;
        self.counters.servo_skipped += behind;
        next.saturating_add(behind.saturating_mul(p))
    }

    /// The pose tissue targets are given at (`[sync] target_reference`).
    fn reference_pose<F: MotionForecast>(&self, f: &F) -> [f64; 6] {
        match self.reference {
            TargetReference::Home => [0.0; 6],
            TargetReference::Mean => f.mean_pose(),
        }
    }

    /// The measured target of the active step (each observation carried about the pivot
    /// from the mean pose, averaged over the last speed baseline against the camera noise)
    /// and its speed (that mean against the previous baseline's), m and m/s; `None` without
    /// enough fresh observations.
    fn measured<F: MotionForecast>(&self, f: &F, now_ns: u64) -> Option<([f64; 3], f64)> {
        let a = self.active?;
        let reference = self.reference_pose(f);
        let (t1, [m1, m0]) = self
            .seen
            .means(|p| Some(TissueMotion::between(&reference, p)?.carry(&a.goal, &self.pivot)))?;
        if now_ns.saturating_sub(t1) > OBSERVATION_MAX_AGE_NS {
            return None;
        }
        Some((m1, distance(&m1, &m0) / (ns_to_s(SPEED_BASELINE_NS))))
    }

    /// Whether the motion has no rhythm to synchronise with: the forecast has been neither
    /// Locked nor Still for `observed_after_s`, or, `observed_after_s` after the first poll,
    /// for most of the time (an estimate that locks for moments only).
    fn without_rhythm(&self, now_ns: u64) -> bool {
        let since_first = now_ns.saturating_sub(self.first_poll_ns.unwrap_or(now_ns));
        now_ns.saturating_sub(self.rhythm_ns) >= self.observed_after_ns
            || (since_first >= self.observed_after_ns && self.locked_share < RHYTHM_SHARE)
    }

    /// Acting on the measured target: the move to it, when it is slow and the arm is ready.
    fn move_observed<F: MotionForecast>(
        &mut self,
        f: &F,
        arm_ready: bool,
        now_ns: u64,
    ) -> Option<Decision> {
        let (m, speed) = self.measured(f, now_ns)?;
        if speed > self.slow_m_per_s || !arm_ready {
            return None;
        }
        if let Some(a) = self.active.as_mut() {
            a.observed = true;
            a.planned = None;
        }
        let bin = self.latency.move_bin(distance(&m, &self.last_goal));
        Some(self.send_move(m, bin, now_ns, false, None))
    }

    /// Acting on the measured target: the jaw, when the target is still slow and within the
    /// gate of the goal; otherwise the action is held (counted) and the move redone.
    fn act_observed<F: MotionForecast>(
        &mut self,
        angle_rad: f64,
        since_ns: u64,
        forecast: Option<&F>,
        arm_ready: bool,
        now_ns: u64,
        events: &mut impl FnMut(SyncEvent),
    ) -> Decision {
        let Some((m, speed)) = forecast.and_then(|f| self.measured(f, now_ns)) else {
            return Decision::Wait;
        };
        let miss = distance(&m, &self.last_goal);
        if speed <= self.slow_m_per_s && miss <= self.observed_m {
            if !arm_ready {
                return Decision::Wait;
            }
            return self.send_jaw(angle_rad, since_ns.max(now_ns), false, None);
        }
        self.counters.holds += 1;
        events(SyncEvent::Held {
            step: self.step_index,
            extremum_ns: None,
            miss_m: miss,
            t_ns: now_ns,
        });
        if let Some(a) = self.active.as_mut() {
            a.phase = Phase::Ready;
            a.ready_ns = now_ns;
        }
        Decision::Wait
    }

    /// The gate: how far the target, as the latest observation measured it and carried to
    /// `act_end_ns` by the prediction, is from the goal the arm was sent to, when beyond
    /// `gate_tolerance_m` (`None`: inside, gate off, or no observation to judge by).
    fn gate_miss<F: MotionForecast>(
        &self,
        f: &F,
        target: &[f64; 3],
        act_end_ns: u64,
    ) -> Option<f64> {
        if self.gate_m <= 0.0 {
            return None;
        }
        let miss = distance(
            &self.measured_at(f, target, act_end_ns, true)?,
            &self.last_goal,
        );
        (miss > self.gate_m).then_some(miss)
    }

    /// The tissue point `target` as the latest observations measured it, carried to
    /// `act_end_ns` by the prediction (see the module documentation; `drift`: with the
    /// departure's growth carried too, as the gate does); `None` without an observation to
    /// judge by.
    fn measured_at<F: MotionForecast>(
        &self,
        f: &F,
        target: &[f64; 3],
        act_end_ns: u64,
        drift: bool,
    ) -> Option<[f64; 3]> {
        let reference = self.reference_pose(f);
        let at = |pose: &[f64; 6]| {
            Some(TissueMotion::between(&reference, pose)?.carry(target, &self.pivot))
        };
        // How far the measured target departs from the predicted one, averaged over the last
        // frames against the camera noise, and how fast that departure grows (the mean of the
        // span before against it), carried to the action's end: a model that put the
        // extremum too late sees the target already leaving, not its lagging mean.
        let departure = |from_ns: u64| {
            self.seen.mean_over(from_ns, GATE_SPAN_NS, |t, obs| {
                Some(sub(&at(obs)?, &at(&f.pose(t)?)?))
            })
        };
        let (newest, recent) = departure(u64::MAX)?;
        let drift = match departure(newest.saturating_sub(GATE_SPAN_NS + 1)) {
            Some((_, earlier)) if drift => {
                sub(&recent, &earlier).map(|d| d / (ns_to_s(GATE_SPAN_NS)))
            }
            _ => [0.0; 3],
        };
        let lead_s = ns_to_s(act_end_ns.saturating_sub(newest)) + 0.5 * ns_to_s(GATE_SPAN_NS);
        let ahead = add(&recent, &drift.map(|v| v * lead_s));
        Some(add(&at(&f.pose(act_end_ns)?)?, &ahead))
    }

    /// Intermittent: how much earlier than the jaw's start a move of `step` arrives, to leave
    /// room for the touch-up: one servo delay, or 0 with the touch-up off or no action.
    fn touchup_lead_ns(&self, step: &Step) -> u64 {
        if self.touchup_max_m > 0.0 && step.action_jaw_rad().is_some() {
            self.servo_delay.delay_ns()
        } else {
            0
        }
    }

    /// Intermittent, the move done and the jaw's start at `start_ns` (at the latest
    /// `last_start_ns`): the touch-up (see [`SyncConfig::touchup_max_m`]). One servo delay
    /// before the jaw's start, the target the latest observations measured, carried to when
    /// the jaw will have closed, is compared with the goal; a departure above
    /// [`TOUCHUP_MIN_M`] and within `touchup_max_m` (beyond it, the gate's to hold) is sent
    /// as one `servo_cp` set-point, and the jaw waits for the arm's measured pose within
    /// [`TOUCHUP_ARRIVED_M`] of it. Refused (counted) when the jaw could no longer start in
    /// the window one servo delay from now, or the goal is outside the workspace box or
    /// `max_correction_m`; without an observation or a departure worth it, not needed.
    #[allow(clippy::too_many_arguments)]
    fn touch_up<F: MotionForecast>(
        &mut self,
        f: &F,
        a: &Active,
        start_ns: u64,
        last_start_ns: u64,
        action_ns: u64,
        arm_ready: bool,
        now_ns: u64,
    ) -> Touch {
        let lead_ns = self.touchup_lead_ns(&a.step);
        match a.touch {
            _ if lead_ns == 0 => Touch::Go,
            TouchUp::Settled => Touch::Go,
            TouchUp::Sent { goal, sent_ns } => {
                let on = self.arm_at.is_some_and(|m| {
                    m.t_ns > sent_ns && distance(&m.position, &goal) <= TOUCHUP_ARRIVED_M
                });
                if on || now_ns >= last_start_ns {
                    self.settle_touch();
                    Touch::Go
                } else {
                    Touch::First(Decision::WaitUntil(last_start_ns))
                }
            }
            TouchUp::Due => {
                let at_ns = start_ns.saturating_sub(lead_ns);
                if now_ns < at_ns {
                    return Touch::First(Decision::WaitUntil(at_ns));
                }
                if !arm_ready {
                    return Touch::First(Decision::Wait);
                }
                let effective_ns = now_ns.saturating_add(lead_ns);
                let close_ns = effective_ns.max(start_ns).saturating_add(action_ns);
                let Some(m) = self.measured_at(f, &a.goal, close_ns, false) else {
                    self.settle_touch();
                    return Touch::Go;
                };
                let d = distance(&m, &self.last_goal);
                if d <= TOUCHUP_MIN_M || d > self.touchup_max_m {
                    self.settle_touch();
                    return Touch::Go;
                }
                let [lo, hi] = self.workspace;
                let inside = (0..3).all(|i| m[i] >= lo[i] && m[i] <= hi[i]);
                if effective_ns > last_start_ns
                    || !inside
                    || distance(&m, &a.goal) > self.max_correction_m
                {
                    self.counters.touchups_refused += 1;
                    self.settle_touch();
                    return Touch::Go;
                }
                let id = self.take_id();
                Touch::First(self.send(
                    ArmCommand::ServoCp { goal: m, id },
                    now_ns,
                    false,
                    PendingKind::TouchUp { goal: m },
                ))
            }
        }
    }

    fn settle_touch(&mut self) {
        if let Some(a) = self.active.as_mut() {
            a.touch = TouchUp::Settled;
        }
    }

    /// The gate holds the action at window `w`: counted and reported once per window.
    fn hold(
        &mut self,
        w: &Extremum,
        since_ns: u64,
        miss_m: f64,
        now_ns: u64,
        events: &mut impl FnMut(SyncEvent),
    ) {
        self.counters.holds += 1;
        if let Some(a) = self.active.as_mut() {
            a.phase = Phase::ActionReady {
                window: Some(*w),
                since_ns,
                held: true,
            };
        }
        events(SyncEvent::Held {
            step: self.step_index,
            extremum_ns: Some(w.t_ns),
            miss_m,
            t_ns: now_ns,
        });
    }

    /// Reports, once per step, a synchronised step still waiting for a usable window
    /// `no_window_report_s` after it became ready.
    fn report_no_window(&mut self, now_ns: u64, events: &mut impl FnMut(SyncEvent)) {
        let step = self.step_index;
        let Some(a) = self.active.as_mut() else {
            return;
        };
        if a.reported || now_ns.saturating_sub(a.loaded_ns) < self.no_window_ns {
            return;
        }
        a.reported = true;
        self.counters.no_window += 1;
        events(SyncEvent::NoWindow {
            step,
            since_ns: a.loaded_ns,
            t_ns: now_ns,
            reason: a.last_reason,
        });
    }

    fn back_to_planning(
        &mut self,
        reason: DeferReason,
        window: &Extremum,
        now_ns: u64,
        events: &mut impl FnMut(SyncEvent),
    ) {
        if let Some(a) = self.active.as_mut() {
            a.phase = Phase::Ready;
            a.ready_ns = now_ns;
        }
        self.defer(reason, Some(window), now_ns, events);
    }

    fn plan_intermittent<F: MotionForecast>(
        &mut self,
        now_ns: u64,
        forecast: Option<&F>,
        arm_ready: bool,
        events: &mut impl FnMut(SyncEvent),
    ) -> Decision {
        let Some(a) = self.active else {
            return Decision::Wait;
        };
        let patient = now_ns.saturating_sub(a.loaded_ns) >= self.observed_after_ns
            && a.windows_missed >= WINDOWS_BEFORE_OBSERVED;
        let f = match self.usable(forecast, now_ns) {
            Ok(f) if patient && !f.is_still() => {
                if let Some(d) = self.move_observed(f, arm_ready, now_ns) {
                    return d;
                }
                f
            }
            Ok(f) => f,
            Err(DeferReason::NotLocked)
                if self.without_rhythm(now_ns)
                    && let Some(f) = forecast
                    && let Some(d) = self.move_observed(f, arm_ready, now_ns) =>
            {
                return d;
            }
            Err(reason) => {
                if let Some((e, release)) = a.planned
                    && now_ns >= release
                {
                    self.defer(reason, Some(&e), now_ns, events);
                }
                if let Some(act) = self.active.as_mut() {
                    act.last_reason = Some(reason);
                }
                self.report_no_window(now_ns, events);
                return Decision::Wait;
            }
        };
        if f.is_still() {
            // The marker rests, at its mean pose: any moment will do, and the goal is the
            // target carried to where the tissue rests (a slow drift moves it from home).
            let goal = TissueMotion::between(&self.reference_pose(f), &f.mean_pose())
                .map_or(a.goal, |m| m.carry(&a.goal, &self.pivot));
            return self.send_unsynchronised(goal, arm_ready, now_ns, events);
        }
        let action_ns = match a.step.action_jaw_rad() {
            Some(_) => self.latency.predict_ns(self.latency.jaw_bin()),
            None => 0,
        };
        // Every pass either returns or moves `not_before` past one extremum.
        for _ in 0..=MAX_EXTREMA {
            let Some(a) = self.active else {
                return Decision::Wait;
            };
            let Some(e) = f.extrema().iter().copied().find(|e| {
                e.t_ns > a.not_before_ns
                    && match self.extrema_used {
                        ExtremaUsed::Both => true,
                        ExtremaUsed::Min => e.kind == ExtremumKind::Min,
                        ExtremaUsed::Max => e.kind == ExtremumKind::Max,
                    }
            }) else {
                // No extremum ahead in this forecast: wait for the next one.
                self.report_no_window(now_ns, events);
                return Decision::Wait;
            };
            let Some(m) = f.motion(&self.reference_pose(f), e.t_ns) else {
                return Decision::Wait;
            };
            let goal = m.carry(&a.goal, &self.pivot);
            let bin = self.latency.move_bin(distance(&goal, &self.last_goal));
            // Arrive when the jaw must start to close at the extremum (one servo delay before,
            // for the touch-up); the move may be late by the slack and the jaw still close
            // inside the window.
            let arrival = e
                .t_ns
                .saturating_sub(action_ns + self.touchup_lead_ns(&a.step));
            let release = arrival.saturating_sub(self.latency.predict_ns(bin));
            let slack = self.slack_ns(f, &a.goal, e.t_ns);
            if let Some(act) = self.active.as_mut() {
                act.planned = Some((e, release));
            }
            if release > now_ns {
                self.report_no_window(now_ns, events);
                return Decision::WaitUntil(release);
            }
            if now_ns - release > slack {
                if release.saturating_add(slack) < a.ready_ns {
                    // Out of reach from the moment the step became ready: not a late release.
                    self.counters.skipped_unreachable += 1;
                    if let Some(act) = self.active.as_mut() {
                        act.windows_missed += 1;
                        act.not_before_ns = e.t_ns.max(e.window_ns[1]);
                        act.planned = None;
                    }
                } else {
                    self.defer(DeferReason::Late, Some(&e), now_ns, events);
                }
                continue;
            }
            // Ranked by expected error: a window whose extremum time is too uncertain for its
            // shape (a sharp peak, a vague forecast) is passed over for a later one, until
            // the step has waited `observed_after_s`.
            if now_ns.saturating_sub(a.loaded_ns) < self.observed_after_ns
                && self.expected_error_m(f, &a.goal, &e) > self.window_tolerance_m
            {
                self.defer(DeferReason::Uncertain, Some(&e), now_ns, events);
                continue;
            }
            if !arm_ready {
                self.defer(DeferReason::ArmNotReady, Some(&e), now_ns, events);
                continue;
            }
            return self.send_move(goal, bin, release, release > self.previous_poll_ns, Some(e));
        }
        Decision::Wait
    }

    /// Commits the command of the last [`Decision::Send`]; it left at `sent_ns`.
    pub fn sent(&mut self, sent_ns: u64, events: &mut impl FnMut(SyncEvent)) {
        let Some(p) = self.pending.take() else {
            return;
        };
        let step = self.step_index;
        let Some(mut a) = self.active else {
            return;
        };
        let mut window = None;
        match p.kind {
            PendingKind::Move {
                bin,
                goal,
                window: w,
            } => {
                let id = p.cmd.id().unwrap_or(0);
                a.phase = Phase::Moving { id, bin, window: w };
                self.servo_delay.restart();
                a.planned = None;
                a.touch = TouchUp::Due;
                self.last_goal = goal;
                if a.step.is_synchronised() {
                    self.counters.releases += 1;
                } else {
                    self.counters.unsynchronised += 1;
                }
                window = w;
            }
            PendingKind::Jaw { bin, window: w } => {
                let id = p.cmd.id().unwrap_or(0);
                a.phase = Phase::Acting { id, bin };
                if a.step.is_synchronised() {
                    self.counters.actions += 1;
                } else {
                    self.counters.unsynchronised += 1;
                }
                window = w;
            }
            PendingKind::TouchUp { goal } => {
                a.touch = TouchUp::Sent { goal, sent_ns };
                self.last_goal = goal;
                self.counters.touchups += 1;
            }
            PendingKind::Servo { goal } => {
                self.servo_delay.on_setpoint(sent_ns, goal);
                self.last_goal = goal;
                self.counters.servo_sent += 1;
                let next = self.next_tick(p.due_ns, sent_ns);
                a.servo_next_ns = Some(next);
            }
        }
        self.active = Some(a);
        events(SyncEvent::Sent {
            step,
            cmd: p.cmd,
            due_ns: p.due_ns,
            sent_ns,
            extremum_ns: extremum_ns(&window),
        });
    }

    /// Drops the command of the last [`Decision::Send`]: the port refused it.
    pub fn send_failed(&mut self) {
        if self.pending.take().is_some() {
            self.counters.send_failures += 1;
        }
    }

    /// Learns from and acts on the arm's report that command `c.id` is done.
    pub fn on_completion(
        &mut self,
        c: &Completion,
        now_ns: u64,
        events: &mut impl FnMut(SyncEvent),
    ) {
        let Some(mut a) = self.active else {
            self.counters.unmatched_completions += 1;
            return;
        };
        let (bin, window) = match a.phase {
            Phase::Moving { id, bin, window } if id == c.id => (bin, window),
            Phase::Acting { id, bin } if id == c.id => (bin, None),
            _ => {
                self.counters.unmatched_completions += 1;
                return;
            }
        };
        if c.done_ns < c.sent_ns {
            self.counters.unmatched_completions += 1;
            return;
        }
        self.counters.completions += 1;
        let duration = c.done_ns - c.sent_ns;
        if self.mode == Mode::Full
            && a.step.is_synchronised()
            && matches!(a.phase, Phase::Acting { .. })
        {
            // The jaw's own time: it waited behind the stream's set-points still in flight.
            // Not learned before the delay is (a prior far off would bias it for long).
            if self.servo_delay.is_learned() {
                let own = duration.saturating_sub(self.servo_delay.delay_ns());
                self.latency.record(bin, own);
            }
        } else if self.mode != Mode::Full || a.step.is_synchronised() {
            // Full mode's other jaw moves (no stream ahead of them) would mix into the bin.
            self.latency.record(bin, duration);
        }
        let step = self.step_index;
        events(SyncEvent::Completed {
            step,
            completion: *c,
            bin,
        });
        let acts_next =
            matches!(a.phase, Phase::Moving { .. }) && a.step.action_jaw_rad().is_some();
        if acts_next {
            a.phase = Phase::ActionReady {
                window,
                since_ns: now_ns,
                held: false,
            };
            self.active = Some(a);
        } else {
            self.finish_step(now_ns, events);
        }
    }

    /// The active step is done.
    fn finish_step(&mut self, now_ns: u64, events: &mut impl FnMut(SyncEvent)) {
        let step = self.step_index;
        self.active = None;
        self.pending = None;
        self.counters.steps_done += 1;
        self.step_index += 1;
        events(SyncEvent::StepDone { step, t_ns: now_ns });
    }
}
