//! The frequency figure: intermittent cutting at 5 mm amplitude from 0 to 0.35 Hz, the max
//! error of each trial against the frequency (one point per trial, as in the paper).

use serde::Serialize;

use super::Experiment;
use super::markdown::{Table, number, trial_cells, trial_header};
use super::plot::{self, Labels, Series, mode_color};
use super::report::{RenderError, Rendered};
use super::runner::Condition;
use super::setup::{lateral, with_motion};
use super::stats::round3;
use super::summary::{Summary, TrialOutcome, reported_error};
use crate::config::FirmwareConfig;
use crate::session::TrialResult;
use crate::sim::settings::SimSettings;
use crate::sync::Mode;

/// One condition per configured frequency, intermittent mode.
pub fn plan(cfg: &FirmwareConfig, sim: &SimSettings, trials: Option<u32>) -> Vec<Condition<f64>> {
    let e = &sim.experiments.frequency_sweep;
    e.frequencies_hz
        .iter()
        .map(|&hz| {
            Condition::cutting(
                format!("{hz}hz"),
                hz,
                with_motion(cfg, lateral(e.amplitude_m, hz)),
                sim.clone(),
                Mode::Intermittent,
                trials.unwrap_or(e.trials),
            )
        })
        .collect()
}

/// One trial of `frequency-sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SweepTrial {
    /// Platform frequency, Hz (0: no motion).
    pub frequency_hz: f64,
    #[serde(flatten)]
    pub outcome: TrialOutcome,
}

/// `frequency-sweep.json`: `{"amplitude_mm": 5.0, "mode": "intermittent", "trials":
/// [SweepTrial, …]}`, by frequency as configured, then trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SweepJson {
    pub amplitude_mm: f64,
    pub mode: Mode,
    pub trials: Vec<SweepTrial>,
}

pub fn render(
    conditions: &[Condition<f64>],
    results: &[Vec<TrialResult>],
) -> Result<Rendered, RenderError> {
    let e = &conditions[0].sim.experiments.frequency_sweep;
    let most = results.iter().map(Vec::len).max().unwrap_or(0);
    let mut header = trial_header("Frequency (Hz)", most);
    header.extend(["Finished".to_string(), "Mean Err (mm)".to_string()]);
    let mut table = Table::new(header);
    let mut trials = Vec::new();
    let mut points = Vec::new();
    for (cond, rs) in conditions.iter().zip(results) {
        let s = Summary::of(rs);
        let mut row = vec![format!("{:.2}", cond.param)];
        for (i, r) in rs.iter().enumerate() {
            row.extend(trial_cells(r));
            trials.push(SweepTrial {
                frequency_hz: cond.param,
                outcome: TrialOutcome::of(i, r),
            });
            points.extend(reported_error(r).map(|err| (cond.param, err)));
        }
        row.resize(1 + 3 * most, String::new());
        row.extend([
            format!("{}/{}", s.finished, s.trials),
            number(s.error_mean_mm, 2),
        ]);
        table.row(row);
    }
    let finished = points.len();
    let markdown = format!(
        "## {}: intermittent sync, {:.1} mm lateral motion (error against frequency)\n\n{}\n\
         {finished} of {} trials finished; unfinished trials have no error (N/A).\n",
        Experiment::FrequencySweep.name(),
        e.amplitude_m * 1e3,
        table.to_markdown(),
        trials.len(),
    );
    let title = format!(
        "Intermittent sync, {:.1} mm: max error per finished trial ({finished} of {})",
        e.amplitude_m * 1e3,
        trials.len()
    );
    let svg = plot::xy(
        Labels {
            title: &title,
            x: "platform frequency (Hz)",
            y: "max cut error (mm)",
        },
        &[Series {
            legend: None,
            color: mode_color(Mode::Intermittent),
            points,
            joined: false,
        }],
    )?;
    let json = SweepJson {
        amplitude_mm: round3(e.amplitude_m * 1e3),
        mode: Mode::Intermittent,
        trials,
    };
    Rendered::new(markdown, &json, svg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::summary::tests::{cutting_result, embedded};

    #[test]
    fn one_row_per_frequency_one_point_per_finished_trial() {
        let (cfg, sim) = embedded();
        let conditions = plan(&cfg, &sim, Some(1));
        assert_eq!(conditions.len(), 8);
        assert_eq!(conditions[3].key, "0.15hz");
        assert_eq!(
            conditions[0]
                .cfg
                .motion
                .resolve("sim-experiment")
                .map(|_| ()),
            Some(())
        );
        let results: Vec<Vec<TrialResult>> = conditions
            .iter()
            .map(|c| {
                vec![cutting_result(
                    Mode::Intermittent,
                    c.param < 0.3,
                    1.0 + c.param,
                    150.0,
                )]
            })
            .collect();
        let out = render(&conditions, &results).unwrap();
        assert!(
            out.markdown.contains("| 0.35           | No"),
            "{}",
            out.markdown
        );
        assert!(out.markdown.contains("6 of 8 trials finished"));
        let v: serde_json::Value = serde_json::from_str(&out.json).unwrap();
        assert_eq!(v["amplitude_mm"], 5.0);
        assert_eq!(v["trials"][1]["frequency_hz"], 0.05);
        assert_eq!(v["trials"][1]["max_error_mm"], 1.05);
        assert_eq!(v["trials"][7]["max_error_mm"], serde_json::Value::Null);
        assert_eq!(out.svg.matches("<circle").count(), 6);
    }
}
