//! Table I: a 50 mm line cut under 25 mm lateral motion at 0.2 Hz, four trials of each of
//! the three controllers; finish, max error and time per trial.

use serde::Serialize;

use super::Experiment;
use super::markdown::{Table, controller, trial_cells, trial_header};
use super::plot::{self, Labels, Series, mode_color};
use super::recording::Recording;
use super::report::{RenderError, Rendered};
use super::runner::{Condition, Moving};
use super::stats::round3;
use super::summary::{Summary, reported_error};
use crate::config::FirmwareConfig;
use crate::session::{Task, TrialResult};
use crate::sim::settings::SimSettings;
use crate::sync::Mode;

const MODES: [Mode; 3] = [Mode::None, Mode::Full, Mode::Intermittent];

/// One condition per controller, all under the configured lateral motion.
pub fn plan(cfg: &FirmwareConfig, sim: &SimSettings, trials: Option<u32>) -> Vec<Condition<()>> {
    let e = &sim.experiments.cutting;
    let trials = trials.unwrap_or(e.trials);
    let motion = Moving::Lateral(e.amplitude_m, e.frequency_hz);
    Condition::per_mode_moving(cfg, sim, &MODES, Task::Cutting, trials, motion)
}

/// As [`plan`], the platform playing `recording` instead (`sim cutting --motion`).
pub fn plan_on(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    trials: Option<u32>,
    recording: &Recording,
) -> Vec<Condition<()>> {
    let trials = trials.unwrap_or(sim.experiments.cutting.trials);
    let motion = Moving::Recording(recording);
    Condition::per_mode_moving(cfg, sim, &MODES, Task::Cutting, trials, motion)
}

/// One trial of `cutting.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CuttingTrial {
    /// `"none"`, `"full"` or `"intermittent"`.
    pub mode: Mode,
    /// 1-based within the mode.
    pub trial: u32,
    pub finished: bool,
    /// Largest cut error, mm; `null` when the trial did not finish.
    pub max_error_mm: Option<f64>,
    /// Simulated duration, s.
    pub time_s: f64,
    /// On a recording (`--motion`): seconds into it the trial started at.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub offset_s: Option<f64>,
}

/// `cutting.json`: `{"trials": [CuttingTrial, …]}`, by mode (none, full, intermittent),
/// then trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CuttingJson {
    pub trials: Vec<CuttingTrial>,
}

/// "finished k/n, mean max error …, mean time …" for one controller.
fn summary_text(s: &Summary) -> String {
    let mut text = format!("finished {}/{}", s.finished, s.trials);
    if let Some(e) = s.error_mean_mm {
        text.push_str(&format!(", mean max error {e:.2} mm"));
    }
    if let Some(t) = s.time_mean_s {
        text.push_str(&format!(", mean time {t:.1} s"));
    }
    text
}

/// The paper's comparison: how much lower intermittent's max error is than full's, at how
/// many times the time (`None` unless both have a finished trial).
fn comparison(full: &Summary, intermittent: &Summary) -> Option<String> {
    let ratio = full.error_mean_mm? / intermittent.error_mean_mm?;
    let time = intermittent.time_mean_s? / full.time_mean_s?;
    Some(format!(
        "Intermittent vs full: max error {ratio:.1}× lower, at {time:.1}× the time."
    ))
}

pub fn render(
    conditions: &[Condition<()>],
    results: &[Vec<TrialResult>],
) -> Result<Rendered, RenderError> {
    let cfg = &conditions[0].cfg;
    let e = &conditions[0].sim.experiments.cutting;
    let most = results.iter().map(Vec::len).max().unwrap_or(0);
    let mut table = Table::new(trial_header("Controller", most));
    let mut trials = Vec::new();
    let mut series = Vec::new();
    let mut summaries = Vec::new();
    for (cond, rs) in conditions.iter().zip(results) {
        table.row(
            std::iter::once(controller(cond.mode).to_string())
                .chain(rs.iter().flat_map(trial_cells)),
        );
        for (i, r) in rs.iter().enumerate() {
            trials.push(CuttingTrial {
                mode: cond.mode,
                trial: i as u32 + 1,
                finished: r.finished,
                max_error_mm: reported_error(r).map(round3),
                time_s: round3(r.time_s),
                offset_s: cond.offset_s(i),
            });
            series.push(Series {
                legend: (i == 0).then(|| controller(cond.mode).to_string()),
                color: mode_color(cond.mode),
                points: r.cuts.iter().map(|c| (c.t_s, c.error_mm)).collect(),
                joined: true,
            });
        }
        summaries.push((cond.mode, Summary::of(rs)));
    }
    let motion = conditions[0].motion_text(|| {
        format!(
            "{:.1} mm lateral motion at {} Hz (Table I)",
            e.amplitude_m * 1e3,
            e.frequency_hz
        )
    });
    let mut markdown = format!(
        "## {}: {:.0} mm line, {motion}\n\n{}\n",
        Experiment::Cutting.name(),
        cfg.tasks.cutting.length_m * 1e3,
        table.to_markdown()
    );
    for (mode, s) in &summaries {
        markdown.push_str(&format!("- {}: {}\n", controller(*mode), summary_text(s)));
    }
    let of = |m: Mode| summaries.iter().find(|(mode, _)| *mode == m).map(|p| p.1);
    if let (Some(full), Some(int)) = (of(Mode::Full), of(Mode::Intermittent))
        && let Some(text) = comparison(&full, &int)
    {
        markdown.push_str(&format!("\n{text}\n"));
    }
    let svg = plot::xy(
        Labels {
            title: "Cutting: error of each cut (one line per trial)",
            x: "time (s)",
            y: "cut error (mm)",
        },
        &series,
    )?;
    Rendered::new(markdown, &CuttingJson { trials }, svg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::summary::tests::{cutting_result, embedded};

    #[test]
    fn the_table_json_and_summary_have_the_papers_layout() {
        let (cfg, sim) = embedded();
        let conditions = plan(&cfg, &sim, Some(2));
        assert_eq!(conditions.len(), 3);
        assert!(conditions.iter().all(|c| c.trials == 2));
        let results: Vec<Vec<TrialResult>> = MODES
            .iter()
            .map(|&m| {
                vec![
                    cutting_result(m, m != Mode::None, 2.0, 100.0),
                    cutting_result(m, m == Mode::Intermittent, 1.0, 180.0),
                ]
            })
            .collect();
        let out = render(&conditions, &results).unwrap();
        let lines: Vec<&str> = out.markdown.lines().collect();
        assert!(
            lines[0].starts_with("## cutting: 50 mm line, 25.0 mm"),
            "{}",
            out.markdown
        );
        assert!(lines[2].starts_with("| Controller | Trial 1 Finish | Trial 1 Err (mm) |"));
        assert!(
            lines[4].starts_with("| No Sync    | No             | N/A "),
            "{}",
            lines[4]
        );
        assert!(lines[6].contains("| Yes            | 2.00             | 100.00"));
        assert!(
            out.markdown
                .contains("- Int. Sync: finished 2/2, mean max error 1.50 mm")
        );
        assert!(
            out.markdown
                .contains("max error 1.3× lower, at 1.0× the time")
        );
        let v: serde_json::Value = serde_json::from_str(&out.json).unwrap();
        let trials = v["trials"].as_array().unwrap();
        assert_eq!(trials.len(), 6);
        assert_eq!(
            trials[2],
            serde_json::json!({"mode": "full", "trial": 1, "finished": true,
                "max_error_mm": 2.0, "time_s": 100.0})
        );
        assert_eq!(trials[3]["max_error_mm"], serde_json::Value::Null);
        assert!(out.svg.contains("Full Sync"));
    }
}
