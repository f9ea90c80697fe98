//! Markdown tables in the paper's layouts: a header row, aligned columns, the paper's
//! vocabulary for controllers, finish flags and missing values, and Table I's per-trial
//! Finish, Err and Time columns (which the frequency table shares).

use super::summary::reported_error;
use crate::session::TrialResult;
use crate::sync::Mode;

/// A table: a header and rows of cells, printed with padded columns.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    pub fn new<S: Into<String>>(header: impl IntoIterator<Item = S>) -> Table {
        Table {
            header: header.into_iter().map(Into::into).collect(),
            rows: Vec::new(),
        }
    }

    /// Adds a row; missing cells print empty, extra cells are kept (and widen the table).
    pub fn row<S: Into<String>>(&mut self, cells: impl IntoIterator<Item = S>) {
        self.rows.push(cells.into_iter().map(Into::into).collect());
    }

    /// The table as GitHub-flavoured markdown, one line per row, each ending in a newline.
    pub fn to_markdown(&self) -> String {
        let columns = self
            .rows
            .iter()
            .map(Vec::len)
            .chain([self.header.len()])
            .max()
            .unwrap_or(0);
        let cell = |row: &[String], i: usize| row.get(i).map_or(String::new(), |c| escape(c));
        let widths: Vec<usize> = (0..columns)
            .map(|i| {
                self.rows
                    .iter()
                    .chain([&self.header])
                    .map(|r| cell(r, i).chars().count())
                    .max()
                    .unwrap_or(0)
                    .max(3)
            })
            .collect();
        let line = |row: &[String]| {
            let cells: Vec<String> = widths
                .iter()
                .enumerate()
                .map(|(i, &w)| format!("{:<w$}", cell(row, i)))
                .collect();
            format!("| {} |\n", cells.join(" | "))
        };
        let rule: Vec<String> = widths.iter().map(|&w| "-".repeat(w)).collect();
        let mut out = line(&self.header);
        out.push_str(&format!("| {} |\n", rule.join(" | ")));
        for r in &self.rows {
            out.push_str(&line(r));
        }
        out
    }
}

/// A cell may not contain the column separator.
fn escape(text: &str) -> String {
    text.replace('|', "\\|")
}

/// The paper's name for a controller.
pub fn controller(mode: Mode) -> &'static str {
    match mode {
        Mode::None => "No Sync",
        Mode::Full => "Full Sync",
        Mode::Intermittent => "Int. Sync",
    }
}

/// The paper's finish flag.
pub fn finish(finished: bool) -> &'static str {
    if finished { "Yes" } else { "No" }
}

/// A number with `decimals` decimals, or the paper's N/A.
pub fn number(value: Option<f64>, decimals: usize) -> String {
    value.map_or_else(|| "N/A".to_string(), |v| format!("{v:.decimals$}"))
}

/// `mean +/- std` as in the paper's multi-axis table; N/A without a mean, `–` for the
/// spread of a single value.
pub fn mean_std(mean: Option<f64>, std: Option<f64>, decimals: usize) -> String {
    match (mean, std) {
        (None, _) => "N/A".to_string(),
        (Some(m), Some(s)) => format!("{m:.decimals$} +/- {s:.decimals$}"),
        (Some(m), None) => format!("{m:.decimals$} +/- –"),
    }
}

/// The header of a table with Finish, Err and Time columns for trials 1..=n.
pub fn trial_header(first: &str, n: usize) -> Vec<String> {
    std::iter::once(first.to_string())
        .chain((1..=n).flat_map(|k| {
            [
                format!("Trial {k} Finish"),
                format!("Trial {k} Err (mm)"),
                format!("Trial {k} Time (s)"),
            ]
        }))
        .collect()
}

/// A trial's Finish, Err and Time cells (Err N/A unless it finished).
pub fn trial_cells(r: &TrialResult) -> [String; 3] {
    [
        finish(r.finished).to_string(),
        number(reported_error(r), 2),
        format!("{:.2}", r.time_s),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_are_padded_and_aligned() {
        let mut t = Table::new(["Controller", "Finish", "Err (mm)"]);
        t.row(["No Sync", finish(false), &number(None, 2)]);
        t.row([
            controller(Mode::Intermittent),
            finish(true),
            &number(Some(1.5), 2),
        ]);
        assert_eq!(
            t.to_markdown(),
            "| Controller | Finish | Err (mm) |\n\
             | ---------- | ------ | -------- |\n\
             | No Sync    | No     | N/A      |\n\
             | Int. Sync  | Yes    | 1.50     |\n"
        );
    }

    #[test]
    fn short_rows_pad_and_separators_are_escaped() {
        let mut t = Table::new(["a"]);
        t.row(["x|y", "extra"]);
        t.row(Vec::<String>::new());
        assert_eq!(
            t.to_markdown(),
            "| a    |       |\n| ---- | ----- |\n| x\\|y | extra |\n|      |       |\n"
        );
    }

    #[test]
    fn numbers_and_spreads() {
        assert_eq!(number(Some(2.345), 1), "2.3");
        assert_eq!(mean_std(Some(1.66), Some(1.04), 2), "1.66 +/- 1.04");
        assert_eq!(mean_std(Some(1.0), None, 2), "1.00 +/- –");
        assert_eq!(mean_std(None, None, 2), "N/A");
        assert_eq!(controller(Mode::Full), "Full Sync");
    }
}
