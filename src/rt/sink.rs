//! Where the loop's setpoints go: the bus writer, behind a non-blocking interface.
//!
//! The CAN backends implement [`SetpointSink`]; [`MemorySink`] stands in for them where no
//! bus is wanted (tests, `bench latency` without `--can`).

use crate::kinematics::Actuators;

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
