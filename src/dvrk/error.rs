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
