//! The debridement table: ten trials of clearing ten inclusions with at most twenty grasps,
//! under 12.5 mm motion at 0.5 Hz, without synchronisation and with intermittent; per trial
//! finish, attempted and successful grasps (the paper's layout), and per controller the
//! success rate of a grasp and the grasps per minute.

use serde::Serialize;

use super::Experiment;
use super::markdown::{Table, controller, finish};
use super::plot::{self, Bar, Labels, mode_color};
use super::recording::Recording;
use super::report::{RenderError, Rendered};
use super::runner::{Condition, Moving};
use super::stats::round3;
use crate::config::FirmwareConfig;
use crate::session::{Task, TrialResult};
use crate::sim::settings::SimSettings;
use crate::sync::Mode;

const MODES: [Mode; 2] = [Mode::None, Mode::Intermittent];

/// One condition per controller, under the configured motion.
pub fn plan(cfg: &FirmwareConfig, sim: &SimSettings, trials: Option<u32>) -> Vec<Condition<()>> {
    let e = &sim.experiments.debridement;
    let trials = trials.unwrap_or(e.trials);
    let motion = Moving::Lateral(e.amplitude_m, e.frequency_hz);
    Condition::per_mode_moving(cfg, sim, &MODES, Task::Debridement, trials, motion)
}

/// As [`plan`], the platform playing `recording` instead (`sim debridement --motion`).
pub fn plan_on(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    trials: Option<u32>,
    recording: &Recording,
) -> Vec<Condition<()>> {
    let trials = trials.unwrap_or(sim.experiments.debridement.trials);
    let motion = Moving::Recording(recording);
    Condition::per_mode_moving(cfg, sim, &MODES, Task::Debridement, trials, motion)
}

/// One trial of `debridement.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DebridementTrial {
    /// `"none"` or `"intermittent"`.
    pub mode: Mode,
    /// 1-based within the mode.
    pub trial: u32,
    /// Every inclusion removed within the attempt budget.
    pub finished: bool,
    pub attempted: usize,
    pub successful: usize,
    /// Inclusions on the phantom.
    pub inclusions: usize,
    /// Simulated duration, s.
    pub time_s: f64,
    /// Why the trial ended early (`null` if it did not; running out of attempts is not
    /// ending early).
    pub stopped: Option<String>,
    /// On a recording (`--motion`): seconds into it the trial started at.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub offset_s: Option<f64>,
}

/// One controller's totals in `debridement.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DebridementSummary {
    pub mode: Mode,
    pub trials: usize,
    pub finished: usize,
    /// Grasps over all trials.
    pub attempted: usize,
    pub successful: usize,
    /// successful / attempted (`null` without grasps); the paper: 0.62 none, 0.80
    /// intermittent.
    pub success_rate: Option<f64>,
    /// attempted / total minutes (`null` without time); the paper: 10.1 none, 7.2
    /// intermittent.
    pub grasps_per_minute: Option<f64>,
}

/// `debridement.json`: `{"modes": [DebridementSummary, …], "trials": [DebridementTrial, …]}`,
/// by mode (none, intermittent), then trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DebridementJson {
    pub modes: Vec<DebridementSummary>,
    pub trials: Vec<DebridementTrial>,
}

fn successful(r: &TrialResult) -> usize {
    r.grasps.iter().filter(|g| g.success).count()
}

fn summarise(mode: Mode, rs: &[TrialResult]) -> DebridementSummary {
    let attempted: usize = rs.iter().map(|r| r.grasps.len()).sum();
    let good: usize = rs.iter().map(successful).sum();
    let minutes: f64 = rs.iter().map(|r| r.time_s).sum::<f64>() / 60.0;
    DebridementSummary {
        mode,
        trials: rs.len(),
        finished: rs.iter().filter(|r| r.finished).count(),
        attempted,
        successful: good,
        success_rate: (attempted > 0).then(|| round3(good as f64 / attempted as f64)),
        grasps_per_minute: (minutes > 0.0).then(|| round3(attempted as f64 / minutes)),
    }
}

pub fn render(
    conditions: &[Condition<()>],
    results: &[Vec<TrialResult>],
) -> Result<Rendered, RenderError> {
    let mut header = vec!["Trial".to_string()];
    for c in conditions {
        let who = controller(c.mode);
        header.extend([
            format!("{who} Finish"),
            format!("{who} Attempted"),
            format!("{who} Successful"),
        ]);
    }
    let mut table = Table::new(header);
    let most = results.iter().map(Vec::len).max().unwrap_or(0);
    for i in 0..most {
        let mut row = vec![(i + 1).to_string()];
        for rs in results {
            match rs.get(i) {
                Some(r) => row.extend([
                    finish(r.finished).to_string(),
                    r.grasps.len().to_string(),
                    successful(r).to_string(),
                ]),
                None => row.extend([String::new(), String::new(), String::new()]),
            }
        }
        table.row(row);
    }
    let mut modes = Vec::new();
    let mut trials = Vec::new();
    let mut bars = Vec::new();
    for (cond, rs) in conditions.iter().zip(results) {
        let s = summarise(cond.mode, rs);
        bars.push(Bar {
            label: controller(cond.mode).to_string(),
            color: mode_color(cond.mode),
            value: s.success_rate.map(|r| r * 100.0),
            spread: None,
        });
        modes.push(s);
        for (i, r) in rs.iter().enumerate() {
            trials.push(DebridementTrial {
                mode: cond.mode,
                trial: i as u32 + 1,
                finished: r.finished,
                attempted: r.grasps.len(),
                successful: successful(r),
                inclusions: r.inclusions,
                time_s: round3(r.time_s),
                stopped: r.stopped.as_ref().map(ToString::to_string),
                offset_s: cond.offset_s(i),
            });
        }
    }
    let cfg = &conditions[0].cfg;
    let e = &conditions[0].sim.experiments.debridement;
    let motion = conditions[0].motion_text(|| {
        format!(
            "{:.1} mm motion at {} Hz",
            e.amplitude_m * 1e3,
            e.frequency_hz
        )
    });
    let mut markdown = format!(
        "## {}: {} inclusions, at most {} grasps, {motion}\n\n{}\n",
        Experiment::Debridement.name(),
        cfg.tasks.debridement.inclusions_m.len(),
        cfg.tasks.debridement.max_attempts,
        table.to_markdown(),
    );
    for s in &modes {
        let rate = s.success_rate.map_or("no grasps".to_string(), |r| {
            format!("{:.0}% of grasps successful", r * 100.0)
        });
        let pace = s
            .grasps_per_minute
            .map_or(String::new(), |g| format!(", {g:.1} grasps per minute"));
        markdown.push_str(&format!(
            "- {}: finished {}/{}, {rate}{pace}\n",
            controller(s.mode),
            s.finished,
            s.trials
        ));
    }
    let svg = plot::bars(
        Labels {
            title: "Debridement: successful grasps",
            x: "controller",
            y: "grasps successful (%)",
        },
        &bars,
    )?;
    Rendered::new(markdown, &DebridementJson { modes, trials }, svg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::summary::tests::embedded;
    use crate::session::Grasp;

    fn result(mode: Mode, outcomes: &[bool], time_s: f64) -> TrialResult {
        let grasps: Vec<Grasp> = outcomes
            .iter()
            .enumerate()
            .map(|(i, &success)| Grasp {
                inclusion: i,
                t_s: i as f64,
                error_mm: 1.0,
                success,
            })
            .collect();
        let removed = outcomes.iter().filter(|s| **s).count();
        TrialResult {
            task: Task::Debridement,
            mode,
            finished: removed == 2,
            stopped: None,
            cuts: Vec::new(),
            max_error_mm: None,
            grasps,
            inclusions: 2,
            removed,
            time_s,
            servo_delay: Default::default(),
            holds: 0,
            no_window: None,
        }
    }

    #[test]
    fn the_papers_columns_rate_and_pace() {
        let (cfg, sim) = embedded();
        let conditions = plan(&cfg, &sim, Some(2));
        assert_eq!(conditions.len(), 2);
        let results = vec![
            vec![
                result(Mode::None, &[false, true, false], 60.0),
                result(Mode::None, &[true, true], 60.0),
            ],
            vec![
                result(Mode::Intermittent, &[true, true], 30.0),
                result(Mode::Intermittent, &[true, false, true], 90.0),
            ],
        ];
        let out = render(&conditions, &results).unwrap();
        let lines: Vec<&str> = out.markdown.lines().collect();
        assert!(lines[2].starts_with("| Trial | No Sync Finish | No Sync Attempted |"));
        assert!(
            lines[4].starts_with("| 1     | No             | 3 "),
            "{}",
            lines[4]
        );
        assert!(
            out.markdown.contains(
                "- No Sync: finished 1/2, 60% of grasps successful, 2.5 grasps per minute"
            ),
            "{}",
            out.markdown
        );
        let v: serde_json::Value = serde_json::from_str(&out.json).unwrap();
        assert_eq!(v["modes"][1]["success_rate"], 0.8);
        assert_eq!(v["modes"][1]["grasps_per_minute"], 2.5);
        assert_eq!(v["trials"][3]["attempted"], 3);
        assert_eq!(v["trials"][3]["mode"], "intermittent");
        assert!(out.svg.contains("Int. Sync"));
    }
}
