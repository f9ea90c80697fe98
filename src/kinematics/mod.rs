//! Stewart-platform kinematics: pure functions over a validated [`Platform`].
//!
//! Owns the pose convention, inverse kinematics for prismatic and rotary legs, forward
//! kinematics by Newton–Raphson (also along a trajectory, [`FkTrack`]), velocity IK and the workspace. Nothing here allocates,
//! reads a clock or does I/O, so the RT thread can call it every cycle.

mod fastmath;
mod fk;
pub(crate) mod geometry;
mod ik;
mod jacobian;
mod pose;
mod track;
mod workspace;

pub use fk::{FkError, FkParams};
pub use geometry::{Actuator, Horns, Platform};
pub use ik::IkError;
pub use pose::{AXIS_NAMES, Pose, Twist};
pub use track::FkTrack;
pub use workspace::{AxisRange, Workspace};

/// One value per leg: metres for prismatic legs, radians for rotary horns.
pub type Actuators = [f64; 6];

/// Number of legs of a Stewart platform.
pub const LEGS: usize = 6;
