//! The release loop's view of the dVRK client and of the estimator: an [`ArmPort`] over
//! [`ArmClient`], and [`Inbox`]es for its completions, its measured poses and new estimates.
//! Each runs on the release thread and never allocates, locks or blocks.

use ringbuf::traits::{Consumer, Producer};
use ringbuf::{HeapCons, HeapProd};

use crate::dvrk::{
    ArmClient, ArmError, ArmPose, ArmState, Command, CommandFailure, CompletionEvent, StateReader,
};
use crate::estimator::Estimate;
use crate::estimator::service::EstimateReader;
use crate::rt::clock::{Clock, MonotonicClock};
use crate::sync::{ArmCommand, ArmPort, ArmSendError, Completion, Inbox, MeasuredPose};

/// Sends the scheduler's commands as CRTK commands with the scheduler's ids; Cartesian goals
/// keep the tool orientation fixed at `rotation`.
pub struct DvrkPort {
    pub client: ArmClient,
    pub rotation: [[f64; 3]; 3],
}

impl ArmPort for DvrkPort {
    fn send(&mut self, cmd: &ArmCommand) -> Result<(), ArmSendError> {
        let now = MonotonicClock.now_ns();
        let frame = |goal: [f64; 3]| ArmPose {
            rotation: self.rotation,
            translation: goal,
        };
        let sent = match *cmd {
            ArmCommand::MoveCp { goal, id } => {
                self.client.send_as(&Command::MoveCp(frame(goal)), id, now)
            }
            ArmCommand::ServoCp { goal, id } => {
                self.client.send_as(&Command::ServoCp(frame(goal)), id, now)
            }
            ArmCommand::Jaw { angle_rad, id } => {
                self.client.send_as(&Command::JawMoveJp(angle_rad), id, now)
            }
            ArmCommand::Hold => self.client.hold(now),
        };
        sent.map(|_| ()).map_err(|e| match e {
            ArmError::SendWouldBlock { .. } => ArmSendError::WouldBlock,
            ArmError::NotConnected | ArmError::NoPose | ArmError::LinkTimeout { .. } => {
                ArmSendError::Disconnected
            }
            _ => ArmSendError::Rejected,
        })
    }
}

/// Completions for the scheduler; failures (timeouts, faults) go on to whoever drives the
/// task, which stops it with the arm's message. A full failure ring drops and counts.
pub struct CompletionInbox {
    pub events: HeapCons<CompletionEvent>,
    pub failures: HeapProd<CommandFailure>,
    pub failures_dropped: u64,
}

impl Inbox<Completion> for CompletionInbox {
    fn take(&mut self) -> Option<Completion> {
        while let Some(event) = self.events.try_pop() {
            match event {
                Ok(c) => {
                    return Some(Completion {
                        id: c.command_id,
                        sent_ns: c.sent_ns,
                        done_ns: c.done_ns,
                    });
                }
                Err(failure) => {
                    if self.failures.try_push(failure).is_err() {
                        self.failures_dropped += 1;
                    }
                }
            }
        }
        None
    }
}

/// Each estimate the estimator thread publishes, once (whatever its state: the scheduler
/// itself refuses to act unless it is Locked and fresh).
pub struct EstimateInbox {
    pub reader: EstimateReader,
    pub seen: u64,
}

impl Inbox<Estimate> for EstimateInbox {
    fn take(&mut self) -> Option<Estimate> {
        let version = self.reader.version();
        if version == self.seen {
            return None;
        }
        let published = self.reader.latest()?;
        self.seen = version;
        Some(published.estimate)
    }
}

/// Each new `measured_cp` the client accepted (its arrival time and position), read from the
/// client's lock-free arm state: the newest at each look, so a loop that looks less often than
/// the streamer reports skips some (each carries its own time).
pub struct PoseInbox {
    pub reader: StateReader,
    pub seen_ns: u64,
}

impl Inbox<MeasuredPose> for PoseInbox {
    fn take(&mut self) -> Option<MeasuredPose> {
        newer_pose(&self.reader.read()?, &mut self.seen_ns)
    }
}

/// The measured pose of `state` if it arrived after `seen_ns` (which then moves to it).
pub fn newer_pose(state: &ArmState, seen_ns: &mut u64) -> Option<MeasuredPose> {
    if state.pose_ns == 0 || state.pose_ns == *seen_ns {
        return None;
    }
    *seen_ns = state.pose_ns;
    Some(MeasuredPose {
        t_ns: state.pose_ns,
        position: state.pose.translation,
    })
}
