//! Debridement: remove each inclusion by grasping it (synchronised: the grasp happens on the
//! tissue), lifting it, dropping it at a fixed place and opening the jaw (not synchronised),
//! retrying a missed inclusion, with at most `max_attempts` grasps in all.
//!
//! Whether a grasp held is known only after the attempt (the camera sees the inclusion still
//! there, or the simulator says so): the driver reports it with [`Debridement::record`] and
//! asks for the next attempt.

use super::config::DebridementConfig;
use crate::sync::Step;
use thiserror::Error;

/// Steps of one attempt.
pub const ATTEMPT_STEPS: usize = 5;

/// One grasp attempt on inclusion `inclusion`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Attempt {
    pub inclusion: usize,
    /// Open, grasp (synchronised), lift, drop-off, open.
    pub steps: [Step; ATTEMPT_STEPS],
}

/// A result the task cannot accept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum TaskError {
    #[error("result for inclusion {got}, but the current attempt is on {expected:?}")]
    WrongInclusion { expected: Option<usize>, got: usize },
}

/// The trial so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DebridementOutcome {
    pub attempts: u32,
    pub removed: usize,
    pub inclusions: usize,
    /// Every inclusion removed within the attempt budget.
    pub finished: bool,
}

/// The debridement trial's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Debridement {
    cfg: DebridementConfig,
    removed: Vec<bool>,
    attempts: u32,
}

impl Debridement {
    /// `cfg` should have passed [`DebridementConfig::validate`]; an empty layout is finished.
    pub fn new(cfg: DebridementConfig) -> Debridement {
        Debridement {
            removed: vec![false; cfg.inclusions_m.len()],
            cfg,
            attempts: 0,
        }
    }

    fn current(&self) -> Option<usize> {
        if self.attempts >= self.cfg.max_attempts {
            return None;
        }
        self.removed.iter().position(|r| !r)
    }

    /// The next attempt, or `None` when every inclusion is out or the budget is spent. The same
    /// inclusion is offered again until it is removed.
    pub fn next_attempt(&self) -> Option<Attempt> {
        let inclusion = self.current()?;
        let target = self.cfg.inclusions_m[inclusion];
        Some(Attempt {
            inclusion,
            steps: [
                Step::Jaw {
                    angle_rad: self.cfg.jaw_open_rad,
                },
                Step::Tissue {
                    target,
                    jaw_rad: Some(self.cfg.jaw_closed_rad),
                },
                Step::Offset {
                    delta: [0.0, 0.0, self.cfg.lift_m],
                },
                Step::Fixed {
                    goal: self.cfg.drop_m,
                },
                Step::Jaw {
                    angle_rad: self.cfg.jaw_open_rad,
                },
            ],
        })
    }

    /// Reports the attempt on `inclusion` as done, `removed` telling whether the inclusion came
    /// out.
    pub fn record(&mut self, inclusion: usize, removed: bool) -> Result<(), TaskError> {
        let expected = self.current();
        if expected != Some(inclusion) {
            return Err(TaskError::WrongInclusion {
                expected,
                got: inclusion,
            });
        }
        self.attempts += 1;
        self.removed[inclusion] = removed;
        Ok(())
    }

    pub fn outcome(&self) -> DebridementOutcome {
        let removed = self.removed.iter().filter(|r| **r).count();
        DebridementOutcome {
            attempts: self.attempts,
            removed,
            inclusions: self.removed.len(),
            finished: removed == self.removed.len(),
        }
    }
}
