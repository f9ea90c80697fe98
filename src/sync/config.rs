//! The `[sync]` configuration section: the synchronisation mode, the extrema used, the release
//! thread's polling, full-mode servo streaming and the execution-time model.
//!
//! Owns the keys, their units, their defaults and their validation, which returns the key path
//! relative to the section and the reason.

use crate::rt::clock::hz_to_period_ns;
use crate::validate::within;
use serde::{Deserialize, Serialize};

/// Buckets of each execution-time histogram (one per move-length bin, plus the jaw).
pub const LATENCY_BUCKETS: usize = 1024;
/// Most move-length bins.
pub const MAX_LENGTH_BINS: usize = 32;

/// The paper's three synchronisation modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Each target is sent as is as soon as the previous command completes.
    None,
    /// Each target is offset by the motion predicted at its completion, and tracked with
    /// `servo_cp` corrections while the arm moves and acts.
    Full,
    /// Each move completes at a predicted extremum; the action happens inside its
    /// low-velocity window.
    #[default]
    Intermittent,
}

/// The marker pose at which tissue targets are given (the 6-D correction carries them from
/// there to the predicted pose).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TargetReference {
    /// The estimate's fitted mean pose (the paper's convention). Exact for motion whose mean
    /// is the pose the targets were given at (the paper's sines); off by the difference for
    /// breathing whose baseline drifts, or a stretch of a recording whose mean is elsewhere.
    Mean,
    /// The zero marker pose (the default): where the tasks and the simulated platform
    /// define their points (the platform at home; on a real setup, the pose the
    /// registration was made at).
    #[default]
    Home,
}

/// Which extrema of the dominant channel intermittent mode lands on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ExtremaUsed {
    #[default]
    Both,
    Min,
    Max,
}

/// The execution-time model (`L̂`): per move-length bin, a histogram of measured
/// command-to-completion durations, read at `quantile`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LatencyConfig {
    /// Quantile of the observed durations used as the predicted execution time, in (0, 1).
    pub quantile: f64,
    /// Histogram bucket width, s; the histograms span `resolution_s × 1024`.
    pub resolution_s: f64,
    /// Width of a move-length bin, m; the last bin takes every longer move.
    pub length_bin_m: f64,
    /// Number of move-length bins, 1..=32.
    pub length_bins: usize,
    /// A bin is used once it holds this many durations; before that the prior applies.
    pub min_samples: u32,
    /// When a bin holds this many durations its counts are halved (older runs fade).
    pub memory: u32,
    /// Prior execution time of a move, s.
    pub initial_move_s: f64,
    /// Prior execution time of a jaw command, s (the PSM jaw closes 0.6 rad in 0.44 s).
    pub initial_jaw_s: f64,
}

impl Default for LatencyConfig {
    fn default() -> Self {
        LatencyConfig {
            quantile: 0.5,
            resolution_s: 0.002,
            length_bin_m: 0.005,
            length_bins: 8,
            min_samples: 3,
            memory: 200,
            initial_move_s: 0.5,
            initial_jaw_s: 0.5,
        }
    }
}

/// The `[sync]` section. Every key has a default; unknown keys are an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyncConfig {
    pub mode: Mode,
    /// Extrema intermittent mode may land on.
    pub extrema: ExtremaUsed,
    /// Longest sleep of the release thread between looks at its inputs, s.
    pub poll_period_s: f64,
    /// An estimate older than this is treated as not locked, s.
    pub max_estimate_age_s: f64,
    /// Full mode: rate of the `servo_cp` corrections, Hz.
    pub servo_rate_hz: f64,
    /// Full mode: the prior of the servo delay, s: how long after a `servo_cp` is sent the
    /// arm's measured pose is there (the command path plus the arm's tracking lag). Each
    /// correction aims at the motion predicted this far ahead until the delay is learned from
    /// the measured pose (`servo_delay`). The default, 0.358 s, is the simulated arm's mean
    /// `servo_cp` latency (0.338 s) plus its 20 ms tracking lag.
    pub servo_lookahead_s: f64,
    /// Full mode: learning the servo delay from the arm's measured pose.
    pub servo_delay: ServoDelayConfig,
    /// Full mode: the `servo_cp` path toward the tracked target keeps its own speed and
    /// acceleration below these (a smooth ramp the arm's position mode can follow; the
    /// target's motion comes on top), m/s and m/s².
    pub servo_speed_m_per_s: f64,
    pub servo_acceleration_m_per_s2: f64,
    /// Capacity of the release thread's input and event rings.
    pub queue_capacity: usize,
    /// The marker frame's origin in the arm base frame with the motion at its zero pose, m:
    /// the point the tissue turns about, which the 6-D correction carries targets around
    /// (see `sync::forecast`). Unset: the task's centre (cutting: the middle of the cut line;
    /// debridement: the centroid of the inclusions), which is where the simulated platform
    /// puts the marker frame. On a real setup, the registration gives it.
    pub marker_origin_m: Option<[f64; 3]>,
    /// The marker pose tissue targets are given at.
    pub target_reference: TargetReference,
    /// Intermittent: the gate (beam hold). Just before the jaw acts, the target as the latest
    /// observation measured it (carried to the action's end by the prediction) is compared with
    /// the goal the arm was sent to; farther than this, the action is held until the window
    /// ends, then the step moves to a later window. 0 turns the gate off. m.
    pub gate_tolerance_m: f64,
    /// A synchronised step that has found no window it could use for this long is reported,
    /// once (`SyncEvent::NoWindow`, with the last reason), s.
    pub no_window_report_s: f64,
    /// Intermittent: when the estimate has been neither Locked nor Still for this long, or,
    /// this long after the start, Locked or Still less than a quarter of the time (motion
    /// with no rhythm), or a tissue step has waited this long for a window, the step may act
    /// on the measured target instead: move to it while it is slow, and act when it is still slow
    /// and within `observed_tolerance_m` of the goal. s.
    pub observed_after_s: f64,
    /// The measured target counts as slow below this speed (over the last 0.4 s of
    /// observations), m/s.
    pub slow_speed_m_per_s: f64,
    /// Acting on the measured target: the jaw acts when the measured target is within this
    /// of the goal (else the move is redone), m.
    pub observed_tolerance_m: f64,
    /// Intermittent: the error model's bound. The jaw acts when the tissue point is predicted
    /// within this of the goal at the moment the jaw has closed (the cut), wherever that
    /// falls in the estimator's window; a move may arrive as late as this allows. m.
    pub action_tolerance_m: f64,
    /// Intermittent: a window is passed over (deferred as uncertain) while the tissue point's
    /// predicted motion within one σ of its extremum's time exceeds this, until the step has
    /// waited `observed_after_s`. m.
    pub window_tolerance_m: f64,
    /// The arm's workspace box in its base frame, m: every goal sent (`move_cp`, `servo_cp`)
    /// must lie inside it, or the task stops before it is sent.
    pub workspace_min_m: [f64; 3],
    pub workspace_max_m: [f64; 3],
    /// The largest motion correction, m: a goal farther than this from the step's target (the
    /// point as the task gave it) is refused and the task stops before it is sent.
    pub max_correction_m: f64,
    /// Intermittent: the touch-up before the jaw. The move arrives one servo delay
    /// (`servo_lookahead_s`) earlier than the jaw must start; then the target the latest
    /// observations measured (the gate's, carried to the moment the jaw has closed) is
    /// compared with the goal, and a departure of more than 0.5 mm and at most this is
    /// corrected by one `servo_cp` set-point before the jaw is sent (once the arm's measured
    /// pose is on it). Refused when the jaw could no longer start in its window one servo
    /// delay later, or outside the workspace box or `max_correction_m`. 0 (the default)
    /// turns it off: on the patient traces under the simulated arm's `servo_cp` latency
    /// (0.05–0.63 s) it did not lower the error (README, *Cutting on patient traces*). m.
    pub touchup_max_m: f64,
    pub latency: LatencyConfig,
}

impl Default for SyncConfig {
    fn default() -> Self {
        SyncConfig {
            mode: Mode::Intermittent,
            extrema: ExtremaUsed::Both,
            poll_period_s: 0.001,
            max_estimate_age_s: 2.0,
            servo_rate_hz: 100.0,
            servo_lookahead_s: 0.358,
            servo_delay: ServoDelayConfig::default(),
            servo_speed_m_per_s: 0.05,
            servo_acceleration_m_per_s2: 0.25,
            queue_capacity: 256,
            marker_origin_m: None,
            target_reference: TargetReference::Home,
            gate_tolerance_m: 0.002,
            no_window_report_s: 30.0,
            observed_after_s: 30.0,
            slow_speed_m_per_s: 0.003,
            observed_tolerance_m: 0.0015,
            action_tolerance_m: 0.002,
            window_tolerance_m: 0.003,
            workspace_min_m: [-0.1, -0.1, -0.22],
            workspace_max_m: [0.1, 0.1, -0.04],
            max_correction_m: 0.05,
            touchup_max_m: 0.0,
            latency: LatencyConfig::default(),
        }
    }
}

/// `[sync.servo_delay]`: full mode's servo delay, learned from the arm's measured pose
/// (`sync::servo_delay`). The delay is the lag of the measured `measured_cp` behind the
/// `servo_cp` stream sent, found in `[min_s, max_s]`; until `min_samples` informative
/// samples fit it, `servo_lookahead_s` is used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServoDelayConfig {
    /// Learn the delay (false: `servo_lookahead_s` always).
    pub learn: bool,
    /// The range the learned delay is searched and kept in, s (`servo_lookahead_s` must lie
    /// in it).
    pub min_s: f64,
    pub max_s: f64,
    /// Time constant over which older samples are forgotten, s.
    pub window_s: f64,
    /// Informative samples (taken while the commanded stream moved) before the learned value
    /// is used.
    pub min_samples: u32,
    /// A measured sample is informative when the set-points it is compared with (one per
    /// candidate delay) span at least this, m: without motion every delay fits alike.
    pub min_motion_m: f64,
    /// The tracking monitor: full mode holds an action (the jaw stays open, tracking goes on)
    /// while the measured pose is farther than this from the set-point stream delayed by the
    /// delay in use (an RMS over `sync::servo_delay::TRACK_WINDOW_S`, the offset removed),
    /// and re-learns the delay; 0 turns the monitor off. m.
    pub track_tolerance_m: f64,
    /// A hold on the tracking residual that lasts this long stops the task (the arm does not
    /// follow its set-points), s.
    pub track_timeout_s: f64,
}

impl Default for ServoDelayConfig {
    fn default() -> Self {
        ServoDelayConfig {
            learn: true,
            min_s: 0.0,
            max_s: 1.0,
            window_s: 5.0,
            min_samples: 50,
            min_motion_m: 0.001,
            track_tolerance_m: 0.002,
            track_timeout_s: 10.0,
        }
    }
}

/// Most `servo_cp` set-points the learner keeps: `servo_rate_hz × servo_delay.max_s` must fit.
pub const SERVO_SETPOINTS: usize = 512;

impl ServoDelayConfig {
    /// Check every key against the servo rate and the prior; (key relative to `[sync]`,
    /// reason) on failure.
    pub fn validate(&self, servo_rate_hz: f64, prior_s: f64) -> Result<(), (String, String)> {
        within("servo_delay.min_s", self.min_s, 0.0, 10.0)?;
        within("servo_delay.max_s", self.max_s, 0.0, 10.0)?;
        if self.max_s <= self.min_s {
            return Err((
                "servo_delay.max_s".into(),
                format!(
                    "{} is not above servo_delay.min_s = {}",
                    self.max_s, self.min_s
                ),
            ));
        }
        let kept = servo_rate_hz * self.max_s + 2.0;
        if kept > SERVO_SETPOINTS as f64 {
            return Err((
                "servo_delay.max_s".into(),
                format!(
                    "{} s at servo_rate_hz {servo_rate_hz} needs {kept:.0} set-points, more than the {SERVO_SETPOINTS} kept",
                    self.max_s
                ),
            ));
        }
        if !(self.min_s..=self.max_s).contains(&prior_s) {
            return Err((
                "servo_lookahead_s".into(),
                format!(
                    "{prior_s} is outside servo_delay's range [{}, {}]",
                    self.min_s, self.max_s
                ),
            ));
        }
        within("servo_delay.window_s", self.window_s, 0.01, 3600.0)?;
        count_within(
            "servo_delay.min_samples",
            u64::from(self.min_samples),
            1,
            1_000_000,
        )?;
        within("servo_delay.min_motion_m", self.min_motion_m, 0.0, 0.1)?;
        within(
            "servo_delay.track_tolerance_m",
            self.track_tolerance_m,
            0.0,
            0.1,
        )?;
        within(
            "servo_delay.track_timeout_s",
            self.track_timeout_s,
            0.1,
            3600.0,
        )?;
        Ok(())
    }
}

fn count_within(key: &str, v: u64, lo: u64, hi: u64) -> Result<(), (String, String)> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err((key.to_string(), format!("{v} is outside [{lo}, {hi}]")))
    }
}

impl LatencyConfig {
    /// Check every key; on failure return (key path relative to `[sync]`, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        if !(self.quantile.is_finite() && self.quantile > 0.0 && self.quantile < 1.0) {
            return Err((
                "latency.quantile".into(),
                format!("{} must lie strictly between 0 and 1", self.quantile),
            ));
        }
        within("latency.resolution_s", self.resolution_s, 1e-5, 0.1)?;
        within("latency.length_bin_m", self.length_bin_m, 1e-4, 1.0)?;
        count_within(
            "latency.length_bins",
            self.length_bins as u64,
            1,
            MAX_LENGTH_BINS as u64,
        )?;
        count_within(
            "latency.min_samples",
            u64::from(self.min_samples),
            1,
            10_000,
        )?;
        count_within("latency.memory", u64::from(self.memory), 2, 1_000_000)?;
        if self.memory < self.min_samples.saturating_mul(2) {
            return Err((
                "latency.memory".into(),
                format!(
                    "{} must be at least twice latency.min_samples ({})",
                    self.memory, self.min_samples
                ),
            ));
        }
        let span = self.resolution_s * LATENCY_BUCKETS as f64;
        within("latency.initial_move_s", self.initial_move_s, 0.0, span)?;
        within("latency.initial_jaw_s", self.initial_jaw_s, 0.0, span)?;
        Ok(())
    }
}

impl SyncConfig {
    /// Check every key; on failure return (key path relative to `[sync]`, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        within("poll_period_s", self.poll_period_s, 1e-5, 0.1)?;
        within("max_estimate_age_s", self.max_estimate_age_s, 0.001, 3600.0)?;
        within("servo_rate_hz", self.servo_rate_hz, 1.0, 2000.0)?;
        within("servo_lookahead_s", self.servo_lookahead_s, 0.0, 1.0)?;
        self.servo_delay
            .validate(self.servo_rate_hz, self.servo_lookahead_s)?;
        count_within("queue_capacity", self.queue_capacity as u64, 4, 1 << 20)?;
        if let Some(o) = self.marker_origin_m
            && !o.iter().all(|v| v.is_finite())
        {
            return Err(("marker_origin_m".into(), format!("{o:?} is not finite")));
        }
        within("gate_tolerance_m", self.gate_tolerance_m, 0.0, 0.1)?;
        within("no_window_report_s", self.no_window_report_s, 0.1, 86_400.0)?;
        within("observed_after_s", self.observed_after_s, 0.0, 86_400.0)?;
        within("slow_speed_m_per_s", self.slow_speed_m_per_s, 0.0, 1.0)?;
        within("observed_tolerance_m", self.observed_tolerance_m, 0.0, 0.1)?;
        within("servo_speed_m_per_s", self.servo_speed_m_per_s, 1e-4, 1.0)?;
        within(
            "servo_acceleration_m_per_s2",
            self.servo_acceleration_m_per_s2,
            1e-4,
            10.0,
        )?;
        within("action_tolerance_m", self.action_tolerance_m, 1e-5, 0.1)?;
        within("window_tolerance_m", self.window_tolerance_m, 1e-5, 0.1)?;
        within("max_correction_m", self.max_correction_m, 0.0, 1.0)?;
        within("touchup_max_m", self.touchup_max_m, 0.0, 0.02)?;
        let corners = self.workspace_min_m.iter().zip(&self.workspace_max_m);
        for (i, (&lo, &hi)) in corners.enumerate() {
            within(&format!("workspace_min_m[{i}]"), lo, -2.0, 2.0)?;
            within(&format!("workspace_max_m[{i}]"), hi, -2.0, 2.0)?;
            if lo >= hi {
                return Err((
                    format!("workspace_max_m[{i}]"),
                    format!("{hi} is not above workspace_min_m[{i}] = {lo}"),
                ));
            }
        }
        self.latency.validate()
    }

    /// The pivot of the 6-D correction: `marker_origin_m`, or else `task_centre`.
    pub fn pivot(&self, task_centre: [f64; 3]) -> [f64; 3] {
        self.marker_origin_m.unwrap_or(task_centre)
    }

    /// Period of the servo corrections, ns.
    pub fn servo_period_ns(&self) -> u64 {
        hz_to_period_ns(self.servo_rate_hz).max(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_keys_are_named() {
        assert_eq!(SyncConfig::default().validate(), Ok(()));
        let bad = SyncConfig {
            latency: LatencyConfig {
                quantile: 1.0,
                ..LatencyConfig::default()
            },
            ..SyncConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "latency.quantile");
        let bad = SyncConfig {
            servo_rate_hz: f64::NAN,
            ..SyncConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "servo_rate_hz");
        let bad = SyncConfig {
            latency: LatencyConfig {
                memory: 4,
                min_samples: 3,
                ..LatencyConfig::default()
            },
            ..SyncConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "latency.memory");
        let bad = SyncConfig {
            workspace_max_m: [0.1, -0.2, 0.0],
            ..SyncConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "workspace_max_m[1]");
        let bad = SyncConfig {
            max_correction_m: f64::NAN,
            ..SyncConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "max_correction_m");
        let bad = SyncConfig {
            window_tolerance_m: 0.0,
            ..SyncConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "window_tolerance_m");
    }

    #[test]
    fn parses_toml_and_rejects_unknown_keys() {
        let c: SyncConfig = toml::from_str("mode = \"full\"\n[latency]\nquantile = 0.9\n").unwrap();
        assert_eq!(c.mode, Mode::Full);
        assert_eq!(c.latency.quantile, 0.9);
        assert!(toml::from_str::<SyncConfig>("mod = \"full\"").is_err());
        assert!(toml::from_str::<SyncConfig>("mode = \"sometimes\"").is_err());
    }
}
