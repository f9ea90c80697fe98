//! The per-cycle contract between a profile and the RT loop: `CycleEncoder` turns the
//! six actuator setpoints into a fixed-capacity `CycleFrames` (no allocation), and
//! `send_cycle` queues them with the non-blocking `CanTx::try_send`, reporting how many
//! went out and the first refusal. Both profiles (`canopen-csp`, `raw`) implement it.

use crate::can::bus::{CanTx, TxError};
use crate::can::frame::CanFrame;
use thiserror::Error;

/// Most frames one cycle can produce (SYNC + 6 RPDO + master heartbeat).
pub const MAX_CYCLE_FRAMES: usize = 8;

/// The frames of one cycle, in send order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleFrames {
    frames: [CanFrame; MAX_CYCLE_FRAMES],
    len: usize,
}

impl Default for CycleFrames {
    fn default() -> Self {
        Self {
            frames: [CanFrame::EMPTY; MAX_CYCLE_FRAMES],
            len: 0,
        }
    }
}

impl CycleFrames {
    pub fn clear(&mut self) {
        self.len = 0;
    }
    /// Appends a frame; frames beyond the capacity are refused (false).
    pub fn push(&mut self, f: CanFrame) -> bool {
        match self.frames.get_mut(self.len) {
            Some(slot) => {
                *slot = f;
                self.len += 1;
                true
            }
            None => false,
        }
    }
    pub fn as_slice(&self) -> &[CanFrame] {
        &self.frames[..self.len]
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// Why a cycle could not be encoded (nothing is sent for it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum CycleError {
    #[error("actuator {axis} setpoint is not finite")]
    NonFinite { axis: usize },
}

/// A profile's per-cycle encoder, called on the RT thread: no allocation, no locks.
pub trait CycleEncoder {
    fn encode_cycle(
        &mut self,
        setpoints: &[f64; 6],
        out: &mut CycleFrames,
    ) -> Result<(), CycleError>;
}

/// Outcome of queuing one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SendOutcome {
    pub sent: usize,
    pub first_error: Option<TxError>,
}

/// Queues every frame of the cycle (all are tried, so the counters see each drop).
pub fn send_cycle(tx: &mut dyn CanTx, frames: &CycleFrames) -> SendOutcome {
    let mut o = SendOutcome {
        sent: 0,
        first_error: None,
    };
    for f in frames.as_slice() {
        match tx.try_send(f) {
            Ok(()) => o.sent += 1,
            Err(e) => {
                o.first_error.get_or_insert(e);
            }
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Fails(usize);
    impl CanTx for Fails {
        fn try_send(&mut self, _: &CanFrame) -> Result<(), TxError> {
            if self.0 == 0 {
                return Err(TxError::QueueFull);
            }
            self.0 -= 1;
            Ok(())
        }
    }

    #[test]
    fn capacity_is_bounded_and_send_reports_first_error() {
        let mut c = CycleFrames::default();
        for _ in 0..MAX_CYCLE_FRAMES {
            assert!(c.push(CanFrame::EMPTY));
        }
        assert!(!c.push(CanFrame::EMPTY));
        assert_eq!(c.len(), MAX_CYCLE_FRAMES);
        let o = send_cycle(&mut Fails(3), &c);
        assert_eq!(
            o,
            SendOutcome {
                sent: 3,
                first_error: Some(TxError::QueueFull)
            }
        );
        c.clear();
        assert!(c.is_empty());
    }
}
