//! CAN for the platform drives: frame type, backends (SocketCAN, slcan, sim), the
//! CANopen CiA 301/402 codecs and the `canopen-csp` master, the `raw` profile, candump
//! logs and the bus-load check. Codecs, state machines, the sim drive and the bus-load
//! computation are pure and take time as a parameter; threads and fds are thin shells
//! in the backends. This module refers to nothing else in the crate.
//!
//! RT thread: `CycleEncoder::encode_cycle` + `CspCycle::send` / `cycle::send_cycle`
//! (`CanTx::try_send`). Off-RT: `master::boot`, `master::Monitor`, `CanRx::recv`.

pub mod bus;
pub mod busload;
pub mod candump;
pub mod canopen;
pub mod cia402;
pub mod config;
pub mod cycle;
pub mod frame;
pub mod link;
pub mod master;
pub mod raw;
pub mod sim;
pub mod sim_drive;
pub mod slcan;
pub mod socketcan;

pub use bus::{Bus, BusEvent, BusStats, CanRx, CanTx, OpenError, TxError};
pub use config::{Backend, CanConfig};
pub use cycle::{CycleEncoder, CycleError, CycleFrames};
pub use frame::CanFrame;
pub use master::{Booted, CspCycle, FaultFlag, FaultKind, FaultReport, Monitor};
