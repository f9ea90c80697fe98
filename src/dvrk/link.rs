//! The pure core of the client's receive side: decode each datagram, keep the latest arm
//! state, and turn the arm's busy → idle transitions into completions of the command in flight.
//!
//! Owns the completion rule, the arm-readiness rule ([`health`]) and the per-reason counters.
//! Time is a parameter (`u64` ns CLOCK_MONOTONIC arrival times); no I/O, no clock.
//!
//! Completion rule. Moves (`move_cp`, `jaw/move_jp`) complete at the first busy → idle
//! transition the arm reports after the command was sent: an `IsBusy: true` report must be
//! seen first, so the idle reports that arrive during the command latency are not mistaken
//! for the end. `hold` completes at the first idle report after it was sent. `servo_cp` is
//! never tracked and leaves the command in flight be (full synchronisation streams it while a
//! move runs). A new tracked command replaces the one in flight (counted as `superseded`); a
//! command sent while the arm is still busy with an earlier one may complete when that one
//! ends (counted as `sent_while_busy` by the client). A FAULT, DISABLED/PAUSED or unhomed
//! report fails the command in flight, and so does `command_timeout` without completion.

use super::codec::{DecodeError, decode_reports};
use super::error::{ArmError, CommandFailure};
use super::message::{ArmMode, CommandKind, Frame, OperatingState};
use super::snapshot::shared_counters;
use std::net::{IpAddr, SocketAddr};

/// The latest arm state as reported by the streamer, with arrival times (`…_ns == 0`: never).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    /// Last `measured_cp`.
    pub pose: Frame,
    pub pose_ns: u64,
    /// Last `operating_state`.
    pub operating: OperatingState,
    pub state_ns: u64,
    /// Last `jaw/measured_js` position.
    pub jaw_rad: f64,
    pub jaw_ns: u64,
    /// Arrival of the last accepted datagram of any kind.
    pub last_rx_ns: u64,
}

/// Number of words an [`ArmState`] packs into for lock-free publication.
pub const ARM_STATE_WORDS: usize = 18;

impl Default for ArmState {
    fn default() -> Self {
        ArmState {
            pose: Frame::from_translation([0.0; 3]),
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
        }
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
        w
    }

    pub(crate) fn from_words(w: &[u64; ARM_STATE_WORDS]) -> ArmState {
        let f = |i: usize| f64::from_bits(w[i]);
        ArmState {
            pose: Frame {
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
        }
    }
}

/// Whether the arm can take a motion command at `now_ns`, judged from its latest state.
pub fn health(state: &ArmState, now_ns: u64, link_timeout_ns: u64) -> Result<(), ArmError> {
    if state.last_rx_ns == 0 || state.state_ns == 0 {
        return Err(ArmError::NotConnected);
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

/// A command the client sent, as handed to the receive side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sent {
    pub command_id: u64,
    pub kind: CommandKind,
    pub sent_ns: u64,
}

pub(crate) const SENT_WORDS: usize = 3;

/// What the release thread publishes: the command just sent, or the cancellation of one
/// whose send failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SentUpdate {
    Sent(Sent),
    Cancelled { command_id: u64 },
}

impl SentUpdate {
    pub(crate) fn to_words(self) -> [u64; SENT_WORDS] {
        match self {
            SentUpdate::Sent(s) => [s.command_id, s.sent_ns, s.kind.to_code()],
            SentUpdate::Cancelled { command_id } => [command_id, 0, 0],
        }
    }

    pub(crate) fn from_words(w: &[u64; SENT_WORDS]) -> SentUpdate {
        match CommandKind::from_code(w[2]) {
            Some(kind) => SentUpdate::Sent(Sent {
                command_id: w[0],
                kind,
                sent_ns: w[1],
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

shared_counters! {
    /// Everything the receive side counted: datagrams, every reason one was dropped, and
    /// completion bookkeeping.
    LinkCounters, SharedLinkCounters;
    /// Datagrams received (accepted or not).
    received,
    /// Datagrams that updated the arm state.
    accepted,
    /// Dropped: from an IP other than the streamer's.
    wrong_source,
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
    /// Keys skipped inside accepted or dropped datagrams (reports the controller ignores).
    unknown_keys,
    /// Tracked commands replaced by a newer command before they completed.
    superseded,
    /// Completions and failures dropped because the completion ring was full.
    ring_full,
    /// Socket receive errors other than timeouts.
    socket_errors,
    /// Completions delivered.
    completed,
    /// Command failures delivered (fault, not enabled, not homed, timeout).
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
    streamer_ip: IpAddr,
    command_timeout_ns: u64,
    state: ArmState,
    tracked: Option<Tracked>,
    counters: LinkCounters,
}

impl LinkCore {
    /// `streamer_ip`: only datagrams from it are accepted.
    pub fn new(streamer_ip: IpAddr, command_timeout_ns: u64) -> LinkCore {
        LinkCore {
            streamer_ip: streamer_ip.to_canonical(),
            command_timeout_ns,
            state: ArmState::default(),
            tracked: None,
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

    /// A datagram from `src` arrived at `arrival_ns`.
    pub fn on_datagram(&mut self, bytes: &[u8], src: SocketAddr, arrival_ns: u64) -> Handled {
        self.counters.received += 1;
        if src.ip().to_canonical() != self.streamer_ip {
            self.counters.wrong_source += 1;
            return Handled::Dropped;
        }
        let reports = match decode_reports(bytes) {
            Ok(r) => r,
            Err(e) => {
                self.counters.count(&e);
                return Handled::Dropped;
            }
        };
        self.counters.accepted += 1;
        self.counters.unknown_keys += u64::from(reports.unknown_keys);
        self.state.last_rx_ns = arrival_ns;
        if let Some(pose) = reports.measured_cp {
            self.state.pose = pose;
            self.state.pose_ns = arrival_ns;
        }
        if let Some(jaw) = reports.jaw_position_rad {
            self.state.jaw_rad = jaw;
            self.state.jaw_ns = arrival_ns;
        }
        let event = reports.operating_state.and_then(|os| {
            self.state.operating = os;
            self.state.state_ns = arrival_ns;
            self.on_operating_state(os, arrival_ns)
        });
        Handled::Accepted(event)
    }

    fn on_operating_state(&mut self, os: OperatingState, t_ns: u64) -> Option<CompletionEvent> {
        let tr = self.tracked.as_mut()?;
        let sent = tr.sent;
        if let Some(cause) = fault_of(&os) {
            self.tracked = None;
            return Some(self.fail(sent, t_ns, cause));
        }
        let done = match sent.kind {
            CommandKind::Hold => !os.is_busy,
            _ if os.is_busy => {
                tr.saw_busy = true;
                false
            }
            _ => tr.saw_busy,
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
                self.tracked = sent.kind.is_tracked().then_some(Tracked {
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
        if waited <= self.command_timeout_ns {
            return None;
        }
        self.tracked = None;
        let cause = ArmError::CommandTimeout {
            command_id: sent.command_id,
            kind: sent.kind,
            waited_ms: waited / 1_000_000,
            limit_ms: self.command_timeout_ns / 1_000_000,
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
    use crate::dvrk::codec::{MAX_DATAGRAM, encode_operating_state};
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

    fn sent(id: u64, kind: CommandKind, t: u64) -> SentUpdate {
        SentUpdate::Sent(Sent {
            command_id: id,
            kind,
            sent_ns: t,
        })
    }

    fn feed(core: &mut LinkCore, busy: bool, t: u64) -> Option<CompletionEvent> {
        match core.on_datagram(&state_datagram(ArmMode::Enabled, true, busy), SRC, t) {
            Handled::Accepted(e) => e,
            Handled::Dropped => panic!("dropped"),
        }
    }

    #[test]
    fn a_move_completes_at_busy_to_idle_not_at_the_idle_reports_before_it() {
        let mut core = LinkCore::new(SRC.ip(), 1_000_000_000);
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
        let mut core = LinkCore::new(SRC.ip(), 1_000_000_000);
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
        s.pose.translation = [0.1, -0.2, 0.3];
        s.operating = OperatingState {
            mode: ArmMode::Enabled,
            is_homed: true,
            is_busy: true,
        };
        (s.pose_ns, s.state_ns, s.last_rx_ns, s.jaw_rad) = (7, 8, 9, 0.25);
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
}
