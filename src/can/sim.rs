//! The in-process simulated bus (the embedded default backend): the RT side pushes
//! frames into a lock-free SPSC ring; the receive side, on the monitor thread, drains
//! the ring into six `SimDrive`s at the injected clock's time, ticks them (heartbeats,
//! actuator motion) and returns what they send. Tests reach the drives through
//! `SimRx::network_mut` to inject faults, and can force bus-off.

use crate::can::bus::{Bus, BusError, BusEvent, BusStats, CanRx, CanTx, Clock, RxError, TxError};
use crate::can::config::CspConfig;
use crate::can::frame::Frame;
use crate::can::sim_drive::{DriveParams, SimNetwork};
use ringbuf::traits::{Consumer, Observer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Frames the RT side may queue ahead of the simulation.
pub const TX_RING: usize = 1024;

/// Transmit half of the simulated bus.
pub struct SimTx {
    prod: HeapProd<Frame>,
    stats: Arc<BusStats>,
}

impl CanTx for SimTx {
    fn try_send(&mut self, frame: &Frame) -> Result<(), TxError> {
        let r = if self.stats.is_bus_off() {
            Err(TxError::BusOff)
        } else if !self.prod.read_is_held() {
            Err(TxError::Closed)
        } else {
            self.prod.try_push(*frame).map_err(|_| TxError::QueueFull)
        };
        self.stats.count_tx(r)
    }
}

/// Receive half: runs the simulated drives.
pub struct SimRx {
    cons: HeapCons<Frame>,
    net: SimNetwork,
    clock: Clock,
    stats: Arc<BusStats>,
    queue: VecDeque<BusEvent>,
    scratch: Vec<Frame>,
}

impl SimRx {
    pub fn network_mut(&mut self) -> &mut SimNetwork {
        &mut self.net
    }

    /// Simulates the controller going bus-off (or recovering).
    pub fn set_bus_off(&mut self, off: bool) {
        let error = if off {
            BusError::BusOff
        } else {
            BusError::Restarted
        };
        self.stats.note_bus_error(error);
        self.queue.push_back(BusEvent::Error {
            t_ns: (self.clock)(),
            error,
        });
    }

    /// Runs the drives on everything queued so far, at the current time.
    pub fn pump(&mut self) {
        let now = (self.clock)();
        self.scratch.clear();
        while let Some(f) = self.cons.try_pop() {
            self.net.deliver(&f, now, &mut self.scratch);
        }
        self.net.tick(now, &mut self.scratch);
        for frame in self.scratch.drain(..) {
            self.stats.rx_frames.fetch_add(1, Ordering::Relaxed);
            self.queue.push_back(BusEvent::Frame { t_ns: now, frame });
        }
    }
}

impl CanRx for SimRx {
    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, RxError> {
        let t0 = Instant::now();
        loop {
            if let Some(ev) = self.queue.pop_front() {
                return Ok(Some(ev));
            }
            self.pump();
            if !self.queue.is_empty() {
                continue;
            }
            if t0.elapsed() >= timeout {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_micros(100).min(timeout));
        }
    }
}

/// Builds the simulated bus with one drive per configured node id.
pub fn open_parts(
    cfg: &CspConfig,
    params: DriveParams,
    clock: Clock,
) -> (SimTx, SimRx, Arc<BusStats>) {
    let stats = Arc::new(BusStats::default());
    let (prod, cons) = HeapRb::<Frame>::new(TX_RING).split();
    let tx = SimTx {
        prod,
        stats: stats.clone(),
    };
    let rx = SimRx {
        cons,
        net: SimNetwork::new(&cfg.node_ids, params),
        clock,
        stats: stats.clone(),
        queue: VecDeque::new(),
        scratch: Vec::new(),
    };
    (tx, rx, stats)
}

/// The simulated bus as a generic `Bus`.
pub fn open(cfg: &CspConfig, clock: Clock) -> Bus {
    let (tx, rx, stats) = open_parts(cfg, DriveParams::default(), clock);
    Bus {
        tx: Box::new(tx),
        rx: Box::new(rx),
        stats,
        name: "sim0".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::canopen::{self, NmtState};
    use std::sync::atomic::AtomicU64;

    #[test]
    fn drives_boot_and_answer_through_the_ring() {
        let t = Arc::new(AtomicU64::new(0));
        let tc = t.clone();
        let (mut tx, mut rx, stats) = open_parts(
            &CspConfig::default(),
            DriveParams::default(),
            Arc::new(move || tc.load(Ordering::Relaxed)),
        );
        let mut boot = Vec::new();
        while let Some(BusEvent::Frame { frame, .. }) = rx.recv(Duration::ZERO).unwrap() {
            boot.push(frame);
        }
        assert_eq!(
            boot,
            (1..=6)
                .map(|n| canopen::heartbeat(n, NmtState::BootUp))
                .collect::<Vec<_>>()
        );
        tx.try_send(&canopen::nmt(canopen::NmtCommand::ResetCommunication, 4))
            .unwrap();
        let ev = rx.recv(Duration::from_millis(10)).unwrap();
        assert!(
            matches!(ev, Some(BusEvent::Frame { frame, .. }) if frame == canopen::heartbeat(4, NmtState::BootUp))
        );
        rx.set_bus_off(true);
        assert_eq!(tx.try_send(&Frame::EMPTY), Err(TxError::BusOff));
        assert!(matches!(
            rx.recv(Duration::ZERO).unwrap(),
            Some(BusEvent::Error {
                error: BusError::BusOff,
                ..
            })
        ));
        rx.set_bus_off(false);
        for _ in 0..TX_RING {
            tx.try_send(&Frame::EMPTY).unwrap();
        }
        assert_eq!(tx.try_send(&Frame::EMPTY), Err(TxError::QueueFull));
        let s = stats.snapshot();
        assert_eq!(
            (s.tx_bus_off, s.tx_queue_full, s.tx_frames),
            (1, 1, 1 + TX_RING as u64)
        );
    }
}
