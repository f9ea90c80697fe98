//! Numeric tables as read by `ik`, `fk`, `estimate` and playback: CSV with a fixed header,
//! and headerless whitespace-separated columns (the IntERAct trace format).
//!
//! Every error names the 1-based line (a CSV header is line 1) and the reason. CSV is split
//! by the `csv` crate (RFC 4180 quoting); fields are trimmed; an empty field is `None`, so
//! each caller decides whether it is allowed.

use std::io::BufRead;

use csv::StringRecord;

use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum TableError {
    #[error("line {line}: cannot read: {reason}")]
    Io { line: usize, reason: String },
    #[error("line 1: expected header `{expected}`, found `{found}`")]
    BadHeader { expected: String, found: String },
    #[error("line {line}: expected {expected} fields, found {found}")]
    FieldCount {
        line: usize,
        expected: usize,
        found: usize,
    },
    #[error("line {line}: column `{column}`: `{text}` is not a number")]
    BadNumber {
        line: usize,
        column: String,
        text: String,
    },
    #[error("line {line}: column `{column}`: value is not finite")]
    NotFinite { line: usize, column: String },
    #[error("line {line}: column `{column}`: value is missing")]
    Missing { line: usize, column: String },
    #[error("line {line}: t = {t} does not increase (previous {previous})")]
    TimeNotIncreasing { line: usize, t: f64, previous: f64 },
    #[error("no data rows after the header")]
    NoRows,
}

/// One data row: its line number and one value per column (`None` for an empty field).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row<const N: usize> {
    pub line: usize,
    pub values: [Option<f64>; N],
}

impl<const N: usize> Row<N> {
    /// All values, or `Missing` naming the first empty column.
    pub fn complete(&self, header: &[&str; N]) -> Result<[f64; N], TableError> {
        let mut out = [0.0; N];
        for (i, v) in self.values.iter().enumerate() {
            out[i] = v.ok_or_else(|| TableError::Missing {
                line: self.line,
                column: header[i].to_string(),
            })?;
        }
        Ok(out)
    }
}

/// Whether the first column, a time, must strictly increase from row to row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeOrder {
    Increasing,
    Any,
}

/// Reads every row of a CSV table whose header is exactly `header` (blank lines are
/// skipped). The first column is a time and may never be empty.
pub fn read_rows<const N: usize>(
    input: impl std::io::Read,
    header: &[&str; N],
    order: TimeOrder,
) -> Result<Vec<Row<N>>, TableError> {
    let mut records = csv_records(input);
    let (_, first) = records.next().ok_or(TableError::NoRows)??;
    if first.iter().ne(header.iter().copied()) {
        return Err(TableError::BadHeader {
            expected: header.join(","),
            found: first.iter().collect::<Vec<_>>().join(","),
        });
    }
    read_data(records, header, order)
}

/// The records of a CSV text with their 1-based line numbers: fields trimmed, rows of any
/// length (the callers report a wrong count with its line), blank lines skipped. The line is
/// counted from the record's byte offset (the `csv` crate's own line count skips blank
/// lines).
pub fn csv_records(
    mut input: impl std::io::Read,
) -> impl Iterator<Item = Result<(usize, StringRecord), TableError>> {
    let mut bytes = Vec::new();
    let read = input.read_to_end(&mut bytes).map_err(|e| TableError::Io {
        line: 1 + bytes.iter().filter(|&&b| b == b'\n').count(),
        reason: e.to_string(),
    });
    let newlines: Vec<usize> = bytes
        .iter()
        .enumerate()
        .filter_map(|(i, &b)| (b == b'\n').then_some(i))
        .collect();
    // A record's position can be the blank lines before it: its line is that of its first
    // byte that ends no line.
    let ends: Vec<bool> = bytes.iter().map(|&b| b == b'\n' || b == b'\r').collect();
    let line_at = move |byte: u64| {
        let first = (byte as usize..ends.len())
            .find(|&i| !ends[i])
            .unwrap_or(ends.len());
        1 + newlines.partition_point(|&n| n < first)
    };
    let reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(std::io::Cursor::new(bytes));
    let records = reader.into_records().map(move |r| match r {
        Ok(rec) => Ok((rec.position().map_or(0, |p| line_at(p.byte())), rec)),
        Err(e) => Err(TableError::Io {
            line: e.position().map_or(0, |p| line_at(p.byte())),
            reason: e.to_string(),
        }),
    });
    read.err()
        .map(Err)
        .into_iter()
        .chain(records)
        .filter(|r| !matches!(r, Ok((_, rec)) if rec.len() == 1 && rec[0].is_empty()))
}

/// Reads every row of a headerless table whose fields are separated by whitespace, one
/// column per name in `columns` (blank lines are skipped; the first line is line 1). The
/// first column is a time.
pub fn read_whitespace_rows<const N: usize>(
    input: impl BufRead,
    columns: &[&str; N],
    order: TimeOrder,
) -> Result<Vec<Row<N>>, TableError> {
    let records = input.lines().enumerate().filter_map(|(i, text)| {
        let line = i + 1;
        match text {
            Ok(t) if t.trim().is_empty() => None,
            Ok(t) => Some(Ok((line, t.split_whitespace().collect()))),
            Err(e) => Some(Err(TableError::Io {
                line,
                reason: e.to_string(),
            })),
        }
    });
    read_data(records, columns, order)
}

/// The data rows of `records` (line number and fields).
fn read_data<const N: usize>(
    records: impl Iterator<Item = Result<(usize, StringRecord), TableError>>,
    header: &[&str; N],
    order: TimeOrder,
) -> Result<Vec<Row<N>>, TableError> {
    let mut rows = Vec::new();
    let mut previous_t = f64::NEG_INFINITY;
    for record in records {
        let (line, fields) = record?;
        let row = parse_row(line, &fields, header)?;
        let t = row.values[0].ok_or_else(|| TableError::Missing {
            line,
            column: header[0].to_string(),
        })?;
        if order == TimeOrder::Increasing && t <= previous_t {
            return Err(TableError::TimeNotIncreasing {
                line,
                t,
                previous: previous_t,
            });
        }
        previous_t = t;
        rows.push(row);
    }
    if rows.is_empty() {
        return Err(TableError::NoRows);
    }
    Ok(rows)
}

fn parse_row<const N: usize>(
    line: usize,
    fields: &StringRecord,
    header: &[&str; N],
) -> Result<Row<N>, TableError> {
    if fields.len() != N {
        return Err(TableError::FieldCount {
            line,
            expected: N,
            found: fields.len(),
        });
    }
    let mut values = [None; N];
    for (i, field) in fields.iter().enumerate() {
        if field.is_empty() {
            continue;
        }
        let column = || header[i].to_string();
        let v: f64 = field.parse().map_err(|_| TableError::BadNumber {
            line,
            column: column(),
            text: field.to_string(),
        })?;
        if !v.is_finite() {
            return Err(TableError::NotFinite {
                line,
                column: column(),
            });
        }
        values[i] = Some(v);
    }
    Ok(Row { line, values })
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: [&str; 3] = ["t", "a", "b"];

    fn read(text: &str) -> Result<Vec<Row<3>>, TableError> {
        read_rows(text.as_bytes(), &H, TimeOrder::Increasing)
    }

    #[test]
    fn reads_rows_with_line_numbers_and_empty_fields() {
        let rows = read("t,a,b\n0,1.5,2\n\n0.5, ,3\n").unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(
            rows[0],
            Row {
                line: 2,
                values: [Some(0.0), Some(1.5), Some(2.0)]
            }
        );
        assert_eq!(
            rows[1],
            Row {
                line: 4,
                values: [Some(0.5), None, Some(3.0)]
            }
        );
        assert_eq!(
            rows[1].complete(&H),
            Err(TableError::Missing {
                line: 4,
                column: "a".into()
            })
        );
    }

    #[test]
    fn every_documented_error() {
        assert!(matches!(
            read("t,a\n0,1\n"),
            Err(TableError::BadHeader { .. })
        ));
        assert_eq!(
            read("t,a,b\n0,1\n"),
            Err(TableError::FieldCount {
                line: 2,
                expected: 3,
                found: 2
            })
        );
        assert_eq!(
            read("t,a,b\n0,1,x\n"),
            Err(TableError::BadNumber {
                line: 2,
                column: "b".into(),
                text: "x".into()
            })
        );
        assert_eq!(
            read("t,a,b\n0,inf,1\n"),
            Err(TableError::NotFinite {
                line: 2,
                column: "a".into()
            })
        );
        assert_eq!(
            read("t,a,b\n,1,1\n"),
            Err(TableError::Missing {
                line: 2,
                column: "t".into()
            })
        );
        assert_eq!(
            read("t,a,b\n1,0,0\n1,0,0\n"),
            Err(TableError::TimeNotIncreasing {
                line: 3,
                t: 1.0,
                previous: 1.0
            })
        );
        assert!(read_rows("t,a,b\n1,0,0\n1,0,0\n".as_bytes(), &H, TimeOrder::Any).is_ok());
        assert_eq!(read("t,a,b\n"), Err(TableError::NoRows));
        assert_eq!(read(""), Err(TableError::NoRows));
    }

    fn read_ws(text: &str) -> Result<Vec<Row<3>>, TableError> {
        read_whitespace_rows(text.as_bytes(), &H, TimeOrder::Increasing)
    }

    #[test]
    fn whitespace_rows_have_no_header_and_the_same_errors() {
        let rows = read_ws("0 1.5 -2\n\n  0.2\t3   4 \n").unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].line, 1);
        assert_eq!(
            rows[1],
            Row {
                line: 3,
                values: [Some(0.2), Some(3.0), Some(4.0)]
            }
        );
        assert_eq!(
            read_ws("0 1 2\n0.2 1\n"),
            Err(TableError::FieldCount {
                line: 2,
                expected: 3,
                found: 2
            })
        );
        assert_eq!(
            read_ws("0 1 2 3\n"),
            Err(TableError::FieldCount {
                line: 1,
                expected: 3,
                found: 4
            })
        );
        assert_eq!(
            read_ws("0 1 2\n0.2 1,5 2\n"),
            Err(TableError::BadNumber {
                line: 2,
                column: "a".into(),
                text: "1,5".into()
            })
        );
        assert_eq!(
            read_ws("0 NaN 2\n"),
            Err(TableError::NotFinite {
                line: 1,
                column: "a".into()
            })
        );
        assert_eq!(
            read_ws("0 1 2\n0.2 1 2\n0.1 1 2\n"),
            Err(TableError::TimeNotIncreasing {
                line: 3,
                t: 0.1,
                previous: 0.2
            })
        );
        assert_eq!(read_ws("\n \n"), Err(TableError::NoRows));
    }
}
