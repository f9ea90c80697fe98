//! The `[rt]` section: control rate, CPU, priority and the safe-stop timings.

use serde::Deserialize;

use super::clock::hz_to_period_ns;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtConfig {
    /// Control rate of the platform loop.
    pub rate_hz: f64,
    /// SCHED_FIFO priority (1–99).
    pub priority: i32,
    /// CPU the RT thread is pinned to; none leaves it free.
    pub cpu: Option<usize>,
    /// Time to ramp from the current setpoint to home on a stop request.
    pub stop_ramp_s: f64,
    /// How long IK may keep failing (holding the last setpoint) before ramping home.
    pub ik_fault_timeout_s: f64,
    /// Refuse to start without SCHED_FIFO and mlockall.
    pub require_rt: bool,
}

impl Default for RtConfig {
    fn default() -> Self {
        RtConfig {
            rate_hz: 1000.0,
            priority: 80,
            cpu: None,
            stop_ramp_s: 2.0,
            ik_fault_timeout_s: 0.05,
            require_rt: false,
        }
    }
}

impl RtConfig {
    pub fn period_ns(&self) -> u64 {
        hz_to_period_ns(self.rate_hz)
    }

    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |k: &str, r: String| Err((k.to_string(), r));
        if !(self.rate_hz.is_finite() && (1.0..=20_000.0).contains(&self.rate_hz)) {
            return bad(
                "rate_hz",
                format!("must be in [1, 20000] Hz, got {}", self.rate_hz),
            );
        }
        if !(1..=99).contains(&self.priority) {
            return bad(
                "priority",
                format!(
                    "must be a SCHED_FIFO priority in [1, 99], got {}",
                    self.priority
                ),
            );
        }
        if let Some(cpu) = self.cpu {
            let online = std::thread::available_parallelism().map_or(1, |n| n.get());
            if cpu >= online {
                return bad(
                    "cpu",
                    format!("CPU {cpu} does not exist (this machine has {online})"),
                );
            }
        }
        for (key, v) in [
            ("stop_ramp_s", self.stop_ramp_s),
            ("ik_fault_timeout_s", self.ik_fault_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(key, format!("must be greater than 0 s, got {v}"));
            }
        }
        Ok(())
    }

    /// `stop_ramp_s` against the limits: a ramp home from anywhere in the actuator range
    /// (the far end from home) stays within the velocity and acceleration limits. Home is
    /// `platform`'s IK of the zero pose (a failing IK is reported by the platform check).
    pub fn validate_against(
        &self,
        platform: &crate::kinematics::Platform,
        limits: &crate::rt::limiter::ActuatorLimits,
    ) -> Result<(), (String, String)> {
        let Ok(home) = platform.inverse(&crate::kinematics::Pose::ZERO) else {
            return Ok(());
        };
        let [lo, hi] = platform.actuator.range();
        let far = home
            .iter()
            .map(|h| (hi - h).max(h - lo))
            .fold(0.0, f64::max);
        let needed = super::controller::smootherstep_duration(far, limits);
        if self.stop_ramp_s < needed {
            return Err((
                "stop_ramp_s".into(),
                format!(
                    "{} s is too short: a ramp home from the far end of the actuator range ({far:.4} from home) needs at least {needed:.3} s within the limits' velocity and acceleration",
                    self.stop_ramp_s
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::config::FirmwareConfig;

    const DEFAULT: &str = include_str!("../../firmware_cfg/default.toml");

    #[test]
    fn a_stop_ramp_too_short_for_the_limits_is_refused() {
        let short = DEFAULT.replace("stop_ramp_s = 2.0", "stop_ramp_s = 0.3");
        let e = FirmwareConfig::parse("short.toml", &short)
            .expect_err("0.3 s cannot cover 1.58 rad at 6 rad/s")
            .to_string();
        assert!(
            e.contains("rt.stop_ramp_s: 0.3 s is too short")
                && e.contains("needs at least 0.495 s"),
            "{e}"
        );
        let enough = DEFAULT.replace("stop_ramp_s = 2.0", "stop_ramp_s = 0.5");
        assert!(FirmwareConfig::parse("enough.toml", &enough).is_ok());
    }
}
