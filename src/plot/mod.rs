//! `sans plot`: the figures of the paper drawn from a run's CSV (`sans sim`, `sans replay`).
//!
//! The CSV is read by header name, so that any CSV with the documented columns plots, whatever
//! their order and whatever else it carries; a column whose cells are all empty (the truth of a
//! replay) counts as absent. Each figure needs some columns: one whose columns are absent is
//! skipped with a note, never drawn empty. The figures themselves are in [`figures`].

pub mod figures;

use std::path::{Path, PathBuf};

/// Why a CSV could not be plotted or a figure not written; every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("cannot read '{path}': {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("'{path}' line {line}: {message}")]
    Csv {
        path: PathBuf,
        line: u64,
        message: String,
    },
    #[error("'{path}' has no header row: it is empty")]
    Empty { path: PathBuf },
    #[error("'{path}' has no t_s column (its header: {header}); is it a CSV of `sans sim` or `sans replay`?")]
    NoTime { path: PathBuf, header: String },
    #[error("'{path}' has a header but no data rows")]
    NoRows { path: PathBuf },
    #[error("'{path}' line {line}, column '{column}': '{value}' is not a number")]
    NotANumber {
        path: PathBuf,
        line: u64,
        column: String,
        value: String,
    },
    #[error("'{path}' line {line}, column 't_s': empty (every row needs its time)")]
    NoTimeValue { path: PathBuf, line: u64 },
    #[error("cannot create the output directory '{path}': {source}")]
    OutDir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write '{path}': {message}")]
    Write { path: PathBuf, message: String },
}

/// A run's CSV as columns of numbers; an empty cell is NaN.
#[derive(Debug, Clone)]
pub struct Table {
    /// The file it was read from (for the notes).
    pub path: PathBuf,
    names: Vec<String>,
    /// `columns[j][i]`: column `names[j]` of data row `i`.
    columns: Vec<Vec<f64>>,
}

/// A csv crate error as the CSV's refusal: a read failure, or the record at fault.
fn csv_error(path: &Path, e: csv::Error) -> PlotError {
    match e.kind() {
        csv::ErrorKind::Io(_) => PlotError::Read {
            path: path.to_path_buf(),
            source: std::io::Error::other(e.to_string()),
        },
        _ => PlotError::Csv {
            path: path.to_path_buf(),
            line: e.position().map_or(0, |p| p.line()),
            // The csv crate's message says what is wrong with the record; its position is
            // given as the line above.
            message: match e.kind() {
                csv::ErrorKind::UnequalLengths {
                    expected_len, len, ..
                } => format!("{len} fields where the header has {expected_len}"),
                csv::ErrorKind::Utf8 { .. } => "not UTF-8 text".into(),
                _ => e.to_string(),
            },
        },
    }
}

/// A cell's value: NaN when empty, else a finite number (refused otherwise, naming the line
/// and the column).
fn cell_value(cell: &str, path: &Path, line: u64, column: &str) -> Result<f64, PlotError> {
    if cell.is_empty() {
        return Ok(f64::NAN);
    }
    match cell.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(PlotError::NotANumber {
            path: path.to_path_buf(),
            line,
            column: column.to_string(),
            value: cell.to_string(),
        }),
    }
}

impl Table {
    /// Reads a CSV with a header row. Refused: a missing or unreadable file, no header, no
    /// `t_s` column, no rows, a row of another length than the header, a cell that is neither
    /// empty nor a finite number, a row without its time.
    pub fn read(path: &Path) -> Result<Table, PlotError> {
        let file = std::fs::File::open(path).map_err(|source| PlotError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Table::from_reader(path, std::io::BufReader::new(file))
    }

    /// [`Table::read`] from any reader; `path` names it in errors.
    pub fn from_reader<R: std::io::Read>(path: &Path, reader: R) -> Result<Table, PlotError> {
        let mut r = csv::ReaderBuilder::new()
            .has_headers(true)
            .trim(csv::Trim::All)
            .from_reader(reader);
        let names: Vec<String> = r
            .headers()
            .map_err(|e| csv_error(path, e))?
            .iter()
            .map(str::to_string)
            .collect();
        if names.is_empty() || names.iter().all(String::is_empty) {
            return Err(PlotError::Empty {
                path: path.to_path_buf(),
            });
        }
        let t_col = names
            .iter()
            .position(|n| n == "t_s")
            .ok_or_else(|| PlotError::NoTime {
                path: path.to_path_buf(),
                header: names.join(","),
            })?;
        let mut columns = vec![Vec::new(); names.len()];
        let mut record = csv::StringRecord::new();
        while r.read_record(&mut record).map_err(|e| csv_error(path, e))? {
            let line = record.position().map_or(0, |p| p.line());
            for (j, cell) in record.iter().enumerate() {
                let v = cell_value(cell, path, line, &names[j])?;
                if j == t_col && v.is_nan() {
                    return Err(PlotError::NoTimeValue {
                        path: path.to_path_buf(),
                        line,
                    });
                }
                columns[j].push(v);
            }
        }
        if columns[t_col].is_empty() {
            return Err(PlotError::NoRows {
                path: path.to_path_buf(),
            });
        }
        Ok(Table {
            path: path.to_path_buf(),
            names,
            columns,
        })
    }

    /// The number of data rows.
    pub fn len(&self) -> usize {
        self.columns[0].len()
    }

    /// Never true: a table without rows is refused by [`Table::read`].
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The column `name`, if the header has it and at least one of its cells is a number.
    pub fn col(&self, name: &str) -> Option<&[f64]> {
        let j = self.names.iter().position(|n| n == name)?;
        let c = &self.columns[j];
        c.iter().any(|v| !v.is_nan()).then_some(c.as_slice())
    }

    /// Every column of `names`, or the first one that is absent.
    pub fn cols<'a, const N: usize>(&self, names: [&'a str; N]) -> Result<[&[f64]; N], &'a str> {
        let mut out: [&[f64]; N] = [&[]; N];
        for (o, n) in out.iter_mut().zip(names) {
            *o = self.col(n).ok_or(n)?;
        }
        Ok(out)
    }

    /// The times, s.
    pub fn t_s(&self) -> &[f64] {
        // The reader refused a table without a t_s column or with an empty t_s cell.
        self.col("t_s").unwrap_or(&[])
    }
}

/// What `sans plot` did.
#[derive(Debug, Clone, Default)]
pub struct Outcome {
    /// Every file written, in order.
    pub written: Vec<PathBuf>,
    /// Each figure left out and why (the columns it lacked).
    pub skipped: Vec<(&'static str, String)>,
}

/// Draws every figure whose columns `csv` has into `out_dir` (created if need be), as PNG and
/// SVG.
pub fn plot(csv: &Path, out_dir: &Path) -> Result<Outcome, PlotError> {
    let table = Table::read(csv)?;
    std::fs::create_dir_all(out_dir).map_err(|source| PlotError::OutDir {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let mut outcome = Outcome::default();
    for (name, built) in figures::build_all(&table) {
        match built {
            Ok(figure) => {
                for path in figures::write(&figure, out_dir)?.files {
                    outcome.written.push(path);
                }
            }
            Err(why) => outcome.skipped.push((name, why)),
        }
    }
    Ok(outcome)
}
