//! The closed loop on simulated time, as `sim::experiments` calls it: the simulated runtime
//! of the one assembly (`session::simulated`), and the result types it reports.

pub use crate::session::outcome::TrialResult;
pub use crate::session::simulated::{SimError, TrialSpec, run_trial, run_trial_recorded};
pub use crate::session::task::{Cut, Grasp, Stopped, Task};
