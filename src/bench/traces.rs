//! The recorded traces of `intersync bench estimator --traces DIR`: every `*.txt` file of a
//! directory (IntERAct format), by name, parsed, then each replayed through the reference
//! camera and the estimator ([`crate::estimator::traces::run_trace`]).

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::estimator::montecarlo::Camera;
use crate::estimator::traces::{Trace, TraceReport, read_interact, run_trace};
use crate::estimator::{ConfigError, EstimatorConfig};

/// Why the directory's traces cannot be read.
#[derive(Debug, Error)]
pub enum TraceDirError {
    /// The directory cannot be listed, or holds no trace.
    #[error("{dir}: {reason}")]
    Dir { dir: String, reason: String },
    /// A trace file cannot be read.
    #[error("{path}: cannot read: {reason}")]
    Read { path: String, reason: String },
    /// A trace file is not a trace.
    #[error("{0}")]
    Parse(String),
}

/// Every `*.txt` file of `dir`, in name order, by file stem, parsed.
pub fn read_trace_dir(dir: &Path) -> Result<Vec<(String, Trace)>, TraceDirError> {
    let failed = |reason: String| TraceDirError::Dir {
        dir: dir.display().to_string(),
        reason,
    };
    let entries = std::fs::read_dir(dir).map_err(|e| failed(e.to_string()))?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "txt"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(failed("no *.txt trace in it".into()));
    }
    paths
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p).map_err(|e| TraceDirError::Read {
                path: p.display().to_string(),
                reason: e.to_string(),
            })?;
            let tr = read_interact(&p.display().to_string(), text.as_bytes())
                .map_err(|e| TraceDirError::Parse(e.to_string()))?;
            let name = p
                .file_stem()
                .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
            Ok((name, tr))
        })
        .collect()
}

/// Each trace replayed through the reference camera (seed `seed`) and an estimator with the
/// default config, in order.
pub fn run_traces(traces: &[(String, Trace)], seed: u64) -> Result<Vec<TraceReport>, ConfigError> {
    let cfg = EstimatorConfig::default();
    traces
        .iter()
        .map(|(name, tr)| run_trace(name, tr, &cfg, &Camera::REFERENCE, seed))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!(
            "intersync-bench-traces-{name}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn the_vendored_traces_are_read_in_name_order_by_stem() {
        let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/patient-motion");
        let traces = read_trace_dir(&d).unwrap();
        let names: Vec<&str> = traces.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            [
                "lark-mean-motion-2-111",
                "prostate-erratic",
                "sabr-high-motion"
            ]
        );
    }

    #[test]
    fn an_empty_or_missing_directory_or_a_bad_trace_is_an_error() {
        let empty = dir("empty");
        std::fs::write(empty.join("notes.md"), "not a trace").unwrap();
        let e = read_trace_dir(&empty).unwrap_err();
        assert!(e.to_string().ends_with(": no *.txt trace in it"), "{e}");
        assert!(matches!(
            read_trace_dir(&empty.join("missing")),
            Err(TraceDirError::Dir { .. })
        ));
        std::fs::write(empty.join("bad.txt"), "1 2 three\n").unwrap();
        assert!(matches!(
            read_trace_dir(&empty),
            Err(TraceDirError::Parse(_))
        ));
        let _ = std::fs::remove_dir_all(&empty);
    }
}
