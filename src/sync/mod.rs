//! Synchronising the arm with the rhythmic motion: the paper's three modes (none, full,
//! intermittent), the release scheduler, its execution-time model, and the real-time release
//! thread.
//!
//! Owns: the `[sync]` configuration ([`config`]), the arm command port the scheduler drives
//! ([`arm`]), what it reads from an estimate ([`forecast`]), the execution-time model `L̂`
//! ([`latency`]), full mode's servo delay learned from the measured pose ([`servo_delay`]),
//! the pure decision core ([`scheduler`]) and the thread shell ([`thread`]) (its lateness
//! bench is [`crate::bench::lateness`]). May not touch: the CRTK link itself (it sits behind
//! [`ArmPort`]), the estimator's internals (it reads `Estimate` snapshots), the platform loop.

pub mod arm;
pub mod config;
pub mod forecast;
pub mod latency;
pub mod scheduler;
pub mod servo_delay;
pub mod step;
pub mod thread;

pub use arm::{ArmCommand, ArmPort, ArmSendError, Completion};
pub use config::{ExtremaUsed, LatencyConfig, Mode, ServoDelayConfig, SyncConfig, TargetReference};
pub use forecast::{MotionForecast, SineForecast, TissueMotion};
pub use latency::LatencyModel;
pub use scheduler::{
    Decision, DeferReason, GoalRefusal, LoadError, Scheduler, SyncConfigError, SyncCounters,
    SyncEvent,
};
pub use servo_delay::{MeasuredPose, ServoDelay, ServoDelaySummary};
pub use step::Step;
pub use thread::{Inbox, LatenessSummary, ReleaseInputs, ReleaseLoop, ReleaseReport};
