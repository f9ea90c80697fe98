//! intersync: a real-time controller that drives a Stewart platform through rhythmic body
//! motion and releases dVRK arm motions at the motion's predicted extrema.
//!
//! The library is a functional core (kinematics, config) wrapped by a thin shell (the CLI);
//! see ARCHITECTURE in the README for the module map.

pub mod bench;
pub mod can;
pub mod cli;
pub mod config;
pub mod counters;
pub mod dvrk;
pub mod estimator;
pub mod experiments;
pub mod kinematics;
pub mod motion;
pub mod peer;
pub mod record;
pub mod rt;
pub mod safety;
pub mod seqlock;
pub mod session;
pub mod sim;
pub mod sync;
pub mod table;
pub mod tasks;
pub mod validate;
pub mod vision;
