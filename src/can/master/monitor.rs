//! Supervision of the `canopen-csp` drives off the RT thread: `Monitor` watches
//! heartbeats, EMCY, TPDO statuswords and bus errors; `FaultFlag` is the latch it shares
//! lock-free with the RT cycle; `FaultReport` is the one line a fault is logged with.

use crate::can::bus::{BusError, BusEvent};
use crate::can::canopen::{self, NmtState, Received, emcy_meaning};
use crate::can::cia402::{self, State};
use crate::can::config::CspConfig;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};

/// Why the platform must stop; stored in the `FaultFlag`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum FaultKind {
    DriveFault = 1,
    Emcy = 2,
    HeartbeatLost = 3,
    BusOff = 4,
    TxFailed = 5,
    NmtStateChange = 6,
    /// The monitor could not receive (backend closed, I/O error, adapter peer gone).
    RxFailed = 7,
}

impl FaultKind {
    fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            1 => Self::DriveFault,
            2 => Self::Emcy,
            3 => Self::HeartbeatLost,
            4 => Self::BusOff,
            5 => Self::TxFailed,
            6 => Self::NmtStateChange,
            7 => Self::RxFailed,
            _ => return None,
        })
    }

    /// The reason the safety latch records for this fault.
    pub fn reason(self) -> &'static str {
        match self {
            Self::DriveFault => "a drive left Operation enabled (statusword)",
            Self::Emcy => "EMCY from a drive",
            Self::HeartbeatLost => "a drive's heartbeat was lost",
            Self::BusOff => "CAN controller bus-off",
            Self::TxFailed => "CAN frames could not be queued for consecutive cycles",
            Self::NmtStateChange => "a drive left NMT Operational",
            Self::RxFailed => "CAN receive failed (backend closed or I/O error)",
        }
    }
}

/// The shared fault flag: written by the monitor (or the RT send path), read lock-free
/// by the platform loop. The first fault wins until `clear`. It also records that quick
/// stop was commanded without a CAN fault (a second stop request, a safety trip), so that
/// the monitor expects the drives' Quick stop active.
#[derive(Debug, Default)]
pub struct FaultFlag {
    kind: AtomicU8,
    quick_stop: AtomicBool,
}

impl FaultFlag {
    /// Raises `kind` unless a fault is already latched; true when this call latched it.
    pub fn raise(&self, kind: FaultKind) -> bool {
        self.kind
            .compare_exchange(0, kind as u8, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
    }
    pub fn get(&self) -> Option<FaultKind> {
        FaultKind::from_u8(self.kind.load(Ordering::Acquire))
    }
    pub fn is_set(&self) -> bool {
        self.kind.load(Ordering::Acquire) != 0
    }
    pub fn clear(&self) {
        self.kind.store(0, Ordering::Release);
    }
    /// Quick stop is commanded from now on (no CAN fault).
    pub fn command_quick_stop(&self) {
        self.quick_stop.store(true, Ordering::Release);
    }
    /// A fault is latched or quick stop was commanded: the RPDOs carry Quick stop.
    pub fn quick_stopping(&self) -> bool {
        self.is_set() || self.quick_stop.load(Ordering::Acquire)
    }
}

/// CiA 301 error code for a heartbeat (or life guard) error.
pub const HEARTBEAT_LOST_CODE: u16 = 0x8130;

/// A fault seen by the monitor, with the line to log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FaultReport {
    pub kind: FaultKind,
    pub node: Option<u8>,
    /// EMCY error code, statusword or NMT state byte, depending on `kind`.
    pub code: Option<u32>,
    pub line: String,
}

/// Off-RT monitoring of the drives.
#[derive(Debug)]
pub struct Monitor {
    nodes: [u8; 6],
    hb_timeout_ns: u64,
    last_hb_ns: [u64; 6],
    fault: Arc<FaultFlag>,
    /// Last TPDO1 (statusword, position) per drive.
    pub feedback: [Option<(u16, i32)>; 6],
    /// When each drive's last TPDO1 arrived (bus clock, ns; 0: none yet).
    pub feedback_ns: [u64; 6],
    /// Frames that looked like CANopen but did not decode.
    pub malformed: u64,
}

impl Monitor {
    /// Starts monitoring at `now_ns` (the end of boot).
    pub fn new(cfg: &CspConfig, fault: Arc<FaultFlag>, now_ns: u64) -> Self {
        Self {
            nodes: cfg.node_ids,
            hb_timeout_ns: u64::from(cfg.consumer_heartbeat_ms) * 1_000_000,
            last_hb_ns: [now_ns; 6],
            fault,
            feedback: [None; 6],
            feedback_ns: [0; 6],
            malformed: 0,
        }
    }

    fn trip(
        &self,
        kind: FaultKind,
        node: Option<u8>,
        code: Option<u32>,
        what: String,
    ) -> Option<FaultReport> {
        if !self.fault.raise(kind) {
            return None; // already latched: the first fault was reported
        }
        let line = match node {
            Some(n) => format!("CAN fault: node {n}: {what}; quick stop to every drive"),
            None => format!("CAN fault: {what}; quick stop to every drive"),
        };
        Some(FaultReport {
            kind,
            node,
            code,
            line,
        })
    }

    /// Handles one bus event; returns a report when it is the fault that trips.
    pub fn on_event(&mut self, ev: &BusEvent) -> Option<FaultReport> {
        let (t_ns, frame) = match *ev {
            BusEvent::Error {
                error: BusError::BusOff,
                ..
            } => {
                return self.trip(
                    FaultKind::BusOff,
                    None,
                    None,
                    "controller is bus-off".into(),
                );
            }
            BusEvent::Error { .. } => return None,
            BusEvent::Frame { t_ns, frame } => (t_ns, frame),
        };
        let idx = |n: u8| self.nodes.iter().position(|&x| x == n);
        match canopen::classify(&frame) {
            Ok(Received::Heartbeat { node, state }) => {
                let i = idx(node)?;
                self.last_hb_ns[i] = t_ns;
                if state != NmtState::Operational {
                    return self.trip(
                        FaultKind::NmtStateChange,
                        Some(node),
                        Some(u32::from(state.byte())),
                        format!("heartbeat reports NMT state {state:?} instead of Operational"),
                    );
                }
                None
            }
            Ok(Received::Emcy(e)) if e.code != 0 && idx(e.node).is_some() => self.trip(
                FaultKind::Emcy,
                Some(e.node),
                Some(u32::from(e.code)),
                format!(
                    "EMCY 0x{:04X} ({}), error register 0x{:02X}",
                    e.code,
                    emcy_meaning(e.code),
                    e.register
                ),
            ),
            Ok(Received::Tpdo1 {
                node,
                statusword,
                position,
            }) => {
                let i = idx(node)?;
                self.feedback[i] = Some((statusword, position));
                self.feedback_ns[i] = t_ns;
                match State::from_statusword(statusword) {
                    Some(State::OperationEnabled) => None,
                    Some(State::QuickStopActive) if self.fault.quick_stopping() => None,
                    s => self.trip(
                        FaultKind::DriveFault,
                        Some(node),
                        Some(u32::from(statusword)),
                        format!(
                            "statusword 0x{statusword:04X} ({}){}",
                            s.map_or("undefined state", State::name),
                            if statusword & cia402::SW_FOLLOWING_ERROR != 0 {
                                ", following error"
                            } else {
                                ""
                            }
                        ),
                    ),
                }
            }
            Ok(_) => None,
            Err(_) => {
                self.malformed += 1;
                None
            }
        }
    }

    /// Checks heartbeat deadlines at `now_ns`. A loss is reported with the CiA 301 error
    /// code a heartbeat consumer uses for it, 0x8130.
    pub fn poll(&mut self, now_ns: u64) -> Option<FaultReport> {
        let i = self
            .last_hb_ns
            .iter()
            .position(|&t| now_ns.saturating_sub(t) > self.hb_timeout_ns)?;
        let ms = now_ns.saturating_sub(self.last_hb_ns[i]) / 1_000_000;
        self.last_hb_ns[i] = now_ns; // report each loss once
        self.trip(
            FaultKind::HeartbeatLost,
            Some(self.nodes[i]),
            Some(u32::from(HEARTBEAT_LOST_CODE)),
            format!(
                "no heartbeat for {ms} ms (timeout {} ms): 0x{HEARTBEAT_LOST_CODE:04X} ({})",
                self.hb_timeout_ns / 1_000_000,
                emcy_meaning(HEARTBEAT_LOST_CODE)
            ),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::bus::BusEvent;
    use crate::can::cia402::{State, cw};
    use crate::can::config::CspConfig;
    use crate::can::cycle::{CycleEncoder, CycleFrames};
    use crate::can::master::FaultKind;
    use crate::can::master::test_support::*;
    use crate::can::sim_drive::InjectedFault;
    use crate::rt::clock::ns_to_s;

    #[test]
    fn emcy_trips_the_fault_flag_and_quick_stops_every_drive() {
        let cfg = CspConfig::default();
        let (mut net, mut c, mut m, fault, mut t) = booted_cycle(&cfg);
        run(&mut net, &mut c, &mut m, &mut t, 5, |_| [0.0005; 6]);
        let mut emcy = Vec::new();
        net.drive_mut(3)
            .unwrap()
            .inject(InjectedFault::Emcy(0x2310), t, &mut emcy);
        let r = m
            .on_event(&BusEvent::Frame {
                t_ns: t,
                frame: emcy[0],
            })
            .unwrap();
        assert_eq!(
            (r.kind, r.node, r.code),
            (FaultKind::Emcy, Some(3), Some(0x2310))
        );
        assert_eq!(
            r.line,
            "CAN fault: node 3: EMCY 0x2310 (continuous over-current), error register 0x01; quick stop to every drive"
        );
        assert_eq!(fault.get(), Some(FaultKind::Emcy));
        let held = c.targets();
        let mut frames = CycleFrames::default();
        c.encode_cycle(&[0.01; 6], &mut frames).unwrap();
        for (i, f) in frames.as_slice()[1..7].iter().enumerate() {
            assert_eq!(
                *f,
                canopen::encode_rpdo1(cfg.node_ids[i], cw::QUICK_STOP, held[i])
            );
        }
        run(&mut net, &mut c, &mut m, &mut t, 3, |_| [0.01; 6]);
        for d in &net.drives {
            let expected = if d.node() == 3 {
                State::Fault
            } else {
                State::QuickStopActive
            };
            assert_eq!(d.state(), expected, "node {}", d.node());
        }
    }

    #[test]
    fn heartbeat_loss_trips_once_and_names_the_node() {
        let cfg = CspConfig::default();
        let (mut net, mut c, mut m, fault, mut t) = booted_cycle(&cfg);
        let mut s = Vec::new();
        net.drive_mut(5)
            .unwrap()
            .inject(InjectedFault::StopHeartbeat, t, &mut s);
        let reports = run(&mut net, &mut c, &mut m, &mut t, 500, |_| [0.0005; 6]);
        assert_eq!(reports.len(), 1, "{reports:?}");
        assert_eq!(
            (reports[0].kind, reports[0].node),
            (FaultKind::HeartbeatLost, Some(5))
        );
        assert!(
            reports[0].line.contains("node 5: no heartbeat for 3"),
            "{}",
            reports[0].line
        );
        assert_eq!(fault.get(), Some(FaultKind::HeartbeatLost));
    }

    #[test]
    fn following_error_faults_the_drive_and_the_monitor_sees_it() {
        let cfg = CspConfig {
            tpdo_every_n_sync: 2,
            ..Default::default()
        };
        let (mut net, mut c, mut m, fault, mut t) = booted_cycle(&cfg);
        let mut s = Vec::new();
        net.drive_mut(2)
            .unwrap()
            .inject(InjectedFault::Stall, t, &mut s);
        // a 0.2 m/s ramp: healthy drives lag ~0.6 mm, the stalled one passes the 50 mm window
        let t0 = t;
        let reports = run(&mut net, &mut c, &mut m, &mut t, 400, |t| {
            [0.0005 + 0.2 * ns_to_s(t - t0); 6]
        });
        assert_eq!(reports.len(), 1, "{reports:?}");
        assert!(fault.is_set());
        let r = &reports[0];
        assert_eq!(r.node, Some(2));
        assert_eq!(r.kind, FaultKind::Emcy);
        assert!(
            r.line.contains("EMCY 0x8611 (following error)"),
            "{}",
            r.line
        );
        assert!(
            net.drives
                .iter()
                .filter(|d| d.node() != 2)
                .all(|d| d.state() == State::QuickStopActive)
        );
    }
}
