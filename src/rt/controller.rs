//! The platform loop's per-cycle decision, as a pure state machine: time in, setpoints out.
//!
//! The loop never steps a leg. It starts from the drives' actual positions
//! ([`PlatformController::starting_at`]) and ramps to home within the velocity and
//! acceleration limits before the profile's t = 0. Each running cycle: evaluate m[t] → IK →
//! clamp and rate-limit (always over one period, the drives' interpolation period, so that
//! after skipped deadlines the legs catch up over several cycles). An IK error holds the
//! last valid setpoint and counts a fault; a fault that persists, a stop request or a
//! safety trip from a healthy source ramps the legs home in actuator space and stops once
//! they are there (position, not time). A second request or a drive-side trip quick-stops:
//! the setpoints are held while the sink sends quick stop for `stop_ramp_s`. The shell
//! (`periodic`) owns the clock.

use crate::kinematics::{Actuators, LEGS, Platform, Pose};
use crate::rt::limiter::ActuatorLimits;

use super::clock::{ns_to_s, s_to_ns};
use super::config::RtConfig;
use super::limiter::{ClampCounts, RateLimiter};

/// What the loop is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopState {
    /// Ramping from the drives' actual positions to home; the profile starts after it.
    RampingIn,
    /// Following the motion profile.
    Running,
    /// IK is failing: the last valid setpoint is held.
    Holding,
    /// Ramping to home; `Stopped` follows once home is reached.
    RampingHome(StopReason),
    /// Holding the last setpoints while the drives get quick stop; `Stopped` follows.
    QuickStopping(StopReason),
    /// At home after a ramp, or after a quick stop. Nothing more is sent.
    Stopped(StopReason),
}

impl LoopState {
    /// True while the sink must send quick stop.
    pub fn quick_stop(&self) -> bool {
        matches!(self, LoopState::QuickStopping(_))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGINT/SIGTERM or a caller's request: ramp home.
    Requested,
    /// A second request: quick stop, without the ramp.
    Immediate,
    /// IK failed for longer than the configured timeout: ramp home.
    PersistentIkFault,
    /// The safety latch was raised by a drive-side source (EMCY, lost heartbeat, bus-off,
    /// a CAN receive failure, the RT loop itself): quick stop.
    DriveFault,
    /// The safety latch was raised by a source whose failure leaves the drives healthy
    /// (estimator, release thread, dVRK link, camera): ramp home.
    SafetyFault,
}

impl StopReason {
    /// Whether this stop ramps home (else it quick-stops).
    pub fn ramps_home(self) -> bool {
        !matches!(self, StopReason::Immediate | StopReason::DriveFault)
    }
}

/// The stop requested from outside the loop (signals, the CLI), read by the loop each cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum StopLevel {
    /// Keep running.
    None,
    /// Ramp home over `stop_ramp_s`, then stop.
    RampHome,
    /// Quick-stop the drives now.
    QuickStop,
}

impl StopLevel {
    /// The level of `requests` stop requests, the count [`StopSignal`](super::periodic::StopSignal)
    /// keeps in its `AtomicU8`: 0 none, 1 ramp home, 2 or more quick stop (a second signal
    /// escalates).
    pub fn of_requests(requests: u8) -> StopLevel {
        match requests {
            0 => StopLevel::None,
            1 => StopLevel::RampHome,
            _ => StopLevel::QuickStop,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerTiming {
    pub period_s: f64,
    pub stop_ramp_s: f64,
    pub ik_fault_timeout_s: f64,
}

impl ControllerTiming {
    /// The `[rt]` stop ramp and IK-fault timeout at a loop period of `period_ns`.
    pub fn of(rt: &RtConfig, period_ns: u64) -> ControllerTiming {
        ControllerTiming {
            period_s: ns_to_s(period_ns),
            stop_ramp_s: rt.stop_ramp_s,
            ik_fault_timeout_s: rt.ik_fault_timeout_s,
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ControllerCounts {
    pub ik_faults: u64,
    pub clamps: ClampCounts,
}

/// A smootherstep ramp from `from` to home over `duration_s`, started at `start_s`.
#[derive(Debug, Clone, Copy)]
struct Ramp {
    from: Actuators,
    start_s: f64,
    duration_s: f64,
}

/// Why the drives' actual positions cannot be the start of a ramp.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StartError {
    #[error(
        "leg {leg}: actual position {value} is outside the actuator range [{lo}, {hi}]; refusing to move it"
    )]
    OutOfRange {
        leg: usize,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error("leg {leg}: actual position is not a number ({value})")]
    NotFinite { leg: usize, value: f64 },
}

pub struct PlatformController<M> {
    platform: Platform,
    motion: M,
    timing: ControllerTiming,
    home: Actuators,
    limiter: RateLimiter,
    limits: ActuatorLimits,
    state: LoopState,
    ramp: Option<Ramp>,
    quick_stop_since_s: f64,
    failing_since_s: Option<f64>,
    ik_faults: u64,
    /// Loop time of the profile's t = 0 (None while ramping in).
    profile_start_ns: Option<u64>,
}

/// 6t⁵ − 15t⁴ + 10t³: zero velocity and acceleration at both ends.
pub fn smootherstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * x * (x * (6.0 * x - 15.0) + 10.0)
}

/// Peak velocity of a smootherstep over distance d and time T: 15/8 · d/T.
pub const SMOOTHERSTEP_PEAK_VELOCITY: f64 = 1.875;
/// Peak acceleration of a smootherstep over d and T: 10/√3 · d/T².
pub const SMOOTHERSTEP_PEAK_ACCELERATION: f64 = 5.773_502_691_896_258;
/// Margin of the start ramp's duration over the shortest one within the limits.
const RAMP_IN_MARGIN: f64 = 1.25;

/// The shortest smootherstep over `distance` within `limits`.
pub fn smootherstep_duration(distance: f64, limits: &ActuatorLimits) -> f64 {
    let d = distance.abs();
    (SMOOTHERSTEP_PEAK_VELOCITY * d / limits.max_velocity_per_s)
        .max((SMOOTHERSTEP_PEAK_ACCELERATION * d / limits.max_acceleration_per_s2).sqrt())
}

impl<M: Fn(f64) -> Pose> PlatformController<M> {
    /// A controller at rest at home. `motion` maps seconds since the profile's start to a
    /// pose.
    pub fn new(
        platform: Platform,
        limits: ActuatorLimits,
        timing: ControllerTiming,
        motion: M,
    ) -> Result<PlatformController<M>, crate::kinematics::IkError> {
        let home = platform.inverse(&Pose::ZERO)?;
        let limiter = RateLimiter::new(platform.actuator.range(), limits, home);
        Ok(PlatformController {
            platform,
            motion,
            timing,
            home,
            limiter,
            limits,
            state: LoopState::Running,
            ramp: None,
            quick_stop_since_s: 0.0,
            failing_since_s: None,
            ik_faults: 0,
            profile_start_ns: Some(0),
        })
    }

    /// Starts from the drives' actual positions `actual` instead of home: the first
    /// cycles ramp to home (a smootherstep within the velocity and acceleration limits,
    /// with a margin), then the profile starts. A position outside the actuator range is
    /// refused: nothing would move that leg without a step.
    pub fn starting_at(mut self, actual: &Actuators) -> Result<PlatformController<M>, StartError> {
        let [lo, hi] = self.platform.actuator.range();
        for (leg, &value) in actual.iter().enumerate() {
            if !value.is_finite() {
                return Err(StartError::NotFinite { leg, value });
            }
            if !(lo..=hi).contains(&value) {
                return Err(StartError::OutOfRange { leg, value, lo, hi });
            }
        }
        self.limiter = RateLimiter::new([lo, hi], self.limits, *actual);
        if !self.at_home() {
            let longest = (0..LEGS)
                .map(|i| smootherstep_duration(self.home[i] - actual[i], &self.limits))
                .fold(0.0, f64::max);
            self.ramp = Some(Ramp {
                from: *actual,
                start_s: 0.0,
                duration_s: (RAMP_IN_MARGIN * longest).max(self.timing.period_s),
            });
            self.state = LoopState::RampingIn;
            self.profile_start_ns = None;
        }
        Ok(self)
    }

    pub fn state(&self) -> LoopState {
        self.state
    }

    pub fn counts(&self) -> ControllerCounts {
        ControllerCounts {
            ik_faults: self.ik_faults,
            clamps: self.limiter.counts,
        }
    }

    pub fn home(&self) -> &Actuators {
        &self.home
    }

    /// The last setpoints handed out.
    pub fn last(&self) -> &Actuators {
        self.limiter.last()
    }

    /// Loop time (ns since the loop's start) of the profile's t = 0: none while the legs
    /// still ramp in from where the drives were.
    pub fn profile_start_ns(&self) -> Option<u64> {
        self.profile_start_ns
    }

    /// Puts the loop into a ramp home or a quick stop, as `reason` asks.
    pub fn stop(&mut self, t_s: f64, reason: StopReason) {
        match (self.state, reason.ramps_home()) {
            (LoopState::Stopped(_) | LoopState::QuickStopping(_), _) => {}
            (_, false) => {
                self.quick_stop_since_s = t_s;
                self.state = LoopState::QuickStopping(reason);
            }
            (LoopState::RampingHome(_), true) => {}
            _ if self.at_home() => self.state = LoopState::Stopped(reason),
            _ => {
                self.ramp = Some(Ramp {
                    from: *self.limiter.last(),
                    start_s: t_s,
                    duration_s: self.timing.stop_ramp_s,
                });
                self.state = LoopState::RampingHome(reason);
            }
        }
    }

    /// Within a micrometre (or microradian) of home on every leg and slower than 0.1 mm/s
    /// (or 0.1 mrad/s): stopping there is no noticeable velocity step, so no ramp is needed.
    fn at_home(&self) -> bool {
        let near = self
            .limiter
            .last()
            .iter()
            .zip(&self.home)
            .all(|(q, h)| (q - h).abs() < 1e-6);
        near && self.limiter.velocity().iter().all(|v| v.abs() < 1e-4)
    }

    fn ramp_target(&self, t_s: f64) -> (Actuators, bool) {
        let ramp = self.ramp.unwrap_or(Ramp {
            from: *self.limiter.last(),
            start_s: t_s,
            duration_s: self.timing.stop_ramp_s,
        });
        let f = smootherstep((t_s - ramp.start_s) / ramp.duration_s);
        let target = std::array::from_fn(|i| ramp.from[i] + f * (self.home[i] - ramp.from[i]));
        (if f >= 1.0 { self.home } else { target }, f >= 1.0)
    }

    /// One cycle at `t_ns` (since the loop started) with the current stop request level.
    /// Returns the setpoints to send, or `None` once stopped.
    pub fn step(&mut self, t_ns: u64, stop: StopLevel) -> Option<Actuators> {
        let t_s = ns_to_s(t_ns);
        match stop {
            StopLevel::None => {}
            StopLevel::RampHome => self.stop(t_s, StopReason::Requested),
            StopLevel::QuickStop => self.stop(t_s, StopReason::Immediate),
        }
        let (target, ramp_done) = match self.state {
            LoopState::Stopped(_) => return None,
            LoopState::QuickStopping(reason) => {
                if t_s - self.quick_stop_since_s >= self.timing.stop_ramp_s {
                    self.state = LoopState::Stopped(reason);
                    return None;
                }
                // The drives decelerate on their own; the targets stay where they were.
                return Some(*self.limiter.last());
            }
            LoopState::RampingIn | LoopState::RampingHome(_) => self.ramp_target(t_s),
            LoopState::Running | LoopState::Holding => {
                let start_s = ns_to_s(self.profile_start_ns.unwrap_or(0));
                let q = match self.platform.inverse(&(self.motion)(t_s - start_s)) {
                    Ok(q) => {
                        self.state = LoopState::Running;
                        self.failing_since_s = None;
                        q
                    }
                    Err(_) => {
                        self.ik_faults += 1;
                        self.state = LoopState::Holding;
                        let since = *self.failing_since_s.get_or_insert(t_s);
                        if t_s - since >= self.timing.ik_fault_timeout_s {
                            self.stop(t_s, StopReason::PersistentIkFault);
                        }
                        *self.limiter.last()
                    }
                };
                (q, false)
            }
        };
        // Always one period: the drive interpolates each setpoint over one period, so after
        // skipped deadlines the legs catch up over several cycles within the limits.
        let out = self.limiter.apply(&target, self.timing.period_s);
        if ramp_done && self.at_home() {
            match self.state {
                LoopState::RampingIn => {
                    self.state = LoopState::Running;
                    let period_ns = s_to_ns(self.timing.period_s);
                    self.profile_start_ns = Some(t_ns + period_ns);
                }
                LoopState::RampingHome(reason) => self.state = LoopState::Stopped(reason),
                _ => {}
            }
        }
        Some(out)
    }
}
