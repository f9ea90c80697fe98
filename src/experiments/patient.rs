//! `sim patient --traces DIR`: cutting with the platform playing each patient trace of a
//! directory (its `*.txt` files, IntERAct format, sorted by name, with the format's default
//! axis map and origin), each of the three controllers, `[experiments.patient] trials` each,
//! every trial from a seeded offset into the trace (see [`super::recording`]).
//!
//! A trace that cannot be played (unreadable, malformed, beyond the platform's workspace or
//! velocity limits, too short) is a row saying why it was skipped: a run over a directory
//! reports every trace it could run. Only a directory with no trace that can run is an error.

use std::path::Path;

use serde::Serialize;
use thiserror::Error;

use super::markdown::{Table, controller, number};
use super::plot::{self, Bar, Labels, mode_color};
use super::recording::{Recording, on_recording};
use super::report::{RenderError, Rendered};
use super::runner::Condition;
use super::stats::round3;
use super::summary::{Summary, TrialOutcome};
use crate::config::FirmwareConfig;
use crate::motion::{PlaybackFormat, PlaybackSpec};
use crate::session::{Stopped, Task, TrialResult};
use crate::sim::settings::SimSettings;
use crate::sync::Mode;

const MODES: [Mode; 3] = [Mode::None, Mode::Full, Mode::Intermittent];

/// The file name ending that marks a trace.
const TRACE_EXTENSION: &str = "txt";

/// The directory cannot be used.
#[derive(Debug, Error)]
pub enum TracesError {
    #[error("--traces {dir}: {reason}")]
    Dir { dir: String, reason: String },
    #[error("--traces {dir}: no trace could run: {reasons}")]
    NoneRan { dir: String, reasons: String },
}

/// A trace that was not run, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Skipped {
    pub trace: String,
    pub reason: String,
}

/// The traces of `dir` that can run (checked, with `trials` offsets each) and those that
/// cannot, each in name order.
pub fn load(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    dir: &Path,
    run_seed: u64,
    trials: u32,
) -> Result<(Vec<Recording>, Vec<Skipped>), TracesError> {
    let failed = |reason: String| TracesError::Dir {
        dir: dir.display().to_string(),
        reason,
    };
    let entries = std::fs::read_dir(dir).map_err(|e| failed(format!("cannot read: {e}")))?;
    let mut files = Vec::new();
    for entry in entries {
        let path = entry
            .map_err(|e| failed(format!("cannot read: {e}")))?
            .path();
        if path.is_file() && path.extension().is_some_and(|e| e == TRACE_EXTENSION) {
            files.push(path);
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(failed(format!("no trace files (*.{TRACE_EXTENSION})")));
    }
    let mut ran = Vec::new();
    let mut skipped = Vec::new();
    for path in files {
        let spec = PlaybackSpec::of(&path.display().to_string(), PlaybackFormat::Interact);
        match Recording::load(
            cfg,
            sim.experiments.recording_tail_s,
            &spec,
            "patient",
            run_seed,
            trials,
        ) {
            Ok(r) => ran.push(r),
            Err(e) => skipped.push(Skipped {
                trace: file_name(&path),
                reason: e.to_string(),
            }),
        }
    }
    if ran.is_empty() {
        let reasons: Vec<&str> = skipped.iter().map(|s| s.reason.as_str()).collect();
        return Err(TracesError::NoneRan {
            dir: dir.display().to_string(),
            reasons: reasons.join("; "),
        });
    }
    Ok((ran, skipped))
}

fn file_name(path: &Path) -> String {
    path.file_name().map_or(path.display().to_string(), |n| {
        n.to_string_lossy().into_owned()
    })
}

/// Per trace, one condition per controller, keyed `TRACE:MODE`; the parameter is the trace.
pub fn plan(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    trials: Option<u32>,
    recordings: &[Recording],
) -> Vec<Condition<String>> {
    let trials = trials.unwrap_or(sim.experiments.patient.trials);
    recordings
        .iter()
        .flat_map(|r| {
            let per_mode = Condition::per_mode(cfg, sim, &MODES, Task::Cutting, trials)
                .into_iter()
                .map(|c| {
                    let key = format!("{}:{}", r.name, c.key);
                    Condition::cutting(key, r.name.clone(), c.cfg, c.sim, c.mode, c.trials)
                })
                .collect();
            on_recording(per_mode, r)
        })
        .collect()
}

/// One controller on one trace in `patient.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PatientMode {
    pub mode: Mode,
    pub trials: usize,
    pub finished: usize,
    /// Over finished trials, mm (`null` if none finished).
    pub max_error_mm_mean: Option<f64>,
    pub max_error_mm_std: Option<f64>,
    /// Over every trial, s.
    pub time_s_mean: Option<f64>,
}

/// One trial in `patient.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PatientTrial {
    pub mode: Mode,
    /// Seconds into the trace the trial started at.
    pub offset_s: f64,
    #[serde(flatten)]
    pub outcome: TrialOutcome,
}

/// One trace in `patient.json`: run (`modes`, `trials`) or skipped (`skipped`, the reason).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PatientTrace {
    pub trace: String,
    /// From the first row to the last, s (`null` when skipped).
    pub length_s: Option<f64>,
    pub skipped: Option<String>,
    pub modes: Vec<PatientMode>,
    pub trials: Vec<PatientTrial>,
}

/// `patient.json`: `{"traces": [PatientTrace, …]}` in name order, run and skipped together.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PatientJson {
    pub traces: Vec<PatientTrace>,
}

/// Distinct reasons the unfinished trials of `cond` stopped, e.g. "the trace ended ×2".
fn stop_reasons(cond: &Condition<String>, rs: &[TrialResult]) -> String {
    let mut reasons: Vec<(String, usize)> = Vec::new();
    let limit = cond.sim.experiments.time_limit_s;
    for (i, r) in rs.iter().enumerate().filter(|(_, r)| !r.finished) {
        let trace_ended = matches!(r.stopped, Some(Stopped::TimeLimit))
            && cond
                .recording
                .as_ref()
                .is_some_and(|rec| rec.ended(i as u32 + 1, r.time_s, limit));
        let why = match &r.stopped {
            _ if trace_ended => "the trace ended".to_string(),
            Some(s) => s.to_string(),
            None => "not finished".to_string(),
        };
        match reasons.iter_mut().find(|(w, _)| *w == why) {
            Some((_, n)) => *n += 1,
            None => reasons.push((why, 1)),
        }
    }
    reasons
        .iter()
        .map(|(w, n)| {
            if *n > 1 {
                format!("{w} ×{n}")
            } else {
                w.clone()
            }
        })
        .collect::<Vec<_>>()
        .join("; ")
}

pub fn render(
    conditions: &[Condition<String>],
    results: &[Vec<TrialResult>],
    skipped: &[Skipped],
) -> Result<Rendered, RenderError> {
    let mut table = Table::new([
        "Trace",
        "Controller",
        "Finished",
        "Mean max error (mm)",
        "Mean time (s)",
        "Unfinished because",
    ]);
    let mut rows: Vec<[String; 6]> = Vec::new();
    let mut traces: Vec<PatientTrace> = Vec::new();
    let mut bars = Vec::new();
    for (cond, rs) in conditions.iter().zip(results) {
        let s = Summary::of(rs);
        rows.push([
            cond.param.clone(),
            controller(cond.mode).to_string(),
            format!("{}/{}", s.finished, s.trials),
            number(s.error_mean_mm, 2),
            number(s.time_mean_s, 1),
            stop_reasons(cond, rs),
        ]);
        let first_of_trace = traces.last().is_none_or(|t| t.trace != cond.param);
        bars.push(Bar {
            label: if first_of_trace {
                cond.param.trim_end_matches(".txt").to_string()
            } else {
                String::new()
            },
            color: mode_color(cond.mode),
            value: s.error_mean_mm,
            spread: s.error_std_mm,
        });
        if first_of_trace {
            traces.push(PatientTrace {
                trace: cond.param.clone(),
                length_s: cond.recording.as_ref().map(|r| round3(r.length_s)),
                skipped: None,
                modes: Vec::new(),
                trials: Vec::new(),
            });
        }
        let Some(trace) = traces.last_mut() else {
            continue;
        };
        trace.modes.push(PatientMode {
            mode: cond.mode,
            trials: s.trials,
            finished: s.finished,
            max_error_mm_mean: s.error_mean_mm.map(round3),
            max_error_mm_std: s.error_std_mm.map(round3),
            time_s_mean: s.time_mean_s.map(round3),
        });
        for (i, r) in rs.iter().enumerate() {
            trace.trials.push(PatientTrial {
                mode: cond.mode,
                offset_s: cond.offset_s(i).unwrap_or(0.0),
                outcome: TrialOutcome::of(i, r),
            });
        }
    }
    for s in skipped {
        rows.push([
            s.trace.clone(),
            "—".to_string(),
            "skipped".to_string(),
            String::new(),
            String::new(),
            s.reason.clone(),
        ]);
        traces.push(PatientTrace {
            trace: s.trace.clone(),
            length_s: None,
            skipped: Some(s.reason.clone()),
            modes: Vec::new(),
            trials: Vec::new(),
        });
    }
    // Name order; a trace's controllers keep theirs (the sort is stable).
    rows.sort_by(|a, b| a[0].cmp(&b[0]));
    for row in rows {
        table.row(row);
    }
    traces.sort_by(|a, b| a.trace.cmp(&b.trace));
    let (trials, length) = match conditions.first() {
        Some(c) => (c.trials, c.cfg.tasks.cutting.length_m),
        None => (0, 0.0),
    };
    let mut markdown = format!(
        "## patient: {:.0} mm line, cutting on each patient trace, {trials} trials per trace \
         and controller, each from a seeded offset\n\n{}\n",
        length * 1e3,
        table.to_markdown()
    );
    for m in MODES {
        let all: Vec<TrialResult> = conditions
            .iter()
            .zip(results)
            .filter(|(c, _)| c.mode == m)
            .flat_map(|(_, rs)| rs.iter().cloned())
            .collect();
        let s = Summary::of(&all);
        markdown.push_str(&format!(
            "- {} over every trace: finished {}/{}, mean max error {} mm, mean time {} s\n",
            controller(m),
            s.finished,
            s.trials,
            number(s.error_mean_mm, 2),
            number(s.time_mean_s, 1),
        ));
    }
    let svg = plot::bars(
        Labels {
            title: "Patient traces: mean max cut error (none red, full blue, intermittent green)",
            x: "trace",
            y: "mean max error (mm)",
        },
        &bars,
    )?;
    Rendered::new(markdown, &PatientJson { traces }, svg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::mode_key;
    use crate::experiments::summary::tests::{cutting_result, embedded};

    fn recording(name: &str, trials: u32) -> Recording {
        Recording {
            spec: PlaybackSpec::of(name, PlaybackFormat::Interact),
            name: name.to_string(),
            length_s: 300.0,
            offsets_s: (0..trials).map(|k| 10.0 * f64::from(k)).collect(),
        }
    }

    #[test]
    fn a_row_per_trace_and_controller_and_one_per_skipped_trace() {
        let (cfg, sim) = embedded();
        let recs = [recording("a.txt", 2), recording("c.txt", 2)];
        let conditions = plan(&cfg, &sim, Some(2), &recs);
        assert_eq!(conditions.len(), 6);
        assert_eq!(conditions[0].key, format!("a.txt:{}", mode_key(Mode::None)));
        assert_eq!(conditions[5].key, "c.txt:intermittent");
        assert!(conditions.iter().all(|c| c.recording.is_some()));
        assert_eq!(conditions[4].cfg.motion.profile, "c.txt");
        let results: Vec<Vec<TrialResult>> = conditions
            .iter()
            .map(|c| {
                vec![
                    cutting_result(c.mode, true, 2.0, 100.0),
                    cutting_result(c.mode, c.mode != Mode::None, 1.0, 50.0),
                ]
            })
            .collect();
        let skipped = [Skipped {
            trace: "b.txt".into(),
            reason: "b.txt: axis x at t = 1.000 s: outside".into(),
        }];
        let out = render(&conditions, &results, &skipped).unwrap();
        let rows: Vec<&str> = out
            .markdown
            .lines()
            .filter(|l| l.starts_with("| "))
            .collect();
        assert_eq!(rows.len(), 1 + 1 + 6 + 1, "{}", out.markdown);
        assert!(
            rows[2].starts_with("| a.txt | No Sync    | 1/2"),
            "{}",
            rows[2]
        );
        assert!(
            rows[4].contains("| 2/2 ") && rows[4].contains("| 1.50 "),
            "{}",
            rows[4]
        );
        assert!(rows[5].starts_with("| b.txt | —") && rows[5].contains("| skipped "));
        assert!(rows[5].contains("outside"), "{}", rows[5]);
        assert!(rows[8].starts_with("| c.txt | Int. Sync "), "{}", rows[8]);
        let v: serde_json::Value = serde_json::from_str(&out.json).unwrap();
        let traces = v["traces"].as_array().unwrap();
        let names: Vec<&str> = traces
            .iter()
            .map(|t| t["trace"].as_str().unwrap())
            .collect();
        assert_eq!(names, ["a.txt", "b.txt", "c.txt"]);
        assert_eq!(
            traces[1]["skipped"],
            "b.txt: axis x at t = 1.000 s: outside"
        );
        assert_eq!(traces[0]["modes"].as_array().unwrap().len(), 3);
        assert_eq!(traces[0]["modes"][2]["max_error_mm_mean"], 1.5);
        assert_eq!(traces[2]["trials"][1]["offset_s"], 10.0);
        assert_eq!(traces[2]["trials"][1]["trial"], 2);
        assert!(out.svg.contains("<svg"));
    }
}
