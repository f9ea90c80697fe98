//! The measurement harnesses behind `intersync bench`: the parts run for real (threads,
//! CLOCK_MONOTONIC, sockets) against in-process stand-ins for their peers, each returning a
//! report the command prints.
//!
//! Owns: the release-lateness bench ([`lateness`]: the release thread against a loopback
//! arm) and the estimator's end-to-end latency on loopback ([`loopback`]: UDP datagrams
//! through ingest, ring, estimator thread and published snapshot), and the recorded traces
//! the estimator is replayed on ([`traces`]). A harness joins several
//! modules (sync and tasks, vision and estimator), so it lives here rather than inside one of
//! them: nothing but the CLI imports this module. May not touch the parts' internals; it uses
//! their public interfaces as the real program does.

pub mod lateness;
pub mod loopback;
pub mod traces;
