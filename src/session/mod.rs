//! The main job's glue: what connects the estimator, the release scheduler and the dVRK
//! link into one cutting trial, and how a trial is scored against the simulated truth.
//!
//! `adapters` turns the arm client and the estimator's snapshots into the release loop's
//! port and inboxes (all non-blocking, allocation-free). `scoring` is pure: where a point of
//! the moving tissue is at a time, and how far the scissor tip was from the cut line.

pub mod adapters;
pub mod scoring;
