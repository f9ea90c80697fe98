//! The real-time platform loop: clock, RT thread setup, the periodic loop, its safety
//! state machine, and latency statistics.
//!
//! The per-cycle core (`controller`, `limiter`) is pure and takes time as a parameter; the
//! shell (`periodic`, `runner`, `setup`, `signals`, `monitor`) owns the thread and the
//! clock. Only `periodic` runs on the RT thread; it must not allocate, lock, print or block.

pub mod clock;
pub mod config;
pub mod controller;
pub mod limiter;
pub mod monitor;
pub mod periodic;
pub mod runner;
pub mod setup;
pub mod signals;
pub mod sink;
pub mod stats;
