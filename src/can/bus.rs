//! The backend interface shared by SocketCAN, slcan and the simulated bus. The
//! transmit half (`CanTx::try_send`) is what the RT thread calls: it never blocks,
//! allocates, locks or prints — it is a non-blocking socket write or a lock-free ring
//! push, and every refusal is a typed `TxError` that is also counted. The receive half
//! (`CanRx::recv`) belongs to the off-RT master / monitor thread. `open` builds a
//! backend from the configuration; a [`SharedClock`] is the injected monotonic time source.

use crate::can::config::{Backend, CanConfig, SimDrivesConfig};
use crate::can::frame::CanFrame;
use crate::counters::Counter;
use crate::rt::clock::{MonotonicClock, SharedClock};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use thiserror::Error;

/// The monotonic clock as the backends' [`SharedClock`].
pub fn monotonic_clock() -> SharedClock {
    Arc::new(MonotonicClock)
}

/// Why a frame was not queued. `Copy` and allocation-free for the RT path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum TxError {
    #[error("CAN transmit queue full, frame dropped")]
    QueueFull,
    #[error("CAN controller is bus-off, frame dropped")]
    BusOff,
    #[error("CAN backend closed (its writer thread or socket is gone)")]
    Closed,
    #[error("CAN write failed with errno {0}")]
    Io(i32),
}

/// Controller conditions reported by the bus (SocketCAN error frames, simulated faults).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusError {
    BusOff,
    ErrorPassive,
    ErrorWarning,
    /// The controller left bus-off (restarted).
    Restarted,
    /// Other error-frame classes (raw CAN_ERR_* class bits).
    Other(u32),
}

impl BusError {
    /// Decodes a Linux SocketCAN error frame (class bits from the id, data bytes),
    /// returning the most severe condition.
    pub fn from_error_frame(class: u32, data: &[u8]) -> BusError {
        const CRTL: u32 = 0x04;
        const BUSOFF: u32 = 0x40;
        const RESTARTED: u32 = 0x100;
        if class & BUSOFF != 0 {
            return BusError::BusOff;
        }
        if class & RESTARTED != 0 {
            return BusError::Restarted;
        }
        if class & CRTL != 0 {
            let d1 = data.get(1).copied().unwrap_or(0);
            if d1 & 0x30 != 0 {
                return BusError::ErrorPassive;
            }
            if d1 & 0x0C != 0 {
                return BusError::ErrorWarning;
            }
        }
        BusError::Other(class)
    }
}

/// What the receive side yields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusEvent {
    Frame { t_ns: u64, frame: CanFrame },
    Error { t_ns: u64, error: BusError },
}

/// Why the receive side stopped.
#[derive(Debug, Error)]
pub enum RxError {
    #[error("CAN backend {backend}: receive side closed: {reason}")]
    Closed { backend: String, reason: String },
    #[error("CAN backend {backend}: read failed: {source}")]
    Io {
        backend: String,
        source: std::io::Error,
    },
}

/// Counters of everything sent, received and dropped, and the bus-off flag; shared by both
/// halves (a [`crate::counters`] set by hand, for the flag its snapshot carries).
#[derive(Debug, Default)]
pub struct BusStats {
    pub tx_frames: Counter,
    pub tx_queue_full: Counter,
    pub tx_bus_off: Counter,
    pub tx_errors: Counter,
    pub rx_frames: Counter,
    /// Lines/frames from the peer that could not be decoded.
    pub rx_malformed: Counter,
    /// Received frames dropped because the monitor did not keep up.
    pub rx_dropped: Counter,
    pub bus_errors: Counter,
    /// slcan BEL (error) replies from the adapter.
    pub adapter_nacks: Counter,
    /// Set while the controller is bus-off; `try_send` then refuses with `BusOff`.
    pub bus_off: AtomicBool,
}

/// Plain copy of the counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusStatsSnapshot {
    pub tx_frames: u64,
    pub tx_queue_full: u64,
    pub tx_bus_off: u64,
    pub tx_errors: u64,
    pub rx_frames: u64,
    pub rx_malformed: u64,
    pub rx_dropped: u64,
    pub bus_errors: u64,
    pub adapter_nacks: u64,
    pub bus_off: bool,
}

impl BusStats {
    pub fn snapshot(&self) -> BusStatsSnapshot {
        BusStatsSnapshot {
            tx_frames: self.tx_frames.get(),
            tx_queue_full: self.tx_queue_full.get(),
            tx_bus_off: self.tx_bus_off.get(),
            tx_errors: self.tx_errors.get(),
            rx_frames: self.rx_frames.get(),
            rx_malformed: self.rx_malformed.get(),
            rx_dropped: self.rx_dropped.get(),
            bus_errors: self.bus_errors.get(),
            adapter_nacks: self.adapter_nacks.get(),
            bus_off: self.bus_off.load(Ordering::Acquire),
        }
    }

    /// Counts the outcome of one transmit attempt and passes it through.
    pub fn count_tx(&self, r: Result<(), TxError>) -> Result<(), TxError> {
        let c = match r {
            Ok(()) => &self.tx_frames,
            Err(TxError::QueueFull) => &self.tx_queue_full,
            Err(TxError::BusOff) => &self.tx_bus_off,
            Err(TxError::Closed | TxError::Io(_)) => &self.tx_errors,
        };
        c.incr();
        r
    }

    /// Records a controller condition (bus-off latches until `Restarted`).
    pub fn note_bus_error(&self, e: BusError) {
        self.bus_errors.incr();
        match e {
            BusError::BusOff => self.bus_off.store(true, Ordering::Release),
            BusError::Restarted => self.bus_off.store(false, Ordering::Release),
            _ => {}
        }
    }

    pub fn is_bus_off(&self) -> bool {
        self.bus_off.load(Ordering::Acquire)
    }
}

/// Transmit half: called from the RT thread.
pub trait CanTx: Send {
    /// Queues one frame without blocking. Must not allocate, lock or print.
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError>;
}

impl<T: CanTx + ?Sized> CanTx for Box<T> {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        (**self).try_send(frame)
    }
}

/// Receive half: called from the off-RT master / monitor thread.
pub trait CanRx: Send {
    /// Waits up to `timeout` for the next frame or bus condition; Ok(None) on timeout.
    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, RxError>;
}

/// An opened backend: hand `tx` to the RT thread, `rx` to the monitor.
pub struct Bus {
    pub tx: Box<dyn CanTx>,
    pub rx: Box<dyn CanRx>,
    pub stats: Arc<BusStats>,
    /// The backend's name for logs and candump (`can0`, `slcan0`, `sim0`).
    pub name: String,
}

/// Why a backend could not be opened.
#[derive(Debug, Error)]
pub enum OpenError {
    #[error(
        "SocketCAN is not available in this kernel (socket(AF_CAN) failed: {source}); use --can slcan:PATH or --can sim"
    )]
    SocketCanUnavailable { source: std::io::Error },
    #[error("SocketCAN interface {iface}: {source}")]
    SocketCan {
        iface: String,
        source: std::io::Error,
    },
    #[error("slcan {path}: {reason}")]
    Slcan { path: String, reason: String },
    #[error("CAN backend thread could not start: {0}")]
    Thread(std::io::Error),
}

/// Opens the configured backend (`sim` builds the six simulated drives from the
/// canopen-csp node ids and `drives`, the simulator's `[drives]`, read only then).
pub fn open(
    cfg: &CanConfig,
    drives: &SimDrivesConfig,
    clock: SharedClock,
) -> Result<Bus, OpenError> {
    match &cfg.backend {
        Backend::Sim => Ok(crate::can::sim::open(&cfg.canopen_csp, drives, clock)),
        Backend::Slcan { path } => crate::can::slcan::open(path, cfg.bitrate_bps, clock),
        Backend::SocketCan { iface } => crate::can::socketcan::open(iface, clock),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_frames_decode_by_severity() {
        assert_eq!(
            BusError::from_error_frame(0x40 | 0x04, &[0, 0x20]),
            BusError::BusOff
        );
        assert_eq!(
            BusError::from_error_frame(0x04, &[0, 0x10]),
            BusError::ErrorPassive
        );
        assert_eq!(
            BusError::from_error_frame(0x04, &[0, 0x08]),
            BusError::ErrorWarning
        );
        assert_eq!(BusError::from_error_frame(0x100, &[]), BusError::Restarted);
        assert_eq!(BusError::from_error_frame(0x04, &[]), BusError::Other(0x04));
        assert_eq!(
            BusError::from_error_frame(0x20, &[0; 8]),
            BusError::Other(0x20)
        );
    }

    #[test]
    fn counters_follow_outcomes_and_bus_off_latches() {
        let s = BusStats::default();
        assert_eq!(s.count_tx(Ok(())), Ok(()));
        assert_eq!(s.count_tx(Err(TxError::QueueFull)), Err(TxError::QueueFull));
        s.count_tx(Err(TxError::Io(5))).unwrap_err();
        s.note_bus_error(BusError::BusOff);
        assert!(s.is_bus_off());
        s.note_bus_error(BusError::ErrorWarning);
        assert!(s.is_bus_off());
        s.note_bus_error(BusError::Restarted);
        let snap = s.snapshot();
        assert_eq!(
            (
                snap.tx_frames,
                snap.tx_queue_full,
                snap.tx_errors,
                snap.bus_errors,
                snap.bus_off
            ),
            (1, 1, 1, 3, false)
        );
    }

    #[test]
    fn socketcan_open_fails_clearly_without_af_can() {
        let cfg = CanConfig {
            backend: "socketcan:can0".parse().unwrap(),
            ..Default::default()
        };
        match open(&cfg, &SimDrivesConfig::default(), monotonic_clock()) {
            Err(e @ OpenError::SocketCanUnavailable { .. }) => {
                let m = e.to_string();
                assert!(
                    m.starts_with(
                        "SocketCAN is not available in this kernel (socket(AF_CAN) failed: "
                    ),
                    "{m}"
                );
                assert!(m.ends_with("use --can slcan:PATH or --can sim"), "{m}");
            }
            // a kernel with AF_CAN but no can0 must still fail without panicking
            Err(OpenError::SocketCan { iface, .. }) => assert_eq!(iface, "can0"),
            Err(e) => panic!("unexpected error {e}"),
            Ok(_) => {}
        }
    }
}
