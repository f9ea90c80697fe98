//! The platform's measured pose: forward kinematics of the drives' actual positions as the
//! CAN link publishes them ([`FeedbackReader`]), at the instant of each cut or grasp, and an
//! honest account of when it could not be had.
//!
//! Off the RT thread. Whoever scores calls [`MeasuredPlatform::sample`] often (the driver of
//! `intersync run` every few ms), which keeps the complete feedback samples (every drive
//! reported within [`MAX_AGE_NS`] of the others) of the last [`HISTORY_NS`];
//! [`MeasuredPlatform::pose_at`] interpolates the drives' positions between the samples
//! around the instant and runs FK on them from the last pose as the guess, as
//! `sim::platform` does on simulated time, so `run` and `sim` score against the same
//! quantity. When the feedback cannot be used the commanded pose is returned instead, and
//! [`PoseBasis`] says so and why: no feedback published (the raw CAN profile reads nothing
//! back), no sample within the age limit of the instant (stale), or FK failing.
//!
//! A sample's time is the arrival of the newest of its six TPDOs; each drive reports the
//! position it had at the SYNC before, so the pose is up to one bus cycle older than stamped.

use std::collections::VecDeque;

use nalgebra::Vector3;
use serde::Serialize;

use crate::can::config::CspConfig;
use crate::kinematics::{Actuators, FkParams, Platform, Pose};
use crate::rt::clock::ns_to_s;
use crate::rt::sink::{DriveFeedback, FeedbackReader};

/// The least age limit of a sample, ns: above the driver's sampling period and a few bus
/// cycles of a loaded machine, far below the time the breathing motion needs to move.
pub const MAX_AGE_NS: u64 = 20_000_000;
/// How far back samples are kept, ns (a cut is scored within milliseconds of its report).
pub const HISTORY_NS: u64 = 2_000_000_000;

/// Why a score is against the commanded pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "reason", rename_all = "kebab-case")]
pub enum Fallback {
    /// The CAN link publishes no drive feedback (the raw profile).
    NoFeedback,
    /// No complete sample within the age limit of the instant; `nearest_ms` is how far the
    /// nearest one was (`None`: no complete sample at all).
    Stale { nearest_ms: Option<f64> },
    /// FK did not converge on the drives' positions.
    FkFailed,
}

/// What a pose was: the platform as measured, or the command in its place.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "basis", rename_all = "kebab-case")]
pub enum PoseBasis {
    /// FK of the drives' feedback; `age_ms`: from the instant to the nearest sample used.
    DriveFeedback { age_ms: f64 },
    /// The commanded profile.
    Commanded {
        #[serde(flatten)]
        why: Fallback,
    },
}

impl PoseBasis {
    pub fn is_measured(&self) -> bool {
        matches!(self, PoseBasis::DriveFeedback { .. })
    }

    /// In words, for the summary.
    pub fn line(&self) -> String {
        match self {
            PoseBasis::DriveFeedback { age_ms } => {
                format!("FK of drive feedback {age_ms:.1} ms from the instant")
            }
            PoseBasis::Commanded { why } => format!("the COMMANDED pose: {}", why.line()),
        }
    }
}

impl Fallback {
    pub fn line(&self) -> String {
        match self {
            Fallback::NoFeedback => "no drive feedback (the raw CAN profile reads none)".into(),
            Fallback::Stale { nearest_ms: None } => "no complete drive feedback yet".into(),
            Fallback::Stale {
                nearest_ms: Some(ms),
            } => format!("drive feedback stale (nearest sample {ms:.1} ms away)"),
            Fallback::FkFailed => "FK failed on the drives' positions".into(),
        }
    }
}

/// The drives' positions over the last [`HISTORY_NS`], and FK on them.
#[derive(Debug)]
pub struct MeasuredPlatform {
    reader: Option<FeedbackReader>,
    platform: Platform,
    scale: [f64; 6],
    offset: [i32; 6],
    max_age_ns: u64,
    seen: u64,
    /// (sample time, actuator positions), oldest first.
    history: VecDeque<(u64, Actuators)>,
    guess: Pose,
    /// Published samples left out because a drive's report was older than the age limit.
    pub incomplete: u64,
}

impl MeasuredPlatform {
    /// Scoring on `reader`'s feedback (`None`: the link publishes none) for `platform`,
    /// counts converted through `csp`; a drive reporting every `tpdo_every_n_sync` SYNCs of a
    /// `period_ns` loop widens the age limit to four of its reports.
    pub fn new(
        reader: Option<FeedbackReader>,
        platform: &Platform,
        csp: &CspConfig,
        period_ns: u64,
    ) -> MeasuredPlatform {
        let report_ns = u64::from(csp.tpdo_every_n_sync.max(1)).saturating_mul(period_ns);
        MeasuredPlatform {
            reader,
            platform: platform.clone(),
            scale: csp.counts_per_unit,
            offset: csp.offset_counts,
            max_age_ns: MAX_AGE_NS.max(report_ns.saturating_mul(4)),
            seen: 0,
            history: VecDeque::with_capacity(1024),
            guess: Pose::ZERO,
            incomplete: 0,
        }
    }

    /// Whether `t_ns` can be scored at `now_ns`: a sample at or after it is in (so the
    /// positions are interpolated, not held), or the age limit has passed since it, or no
    /// feedback is published.
    pub fn settled(&self, t_ns: u64, now_ns: u64) -> bool {
        self.reader.is_none()
            || self.history.back().is_some_and(|(t, _)| *t >= t_ns)
            || now_ns.saturating_sub(t_ns) > self.max_age_ns
    }

    /// Whether any feedback is published at all.
    pub fn has_feedback(&self) -> bool {
        self.reader.is_some()
    }

    fn units(&self, f: &DriveFeedback) -> Actuators {
        std::array::from_fn(|i| f64::from(f.counts[i] - self.offset[i]) / self.scale[i])
    }

    /// Takes the latest feedback into the history if it is new and complete.
    pub fn sample(&mut self) {
        let Some(reader) = &self.reader else {
            return;
        };
        let version = reader.version();
        if version == self.seen {
            return;
        }
        let Some(f) = reader.read() else {
            return;
        };
        self.seen = version;
        let Some((oldest, newest)) = f.span_ns() else {
            return;
        };
        if newest - oldest > self.max_age_ns {
            self.incomplete += 1;
            return;
        }
        if self.history.back().is_some_and(|(t, _)| *t >= newest) {
            return;
        }
        let q = self.units(&f);
        self.history.push_back((newest, q));
        while self
            .history
            .front()
            .is_some_and(|(t, _)| newest - t > HISTORY_NS)
        {
            self.history.pop_front();
        }
    }

    /// The drives' positions at `t_ns` and the distance to the nearest sample used, or the
    /// nearest sample's distance when none is within the age limit.
    fn actuators_at(&self, t_ns: u64) -> Result<(Actuators, u64), Option<u64>> {
        let after = self.history.partition_point(|(t, _)| *t < t_ns);
        let before = after.checked_sub(1).and_then(|i| self.history.get(i));
        let after = self.history.get(after);
        let dist = |s: Option<&(u64, Actuators)>| s.map(|(t, _)| t.abs_diff(t_ns));
        let max_age = self.max_age_ns;
        let near = |s: Option<&(u64, Actuators)>| dist(s).is_some_and(|d| d <= max_age);
        let (near_before, near_after) = (
            before.filter(|_| near(before)),
            after.filter(|_| near(after)),
        );
        match (near_before, near_after) {
            (Some((ta, a)), Some((tb, b))) if tb > ta => {
                let f = (t_ns - ta) as f64 / (tb - ta) as f64;
                let q = std::array::from_fn(|i| a[i] + f * (b[i] - a[i]));
                Ok((q, (t_ns - ta).min(tb - t_ns)))
            }
            (Some((t, q)), _) | (None, Some((t, q))) => Ok((*q, t.abs_diff(t_ns))),
            (None, None) => Err(match (dist(before), dist(after)) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            }),
        }
    }

    /// The platform's pose at `t_ns` (the feedback's clock) and what it is based on;
    /// `commanded` stands in when the feedback cannot be used.
    pub fn pose_at(&mut self, t_ns: u64, commanded: Pose) -> (Pose, PoseBasis) {
        let fallback = |why| (commanded, PoseBasis::Commanded { why });
        if self.reader.is_none() {
            return fallback(Fallback::NoFeedback);
        }
        let (q, age_ns) = match self.actuators_at(t_ns) {
            Ok(found) => found,
            Err(nearest) => {
                return fallback(Fallback::Stale {
                    nearest_ms: nearest.map(|ns| ns_to_s(ns) * 1e3),
                });
            }
        };
        match self.platform.forward(&q, &self.guess, FkParams::default()) {
            Ok(pose) => {
                self.guess = pose;
                let age_ms = ns_to_s(age_ns) * 1e3;
                (pose, PoseBasis::DriveFeedback { age_ms })
            }
            Err(_) => fallback(Fallback::FkFailed),
        }
    }
}

/// How far the platform's measured position is from its commanded one, m.
pub fn offset_m(measured: &Pose, commanded: &Pose) -> f64 {
    (measured.translation() - commanded.translation()).norm()
}

/// The translation of `pose` as an array, m.
pub fn position_m(pose: &Pose) -> [f64; 3] {
    let t: Vector3<f64> = pose.translation();
    t.into()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::FirmwareConfig;
    use crate::rt::sink::drive_feedback;

    const MS: u64 = 1_000_000;

    fn setup() -> (
        crate::rt::sink::FeedbackWriter,
        MeasuredPlatform,
        FirmwareConfig,
    ) {
        let cfg = FirmwareConfig::embedded_default().unwrap();
        let (w, r) = drive_feedback();
        let m = MeasuredPlatform::new(Some(r), &cfg.platform, &cfg.can.canopen_csp, MS);
        (w, m, cfg)
    }

    /// The feedback the drives send at `pose`, every drive reporting at `t_ns`.
    fn report(cfg: &FirmwareConfig, pose: &Pose, t_ns: u64) -> DriveFeedback {
        let q = cfg.platform.inverse(pose).unwrap();
        let csp = &cfg.can.canopen_csp;
        DriveFeedback {
            counts: std::array::from_fn(|i| {
                (q[i] * csp.counts_per_unit[i]).round() as i32 + csp.offset_counts[i]
            }),
            at_ns: [t_ns; 6],
        }
    }

    fn x(v: f64) -> Pose {
        Pose { x: v, ..Pose::ZERO }
    }

    #[test]
    fn the_pose_is_fk_of_the_feedback_not_the_command() {
        let (mut w, mut m, cfg) = setup();
        w.write(&report(&cfg, &x(0.004), 100 * MS));
        m.sample();
        w.write(&report(&cfg, &x(0.008), 110 * MS));
        m.sample();
        // Halfway between the two samples: the drives' positions interpolated.
        let (pose, basis) = m.pose_at(105 * MS, x(0.020));
        assert!((pose.x - 0.006).abs() < 2e-5, "{pose:?}");
        assert_eq!(basis, PoseBasis::DriveFeedback { age_ms: 5.0 });
        // Just after the newest: that sample, its age said.
        let (pose, basis) = m.pose_at(112 * MS, x(0.020));
        assert!((pose.x - 0.008).abs() < 1e-6, "{pose:?}");
        assert_eq!(basis, PoseBasis::DriveFeedback { age_ms: 2.0 });
        assert!((offset_m(&pose, &x(0.020)) - 0.012).abs() < 1e-6);
    }

    #[test]
    fn stale_or_missing_feedback_falls_back_to_the_command_and_says_so() {
        let (mut w, mut m, cfg) = setup();
        assert_eq!(
            m.pose_at(100 * MS, x(0.02)),
            (
                x(0.02),
                PoseBasis::Commanded {
                    why: Fallback::Stale { nearest_ms: None }
                }
            )
        );
        w.write(&report(&cfg, &x(0.004), 100 * MS));
        m.sample();
        // The default drives report every 20 SYNCs of 1 ms: the limit is 80 ms.
        assert!(!m.settled(150 * MS, 150 * MS) && m.settled(100 * MS, 100 * MS));
        assert!(m.settled(150 * MS, 231 * MS), "the age limit passed");
        assert!(m.pose_at(170 * MS, x(0.02)).1.is_measured());
        let (pose, basis) = m.pose_at(300 * MS, x(0.02));
        assert_eq!(pose, x(0.02));
        assert_eq!(
            basis,
            PoseBasis::Commanded {
                why: Fallback::Stale {
                    nearest_ms: Some(200.0)
                }
            }
        );
        assert!(!basis.is_measured() && basis.line().contains("COMMANDED"));
        // One drive silent for longer than the age limit: the sample is incomplete.
        let mut f = report(&cfg, &x(0.004), 400 * MS);
        f.at_ns[3] = 300 * MS;
        w.write(&f);
        m.sample();
        assert_eq!(m.incomplete, 1);
        assert!(!m.pose_at(400 * MS, x(0.0)).1.is_measured());
        // No feedback published at all (raw profile).
        let mut none = MeasuredPlatform::new(None, &cfg.platform, &cfg.can.canopen_csp, MS);
        none.sample();
        assert_eq!(
            none.pose_at(100 * MS, x(0.01)).1,
            PoseBasis::Commanded {
                why: Fallback::NoFeedback
            }
        );
    }

    #[test]
    fn the_basis_serialises_with_its_reason() {
        let b = PoseBasis::Commanded {
            why: Fallback::Stale {
                nearest_ms: Some(3.5),
            },
        };
        assert_eq!(
            serde_json::to_string(&b).unwrap(),
            r#"{"basis":"commanded","reason":"stale","nearest_ms":3.5}"#
        );
        assert_eq!(
            serde_json::to_string(&PoseBasis::DriveFeedback { age_ms: 1.0 }).unwrap(),
            r#"{"basis":"drive-feedback","age_ms":1.0}"#
        );
    }
}
