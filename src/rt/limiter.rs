//! Safety limits on actuator setpoints: clamp to the actuator range, then limit each leg's
//! velocity and acceleration. Every intervention is counted; none is silent.

use crate::config::ActuatorLimits;
use crate::kinematics::{Actuators, LEGS};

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
    dt_s: f64,
    last: Actuators,
    velocity: Actuators,
    pub counts: ClampCounts,
}

impl RateLimiter {
    /// A limiter at rest at `start`, stepping every `dt_s` seconds.
    pub fn new(
        range: [f64; 2],
        limits: ActuatorLimits,
        dt_s: f64,
        start: Actuators,
    ) -> RateLimiter {
        RateLimiter {
            range,
            limits,
            dt_s,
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

    /// The setpoint to send this cycle for the wanted `target`. A target within the limits
    /// passes through untouched; otherwise the leg moves towards it as fast as the limits
    /// allow while still being able to brake at the target, so it arrives without ringing.
    pub fn apply(&mut self, target: &Actuators) -> Actuators {
        let [lo, hi] = self.range;
        let (v_max, a_max, dt) = (
            self.limits.max_velocity_per_s,
            self.limits.max_acceleration_per_s2,
            self.dt_s,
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
        let mut r = RateLimiter::new([-1.0, 1.0], LIMITS, 0.001, [0.0; LEGS]);
        let out = r.apply(&[0.00005; LEGS]);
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
            0.001,
            [0.99; LEGS],
        );
        let out = r.apply(&[1.5, 0.99, 0.99, 0.99, 0.99, 0.99]);
        assert_eq!(out[0], 1.0);
        assert_eq!(r.counts.position, 1);
    }

    #[test]
    fn a_step_becomes_an_acceleration_then_velocity_limited_ramp() {
        let dt = 0.001;
        let mut r = RateLimiter::new([-1.0, 1.0], LIMITS, dt, [0.0; LEGS]);
        let mut previous = 0.0;
        let mut previous_v = 0.0;
        for cycle in 0..2000 {
            let q = r.apply(&[0.5; LEGS])[0];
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
