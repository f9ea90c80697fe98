//! The multi-axis table: intermittent cutting under no motion, x only, 3-D translation and
//! 6-D translation and rotation (amplitude norms 25 mm and 15°, 0.2 Hz, every axis in
//! phase); the error's mean ± standard deviation over five trials.
//!
//! "Error" is the trial's max cut error, as in Table I (the paper's 1.66 mm for x only lies
//! within Table I's intermittent max errors, 1.12–2.70 mm); the mean error of a cut, pooled
//! over the trials, is given beside it.

use serde::Serialize;

use super::Experiment;
use super::markdown::{Table, mean_std};
use super::plot::{self, Bar, Labels, mode_color};
use super::report::{RenderError, Rendered};
use super::runner::Condition;
use super::setup::{all_axes, lateral, with_motion};
use super::stats::{mean, round3, std_dev};
use super::summary::{Summary, reported_error};
use crate::config::FirmwareConfig;
use crate::motion::SineSpec;
use crate::session::TrialResult;
use crate::sim::experiments_config::MultiAxisMotion;
use crate::sim::settings::SimSettings;
use crate::sync::Mode;

/// One condition per configured motion, intermittent mode.
pub fn plan(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    trials: Option<u32>,
) -> Vec<Condition<MultiAxisMotion>> {
    let e = &sim.experiments.multi_axis;
    e.motions
        .iter()
        .map(|&motion| {
            let spec = match motion {
                MultiAxisMotion::None => SineSpec::default(),
                MultiAxisMotion::X => lateral(e.amplitude_m, e.frequency_hz),
                MultiAxisMotion::ThreeD => all_axes(e.amplitude_m, 0.0, e.frequency_hz),
                MultiAxisMotion::SixD => all_axes(e.amplitude_m, e.rotation_rad, e.frequency_hz),
            };
            Condition::cutting(
                motion.name().to_string(),
                motion,
                with_motion(cfg, spec),
                sim.clone(),
                Mode::Intermittent,
                trials.unwrap_or(e.trials),
            )
        })
        .collect()
}

/// One motion's row of `multi-axis.json`. Statistics over the finished trials; `null` with
/// none (a standard deviation needs two values).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotionSummary {
    /// `"none"`, `"x"`, `"3d"` or `"6d"`.
    pub motion: MultiAxisMotion,
    pub trials: usize,
    pub finished: usize,
    /// Mean and sample standard deviation of the trials' max cut error, mm.
    pub max_error_mm_mean: Option<f64>,
    pub max_error_mm_std: Option<f64>,
    /// Mean and sample standard deviation of every cut's error, pooled, mm.
    pub cut_error_mm_mean: Option<f64>,
    pub cut_error_mm_std: Option<f64>,
}

/// One trial of `multi-axis.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MultiAxisTrial {
    pub motion: MultiAxisMotion,
    /// 1-based within the motion.
    pub trial: u32,
    pub finished: bool,
    /// Largest and mean cut error, mm; `null` when the trial did not finish.
    pub max_error_mm: Option<f64>,
    pub mean_cut_error_mm: Option<f64>,
    /// Simulated duration, s.
    pub time_s: f64,
    /// Why the trial ended early (`null` if it did not).
    pub stopped: Option<String>,
}

/// `multi-axis.json`: `{"motions": [MotionSummary, …], "trials": [MultiAxisTrial, …]}`, by
/// motion as configured, then trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MultiAxisJson {
    pub motions: Vec<MotionSummary>,
    pub trials: Vec<MultiAxisTrial>,
}

fn cut_errors(r: &TrialResult) -> Vec<f64> {
    r.cuts.iter().map(|c| c.error_mm).collect()
}

pub fn render(
    conditions: &[Condition<MultiAxisMotion>],
    results: &[Vec<TrialResult>],
) -> Result<Rendered, RenderError> {
    let mut table = Table::new(["Motion Mode", "Error (mm)", "Cut error (mm)", "Finished"]);
    let mut motions = Vec::new();
    let mut trials = Vec::new();
    let mut bars = Vec::new();
    for (cond, rs) in conditions.iter().zip(results) {
        let s = Summary::of(rs);
        let pooled: Vec<f64> = rs
            .iter()
            .filter(|r| r.finished)
            .flat_map(cut_errors)
            .collect();
        let (cut_mean, cut_std) = (mean(&pooled), std_dev(&pooled));
        table.row([
            cond.param.label().to_string(),
            mean_std(s.error_mean_mm, s.error_std_mm, 2),
            mean_std(cut_mean, cut_std, 2),
            format!("{}/{}", s.finished, s.trials),
        ]);
        motions.push(MotionSummary {
            motion: cond.param,
            trials: s.trials,
            finished: s.finished,
            max_error_mm_mean: s.error_mean_mm.map(round3),
            max_error_mm_std: s.error_std_mm.map(round3),
            cut_error_mm_mean: cut_mean.map(round3),
            cut_error_mm_std: cut_std.map(round3),
        });
        for (i, r) in rs.iter().enumerate() {
            trials.push(MultiAxisTrial {
                motion: cond.param,
                trial: i as u32 + 1,
                finished: r.finished,
                max_error_mm: reported_error(r).map(round3),
                mean_cut_error_mm: mean(&cut_errors(r)).filter(|_| r.finished).map(round3),
                time_s: round3(r.time_s),
                stopped: r.stopped.as_ref().map(ToString::to_string),
            });
        }
        bars.push(Bar {
            label: cond.param.label().to_string(),
            color: mode_color(Mode::Intermittent),
            value: s.error_mean_mm,
            spread: s.error_std_mm,
        });
    }
    let e = &conditions[0].sim.experiments.multi_axis;
    let markdown = format!(
        "## {}: intermittent sync, {:.1} mm / {:.1}° amplitude norms at {} Hz\n\n{}\n\
         Error: the trials' max cut error, mean +/- std over the finished trials; cut error: \
         every cut of those trials, pooled.\n",
        Experiment::MultiAxis.name(),
        e.amplitude_m * 1e3,
        e.rotation_rad.to_degrees(),
        e.frequency_hz,
        table.to_markdown(),
    );
    let svg = plot::bars(
        Labels {
            title: "Intermittent sync: max cut error by motion (mean ± std)",
            x: "motion",
            y: "max cut error (mm)",
        },
        &bars,
    )?;
    Rendered::new(markdown, &MultiAxisJson { motions, trials }, svg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::summary::tests::{cutting_result, embedded};

    #[test]
    fn rows_are_the_papers_motion_modes_with_mean_and_std() {
        let (cfg, sim) = embedded();
        let conditions = plan(&cfg, &sim, Some(2));
        let keys: Vec<&str> = conditions.iter().map(|c| c.key.as_str()).collect();
        assert_eq!(keys, ["none", "x", "3d", "6d"]);
        let results: Vec<Vec<TrialResult>> = conditions
            .iter()
            .map(|_| {
                vec![
                    cutting_result(Mode::Intermittent, true, 1.0, 150.0),
                    cutting_result(Mode::Intermittent, true, 3.0, 170.0),
                ]
            })
            .collect();
        let out = render(&conditions, &results).unwrap();
        assert!(
            out.markdown
                .contains("| X Only             | 2.00 +/- 1.41 |"),
            "{}",
            out.markdown
        );
        let v: serde_json::Value = serde_json::from_str(&out.json).unwrap();
        assert_eq!(v["motions"][3]["motion"], "6d");
        assert_eq!(v["motions"][0]["max_error_mm_mean"], 2.0);
        assert_eq!(v["motions"][0]["cut_error_mm_mean"], 1.5);
        assert_eq!(v["trials"][1]["mean_cut_error_mm"], 2.25);
        assert!(out.svg.contains("6D Trans. and Rot."));
    }
}
