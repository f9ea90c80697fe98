//! What the scheduler reads from the motion estimate, the tissue's rigid motion it corrects
//! for, and a closed-form forecast of a known sinusoid for simulation, benches and tests.
//!
//! The correction. The estimate predicts the marker pose p̂(t) = (T(t), R(t))
//! (`Estimate::predict`: x, y, z m; roll, pitch, yaw rad, R = Rz·Ry·Rx as
//! [`Pose::rotation`]) and its fitted mean pose p̄ = (T̄, R̄) (`AxisEstimate::offset`, all six
//! axes). A tissue target g is given where the point is when the marker sits at a reference
//! pose p₀ = (T₀, R₀) (`[sync] target_reference`: the zero pose, where the tasks and the
//! simulated platform define their points, or the paper's mean pose p̄). The tissue is rigid
//! and moves with the marker frame, whose origin, at the zero pose, is the pivot c in the arm
//! frame (`[sync] marker_origin_m`, or the task's centre; the simulated platform turns the
//! tissue about that point, see `session::scoring::moved`). The goal at time τ is g carried
//! by the predicted pose relative to the reference pose:
//!
//!   u(τ) = T(τ) + R(τ)·R₀ᵀ·(g − c − T₀) + c,
//!
//! which at p₀ = 0 is exactly `scoring::moved(g, p̂(τ), c)`. The paper's correction
//! `C[τ] = −d(τ)`, `u = g + d(τ)` with d = T − T̄, is the special case p₀ = p̄, R = R̄. Marker
//! poses and targets must be in the arm's base frame (the camera registration is done
//! upstream).

use crate::estimator::{
    Estimate, Extremum, ExtremumKind, LatestObservation, LockState, MAX_EXTREMA,
};
use crate::kinematics::Pose;
use crate::rt::clock::{elapsed_s, s_to_ns, s_to_ns_f64};
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// The tissue's rigid motion from a reference pose to another pose (see the module
/// documentation): carries a target given at the reference pose to where it is at that pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TissueMotion {
    /// R·R₀ᵀ.
    turn: Matrix3<f64>,
    /// T₀ and T.
    reference_translation: Vector3<f64>,
    translation: Vector3<f64>,
}

impl TissueMotion {
    /// From the reference pose `reference` to `pose` (x, y, z m; roll, pitch, yaw rad);
    /// `None` when a value is not finite.
    pub fn between(reference: &[f64; 6], pose: &[f64; 6]) -> Option<TissueMotion> {
        if !reference.iter().chain(pose.iter()).all(|v| v.is_finite()) {
            return None;
        }
        let (r, p) = (Pose::from_array(*reference), Pose::from_array(*pose));
        Some(TissueMotion {
            turn: p.rotation() * r.rotation().transpose(),
            reference_translation: r.translation(),
            translation: p.translation(),
        })
    }

    /// Where the target `g` (at the reference pose) is, the marker frame's origin at the zero
    /// pose being `pivot`: T + R·R₀ᵀ·(g − pivot − T₀) + pivot.
    pub fn carry(&self, g: &[f64; 3], pivot: &[f64; 3]) -> [f64; 3] {
        let c = Vector3::from(*pivot);
        let arm = Vector3::from(*g) - c - self.reference_translation;
        (self.translation + self.turn * arm + c).into()
    }

    /// The translation T − T₀ (from the mean pose: the paper's displacement d).
    pub fn displacement(&self) -> [f64; 3] {
        (self.translation - self.reference_translation).into()
    }
}

/// The motion prediction a scheduling decision needs.
pub trait MotionForecast {
    /// Time the snapshot was made, ns.
    fn made_ns(&self) -> u64;
    /// Whether predictions may be acted on (a still marker's too).
    fn is_locked(&self) -> bool;
    /// The marker is not moving: any time is as good as an extremum, and the displacement is
    /// zero.
    fn is_still(&self) -> bool {
        false
    }
    /// Upcoming extrema of the dominant channel, in time order, with their low-velocity windows.
    fn extrema(&self) -> &[Extremum];
    /// The mean marker pose p̄ (x, y, z m; roll, pitch, yaw rad): where tissue targets are
    /// given.
    fn mean_pose(&self) -> [f64; 6];
    /// The predicted marker pose at `t_ns`; `None` without a model or when not finite. A
    /// still marker, and an axis without data, sit at the mean.
    fn pose(&self, t_ns: u64) -> Option<[f64; 6]>;
    /// The newest observation behind the forecast, if it has one.
    fn latest(&self) -> Option<LatestObservation> {
        None
    }
    /// The predicted tissue motion at `t_ns`, from the pose `reference`.
    fn motion(&self, reference: &[f64; 6], t_ns: u64) -> Option<TissueMotion> {
        TissueMotion::between(reference, &self.pose(t_ns)?)
    }
    /// The predicted translation d(t) = T(t) − T̄ of the marker from its mean, m.
    fn displacement(&self, t_ns: u64) -> Option<[f64; 3]> {
        self.motion(&self.mean_pose(), t_ns)
            .map(|m| m.displacement())
    }
    /// The tissue motion from `reference` the latest observation measured, its unmeasured
    /// axes filled in from the prediction at its capture time; with that capture time.
    fn observed_motion(&self, reference: &[f64; 6]) -> Option<(u64, TissueMotion)> {
        let obs = self.latest()?;
        let predicted = self.pose(obs.t_ns)?;
        let pose = std::array::from_fn(|a| {
            if obs.valid & (1 << a) != 0 {
                obs.pose[a]
            } else {
                predicted[a]
            }
        });
        Some((obs.t_ns, TissueMotion::between(reference, &pose)?))
    }
}

impl MotionForecast for Estimate {
    fn made_ns(&self) -> u64 {
        self.t_ns
    }

    fn is_locked(&self) -> bool {
        matches!(self.state, LockState::Locked | LockState::Still)
    }

    fn is_still(&self) -> bool {
        self.state == LockState::Still
    }

    fn extrema(&self) -> &[Extremum] {
        Estimate::extrema(self)
    }

    fn mean_pose(&self) -> [f64; 6] {
        std::array::from_fn(|a| {
            if self.axes[a].observed {
                self.axes[a].offset
            } else {
                0.0
            }
        })
    }

    fn pose(&self, t_ns: u64) -> Option<[f64; 6]> {
        let mean = MotionForecast::mean_pose(self);
        if self.is_still() {
            return Some(mean);
        }
        let p = self.predict(t_ns)?;
        let pose: [f64; 6] =
            std::array::from_fn(|a| if self.axes[a].observed { p[a] } else { mean[a] });
        pose.iter().all(|v| v.is_finite()).then_some(pose)
    }

    fn latest(&self) -> Option<LatestObservation> {
        self.latest
    }
}

/// A known sinusoid `amplitude · sin(2π·frequency·(t − t0) + phase)` on one translation axis,
/// as a forecast made at `made_ns`: exact extrema and δ-windows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SineForecast {
    pub made_ns: u64,
    pub locked: bool,
    pub axis: usize,
    pub amplitude_m: f64,
    pub frequency_hz: f64,
    pub phase_rad: f64,
    pub t0_ns: u64,
    /// Half-height δ of the low-velocity windows, m.
    pub delta_m: f64,
    /// The observation a gate would compare with (`None`: no measurement behind the forecast).
    pub latest: Option<LatestObservation>,
    extrema: [Extremum; MAX_EXTREMA],
    extrema_len: usize,
}

impl SineForecast {
    /// The forecast made at `made_ns`, with the next `count` (≤ 8) extrema after it. A
    /// non-positive amplitude or frequency, or an axis beyond z, gives no extrema.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        made_ns: u64,
        axis: usize,
        amplitude_m: f64,
        frequency_hz: f64,
        phase_rad: f64,
        t0_ns: u64,
        delta_m: f64,
        count: usize,
    ) -> SineForecast {
        let mut f = SineForecast {
            made_ns,
            locked: true,
            axis,
            amplitude_m,
            frequency_hz,
            phase_rad,
            t0_ns,
            delta_m,
            latest: None,
            extrema: [Extremum {
                t_ns: 0,
                kind: ExtremumKind::Min,
                position: 0.0,
                t_std_s: 0.0,
                window_ns: [0, 0],
            }; MAX_EXTREMA],
            extrema_len: 0,
        };
        let usable = axis < 3
            && amplitude_m.is_finite()
            && amplitude_m > 0.0
            && frequency_hz.is_finite()
            && frequency_hz > 0.0;
        if !usable {
            return f;
        }
        let w = TAU * frequency_hz;
        let half_s = if delta_m >= 2.0 * amplitude_m {
            0.5 / frequency_hz
        } else {
            (1.0 - delta_m.max(0.0) / amplitude_m).acos() / w
        };
        let half_ns = s_to_ns(half_s);
        // Phase at `made_ns`; extrema where the phase is π/2 + kπ.
        let theta_now = w * elapsed_s(t0_ns, made_ns) + phase_rad;
        let mut k = ((theta_now - FRAC_PI_2) / PI).floor() + 1.0;
        let n = count.min(MAX_EXTREMA);
        while f.extrema_len < n {
            let theta = FRAC_PI_2 + k * PI;
            let dt_s = (theta - phase_rad) / w;
            let t = t0_ns as f64 + s_to_ns_f64(dt_s);
            if t.is_finite() && t > made_ns as f64 && t < u64::MAX as f64 {
                let t_ns = t.round() as u64;
                let max = (k as i64).rem_euclid(2) == 0;
                f.extrema[f.extrema_len] = Extremum {
                    t_ns,
                    kind: if max {
                        ExtremumKind::Max
                    } else {
                        ExtremumKind::Min
                    },
                    position: if max { amplitude_m } else { -amplitude_m },
                    t_std_s: 0.0,
                    window_ns: [t_ns.saturating_sub(half_ns), t_ns.saturating_add(half_ns)],
                };
                f.extrema_len += 1;
            }
            k += 1.0;
        }
        f
    }

    /// The same motion forecast again at `made_ns`.
    pub fn remade_at(&self, made_ns: u64) -> SineForecast {
        let mut f = SineForecast::new(
            made_ns,
            self.axis,
            self.amplitude_m,
            self.frequency_hz,
            self.phase_rad,
            self.t0_ns,
            self.delta_m,
            self.extrema_len.max(1),
        );
        f.locked = self.locked;
        f.latest = self.latest;
        f
    }

    /// The true displacement at `t_ns` (also the prediction).
    pub fn value(&self, t_ns: u64) -> [f64; 3] {
        let mut d = [0.0; 3];
        if self.axis < 3 {
            d[self.axis] = self.amplitude_m
                * (TAU * self.frequency_hz * elapsed_s(self.t0_ns, t_ns) + self.phase_rad).sin();
        }
        d
    }
}

impl MotionForecast for SineForecast {
    fn made_ns(&self) -> u64 {
        self.made_ns
    }

    fn is_locked(&self) -> bool {
        self.locked
    }

    fn extrema(&self) -> &[Extremum] {
        &self.extrema[..self.extrema_len]
    }

    fn mean_pose(&self) -> [f64; 6] {
        [0.0; 6]
    }

    fn pose(&self, t_ns: u64) -> Option<[f64; 6]> {
        let d = self.value(t_ns);
        let pose = [d[0], d[1], d[2], 0.0, 0.0, 0.0];
        pose.iter().all(|v| v.is_finite()).then_some(pose)
    }

    fn latest(&self) -> Option<LatestObservation> {
        self.latest
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::scoring::moved;

    #[test]
    fn the_6d_goal_is_the_scored_tissue_point_at_the_pose() {
        let centre = [0.0, 0.0, -0.1];
        let g = [0.004, 0.025, -0.1];
        let pose = Pose {
            x: 0.012,
            y: -0.004,
            z: 0.003,
            roll: 0.1,
            pitch: -0.15,
            yaw: 0.2,
        };
        let want = moved(&g, &pose, &centre);
        let got = TissueMotion::between(&[0.0; 6], &pose.to_array())
            .unwrap()
            .carry(&g, &centre);
        for i in 0..3 {
            assert!((got[i] - want[i]).abs() < 1e-12, "{got:?} vs {want:?}");
        }
        // Targets are given at the mean pose: the point at home g0 sits at moved(g0, mean)
        // then, and is carried to moved(g0, pose).
        let mean = Pose {
            x: 0.002,
            roll: -0.05,
            yaw: 0.03,
            ..Pose::ZERO
        };
        let at_mean = moved(&g, &mean, &centre);
        let got = TissueMotion::between(&mean.to_array(), &pose.to_array())
            .unwrap()
            .carry(&at_mean, &centre);
        for i in 0..3 {
            assert!((got[i] - want[i]).abs() < 1e-12, "{got:?} vs {want:?}");
        }
        // The translation-only correction misses by the rotation's lever arm.
        let d = TissueMotion::between(&[0.0; 6], &pose.to_array())
            .unwrap()
            .displacement();
        let naive: [f64; 3] = std::array::from_fn(|i| g[i] + d[i]);
        let off = (0..3)
            .map(|i| (naive[i] - want[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(off > 0.003, "{off}");
    }

    #[test]
    fn sine_extrema_alternate_with_exact_windows() {
        // 0.25 Hz, 10 mm on x, phase 0 at t0 = 1 s: max at 2 s, min at 4 s, …
        let f = SineForecast::new(1_500_000_000, 0, 0.01, 0.25, 0.0, 1_000_000_000, 0.001, 3);
        let e = f.extrema();
        assert_eq!(e.len(), 3);
        assert_eq!(e[0].t_ns, 2_000_000_000);
        assert_eq!(e[0].kind, ExtremumKind::Max);
        assert_eq!(e[1].t_ns, 4_000_000_000);
        assert_eq!(e[1].kind, ExtremumKind::Min);
        let half = (0.9f64).acos() / (TAU * 0.25);
        assert_eq!(e[0].window_ns[1] - e[0].t_ns, s_to_ns(half));
        let d = f.displacement(e[1].t_ns).unwrap();
        assert!((d[0] + 0.01).abs() < 1e-12 && d[1] == 0.0);
        assert!(
            SineForecast::new(0, 4, 0.01, 0.25, 0.0, 0, 0.001, 3)
                .extrema()
                .is_empty()
        );
    }
}
