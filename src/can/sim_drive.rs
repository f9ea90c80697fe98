//! A simulated CiA 402 servo drive, pure: `on_frame` and `tick` take the time in ns and
//! append the frames the drive sends. It has an object dictionary with the objects the
//! csp master configures and an expedited SDO server (with the standard abort codes),
//! NMT, a heartbeat producer and consumer, PDO mapping with synchronous RPDO latching
//! (one cycle of latency) and TPDO every Nth SYNC with SYNC-counter start values, the
//! CiA 402 power state machine, a first-order actuator with a velocity limit, a
//! following-error fault, the drive-side limits the master writes (software position
//! limits 0x607D clamp the target and set statusword bit 11, the following-error window
//! 0x6065, max profile velocity 0x607F caps the actuator's speed), and injectable faults
//! (EMCY, heartbeat stop, stall).

use crate::can::canopen::{self, NmtCommand, NmtState, cob};
use crate::can::cia402::{self, State, obj};
use crate::can::frame::CanFrame;
use crate::rt::clock::ns_to_s;

/// Physical behaviour of the simulated actuator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveParams {
    /// First-order time constant of the position response.
    pub tau_s: f64,
    /// The actuator's own velocity limit in counts/s (0x607F lowers it further).
    pub max_velocity: f64,
    /// |demand − actual| above this (counts) is a following-error fault: the power-on
    /// value of 0x6065, which the master overwrites at boot.
    pub following_error_window: f64,
    /// Position at power-on, counts.
    pub initial_position: i32,
}

impl Default for DriveParams {
    fn default() -> Self {
        Self {
            tau_s: 0.003,
            // faster than the drive-side limit the master writes for the default platform
            // (6 rad/s × 1e6 counts/rad × 1.2), so that 0x607F is the one that binds
            max_velocity: 1.0e7,
            following_error_window: 50_000.0,
            initial_position: 0,
        }
    }
}

/// Faults a test can inject.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InjectedFault {
    /// Send this EMCY code and enter Fault.
    Emcy(u16),
    /// Stop producing heartbeats (as if the drive lost power or its CAN link).
    StopHeartbeat,
    /// The actuator stops moving, so the following error grows until it faults.
    Stall,
}

/// One object of the dictionary: its address, size in bytes and whether the master may
/// write it.
#[derive(Debug, Clone, Copy)]
struct Object {
    index: u16,
    sub: u8,
    size: u8,
    writable: bool,
}

const fn o(index: u16, sub: u8, size: u8, writable: bool) -> Object {
    Object {
        index,
        sub,
        size,
        writable,
    }
}

/// The dictionary's objects, sorted by (index, sub); `SimDrive::values` holds their values
/// in this order. Every frame on the bus reads some of them, so the drive's own accesses go
/// to fixed slots ([`at`]) and the master's (SDO, PDO mapping) to a binary search.
const OBJECTS: [Object; 31] = [
    o(0x1000, 0, 4, false),
    o(0x1006, 0, 4, true),
    o(0x1016, 0, 1, false),
    o(0x1016, 1, 4, true),
    o(0x1017, 0, 2, true),
    o(0x1019, 0, 1, true),
    o(0x1400, 1, 4, true),
    o(0x1400, 2, 1, true),
    o(0x1600, 0, 1, true),
    o(0x1600, 1, 4, true),
    o(0x1600, 2, 4, true),
    o(0x1800, 1, 4, true),
    o(0x1800, 2, 1, true),
    o(0x1800, 6, 1, true),
    o(0x1A00, 0, 1, true),
    o(0x1A00, 1, 4, true),
    o(0x1A00, 2, 4, true),
    o(obj::ERROR_CODE, 0, 2, false),
    o(obj::CONTROLWORD, 0, 2, true),
    o(obj::STATUSWORD, 0, 2, false),
    o(obj::MODES_OF_OPERATION, 0, 1, true),
    o(obj::MODES_DISPLAY, 0, 1, false),
    o(obj::POSITION_ACTUAL, 0, 4, false),
    o(obj::FOLLOWING_ERROR_WINDOW, 0, 4, true),
    o(obj::TARGET_POSITION, 0, 4, true),
    o(obj::SOFTWARE_POSITION_LIMIT, 0, 1, false),
    o(obj::SOFTWARE_POSITION_LIMIT, 1, 4, true),
    o(obj::SOFTWARE_POSITION_LIMIT, 2, 4, true),
    o(obj::MAX_PROFILE_VELOCITY, 0, 4, true),
    o(obj::INTERPOLATION_PERIOD, 1, 1, true),
    o(obj::INTERPOLATION_PERIOD, 2, 1, true),
];

/// The slot of (index, sub) in [`OBJECTS`], if the dictionary has it.
const fn slot(index: u16, sub: u8) -> Option<usize> {
    let mut i = 0;
    while i < OBJECTS.len() {
        if OBJECTS[i].index == index && OBJECTS[i].sub == sub {
            return Some(i);
        }
        i += 1;
    }
    None
}

/// Whether [`OBJECTS`] is strictly sorted, as [`SimDrive::find`]'s binary search needs.
const fn sorted() -> bool {
    let mut i = 1;
    while i < OBJECTS.len() {
        let (a, b) = (OBJECTS[i - 1], OBJECTS[i]);
        if a.index > b.index || (a.index == b.index && a.sub >= b.sub) {
            return false;
        }
        i += 1;
    }
    true
}

const _: () = assert!(sorted(), "OBJECTS must be sorted by (index, sub)");

/// The slots of the objects the drive itself reads and writes, found at compile time (an
/// object missing from [`OBJECTS`] does not compile).
mod at {
    use super::{obj, slot};

    const fn fixed(index: u16, sub: u8) -> usize {
        match slot(index, sub) {
            Some(i) => i,
            None => panic!("not in the dictionary"),
        }
    }

    pub const HEARTBEAT_CONSUMER: usize = fixed(0x1016, 1);
    pub const HEARTBEAT_PRODUCER: usize = fixed(0x1017, 0);
    pub const RPDO_COB_ID: usize = fixed(0x1400, 1);
    pub const RPDO_TYPE: usize = fixed(0x1400, 2);
    pub const RPDO_MAPPING: [usize; 3] = [fixed(0x1600, 0), fixed(0x1600, 1), fixed(0x1600, 2)];
    pub const TPDO_COB_ID: usize = fixed(0x1800, 1);
    pub const TPDO_TYPE: usize = fixed(0x1800, 2);
    pub const TPDO_SYNC_START: usize = fixed(0x1800, 6);
    pub const TPDO_MAPPING: [usize; 3] = [fixed(0x1A00, 0), fixed(0x1A00, 1), fixed(0x1A00, 2)];
    pub const ERROR_CODE: usize = fixed(obj::ERROR_CODE, 0);
    pub const STATUSWORD: usize = fixed(obj::STATUSWORD, 0);
    pub const MODES_OF_OPERATION: usize = fixed(obj::MODES_OF_OPERATION, 0);
    pub const MODES_DISPLAY: usize = fixed(obj::MODES_DISPLAY, 0);
    pub const POSITION_ACTUAL: usize = fixed(obj::POSITION_ACTUAL, 0);
    pub const FOLLOWING_ERROR_WINDOW: usize = fixed(obj::FOLLOWING_ERROR_WINDOW, 0);
    pub const TARGET_POSITION: usize = fixed(obj::TARGET_POSITION, 0);
    pub const POSITION_LIMIT_MIN: usize = fixed(obj::SOFTWARE_POSITION_LIMIT, 1);
    pub const POSITION_LIMIT_MAX: usize = fixed(obj::SOFTWARE_POSITION_LIMIT, 2);
    pub const MAX_PROFILE_VELOCITY: usize = fixed(obj::MAX_PROFILE_VELOCITY, 0);
}

/// The simulated drive.
#[derive(Debug, Clone)]
pub struct SimDrive {
    node: u8,
    params: DriveParams,
    /// The stored value of each of [`OBJECTS`] (the read-only state objects' slots are not
    /// used: [`SimDrive::value`] reads them from the live state).
    values: [u32; OBJECTS.len()],
    nmt: NmtState,
    state: State,
    last_cw: u16,
    position: f64,
    demand: f64,
    pending_rpdo: Option<[u8; 8]>,
    tpdo_armed: bool,
    syncs_since_tpdo: u32,
    last_step_ns: Option<u64>,
    last_hb_ns: u64,
    boot_pending: bool,
    master_hb_ns: Option<u64>,
    heartbeat_stopped: bool,
    stalled: bool,
    following_error: bool,
    /// The last target was clamped to the software position limits (statusword bit 11).
    limit_active: bool,
    /// 0x603F: the last fault's code, 0 after a fault reset (kept over NMT resets).
    error_code: u16,
    /// RPDOs rejected for their length (also reported by EMCY 0x8210).
    pub rpdo_length_errors: u64,
}

impl SimDrive {
    pub fn new(node: u8, params: DriveParams) -> Self {
        let mut d = Self {
            node,
            params,
            values: [0; OBJECTS.len()],
            nmt: NmtState::BootUp,
            state: State::SwitchOnDisabled,
            last_cw: 0,
            position: f64::from(params.initial_position),
            demand: f64::from(params.initial_position),
            pending_rpdo: None,
            tpdo_armed: false,
            syncs_since_tpdo: 0,
            last_step_ns: None,
            last_hb_ns: 0,
            boot_pending: true,
            master_hb_ns: None,
            heartbeat_stopped: false,
            stalled: false,
            following_error: false,
            limit_active: false,
            error_code: 0,
            rpdo_length_errors: 0,
        };
        d.reset_od();
        d
    }

    fn reset_od(&mut self) {
        let n = u32::from(self.node);
        for (value, object) in self.values.iter_mut().zip(&OBJECTS) {
            *value = match (object.index, object.sub) {
                (0x1000, 0) => 0x0002_0192,
                (0x1016, 0) => 1,
                (0x1400, 1) => 0x8000_0200 + n,
                (0x1400 | 0x1800, 2) => 0xFF,
                (0x1800, 1) => 0x8000_0180 + n,
                (obj::TARGET_POSITION, 0) => self.position.round() as i32 as u32,
                (obj::INTERPOLATION_PERIOD, 1) => 1,
                (obj::INTERPOLATION_PERIOD, 2) => (-3i8) as u8 as u32,
                (obj::SOFTWARE_POSITION_LIMIT, 0) => 2,
                (obj::SOFTWARE_POSITION_LIMIT, 1) => i32::MIN as u32,
                (obj::SOFTWARE_POSITION_LIMIT, 2) => i32::MAX as u32,
                (obj::FOLLOWING_ERROR_WINDOW, 0) => {
                    self.params
                        .following_error_window
                        .clamp(0.0, f64::from(u32::MAX)) as u32
                }
                (obj::MAX_PROFILE_VELOCITY, 0) => {
                    self.params.max_velocity.clamp(0.0, f64::from(u32::MAX)) as u32
                }
                _ => 0,
            };
        }
    }

    pub fn node(&self) -> u8 {
        self.node
    }
    pub fn state(&self) -> State {
        self.state
    }
    pub fn nmt(&self) -> NmtState {
        self.nmt
    }
    /// Actual position, counts.
    pub fn position(&self) -> f64 {
        self.position
    }
    /// Position demand currently followed (the latched target), counts.
    pub fn demand(&self) -> f64 {
        self.demand
    }

    /// The slot of (index, sub), if the dictionary has it.
    fn find(index: u16, sub: u8) -> Option<usize> {
        OBJECTS
            .binary_search_by_key(&(index, sub), |x| (x.index, x.sub))
            .ok()
    }

    /// Reads an OD value (None when the object does not exist).
    pub fn read(&self, index: u16, sub: u8) -> Option<u32> {
        Self::find(index, sub).map(|i| self.value(i))
    }

    /// The value of slot `i` now. The read-only state objects (statusword, error code,
    /// position actual, modes display) are read from the drive's live state, as a real
    /// drive's dictionary serves them at the instant of the access (SDO upload or TPDO),
    /// never a copy taken at the last SYNC; the others are the stored values.
    fn value(&self, i: usize) -> u32 {
        match i {
            at::STATUSWORD => u32::from(self.statusword()),
            at::ERROR_CODE => u32::from(self.error_code),
            at::POSITION_ACTUAL => self.position.round() as i32 as u32,
            at::MODES_DISPLAY => self.values[at::MODES_OF_OPERATION],
            _ => self.values[i],
        }
    }

    fn set(&mut self, index: u16, sub: u8, value: u32) {
        if let Some(i) = Self::find(index, sub) {
            self.values[i] = value;
        }
    }

    fn statusword(&self) -> u16 {
        let mut sw = self.state.statusword_bits() | 0x0200; // bit 9 remote
        if self.state == State::OperationEnabled {
            sw |= cia402::SW_TARGET_FOLLOWED;
        }
        if self.following_error {
            sw |= cia402::SW_FOLLOWING_ERROR;
        }
        if self.limit_active {
            sw |= cia402::SW_INTERNAL_LIMIT;
        }
        sw
    }

    pub fn inject(&mut self, fault: InjectedFault, now_ns: u64, out: &mut Vec<CanFrame>) {
        match fault {
            InjectedFault::Emcy(code) => self.fault(code, now_ns, out),
            InjectedFault::StopHeartbeat => self.heartbeat_stopped = true,
            InjectedFault::Stall => self.stalled = true,
        }
    }

    fn fault(&mut self, code: u16, _now_ns: u64, out: &mut Vec<CanFrame>) {
        let register = if code & 0xFF00 == 0x8100 { 0x11 } else { 0x01 };
        out.push(
            canopen::Emcy {
                node: self.node,
                code,
                register,
                vendor: [0; 5],
            }
            .frame(),
        );
        self.state = State::Fault;
        self.error_code = code;
        self.demand = self.position;
    }

    fn apply_controlword(&mut self, cw: u16, out: &mut Vec<CanFrame>) {
        let before = self.state;
        self.state = cia402::drive_transition(self.state, cw, self.last_cw);
        self.last_cw = cw;
        if before == State::Fault && self.state != State::Fault {
            self.following_error = false;
            self.error_code = 0;
            self.stalled = false;
            out.push(
                canopen::Emcy {
                    node: self.node,
                    code: 0x0000,
                    register: 0,
                    vendor: [0; 5],
                }
                .frame(),
            );
        }
        if self.state == State::OperationEnabled && before != State::OperationEnabled {
            // CSP starts from the target the master set; following error is checked from here
            self.demand = self.limited_target();
        }
    }

    /// The target (0x607A) within the software position limits (0x607D); records whether
    /// it had to be clamped.
    fn limited_target(&mut self) -> f64 {
        let target = self.values[at::TARGET_POSITION] as i32;
        let min = self.values[at::POSITION_LIMIT_MIN] as i32;
        let max = self.values[at::POSITION_LIMIT_MAX] as i32;
        let limited = target.clamp(min, max.max(min));
        self.limit_active = limited != target;
        f64::from(limited)
    }

    /// Velocity limit in force, counts/s: the actuator's own or 0x607F, the lower one.
    fn velocity_limit(&self) -> f64 {
        let written = self.values[at::MAX_PROFILE_VELOCITY];
        self.params.max_velocity.min(f64::from(written))
    }

    /// Advances the actuator to `now_ns`.
    fn advance(&mut self, now_ns: u64) {
        // Never back in time: a frame sent before the last tick acts at that tick.
        let last = *self.last_step_ns.get_or_insert(now_ns);
        if now_ns <= last {
            return;
        }
        self.last_step_ns = Some(now_ns);
        let dt = ns_to_s(now_ns - last);
        if dt <= 0.0 || self.stalled || self.state != State::OperationEnabled {
            return;
        }
        let err = self.demand - self.position;
        let step = err * (1.0 - (-dt / self.params.tau_s).exp());
        let max = self.velocity_limit() * dt;
        self.position += step.clamp(-max, max);
    }

    /// Handles one frame from the bus at `now_ns`.
    pub fn on_frame(&mut self, f: &CanFrame, now_ns: u64, out: &mut Vec<CanFrame>) {
        self.advance(now_ns);
        if f.extended() || f.rtr() {
            return;
        }
        let id = f.raw_id() as u16;
        let d = f.bytes();
        let node = u16::from(self.node);
        if id == cob::NMT {
            if d.len() == 2 && (d[1] == 0 || d[1] == self.node) {
                self.on_nmt(d[0], out);
            }
        } else if id == cob::SYNC && self.nmt == NmtState::Operational {
            self.on_sync(d.first().copied(), now_ns, out);
        } else if id == cob::SDO_RX + node && self.nmt != NmtState::Stopped {
            if let Some(r) = self.on_sdo(d, out) {
                out.push(r);
            }
        } else if self.nmt == NmtState::Operational
            && self.values[at::RPDO_COB_ID] & 0x8000_0000 == 0
            && self.values[at::RPDO_COB_ID] & 0x7FF == u32::from(id)
        {
            self.on_rpdo(d, out);
        } else if id & 0x780 == cob::HEARTBEAT {
            let consumer = self.values[at::HEARTBEAT_CONSUMER];
            if consumer != 0 && u32::from(id & 0x7F) == (consumer >> 16) & 0x7F {
                self.master_hb_ns = Some(now_ns);
            }
        }
    }

    fn on_nmt(&mut self, cmd: u8, out: &mut Vec<CanFrame>) {
        match NmtCommand::from_byte(cmd) {
            Some(NmtCommand::Start) => self.nmt = NmtState::Operational,
            Some(NmtCommand::Stop) => self.nmt = NmtState::Stopped,
            Some(NmtCommand::EnterPreOperational) => self.nmt = NmtState::PreOperational,
            Some(NmtCommand::ResetNode | NmtCommand::ResetCommunication) => {
                let (hb_stopped, cw, state) = (self.heartbeat_stopped, self.last_cw, self.state);
                self.reset_od();
                self.last_cw = cw;
                self.state = state;
                self.heartbeat_stopped = hb_stopped;
                self.master_hb_ns = None;
                self.tpdo_armed = false;
                self.pending_rpdo = None;
                if !self.heartbeat_stopped {
                    out.push(canopen::heartbeat(self.node, NmtState::BootUp));
                }
                self.boot_pending = false;
                self.nmt = NmtState::PreOperational;
            }
            None => {}
        }
    }

    /// The (index, sub, bits) a PDO maps, from its mapping objects' slots (count, first,
    /// second).
    fn mapping(&self, slots: [usize; 3]) -> [(u16, u8, u8); 2] {
        let mut m = [(0u16, 0u8, 0u8); 2];
        let n = self.values[slots[0]].min(2) as usize;
        for (slot, &entry) in m.iter_mut().zip(&slots[1..]).take(n) {
            let v = self.values[entry];
            *slot = ((v >> 16) as u16, (v >> 8) as u8, v as u8);
        }
        m
    }

    fn on_rpdo(&mut self, d: &[u8], out: &mut Vec<CanFrame>) {
        let need: usize = self
            .mapping(at::RPDO_MAPPING)
            .iter()
            .map(|&(_, _, bits)| usize::from(bits) / 8)
            .sum();
        if need == 0 {
            return;
        }
        if d.len() < need {
            self.rpdo_length_errors += 1;
            out.push(
                canopen::Emcy {
                    node: self.node,
                    code: 0x8210,
                    register: 0x11,
                    vendor: [0; 5],
                }
                .frame(),
            );
            return;
        }
        let mut buf = [0u8; 8];
        buf[..d.len()].copy_from_slice(d);
        if self.values[at::RPDO_TYPE] <= 240 {
            self.pending_rpdo = Some(buf);
        } else {
            self.apply_rpdo(buf, out);
        }
    }

    fn apply_rpdo(&mut self, buf: [u8; 8], out: &mut Vec<CanFrame>) {
        let mut at = 0usize;
        for (index, sub, bits) in self.mapping(at::RPDO_MAPPING) {
            let n = usize::from(bits) / 8;
            if n == 0 {
                continue;
            }
            let mut v = [0u8; 4];
            v[..n].copy_from_slice(&buf[at..at + n]);
            at += n;
            let value = u32::from_le_bytes(v);
            if index == obj::CONTROLWORD {
                self.set(index, sub, value);
                self.apply_controlword(value as u16, out);
            } else {
                self.set(index, sub, value);
            }
        }
    }

    fn on_sync(&mut self, counter: Option<u8>, now_ns: u64, out: &mut Vec<CanFrame>) {
        if let Some(buf) = self.pending_rpdo.take() {
            self.apply_rpdo(buf, out);
        }
        match self.state {
            State::OperationEnabled => {
                self.demand = self.limited_target();
                let window = self.values[at::FOLLOWING_ERROR_WINDOW];
                if window != u32::MAX && (self.demand - self.position).abs() > f64::from(window) {
                    self.following_error = true;
                    self.fault(0x8611, now_ns, out);
                }
            }
            _ => self.demand = self.position,
        }
        let cob_id = self.values[at::TPDO_COB_ID];
        let ttype = self.values[at::TPDO_TYPE];
        if cob_id & 0x8000_0000 != 0 || !(1..=240).contains(&ttype) {
            return;
        }
        let start = self.values[at::TPDO_SYNC_START] as u8;
        let fire = match counter {
            Some(c) if start != 0 && !self.tpdo_armed => {
                // CiA 301 SYNC start value: the first TPDO goes on the SYNC whose counter equals it
                self.tpdo_armed = c == start;
                self.tpdo_armed
            }
            _ => {
                self.syncs_since_tpdo += 1;
                self.syncs_since_tpdo >= ttype
            }
        };
        if fire {
            self.syncs_since_tpdo = 0;
            let mut data = [0u8; 8];
            let mut at = 0;
            for (index, sub, bits) in self.mapping(at::TPDO_MAPPING) {
                let n = usize::from(bits) / 8;
                if n == 0 {
                    continue;
                }
                let v = self.read(index, sub).unwrap_or(0).to_le_bytes();
                data[at..at + n].copy_from_slice(&v[..n]);
                at += n;
            }
            out.push(CanFrame::std((cob_id & 0x7FF) as u16, &data[..at]));
        }
    }

    fn on_sdo(&mut self, d: &[u8], out: &mut Vec<CanFrame>) -> Option<CanFrame> {
        if d.len() != 8 {
            return None;
        }
        let index = u16::from_le_bytes([d[1], d[2]]);
        let sub = d[3];
        let node = self.node;
        let abort = |code| Some(canopen::sdo_abort(node, index, sub, code));
        let resp = |data: [u8; 8]| Some(CanFrame::std(cob::SDO_TX + u16::from(node), &data));
        let cs = d[0];
        let Some(slot) = Self::find(index, sub) else {
            let exists = OBJECTS.iter().any(|x| x.index == index);
            return abort(if exists { 0x0609_0011 } else { 0x0602_0000 });
        };
        let entry = OBJECTS[slot];
        let [ilo, ihi] = index.to_le_bytes();
        match cs >> 5 {
            2 => {
                // upload request
                let v = self.value(slot).to_le_bytes();
                let cs = 0x43 | ((4 - entry.size) << 2);
                resp([cs, ilo, ihi, sub, v[0], v[1], v[2], v[3]])
            }
            1 => {
                // download request
                if cs & 0x02 == 0 {
                    return abort(0x0504_0001); // segmented: not supported by this drive
                }
                let size = if cs & 0x01 != 0 {
                    4 - ((cs >> 2) & 3)
                } else {
                    entry.size
                };
                if !entry.writable {
                    return abort(0x0601_0002);
                }
                if size != entry.size {
                    return abort(if size > entry.size {
                        0x0607_0012
                    } else {
                        0x0607_0013
                    });
                }
                let mut v = [0u8; 4];
                v[..size as usize].copy_from_slice(&d[4..4 + size as usize]);
                let value = u32::from_le_bytes(v);
                if let Some(code) = self.check_write(index, sub, value) {
                    return abort(code);
                }
                self.set(index, sub, value);
                if index == obj::CONTROLWORD {
                    self.apply_controlword(value as u16, out);
                }
                resp([0x60, ilo, ihi, sub, 0, 0, 0, 0])
            }
            _ => abort(0x0504_0001),
        }
    }

    /// Value checks the standard puts on writes; Some(abort code) rejects.
    fn check_write(&self, index: u16, sub: u8, value: u32) -> Option<u32> {
        let pdo_valid = |comm: u16| self.read(comm, 1).is_some_and(|c| c & 0x8000_0000 == 0);
        let limit = |sub| self.read(obj::SOFTWARE_POSITION_LIMIT, sub).unwrap_or(0) as i32;
        match (index, sub) {
            // 0x06090036: maximum value is less than minimum value
            (obj::SOFTWARE_POSITION_LIMIT, 1) if value as i32 > limit(2) => Some(0x0609_0036),
            (obj::SOFTWARE_POSITION_LIMIT, 2) if (value as i32) < limit(1) => Some(0x0609_0036),
            (obj::MODES_OF_OPERATION, 0) if value != u32::from(obj::MODE_CSP) => Some(0x0609_0030),
            (0x1600 | 0x1A00, _) if pdo_valid(index - 0x200) => Some(0x0800_0022),
            (0x1600 | 0x1A00, 0) if value > 2 => Some(0x0604_0042),
            (0x1600, 1..=2) if value != 0 && ![0x6040_0010, 0x607A_0020].contains(&value) => {
                Some(0x0604_0041)
            }
            (0x1A00, 1..=2) if value != 0 && ![0x6041_0010, 0x6064_0020].contains(&value) => {
                Some(0x0604_0041)
            }
            (0x1800, 2) | (0x1400, 2) if value > 240 && value < 0xFE => Some(0x0609_0030),
            _ => None,
        }
    }

    /// Time-driven behaviour: boot-up at power-on, heartbeat producer and consumer.
    pub fn tick(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) {
        self.advance(now_ns);
        if self.boot_pending {
            self.boot_pending = false;
            self.nmt = NmtState::PreOperational;
            self.last_hb_ns = now_ns;
            if !self.heartbeat_stopped {
                out.push(canopen::heartbeat(self.node, NmtState::BootUp));
            }
        }
        let period_ns = u64::from(self.values[at::HEARTBEAT_PRODUCER]) * 1_000_000;
        if period_ns > 0 && now_ns.saturating_sub(self.last_hb_ns) >= period_ns {
            self.last_hb_ns = now_ns;
            if !self.heartbeat_stopped {
                out.push(canopen::heartbeat(self.node, self.nmt));
            }
        }
        let consumer = self.values[at::HEARTBEAT_CONSUMER];
        let timeout_ns = u64::from(consumer & 0xFFFF) * 1_000_000;
        if let Some(seen) = self.master_hb_ns
            && timeout_ns > 0
            && now_ns.saturating_sub(seen) > timeout_ns
        {
            self.master_hb_ns = None;
            if self.state != State::Fault {
                self.fault(0x8130, now_ns, out);
            }
        }
    }
}

/// Several simulated drives on one bus.
#[derive(Debug, Clone)]
pub struct SimNetwork {
    pub drives: Vec<SimDrive>,
}

impl SimNetwork {
    pub fn new(node_ids: &[u8], params: DriveParams) -> Self {
        Self {
            drives: node_ids.iter().map(|&n| SimDrive::new(n, params)).collect(),
        }
    }

    /// Delivers a frame from the master to every drive.
    pub fn deliver(&mut self, f: &CanFrame, now_ns: u64, out: &mut Vec<CanFrame>) {
        for d in &mut self.drives {
            d.on_frame(f, now_ns, out);
        }
    }

    pub fn tick(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) {
        for d in &mut self.drives {
            d.tick(now_ns, out);
        }
    }

    pub fn drive_mut(&mut self, node: u8) -> Option<&mut SimDrive> {
        self.drives.iter_mut().find(|d| d.node() == node)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::canopen::{SdoClient, SdoDone, SdoError};

    const MS: u64 = 1_000_000;

    fn sdo(
        d: &mut SimDrive,
        c: &mut SdoClient,
        req: CanFrame,
        t: u64,
    ) -> Result<SdoDone, SdoError> {
        let mut out = Vec::new();
        d.on_frame(&req, t, &mut out);
        out.iter()
            .find_map(|f| c.on_frame(f))
            .unwrap_or_else(|| Err(c.poll(u64::MAX).unwrap()))
    }

    fn booted(node: u8) -> SimDrive {
        let mut d = SimDrive::new(node, DriveParams::default());
        let mut out = Vec::new();
        d.tick(0, &mut out);
        assert_eq!(out, vec![canopen::heartbeat(node, NmtState::BootUp)]);
        d
    }

    #[test]
    fn sdo_server_answers_and_aborts_with_standard_codes() {
        let mut d = booted(3);
        let mut c = SdoClient::new(3, 10 * MS);
        let r = c.download(0x6060, 0, 8, 1, 0).unwrap();
        assert_eq!(sdo(&mut d, &mut c, r, 0), Ok(SdoDone::Downloaded));
        let r = c.download(0x6060, 0, 1, 1, 0).unwrap();
        assert!(matches!(
            sdo(&mut d, &mut c, r, 0),
            Err(SdoError::Abort {
                code: 0x0609_0030,
                ..
            })
        ));
        let r = c.download(0x6041, 0, 1, 2, 0).unwrap();
        assert!(matches!(
            sdo(&mut d, &mut c, r, 0),
            Err(SdoError::Abort {
                code: 0x0601_0002,
                ..
            })
        ));
        let r = c.download(0x2000, 0, 1, 2, 0).unwrap();
        assert!(matches!(
            sdo(&mut d, &mut c, r, 0),
            Err(SdoError::Abort {
                code: 0x0602_0000,
                ..
            })
        ));
        let r = c.download(0x1800, 9, 1, 1, 0).unwrap();
        assert!(matches!(
            sdo(&mut d, &mut c, r, 0),
            Err(SdoError::Abort {
                code: 0x0609_0011,
                ..
            })
        ));
        let r = c.download(0x1017, 0, 1, 4, 0).unwrap();
        assert!(matches!(
            sdo(&mut d, &mut c, r, 0),
            Err(SdoError::Abort {
                code: 0x0607_0012,
                ..
            })
        ));
        // mapping while the PDO is valid is refused
        let r = c.download(0x1400, 1, 0x203, 4, 0).unwrap();
        assert_eq!(sdo(&mut d, &mut c, r, 0), Ok(SdoDone::Downloaded));
        let r = c.download(0x1600, 0, 0, 1, 0).unwrap();
        assert!(matches!(
            sdo(&mut d, &mut c, r, 0),
            Err(SdoError::Abort {
                code: 0x0800_0022,
                ..
            })
        ));
        let r = c.upload(0x1000, 0, 0).unwrap();
        assert_eq!(
            sdo(&mut d, &mut c, r, 0),
            Ok(SdoDone::Uploaded {
                value: 0x0002_0192,
                size: 4
            })
        );
        let r = c.upload(0x6041, 0, 0).unwrap();
        assert_eq!(
            sdo(&mut d, &mut c, r, 0),
            Ok(SdoDone::Uploaded {
                value: 0x0240,
                size: 2
            })
        );
    }

    #[test]
    fn sdo_uploads_of_read_only_objects_return_the_live_state_not_the_last_sync() {
        let mut d = booted(4);
        let mut c = SdoClient::new(4, 10 * MS);
        let mut out = Vec::new();
        fn download(d: &mut SimDrive, c: &mut SdoClient, index: u16, value: u32, size: u8) {
            let r = c.download(index, 0, value, size, 0).unwrap();
            assert_eq!(sdo(d, c, r, 0), Ok(SdoDone::Downloaded));
        }
        fn upload(d: &mut SimDrive, c: &mut SdoClient, index: u16, t: u64) -> u32 {
            let r = c.upload(index, 0, t).unwrap();
            match sdo(d, c, r, t) {
                Ok(SdoDone::Uploaded { value, .. }) => value,
                other => panic!("upload 0x{index:04X}: {other:?}"),
            }
        }
        // 0x6061 shows the mode just written to 0x6060
        download(&mut d, &mut c, obj::MODES_OF_OPERATION, 8, 1);
        assert_eq!(upload(&mut d, &mut c, obj::MODES_DISPLAY, 0), 8);
        d.on_frame(&canopen::nmt(NmtCommand::Start, 0), 0, &mut out);
        for cw in [0x06, 0x07, 0x0F] {
            download(&mut d, &mut c, obj::CONTROLWORD, cw, 2);
        }
        download(&mut d, &mut c, obj::TARGET_POSITION, 10_000, 4);
        d.on_frame(&canopen::sync(None), MS, &mut out);
        assert_eq!(d.demand(), 10_000.0);
        // 4 ms after the SYNC the actuator has moved; 0x6064 says where it is at the upload
        let position = upload(&mut d, &mut c, obj::POSITION_ACTUAL, 5 * MS) as i32;
        assert!(d.position() > 5000.0, "{}", d.position());
        assert_eq!(position, d.position().round() as i32);
        // a fault between SYNCs is in the statusword and 0x603F at once
        d.inject(InjectedFault::Emcy(0x5530), 6 * MS, &mut out);
        let sw = upload(&mut d, &mut c, obj::STATUSWORD, 6 * MS) as u16;
        assert_eq!(State::from_statusword(sw), Some(State::Fault), "0x{sw:04X}");
        assert_eq!(upload(&mut d, &mut c, obj::ERROR_CODE, 6 * MS), 0x5530);
    }

    #[test]
    fn heartbeat_producer_and_consumer_timeout() {
        let mut d = booted(2);
        let mut c = SdoClient::new(2, 10 * MS);
        let r = c.download(0x1017, 0, 100, 2, 0).unwrap();
        sdo(&mut d, &mut c, r, 0).unwrap();
        let r = c.download(0x1016, 1, (127 << 16) | 300, 4, 0).unwrap();
        sdo(&mut d, &mut c, r, 0).unwrap();
        let mut out = Vec::new();
        d.tick(99 * MS, &mut out);
        assert!(out.is_empty());
        d.tick(100 * MS, &mut out);
        assert_eq!(out, vec![canopen::heartbeat(2, NmtState::PreOperational)]);
        out.clear();
        d.on_frame(
            &canopen::heartbeat(127, NmtState::Operational),
            150 * MS,
            &mut out,
        );
        d.tick(450 * MS, &mut out);
        assert!(out.iter().all(|f| f.raw_id() == 0x702));
        out.clear();
        d.tick(451 * MS, &mut out);
        assert_eq!(
            canopen::classify(&out[0]),
            Ok(canopen::Received::Emcy(canopen::Emcy {
                node: 2,
                code: 0x8130,
                register: 0x11,
                vendor: [0; 5]
            }))
        );
        assert_eq!(d.state(), State::Fault);
        d.inject(InjectedFault::StopHeartbeat, 451 * MS, &mut out);
        out.clear();
        d.tick(2000 * MS, &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn the_drive_side_limits_clamp_the_target_cap_the_speed_and_fault_on_lag() {
        let mut d = booted(1);
        let mut c = SdoClient::new(1, 10 * MS);
        let mut write = |d: &mut SimDrive, index, sub, value: i64, t| {
            let size = if index == obj::CONTROLWORD { 2 } else { 4 };
            let r = c.download(index, sub, value as u32, size, t).unwrap();
            sdo(d, &mut c, r, t)
        };
        for (index, sub, value) in [
            (obj::SOFTWARE_POSITION_LIMIT, 1, -1000),
            (obj::SOFTWARE_POSITION_LIMIT, 2, 1000),
            (obj::MAX_PROFILE_VELOCITY, 0, 100_000),
            (obj::FOLLOWING_ERROR_WINDOW, 0, 2000),
        ] {
            assert_eq!(write(&mut d, index, sub, value, 0), Ok(SdoDone::Downloaded));
        }
        // a minimum above the maximum (and the reverse) is refused with 0x06090036
        for (sub, value) in [(1, 2000), (2, -2000)] {
            assert!(matches!(
                write(&mut d, obj::SOFTWARE_POSITION_LIMIT, sub, value, 0),
                Err(SdoError::Abort {
                    index: obj::SOFTWARE_POSITION_LIMIT,
                    code: 0x0609_0036,
                    ..
                })
            ));
        }
        let mut out = Vec::new();
        d.on_frame(&canopen::nmt(NmtCommand::Start, 0), 0, &mut out);
        for cw in [0x06, 0x07, 0x0F] {
            write(&mut d, obj::CONTROLWORD, 0, cw, 0).unwrap();
        }
        assert_eq!(d.state(), State::OperationEnabled);
        // a target beyond the maximum is clamped to it, and the statusword says so
        write(&mut d, obj::TARGET_POSITION, 0, 5000, 0).unwrap();
        d.on_frame(&canopen::sync(None), MS, &mut out);
        assert_eq!(d.demand(), 1000.0);
        let sw = d.read(obj::STATUSWORD, 0).unwrap() as u16;
        assert_ne!(sw & cia402::SW_INTERNAL_LIMIT, 0, "statusword 0x{sw:04X}");
        // the actuator (10^7 counts/s by itself) moves at 0x607F's 10^5 counts/s: 400 in 4 ms
        d.tick(5 * MS, &mut out);
        assert!((d.position() - 400.0).abs() < 1e-6, "{}", d.position());
        assert!(
            out.iter().all(|f| f.raw_id() != 0x81),
            "no EMCY yet: {out:?}"
        );
        // a lag of 600 counts beyond a 100-count window faults with EMCY 0x8611
        write(&mut d, obj::FOLLOWING_ERROR_WINDOW, 0, 100, 5 * MS).unwrap();
        d.on_frame(&canopen::sync(None), 5 * MS, &mut out);
        assert_eq!(d.state(), State::Fault);
        assert!(
            out.iter()
                .any(|f| f.raw_id() == 0x81 && f.bytes()[..2] == 0x8611u16.to_le_bytes()),
            "{out:?}"
        );
    }

    #[test]
    fn reset_communication_sends_boot_up_and_restores_comm_objects() {
        let mut d = booted(5);
        let mut c = SdoClient::new(5, 10 * MS);
        let r = c.download(0x1017, 0, 100, 2, 0).unwrap();
        sdo(&mut d, &mut c, r, 0).unwrap();
        let mut out = Vec::new();
        d.on_frame(
            &canopen::nmt(NmtCommand::ResetCommunication, 0),
            MS,
            &mut out,
        );
        assert_eq!(out, vec![canopen::heartbeat(5, NmtState::BootUp)]);
        assert_eq!(d.read(0x1017, 0), Some(0));
        out.clear();
        d.on_frame(&canopen::nmt(NmtCommand::Start, 4), MS, &mut out);
        assert_eq!(d.nmt(), NmtState::PreOperational);
        d.on_frame(&canopen::nmt(NmtCommand::Start, 5), MS, &mut out);
        assert_eq!(d.nmt(), NmtState::Operational);
    }
}
