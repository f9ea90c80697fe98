//! Forward kinematics along a trajectory (`intersync fk` over a CSV): each sample's Newton
//! starts from the previous sample's solution, since a trajectory is continuous; the first
//! starts from the home pose.

use super::Actuators;
use super::fk::{FkError, FkParams};
use super::geometry::Platform;
use super::pose::Pose;

/// FK warm-started from the last pose it solved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FkTrack {
    guess: Pose,
    params: FkParams,
}

impl FkTrack {
    pub fn new(params: FkParams) -> FkTrack {
        FkTrack {
            guess: Pose::ZERO,
            params,
        }
    }

    /// The pose at leg values `q`, solved from the previous one; it becomes the next guess.
    pub fn next(&mut self, platform: &Platform, q: &Actuators) -> Result<Pose, FkError> {
        let pose = platform.forward(q, &self.guess, self.params)?;
        self.guess = pose;
        Ok(pose)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Actuator;
    use crate::kinematics::geometry::paired_layout;

    /// A prismatic hexapod in the paired layout (as `[platform.anchors]` builds it), legs
    /// about 0.16 m long at home.
    fn hexapod() -> Platform {
        let (base_anchors_m, platform_anchors_m) = paired_layout(0.1, 0.35, 0.07, 0.35);
        Platform {
            base_anchors_m,
            platform_anchors_m,
            home_height_m: 0.15,
            actuator: Actuator::Prismatic {
                stroke_m: [0.05, 0.3],
            },
        }
    }

    #[test]
    fn it_follows_a_trajectory_and_each_step_starts_from_the_last_pose() {
        let platform = &hexapod();
        let mut track = FkTrack::new(FkParams::default());
        for i in 0..20 {
            let s = i as f64 / 20.0;
            let truth = Pose {
                x: 0.02 * (std::f64::consts::TAU * s).sin(),
                yaw: 0.1 * s,
                ..Pose::ZERO
            };
            let q = platform.inverse(&truth).unwrap();
            let pose = track.next(platform, &q).unwrap();
            let (a, b) = (pose.to_array(), truth.to_array());
            for k in 0..6 {
                assert!((a[k] - b[k]).abs() < 1e-6, "sample {i}: {a:?} vs {b:?}");
            }
            assert_eq!(track.guess, pose);
        }
    }
}
