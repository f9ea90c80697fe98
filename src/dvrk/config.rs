//! The `[dvrk]` configuration section: whether the arm is simulated or real (`backend`),
//! where the streamer and the controller talk, the command and link timeouts; and the
//! simulated arm's model ([`SimArmConfig`], the simulator's `[arm]`, not a firmware key).
//!
//! Owns the keys, their defaults and their validation (key path relative to the section and
//! the reason). Addresses are parsed here once so the shells can rely on them.

use super::codec::{MAX_ARM_NAME, StateEncoding};
use crate::peer::PeerBackend;
use crate::validate::positive_up_to;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;

/// dVRK link configuration. Every key has a default; unknown keys are an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DvrkConfig {
    /// `sim`: the simulated arm stands in for the dVRK (the embedded default; its model is
    /// the simulator's `[arm]`); `udp`: the real arm through its streamer.
    pub backend: PeerBackend,
    /// Arm name as the dVRK console knows it (the simulated arm reports it as `MovingFrame`).
    pub arm: String,
    /// UDP address the client binds, `host:port`: the streamer configuration's `ip`/`port`.
    /// The client receives and sends on this one socket (the streamer replies to whoever
    /// sent it a datagram last).
    pub listen: String,
    /// The streamer's address. Only datagrams from it are accepted and commands go only to
    /// it. Port 0 (the default): pin the port of the first well-formed datagram from this IP
    /// (the real streamer sends from an ephemeral port); anything from another port is then
    /// counted and dropped. With `backend = "sim"` the port must be 0 (the simulated arm,
    /// like the streamer, sends from an ephemeral port on this IP).
    pub streamer: String,
    /// A move completes only with the measured position this close to its goal, m.
    pub goal_tolerance_m: f64,
    /// A jaw move completes only with the measured jaw this close to its goal, rad (loose:
    /// a jaw closing on tissue stops short of its goal).
    pub jaw_goal_tolerance_rad: f64,
    /// A `measured_cp` farther than this from the arm's base origin is a link fault, m.
    pub pose_bound_m: f64,
    /// A `measured_cp` that moved faster than this since the previous one (plus
    /// `pose_jump_slack_m`) is a link fault, m/s.
    pub max_pose_speed_m_per_s: f64,
    /// Allowance for arrival jitter in the jump check, m.
    pub pose_jump_slack_m: f64,
    /// A tracked command not complete this long after it was sent fails with a timeout.
    pub command_timeout_s: f64,
    /// No datagram from the streamer for this long: the link is down.
    pub link_timeout_s: f64,
    /// Receive-thread wake-up period when nothing arrives (stop flag, timeouts).
    pub poll_interval_ms: u64,
    /// Capacity of the SPSC ring of completions between the receive and release threads.
    pub completion_capacity: usize,
}

impl Default for DvrkConfig {
    fn default() -> Self {
        DvrkConfig {
            backend: PeerBackend::Sim,
            arm: "PSM1".to_string(),
            listen: "127.0.0.1:48060".to_string(),
            streamer: "127.0.0.1:0".to_string(),
            goal_tolerance_m: 0.005,
            jaw_goal_tolerance_rad: 0.1,
            pose_bound_m: 0.5,
            max_pose_speed_m_per_s: 2.0,
            pose_jump_slack_m: 0.01,
            command_timeout_s: 10.0,
            link_timeout_s: 0.5,
            poll_interval_ms: 5,
            completion_capacity: 64,
        }
    }
}

/// What the simulated arm does at the start or after `fault_after_s`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SimFault {
    /// Normal operation (also: recover from any fault when injected).
    None,
    /// Go to the FAULT state.
    Fault,
    /// Lose homing (IsHomed false).
    Unhome,
    /// Power off (DISABLED).
    Disable,
    /// Stop answering: send nothing and ignore commands.
    Silence,
}

/// `[arm.servo_change]`: from `after_s` after the arm starts, `servo_cp` set-points
/// take effect after `latency` (unset: unchanged), and with `follows = false` the arm accepts
/// them (a running trajectory still stops) but stays where it is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoChange {
    pub after_s: f64,
    #[serde(default)]
    pub latency: Option<LatencyConfig>,
    #[serde(default = "follows")]
    pub follows: bool,
}

fn follows() -> bool {
    true
}

/// Distribution of the delay between a move command's arrival and the start of its motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "distribution", rename_all = "snake_case", deny_unknown_fields)]
pub enum LatencyConfig {
    Fixed {
        latency_s: f64,
    },
    Uniform {
        min_s: f64,
        max_s: f64,
    },
    /// exp(N(ln median, sigma²)), clipped at `max_s`.
    Lognormal {
        median_s: f64,
        sigma: f64,
        max_s: f64,
    },
}

impl LatencyConfig {
    /// Check the parameters; (key relative to `latency`, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let in_range = |key: &str, v: f64, hi: f64| {
            if (0.0..=hi).contains(&v) {
                Ok(())
            } else {
                Err((key.to_string(), format!("{v} is outside [0, {hi}]")))
            }
        };
        match *self {
            LatencyConfig::Fixed { latency_s } => in_range("latency_s", latency_s, 60.0),
            LatencyConfig::Uniform { min_s, max_s } => {
                in_range("min_s", min_s, 60.0)?;
                in_range("max_s", max_s, 60.0)?;
                if max_s < min_s {
                    return Err(("max_s".into(), format!("{max_s} is below min_s {min_s}")));
                }
                Ok(())
            }
            LatencyConfig::Lognormal {
                median_s,
                sigma,
                max_s,
            } => {
                in_range("max_s", max_s, 60.0)?;
                if !(median_s > 0.0 && median_s <= max_s) {
                    return Err((
                        "median_s".into(),
                        format!("{median_s} must be in (0, max_s = {max_s}]"),
                    ));
                }
                in_range("sigma", sigma, 5.0)
            }
        }
    }
}

/// The simulated arm (the simulator's `[arm]`): a PSM (yaw, pitch, insertion about the remote centre of motion, a wrist
/// and a jaw) on joint-space trapezoidal trajectories, behind the streamer protocol. The motion
/// limits default to the real PSM's trajectory limits (`mtsIntuitiveResearchKitPSM.cpp`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimArmConfig {
    /// Seed of the latency draws.
    pub seed: u64,
    /// Periodic `measured_cp`, `operating_state`, `jaw/measured_js` rate (the streamer's
    /// `Period` is 1 / rate).
    pub rate_hz: f64,
    /// Joints 1–2 (yaw, pitch about the remote centre): the PSM's 90°/s and 90°/s².
    pub joint_max_velocity_rad_per_s: f64,
    pub joint_max_acceleration_rad_per_s2: f64,
    /// Joint 3 (insertion): 0.2 m/s and 0.2 m/s².
    pub insertion_max_velocity_m_per_s: f64,
    pub insertion_max_acceleration_m_per_s2: f64,
    /// The wrist's rotation (joints 4–6): 3×360°/s and 2×360°/s².
    pub max_angular_velocity_rad_per_s: f64,
    pub max_angular_acceleration_rad_per_s2: f64,
    /// The jaw: 3×360°/s and 2×360°/s² (closing from 0.6 rad takes 0.44 s).
    pub jaw_max_velocity_rad_per_s: f64,
    pub jaw_max_acceleration_rad_per_s2: f64,
    /// Range of yaw and pitch, ± rad (the PSM's 91° and 53°). A goal outside has no
    /// inverse-kinematics solution.
    pub yaw_limit_rad: f64,
    pub pitch_limit_rad: f64,
    /// Insertion range, m: shallower goals are clamped to the lower end (the real inverse
    /// kinematics keeps 40 mm from the remote centre), deeper ones have no solution.
    pub insertion_limit_m: [f64; 2],
    /// First-order lag of `servo_cp` tracking.
    pub servo_time_constant_s: f64,
    /// Pose at start (identity rotation), m.
    pub initial_translation_m: [f64; 3],
    pub initial_jaw_rad: f64,
    /// Delay before `move_cp` / `jaw/move_jp` start moving. The default, uniform over
    /// [0.05, 0.626] s, spreads execution times over 0.576 s, the variation the paper reports.
    pub latency: LatencyConfig,
    /// Delay before a `jaw/move_jp` starts: the jaw is driven locally by the arm's
    /// controller, so it is short (default uniform over [0.02, 0.06] s).
    pub jaw_latency: LatencyConfig,
    /// Delay before a `servo_cp` correction takes effect. Corrections take effect in the order
    /// they were sent (a later one never overtakes an earlier one). The default is `latency`'s:
    /// the paper streamed its tracking corrections through the same command path.
    pub servo_latency: LatencyConfig,
    /// A change of the `servo_cp` path injected mid-run (none by default): a new latency,
    /// or an arm that no longer follows its set-points.
    pub servo_change: Option<ServoChange>,
    /// Fault injected `fault_after_s` after start (`none`: never).
    pub fault: SimFault,
    pub fault_after_s: f64,
    /// How the simulated streamer writes `operating_state`'s `State`: `name` (cisst ≥ 1.3,
    /// `"ENABLED"`) or `integer` (cisst 1.2.x, `2`).
    pub state_encoding: StateEncoding,
}

impl Default for SimArmConfig {
    fn default() -> Self {
        SimArmConfig {
            seed: 1,
            rate_hz: 100.0,
            joint_max_velocity_rad_per_s: 90f64.to_radians(),
            joint_max_acceleration_rad_per_s2: 90f64.to_radians(),
            insertion_max_velocity_m_per_s: 0.2,
            insertion_max_acceleration_m_per_s2: 0.2,
            max_angular_velocity_rad_per_s: 1080f64.to_radians(),
            max_angular_acceleration_rad_per_s2: 720f64.to_radians(),
            jaw_max_velocity_rad_per_s: 1080f64.to_radians(),
            jaw_max_acceleration_rad_per_s2: 720f64.to_radians(),
            yaw_limit_rad: 91f64.to_radians(),
            pitch_limit_rad: 53f64.to_radians(),
            insertion_limit_m: [0.04, 0.24],
            servo_time_constant_s: 0.02,
            initial_translation_m: [0.0, 0.0, -0.12],
            initial_jaw_rad: 0.0,
            latency: LatencyConfig::Uniform {
                min_s: 0.05,
                max_s: 0.626,
            },
            jaw_latency: LatencyConfig::Uniform {
                min_s: 0.02,
                max_s: 0.06,
            },
            servo_latency: LatencyConfig::Uniform {
                min_s: 0.05,
                max_s: 0.626,
            },
            servo_change: None,
            fault: SimFault::None,
            fault_after_s: 0.0,
            state_encoding: StateEncoding::Name,
        }
    }
}

impl SimArmConfig {
    /// Check every key; (key path relative to `[arm]`, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        positive_up_to("rate_hz", self.rate_hz, 1000.0)?;
        positive_up_to(
            "joint_max_velocity_rad_per_s",
            self.joint_max_velocity_rad_per_s,
            100.0,
        )?;
        positive_up_to(
            "joint_max_acceleration_rad_per_s2",
            self.joint_max_acceleration_rad_per_s2,
            10_000.0,
        )?;
        positive_up_to(
            "insertion_max_velocity_m_per_s",
            self.insertion_max_velocity_m_per_s,
            10.0,
        )?;
        positive_up_to(
            "insertion_max_acceleration_m_per_s2",
            self.insertion_max_acceleration_m_per_s2,
            1000.0,
        )?;
        positive_up_to(
            "max_angular_velocity_rad_per_s",
            self.max_angular_velocity_rad_per_s,
            100.0,
        )?;
        positive_up_to(
            "max_angular_acceleration_rad_per_s2",
            self.max_angular_acceleration_rad_per_s2,
            10_000.0,
        )?;
        positive_up_to(
            "jaw_max_velocity_rad_per_s",
            self.jaw_max_velocity_rad_per_s,
            100.0,
        )?;
        positive_up_to(
            "jaw_max_acceleration_rad_per_s2",
            self.jaw_max_acceleration_rad_per_s2,
            10_000.0,
        )?;
        positive_up_to("servo_time_constant_s", self.servo_time_constant_s, 10.0)?;
        positive_up_to("yaw_limit_rad", self.yaw_limit_rad, std::f64::consts::PI)?;
        positive_up_to(
            "pitch_limit_rad",
            self.pitch_limit_rad,
            std::f64::consts::FRAC_PI_2,
        )?;
        let [lo, hi] = self.insertion_limit_m;
        if !(lo > 0.0 && lo < hi && hi <= 2.0) {
            return Err((
                "insertion_limit_m".into(),
                format!("[{lo}, {hi}] must satisfy 0 < low < high <= 2 m"),
            ));
        }
        for (i, v) in self.initial_translation_m.iter().enumerate() {
            if v.is_nan() || v.abs() > 2.0 {
                return Err((
                    format!("initial_translation_m[{i}]"),
                    format!("{v} is outside [-2, 2] m"),
                ));
            }
        }
        if super::sim_model::move_duration_s(
            &super::message::ArmPose::from_translation(self.initial_translation_m),
            &super::message::ArmPose::from_translation(self.initial_translation_m),
            &super::sim_model::JointLimits::from_config(self),
        )
        .is_err()
        {
            return Err((
                "initial_translation_m".into(),
                format!(
                    "{:?} is out of the arm's reach (yaw, pitch, insertion limits)",
                    self.initial_translation_m
                ),
            ));
        }
        if !self.initial_jaw_rad.is_finite() {
            return Err(("initial_jaw_rad".into(), "is not finite".into()));
        }
        self.latency
            .validate()
            .map_err(|(k, r)| (format!("latency.{k}"), r))?;
        self.jaw_latency
            .validate()
            .map_err(|(k, r)| (format!("jaw_latency.{k}"), r))?;
        self.servo_latency
            .validate()
            .map_err(|(k, r)| (format!("servo_latency.{k}"), r))?;
        if let Some(c) = &self.servo_change {
            if !(c.after_s.is_finite() && (0.0..=1e6).contains(&c.after_s)) {
                return Err((
                    "servo_change.after_s".into(),
                    format!("{} is outside [0, 1e6] s", c.after_s),
                ));
            }
            if let Some(l) = &c.latency {
                l.validate()
                    .map_err(|(k, r)| (format!("servo_change.latency.{k}"), r))?;
            }
        }
        if !(0.0..=86_400.0).contains(&self.fault_after_s) {
            return Err((
                "fault_after_s".into(),
                format!("{} is outside [0, 86400]", self.fault_after_s),
            ));
        }
        Ok(())
    }
}

impl DvrkConfig {
    /// Check every key; on failure return (key path relative to the section, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let arm_ok = !self.arm.is_empty()
            && self.arm.len() <= MAX_ARM_NAME
            && self
                .arm
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !arm_ok {
            return Err((
                "arm".into(),
                format!(
                    "`{}` must be 1..={MAX_ARM_NAME} characters of [A-Za-z0-9_-]",
                    self.arm
                ),
            ));
        }
        self.listen_addr()?;
        if self.streamer_addr()?.ip().is_unspecified() {
            return Err((
                "streamer".into(),
                format!("`{}`: give the streamer host's IP address", self.streamer),
            ));
        }
        if self.backend == PeerBackend::Sim && self.streamer_addr()?.port() != 0 {
            return Err((
                "streamer".into(),
                format!(
                    "`{}`: with backend = \"sim\" the port must be 0 (the simulated arm sends from an ephemeral port, as the real streamer does)",
                    self.streamer
                ),
            ));
        }
        positive_up_to("goal_tolerance_m", self.goal_tolerance_m, 0.1)?;
        positive_up_to("jaw_goal_tolerance_rad", self.jaw_goal_tolerance_rad, 3.2)?;
        positive_up_to("pose_bound_m", self.pose_bound_m, 10.0)?;
        positive_up_to("max_pose_speed_m_per_s", self.max_pose_speed_m_per_s, 100.0)?;
        positive_up_to("pose_jump_slack_m", self.pose_jump_slack_m, 1.0)?;
        positive_up_to("command_timeout_s", self.command_timeout_s, 3600.0)?;
        positive_up_to("link_timeout_s", self.link_timeout_s, 60.0)?;
        if self.poll_interval_ms == 0 || self.poll_interval_ms > 1000 {
            return Err((
                "poll_interval_ms".into(),
                format!("{} is outside 1..=1000", self.poll_interval_ms),
            ));
        }
        if self.link_timeout_s * 1000.0 < self.poll_interval_ms as f64 {
            return Err((
                "link_timeout_s".into(),
                format!(
                    "{} s is shorter than poll_interval_ms ({} ms)",
                    self.link_timeout_s, self.poll_interval_ms
                ),
            ));
        }
        if !(2..=65_536).contains(&self.completion_capacity) {
            return Err((
                "completion_capacity".into(),
                format!("{} is outside 2..=65536", self.completion_capacity),
            ));
        }
        Ok(())
    }

    /// The parsed client address.
    pub fn listen_addr(&self) -> Result<SocketAddr, (String, String)> {
        parse_addr("listen", &self.listen)
    }

    /// The parsed streamer address (port 0: learn it).
    pub fn streamer_addr(&self) -> Result<SocketAddr, (String, String)> {
        parse_addr("streamer", &self.streamer)
    }
}

fn parse_addr(key: &str, s: &str) -> Result<SocketAddr, (String, String)> {
    s.parse().map_err(|e| {
        (
            key.to_string(),
            format!("`{s}` is not an address `host:port`: {e}"),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_simulated() {
        let c = DvrkConfig::default();
        assert_eq!(c.validate(), Ok(()));
        assert_eq!(c.backend, PeerBackend::Sim);
        assert_eq!(c.listen_addr().unwrap().port(), 48060);
        assert_eq!(SimArmConfig::default().validate(), Ok(()));
    }

    #[test]
    fn toml_section_with_unknown_keys_is_rejected() {
        let c: DvrkConfig = toml::from_str("arm = \"PSM2\"\nbackend = \"udp\"\n").unwrap();
        assert_eq!(c.arm, "PSM2");
        assert_eq!(c.backend, PeerBackend::Udp);
        assert_eq!(c.command_timeout_s, 10.0);
        let e = toml::from_str::<DvrkConfig>("timeout = 1.0").unwrap_err();
        assert!(e.to_string().contains("timeout"), "{e}");
        assert!(toml::from_str::<DvrkConfig>("backend = \"tcp\"").is_err());
        let a: SimArmConfig =
            toml::from_str("seed = 7\n[latency]\ndistribution = \"fixed\"\nlatency_s = 0.2\n")
                .unwrap();
        assert_eq!(a.seed, 7);
        assert_eq!(a.latency, LatencyConfig::Fixed { latency_s: 0.2 });
        let e = toml::from_str::<SimArmConfig>(
            "[latency]\ndistribution = \"fixed\"\nlatency_s = 0.2\nmax_s = 1.0\n",
        )
        .unwrap_err();
        assert!(e.to_string().contains("max_s"), "{e}");
    }

    #[test]
    fn validation_names_the_key() {
        let mut c = DvrkConfig {
            streamer: "dvrk-pc".into(),
            ..DvrkConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().0, "streamer");
        c.streamer = "10.0.0.2:9000".into();
        assert_eq!(c.validate().unwrap_err().0, "streamer");
        c.backend = PeerBackend::Udp;
        assert_eq!(c.validate(), Ok(()));
        let arm = |a: SimArmConfig| a.validate().unwrap_err().0;
        assert_eq!(
            arm(SimArmConfig {
                latency: LatencyConfig::Uniform {
                    min_s: 0.5,
                    max_s: 0.1,
                },
                ..SimArmConfig::default()
            }),
            "latency.max_s"
        );
        assert_eq!(
            arm(SimArmConfig {
                joint_max_velocity_rad_per_s: f64::NAN,
                ..SimArmConfig::default()
            }),
            "joint_max_velocity_rad_per_s"
        );
        assert_eq!(
            arm(SimArmConfig {
                initial_translation_m: [0.0, 0.0, 0.1],
                ..SimArmConfig::default()
            }),
            "initial_translation_m"
        );
        assert_eq!(
            arm(SimArmConfig {
                insertion_limit_m: [0.1, 0.05],
                ..SimArmConfig::default()
            }),
            "insertion_limit_m"
        );
        c.arm = "PSM 1".into();
        assert_eq!(c.validate().unwrap_err().0, "arm");
        c.arm = "PSM1".into();
        c.link_timeout_s = 0.001;
        assert_eq!(c.validate().unwrap_err().0, "link_timeout_s");
    }
}
