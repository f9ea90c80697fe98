//! The one assembly of a trial and its two runtimes: the platform, the camera, the
//! estimator, the release scheduler, the arm, the task and its scoring, joined once.
//!
//! `component` is the one life cycle (start, process at the times asked for, stop) and the
//! one scheduler both runtimes run a trial's list with; `assembly` which parts, in which
//! order, and the parts both runtimes share (the time limit, the release loop).
//! `supervisor` is the trial's decisions (events → task, contacts → scores, why it stops),
//! pure and on the runtime's time; `outcome` what a trial reports (`sim`'s and `run`'s
//! formats from one [`outcome::Outcome`]). `realtime` makes the parts adapters over threads
//! and sockets and schedules them on the monotonic clock (`intersync run`, with the platform
//! loop of `platform`, which `intersync platform` also runs on its own), `simulated` makes
//! them simulated peers and schedules them on a simulated clock (`sim`); `show` is where they
//! put their lines (the shell's console), `error` why a session could not run. `adapters`
//! turns the arm client and the estimator's snapshots into the release loop's port and
//! inboxes (non-blocking, allocation-free); `measured` is the platform's measured pose (FK of
//! the drives' feedback); `scoring` where a point of the moving tissue is and how far the tip
//! was from the line; `task` the tasks' steps and scores.

pub mod adapters;
pub mod assembly;
pub mod component;
pub mod error;
pub mod measured;
pub mod outcome;
pub mod platform;
pub mod realtime;
pub mod scoring;
pub mod show;
pub mod simulated;
pub mod supervisor;
pub mod task;

pub use outcome::TrialResult;
pub use simulated::{SimError, TrialSpec, run_trial, run_trial_recorded};
pub use task::{Cut, Grasp, Stopped, Task};
