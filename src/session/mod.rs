//! The main job's glue: what connects the estimator, the release scheduler and the dVRK
//! link into one trial, and how a trial is scored against the platform's pose.
//!
//! `adapters` turns the arm client and the estimator's snapshots into the release loop's
//! port and inboxes (all non-blocking, allocation-free). `measured` is the platform's
//! measured pose (FK of the drives' published feedback) at the instant of a cut. `scoring`
//! is pure: where a point of the moving tissue is at a pose, and how far the scissor tip
//! was from the cut line.

pub mod adapters;
pub mod measured;
pub mod scoring;
pub mod task;
