//! The boot of the `canopen-csp` drives: `Boot`, the pure state machine (frames and time
//! in, frames out), and `boot`, its blocking shell over a real backend. Owns the order of
//! the NMT, SDO and CiA 402 steps and the errors that name the node and the step.

use crate::can::bus::{BusError, BusEvent, CanRx, CanTx, RxError, TxError};
use crate::can::canopen::{
    self, NmtCommand, NmtState, Received, SdoClient, SdoDone, SdoError, emcy_meaning,
};
use crate::can::cia402::{self, State, obj};
use crate::can::config::{CspConfig, DriveLimits};
use crate::can::frame::CanFrame;
use crate::rt::clock::{SharedClock, s_to_ns};
use std::time::Duration;
use thiserror::Error;

/// Interpolation period (0x60C2 value, exponent) for a cycle time, exact when possible.
pub fn interpolation_period(cycle_ns: u64) -> (u8, i8) {
    for exp in [-3i8, -4, -5, -6, -2, -1, 0] {
        let unit = 10u64.pow((9 + i32::from(exp)) as u32);
        if cycle_ns.is_multiple_of(unit) && cycle_ns / unit <= 255 && cycle_ns / unit > 0 {
            return ((cycle_ns / unit) as u8, exp);
        }
    }
    (((cycle_ns / 1000).clamp(1, 255)) as u8, -6)
}

/// What boot found, needed to start the cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Booted {
    /// Drive positions (counts) when they were enabled; the targets were set to these.
    pub actual_counts: [i32; 6],
    /// Per drive, the error code (0x603F) of a Fault it was in at boot and that was
    /// cleared because `clear_faults_at_boot` (or `--clear-faults`) allowed it.
    pub cleared_faults: [Option<u16>; 6],
}

/// Why boot failed, naming the node(s) and the step.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum BootError {
    #[error(
        "no boot-up from node(s) {missing:?} within {timeout_ms} ms after NMT reset-communication"
    )]
    MissingBootUp { missing: Vec<u8>, timeout_ms: u64 },
    #[error("configuring drives: {0}")]
    Sdo(#[from] SdoError),
    #[error("node {node}: statusword 0x{statusword:04X} is no CiA 402 state")]
    BadStatusword { node: u8, statusword: u16 },
    #[error("node {node}: stuck in CiA 402 state {state} after {steps} commands")]
    WalkStuck {
        node: u8,
        state: &'static str,
        steps: u32,
    },
    #[error(
        "drive(s) in Fault at boot: {}; not cleared (clear with --clear-faults or can.canopen_csp.clear_faults_at_boot = true)",
        fault_list(.0)
    )]
    Faulted(Vec<(u8, u16)>),
    #[error("sending boot frames: {0}")]
    Tx(TxError),
    #[error("receiving during boot: {0}")]
    Rx(String),
}

/// "node 3: 0x2310 (continuous over-current), node 5: …".
fn fault_list(faults: &[(u8, u16)]) -> String {
    faults
        .iter()
        .map(|&(n, c)| format!("node {n}: 0x{c:04X} ({})", emcy_meaning(c)))
        .collect::<Vec<_>>()
        .join(", ")
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Op {
    Nmt(NmtCommand),
    WaitBootUp,
    Write {
        node: usize,
        index: u16,
        sub: u8,
        value: u32,
        size: u8,
    },
    ReadActual {
        node: usize,
    },
    SetTarget {
        node: usize,
    },
    Walk {
        node: usize,
    },
    /// Reads the statusword and, in Fault, the error code (0x603F).
    CheckFault {
        node: usize,
    },
    /// Refuses the boot when drives were faulted and clearing is not allowed.
    FaultVerdict,
}

/// Most controlwords the walk may send to one drive.
const MAX_WALK_STEPS: u32 = 16;

/// The boot sequence as a pure state machine: feed it frames and time, send what it
/// appends to `out`.
#[derive(Debug, Clone)]
pub struct Boot {
    nodes: [u8; 6],
    ops: Vec<Op>,
    pos: usize,
    started: bool,
    clients: Vec<SdoClient>,
    boot_seen: [bool; 6],
    boot_deadline_ns: u64,
    boot_timeout_ns: u64,
    actual: [i32; 6],
    last_cw: [u16; 6],
    walk_steps: u32,
    walk_reading: bool,
    clear_faults: bool,
    faulted: [Option<u16>; 6],
}

impl Boot {
    /// The sequence for `cfg`'s drives on a `cycle_ns` loop, writing `limits` to them.
    pub fn new(cfg: &CspConfig, cycle_ns: u64, limits: &DriveLimits) -> Self {
        let n = u32::from(cfg.tpdo_every_n_sync.max(1));
        let overflow = if n > 1 { n } else { 0 };
        let (ip_val, ip_exp) = interpolation_period(cycle_ns);
        let mut ops = vec![Op::Nmt(NmtCommand::ResetCommunication), Op::WaitBootUp];
        for (i, &id) in cfg.node_ids.iter().enumerate() {
            let id = u32::from(id);
            let start = if n > 1 { 1 + (i as u32 % n) } else { 0 };
            let w = |index, sub, value, size| Op::Write {
                node: i,
                index,
                sub,
                value,
                size,
            };
            ops.extend([
                w(obj::MODES_OF_OPERATION, 0, u32::from(obj::MODE_CSP), 1),
                w(obj::INTERPOLATION_PERIOD, 1, u32::from(ip_val), 1),
                w(obj::INTERPOLATION_PERIOD, 2, u32::from(ip_exp as u8), 1),
                w(0x1006, 0, 0, 4),
                w(0x1019, 0, overflow, 1),
                w(0x1006, 0, (cycle_ns / 1000) as u32, 4),
                w(0x1017, 0, u32::from(cfg.producer_heartbeat_ms), 2),
                w(
                    0x1016,
                    1,
                    u32::from(cfg.master_node_id) << 16 | u32::from(cfg.consumer_heartbeat_ms),
                    4,
                ),
                w(0x1400, 1, 0x8000_0000 | (0x200 + id), 4),
                w(0x1400, 2, 1, 1),
                w(0x1600, 0, 0, 1),
                w(0x1600, 1, canopen::mapping(obj::CONTROLWORD, 0, 16), 4),
                w(0x1600, 2, canopen::mapping(obj::TARGET_POSITION, 0, 32), 4),
                w(0x1600, 0, 2, 1),
                w(0x1400, 1, 0x200 + id, 4),
                w(0x1800, 1, 0x8000_0000 | (0x180 + id), 4),
                w(0x1800, 2, n, 1),
                w(0x1800, 6, start, 1),
                w(0x1A00, 0, 0, 1),
                w(0x1A00, 1, canopen::mapping(obj::STATUSWORD, 0, 16), 4),
                w(0x1A00, 2, canopen::mapping(obj::POSITION_ACTUAL, 0, 32), 4),
                w(0x1A00, 0, 2, 1),
                w(0x1800, 1, 0x180 + id, 4),
                // the drive protects the mechanism by itself too
                w(
                    obj::SOFTWARE_POSITION_LIMIT,
                    1,
                    limits.position_counts[i][0] as u32,
                    4,
                ),
                w(
                    obj::SOFTWARE_POSITION_LIMIT,
                    2,
                    limits.position_counts[i][1] as u32,
                    4,
                ),
                w(
                    obj::FOLLOWING_ERROR_WINDOW,
                    0,
                    limits.following_error_window_counts,
                    4,
                ),
                w(
                    obj::MAX_PROFILE_VELOCITY,
                    0,
                    limits.max_velocity_counts_per_s[i],
                    4,
                ),
            ]);
        }
        ops.push(Op::Nmt(NmtCommand::Start));
        ops.extend((0..6).map(|node| Op::CheckFault { node }));
        ops.push(Op::FaultVerdict);
        for i in 0..6 {
            ops.extend([
                Op::ReadActual { node: i },
                Op::SetTarget { node: i },
                Op::Walk { node: i },
            ]);
        }
        let sdo_ns = s_to_ns(cfg.sdo_timeout_s);
        Self {
            nodes: cfg.node_ids,
            ops,
            pos: 0,
            started: false,
            clients: cfg
                .node_ids
                .iter()
                .map(|&id| SdoClient::new(id, sdo_ns))
                .collect(),
            boot_seen: [false; 6],
            boot_deadline_ns: 0,
            boot_timeout_ns: s_to_ns(cfg.boot_timeout_s),
            actual: [0; 6],
            last_cw: [0; 6],
            walk_steps: 0,
            walk_reading: false,
            clear_faults: cfg.clear_faults_at_boot,
            faulted: [None; 6],
        }
    }

    fn advance(&mut self) {
        self.pos += 1;
        self.started = false;
        self.walk_steps = 0;
    }

    /// Feeds one received frame (or None) at `now_ns`; returns `Booted` when done.
    pub fn step(
        &mut self,
        now_ns: u64,
        rx: Option<&CanFrame>,
        out: &mut Vec<CanFrame>,
    ) -> Result<Option<Booted>, BootError> {
        loop {
            let Some(&op) = self.ops.get(self.pos) else {
                return Ok(Some(Booted {
                    actual_counts: self.actual,
                    cleared_faults: self.faulted,
                }));
            };
            let rx = if self.started { rx } else { None };
            let before = self.pos;
            self.run(op, now_ns, rx, out)?;
            if self.pos == before {
                return Ok(None);
            }
            // the frame was consumed by the finished op; the next op starts fresh
            if rx.is_some() {
                return self.step(now_ns, None, out);
            }
        }
    }

    fn sdo_result(
        &mut self,
        node: usize,
        now_ns: u64,
        rx: Option<&CanFrame>,
    ) -> Result<Option<SdoDone>, BootError> {
        if let Some(f) = rx
            && let Some(r) = self.clients[node].on_frame(f)
        {
            return Ok(Some(r?));
        }
        match self.clients[node].poll(now_ns) {
            Some(e) => Err(e.into()),
            None => Ok(None),
        }
    }

    fn run(
        &mut self,
        op: Op,
        now_ns: u64,
        rx: Option<&CanFrame>,
        out: &mut Vec<CanFrame>,
    ) -> Result<(), BootError> {
        match op {
            Op::Nmt(cmd) => {
                out.push(canopen::nmt(cmd, 0));
                if cmd == NmtCommand::ResetCommunication {
                    self.boot_seen = [false; 6];
                    self.boot_deadline_ns = now_ns.saturating_add(self.boot_timeout_ns);
                }
                self.advance();
            }
            Op::WaitBootUp => {
                self.started = true;
                if let Some(f) = rx
                    && let Ok(Received::Heartbeat {
                        node,
                        state: NmtState::BootUp,
                    }) = canopen::classify(f)
                    && let Some(i) = self.nodes.iter().position(|&n| n == node)
                {
                    self.boot_seen[i] = true;
                }
                if self.boot_seen.iter().all(|&b| b) {
                    self.advance();
                } else if now_ns >= self.boot_deadline_ns {
                    let missing = self
                        .nodes
                        .iter()
                        .zip(self.boot_seen)
                        .filter(|(_, s)| !s)
                        .map(|(&n, _)| n)
                        .collect();
                    return Err(BootError::MissingBootUp {
                        missing,
                        timeout_ms: self.boot_timeout_ns / 1_000_000,
                    });
                }
            }
            Op::Write {
                node,
                index,
                sub,
                value,
                size,
            } => {
                if !self.started {
                    out.push(self.clients[node].download(index, sub, value, size, now_ns)?);
                    self.started = true;
                } else if let Some(SdoDone::Downloaded) = self.sdo_result(node, now_ns, rx)? {
                    self.advance();
                }
            }
            Op::ReadActual { node } => {
                if !self.started {
                    out.push(self.clients[node].upload(obj::POSITION_ACTUAL, 0, now_ns)?);
                    self.started = true;
                } else if let Some(SdoDone::Uploaded { value, .. }) =
                    self.sdo_result(node, now_ns, rx)?
                {
                    self.actual[node] = value as i32;
                    self.advance();
                }
            }
            Op::SetTarget { node } => {
                if !self.started {
                    let v = self.actual[node] as u32;
                    out.push(self.clients[node].download(obj::TARGET_POSITION, 0, v, 4, now_ns)?);
                    self.started = true;
                } else if let Some(SdoDone::Downloaded) = self.sdo_result(node, now_ns, rx)? {
                    self.advance();
                }
            }
            Op::Walk { node } => self.walk(node, now_ns, rx, out)?,
            Op::CheckFault { node } => {
                if !self.started {
                    self.started = true;
                    self.walk_reading = true;
                    out.push(self.clients[node].upload(obj::STATUSWORD, 0, now_ns)?);
                } else if let Some(SdoDone::Uploaded { value, .. }) =
                    self.sdo_result(node, now_ns, rx)?
                {
                    if !self.walk_reading {
                        // the error code of a faulted drive
                        self.faulted[node] = Some(value as u16);
                        self.advance();
                    } else if State::from_statusword(value as u16) == Some(State::Fault) {
                        self.walk_reading = false;
                        out.push(self.clients[node].upload(obj::ERROR_CODE, 0, now_ns)?);
                    } else {
                        self.advance();
                    }
                }
            }
            Op::FaultVerdict => {
                let faults: Vec<(u8, u16)> = self
                    .nodes
                    .iter()
                    .zip(self.faulted)
                    .filter_map(|(&n, c)| Some((n, c?)))
                    .collect();
                if !faults.is_empty() && !self.clear_faults {
                    return Err(BootError::Faulted(faults));
                }
                self.advance();
            }
        }
        Ok(())
    }

    fn walk(
        &mut self,
        node: usize,
        now_ns: u64,
        rx: Option<&CanFrame>,
        out: &mut Vec<CanFrame>,
    ) -> Result<(), BootError> {
        if !self.started {
            self.started = true;
            self.walk_reading = true;
            out.push(self.clients[node].upload(obj::STATUSWORD, 0, now_ns)?);
            return Ok(());
        }
        let Some(done) = self.sdo_result(node, now_ns, rx)? else {
            return Ok(());
        };
        let id = self.nodes[node];
        if self.walk_reading {
            let SdoDone::Uploaded { value, .. } = done else {
                return Ok(());
            };
            let sw = value as u16;
            let state = State::from_statusword(sw).ok_or(BootError::BadStatusword {
                node: id,
                statusword: sw,
            })?;
            if state == State::OperationEnabled {
                self.advance();
                return Ok(());
            }
            if self.walk_steps >= MAX_WALK_STEPS {
                return Err(BootError::WalkStuck {
                    node: id,
                    state: state.name(),
                    steps: self.walk_steps,
                });
            }
            self.walk_steps += 1;
            match cia402::next_command(state, self.last_cw[node]) {
                Some(c) => {
                    self.last_cw[node] = c;
                    self.walk_reading = false;
                    out.push(self.clients[node].download(
                        obj::CONTROLWORD,
                        0,
                        u32::from(c),
                        2,
                        now_ns,
                    )?);
                }
                None => out.push(self.clients[node].upload(obj::STATUSWORD, 0, now_ns)?),
            }
        } else {
            self.walk_reading = true;
            out.push(self.clients[node].upload(obj::STATUSWORD, 0, now_ns)?);
        }
        Ok(())
    }
}

/// Runs `Boot` over a real backend (off the RT thread). Frames refused with
/// `QueueFull` are retried for up to 100 ms.
pub fn boot(
    cfg: &CspConfig,
    cycle_ns: u64,
    limits: &DriveLimits,
    tx: &mut dyn CanTx,
    rx: &mut dyn CanRx,
    clock: &SharedClock,
) -> Result<Booted, BootError> {
    let mut b = Boot::new(cfg, cycle_ns, limits);
    let mut out = Vec::new();
    let mut frame: Option<CanFrame> = None;
    loop {
        out.clear();
        let r = b.step(clock.now_ns(), frame.as_ref(), &mut out)?;
        for f in &out {
            let mut tries = 0;
            loop {
                match tx.try_send(f) {
                    Ok(()) => break,
                    Err(TxError::QueueFull) if tries < 100 => {
                        tries += 1;
                        std::thread::sleep(Duration::from_millis(1));
                    }
                    Err(e) => return Err(BootError::Tx(e)),
                }
            }
        }
        if let Some(done) = r {
            return Ok(done);
        }
        frame = match rx.recv(Duration::from_millis(2)) {
            Ok(Some(BusEvent::Frame { frame, .. })) => Some(frame),
            Ok(Some(BusEvent::Error {
                error: BusError::BusOff,
                ..
            })) => return Err(BootError::Tx(TxError::BusOff)),
            Ok(_) => None,
            Err(e @ (RxError::Closed { .. } | RxError::Io { .. })) => {
                return Err(BootError::Rx(e.to_string()));
            }
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::canopen::NmtState;
    use crate::can::cia402::State;
    use crate::can::config::CspConfig;
    use crate::can::frame::CanFrame;
    use crate::can::master::test_support::*;
    use crate::can::sim_drive::{InjectedFault, SimNetwork};
    use crate::rt::clock::NS_PER_S;

    #[test]
    fn boot_configures_and_enables_all_six_drives() {
        let cfg = CspConfig::default();
        let mut net = SimNetwork::new(&cfg.node_ids, params(1234));
        let (r, _) = boot_sim(&cfg, &mut net);
        let r = r.unwrap();
        assert_eq!(r.actual_counts, [1234; 6]);
        assert_eq!(r.cleared_faults, [None; 6]);
        for (i, d) in net.drives.iter().enumerate() {
            assert_eq!(d.state(), State::OperationEnabled);
            assert_eq!(d.nmt(), NmtState::Operational);
            assert_eq!(d.read(0x6060, 0), Some(8));
            assert_eq!(d.read(0x607A, 0), Some(1234));
            assert_eq!(
                (d.read(0x60C2, 1), d.read(0x60C2, 2)),
                (Some(1), Some(0xFD))
            );
            assert_eq!(d.read(0x1006, 0), Some(1000));
            assert_eq!(d.read(0x1017, 0), Some(100));
            assert_eq!(d.read(0x1016, 1), Some((127 << 16) | 300));
            assert_eq!(d.read(0x1600, 1), Some(0x6040_0010));
            assert_eq!(d.read(0x1A00, 2), Some(0x6064_0020));
            assert_eq!(d.read(0x1800, 2), Some(20));
            assert_eq!(d.read(0x1800, 6), Some(1 + i as u32));
            assert_eq!(d.read(0x1400, 1), Some(0x201 + i as u32));
            // the drive-side limits: ±1.5 rad × 1e6 counts/rad, 50 000 counts, 1.2 × 6 rad/s
            assert_eq!(d.read(0x607D, 1), Some(-1_500_000i32 as u32));
            assert_eq!(d.read(0x607D, 2), Some(1_500_000));
            assert_eq!(d.read(0x6065, 0), Some(50_000));
            assert_eq!(d.read(0x607F, 0), Some(7_200_000));
        }
    }

    #[test]
    fn a_refused_limit_write_stops_boot_naming_the_drive_the_object_and_the_code() {
        let cfg = CspConfig::default();
        let mut bad = limits(&cfg);
        bad.position_counts[2] = [10, -10];
        let mut net = SimNetwork::new(&cfg.node_ids, params(0));
        let e = boot_sim_with(&cfg, &bad, &mut net).0.unwrap_err();
        assert_eq!(
            e.to_string(),
            "configuring drives: node 3: SDO 0x607D:02 aborted with 0x06090036 (maximum value is less than minimum value)"
        );
        assert!(
            net.drives
                .iter()
                .all(|d| d.nmt() == NmtState::PreOperational),
            "no drive was started"
        );
    }

    #[test]
    fn boot_timeout_names_the_missing_nodes() {
        let cfg = CspConfig {
            node_ids: [1, 2, 3, 4, 5, 9],
            boot_timeout_s: 0.05,
            ..Default::default()
        };
        let mut net = SimNetwork::new(&[1, 2, 4, 5, 6], params(0));
        let (r, t) = boot_sim(&cfg, &mut net);
        assert_eq!(
            r,
            Err(BootError::MissingBootUp {
                missing: vec![3, 9],
                timeout_ms: 50
            })
        );
        assert!((50 * MS..52 * MS).contains(&t));
        assert_eq!(
            r.unwrap_err().to_string(),
            "no boot-up from node(s) [3, 9] within 50 ms after NMT reset-communication"
        );
    }

    #[test]
    fn boot_reports_sdo_abort_and_timeout_with_node_and_object() {
        // a drive that does not answer SDOs: node 6 boots but is stopped by NMT first
        let cfg = CspConfig::default();
        let mut b = Boot::new(&cfg, CYCLE, &limits(&cfg));
        let mut out = Vec::new();
        b.step(0, None, &mut out).unwrap();
        assert_eq!(out, vec![canopen::nmt(NmtCommand::ResetCommunication, 0)]);
        for n in 1..=6 {
            b.step(1, Some(&canopen::heartbeat(n, NmtState::BootUp)), &mut out)
                .unwrap();
        }
        // the last boot-up starts the first SDO download: 0x6060 = 8 (CSP)
        assert_eq!(
            out.last(),
            Some(&CanFrame::std(0x601, &[0x2F, 0x60, 0x60, 0, 8, 0, 0, 0]))
        );
        let e = b
            .step(
                3,
                Some(&canopen::sdo_abort(1, 0x6060, 0, 0x0609_0030)),
                &mut out,
            )
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "configuring drives: node 1: SDO 0x6060:00 aborted with 0x06090030 (invalid value for parameter (download only))"
        );
        let mut b = Boot::new(&cfg, CYCLE, &limits(&cfg));
        b.step(0, None, &mut out).unwrap();
        for n in 1..=6 {
            b.step(1, Some(&canopen::heartbeat(n, NmtState::BootUp)), &mut out)
                .unwrap();
        }
        b.step(2, None, &mut out).unwrap();
        let e = b.step(2 + 100 * MS, None, &mut out).unwrap_err();
        assert_eq!(
            e,
            BootError::Sdo(SdoError::Timeout {
                node: 1,
                index: 0x6060,
                sub: 0,
                timeout_ms: 100
            })
        );
    }

    #[test]
    fn a_faulted_drive_is_reported_and_reset_only_when_allowed() {
        let faulted_net = |cfg: &CspConfig| {
            let mut net = SimNetwork::new(&cfg.node_ids, params(0));
            let mut scratch = Vec::new();
            net.tick(0, &mut scratch);
            for (node, code) in [(4, 0x2310), (6, 0x8611)] {
                net.drive_mut(node)
                    .unwrap()
                    .inject(InjectedFault::Emcy(code), 0, &mut scratch);
            }
            net
        };
        let cfg = CspConfig::default();
        let mut net = faulted_net(&cfg);
        let e = boot_sim(&cfg, &mut net).0.unwrap_err();
        assert_eq!(e, BootError::Faulted(vec![(4, 0x2310), (6, 0x8611)]));
        assert_eq!(
            e.to_string(),
            "drive(s) in Fault at boot: node 4: 0x2310 (continuous over-current), node 6: 0x8611 (following error); not cleared (clear with --clear-faults or can.canopen_csp.clear_faults_at_boot = true)"
        );
        assert_eq!(net.drive_mut(4).unwrap().state(), State::Fault, "not reset");

        let cfg = CspConfig {
            clear_faults_at_boot: true,
            ..Default::default()
        };
        let mut net = faulted_net(&cfg);
        let (r, _) = boot_sim(&cfg, &mut net);
        assert_eq!(
            r.unwrap().cleared_faults,
            [None, None, None, Some(0x2310), None, Some(0x8611)]
        );
        assert!(
            net.drives
                .iter()
                .all(|d| d.state() == State::OperationEnabled)
        );
    }

    #[test]
    fn interpolation_period_is_exact() {
        assert_eq!(interpolation_period(1_000_000), (1, -3));
        assert_eq!(interpolation_period(500_000), (5, -4));
        assert_eq!(interpolation_period(2_500_000), (25, -4));
        assert_eq!(interpolation_period(250_000), (25, -5));
        assert_eq!(interpolation_period(NS_PER_S), (100, -2));
    }
}
