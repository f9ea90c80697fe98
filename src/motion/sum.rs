//! Sums of profiles: m(t) = Σ mᵢ(t), e.g. breathing plus heartbeat.

use super::{Profile, ProfileError, finite_or_home};
use crate::kinematics::{Pose, Twist};

/// The component-wise sum of its parts.
#[derive(Debug)]
pub struct Sum {
    parts: Vec<Box<dyn Profile>>,
}

impl Sum {
    pub fn new(parts: Vec<Box<dyn Profile>>) -> Result<Sum, ProfileError> {
        if parts.is_empty() {
            return Err(ProfileError::Invalid {
                path: "parts".into(),
                reason: "must name at least one profile".into(),
            });
        }
        Ok(Sum { parts })
    }

    pub fn parts(&self) -> &[Box<dyn Profile>] {
        &self.parts
    }
}

impl Profile for Sum {
    fn pose_at(&self, t_s: f64) -> Pose {
        finite_or_home(
            self.parts
                .iter()
                .fold(Pose::ZERO, |acc, p| acc.add_scaled(p.pose_at(t_s), 1.0)),
        )
    }

    fn twist_at(&self, t_s: f64) -> Twist {
        finite_or_home(
            self.parts
                .iter()
                .fold(Pose::ZERO, |acc, p| acc.add_scaled(p.twist_at(t_s), 1.0)),
        )
    }

    /// The longest part when every part has a duration; otherwise it runs for ever.
    fn duration_s(&self) -> Option<f64> {
        self.parts
            .iter()
            .map(|p| p.duration_s())
            .try_fold(0.0, |acc: f64, d| d.map(|d| acc.max(d)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{Sine, SineSpec};

    #[derive(Debug)]
    struct Fixed(Option<f64>);
    impl Profile for Fixed {
        fn pose_at(&self, _: f64) -> Pose {
            Pose {
                yaw: 0.1,
                ..Pose::ZERO
            }
        }
        fn twist_at(&self, _: f64) -> Twist {
            Pose::ZERO
        }
        fn duration_s(&self) -> Option<f64> {
            self.0
        }
    }

    #[test]
    fn adds_poses_and_twists() {
        let x = Sine::new(&SineSpec::preset_x()).unwrap();
        let z = Sine::new(&SineSpec::translation(2, 0.0125, 0.5)).unwrap();
        let (px, pz) = (x.pose_at(0.3), z.pose_at(0.3));
        let (vx, vz) = (x.twist_at(0.3), z.twist_at(0.3));
        let s = Sum::new(vec![Box::new(x), Box::new(z), Box::new(Fixed(None))]).unwrap();
        let p = s.pose_at(0.3);
        assert_eq!((p.x, p.z, p.yaw), (px.x, pz.z, 0.1));
        let v = s.twist_at(0.3);
        assert_eq!((v.x, v.z, v.yaw), (vx.x, vz.z, 0.0));
        assert_eq!(s.parts().len(), 3);
    }

    #[test]
    fn duration_is_the_longest_only_when_all_are_finite() {
        let finite = Sum::new(vec![Box::new(Fixed(Some(2.0))), Box::new(Fixed(Some(5.0)))]);
        assert_eq!(finite.unwrap().duration_s(), Some(5.0));
        let endless = Sum::new(vec![Box::new(Fixed(Some(2.0))), Box::new(Fixed(None))]);
        assert_eq!(endless.unwrap().duration_s(), None);
    }

    #[test]
    fn empty_sum_is_an_error() {
        assert!(matches!(
            Sum::new(vec![]),
            Err(ProfileError::Invalid { path, .. }) if path == "parts"
        ));
    }
}
