//! Where the loop's setpoints go, and what the drives report back: the bus writer behind a
//! non-blocking interface, and the drives' actual positions published lock-free.
//!
//! The CAN backends implement [`SetpointSink`]; [`MemorySink`] stands in for them where no
//! bus is wanted (tests, `bench latency` without `--can`). The CAN receive path (the link's
//! monitor thread, which decodes each drive's TPDO) publishes [`DriveFeedback`] through a
//! [`FeedbackWriter`]: all atomics, no allocation, no lock, never waits; any thread reads it
//! through a [`FeedbackReader`] (the scorer of `intersync run`, the simulated camera).

use crate::kinematics::Actuators;
use crate::seqlock::{SeqReader, SeqWriter, seqlock};

/// Why a setpoint could not be handed over. The loop counts these; it never waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SinkError {
    #[error("transmit queue full")]
    QueueFull,
    #[error("bus off")]
    BusOff,
    #[error("setpoints refused by the encoder (not finite)")]
    Rejected,
}

/// Takes one cycle's setpoints without blocking, allocating or locking.
pub trait SetpointSink {
    fn write(&mut self, t_ns: u64, setpoints: &Actuators) -> Result<(), SinkError>;

    /// From now on every write commands quick stop (holding its targets) where the
    /// protocol has one (CiA 402); a sink without one keeps holding the setpoints.
    fn quick_stop(&mut self) {}
}

/// Keeps the last setpoints and how many were written.
#[derive(Debug, Clone, Default)]
pub struct MemorySink {
    pub last: Option<(u64, Actuators)>,
    pub writes: u64,
}

impl SetpointSink for MemorySink {
    fn write(&mut self, t_ns: u64, setpoints: &Actuators) -> Result<(), SinkError> {
        self.last = Some((t_ns, *setpoints));
        self.writes += 1;
        Ok(())
    }
}

/// Each drive's last reported actual position (0x6064 in TPDO1, drive counts) and the
/// receive time of that report (CLOCK_MONOTONIC ns of the bus; 0: none yet).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveFeedback {
    pub counts: [i32; 6],
    pub at_ns: [u64; 6],
}

impl DriveFeedback {
    /// The oldest and the newest report time (`None` until every drive has reported).
    pub fn span_ns(&self) -> Option<(u64, u64)> {
        let oldest = *self.at_ns.iter().min()?;
        (oldest > 0).then(|| (oldest, *self.at_ns.iter().max().unwrap_or(&oldest)))
    }
}

/// The publishing half (one per link, on its receive thread).
#[derive(Debug)]
pub struct FeedbackWriter(SeqWriter<DriveFeedback>);

/// A reading half; clone it for every reader.
#[derive(Debug, Clone)]
pub struct FeedbackReader(SeqReader<DriveFeedback>);

/// A feedback cell holding "nothing reported yet", its writer and a first reader.
pub fn drive_feedback() -> (FeedbackWriter, FeedbackReader) {
    let (w, r) = seqlock(DriveFeedback::default());
    (FeedbackWriter(w), FeedbackReader(r))
}

impl FeedbackWriter {
    /// Publish `f`. Never blocks, allocates or locks.
    pub fn write(&mut self, f: &DriveFeedback) {
        self.0.write(*f);
    }
}

impl FeedbackReader {
    /// The latest published feedback (`None` after repeated torn reads: keep the last one).
    pub fn read(&self) -> Option<DriveFeedback> {
        self.0.read()
    }

    /// Number of publications so far.
    pub fn version(&self) -> u64 {
        self.0.version()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn feedback_round_trips_negative_counts_and_times() {
        let (mut w, r) = drive_feedback();
        assert_eq!((r.read(), r.version()), (Some(DriveFeedback::default()), 0));
        assert_eq!(DriveFeedback::default().span_ns(), None);
        let f = DriveFeedback {
            counts: [i32::MIN, -1, 0, 1, 123_456, i32::MAX],
            at_ns: [7, 9, 8, 10, 7, 11],
        };
        w.write(&f);
        assert_eq!((r.read(), r.version()), (Some(f), 1));
        assert_eq!(f.span_ns(), Some((7, 11)));
        let partial = DriveFeedback {
            at_ns: [0, 9, 8, 10, 7, 11],
            ..f
        };
        assert_eq!(partial.span_ns(), None, "a drive that never reported");
    }
}
