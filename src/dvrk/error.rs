//! The dVRK link's errors: why it could not start ([`StartError`]), why the arm cannot take a
//! command or the link is down ([`ArmError`]), and why a command in flight failed
//! ([`CommandFailure`]).
//!
//! [`ArmError`] and [`CommandFailure`] are `Copy` and hold no heap data, so the release thread
//! can receive and pass them on without allocating; their messages name the place (command id
//! and name, address) and the reason.

use super::codec::EncodeError;
use super::message::{ArmMode, CommandKind};
use std::net::SocketAddr;
use thiserror::Error;

/// Why the client or the simulated arm could not start or stopped badly.
#[derive(Debug, Error)]
pub enum StartError {
    #[error("dvrk.{key}: {reason}")]
    Config { key: String, reason: String },
    #[error("dVRK link: cannot bind UDP {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("dVRK link: cannot configure UDP socket {addr}: {source}")]
    Socket {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("dVRK link: cannot spawn the {thread} thread: {source}")]
    Spawn {
        thread: &'static str,
        source: std::io::Error,
    },
    #[error("dVRK link: the {thread} thread panicked")]
    Panicked { thread: &'static str },
}

impl StartError {
    pub(crate) fn config((key, reason): (String, String)) -> StartError {
        StartError::Config { key, reason }
    }
}

/// Why the arm cannot be commanded now, or why the link is down.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum ArmError {
    #[error(
        "dVRK arm: nothing received from the streamer yet (is it running and sending to this host?)"
    )]
    NotConnected,
    #[error(
        "dVRK arm: no measured_cp received yet, so the arm's position is unknown (is the streamer publishing measured_cp?)"
    )]
    NoPose,
    #[error("dVRK link: no datagram from the streamer for {silent_ms} ms (limit {limit_ms} ms)")]
    LinkTimeout { silent_ms: u64, limit_ms: u64 },
    #[error("dVRK arm: in FAULT state; clear the fault on the dVRK console and re-home")]
    Fault,
    #[error("dVRK arm: not homed; home it from the dVRK console")]
    NotHomed,
    #[error("dVRK arm: not enabled (state {mode}); power it on from the dVRK console")]
    NotEnabled { mode: ArmMode },
    #[error(
        "dVRK command {command_id} ({kind}): not complete {waited_ms} ms after it was sent (timeout {limit_ms} ms)"
    )]
    CommandTimeout {
        command_id: u64,
        kind: CommandKind,
        waited_ms: u64,
        limit_ms: u64,
    },
    #[error("dVRK command {kind}: cannot encode: {source}")]
    Encode {
        kind: CommandKind,
        source: EncodeError,
    },
    #[error("dVRK command {kind}: send to {addr} would block (socket buffer full); not sent")]
    SendWouldBlock { kind: CommandKind, addr: SocketAddr },
    #[error("dVRK command {kind}: send to {addr} failed: {error}")]
    Send {
        kind: CommandKind,
        addr: SocketAddr,
        error: std::io::ErrorKind,
    },
    /// Latched by the receive side: the arm reported an error, or the link delivered a pose
    /// the arm cannot have. Every later motion command is refused with it.
    #[error("{0}")]
    Latched(LinkFault),
}

/// Longest arm message kept (longer ones are cut at a character boundary).
pub const ARM_TEXT_MAX: usize = 80;

/// The text of an arm error or warning, held inline so it stays `Copy` and allocation-free.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct ArmText {
    bytes: [u8; ARM_TEXT_MAX],
    len: u8,
}

impl ArmText {
    /// `text`, cut to at most [`ARM_TEXT_MAX`] bytes at a character boundary.
    pub fn new(text: &str) -> ArmText {
        let mut end = text.len().min(ARM_TEXT_MAX);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut bytes = [0u8; ARM_TEXT_MAX];
        bytes[..end].copy_from_slice(&text.as_bytes()[..end]);
        ArmText {
            bytes,
            len: end as u8,
        }
    }

    pub fn as_str(&self) -> &str {
        // Built from a `&str` cut at a character boundary, so always UTF-8.
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }

    pub(crate) fn raw(&self) -> (&[u8; ARM_TEXT_MAX], u8) {
        (&self.bytes, self.len)
    }

    pub(crate) fn from_raw(bytes: [u8; ARM_TEXT_MAX], len: u8) -> ArmText {
        let len = usize::from(len).min(ARM_TEXT_MAX);
        ArmText::new(std::str::from_utf8(&bytes[..len]).unwrap_or("(not UTF-8)"))
    }
}

impl std::fmt::Debug for ArmText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl std::fmt::Display for ArmText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A fault the receive side latches: it stops the task and refuses every later motion command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum LinkFault {
    /// The arm's `error` event (`mtsMessage`), forwarded by the streamer.
    #[error("dVRK arm error: {0}")]
    Arm(ArmText),
    /// A `measured_cp` farther from the arm's base than `dvrk.pose_bound_m`.
    #[error(
        "dVRK link fault: measured_cp {distance_mm} mm from the base origin, beyond dvrk.pose_bound_m ({limit_mm} mm); not accepted as the arm's pose"
    )]
    PoseOutOfBound { distance_mm: u32, limit_mm: u32 },
    /// A `measured_cp` that moved farther since the previous one than the arm can move.
    #[error(
        "dVRK link fault: measured_cp jumped {jump_mm} mm in {dt_ms} ms (at most {limit_mm} mm possible: dvrk.max_pose_speed_m_per_s, dvrk.pose_jump_slack_m); not accepted as the arm's pose"
    )]
    PoseJump {
        jump_mm: u32,
        dt_ms: u32,
        limit_mm: u32,
    },
}

/// A tracked command that did not complete.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("dVRK command {command_id} ({kind}) sent at {sent_ns} ns failed at {at_ns} ns: {cause}")]
pub struct CommandFailure {
    pub command_id: u64,
    pub kind: CommandKind,
    pub sent_ns: u64,
    pub at_ns: u64,
    #[source]
    pub cause: ArmError,
}
