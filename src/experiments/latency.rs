//! Full against intermittent synchronisation as the arm's command latency varies more: a
//! uniform latency of fixed mean and spreads from 0 to beyond the paper's 0.576 s, on both
//! the move and the servo path; the max cut error and the finish rate against the spread,
//! and the servo delay full mode learned from the measured pose (the arm applies commands in
//! the order sent, so a dense `servo_cp` stream settles near the longest latency, not the
//! mean).
//!
//! The paper argues this (full synchronisation "assumes that commands can be sent with
//! predictable latency") without a table of its own.

use serde::Serialize;

use super::markdown::{Table, controller, number};
use super::plot::{self, Labels, Series, mode_color};
use super::report::{RenderError, Rendered};
use super::runner::Condition;
use super::setup::{latency_range, lateral, with_latency, with_motion};
use super::stats::round3;
use super::summary::{Summary, TrialOutcome};
use super::{Experiment, mode_key};
use crate::config::FirmwareConfig;
use crate::session::TrialResult;
use crate::sim::settings::SimSettings;
use crate::sync::Mode;

const MODES: [Mode; 2] = [Mode::Full, Mode::Intermittent];

/// Per spread, one condition per controller.
pub fn plan(cfg: &FirmwareConfig, sim: &SimSettings, trials: Option<u32>) -> Vec<Condition<f64>> {
    let e = &sim.experiments.latency;
    let moving = with_motion(cfg, lateral(e.amplitude_m, e.frequency_hz));
    e.spreads_s
        .iter()
        .flat_map(|&spread| {
            let arm = with_latency(sim, e.mean_s, spread);
            MODES.map(|mode| {
                Condition::cutting(
                    format!("{}@{spread}s", mode_key(mode)),
                    spread,
                    moving.clone(),
                    arm.clone(),
                    mode,
                    trials.unwrap_or(e.trials),
                )
            })
        })
        .collect()
}

/// The condition a row of `latency.json` belongs to, at the start of every point and trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencyCondition {
    /// `"full"` or `"intermittent"`.
    pub mode: Mode,
    /// Width of the uniform command latency, s, and its ends.
    pub spread_s: f64,
    pub min_s: f64,
    pub max_s: f64,
}

/// One trial of `latency.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatencyTrial {
    #[serde(flatten)]
    pub condition: LatencyCondition,
    #[serde(flatten)]
    pub outcome: TrialOutcome,
}

/// One (mode, spread) point of `latency.json`: statistics of the max error over the
/// finished trials (`null` with none; the std needs two), the time over all.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatencyPoint {
    #[serde(flatten)]
    pub condition: LatencyCondition,
    pub trials: usize,
    pub finished: usize,
    pub finish_rate: f64,
    pub max_error_mm_mean: Option<f64>,
    pub max_error_mm_std: Option<f64>,
    pub time_s_mean: Option<f64>,
    /// Full mode: the mean of the servo delay learned by the end of each trial, s (`null` for
    /// intermittent, which streams no `servo_cp`, or when no trial learned it).
    pub servo_delay_s_mean: Option<f64>,
}

/// `latency.json`: `{"mean_s": 0.338, "points": [LatencyPoint, …], "trials": [LatencyTrial,
/// …]}`, by spread as configured, then mode (full, intermittent), then trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatencyJson {
    /// Mean command latency of every condition, s.
    pub mean_s: f64,
    pub points: Vec<LatencyPoint>,
    pub trials: Vec<LatencyTrial>,
}

pub fn render(
    conditions: &[Condition<f64>],
    results: &[Vec<TrialResult>],
) -> Result<Rendered, RenderError> {
    let e = &conditions[0].sim.experiments.latency;
    let mut header = vec!["Spread (s)".to_string(), "Latency (s)".to_string()];
    for mode in MODES {
        let who = controller(mode);
        header.extend([
            format!("{who} Finished"),
            format!("{who} Err (mm)"),
            format!("{who} Time (s)"),
        ]);
        if mode == Mode::Full {
            header.push(format!("{who} Delay (s)"));
        }
    }
    let mut table = Table::new(header);
    let mut points = Vec::new();
    let mut trials = Vec::new();
    // Per spread, its controllers in MODES order (as planned): one table row.
    let per_spread = MODES.len();
    for (conds, rss) in conditions
        .chunks(per_spread)
        .zip(results.chunks(per_spread))
    {
        let spread_s = conds[0].param;
        let (min_s, max_s) = latency_range(e.mean_s, spread_s);
        let (min_s, max_s) = (round3(min_s), round3(max_s));
        let mut row = vec![format!("{spread_s:.3}"), format!("{min_s:.3}–{max_s:.3}")];
        for (cond, rs) in conds.iter().zip(rss) {
            let condition = LatencyCondition {
                mode: cond.mode,
                spread_s,
                min_s,
                max_s,
            };
            let s = Summary::of(rs);
            row.extend([
                format!("{}/{}", s.finished, s.trials),
                number(s.error_mean_mm, 2),
                number(s.time_mean_s, 1),
            ]);
            let learned: Vec<f64> = rs
                .iter()
                .filter(|r| r.servo_delay.learned)
                .map(|r| r.servo_delay.delay_s)
                .collect();
            let servo_delay_s_mean = (cond.mode == Mode::Full && !learned.is_empty())
                .then(|| learned.iter().sum::<f64>() / learned.len() as f64);
            if cond.mode == Mode::Full {
                row.push(number(servo_delay_s_mean, 3));
            }
            points.push(LatencyPoint {
                condition,
                trials: s.trials,
                finished: s.finished,
                finish_rate: round3(s.finish_rate()),
                max_error_mm_mean: s.error_mean_mm.map(round3),
                max_error_mm_std: s.error_std_mm.map(round3),
                time_s_mean: s.time_mean_s.map(round3),
                servo_delay_s_mean: servo_delay_s_mean.map(round3),
            });
            trials.extend(rs.iter().enumerate().map(|(i, r)| LatencyTrial {
                condition,
                outcome: TrialOutcome::of(i, r),
            }));
        }
        table.row(row);
    }
    let series: Vec<Series> = MODES
        .into_iter()
        .map(|mode| Series {
            legend: Some(controller(mode).to_string()),
            color: mode_color(mode),
            points: points
                .iter()
                .filter(|p| p.condition.mode == mode)
                .filter_map(|p| p.max_error_mm_mean.map(|err| (p.condition.spread_s, err)))
                .collect(),
            joined: true,
        })
        .collect();
    let markdown = format!(
        "## {}: command latency uniform around {:.3} s, {:.1} mm lateral motion at {} Hz\n\n{}\n\
         Err: mean max cut error of the finished trials; Time: mean over all trials; Delay: \
         full mode's servo delay learned from the measured pose, mean over the trials.\n",
        Experiment::Latency.name(),
        e.mean_s,
        e.amplitude_m * 1e3,
        e.frequency_hz,
        table.to_markdown(),
    );
    let svg = plot::xy(
        Labels {
            title: "Max cut error against command-latency spread (finished trials)",
            x: "latency spread (s)",
            y: "mean max cut error (mm)",
        },
        &series,
    )?;
    let json = LatencyJson {
        mean_s: e.mean_s,
        points,
        trials,
    };
    Rendered::new(markdown, &json, svg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::summary::tests::{cutting_result, embedded};
    use crate::sync::ServoDelaySummary;

    #[test]
    fn one_row_per_spread_two_controllers_each() {
        let (cfg, sim) = embedded();
        let conditions = plan(&cfg, &sim, Some(1));
        assert_eq!(conditions.len(), 16);
        assert_eq!(conditions[13].key, "intermittent@0.576s");
        assert!(conditions.iter().all(|c| c.sim.arm.validate().is_ok()));
        let results: Vec<Vec<TrialResult>> = conditions
            .iter()
            .map(|c| {
                let mut r = cutting_result(
                    c.mode,
                    c.mode == Mode::Intermittent || c.param < 0.3,
                    1.0 + c.param,
                    100.0,
                );
                r.servo_delay = ServoDelaySummary {
                    delay_s: 0.3 + c.param,
                    learned: c.mode == Mode::Full,
                    samples: 100,
                    ..ServoDelaySummary::default()
                };
                vec![r]
            })
            .collect();
        let out = render(&conditions, &results).unwrap();
        assert!(
            out.markdown.contains("| 0.576      | 0.050–0.626 | 0/1"),
            "{}",
            out.markdown
        );
        let v: serde_json::Value = serde_json::from_str(&out.json).unwrap();
        assert_eq!(v["points"][13]["max_s"], 0.626);
        assert_eq!(
            v["points"][12]["max_error_mm_mean"],
            serde_json::Value::Null
        );
        assert_eq!(v["points"][12]["finish_rate"], 0.0);
        // Full mode's learned delay; intermittent learns none.
        assert_eq!(v["points"][12]["servo_delay_s_mean"], 0.876);
        assert_eq!(
            v["points"][13]["servo_delay_s_mean"],
            serde_json::Value::Null
        );
        let row = out
            .markdown
            .lines()
            .find(|l| l.starts_with("| 0.576"))
            .unwrap();
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        assert_eq!(cells[3..7], ["0/1", "N/A", "100.0", "0.876"], "{row}");
        assert_eq!(v["trials"].as_array().unwrap().len(), 16);
        assert!(out.svg.contains("Full Sync") && out.svg.contains("Int. Sync"));
    }
}
