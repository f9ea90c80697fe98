//! The RT cycle of the `canopen-csp` master: `CspCycle` encodes SYNC, the six RPDOs and
//! the master heartbeat into fixed storage and sends them, latching a fault after
//! consecutive refused cycles; `send_fault_report` words that latch.

use super::{Booted, FaultFlag, FaultKind, FaultReport};
use crate::can::bus::{CanTx, TxError};
use crate::can::canopen::{self, NmtState};
use crate::can::cia402::cw;
use crate::can::config::CspConfig;
use crate::can::cycle::{CycleEncoder, CycleError, CycleFrames, SendOutcome, send_cycle};
use std::sync::Arc;

/// The RT part of the master. Build it after `boot`, then call `encode_cycle` and
/// `send` every cycle from the RT thread.
#[derive(Debug)]
pub struct CspCycle {
    nodes: [u8; 6],
    scale: [f64; 6],
    offset: [i32; 6],
    targets: [i32; 6],
    fault: Arc<FaultFlag>,
    sync_overflow: u8,
    sync_counter: u8,
    master_id: u8,
    heartbeat_every: u64,
    cycle: u64,
    tx_fail_cycles: u32,
    max_tx_fail_cycles: u32,
    /// Setpoints that did not fit i32 counts and were clamped.
    pub saturated: u64,
    /// Cycles in which at least one frame was refused.
    pub tx_failed_cycles: u64,
}

impl CspCycle {
    pub fn new(cfg: &CspConfig, cycle_ns: u64, booted: &Booted, fault: Arc<FaultFlag>) -> Self {
        let n = cfg.tpdo_every_n_sync.max(1);
        let hb_ns = u64::from(cfg.producer_heartbeat_ms) * 1_000_000;
        Self {
            nodes: cfg.node_ids,
            scale: cfg.counts_per_unit,
            offset: cfg.offset_counts,
            targets: booted.actual_counts,
            fault,
            sync_overflow: if n > 1 { n } else { 0 },
            sync_counter: 0,
            master_id: cfg.master_node_id,
            heartbeat_every: (hb_ns / cycle_ns.max(1)).max(1),
            cycle: 0,
            tx_fail_cycles: 0,
            max_tx_fail_cycles: cfg.max_tx_fail_cycles.max(1),
            saturated: 0,
            tx_failed_cycles: 0,
        }
    }

    /// Consecutive refused cycles that raise the fault flag.
    pub fn max_tx_fail_cycles(&self) -> u32 {
        self.max_tx_fail_cycles
    }

    /// Last targets sent (counts).
    pub fn targets(&self) -> [i32; 6] {
        self.targets
    }

    /// From now on every RPDO commands Quick stop and holds the last targets, as after a
    /// fault (a second stop request, a trip of the safety latch).
    pub fn quick_stop(&self) {
        self.fault.command_quick_stop();
    }

    /// Converts drive counts back to actuator units (the inverse of `to_counts`).
    pub fn to_units(&self, axis: usize, counts: i32) -> f64 {
        (i64::from(counts) - i64::from(self.offset[axis])) as f64 / self.scale[axis]
    }

    /// Converts a setpoint in actuator units to drive counts, saturating.
    pub fn to_counts(&mut self, axis: usize, sp: f64) -> i32 {
        let v = (sp * self.scale[axis]).round() + f64::from(self.offset[axis]);
        let c = v.clamp(f64::from(i32::MIN), f64::from(i32::MAX));
        if c != v {
            self.saturated += 1;
        }
        c as i32
    }

    /// Queues the cycle's frames; after `max_tx_fail_cycles` consecutive cycles with a
    /// refused frame (full queue, bus-off, closed) the fault flag is raised.
    pub fn send(&mut self, tx: &mut dyn CanTx, frames: &CycleFrames) -> SendOutcome {
        let o = send_cycle(tx, frames);
        if o.first_error.is_some() {
            self.tx_failed_cycles += 1;
            self.tx_fail_cycles += 1;
            if self.tx_fail_cycles >= self.max_tx_fail_cycles {
                let kind = if o.first_error == Some(TxError::BusOff) {
                    FaultKind::BusOff
                } else {
                    FaultKind::TxFailed
                };
                self.fault.raise(kind);
            }
        } else {
            self.tx_fail_cycles = 0;
        }
        o
    }
}

impl CycleEncoder for CspCycle {
    /// SYNC, then RPDO1 (controlword + target) per drive, then the master heartbeat
    /// when due. No allocation. With the fault flag set the RPDOs command Quick stop
    /// and hold the last targets.
    fn encode_cycle(
        &mut self,
        setpoints: &[f64; 6],
        out: &mut CycleFrames,
    ) -> Result<(), CycleError> {
        out.clear();
        if let Some(axis) = setpoints.iter().position(|s| !s.is_finite()) {
            return Err(CycleError::NonFinite { axis });
        }
        let counter = if self.sync_overflow > 0 {
            self.sync_counter = if self.sync_counter >= self.sync_overflow {
                1
            } else {
                self.sync_counter + 1
            };
            Some(self.sync_counter)
        } else {
            None
        };
        out.push(canopen::sync(counter));
        let faulted = self.fault.quick_stopping();
        for (axis, &sp) in setpoints.iter().enumerate() {
            let (word, target) = if faulted {
                (cw::QUICK_STOP, self.targets[axis])
            } else {
                (cw::ENABLE_OPERATION, self.to_counts(axis, sp))
            };
            self.targets[axis] = target;
            out.push(canopen::encode_rpdo1(self.nodes[axis], word, target));
        }
        if self.cycle.is_multiple_of(self.heartbeat_every) {
            out.push(canopen::heartbeat(self.master_id, NmtState::Operational));
        }
        self.cycle += 1;
        Ok(())
    }
}

/// The report for a fault the RT send path latches ([`CspCycle::send`]): `max_tx_fail_cycles`
/// consecutive cycles refused (queue full or closed), or bus-off. `None` for the faults the
/// monitor reports itself.
pub fn send_fault_report(kind: FaultKind, max_tx_fail_cycles: u32) -> Option<FaultReport> {
    let n = max_tx_fail_cycles;
    let what = match kind {
        FaultKind::TxFailed => format!(
            "{n} consecutive cycles could not queue their frames (transmit queue full or closed)"
        ),
        FaultKind::BusOff => {
            format!("controller is bus-off ({n} consecutive cycles refused by the bus)")
        }
        _ => return None,
    };
    Some(FaultReport {
        kind,
        node: None,
        code: None,
        line: format!("CAN fault: {what}; quick stop to every drive"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::bus::{BusError, BusEvent, CanTx, TxError};
    use crate::can::canopen::NmtState;
    use crate::can::cia402::State;
    use crate::can::config::CspConfig;
    use crate::can::cycle::{CycleEncoder, CycleFrames};
    use crate::can::frame::CanFrame;
    use crate::can::master::test_support::*;
    use crate::can::master::{Booted, CspCycle, FaultFlag, FaultKind, Monitor};
    use std::sync::Arc;

    #[test]
    fn cycle_frames_are_sync_then_six_rpdos_with_scaled_targets() {
        let cfg = CspConfig {
            counts_per_unit: [1e6, 1e6, 1e6, 1e6, 1e6, 2e5],
            offset_counts: [0, 0, 0, 0, 0, 10],
            ..Default::default()
        };
        let b = Booted {
            actual_counts: [0; 6],
            cleared_faults: [None; 6],
        };
        let mut c = CspCycle::new(&cfg, CYCLE, &b, Arc::new(FaultFlag::default()));
        let mut out = CycleFrames::default();
        c.encode_cycle(&[0.001, -0.0025, 0.0, 0.0, 0.0, 1.0], &mut out)
            .unwrap();
        let f = out.as_slice();
        assert_eq!(
            f.len(),
            8,
            "SYNC + 6 RPDO + master heartbeat on the first cycle"
        );
        assert_eq!(f[0], canopen::sync(Some(1)));
        assert_eq!(f[1], canopen::encode_rpdo1(1, 0x000F, 1000));
        assert_eq!(f[2], canopen::encode_rpdo1(2, 0x000F, -2500));
        assert_eq!(f[6], canopen::encode_rpdo1(6, 0x000F, 200_010));
        assert_eq!(f[7], canopen::heartbeat(127, NmtState::Operational));
        c.encode_cycle(&[0.0; 6], &mut out).unwrap();
        assert_eq!(out.len(), 7);
        assert_eq!(out.as_slice()[0], canopen::sync(Some(2)));
        c.encode_cycle(&[1e9, 0.0, 0.0, 0.0, 0.0, 0.0], &mut out)
            .unwrap();
        assert_eq!(
            out.as_slice()[1],
            canopen::encode_rpdo1(1, 0x000F, i32::MAX)
        );
        assert_eq!(c.saturated, 1);
        assert_eq!(
            c.encode_cycle(&[0.0, f64::INFINITY, 0.0, 0.0, 0.0, 0.0], &mut out),
            Err(CycleError::NonFinite { axis: 1 })
        );
    }

    #[test]
    fn streaming_follows_setpoints_with_one_cycle_latency_and_staggered_tpdos() {
        let cfg = CspConfig::default();
        let (mut net, mut c, mut m, fault, mut t) = booted_cycle(&cfg);
        let sp = |t: u64| [0.0005 + 0.001 * ((t / MS) as f64 * 0.01).sin(); 6];
        let reports = run(&mut net, &mut c, &mut m, &mut t, 400, sp);
        assert!(reports.is_empty(), "{reports:?}");
        assert!(!fault.is_set());
        // the demand latched at the last SYNC is the target sent one cycle before
        let prev = c.to_counts(0, sp(t - CYCLE)[0]);
        assert_eq!(net.drives[0].demand() as i32, prev);
        assert!((net.drives[0].position() - f64::from(prev)).abs() < 200.0);
        assert!(m.feedback.iter().all(|f| {
            f.is_some_and(|(sw, _)| State::from_statusword(sw) == Some(State::OperationEnabled))
        }));
    }

    #[test]
    fn staggered_tpdos_keep_at_most_one_per_sync() {
        let cfg = CspConfig {
            tpdo_every_n_sync: 6,
            ..Default::default()
        };
        let (mut net, mut c, _m, _f, mut t) = booted_cycle(&cfg);
        let mut frames = CycleFrames::default();
        let mut replies = Vec::new();
        let mut per_node = [0u32; 6];
        for _ in 0..60 {
            t += CYCLE;
            c.encode_cycle(&[0.0005; 6], &mut frames).unwrap();
            replies.clear();
            for f in frames.as_slice() {
                net.deliver(f, t, &mut replies);
            }
            let tpdos: Vec<_> = replies
                .iter()
                .filter(|f| f.raw_id() & 0x780 == 0x180)
                .collect();
            assert_eq!(
                tpdos.len(),
                1,
                "exactly one TPDO per SYNC when staggered over 6"
            );
            per_node[(tpdos[0].raw_id() - 0x181) as usize] += 1;
        }
        assert_eq!(per_node, [10; 6]);
    }

    #[test]
    fn bus_off_and_full_queue_trip_after_consecutive_failed_cycles() {
        struct Refuse(TxError);
        impl CanTx for Refuse {
            fn try_send(&mut self, _: &CanFrame) -> Result<(), TxError> {
                Err(self.0)
            }
        }
        let cfg = CspConfig::default();
        for (err, kind) in [
            (TxError::QueueFull, FaultKind::TxFailed),
            (TxError::BusOff, FaultKind::BusOff),
        ] {
            let fault = Arc::new(FaultFlag::default());
            let mut c = CspCycle::new(
                &cfg,
                CYCLE,
                &Booted {
                    actual_counts: [0; 6],
                    cleared_faults: [None; 6],
                },
                fault.clone(),
            );
            let mut frames = CycleFrames::default();
            for i in 0..cfg.max_tx_fail_cycles {
                assert!(!fault.is_set(), "tripped early at cycle {i}");
                c.encode_cycle(&[0.0; 6], &mut frames).unwrap();
                let o = c.send(&mut Refuse(err), &frames);
                assert_eq!(o.first_error, Some(err));
            }
            assert_eq!(fault.get(), Some(kind));
            assert_eq!(c.tx_failed_cycles, u64::from(cfg.max_tx_fail_cycles));
        }
        let fault = Arc::new(FaultFlag::default());
        let mut m = Monitor::new(&cfg, fault.clone(), 0);
        let r = m
            .on_event(&BusEvent::Error {
                t_ns: 1,
                error: BusError::BusOff,
            })
            .unwrap();
        assert_eq!(
            r.line,
            "CAN fault: controller is bus-off; quick stop to every drive"
        );
        assert_eq!(
            m.on_event(&BusEvent::Error {
                t_ns: 2,
                error: BusError::BusOff
            }),
            None,
            "reported once"
        );
    }
}
