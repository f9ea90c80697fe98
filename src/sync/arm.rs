//! What the release scheduler needs from the arm: a non-blocking command port, the
//! completion report of each command, and the commands themselves.
//!
//! Owns the command vocabulary of the synchronisation layer. The CRTK client (`dvrk`) and the
//! simulated arm implement [`ArmPort`]; this module knows nothing about sockets or JSON.

use thiserror::Error;

/// One command to the arm. Positions are the tool tip in the arm's base frame, m, with the
/// tool orientation held fixed by the client.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ArmCommand {
    /// Interpolated move to `goal` (CRTK `move_cp`); reports a [`Completion`].
    MoveCp { goal: [f64; 3], id: u64 },
    /// Direct set-point correction while tracking (CRTK `servo_cp`); no completion.
    ServoCp { goal: [f64; 3], id: u64 },
    /// Jaw to `angle_rad` (CRTK `jaw/move_jp`); reports a [`Completion`].
    Jaw { angle_rad: f64, id: u64 },
    /// Stop where it is (CRTK `hold`); no completion.
    Hold,
}

impl ArmCommand {
    /// The command's id (`None` for `Hold`).
    pub fn id(&self) -> Option<u64> {
        match *self {
            ArmCommand::MoveCp { id, .. }
            | ArmCommand::ServoCp { id, .. }
            | ArmCommand::Jaw { id, .. } => Some(id),
            ArmCommand::Hold => None,
        }
    }
}

/// Why a command could not be handed to the arm. The port must never block: a full socket
/// buffer is `WouldBlock`, and the scheduler tries again at its next decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum ArmSendError {
    #[error("the arm link would block")]
    WouldBlock,
    #[error("the arm link is down")]
    Disconnected,
    #[error("the arm refused the command")]
    Rejected,
}

/// The arm's non-blocking command port.
pub trait ArmPort {
    /// Hands `cmd` to the arm without blocking.
    fn send(&mut self, cmd: &ArmCommand) -> Result<(), ArmSendError>;
}

/// The arm finished the `move_cp` or jaw command `id`: it was sent at `sent_ns` and reached
/// its goal at `done_ns` (both on the scheduler's clock). `done_ns − sent_ns` is the
/// execution time the latency model learns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Completion {
    pub id: u64,
    pub sent_ns: u64,
    pub done_ns: u64,
}
