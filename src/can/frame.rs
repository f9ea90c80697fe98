//! The classic CAN 2.0 frame used everywhere in `crate::can`: an 11- or 29-bit
//! identifier, up to 8 data bytes or a remote request with a DLC. It is `Copy`,
//! fixed-size and never allocates, so the RT thread can build frames freely, and it
//! implements the shared `embedded_can::Frame` trait so it converts to and from the
//! `socketcan` crate's frames without a home-made interface.

use embedded_can::{ExtendedId, Id, StandardId};
use thiserror::Error;

/// Why a frame could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum FrameError {
    #[error("CAN id 0x{id:X} does not fit an {} identifier", if *.extended { "29-bit extended" } else { "11-bit standard" })]
    IdOutOfRange { id: u32, extended: bool },
    #[error("CAN frame 0x{id:X}: {len} data bytes, a classic frame carries at most 8")]
    TooLong { id: u32, len: usize },
}

/// A classic CAN frame (data or remote).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: Id,
    rtr: bool,
    dlc: u8,
    data: [u8; 8],
}

impl Default for CanFrame {
    fn default() -> Self {
        Self::EMPTY
    }
}

impl CanFrame {
    /// A zero-length data frame with standard id 0 (an NMT frame slot); used to
    /// initialise fixed arrays of frames.
    pub const EMPTY: CanFrame = CanFrame {
        id: Id::Standard(StandardId::ZERO),
        rtr: false,
        dlc: 0,
        data: [0; 8],
    };

    /// Builds a data frame from a raw id; `extended` selects the 29-bit format.
    pub fn data_frame(id: u32, extended: bool, data: &[u8]) -> Result<Self, FrameError> {
        let id = make_id(id, extended)?;
        if data.len() > 8 {
            return Err(FrameError::TooLong {
                id: raw_id(id),
                len: data.len(),
            });
        }
        let mut buf = [0u8; 8];
        buf[..data.len()].copy_from_slice(data);
        Ok(Self {
            id,
            rtr: false,
            dlc: data.len() as u8,
            data: buf,
        })
    }

    /// Builds a remote (RTR) frame asking for `dlc` bytes.
    pub fn remote_frame(id: u32, extended: bool, dlc: usize) -> Result<Self, FrameError> {
        let id = make_id(id, extended)?;
        if dlc > 8 {
            return Err(FrameError::TooLong {
                id: raw_id(id),
                len: dlc,
            });
        }
        Ok(Self {
            id,
            rtr: true,
            dlc: dlc as u8,
            data: [0; 8],
        })
    }

    /// A standard-id data frame for protocol code whose ids are known to fit 11
    /// bits (CANopen COB-IDs are built as function code + node id ≤ 0x7FF). Ids above
    /// 0x7FF are masked to 11 bits; lengths above 8 are cut to 8. Never panics.
    pub fn std(id: u16, data: &[u8]) -> Self {
        let n = data.len().min(8);
        let mut buf = [0u8; 8];
        buf[..n].copy_from_slice(&data[..n]);
        Self {
            id: Id::Standard(StandardId::new(id & 0x7FF).unwrap_or(StandardId::ZERO)),
            rtr: false,
            dlc: n as u8,
            data: buf,
        }
    }

    /// The raw identifier value (11 or 29 bits).
    pub fn raw_id(&self) -> u32 {
        raw_id(self.id)
    }

    /// True for a 29-bit identifier.
    pub fn extended(&self) -> bool {
        matches!(self.id, Id::Extended(_))
    }

    /// True for a remote-transmission-request frame.
    pub fn rtr(&self) -> bool {
        self.rtr
    }

    /// Data bytes (empty for RTR frames).
    pub fn bytes(&self) -> &[u8] {
        if self.rtr {
            &[]
        } else {
            &self.data[..self.dlc as usize]
        }
    }

    /// Data length code (for RTR frames, the requested length).
    pub fn len(&self) -> usize {
        self.dlc as usize
    }

    /// True when the frame carries no data bytes.
    pub fn is_empty(&self) -> bool {
        self.dlc == 0
    }
}

fn make_id(id: u32, extended: bool) -> Result<Id, FrameError> {
    let made = if extended {
        ExtendedId::new(id).map(Id::Extended)
    } else {
        u16::try_from(id)
            .ok()
            .and_then(StandardId::new)
            .map(Id::Standard)
    };
    made.ok_or(FrameError::IdOutOfRange { id, extended })
}

fn raw_id(id: Id) -> u32 {
    match id {
        Id::Standard(s) => u32::from(s.as_raw()),
        Id::Extended(e) => e.as_raw(),
    }
}

impl embedded_can::Frame for CanFrame {
    fn new(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
        let id = id.into();
        Self::data_frame(raw_id(id), matches!(id, Id::Extended(_)), data).ok()
    }

    fn new_remote(id: impl Into<Id>, dlc: usize) -> Option<Self> {
        let id = id.into();
        Self::remote_frame(raw_id(id), matches!(id, Id::Extended(_)), dlc).ok()
    }

    fn is_extended(&self) -> bool {
        self.extended()
    }

    fn is_remote_frame(&self) -> bool {
        self.rtr
    }

    fn id(&self) -> Id {
        self.id
    }

    fn dlc(&self) -> usize {
        self.dlc as usize
    }

    fn data(&self) -> &[u8] {
        self.bytes()
    }
}

/// Converts any `embedded_can::Frame` (e.g. a `socketcan::CanFrame`) into ours.
pub fn from_embedded<F: embedded_can::Frame>(f: &F) -> Option<CanFrame> {
    if f.is_remote_frame() {
        <CanFrame as embedded_can::Frame>::new_remote(f.id(), f.dlc())
    } else {
        <CanFrame as embedded_can::Frame>::new(f.id(), f.data())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_can::Frame as _;

    #[test]
    fn builds_standard_extended_and_remote_frames() {
        let f = CanFrame::data_frame(0x181, false, &[1, 2, 3]).unwrap();
        assert_eq!(
            (f.raw_id(), f.extended(), f.rtr(), f.bytes()),
            (0x181, false, false, &[1u8, 2, 3][..])
        );
        let e = CanFrame::data_frame(0x1234_5678, true, &[]).unwrap();
        assert!(e.is_extended() && e.is_empty());
        let r = CanFrame::remote_frame(0x701, false, 1).unwrap();
        assert!(r.is_remote_frame());
        assert_eq!((r.dlc(), r.data().len()), (1, 0));
    }

    #[test]
    fn rejects_bad_ids_and_lengths_without_panicking() {
        assert_eq!(
            CanFrame::data_frame(0x800, false, &[]),
            Err(FrameError::IdOutOfRange {
                id: 0x800,
                extended: false
            })
        );
        assert!(CanFrame::data_frame(0x2000_0000, true, &[]).is_err());
        assert_eq!(
            CanFrame::data_frame(1, false, &[0; 9]),
            Err(FrameError::TooLong { id: 1, len: 9 })
        );
        assert!(CanFrame::remote_frame(1, false, 9).is_err());
        assert_eq!(CanFrame::std(0xFFFF, &[0; 12]).len(), 8);
    }

    #[test]
    fn round_trips_through_socketcan_frames() {
        let ours = CanFrame::data_frame(0x1ABC_DEF0, true, &[9, 8, 7]).unwrap();
        let theirs = socketcan::CanFrame::new(ours.id(), ours.data()).unwrap();
        assert_eq!(from_embedded(&theirs), Some(ours));
        let rtr = CanFrame::remote_frame(0x123, false, 4).unwrap();
        let theirs = socketcan::CanFrame::new_remote(rtr.id(), 4).unwrap();
        assert_eq!(from_embedded(&theirs), Some(rtr));
    }
}
