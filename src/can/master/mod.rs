//! The `canopen-csp` profile master for six CiA 402 drives, in three parts:
//! - [`boot`](mod@boot): `Boot`, a pure state machine run off the RT thread (`boot` is its
//!   blocking shell): NMT reset-communication, boot-up wait naming missing nodes, SDO
//!   configuration of every drive (CSP mode, interpolation and cycle period, heartbeats,
//!   RPDO1/TPDO1 mapping with staggered TPDO start values, the drive-side limits 0x607D /
//!   0x6065 / 0x607F), NMT start, and the CiA 402 walk to Operation enabled after setting
//!   each target to the actual position.
//! - [`cycle`]: `CspCycle`, the RT part: SYNC + 6 RPDOs (+ the master heartbeat when due)
//!   per cycle into fixed storage, setpoints scaled to counts with saturation counted; when
//!   the shared `FaultFlag` is raised every RPDO carries Quick stop and holds position.
//! - [`monitor`]: `Monitor`, off the RT thread: heartbeats, EMCY, TPDO statuswords and bus
//!   errors; the first fault raises the `FaultFlag` and yields a `FaultReport` with one
//!   clear line.

mod boot;
mod cycle;
mod monitor;

pub use boot::{Boot, BootError, Booted, boot, interpolation_period};
pub use cycle::{CspCycle, send_fault_report};
pub use monitor::{FaultFlag, FaultKind, FaultReport, HEARTBEAT_LOST_CODE, Monitor};

/// Test helpers shared by the three parts' tests: boot against simulated drives on
/// simulated time, then run cycles through the monitor.
#[cfg(test)]
mod test_support {
    use super::*;
    use crate::can::bus::BusEvent;
    use crate::can::config::{CspConfig, DriveLimits};
    use crate::can::cycle::{CycleEncoder, CycleFrames};
    use crate::can::frame::CanFrame;
    use crate::can::sim_drive::{DriveParams, SimNetwork};
    use std::sync::Arc;

    pub(super) const MS: u64 = 1_000_000;
    pub(super) const CYCLE: u64 = MS;

    /// The limits of the default rotary platform (±1.5 rad, 6 rad/s).
    pub(super) fn limits(cfg: &CspConfig) -> DriveLimits {
        cfg.drive_limits([-1.5, 1.5], 6.0)
    }

    /// Runs boot against simulated drives with simulated time (1 µs bus latency).
    pub(super) fn boot_sim(
        cfg: &CspConfig,
        net: &mut SimNetwork,
    ) -> (Result<Booted, BootError>, u64) {
        boot_sim_with(cfg, &limits(cfg), net)
    }

    pub(super) fn boot_sim_with(
        cfg: &CspConfig,
        limits: &DriveLimits,
        net: &mut SimNetwork,
    ) -> (Result<Booted, BootError>, u64) {
        let mut b = Boot::new(cfg, CYCLE, limits);
        let mut t = 0u64;
        let mut pending: std::collections::VecDeque<CanFrame> = Default::default();
        let mut out = Vec::new();
        let mut replies = Vec::new();
        for _ in 0..200_000 {
            t += 10_000;
            let f = pending.pop_front();
            out.clear();
            match b.step(t, f.as_ref(), &mut out) {
                Ok(Some(done)) => return (Ok(done), t),
                Err(e) => return (Err(e), t),
                Ok(None) => {}
            }
            replies.clear();
            for f in &out {
                net.deliver(f, t, &mut replies);
            }
            net.tick(t, &mut replies);
            pending.extend(replies.iter().copied());
        }
        panic!("boot did not finish");
    }

    pub(super) fn params(initial: i32) -> DriveParams {
        DriveParams {
            initial_position: initial,
            ..Default::default()
        }
    }

    pub(super) fn booted_cycle(
        cfg: &CspConfig,
    ) -> (SimNetwork, CspCycle, Monitor, Arc<FaultFlag>, u64) {
        let mut net = SimNetwork::new(&cfg.node_ids, params(500));
        let (r, t) = boot_sim(cfg, &mut net);
        let fault = Arc::new(FaultFlag::default());
        let c = CspCycle::new(cfg, CYCLE, &r.unwrap(), fault.clone());
        let m = Monitor::new(cfg, fault.clone(), t);
        (net, c, m, fault, t)
    }

    /// Runs `n` cycles; returns monitor reports.
    pub(super) fn run(
        net: &mut SimNetwork,
        c: &mut CspCycle,
        m: &mut Monitor,
        t: &mut u64,
        n: usize,
        sp: impl Fn(u64) -> [f64; 6],
    ) -> Vec<FaultReport> {
        let mut frames = CycleFrames::default();
        let mut replies = Vec::new();
        let mut reports = Vec::new();
        for _ in 0..n {
            *t += CYCLE;
            c.encode_cycle(&sp(*t), &mut frames).unwrap();
            replies.clear();
            for f in frames.as_slice() {
                net.deliver(f, *t, &mut replies);
            }
            net.tick(*t, &mut replies);
            for f in &replies {
                reports.extend(m.on_event(&BusEvent::Frame {
                    t_ns: *t,
                    frame: *f,
                }));
            }
            reports.extend(m.poll(*t));
        }
        reports
    }
}
