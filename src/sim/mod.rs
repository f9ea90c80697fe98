//! Simulated parts that stand in for hardware on the embedded default: the stereo camera
//! that watches the platform marker, and the platform whose pose it sees (`platform`: the
//! commanded motion through the real controller, CANopen master and simulated drives, on
//! simulated time). (The simulated CAN drives live in `can::sim_drive`, the
//! simulated arm in `dvrk`.) Each is a pure, time-parameterised model with a thin thread
//! around it, speaking the same protocol as the real part.

pub mod camera;
pub mod experiments_config;
pub mod grasp;
pub mod platform;
pub mod settings;
