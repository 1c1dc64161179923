//! `sans calibrate`: the paper's calibrations (section III.C) as commands on a user's own data.
//!
//! * [`compass`]: the heading-dependent deviation table (`SANS_DEV_000` .. `SANS_DEV_350`) from a
//!   swing against a reference (the paper's transit, Fig. 11) or from GPS course over ground;
//! * [`mag`]: hard and soft iron of a 3-axis magnetometer from an ellipsoid fit, as the
//!   `hard_iron` and `soft_iron` keys of an `[[input]]` table;
//! * [`mag_correction`]: that calibration applied to a reading, and the tilt-compensated heading
//!   of a corrected field (what every magnetometer input and both filters use);
//! * [`gyro`]: the gyro biases of a stationary recording.
//!
//! Every fit is PURE: it takes numbers and returns numbers or a [`CalibError`] that says what is
//! wrong with the data. The files are read by [`read_csv`] (through `compass::read_swing`,
//! `mag::read_raw` and `gyro::from_csv`) and by `sans replay`'s readers, and written by
//! [`write_atomic`] and [`write_params`].

pub mod compass;
pub mod gyro;
pub mod mag;
pub mod mag_correction;

use crate::config::Config;
use crate::measurement::Measurement;
use crate::params::Params;
use crate::replay::{Event, Log, LogError};
use std::path::Path;

/// Why a calibration was refused. Every message says what was wrong and, where it can, what to
/// do about it.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// The file cannot be read, or what is in it is not what was asked for (the same errors,
    /// and words, as `sans replay`'s).
    #[error(transparent)]
    Read(#[from] LogError),
    /// The data were read but cannot give a trustworthy calibration.
    #[error("{0}")]
    Data(String),
    #[error("cannot write '{path}': {source}")]
    Write {
        path: String,
        source: std::io::Error,
    },
}

/// A CSV of numbers read by header name: the columns asked for, every row parsed.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// `rows[i][j]`: row i, the j-th of the columns asked for.
    pub rows: Vec<Vec<f64>>,
    /// The names the columns were found under (the first alternative that matched).
    pub names: Vec<String>,
}

/// Reads a CSV with a header row; `columns[j]` lists the accepted names of column j (matched
/// case-insensitively, surrounding spaces ignored). Lines starting with `#` are comments. Every
/// value must be a finite number: a bad cell is an error naming its line and column, not a
/// skipped row (a half-read swing would fit silently worse).
pub fn read_csv(path: &Path, columns: &[&[&str]]) -> Result<Table, CalibError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| {
        CalibError::from(LogError::Io {
            path: shown.clone(),
            source,
        })
    })?;
    parse_csv(&text, &shown, columns)
}

/// [`read_csv`] on text; `path` is only for messages.
pub fn parse_csv(text: &str, path: &str, columns: &[&[&str]]) -> Result<Table, CalibError> {
    let content = |why: String| {
        CalibError::from(LogError::Content {
            path: path.to_string(),
            why,
        })
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (_, header) = lines
        .next()
        .ok_or_else(|| content("empty: expected a header row and data rows".into()))?;
    // Matched in lower case, shown as the file has it.
    let shown_header = header;
    let header: Vec<String> = header
        .split(',')
        .map(|h| h.trim().to_ascii_lowercase())
        .collect();
    let mut index = Vec::with_capacity(columns.len());
    let mut names = Vec::with_capacity(columns.len());
    for alternatives in columns {
        let found = alternatives
            .iter()
            .find_map(|a| header.iter().position(|h| h == a).map(|i| (i, *a)));
        let (i, name) = found.ok_or_else(|| {
            content(format!(
                "no column {} in the header ({shown_header})",
                alternatives.join(" or "),
            ))
        })?;
        index.push(i);
        names.push(name.to_string());
    }
    let mut rows = Vec::new();
    for (line, l) in lines {
        let cells: Vec<&str> = l.split(',').map(str::trim).collect();
        let mut row = Vec::with_capacity(index.len());
        for (&i, name) in index.iter().zip(&names) {
            let cell = cells.get(i).ok_or_else(|| {
                CalibError::from(LogError::Line {
                    path: path.to_string(),
                    line,
                    why: format!("{} cells, the header has {}", cells.len(), header.len()),
                })
            })?;
            let v: f64 = cell
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite())
                .ok_or_else(|| {
                    CalibError::from(LogError::Line {
                        path: path.to_string(),
                        line,
                        why: format!("{name} '{cell}' is not a finite number"),
                    })
                })?;
            row.push(v);
        }
        rows.push(row);
    }
    Ok(Table { rows, names })
}

/// Writes `text` to `path` atomically: a temporary file beside it, flushed, renamed over it;
/// on any error the previous file is untouched and the temporary file removed.
pub fn write_atomic(path: &Path, text: &str) -> Result<(), CalibError> {
    crate::atomic_file::write(path, text.as_bytes()).map_err(|source| CalibError::Write {
        path: path.display().to_string(),
        source,
    })
}

/// Every measurement of a log `sans replay` reads, in the log's order: a recording's bytes
/// through its inputs' decoders (with their mounting and calibration), a raw log's as read.
pub fn log_measurements(log: &Log, params: &Params) -> Vec<Measurement> {
    crate::replay::predecode(log, params)
        .events
        .into_iter()
        .filter_map(|e| match e {
            Event::Measurement(m) | Event::Decoded(m) => Some(m),
            _ => None,
        })
        .collect()
}

/// Writes parameters in the `[params]` format `--config` loads. A file that exists must already
/// be a configuration the unit loads: its other parameters and `[[input]]` tables are kept and
/// these values set (its comments are not: the file is rewritten from its TOML), so a tuned
/// config gains a deviation table without losing its gains. The result is checked by the
/// config loader before it replaces anything, and written atomically.
pub fn write_params(path: &Path, values: &[(String, f64)], header: &str) -> Result<(), CalibError> {
    let shown = path.display().to_string();
    let mut table = match std::fs::read_to_string(path) {
        Ok(text) => {
            Config::parse(&text, &shown).map_err(|e| {
                CalibError::from(LogError::Content {
                    path: shown.clone(),
                    why: format!("not overwritten, it is not a config the unit loads: {e}"),
                })
            })?;
            text.parse::<toml::Table>().map_err(|e| {
                CalibError::from(LogError::Content {
                    path: shown.clone(),
                    why: e.to_string(),
                })
            })?
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => toml::Table::new(),
        Err(source) => {
            return Err(CalibError::from(LogError::Io {
                path: shown,
                source,
            }))
        }
    };
    let params = table
        .entry("params")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let toml::Value::Table(params) = params else {
        return Err(CalibError::from(LogError::Content {
            path: shown,
            why: "[params] is not a table".into(),
        }));
    };
    for (name, v) in values {
        params.insert(name.clone(), toml::Value::Float(*v));
    }
    let mut text = String::new();
    for line in header.lines() {
        text.push_str("# ");
        text.push_str(line);
        text.push('\n');
    }
    text.push_str(&table.to_string());
    Config::parse(&text, &shown)
        .map_err(|e| CalibError::Data(format!("the values are not loadable: {e}")))?;
    write_atomic(path, &text)
}

/// Root mean square and largest magnitude of a set of values (0, 0 when empty).
pub fn rms_max(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
    let (mut sum_sq, mut max, mut n) = (0.0, 0.0f64, 0usize);
    for v in values {
        sum_sq += v * v;
        max = max.max(v.abs());
        n += 1;
    }
    if n == 0 {
        (0.0, 0.0)
    } else {
        ((sum_sq / n as f64).sqrt(), max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_by_header_name_with_comments_and_bad_cells() {
        let t = parse_csv(
            "# swing\nCompass_deg, reference_deg\n10,12.5\n\n20 , 21\n",
            "s.csv",
            &[&["reference_deg"], &["compass_deg"]],
        )
        .unwrap();
        assert_eq!(t.rows, vec![vec![12.5, 10.0], vec![21.0, 20.0]]);
        let e = parse_csv("a,b\n1,x\n", "s.csv", &[&["a"], &["b"]]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "'s.csv' line 2: b 'x' is not a finite number"
        );
        let e = parse_csv("a,b\n1,nan\n", "s.csv", &[&["a"], &["b"]]).unwrap_err();
        assert!(e.to_string().contains("not a finite number"), "{e}");
        let e = parse_csv("a,b\n", "s.csv", &[&["c", "d"]]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "'s.csv': no column c or d in the header (a,b)"
        );
        // Names match in any case; the header is shown as the file has it.
        let e = parse_csv("$IIRMC,1,A\n", "x.nmea", &[&["reference_deg"]]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "'x.nmea': no column reference_deg in the header ($IIRMC,1,A)"
        );
        assert!(parse_csv("A, B\n1,2\n", "s.csv", &[&["a"], &["b"]]).is_ok());
    }

    #[test]
    fn rms_and_max() {
        let (r, m) = rms_max([3.0, -4.0]);
        assert!((r - 12.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(m, 4.0);
        assert_eq!(rms_max([]), (0.0, 0.0));
    }
}
