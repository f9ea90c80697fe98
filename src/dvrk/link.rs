//! The pure core of the client's receive side: accept datagrams from the pinned streamer
//! only, decode them, keep the latest arm state, check each pose is one the arm can have,
//! latch the arm's errors, and turn the arm's busy → idle transitions into completions of the
//! command in flight.
//!
//! Owns the source rule, the completion rule, the pose plausibility rule, the arm-readiness
//! rule ([`health`]) and the per-reason counters. Time is a parameter (`u64` ns
//! CLOCK_MONOTONIC arrival times); no I/O, no clock.
//!
//! Source rule. Only datagrams from the streamer's IP are read. With a configured port
//! (`dvrk.streamer = "host:port"`), only that port; with port 0 the first well-formed
//! datagram from the IP pins its port ([`LinkCore::peer`]; the client sends every command
//! there). Anything from another IP or port is counted (`wrong_source`, `wrong_port`) and
//! dropped: it never updates the state and never moves the pin.
//!
//! Completion rule. A move (`move_cp`, `jaw/move_jp`) completes when, after the command was
//! sent, the arm reported `IsBusy: true` and then `IsBusy: false` with the measured pose
//! (for `jaw/move_jp` the measured jaw) within `dvrk.goal_tolerance_m`
//! (`dvrk.jaw_goal_tolerance_rad`) of the goal. An idle report that ends a busy period away
//! from the goal (a busy flap, a move cancelled by a `servo_cp`, a forged report) completes
//! nothing: it is counted as `idle_off_goal` and the command waits for another busy period;
//! a move that never completes still fails at `command_timeout_s`. `hold` completes at the
//! first idle report after it was sent. `servo_cp` is never tracked and leaves the command in
//! flight be. A new tracked command replaces the one in flight (`superseded`). A FAULT,
//! DISABLED/PAUSED or unhomed report fails the command in flight.
//!
//! Latched faults ([`LinkFault`]). The arm's `error` event, a `measured_cp` farther from the
//! base than `dvrk.pose_bound_m`, and a `measured_cp` that moved farther since the previous
//! one than `dvrk.max_pose_speed_m_per_s` × the time between them + `dvrk.pose_jump_slack_m`
//! are latched in [`ArmState::fault`]: the pose is not taken, the command in flight fails with
//! the fault, and [`health`] refuses every later motion command with it. The arm's `warning`
//! events are counted (the client prints them).

use super::codec::{DecodeError, decode_reports};
use super::config::DvrkConfig;
use super::error::{ARM_TEXT_MAX, ArmError, ArmText, CommandFailure, LinkFault};
use super::message::{ArmMode, ArmPose, Command, CommandKind, OperatingState};
use crate::counters::counters;
use crate::rt::clock::{ns_to_s, s_to_ns};
use std::net::{IpAddr, SocketAddr};

/// The latest arm state as reported by the streamer, with arrival times (`…_ns == 0`: never).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    /// Last accepted `measured_cp`.
    pub pose: ArmPose,
    pub pose_ns: u64,
    /// Last `operating_state`.
    pub operating: OperatingState,
    pub state_ns: u64,
    /// Last `jaw/measured_js` position.
    pub jaw_rad: f64,
    pub jaw_ns: u64,
    /// Arrival of the last accepted datagram of any kind.
    pub last_rx_ns: u64,
    /// The first latched fault (arm error or implausible pose), if any.
    pub fault: Option<LinkFault>,
}

const TEXT_WORDS: usize = ARM_TEXT_MAX / 8;
/// Number of words an [`ArmState`] packs into for lock-free publication.
pub const ARM_STATE_WORDS: usize = 21 + TEXT_WORDS;

impl Default for ArmState {
    fn default() -> Self {
        ArmState {
            pose: ArmPose::from_translation([0.0; 3]),
            pose_ns: 0,
            operating: OperatingState {
                mode: ArmMode::Undefined,
                is_homed: false,
                is_busy: false,
            },
            state_ns: 0,
            jaw_rad: 0.0,
            jaw_ns: 0,
            last_rx_ns: 0,
            fault: None,
        }
    }
}

fn fault_to_words(f: Option<LinkFault>, w: &mut [u64]) {
    let (code, a, b, c) = match f {
        None => (0, 0, 0, 0),
        Some(LinkFault::Arm(text)) => {
            let (bytes, len) = text.raw();
            for (i, chunk) in bytes.chunks_exact(8).enumerate() {
                let mut word = [0u8; 8];
                word.copy_from_slice(chunk);
                w[3 + i] = u64::from_le_bytes(word);
            }
            (1, u32::from(len), 0, 0)
        }
        Some(LinkFault::PoseOutOfBound {
            distance_mm,
            limit_mm,
        }) => (2, distance_mm, limit_mm, 0),
        Some(LinkFault::PoseJump {
            jump_mm,
            dt_ms,
            limit_mm,
        }) => (3, jump_mm, dt_ms, limit_mm),
    };
    w[0] = code | u64::from(a) << 8;
    w[1] = u64::from(b);
    w[2] = u64::from(c);
}

fn fault_from_words(w: &[u64]) -> Option<LinkFault> {
    let a = (w[0] >> 8) as u32;
    let (b, c) = (w[1] as u32, w[2] as u32);
    match w[0] & 0xff {
        1 => {
            let mut bytes = [0u8; ARM_TEXT_MAX];
            for (i, chunk) in bytes.chunks_exact_mut(8).enumerate() {
                chunk.copy_from_slice(&w[3 + i].to_le_bytes());
            }
            Some(LinkFault::Arm(ArmText::from_raw(bytes, a as u8)))
        }
        2 => Some(LinkFault::PoseOutOfBound {
            distance_mm: a,
            limit_mm: b,
        }),
        3 => Some(LinkFault::PoseJump {
            jump_mm: a,
            dt_ms: b,
            limit_mm: c,
        }),
        _ => None,
    }
}

impl ArmState {
    pub(crate) fn to_words(self) -> [u64; ARM_STATE_WORDS] {
        let mut w = [0u64; ARM_STATE_WORDS];
        for (i, v) in self.pose.rotation.iter().flatten().enumerate() {
            w[i] = v.to_bits();
        }
        for (i, v) in self.pose.translation.iter().enumerate() {
            w[9 + i] = v.to_bits();
        }
        w[12] = self.pose_ns;
        w[13] = u64::from(self.operating.mode.code())
            | u64::from(self.operating.is_homed) << 8
            | u64::from(self.operating.is_busy) << 9;
        w[14] = self.state_ns;
        w[15] = self.jaw_rad.to_bits();
        w[16] = self.jaw_ns;
        w[17] = self.last_rx_ns;
        fault_to_words(self.fault, &mut w[18..]);
        w
    }

    pub(crate) fn from_words(w: &[u64; ARM_STATE_WORDS]) -> ArmState {
        let f = |i: usize| f64::from_bits(w[i]);
        ArmState {
            pose: ArmPose {
                rotation: [[f(0), f(1), f(2)], [f(3), f(4), f(5)], [f(6), f(7), f(8)]],
                translation: [f(9), f(10), f(11)],
            },
            pose_ns: w[12],
            operating: OperatingState {
                mode: ArmMode::from_code(w[13] & 0xff).unwrap_or(ArmMode::Undefined),
                is_homed: w[13] & (1 << 8) != 0,
                is_busy: w[13] & (1 << 9) != 0,
            },
            state_ns: w[14],
            jaw_rad: f(15),
            jaw_ns: w[16],
            last_rx_ns: w[17],
            fault: fault_from_words(&w[18..]),
        }
    }
}

/// Whether the arm can take a motion command at `now_ns`, judged from its latest state.
pub fn health(state: &ArmState, now_ns: u64, link_timeout_ns: u64) -> Result<(), ArmError> {
    if let Some(f) = state.fault {
        return Err(ArmError::Latched(f));
    }
    if state.last_rx_ns == 0 || state.state_ns == 0 {
        return Err(ArmError::NotConnected);
    }
    // Nothing may move, nor the scheduler plan from, an arm whose position is not known.
    if state.pose_ns == 0 {
        return Err(ArmError::NoPose);
    }
    let silent = now_ns.saturating_sub(state.last_rx_ns);
    if silent > link_timeout_ns {
        return Err(ArmError::LinkTimeout {
            silent_ms: silent / 1_000_000,
            limit_ms: link_timeout_ns / 1_000_000,
        });
    }
    fault_of(&state.operating).map_or(Ok(()), Err)
}

fn fault_of(s: &OperatingState) -> Option<ArmError> {
    match s.mode {
        ArmMode::Fault => Some(ArmError::Fault),
        ArmMode::Enabled if !s.is_homed => Some(ArmError::NotHomed),
        ArmMode::Enabled => None,
        mode => Some(ArmError::NotEnabled { mode }),
    }
}

/// Where a tracked move must end for its busy → idle transition to complete it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    /// `hold` (and the untracked `servo_cp`): no position to reach.
    None,
    /// `move_cp`: the goal's translation, m.
    Translation([f64; 3]),
    /// `jaw/move_jp`: the jaw angle, rad.
    Jaw(f64),
}

/// A command the client sent, as handed to the receive side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sent {
    pub command_id: u64,
    pub kind: CommandKind,
    pub sent_ns: u64,
    pub goal: Goal,
}

impl Sent {
    /// `cmd`, sent with id `command_id` at `sent_ns`.
    pub fn of(cmd: &Command, command_id: u64, sent_ns: u64) -> Sent {
        let goal = match cmd {
            Command::MoveCp(f) => Goal::Translation(f.translation),
            Command::JawMoveJp(a) => Goal::Jaw(*a),
            Command::ServoCp(_) | Command::Hold => Goal::None,
        };
        Sent {
            command_id,
            kind: cmd.kind(),
            sent_ns,
            goal,
        }
    }
}

pub(crate) const SENT_WORDS: usize = 6;

/// What the release thread publishes: the command just sent, or the cancellation of one
/// whose send failed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SentUpdate {
    Sent(Sent),
    Cancelled { command_id: u64 },
}

impl SentUpdate {
    pub(crate) fn to_words(self) -> [u64; SENT_WORDS] {
        match self {
            SentUpdate::Sent(s) => {
                let (g, tag) = match s.goal {
                    Goal::None => ([0.0; 3], 0),
                    Goal::Translation(t) => (t, 1),
                    Goal::Jaw(a) => ([a, 0.0, 0.0], 2),
                };
                [
                    s.command_id,
                    s.sent_ns,
                    s.kind.to_code() | tag << 8,
                    g[0].to_bits(),
                    g[1].to_bits(),
                    g[2].to_bits(),
                ]
            }
            SentUpdate::Cancelled { command_id } => [command_id, 0, 0, 0, 0, 0],
        }
    }

    pub(crate) fn from_words(w: &[u64; SENT_WORDS]) -> SentUpdate {
        let g = |i: usize| f64::from_bits(w[i]);
        let goal = match w[2] >> 8 {
            1 => Goal::Translation([g(3), g(4), g(5)]),
            2 => Goal::Jaw(g(3)),
            _ => Goal::None,
        };
        match CommandKind::from_code(w[2] & 0xff) {
            Some(kind) => SentUpdate::Sent(Sent {
                command_id: w[0],
                kind,
                sent_ns: w[1],
                goal,
            }),
            None => SentUpdate::Cancelled { command_id: w[0] },
        }
    }
}

/// A tracked command that completed: the scheduler learns command-to-completion durations
/// from these.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Completion {
    pub command_id: u64,
    pub kind: CommandKind,
    pub sent_ns: u64,
    /// Arrival of the report that completed it (the busy → idle transition).
    pub done_ns: u64,
}

impl Completion {
    pub fn duration_ns(&self) -> u64 {
        self.done_ns.saturating_sub(self.sent_ns)
    }
}

/// What the receive thread hands the release thread for each tracked command.
pub type CompletionEvent = Result<Completion, CommandFailure>;

counters! {
    /// Everything the receive side counted: datagrams, every reason one was dropped, and
    /// completion bookkeeping.
    LinkCounters, SharedLinkCounters;
    /// Datagrams received (accepted or not).
    received,
    /// Datagrams that updated the arm state.
    accepted,
    /// Dropped: from an IP other than the streamer's.
    wrong_source,
    /// Dropped: from the streamer's IP but not its (configured or pinned) port.
    wrong_port,
    /// Dropped: zero bytes.
    empty,
    /// Dropped: longer than the datagram limit.
    too_large,
    /// Dropped: not JSON.
    not_json,
    /// Dropped: JSON but not an object.
    not_object,
    /// Dropped: an object with no report the controller reads.
    no_known_key,
    /// Dropped: a report with missing fields or wrong types.
    bad_payload,
    /// Dropped: a report marked `"Valid": false`.
    not_valid,
    /// Dropped: a `measured_cp` whose rotation is not a rotation.
    not_rotation,
    /// Link faults: a `measured_cp` outside `pose_bound_m` or jumping faster than the arm can
    /// move (not taken as the pose; latched).
    implausible_pose,
    /// The arm's `error` events (latched).
    arm_errors,
    /// The arm's `warning` events.
    arm_warnings,
    /// The arm's `status` events.
    arm_status,
    /// Keys skipped inside accepted or dropped datagrams (reports the controller ignores).
    unknown_keys,
    /// Busy periods of a tracked move that ended away from its goal (completed nothing).
    idle_off_goal,
    /// Tracked commands replaced by a newer command before they completed.
    superseded,
    /// Completions and failures dropped because the completion ring was full.
    ring_full,
    /// Socket receive errors other than timeouts.
    socket_errors,
    /// Completions delivered.
    completed,
    /// Command failures delivered (fault, not enabled, not homed, arm error, timeout).
    failed,
}

impl LinkCounters {
    fn count(&mut self, e: &DecodeError) {
        let c = match e {
            DecodeError::Empty => &mut self.empty,
            DecodeError::TooLarge { .. } => &mut self.too_large,
            DecodeError::NotJson => &mut self.not_json,
            DecodeError::NotAnObject => &mut self.not_object,
            // `decode_reports` never reports `MultipleCommands` (a reports object may hold
            // several keys); it is grouped with the other "nothing usable" outcome.
            DecodeError::NoKnownKey | DecodeError::MultipleCommands => &mut self.no_known_key,
            DecodeError::BadPayload { .. } => &mut self.bad_payload,
            DecodeError::NotValid { .. } => &mut self.not_valid,
            DecodeError::NotARotation { .. } => &mut self.not_rotation,
        };
        *c += 1;
    }

    /// Datagrams dropped for any reason.
    pub fn dropped(&self) -> u64 {
        self.wrong_source
            + self.wrong_port
            + self.empty
            + self.too_large
            + self.not_json
            + self.not_object
            + self.no_known_key
            + self.bad_payload
            + self.not_valid
            + self.not_rotation
    }
}

/// The receive side's checks, from the `[dvrk]` section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkChecks {
    pub command_timeout_ns: u64,
    pub goal_tolerance_m: f64,
    pub jaw_goal_tolerance_rad: f64,
    pub pose_bound_m: f64,
    pub max_pose_speed_m_per_s: f64,
    pub pose_jump_slack_m: f64,
}

impl LinkChecks {
    /// The checks `cfg` configures.
    pub fn of(cfg: &DvrkConfig) -> LinkChecks {
        LinkChecks {
            command_timeout_ns: s_to_ns(cfg.command_timeout_s),
            goal_tolerance_m: cfg.goal_tolerance_m,
            jaw_goal_tolerance_rad: cfg.jaw_goal_tolerance_rad,
            pose_bound_m: cfg.pose_bound_m,
            max_pose_speed_m_per_s: cfg.max_pose_speed_m_per_s,
            pose_jump_slack_m: cfg.pose_jump_slack_m,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Tracked {
    sent: Sent,
    saw_busy: bool,
}

/// The outcome of one datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Handled {
    /// Counted and ignored.
    Dropped,
    /// The state was updated; possibly a command completed or failed.
    Accepted(Option<CompletionEvent>),
}

/// The receive side's state machine.
#[derive(Debug, Clone)]
pub struct LinkCore {
    streamer: SocketAddr,
    pinned: Option<SocketAddr>,
    checks: LinkChecks,
    state: ArmState,
    tracked: Option<Tracked>,
    last_warning: Option<ArmText>,
    counters: LinkCounters,
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

fn mm(m: f64) -> u32 {
    (m * 1e3).round().clamp(0.0, f64::from(u32::MAX)) as u32
}

impl LinkCore {
    /// The default `[dvrk]` checks with `command_timeout_ns`; only datagrams from
    /// `streamer_ip` are accepted, the port pinned at first contact.
    pub fn new(streamer_ip: IpAddr, command_timeout_ns: u64) -> LinkCore {
        let checks = LinkChecks {
            command_timeout_ns,
            ..LinkChecks::of(&DvrkConfig::default())
        };
        LinkCore::with_checks(SocketAddr::new(streamer_ip, 0), checks)
    }

    /// Only datagrams from `streamer` are accepted (port 0: the first well-formed one from
    /// its IP pins the port).
    pub fn with_checks(streamer: SocketAddr, checks: LinkChecks) -> LinkCore {
        let streamer = SocketAddr::new(streamer.ip().to_canonical(), streamer.port());
        LinkCore {
            streamer,
            pinned: (streamer.port() != 0).then_some(streamer),
            checks,
            state: ArmState::default(),
            tracked: None,
            last_warning: None,
            counters: LinkCounters::default(),
        }
    }

    pub fn state(&self) -> &ArmState {
        &self.state
    }

    pub fn counters(&self) -> &LinkCounters {
        &self.counters
    }

    /// The command in flight, if any.
    pub fn tracked(&self) -> Option<Sent> {
        self.tracked.map(|t| t.sent)
    }

    /// The streamer's address, once configured or pinned: where commands go.
    pub fn peer(&self) -> Option<SocketAddr> {
        self.pinned
    }

    /// The arm's last `warning` text, if any.
    pub fn last_warning(&self) -> Option<ArmText> {
        self.last_warning
    }

    /// A datagram from `src` arrived at `arrival_ns`.
    pub fn on_datagram(&mut self, bytes: &[u8], src: SocketAddr, arrival_ns: u64) -> Handled {
        self.counters.received += 1;
        let src = SocketAddr::new(src.ip().to_canonical(), src.port());
        if src.ip() != self.streamer.ip() {
            self.counters.wrong_source += 1;
            return Handled::Dropped;
        }
        if self.pinned.is_some_and(|p| p != src) {
            self.counters.wrong_port += 1;
            return Handled::Dropped;
        }
        let reports = match decode_reports(bytes) {
            Ok(r) => r,
            Err(e) => {
                self.counters.count(&e);
                return Handled::Dropped;
            }
        };
        self.pinned.get_or_insert(src);
        self.counters.accepted += 1;
        self.counters.unknown_keys += u64::from(reports.unknown_keys);
        self.state.last_rx_ns = arrival_ns;
        let mut event = None;
        if let Some(pose) = reports.measured_cp
            && let Some(fault) = self.on_pose(pose, arrival_ns)
        {
            self.counters.implausible_pose += 1;
            event = self.latch(fault, arrival_ns);
        }
        if let Some(jaw) = reports.jaw_position_rad {
            self.state.jaw_rad = jaw;
            self.state.jaw_ns = arrival_ns;
        }
        if let Some(text) = reports.error {
            self.counters.arm_errors += 1;
            event = event.or(self.latch(LinkFault::Arm(text), arrival_ns));
        }
        if let Some(text) = reports.warning {
            self.counters.arm_warnings += 1;
            self.last_warning = Some(text);
        }
        self.counters.arm_status += u64::from(reports.status);
        if let Some(os) = reports.operating_state {
            self.state.operating = os;
            self.state.state_ns = arrival_ns;
            event = event.or(self.on_operating_state(os, arrival_ns));
        }
        Handled::Accepted(event)
    }

    /// Take `pose` unless it is implausible (then the fault, and the pose is not taken).
    fn on_pose(&mut self, pose: ArmPose, t_ns: u64) -> Option<LinkFault> {
        let c = &self.checks;
        let r = distance(&pose.translation, &[0.0; 3]);
        if r > c.pose_bound_m {
            return Some(LinkFault::PoseOutOfBound {
                distance_mm: mm(r),
                limit_mm: mm(c.pose_bound_m),
            });
        }
        if self.state.pose_ns != 0 {
            let dt_s = ns_to_s(t_ns.saturating_sub(self.state.pose_ns));
            let jump = distance(&pose.translation, &self.state.pose.translation);
            let limit = c.pose_jump_slack_m + c.max_pose_speed_m_per_s * dt_s;
            if jump > limit {
                return Some(LinkFault::PoseJump {
                    jump_mm: mm(jump),
                    dt_ms: (dt_s * 1e3).round() as u32,
                    limit_mm: mm(limit),
                });
            }
        }
        self.state.pose = pose;
        self.state.pose_ns = t_ns;
        None
    }

    /// Latch `fault` (the first one stays) and fail the command in flight with it.
    fn latch(&mut self, fault: LinkFault, t_ns: u64) -> Option<CompletionEvent> {
        let fault = *self.state.fault.get_or_insert(fault);
        let sent = self.tracked.take()?.sent;
        Some(self.fail(sent, t_ns, ArmError::Latched(fault)))
    }

    fn near_goal(&self, goal: Goal) -> bool {
        match goal {
            Goal::None => true,
            Goal::Translation(t) => {
                distance(&self.state.pose.translation, &t) <= self.checks.goal_tolerance_m
            }
            Goal::Jaw(a) => (self.state.jaw_rad - a).abs() <= self.checks.jaw_goal_tolerance_rad,
        }
    }

    fn on_operating_state(&mut self, os: OperatingState, t_ns: u64) -> Option<CompletionEvent> {
        let tr = self.tracked?;
        let sent = tr.sent;
        if let Some(cause) = fault_of(&os) {
            self.tracked = None;
            return Some(self.fail(sent, t_ns, cause));
        }
        let done = match sent.kind {
            CommandKind::Hold => !os.is_busy,
            _ if os.is_busy => {
                self.tracked = Some(Tracked {
                    saw_busy: true,
                    ..tr
                });
                false
            }
            _ if !tr.saw_busy => false,
            _ if self.near_goal(sent.goal) => true,
            _ => {
                // The busy period ended away from the goal: it was not this move's end.
                self.counters.idle_off_goal += 1;
                self.tracked = Some(Tracked {
                    saw_busy: false,
                    ..tr
                });
                false
            }
        };
        if !done {
            return None;
        }
        self.tracked = None;
        self.counters.completed += 1;
        Some(Ok(Completion {
            command_id: sent.command_id,
            kind: sent.kind,
            sent_ns: sent.sent_ns,
            done_ns: t_ns,
        }))
    }

    fn fail(&mut self, sent: Sent, at_ns: u64, cause: ArmError) -> CompletionEvent {
        self.counters.failed += 1;
        Err(CommandFailure {
            command_id: sent.command_id,
            kind: sent.kind,
            sent_ns: sent.sent_ns,
            at_ns,
            cause,
        })
    }

    /// The release thread sent (or failed to send) a command.
    pub fn on_sent(&mut self, update: SentUpdate) {
        match update {
            SentUpdate::Cancelled { command_id } => {
                if self
                    .tracked
                    .is_some_and(|t| t.sent.command_id == command_id)
                {
                    self.tracked = None;
                }
            }
            SentUpdate::Sent(sent) => {
                // A `servo_cp` correction is not tracked and leaves the command in flight be.
                if !sent.kind.is_tracked() {
                    return;
                }
                // The same update seen twice (a reader racing the writer) changes nothing.
                if self
                    .tracked
                    .is_some_and(|t| t.sent.command_id == sent.command_id)
                {
                    return;
                }
                if self.tracked.is_some() {
                    self.counters.superseded += 1;
                }
                self.tracked = Some(Tracked {
                    sent,
                    saw_busy: false,
                });
            }
        }
    }

    /// Time passes: fail the command in flight once it is older than the command timeout.
    pub fn on_tick(&mut self, now_ns: u64) -> Option<CompletionEvent> {
        let sent = self.tracked?.sent;
        let waited = now_ns.saturating_sub(sent.sent_ns);
        if waited <= self.checks.command_timeout_ns {
            return None;
        }
        self.tracked = None;
        let cause = ArmError::CommandTimeout {
            command_id: sent.command_id,
            kind: sent.kind,
            waited_ms: waited / 1_000_000,
            limit_ms: self.checks.command_timeout_ns / 1_000_000,
        };
        Some(self.fail(sent, now_ns, cause))
    }

    pub fn count_ring_full(&mut self) {
        self.counters.ring_full += 1;
    }

    pub fn count_socket_error(&mut self) {
        self.counters.socket_errors += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dvrk::codec::{
        MAX_DATAGRAM, ReportKey, encode_jaw_measured_js, encode_measured_cp, encode_message_event,
        encode_operating_state,
    };
    use crate::rt::clock::NS_PER_S;
    use std::net::Ipv4Addr;

    const SRC: SocketAddr = SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), 40000);

    fn state_datagram(mode: ArmMode, homed: bool, busy: bool) -> Vec<u8> {
        let mut buf = [0u8; MAX_DATAGRAM];
        let os = OperatingState {
            mode,
            is_homed: homed,
            is_busy: busy,
        };
        let n = encode_operating_state(&os, 1.0, &mut buf).unwrap();
        buf[..n].to_vec()
    }

    /// The arm's start pose in these tests: where a `move_cp` of [`sent`] goes.
    const HOME: [f64; 3] = [0.0, 0.0, -0.12];

    fn sent(id: u64, kind: CommandKind, t: u64) -> SentUpdate {
        let cmd = match kind {
            CommandKind::MoveCp => Command::MoveCp(ArmPose::from_translation(HOME)),
            CommandKind::ServoCp => Command::ServoCp(ArmPose::from_translation(HOME)),
            CommandKind::JawMoveJp => Command::JawMoveJp(0.0),
            CommandKind::Hold => Command::Hold,
        };
        SentUpdate::Sent(Sent::of(&cmd, id, t))
    }

    fn pose_datagram(t: [f64; 3]) -> Vec<u8> {
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = encode_measured_cp("PSM1", &ArmPose::from_translation(t), 1.0, &mut buf).unwrap();
        buf[..n].to_vec()
    }

    fn accepted(h: Handled) -> Option<CompletionEvent> {
        match h {
            Handled::Accepted(e) => e,
            Handled::Dropped => panic!("dropped"),
        }
    }

    fn feed(core: &mut LinkCore, busy: bool, t: u64) -> Option<CompletionEvent> {
        match core.on_datagram(&state_datagram(ArmMode::Enabled, true, busy), SRC, t) {
            Handled::Accepted(e) => e,
            Handled::Dropped => panic!("dropped"),
        }
    }

    #[test]
    fn a_move_completes_at_busy_to_idle_not_at_the_idle_reports_before_it() {
        let mut core = LinkCore::new(SRC.ip(), NS_PER_S);
        accepted(core.on_datagram(&pose_datagram(HOME), SRC, 50));
        core.on_sent(sent(1, CommandKind::MoveCp, 100));
        assert_eq!(feed(&mut core, false, 200), None, "idle during latency");
        assert_eq!(feed(&mut core, true, 300), None);
        assert_eq!(feed(&mut core, true, 400), None);
        let done = feed(&mut core, false, 500).unwrap().unwrap();
        assert_eq!((done.command_id, done.duration_ns()), (1, 400));
        assert_eq!(feed(&mut core, false, 600), None, "completed once");
        assert_eq!(core.counters().completed, 1);
    }

    #[test]
    fn hold_completes_at_the_first_idle_report_and_servo_is_untracked() {
        let mut core = LinkCore::new(SRC.ip(), NS_PER_S);
        core.on_sent(sent(1, CommandKind::MoveCp, 100));
        core.on_sent(sent(2, CommandKind::Hold, 150));
        assert_eq!(core.counters().superseded, 1);
        assert_eq!(feed(&mut core, true, 200), None);
        let done = feed(&mut core, false, 250).unwrap().unwrap();
        assert_eq!((done.command_id, done.kind), (2, CommandKind::Hold));
        core.on_sent(sent(3, CommandKind::ServoCp, 300));
        assert_eq!(core.tracked(), None);
        // Corrections streamed while a move runs leave the move tracked.
        core.on_sent(sent(4, CommandKind::MoveCp, 400));
        core.on_sent(sent(5, CommandKind::ServoCp, 410));
        assert_eq!(core.tracked().map(|t| t.command_id), Some(4));
        assert_eq!(core.counters().superseded, 1);
    }

    #[test]
    fn faults_and_timeouts_fail_the_command_in_flight() {
        let mut core = LinkCore::new(SRC.ip(), 1_000);
        core.on_sent(sent(1, CommandKind::MoveCp, 100));
        let e = core.on_datagram(&state_datagram(ArmMode::Fault, true, false), SRC, 200);
        let Handled::Accepted(Some(Err(f))) = e else {
            panic!("{e:?}")
        };
        assert_eq!((f.command_id, f.cause), (1, ArmError::Fault));
        core.on_sent(sent(2, CommandKind::JawMoveJp, 300));
        assert_eq!(core.on_tick(1_300), None);
        let f = core.on_tick(1_301).unwrap().unwrap_err();
        assert!(matches!(
            f.cause,
            ArmError::CommandTimeout { command_id: 2, .. }
        ));
        assert_eq!(core.counters().failed, 2);
        core.on_sent(sent(3, CommandKind::MoveCp, 2_000));
        core.on_sent(SentUpdate::Cancelled { command_id: 3 });
        assert_eq!(core.tracked(), None);
    }

    #[test]
    fn other_sources_and_malformed_datagrams_are_counted() {
        let mut core = LinkCore::new(SRC.ip(), 1_000);
        let other: SocketAddr = "10.1.2.3:40000".parse().unwrap();
        let good = state_datagram(ArmMode::Enabled, true, false);
        assert_eq!(core.on_datagram(&good, other, 1), Handled::Dropped);
        assert_eq!(core.on_datagram(b"{", SRC, 2), Handled::Dropped);
        let c = core.counters();
        assert_eq!(
            (c.received, c.wrong_source, c.not_json, c.dropped()),
            (2, 1, 1, 2)
        );
        let mapped: SocketAddr = "[::ffff:127.0.0.1]:40000".parse().unwrap();
        assert!(matches!(
            core.on_datagram(&good, mapped, 3),
            Handled::Accepted(None)
        ));
    }

    #[test]
    fn state_words_round_trip_and_health_rules() {
        let mut s = ArmState::default();
        assert_eq!(health(&s, 10, 5), Err(ArmError::NotConnected));
        s.operating = OperatingState {
            mode: ArmMode::Enabled,
            is_homed: true,
            is_busy: true,
        };
        (s.state_ns, s.last_rx_ns, s.jaw_rad) = (8, 9, 0.25);
        // Enabled and homed, but no measured_cp yet: the arm's position is unknown.
        assert_eq!(health(&s, 12, 5), Err(ArmError::NoPose));
        s.pose.translation = [0.1, -0.2, 0.3];
        s.pose_ns = 7;
        assert_eq!(ArmState::from_words(&s.to_words()), s);
        assert_eq!(health(&s, 12, 5), Ok(()));
        assert!(matches!(
            health(&s, 20, 5),
            Err(ArmError::LinkTimeout { .. })
        ));
        s.operating.is_homed = false;
        assert_eq!(health(&s, 12, 5), Err(ArmError::NotHomed));
        s.operating.mode = ArmMode::Paused;
        assert_eq!(
            health(&s, 12, 5),
            Err(ArmError::NotEnabled {
                mode: ArmMode::Paused
            })
        );
    }

    #[test]
    fn a_busy_flap_away_from_the_goal_completes_nothing() {
        let mut core = LinkCore::new(SRC.ip(), NS_PER_S);
        let goal = [0.02, 0.0, -0.12];
        let cmd = Command::MoveCp(ArmPose::from_translation(goal));
        accepted(core.on_datagram(&pose_datagram(HOME), SRC, 50_000_000));
        core.on_sent(SentUpdate::Sent(Sent::of(&cmd, 1, 100_000_000)));
        assert_eq!(feed(&mut core, true, 200_000_000), None);
        // The arm is still 20 mm from the goal: a flap, not the end.
        assert_eq!(feed(&mut core, false, 300_000_000), None);
        assert_eq!(core.counters().idle_off_goal, 1);
        accepted(core.on_datagram(&pose_datagram(goal), SRC, 400_000_000));
        assert_eq!(
            feed(&mut core, false, 450_000_000),
            None,
            "idle again needs busy first"
        );
        assert_eq!(feed(&mut core, true, 500_000_000), None);
        let done = feed(&mut core, false, 600_000_000).unwrap().unwrap();
        assert_eq!((done.command_id, done.done_ns), (1, 600_000_000));

        // The jaw is judged by the measured jaw.
        let mut buf = [0u8; MAX_DATAGRAM];
        core.on_sent(SentUpdate::Sent(Sent::of(
            &Command::JawMoveJp(-0.2),
            2,
            700_000_000,
        )));
        assert_eq!(feed(&mut core, true, 710_000_000), None);
        assert_eq!(
            feed(&mut core, false, 720_000_000),
            None,
            "jaw still open at 0"
        );
        let n = encode_jaw_measured_js(-0.19, 0.0, 1.0, &mut buf).unwrap();
        accepted(core.on_datagram(&buf[..n], SRC, 730_000_000));
        assert_eq!(feed(&mut core, true, 740_000_000), None);
        assert!(feed(&mut core, false, 750_000_000).unwrap().is_ok());
        assert_eq!(core.counters().idle_off_goal, 2);
    }

    #[test]
    fn the_first_port_is_pinned_and_others_never_move_it() {
        let mut core = LinkCore::new(SRC.ip(), NS_PER_S);
        assert_eq!(core.peer(), None);
        assert_eq!(core.on_datagram(b"{", SRC, 1), Handled::Dropped);
        assert_eq!(core.peer(), None, "a malformed datagram pins nothing");
        accepted(core.on_datagram(&pose_datagram(HOME), SRC, 2));
        assert_eq!(core.peer(), Some(SRC));
        let other = SocketAddr::new(SRC.ip(), SRC.port() + 1);
        let wild = pose_datagram([0.1, 0.0, -0.12]);
        assert_eq!(core.on_datagram(&wild, other, 3), Handled::Dropped);
        assert_eq!((core.peer(), core.counters().wrong_port), (Some(SRC), 1));
        assert_eq!(core.state().pose.translation, HOME);
        // A configured port is pinned from the start.
        let checks = LinkChecks::of(&DvrkConfig::default());
        let mut core = LinkCore::with_checks(other, checks);
        assert_eq!(core.on_datagram(&wild, SRC, 1), Handled::Dropped);
        assert_eq!(core.counters().wrong_port, 1);
    }

    #[test]
    fn impossible_poses_and_arm_errors_latch_and_fail_the_command() {
        let mut core = LinkCore::new(SRC.ip(), NS_PER_S);
        accepted(core.on_datagram(&pose_datagram(HOME), SRC, 1_000_000));
        // 0.3, -0.4, 0.5 m: 707 mm from the base, beyond the 500 mm bound.
        core.on_sent(sent(1, CommandKind::MoveCp, 2_000_000));
        let f = accepted(core.on_datagram(&pose_datagram([0.3, -0.4, 0.5]), SRC, 3_000_000))
            .unwrap()
            .unwrap_err();
        assert!(matches!(
            f.cause,
            ArmError::Latched(LinkFault::PoseOutOfBound {
                distance_mm: 707,
                limit_mm: 500
            })
        ));
        assert_eq!(core.state().pose.translation, HOME, "not taken as the pose");
        assert!(health(core.state(), 3_000_000, u64::MAX).is_err());

        // 50 mm in 10 ms is 5 m/s: a jump.
        let mut core = LinkCore::new(SRC.ip(), NS_PER_S);
        accepted(core.on_datagram(&pose_datagram(HOME), SRC, 10_000_000));
        let jumped = [0.05, 0.0, -0.12];
        assert_eq!(
            accepted(core.on_datagram(&pose_datagram(jumped), SRC, 20_000_000)),
            None
        );
        assert!(matches!(
            core.state().fault,
            Some(LinkFault::PoseJump { jump_mm: 50, .. })
        ));
        assert_eq!(core.counters().implausible_pose, 1);
        // 5 mm in 10 ms is within the slack: taken.
        let mut core = LinkCore::new(SRC.ip(), NS_PER_S);
        accepted(core.on_datagram(&pose_datagram(HOME), SRC, 10_000_000));
        accepted(core.on_datagram(&pose_datagram([0.005, 0.0, -0.12]), SRC, 20_000_000));
        assert_eq!(core.state().fault, None);

        // The arm's error event fails the move with its text and latches.
        let mut buf = [0u8; MAX_DATAGRAM];
        core.on_sent(sent(2, CommandKind::MoveCp, 30_000_000));
        let text = "PSM1: unable to solve inverse kinematics";
        let n = encode_message_event(ReportKey::Error, text, 1, 2.0, &mut buf).unwrap();
        let f = accepted(core.on_datagram(&buf[..n], SRC, 40_000_000))
            .unwrap()
            .unwrap_err();
        assert_eq!(f.cause.to_string(), format!("dVRK arm error: {text}"));
        let state = ArmState::from_words(&core.state().to_words());
        assert_eq!(
            state,
            *core.state(),
            "the latched text survives publication"
        );
        assert_eq!(health(&state, 40_000_000, u64::MAX), Err(f.cause));
        // Warnings are counted, not latched.
        let mut core = LinkCore::new(SRC.ip(), NS_PER_S);
        let n = encode_message_event(ReportKey::Warning, "joint limit", 1, 2.0, &mut buf).unwrap();
        accepted(core.on_datagram(&buf[..n], SRC, 1));
        assert_eq!(core.counters().arm_warnings, 1);
        assert_eq!(core.state().fault, None);
        assert_eq!(core.last_warning().unwrap().as_str(), "joint limit");
    }
}
