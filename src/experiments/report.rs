//! What an experiment leaves behind: its markdown table, its JSON and its SVG figure, and
//! writing them into the output directory as `NAME.md`, `NAME.json` and `NAME.svg`.

use std::path::{Path, PathBuf};

use serde::Serialize;
use thiserror::Error;

use super::plot::PlotError;

/// An experiment's outputs, rendered.
#[derive(Debug, Clone, PartialEq)]
pub struct Rendered {
    pub markdown: String,
    pub json: String,
    pub svg: String,
}

/// Why an experiment's outputs could not be rendered.
#[derive(Debug, Error)]
pub enum RenderError {
    #[error(transparent)]
    Plot(#[from] PlotError),
    #[error("cannot encode the JSON report: {0}")]
    Json(#[from] serde_json::Error),
}

impl Rendered {
    /// `markdown` and `svg` with `value` as the JSON (pretty, with a final newline).
    pub fn new(
        markdown: String,
        value: &impl Serialize,
        svg: String,
    ) -> Result<Rendered, RenderError> {
        Ok(Rendered {
            markdown,
            json: json(value)?,
            svg,
        })
    }
}

/// Pretty JSON with a final newline.
pub fn json(value: &impl Serialize) -> Result<String, RenderError> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    Ok(text)
}

/// The output directory could not be made or written.
#[derive(Debug, Error)]
#[error("{path}: {reason}")]
pub struct WriteError {
    pub path: String,
    pub reason: String,
}

impl WriteError {
    fn at(path: &Path, e: &std::io::Error) -> WriteError {
        WriteError {
            path: path.display().to_string(),
            reason: e.to_string(),
        }
    }
}

/// Makes `dir` (and its parents) if needed and checks a file can be created in it, so a
/// bad `--out` fails before any trial runs.
pub fn prepare(dir: &Path) -> Result<(), WriteError> {
    std::fs::create_dir_all(dir).map_err(|e| WriteError::at(dir, &e))?;
    let probe = dir.join(".intersync-sim-probe");
    std::fs::write(&probe, b"").map_err(|e| WriteError::at(dir, &e))?;
    std::fs::remove_file(&probe).map_err(|e| WriteError::at(&probe, &e))
}

/// Writes `NAME.md`, `NAME.json` and `NAME.svg` into `dir`; returns their paths.
pub fn write(dir: &Path, name: &str, r: &Rendered) -> Result<Vec<PathBuf>, WriteError> {
    [("md", &r.markdown), ("json", &r.json), ("svg", &r.svg)]
        .into_iter()
        .map(|(ext, text)| {
            let path = dir.join(format!("{name}.{ext}"));
            std::fs::write(&path, text).map_err(|e| WriteError::at(&path, &e))?;
            Ok(path)
        })
        .collect()
}
