//! CiA 301 (CANopen application layer) codecs and the SDO client, all pure: COB-IDs,
//! NMT commands, SYNC, heartbeat / boot-up, EMCY decoding with the meanings of the
//! common error codes, the SDO abort-code table, PDO payloads for the CSP mapping, and
//! an expedited SDO client state machine that checks every response and takes the
//! time (u64 ns) as a parameter so timeouts are testable without a clock.

use crate::can::frame::CanFrame;
use thiserror::Error;

/// Function codes (COB-ID bases) of the predefined connection set.
pub mod cob {
    pub const NMT: u16 = 0x000;
    pub const SYNC: u16 = 0x080;
    pub const EMCY: u16 = 0x080;
    pub const TPDO1: u16 = 0x180;
    pub const RPDO1: u16 = 0x200;
    pub const SDO_TX: u16 = 0x580;
    pub const SDO_RX: u16 = 0x600;
    pub const HEARTBEAT: u16 = 0x700;
}

/// NMT commands (first byte of an NMT frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum NmtCommand {
    Start = 0x01,
    Stop = 0x02,
    EnterPreOperational = 0x80,
    ResetNode = 0x81,
    ResetCommunication = 0x82,
}

impl NmtCommand {
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            0x01 => Self::Start,
            0x02 => Self::Stop,
            0x80 => Self::EnterPreOperational,
            0x81 => Self::ResetNode,
            0x82 => Self::ResetCommunication,
            _ => return None,
        })
    }
}

/// An NMT frame; `node` 0 addresses every node.
pub fn nmt(cmd: NmtCommand, node: u8) -> CanFrame {
    CanFrame::std(cob::NMT, &[cmd as u8, node])
}

/// A SYNC frame, with the optional 1-byte synchronous counter (CiA 301 0x1019).
pub fn sync(counter: Option<u8>) -> CanFrame {
    match counter {
        Some(c) => CanFrame::std(cob::SYNC, &[c]),
        None => CanFrame::std(cob::SYNC, &[]),
    }
}

/// NMT state reported in a heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtState {
    BootUp,
    Stopped,
    Operational,
    PreOperational,
}

impl NmtState {
    pub fn byte(self) -> u8 {
        match self {
            Self::BootUp => 0x00,
            Self::Stopped => 0x04,
            Self::Operational => 0x05,
            Self::PreOperational => 0x7F,
        }
    }
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b & 0x7F {
            0x00 => Self::BootUp,
            0x04 => Self::Stopped,
            0x05 => Self::Operational,
            0x7F => Self::PreOperational,
            _ => return None,
        })
    }
}

/// A heartbeat (or boot-up, state `BootUp`) frame from `node`.
pub fn heartbeat(node: u8, state: NmtState) -> CanFrame {
    CanFrame::std(cob::HEARTBEAT + u16::from(node), &[state.byte()])
}

/// What a received frame is, seen from the master.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Received {
    Heartbeat {
        node: u8,
        state: NmtState,
    },
    Emcy(Emcy),
    Tpdo1 {
        node: u8,
        statusword: u16,
        position: i32,
    },
    SdoResponse {
        node: u8,
        data: [u8; 8],
    },
    Sync,
    Other,
}

/// Why a frame that looks like CANopen could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DecodeError {
    #[error("frame 0x{id:03X}: {what} needs {need} bytes, got {got}")]
    Short {
        id: u32,
        what: &'static str,
        need: usize,
        got: usize,
    },
    #[error("frame 0x{id:03X}: unknown NMT state byte 0x{byte:02X} in heartbeat of node {node}")]
    BadNmtState { id: u32, node: u8, byte: u8 },
}

/// Classifies a frame by COB-ID (standard ids only; extended and RTR frames are
/// `Other`).
pub fn classify(f: &CanFrame) -> Result<Received, DecodeError> {
    if f.extended() || f.rtr() {
        return Ok(Received::Other);
    }
    let id = f.raw_id();
    let d = f.bytes();
    let node = (id & 0x7F) as u8;
    let short = |what, need| DecodeError::Short {
        id,
        what,
        need,
        got: d.len(),
    };
    match (id & 0x780) as u16 {
        cob::SYNC if node == 0 => Ok(Received::Sync),
        cob::EMCY => {
            if d.len() < 8 {
                return Err(short("EMCY", 8));
            }
            Ok(Received::Emcy(Emcy {
                node,
                code: u16::from_le_bytes([d[0], d[1]]),
                register: d[2],
                vendor: [d[3], d[4], d[5], d[6], d[7]],
            }))
        }
        cob::TPDO1 if node != 0 => {
            let (statusword, position) = decode_tpdo1(d).ok_or(short("TPDO1", 6))?;
            Ok(Received::Tpdo1 {
                node,
                statusword,
                position,
            })
        }
        cob::SDO_TX if node != 0 => {
            if d.len() != 8 {
                return Err(short("SDO response", 8));
            }
            let mut data = [0u8; 8];
            data.copy_from_slice(d);
            Ok(Received::SdoResponse { node, data })
        }
        cob::HEARTBEAT if node != 0 => {
            let b = *d.first().ok_or(short("heartbeat", 1))?;
            let state =
                NmtState::from_byte(b).ok_or(DecodeError::BadNmtState { id, node, byte: b })?;
            Ok(Received::Heartbeat { node, state })
        }
        _ => Ok(Received::Other),
    }
}

/// An emergency message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Emcy {
    pub node: u8,
    pub code: u16,
    pub register: u8,
    pub vendor: [u8; 5],
}

impl Emcy {
    pub fn frame(&self) -> CanFrame {
        let c = self.code.to_le_bytes();
        let v = self.vendor;
        CanFrame::std(
            cob::EMCY + u16::from(self.node),
            &[c[0], c[1], self.register, v[0], v[1], v[2], v[3], v[4]],
        )
    }
}

/// Meaning of an EMCY error code (CiA 301 table plus the common CiA 402 drive codes);
/// unknown codes fall back to their class.
pub fn emcy_meaning(code: u16) -> &'static str {
    match code {
        0x0000 => "error reset or no error",
        0x1000 => "generic error",
        0x2310 => "continuous over-current",
        0x2320 => "short circuit",
        0x3210 => "DC link over-voltage",
        0x3220 => "DC link under-voltage",
        0x4210 => "excess device temperature",
        0x4310 => "excess drive temperature",
        0x5530 => "data storage (non-volatile memory) error",
        0x6100 => "internal software error",
        0x6320 => "parameter error",
        0x7300 => "sensor error",
        0x7305 => "incremental sensor 1 fault",
        0x8110 => "CAN overrun (objects lost)",
        0x8120 => "CAN in error passive mode",
        0x8130 => "life guard error or heartbeat error",
        0x8140 => "recovered from bus off",
        0x8150 => "CAN-ID collision",
        0x8210 => "PDO not processed due to length error",
        0x8220 => "PDO length exceeded",
        0x8240 => "unexpected SYNC data length",
        0x8250 => "RPDO timeout",
        0x8611 => "following error",
        0x8612 => "reference limit",
        0xFF00..=0xFFFF => "device specific",
        _ => match code & 0xFF00 {
            0x2000..=0x2F00 => "current",
            0x3000..=0x3F00 => "voltage",
            0x4000..=0x4F00 => "temperature",
            0x5000..=0x5F00 => "device hardware",
            0x6000..=0x6F00 => "device software",
            0x7000..=0x7F00 => "additional modules",
            0x8000..=0x8F00 => "monitoring",
            0x9000..=0x9F00 => "external error",
            0xF000..=0xFE00 => "additional functions",
            _ => "generic error",
        },
    }
}

/// Meaning of an SDO abort code (CiA 301 table 22).
pub fn abort_meaning(code: u32) -> &'static str {
    match code {
        0x0503_0000 => "toggle bit not alternated",
        0x0504_0000 => "SDO protocol timed out",
        0x0504_0001 => "client/server command specifier not valid or unknown",
        0x0504_0002 => "invalid block size",
        0x0504_0003 => "invalid sequence number",
        0x0504_0004 => "CRC error",
        0x0504_0005 => "out of memory",
        0x0601_0000 => "unsupported access to an object",
        0x0601_0001 => "attempt to read a write only object",
        0x0601_0002 => "attempt to write a read only object",
        0x0602_0000 => "object does not exist in the object dictionary",
        0x0604_0041 => "object cannot be mapped to the PDO",
        0x0604_0042 => "the number and length of the objects to be mapped would exceed PDO length",
        0x0604_0043 => "general parameter incompatibility reason",
        0x0604_0047 => "general internal incompatibility in the device",
        0x0606_0000 => "access failed due to a hardware error",
        0x0607_0010 => "data type does not match, length of service parameter does not match",
        0x0607_0012 => "data type does not match, length of service parameter too high",
        0x0607_0013 => "data type does not match, length of service parameter too low",
        0x0609_0011 => "sub-index does not exist",
        0x0609_0030 => "invalid value for parameter (download only)",
        0x0609_0031 => "value of parameter written too high (download only)",
        0x0609_0032 => "value of parameter written too low (download only)",
        0x0609_0036 => "maximum value is less than minimum value",
        0x060A_0023 => "resource not available: SDO connection",
        0x0800_0000 => "general error",
        0x0800_0020 => "data cannot be transferred or stored to the application",
        0x0800_0021 => {
            "data cannot be transferred or stored to the application because of local control"
        }
        0x0800_0022 => {
            "data cannot be transferred or stored to the application because of the present device state"
        }
        0x0800_0023 => {
            "object dictionary dynamic generation fails or no object dictionary is present"
        }
        0x0800_0024 => "no data available",
        _ => "unknown abort code",
    }
}

/// RPDO1 payload of the CSP mapping: controlword 0x6040 (u16) + target position
/// 0x607A (i32), little-endian.
pub fn encode_rpdo1(node: u8, controlword: u16, target: i32) -> CanFrame {
    let c = controlword.to_le_bytes();
    let t = target.to_le_bytes();
    CanFrame::std(
        cob::RPDO1 + u16::from(node),
        &[c[0], c[1], t[0], t[1], t[2], t[3]],
    )
}

/// TPDO1 payload of the CSP mapping: statusword 0x6041 + position actual 0x6064.
pub fn encode_tpdo1(node: u8, statusword: u16, position: i32) -> CanFrame {
    let s = statusword.to_le_bytes();
    let p = position.to_le_bytes();
    CanFrame::std(
        cob::TPDO1 + u16::from(node),
        &[s[0], s[1], p[0], p[1], p[2], p[3]],
    )
}

/// Decodes a 6-byte (u16, i32) PDO payload; None when shorter.
pub fn decode_tpdo1(d: &[u8]) -> Option<(u16, i32)> {
    if d.len() < 6 {
        return None;
    }
    Some((
        u16::from_le_bytes([d[0], d[1]]),
        i32::from_le_bytes([d[2], d[3], d[4], d[5]]),
    ))
}

/// A PDO mapping entry value: index << 16 | sub << 8 | bit length.
pub const fn mapping(index: u16, sub: u8, bits: u8) -> u32 {
    (index as u32) << 16 | (sub as u32) << 8 | bits as u32
}

/// An SDO error seen by the client, naming the node, the object and why.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SdoError {
    #[error("node {node}: SDO 0x{index:04X}:{sub:02X} aborted with 0x{code:08X} ({})", abort_meaning(*.code))]
    Abort {
        node: u8,
        index: u16,
        sub: u8,
        code: u32,
    },
    #[error("node {node}: SDO 0x{index:04X}:{sub:02X} got no response within {timeout_ms} ms")]
    Timeout {
        node: u8,
        index: u16,
        sub: u8,
        timeout_ms: u64,
    },
    #[error(
        "node {node}: SDO 0x{index:04X}:{sub:02X} got an unexpected response {data:02X?}: {reason}"
    )]
    BadResponse {
        node: u8,
        index: u16,
        sub: u8,
        data: [u8; 8],
        reason: &'static str,
    },
    #[error("node {node}: SDO request while 0x{index:04X}:{sub:02X} is still pending")]
    Busy { node: u8, index: u16, sub: u8 },
}

/// What a finished SDO transfer gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoDone {
    Downloaded,
    /// Uploaded value (little-endian, zero-extended) and its size in bytes.
    Uploaded {
        value: u32,
        size: u8,
    },
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    index: u16,
    sub: u8,
    upload: bool,
    deadline_ns: u64,
}

/// Expedited SDO client for one server node. Pure: frames in, frames out, time given.
#[derive(Debug, Clone)]
pub struct SdoClient {
    node: u8,
    timeout_ns: u64,
    pending: Option<Pending>,
}

impl SdoClient {
    pub fn new(node: u8, timeout_ns: u64) -> Self {
        Self {
            node,
            timeout_ns,
            pending: None,
        }
    }

    pub fn node(&self) -> u8 {
        self.node
    }

    pub fn is_idle(&self) -> bool {
        self.pending.is_none()
    }

    /// Starts an expedited download of `size` (1, 2 or 4) bytes of `value`.
    pub fn download(
        &mut self,
        index: u16,
        sub: u8,
        value: u32,
        size: u8,
        now_ns: u64,
    ) -> Result<CanFrame, SdoError> {
        self.begin(index, sub, false, now_ns)?;
        let size = match size {
            1..=4 => size,
            _ => 4,
        };
        let cs = 0x23 | ((4 - size) << 2);
        let v = value.to_le_bytes();
        let [ilo, ihi] = index.to_le_bytes();
        let mut d = [cs, ilo, ihi, sub, 0, 0, 0, 0];
        d[4..4 + size as usize].copy_from_slice(&v[..size as usize]);
        Ok(CanFrame::std(cob::SDO_RX + u16::from(self.node), &d))
    }

    /// Starts an upload (read) request.
    pub fn upload(&mut self, index: u16, sub: u8, now_ns: u64) -> Result<CanFrame, SdoError> {
        self.begin(index, sub, true, now_ns)?;
        let [ilo, ihi] = index.to_le_bytes();
        Ok(CanFrame::std(
            cob::SDO_RX + u16::from(self.node),
            &[0x40, ilo, ihi, sub, 0, 0, 0, 0],
        ))
    }

    fn begin(&mut self, index: u16, sub: u8, upload: bool, now_ns: u64) -> Result<(), SdoError> {
        if let Some(p) = self.pending {
            return Err(SdoError::Busy {
                node: self.node,
                index: p.index,
                sub: p.sub,
            });
        }
        self.pending = Some(Pending {
            index,
            sub,
            upload,
            deadline_ns: now_ns.saturating_add(self.timeout_ns),
        });
        Ok(())
    }

    /// Feeds a received frame; returns the transfer's outcome when this frame ends it.
    /// Frames not addressed to this client are ignored (None).
    pub fn on_frame(&mut self, f: &CanFrame) -> Option<Result<SdoDone, SdoError>> {
        let p = self.pending?;
        if f.extended() || f.rtr() || f.raw_id() != u32::from(cob::SDO_TX + u16::from(self.node)) {
            return None;
        }
        self.pending = None;
        let (node, index, sub) = (self.node, p.index, p.sub);
        let d = f.bytes();
        let mut data = [0u8; 8];
        data[..d.len()].copy_from_slice(d);
        let bad = |reason| {
            Some(Err(SdoError::BadResponse {
                node,
                index,
                sub,
                data,
                reason,
            }))
        };
        if d.len() != 8 {
            return bad("SDO frames carry 8 bytes");
        }
        if u16::from_le_bytes([d[1], d[2]]) != index || d[3] != sub {
            return bad("response names another object");
        }
        let cs = d[0];
        if cs == 0x80 {
            let code = u32::from_le_bytes([d[4], d[5], d[6], d[7]]);
            return Some(Err(SdoError::Abort {
                node,
                index,
                sub,
                code,
            }));
        }
        if p.upload {
            if cs & 0xE0 != 0x40 {
                return bad("not an upload response");
            }
            if cs & 0x02 == 0 {
                return bad("segmented upload is not supported (expedited only)");
            }
            let size = if cs & 0x01 != 0 {
                4 - ((cs >> 2) & 0x03)
            } else {
                4
            };
            let mut v = [0u8; 4];
            v[..size as usize].copy_from_slice(&d[4..4 + size as usize]);
            Some(Ok(SdoDone::Uploaded {
                value: u32::from_le_bytes(v),
                size,
            }))
        } else if cs == 0x60 {
            Some(Ok(SdoDone::Downloaded))
        } else {
            bad("not a download response")
        }
    }

    /// Checks the deadline; returns the timeout error once when it has passed.
    pub fn poll(&mut self, now_ns: u64) -> Option<SdoError> {
        let p = self.pending?;
        if now_ns < p.deadline_ns {
            return None;
        }
        self.pending = None;
        Some(SdoError::Timeout {
            node: self.node,
            index: p.index,
            sub: p.sub,
            timeout_ms: self.timeout_ns / 1_000_000,
        })
    }
}

/// Builds an SDO server response (used by the simulated drive).
pub fn sdo_abort(node: u8, index: u16, sub: u8, code: u32) -> CanFrame {
    let [ilo, ihi] = index.to_le_bytes();
    let c = code.to_le_bytes();
    CanFrame::std(
        cob::SDO_TX + u16::from(node),
        &[0x80, ilo, ihi, sub, c[0], c[1], c[2], c[3]],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn resp(node: u8, d: [u8; 8]) -> CanFrame {
        CanFrame::std(cob::SDO_TX + u16::from(node), &d)
    }

    #[test]
    fn nmt_sync_heartbeat_encode() {
        assert_eq!(nmt(NmtCommand::ResetCommunication, 0).bytes(), &[0x82, 0]);
        assert_eq!(nmt(NmtCommand::Start, 3).bytes(), &[0x01, 3]);
        assert_eq!(sync(None).raw_id(), 0x080);
        assert!(sync(None).is_empty());
        assert_eq!(sync(Some(5)).bytes(), &[5]);
        let hb = heartbeat(4, NmtState::Operational);
        assert_eq!((hb.raw_id(), hb.bytes()), (0x704, &[5u8][..]));
        assert_eq!(
            classify(&hb),
            Ok(Received::Heartbeat {
                node: 4,
                state: NmtState::Operational
            })
        );
        assert_eq!(
            classify(&heartbeat(2, NmtState::BootUp)),
            Ok(Received::Heartbeat {
                node: 2,
                state: NmtState::BootUp
            })
        );
        assert!(matches!(
            classify(&CanFrame::std(0x705, &[0x33])),
            Err(DecodeError::BadNmtState { node: 5, .. })
        ));
        assert!(matches!(
            classify(&CanFrame::std(0x705, &[])),
            Err(DecodeError::Short { .. })
        ));
        assert_eq!(classify(&sync(Some(1))), Ok(Received::Sync));
    }

    #[test]
    fn emcy_decodes_with_meaning() {
        let e = Emcy {
            node: 3,
            code: 0x8611,
            register: 0x20,
            vendor: [1, 2, 3, 4, 5],
        };
        let f = e.frame();
        assert_eq!(f.raw_id(), 0x083);
        assert_eq!(classify(&f), Ok(Received::Emcy(e)));
        assert_eq!(emcy_meaning(0x8611), "following error");
        assert_eq!(emcy_meaning(0x8130), "life guard error or heartbeat error");
        assert_eq!(emcy_meaning(0x2311), "current");
        assert_eq!(emcy_meaning(0x4299), "temperature");
        assert!(matches!(
            classify(&CanFrame::std(0x083, &[0x11, 0x86])),
            Err(DecodeError::Short {
                need: 8,
                got: 2,
                ..
            })
        ));
    }

    #[test]
    fn pdo_encode_decode() {
        let f = encode_rpdo1(2, 0x000F, -123_456);
        assert_eq!(f.raw_id(), 0x202);
        assert_eq!(f.bytes(), &[0x0F, 0, 0xC0, 0x1D, 0xFE, 0xFF]);
        let t = encode_tpdo1(6, 0x1237, 42);
        assert_eq!(
            classify(&t),
            Ok(Received::Tpdo1 {
                node: 6,
                statusword: 0x1237,
                position: 42
            })
        );
        assert_eq!(decode_tpdo1(&[1, 2, 3]), None);
        assert_eq!(mapping(0x607A, 0, 32), 0x607A_0020);
    }

    #[test]
    fn sdo_download_encodes_sizes_and_checks_response() {
        let mut c = SdoClient::new(5, 50 * MS);
        let f = c.download(0x6060, 0, 8, 1, 0).unwrap();
        assert_eq!(
            (f.raw_id(), f.bytes()),
            (0x605, &[0x2F, 0x60, 0x60, 0, 8, 0, 0, 0][..])
        );
        assert_eq!(
            c.on_frame(&resp(5, [0x60, 0x60, 0x60, 0, 0, 0, 0, 0])),
            Some(Ok(SdoDone::Downloaded))
        );
        let f = c.download(0x1017, 0, 100, 2, 0).unwrap();
        assert_eq!(f.bytes(), &[0x2B, 0x17, 0x10, 0, 100, 0, 0, 0]);
        // a response from another node is not ours
        assert_eq!(
            c.on_frame(&resp(4, [0x60, 0x17, 0x10, 0, 0, 0, 0, 0])),
            None
        );
        // a response for another object is an error
        assert!(matches!(
            c.on_frame(&resp(5, [0x60, 0x18, 0x10, 0, 0, 0, 0, 0])),
            Some(Err(SdoError::BadResponse {
                node: 5,
                index: 0x1017,
                ..
            }))
        ));
        let f = c.download(0x1600, 1, 0x6040_0010, 4, 0).unwrap();
        assert_eq!(f.bytes(), &[0x23, 0x00, 0x16, 1, 0x10, 0, 0x40, 0x60]);
    }

    #[test]
    fn sdo_abort_carries_code_and_meaning() {
        let mut c = SdoClient::new(1, 50 * MS);
        c.download(0x6060, 0, 8, 1, 0).unwrap();
        let r = c.on_frame(&sdo_abort(1, 0x6060, 0, 0x0609_0030)).unwrap();
        let e = r.unwrap_err();
        assert_eq!(
            e,
            SdoError::Abort {
                node: 1,
                index: 0x6060,
                sub: 0,
                code: 0x0609_0030
            }
        );
        assert_eq!(
            e.to_string(),
            "node 1: SDO 0x6060:00 aborted with 0x06090030 (invalid value for parameter (download only))"
        );
        assert_eq!(
            abort_meaning(0x0602_0000),
            "object does not exist in the object dictionary"
        );
        assert_eq!(abort_meaning(0x1234_5678), "unknown abort code");
    }

    #[test]
    fn sdo_upload_expedited_and_segmented_rejected() {
        let mut c = SdoClient::new(2, 50 * MS);
        let f = c.upload(0x6041, 0, 0).unwrap();
        assert_eq!(f.bytes(), &[0x40, 0x41, 0x60, 0, 0, 0, 0, 0]);
        assert_eq!(
            c.on_frame(&resp(2, [0x4B, 0x41, 0x60, 0, 0x37, 0x12, 0xAA, 0xAA])),
            Some(Ok(SdoDone::Uploaded {
                value: 0x1237,
                size: 2
            }))
        );
        c.upload(0x1008, 0, 0).unwrap();
        assert!(matches!(
            c.on_frame(&resp(2, [0x41, 0x08, 0x10, 0, 20, 0, 0, 0])),
            Some(Err(SdoError::BadResponse {
                reason: "segmented upload is not supported (expedited only)",
                ..
            }))
        ));
        c.upload(0x6064, 0, 0).unwrap();
        assert!(matches!(
            c.on_frame(&resp(2, [0x60, 0x64, 0x60, 0, 0, 0, 0, 0])),
            Some(Err(SdoError::BadResponse { .. }))
        ));
        assert!(c.on_frame(&CanFrame::std(0x582, &[0x60])).is_none());
    }

    #[test]
    fn sdo_timeout_and_busy() {
        let mut c = SdoClient::new(3, 20 * MS);
        c.download(0x6060, 0, 8, 1, 100 * MS).unwrap();
        assert!(matches!(
            c.upload(0x6041, 0, 100 * MS),
            Err(SdoError::Busy {
                node: 3,
                index: 0x6060,
                ..
            })
        ));
        assert_eq!(c.poll(119 * MS), None);
        let e = c.poll(120 * MS).unwrap();
        assert_eq!(
            e.to_string(),
            "node 3: SDO 0x6060:00 got no response within 20 ms"
        );
        assert!(c.is_idle());
        assert_eq!(c.poll(200 * MS), None);
    }

    #[test]
    fn classify_never_panics_on_arbitrary_frames() {
        for id in 0..0x800u32 {
            for len in 0..=8usize {
                let f = CanFrame::data_frame(id, false, &[0xFF; 8][..len]).unwrap();
                let _ = classify(&f);
            }
        }
    }
}
