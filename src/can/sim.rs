//! The in-process simulated bus (the embedded default backend): the RT side pushes
//! frames into a lock-free SPSC ring; the receive side, on the monitor thread, drains
//! the ring into six `SimDrive`s at the injected clock's time, ticks them (heartbeats,
//! actuator motion) and returns what they send. Faults configured under the simulator's `[drives]`
//! (`SimInjection`: EMCY, heartbeat stop, stall, bus stall) are injected at their time
//! after the first SYNC; tests can also reach the drives through `SimRx::network_mut`,
//! and can force bus-off.

use crate::can::bus::{Bus, BusError, BusEvent, BusStats, CanRx, CanTx, RxError, TxError};
use crate::can::canopen::cob;
use crate::can::config::{CspConfig, SimDrivesConfig, SimFault, SimInjection};
use crate::can::frame::CanFrame;
use crate::can::sim_drive::{DriveParams, InjectedFault, SimDrive, SimNetwork};
use crate::rt::clock::{SharedClock, s_to_duration, s_to_ns};
use ringbuf::traits::{Consumer, Observer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// An `rt-stall` without `for_s` blocks the RT thread this long (for good, in effect).
const STALL_FOR_GOOD_S: f64 = 3600.0;

/// Frames the RT side may queue ahead of the simulation.
pub const TX_RING: usize = 1024;

/// Transmit half of the simulated bus.
pub struct SimTx {
    /// Each frame with the time it was sent: the drives act on it then, as real drives on
    /// the bus would, however late the monitor thread that runs them gets to it.
    prod: HeapProd<(u64, CanFrame)>,
    clock: SharedClock,
    stats: Arc<BusStats>,
    /// An injected `rt-panic` or `rt-stall` of the sending (RT) thread: (the fault,
    /// seconds after the first SYNC sent, the clock).
    rt_fault: Option<(SimFault, f64, SharedClock)>,
    /// How long an `rt-stall` blocks the RT thread, s.
    stall_s: f64,
    first_sync_ns: Option<u64>,
}

impl SimTx {
    /// An injected panic or stall of the sending (RT) thread, when due.
    fn rt_fault_if_due(&mut self, frame: &CanFrame) {
        let Some((fault, at_s, clock)) = &self.rt_fault else {
            return;
        };
        let now = clock.now_ns();
        if self.first_sync_ns.is_none()
            && !frame.extended()
            && frame.raw_id() == u32::from(cob::SYNC)
        {
            self.first_sync_ns = Some(now);
        }
        if let Some(t0) = self.first_sync_ns
            && now >= t0.saturating_add(s_to_ns(*at_s))
        {
            let fault = *fault;
            self.rt_fault = None;
            if fault == SimFault::RtStall {
                std::thread::sleep(s_to_duration(self.stall_s));
            } else {
                panic!("injected rt-panic ([drives] inject)");
            }
        }
    }
}

impl CanTx for SimTx {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        self.rt_fault_if_due(frame);
        let r = if self.stats.is_bus_off() {
            Err(TxError::BusOff)
        } else if !self.prod.read_is_held() {
            Err(TxError::Closed)
        } else {
            self.prod
                .try_push((self.clock.now_ns(), *frame))
                .map_err(|_| TxError::QueueFull)
        };
        self.stats.count_tx(r)
    }
}

/// Receive half: runs the simulated drives.
pub struct SimRx {
    cons: HeapCons<(u64, CanFrame)>,
    net: SimNetwork,
    clock: SharedClock,
    stats: Arc<BusStats>,
    queue: VecDeque<BusEvent>,
    scratch: Vec<CanFrame>,
    injections: Injections,
    first_sync_ns: Option<u64>,
}

/// EMCY code of an `emcy` injection without one: generic error.
const DEFAULT_INJECTED_EMCY: u16 = 0x1000;

/// The simulator's `[drives]` faults still to come and the bus stall in force: one schedule for the
/// threaded sim bus and the simulated platform of the closed loop.
#[derive(Debug, Clone, Default)]
pub struct Injections {
    /// Earliest first.
    pending: VecDeque<SimInjection>,
    /// The bus carries nothing before this time (an injected bus stall).
    stalled_until_ns: Option<u64>,
}

impl Injections {
    pub fn new(inject: &[SimInjection]) -> Injections {
        let mut v = inject.to_vec();
        v.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        Injections {
            pending: v.into(),
            stalled_until_ns: None,
        }
    }

    /// Injects every fault due by `now_ns` (each `at_s` counts from `t0_ns`, the first SYNC)
    /// into its drive of `net`, appending what the drive sends to `out`; a bus stall starts.
    pub fn apply_due(
        &mut self,
        t0_ns: u64,
        now_ns: u64,
        net: &mut SimNetwork,
        out: &mut Vec<CanFrame>,
    ) {
        while let Some(next) = self.pending.front() {
            if t0_ns.saturating_add(s_to_ns(next.at_s)) > now_ns {
                return;
            }
            let Some(inj) = self.pending.pop_front() else {
                return;
            };
            let fault = match inj.fault {
                SimFault::BusStall => {
                    self.stalled_until_ns = Some(
                        inj.for_s
                            .map_or(u64::MAX, |d| now_ns.saturating_add(s_to_ns(d))),
                    );
                    continue;
                }
                SimFault::RtPanic | SimFault::RtStall => continue, // the transmit half does it
                // `run`'s pipeline threads do it
                SimFault::ReleaseStall
                | SimFault::EstimatorStall
                | SimFault::IngestStall
                | SimFault::DvrkStall => continue,
                SimFault::Emcy => InjectedFault::Emcy(inj.code.unwrap_or(DEFAULT_INJECTED_EMCY)),
                SimFault::HeartbeatStop => InjectedFault::StopHeartbeat,
                SimFault::Stall => InjectedFault::Stall,
            };
            if let Some(d) = inj.node.and_then(|n| net.drive_mut(n)) {
                d.inject(fault, now_ns, out);
            }
        }
    }

    /// Whether an injected bus stall holds the bus at `now_ns` (one that has ended is
    /// forgotten).
    pub fn bus_stalled(&mut self, now_ns: u64) -> bool {
        match self.stalled_until_ns {
            Some(until) if now_ns < until => true,
            Some(_) => {
                self.stalled_until_ns = None;
                false
            }
            None => false,
        }
    }
}

impl SimRx {
    /// Faults to inject at their `at_s` after the first SYNC (replaces any pending).
    pub fn set_injections(&mut self, inject: &[SimInjection]) {
        self.injections = Injections::new(inject);
    }

    fn inject_due(&mut self, now: u64) {
        if let Some(t0) = self.first_sync_ns {
            self.injections
                .apply_due(t0, now, &mut self.net, &mut self.scratch);
        }
    }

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
            t_ns: self.clock.now_ns(),
            error,
        });
    }

    /// Runs the drives on everything queued so far, at the current time.
    pub fn pump(&mut self) {
        let now = self.clock.now_ns();
        self.scratch.clear();
        self.inject_due(now);
        if !self.injections.bus_stalled(now) {
            while let Some((sent_ns, f)) = self.cons.try_pop() {
                // On a real bus a frame reaches the drives microseconds after it was sent.
                let at = sent_ns.min(now);
                if self.first_sync_ns.is_none()
                    && !f.extended()
                    && f.raw_id() == u32::from(cob::SYNC)
                {
                    self.first_sync_ns = Some(at);
                }
                self.net.deliver(&f, at, &mut self.scratch);
            }
            self.inject_due(now);
            self.net.tick(now, &mut self.scratch);
        }
        for frame in self.scratch.drain(..) {
            self.stats.rx_frames.incr();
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
    clock: SharedClock,
) -> (SimTx, SimRx, Arc<BusStats>) {
    open_network(SimNetwork::new(&cfg.node_ids, params), clock)
}

/// The simulated bus over the drives of `net`.
fn open_network(net: SimNetwork, clock: SharedClock) -> (SimTx, SimRx, Arc<BusStats>) {
    let stats = Arc::new(BusStats::default());
    let (prod, cons) = HeapRb::<(u64, CanFrame)>::new(TX_RING).split();
    let tx = SimTx {
        prod,
        clock: clock.clone(),
        stats: stats.clone(),
        rt_fault: None,
        stall_s: 0.0,
        first_sync_ns: None,
    };
    let rx = SimRx {
        cons,
        net,
        clock,
        stats: stats.clone(),
        queue: VecDeque::new(),
        scratch: Vec::new(),
        injections: Injections::default(),
        first_sync_ns: None,
    };
    (tx, rx, stats)
}

/// The simulated bus as a generic `Bus`, with `sim`'s drive model and faults.
pub fn open(cfg: &CspConfig, sim: &SimDrivesConfig, clock: SharedClock) -> Bus {
    let net = SimNetwork {
        drives: cfg
            .node_ids
            .iter()
            .zip(
                sim.actuator
                    .initial_position_counts
                    .unwrap_or([DriveParams::default().initial_position; 6]),
            )
            .zip(sim.actuator.power_on_fault_codes)
            .map(|((&node, at), code)| {
                let mut d = SimDrive::new(node, sim.actuator.params(at));
                if code != 0 {
                    // found in Fault at boot; its power-on EMCY went to nobody
                    d.inject(InjectedFault::Emcy(code), 0, &mut Vec::new());
                }
                d
            })
            .collect(),
    };
    let (mut tx, mut rx, stats) = open_network(net, clock.clone());
    rx.set_injections(&sim.inject);
    if let Some(i) = sim
        .inject
        .iter()
        .find(|i| matches!(i.fault, SimFault::RtPanic | SimFault::RtStall))
    {
        tx.rt_fault = Some((i.fault, i.at_s, clock));
        tx.stall_s = i.for_s.unwrap_or(STALL_FOR_GOOD_S);
    }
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
    use crate::rt::clock::{Clock, SimClock};

    /// The simulated bus with the default drives, on a clock the test moves.
    fn bus() -> (Arc<SimClock>, SimTx, SimRx, Arc<BusStats>) {
        let t = Arc::new(SimClock::default());
        let (tx, rx, stats) = open_parts(&CspConfig::default(), DriveParams::default(), t.clone());
        (t, tx, rx, stats)
    }

    /// Every frame the bus has for the receiver now.
    fn drain(rx: &mut SimRx) -> Vec<CanFrame> {
        let mut v = Vec::new();
        while let Some(BusEvent::Frame { frame, .. }) = rx.recv(Duration::ZERO).unwrap() {
            v.push(frame);
        }
        v
    }

    #[test]
    fn drives_boot_and_answer_through_the_ring() {
        let (_t, mut tx, mut rx, stats) = bus();
        assert_eq!(
            drain(&mut rx),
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
        assert_eq!(tx.try_send(&CanFrame::EMPTY), Err(TxError::BusOff));
        assert!(matches!(
            rx.recv(Duration::ZERO).unwrap(),
            Some(BusEvent::Error {
                error: BusError::BusOff,
                ..
            })
        ));
        rx.set_bus_off(false);
        for _ in 0..TX_RING {
            tx.try_send(&CanFrame::EMPTY).unwrap();
        }
        assert_eq!(tx.try_send(&CanFrame::EMPTY), Err(TxError::QueueFull));
        let s = stats.snapshot();
        assert_eq!(
            (s.tx_bus_off, s.tx_queue_full, s.tx_frames),
            (1, 1, 1 + TX_RING as u64)
        );
    }

    /// The EMCY both injection tests configure: node 3, code 0x2310.
    fn injected_emcy() -> CanFrame {
        canopen::Emcy {
            node: 3,
            code: 0x2310,
            register: 0x01,
            vendor: [0; 5],
        }
        .frame()
    }

    #[test]
    fn the_drives_act_on_a_frame_at_the_time_it_was_sent() {
        // Real drives see a frame microseconds after it is sent, however late the host's
        // monitor thread (which runs the simulated ones) gets to it: a starved monitor thread
        // must not look like a late bus (it made a loaded CI run trip a following error).
        const MS: u64 = 1_000_000;
        let (t, mut tx, mut rx, _) = bus();
        rx.set_injections(&[SimInjection {
            node: Some(3),
            at_s: 0.5,
            fault: SimFault::Emcy,
            code: Some(0x2310),
            for_s: None,
        }]);
        assert_eq!(drain(&mut rx).len(), 6, "boot-ups");
        t.sleep_until(600 * MS);
        tx.try_send(&canopen::sync(Some(1))).unwrap();
        // The monitor thread gets to the SYNC 300 ms after it was sent.
        t.sleep_until(900 * MS);
        assert!(drain(&mut rx).is_empty(), "the drives are pre-operational");
        t.sleep_until(1_100 * MS);
        assert_eq!(
            drain(&mut rx),
            vec![injected_emcy()],
            "0.5 s after the SYNC was sent (0.6 s), not after it was handled (0.9 s)"
        );
    }

    #[test]
    fn configured_faults_fire_after_the_first_sync() {
        const MS: u64 = 1_000_000;
        let (t, mut tx, mut rx, stats) = bus();
        let inj = |node, at_s, fault, code, for_s| SimInjection {
            node,
            at_s,
            fault,
            code,
            for_s,
        };
        rx.set_injections(&[
            inj(None, 1.0, SimFault::BusStall, None, Some(0.2)),
            inj(Some(3), 0.5, SimFault::Emcy, Some(0x2310), None),
        ]);
        assert_eq!(drain(&mut rx).len(), 6, "boot-ups");
        t.sleep_until(600 * MS);
        assert!(
            drain(&mut rx).is_empty(),
            "nothing fires before the first SYNC"
        );
        tx.try_send(&canopen::sync(Some(1))).unwrap();
        assert!(drain(&mut rx).is_empty(), "the drives are pre-operational");
        t.sleep_until(1_099 * MS);
        assert!(drain(&mut rx).is_empty(), "0.499 s after the first SYNC");
        t.sleep_until(1_100 * MS);
        assert_eq!(drain(&mut rx), vec![injected_emcy()]);
        t.sleep_until(1_600 * MS);
        drain(&mut rx);
        for _ in 0..TX_RING {
            tx.try_send(&canopen::sync(None)).unwrap();
        }
        t.sleep_until(1_700 * MS);
        drain(&mut rx);
        assert_eq!(
            tx.try_send(&CanFrame::EMPTY),
            Err(TxError::QueueFull),
            "stalled bus"
        );
        t.sleep_until(1_801 * MS);
        drain(&mut rx);
        tx.try_send(&CanFrame::EMPTY).unwrap();
        assert_eq!(stats.snapshot().tx_queue_full, 1);
    }
}
