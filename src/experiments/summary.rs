//! What the tables say about a set of trials of one condition: how many finished, their
//! reported max error and their time. A max error is reported only for a finished trial,
//! as in the paper's tables (N/A otherwise).

use serde::Serialize;

use super::stats::{mean, round3, std_dev};
use crate::session::TrialResult;

/// The max cut error a table reports for a trial: `None` unless it finished.
pub fn reported_error(r: &TrialResult) -> Option<f64> {
    r.max_error_mm.filter(|_| r.finished)
}

/// The end of a cutting trial's row in the JSON reports (after what the condition varies),
/// flattened into it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrialOutcome {
    /// 1-based within the condition.
    pub trial: u32,
    pub finished: bool,
    /// Largest cut error, mm; `null` when the trial did not finish.
    pub max_error_mm: Option<f64>,
    /// Simulated duration, s.
    pub time_s: f64,
    /// Why the trial ended early (`null` if it did not).
    pub stopped: Option<String>,
}

impl TrialOutcome {
    /// Trial `index` (0-based) of its condition, rounded as the JSON reports carry it.
    pub fn of(index: usize, r: &TrialResult) -> TrialOutcome {
        TrialOutcome {
            trial: index as u32 + 1,
            finished: r.finished,
            max_error_mm: reported_error(r).map(round3),
            time_s: round3(r.time_s),
            stopped: r.stopped.as_ref().map(ToString::to_string),
        }
    }
}

/// A condition's trials, summarised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    pub trials: usize,
    pub finished: usize,
    /// Over the finished trials.
    pub error_mean_mm: Option<f64>,
    pub error_std_mm: Option<f64>,
    /// Over every trial.
    pub time_mean_s: Option<f64>,
}

impl Summary {
    pub fn of(trials: &[TrialResult]) -> Summary {
        let errors: Vec<f64> = trials.iter().filter_map(reported_error).collect();
        let times: Vec<f64> = trials.iter().map(|r| r.time_s).collect();
        Summary {
            trials: trials.len(),
            finished: trials.iter().filter(|r| r.finished).count(),
            error_mean_mm: mean(&errors),
            error_std_mm: std_dev(&errors),
            time_mean_s: mean(&times),
        }
    }

    /// Finished over trials, in [0, 1]; 0 without trials.
    pub fn finish_rate(&self) -> f64 {
        if self.trials == 0 {
            0.0
        } else {
            self.finished as f64 / self.trials as f64
        }
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::session::{Cut, Task};
    use crate::sync::Mode;

    /// The embedded firmware config and the simulator's settings for it.
    pub fn embedded() -> (
        crate::config::FirmwareConfig,
        crate::sim::settings::SimSettings,
    ) {
        let cfg = crate::config::FirmwareConfig::embedded_default().unwrap();
        let sim = crate::sim::settings::SimSettings::embedded(&cfg).unwrap();
        (cfg, sim)
    }

    /// A cutting trial result with the given outcome, for the report tests.
    pub fn cutting_result(
        mode: Mode,
        finished: bool,
        max_error_mm: f64,
        time_s: f64,
    ) -> TrialResult {
        TrialResult {
            task: Task::Cutting,
            mode,
            finished,
            stopped: None,
            cuts: vec![
                Cut {
                    t_s: time_s / 2.0,
                    error_mm: max_error_mm / 2.0,
                },
                Cut {
                    t_s: time_s,
                    error_mm: max_error_mm,
                },
            ],
            max_error_mm: Some(max_error_mm),
            grasps: Vec::new(),
            inclusions: 0,
            removed: 0,
            time_s,
            servo_delay: Default::default(),
            holds: 0,
            no_window: None,
        }
    }

    #[test]
    fn errors_count_only_for_finished_trials() {
        let trials = [
            cutting_result(Mode::Full, true, 2.0, 100.0),
            cutting_result(Mode::Full, false, 12.0, 50.0),
            cutting_result(Mode::Full, true, 4.0, 90.0),
        ];
        assert_eq!(reported_error(&trials[1]), None);
        let s = Summary::of(&trials);
        assert_eq!((s.trials, s.finished), (3, 2));
        assert_eq!(s.error_mean_mm, Some(3.0));
        assert_eq!(s.time_mean_s, Some(80.0));
        assert!((s.finish_rate() - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(Summary::of(&[]).finish_rate(), 0.0);
    }
}
