//! The `canopen-csp` profile master for six CiA 402 drives, in three parts:
//! - `Boot`, a pure state machine run off the RT thread (`boot` is its blocking shell):
//!   NMT reset-communication, boot-up wait naming missing nodes, SDO configuration of
//!   every drive (CSP mode, interpolation and cycle period, heartbeats, RPDO1/TPDO1
//!   mapping with staggered TPDO start values, the drive-side limits 0x607D / 0x6065 /
//!   0x607F), NMT start, and the CiA 402 walk to
//!   Operation enabled after setting each target to the actual position.
//! - `CspCycle`, the RT part: SYNC + 6 RPDOs (+ the master heartbeat when due) per
//!   cycle into fixed storage, setpoints scaled to counts with saturation counted; when
//!   the shared `FaultFlag` is raised every RPDO carries Quick stop and holds position.
//! - `Monitor`, off the RT thread: heartbeats, EMCY, TPDO statuswords and bus errors;
//!   the first fault raises the flag and yields a `FaultReport` with one clear line.

use crate::can::bus::{BusError, BusEvent, CanRx, CanTx, RxError, TxError};
use crate::can::canopen::{
    self, NmtCommand, NmtState, Received, SdoClient, SdoDone, SdoError, emcy_meaning,
};
use crate::can::cia402::{self, State, cw, obj};
use crate::can::config::{CspConfig, DriveLimits};
use crate::can::cycle::{CycleEncoder, CycleError, CycleFrames, SendOutcome, send_cycle};
use crate::can::frame::Frame;
use crate::rt::clock::{SharedClock, s_to_ns};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::time::Duration;
use thiserror::Error;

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
        rx: Option<&Frame>,
        out: &mut Vec<Frame>,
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
        rx: Option<&Frame>,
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
        rx: Option<&Frame>,
        out: &mut Vec<Frame>,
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
        rx: Option<&Frame>,
        out: &mut Vec<Frame>,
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
    let mut frame: Option<Frame> = None;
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
    use crate::can::sim_drive::{DriveParams, InjectedFault, SimNetwork};

    const MS: u64 = 1_000_000;
    const CYCLE: u64 = MS;

    /// The limits of the default rotary platform (±1.5 rad, 6 rad/s).
    fn limits(cfg: &CspConfig) -> DriveLimits {
        cfg.drive_limits([-1.5, 1.5], 6.0)
    }

    /// Runs boot against simulated drives with simulated time (1 µs bus latency).
    fn boot_sim(cfg: &CspConfig, net: &mut SimNetwork) -> (Result<Booted, BootError>, u64) {
        boot_sim_with(cfg, &limits(cfg), net)
    }

    fn boot_sim_with(
        cfg: &CspConfig,
        limits: &DriveLimits,
        net: &mut SimNetwork,
    ) -> (Result<Booted, BootError>, u64) {
        let mut b = Boot::new(cfg, CYCLE, limits);
        let mut t = 0u64;
        let mut pending: std::collections::VecDeque<Frame> = Default::default();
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

    fn params(initial: i32) -> DriveParams {
        DriveParams {
            initial_position: initial,
            ..Default::default()
        }
    }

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
            Some(&Frame::std(0x601, &[0x2F, 0x60, 0x60, 0, 8, 0, 0, 0]))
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

    fn booted_cycle(cfg: &CspConfig) -> (SimNetwork, CspCycle, Monitor, Arc<FaultFlag>, u64) {
        let mut net = SimNetwork::new(&cfg.node_ids, params(500));
        let (r, t) = boot_sim(cfg, &mut net);
        let fault = Arc::new(FaultFlag::default());
        let c = CspCycle::new(cfg, CYCLE, &r.unwrap(), fault.clone());
        let m = Monitor::new(cfg, fault.clone(), t);
        (net, c, m, fault, t)
    }

    /// Runs `n` cycles; returns monitor reports.
    fn run(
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
            [0.0005 + 0.2 * (t - t0) as f64 * 1e-9; 6]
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

    #[test]
    fn bus_off_and_full_queue_trip_after_consecutive_failed_cycles() {
        struct Refuse(TxError);
        impl CanTx for Refuse {
            fn try_send(&mut self, _: &Frame) -> Result<(), TxError> {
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

    #[test]
    fn interpolation_period_is_exact() {
        assert_eq!(interpolation_period(1_000_000), (1, -3));
        assert_eq!(interpolation_period(500_000), (5, -4));
        assert_eq!(interpolation_period(2_500_000), (25, -4));
        assert_eq!(interpolation_period(250_000), (25, -5));
        assert_eq!(interpolation_period(1_000_000_000), (100, -2));
    }
}
