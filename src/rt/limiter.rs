//! Safety limits on actuator setpoints: clamp to the actuator range, then limit each leg's
//! velocity and acceleration. Every intervention is counted; none is silent.

use crate::kinematics::{Actuators, LEGS};

/// Per-leg limits in actuator units: m/s and m/s² for prismatic legs, rad/s and rad/s² for
/// rotary horns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorLimits {
    pub max_velocity_per_s: f64,
    pub max_acceleration_per_s2: f64,
}

/// How often each limit acted (one count per leg per cycle).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ClampCounts {
    pub position: u64,
    pub velocity: u64,
    pub acceleration: u64,
}

impl ClampCounts {
    pub fn total(&self) -> u64 {
        self.position + self.velocity + self.acceleration
    }
}

/// Per-leg limiter state: the last setpoint sent and its velocity.
#[derive(Debug, Clone)]
pub struct RateLimiter {
    range: [f64; 2],
    limits: ActuatorLimits,
    last: Actuators,
    velocity: Actuators,
    pub counts: ClampCounts,
}

impl RateLimiter {
    /// A limiter at rest at `start`.
    pub fn new(range: [f64; 2], limits: ActuatorLimits, start: Actuators) -> RateLimiter {
        RateLimiter {
            range,
            limits,
            last: start,
            velocity: [0.0; LEGS],
            counts: ClampCounts::default(),
        }
    }

    /// The last setpoint passed on.
    pub fn last(&self) -> &Actuators {
        &self.last
    }

    /// The velocity of the last setpoint, per leg.
    pub fn velocity(&self) -> &Actuators {
        &self.velocity
    }

    /// The setpoint to send this cycle for the wanted `target`, `dt_s` after the last one
    /// (the controller passes the drives' interpolation period, also after skipped
    /// deadlines: the drive moves to each target over one period). A target within the
    /// limits passes through untouched; otherwise the leg moves towards it as fast as the
    /// limits allow while still being able to brake at the target, so it arrives without
    /// ringing.
    pub fn apply(&mut self, target: &Actuators, dt_s: f64) -> Actuators {
        let [lo, hi] = self.range;
        let (v_max, a_max, dt) = (
            self.limits.max_velocity_per_s,
            self.limits.max_acceleration_per_s2,
            dt_s,
        );
        let dv_max = a_max * dt;
        for (i, &wanted_q) in target.iter().enumerate() {
            let mut q = wanted_q;
            if q < lo || q > hi {
                q = q.clamp(lo, hi);
                self.counts.position += 1;
            }
            let error = q - self.last[i];
            let wanted = error / dt;
            let v = if wanted.abs() <= v_max && (wanted - self.velocity[i]).abs() <= dv_max {
                wanted
            } else {
                let braking = (2.0 * a_max * error.abs()).sqrt();
                if wanted.abs() > v_max {
                    self.counts.velocity += 1;
                } else {
                    self.counts.acceleration += 1;
                }
                let cruise = error.signum() * v_max.min(braking).min(wanted.abs());
                cruise.clamp(self.velocity[i] - dv_max, self.velocity[i] + dv_max)
            };
            self.velocity[i] = v;
            self.last[i] = (self.last[i] + v * dt).clamp(lo, hi);
        }
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: ActuatorLimits = ActuatorLimits {
        max_velocity_per_s: 1.0,
        max_acceleration_per_s2: 100.0,
    };

    #[test]
    fn within_limits_passes_through_untouched() {
        let mut r = RateLimiter::new([-1.0, 1.0], LIMITS, [0.0; LEGS]);
        let out = r.apply(&[0.00005; LEGS], 0.001);
        assert_eq!(out, [0.00005; LEGS]);
        assert_eq!(r.counts.total(), 0);
    }

    #[test]
    fn position_is_clamped_to_the_range_and_counted() {
        let mut r = RateLimiter::new(
            [-1.0, 1.0],
            ActuatorLimits {
                max_velocity_per_s: 1e9,
                max_acceleration_per_s2: 1e12,
            },
            [0.99; LEGS],
        );
        let out = r.apply(&[1.5, 0.99, 0.99, 0.99, 0.99, 0.99], 0.001);
        assert_eq!(out[0], 1.0);
        assert_eq!(r.counts.position, 1);
    }

    #[test]
    fn a_step_becomes_an_acceleration_then_velocity_limited_ramp() {
        let dt = 0.001;
        let mut r = RateLimiter::new([-1.0, 1.0], LIMITS, [0.0; LEGS]);
        let mut previous = 0.0;
        let mut previous_v = 0.0;
        for cycle in 0..2000 {
            let q = r.apply(&[0.5; LEGS], dt)[0];
            let v = (q - previous) / dt;
            assert!(v.abs() <= 1.0 + 1e-9, "cycle {cycle}: v = {v}");
            assert!(
                (v - previous_v).abs() <= 100.0 * dt + 1e-9,
                "cycle {cycle}: acceleration"
            );
            previous = q;
            previous_v = v;
        }
        // 0.5 rad at 1 rad/s with 10 ms to accelerate and to brake: there by 0.52 s, no ringing.
        assert!((previous - 0.5).abs() < 1e-12, "{previous}");
        assert!(r.counts.velocity > 400 * LEGS as u64);
        assert!(r.counts.acceleration >= 9 * LEGS as u64);
    }
}

#[cfg(test)]
mod skipped_deadlines {
    use super::*;

    #[test]
    fn a_gap_of_two_periods_allows_twice_the_step() {
        let limits = ActuatorLimits {
            max_velocity_per_s: 1.0,
            max_acceleration_per_s2: 1e9,
        };
        let mut r = RateLimiter::new([-1.0, 1.0], limits, [0.0; LEGS]);
        // 1.5 mm at 1 m/s: too far for one 1 ms period, fine for a 2 ms gap.
        assert_eq!(r.apply(&[0.0015; LEGS], 0.001)[0], 0.001);
        assert_eq!(r.counts.velocity, LEGS as u64);
        let mut r = RateLimiter::new([-1.0, 1.0], limits, [0.0; LEGS]);
        assert_eq!(r.apply(&[0.0015; LEGS], 0.002)[0], 0.0015);
        assert_eq!(r.counts.total(), 0);
    }
}
