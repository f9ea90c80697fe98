//! Forward kinematics: actuator values → pose, by Newton–Raphson on the IK equations with
//! the analytic Jacobian. Convergence tolerance and iteration limit are named parameters.

use nalgebra::Vector6;
use thiserror::Error;

use super::geometry::Platform;
use super::pose::Pose;
use super::{Actuators, LEGS};

/// Newton's stopping rule: converged when the largest actuator residual and the largest
/// pose step are both below `tolerance` (m or rad), within `max_iterations` steps. A step
/// that does not reduce the residual is halved, at most `max_step_halvings` times. When
/// Newton stalls far from the guess (a local minimum of the residual), FK walks from the
/// guess's actuator values to the target in `continuation_steps` equal steps instead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FkParams {
    pub tolerance: f64,
    pub max_iterations: u32,
    pub max_step_halvings: u32,
    pub continuation_steps: u32,
}

impl Default for FkParams {
    fn default() -> Self {
        FkParams {
            tolerance: 1e-12,
            max_iterations: 30,
            max_step_halvings: 20,
            continuation_steps: 16,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum FkError {
    #[error("actuator a{leg} is not finite")]
    NotFinite { leg: usize },
    #[error("leg {leg}: actuator value {value} outside [{min}, {max}]")]
    OutOfRange {
        leg: usize,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("no convergence after {iterations} iterations (residual {residual:.3e})")]
    NoConvergence { iterations: u32, residual: f64 },
    #[error("singular Jacobian after {iterations} iterations")]
    Singular { iterations: u32 },
}

impl Platform {
    /// The pose whose IK gives `q`, found by Newton's method from `guess`.
    pub fn forward(&self, q: &Actuators, guess: &Pose, params: FkParams) -> Result<Pose, FkError> {
        self.check_actuators(q)?;
        let direct = self.newton(q, guess, params);
        if direct.is_ok() || params.continuation_steps < 2 {
            return direct;
        }
        let Some(start) = self.unchecked_inverse(guess) else {
            return direct;
        };
        let mut pose = *guess;
        for k in 1..=params.continuation_steps {
            let f = f64::from(k) / f64::from(params.continuation_steps);
            let waypoint = std::array::from_fn(|i| start[i] + f * (q[i] - start[i]));
            pose = self
                .newton(&waypoint, &pose, params)
                .map_err(|_| direct.unwrap_err())?;
        }
        Ok(pose)
    }

    fn check_actuators(&self, q: &Actuators) -> Result<(), FkError> {
        let [min, max] = self.actuator.range();
        for (i, &v) in q.iter().enumerate() {
            if !v.is_finite() {
                return Err(FkError::NotFinite { leg: i + 1 });
            }
            if !(min..=max).contains(&v) {
                return Err(FkError::OutOfRange {
                    leg: i + 1,
                    value: v,
                    min,
                    max,
                });
            }
        }
        Ok(())
    }

    /// Damped Newton–Raphson from `guess`.
    fn newton(&self, q: &Actuators, guess: &Pose, params: FkParams) -> Result<Pose, FkError> {
        let mut pose = *guess;
        let Some(mut value) = self.unchecked_inverse(&pose) else {
            return Err(FkError::NoConvergence {
                iterations: 0,
                residual: f64::INFINITY,
            });
        };
        for iteration in 0..params.max_iterations {
            let error = Vector6::from(std::array::from_fn::<f64, LEGS, _>(|i| value[i] - q[i]));
            let Some(step) = self.jacobian_at(&pose, &value).lu().solve(&error) else {
                return Err(FkError::Singular {
                    iterations: iteration,
                });
            };
            if error.amax() < params.tolerance && step.amax() < params.tolerance {
                return Ok(pose);
            }
            (pose, value) = self
                .damped_step(&pose, &step, &error, q, params.max_step_halvings)
                .ok_or(FkError::NoConvergence {
                    iterations: iteration + 1,
                    residual: error.amax(),
                })?;
        }
        let residual = (0..LEGS)
            .map(|i| (value[i] - q[i]).abs())
            .fold(0.0, f64::max);
        Err(FkError::NoConvergence {
            iterations: params.max_iterations,
            residual,
        })
    }

    /// `pose − λ·step` for the largest λ in 1, ½, ¼, … at which every leg can be solved and
    /// the residual shrinks (always accepted once the residual is at rounding level).
    fn damped_step(
        &self,
        pose: &Pose,
        step: &Vector6<f64>,
        error: &Vector6<f64>,
        q: &Actuators,
        max_halvings: u32,
    ) -> Option<(Pose, Actuators)> {
        let from = pose.to_array();
        let limit = error.norm().max(1e-14);
        let mut lambda = 1.0;
        for _ in 0..=max_halvings {
            let next = Pose::from_array(std::array::from_fn(|k| from[k] - lambda * step[k]));
            if let Some(value) = next
                .is_finite()
                .then(|| self.unchecked_inverse(&next))
                .flatten()
            {
                let next_error = (0..LEGS)
                    .map(|i| (value[i] - q[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                if next_error < limit {
                    return Some((next, value));
                }
            }
            lambda *= 0.5;
        }
        None
    }

    /// Actuator values without range checks, for Newton's intermediate poses.
    fn unchecked_inverse(&self, pose: &Pose) -> Option<Actuators> {
        self.unchecked_values(&self.leg_vectors(pose)).ok()
    }
}
