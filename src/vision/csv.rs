//! Offline observation input: a CSV file `t,x,y,z,roll,pitch,yaw`.
//!
//! Owns the offline format used by `intersync estimate --input`. `t` is the capture time in
//! seconds (non-negative, strictly increasing, also once rounded to ns), the pose columns are metres and radians, and
//! an empty field means the axis was not observed (its validity bit is cleared). The header
//! line is required. Every error names the line (1-based) and the reason. The `csv` crate
//! splits the fields (so a field may be quoted); blank lines are skipped; no other leniency.

use super::{AXIS_NAMES, Observation};
use crate::rt::clock::checked_s_to_ns;
use crate::table::{TableError, csv_records};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The required header, in column order.
pub const HEADER: [&str; 7] = ["t", "x", "y", "z", "roll", "pitch", "yaw"];

/// Why a CSV could not be read.
#[derive(Debug, Error)]
pub enum CsvError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{0}")]
    Read(TableError),
    #[error("line 1: missing header `t,x,y,z,roll,pitch,yaw` (file is empty)")]
    Empty,
    #[error("line 1: bad header `{found}`, expected `t,x,y,z,roll,pitch,yaw`")]
    BadHeader { found: String },
    #[error("line {line}: {found} fields, expected 7")]
    FieldCount { line: usize, found: usize },
    #[error("line {line}: column `{column}`: `{text}` is not a number")]
    BadNumber {
        line: usize,
        column: &'static str,
        text: String,
    },
    #[error("line {line}: column `{column}`: value is not finite")]
    NotFinite { line: usize, column: &'static str },
    #[error("line {line}: column `t` is empty; every row needs a time")]
    MissingTime { line: usize },
    #[error("line {line}: time {t} s is negative or too large")]
    BadTime { line: usize, t: f64 },
    #[error("line {line}: time {t} s is not after the previous row's {previous} s")]
    TimeNotIncreasing { line: usize, t: f64, previous: f64 },
}

/// Read and parse a CSV file.
pub fn read_csv_file(path: &Path) -> Result<Vec<Observation>, CsvError> {
    let text = std::fs::read_to_string(path).map_err(|source| CsvError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_csv(&text)
}

/// Parse CSV text. Sequence numbers are the 0-based data-row index; quality is 1.
pub fn parse_csv(text: &str) -> Result<Vec<Observation>, CsvError> {
    let mut records = csv_records(text.as_bytes());
    let (_, header) = records
        .next()
        .ok_or(CsvError::Empty)?
        .map_err(CsvError::Read)?;
    let fields: Vec<&str> = header
        .iter()
        .map(|f| f.trim_start_matches('\u{feff}'))
        .collect();
    if fields != HEADER {
        return Err(CsvError::BadHeader {
            found: fields.join(","),
        });
    }
    let mut out = Vec::new();
    let mut previous: Option<(f64, u64)> = None;
    for record in records {
        let (line, cols) = record.map_err(CsvError::Read)?;
        if cols.len() != HEADER.len() {
            return Err(CsvError::FieldCount {
                line,
                found: cols.len(),
            });
        }
        let t = number(&cols[0], line, "t")?.ok_or(CsvError::MissingTime { line })?;
        // Compared after rounding to the nanosecond stamps the estimator works on.
        let t_ns = checked_s_to_ns(t).ok_or(CsvError::BadTime { line, t })?;
        if let Some((p, p_ns)) = previous
            && t_ns <= p_ns
        {
            return Err(CsvError::TimeNotIncreasing {
                line,
                t,
                previous: p,
            });
        }
        previous = Some((t, t_ns));
        let mut pose = [0.0; 6];
        let mut valid = 0u8;
        for (a, text) in cols.iter().skip(1).enumerate() {
            if let Some(v) = number(text, line, AXIS_NAMES[a])? {
                pose[a] = v;
                valid |= 1 << a;
            }
        }
        out.push(Observation {
            seq: out.len() as u64,
            t_ns,
            pose,
            valid,
            quality: 1.0,
        });
    }
    Ok(out)
}

fn number(text: &str, line: usize, column: &'static str) -> Result<Option<f64>, CsvError> {
    if text.is_empty() {
        return Ok(None);
    }
    let v: f64 = text.parse().map_err(|_| CsvError::BadNumber {
        line,
        column,
        text: text.to_string(),
    })?;
    if !v.is_finite() {
        return Err(CsvError::NotFinite { line, column });
    }
    Ok(Some(v))
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: &str = "t,x,y,z,roll,pitch,yaw\n";

    #[test]
    fn parses_rows_and_missing_fields() {
        let text = format!("{H}0.0,0.001,0,0.02,0,0,0\n\n0.5, 0.002 ,,0.03,,,0.1\n");
        let v = parse_csv(&text).unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].valid, 0x3f);
        assert_eq!(v[1].t_ns, 500_000_000);
        assert_eq!(v[1].seq, 1);
        assert_eq!(v[1].valid, 0b10_0101);
        assert_eq!(v[1].pose, [0.002, 0.0, 0.03, 0.0, 0.0, 0.1]);
    }

    #[test]
    fn header_is_required() {
        assert!(matches!(parse_csv(""), Err(CsvError::Empty)));
        let e = parse_csv("0.0,1,2,3,4,5,6\n").unwrap_err();
        assert!(matches!(e, CsvError::BadHeader { .. }));
        assert!(e.to_string().starts_with("line 1:"), "{e}");
        assert!(matches!(
            parse_csv("t,x,y,z\n"),
            Err(CsvError::BadHeader { .. })
        ));
    }

    #[test]
    fn wrong_field_count_names_the_line() {
        let e = parse_csv(&format!("{H}0,1,2,3,4,5,6\n1,1,2,3\n")).unwrap_err();
        assert!(
            matches!(e, CsvError::FieldCount { line: 3, found: 4 }),
            "{e}"
        );
        assert_eq!(e.to_string(), "line 3: 4 fields, expected 7");
    }

    #[test]
    fn unparsable_number_names_line_and_column() {
        let e = parse_csv(&format!("{H}0,1,2,abc,4,5,6\n")).unwrap_err();
        assert!(
            matches!(
                e,
                CsvError::BadNumber {
                    line: 2,
                    column: "z",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("`abc`"));
    }

    #[test]
    fn non_finite_values_are_rejected() {
        let e = parse_csv(&format!("{H}0,1,2,3,NaN,5,6\n")).unwrap_err();
        assert!(
            matches!(
                e,
                CsvError::NotFinite {
                    line: 2,
                    column: "roll"
                }
            ),
            "{e}"
        );
        let e = parse_csv(&format!("{H}inf,1,2,3,4,5,6\n")).unwrap_err();
        assert!(
            matches!(
                e,
                CsvError::NotFinite {
                    line: 2,
                    column: "t"
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn time_must_be_present_non_negative_and_increasing() {
        let e = parse_csv(&format!("{H}0,1,2,3,4,5,6\n0,1,2,3,4,5,6\n")).unwrap_err();
        assert!(
            matches!(e, CsvError::TimeNotIncreasing { line: 3, .. }),
            "{e}"
        );
        let e = parse_csv(&format!("{H}1,1,2,3,4,5,6\n0.5,1,2,3,4,5,6\n")).unwrap_err();
        assert!(
            matches!(e, CsvError::TimeNotIncreasing { line: 3, .. }),
            "{e}"
        );
        // Distinct in the text, equal as nanosecond stamps.
        let e = parse_csv(&format!(
            "{H}1.0000000001,1,2,3,4,5,6\n1.0000000002,1,2,3,4,5,6\n"
        ))
        .unwrap_err();
        assert!(
            matches!(e, CsvError::TimeNotIncreasing { line: 3, .. }),
            "{e}"
        );
        let e = parse_csv(&format!("{H}-1,1,2,3,4,5,6\n")).unwrap_err();
        assert!(matches!(e, CsvError::BadTime { line: 2, .. }), "{e}");
        let e = parse_csv(&format!("{H},1,2,3,4,5,6\n")).unwrap_err();
        assert!(matches!(e, CsvError::MissingTime { line: 2 }), "{e}");
    }

    #[test]
    fn missing_file_names_the_path() {
        let e = read_csv_file(Path::new("/nonexistent/obs.csv")).unwrap_err();
        assert!(e.to_string().starts_with("/nonexistent/obs.csv:"), "{e}");
    }
}
