//! The commands, one module each: each validates its arguments, runs, and reports; what they
//! share (the error type, standard output, `--config`/`--set`/`--gps-outage`, reading a log
//! with a hint) is here.

pub mod calibrate;
pub mod compare;
pub mod params;
pub mod plot;
pub mod replay;
pub mod run;
pub mod sim;
pub mod tune;

use crate::cli;
use sans::config::Config;
use sans::offline::{Outage, RunError};
use std::io::ErrorKind::BrokenPipe;
use std::io::Write;

/// An error and the exit code it maps to.
pub struct Failure {
    pub code: u8,
    pub message: String,
}

impl From<RunError> for Failure {
    fn from(e: RunError) -> Self {
        Failure {
            code: 2,
            message: e.to_string(),
        }
    }
}

fn bad_args(message: String) -> Failure {
    Failure { code: 2, message }
}

/// Opens an output for writing ("-": standard output) before any work, so an unwritable path
/// fails at once.
fn open_out(out: &str) -> Result<Box<dyn Write>, Failure> {
    Ok(if out == "-" {
        Box::new(std::io::stdout().lock())
    } else {
        Box::new(std::fs::File::create(out).map_err(|e| Failure {
            code: 1,
            message: format!("cannot write '{out}': {e}"),
        })?)
    })
}

/// `--config`, `--set` and `--gps-outage`, read and checked.
struct Read {
    /// The config's parameters, then the `--set`s, in order.
    sets: Vec<(String, f64)>,
    /// The `--set`s alone (a `SIM_…` one is refused where no simulation runs; the config's
    /// `[params]` may hold them for the commands that simulate).
    cli_sets: Vec<(String, f64)>,
    outages: Vec<Outage>,
    config: Config,
}

fn read_overrides(o: &cli::Overrides) -> Result<Read, Failure> {
    let config = match &o.config {
        Some(path) => Config::load(path).map_err(|e| bad_args(e.to_string()))?,
        None => Config::default(),
    };
    let cli_sets = parse_sets(&o.sets)?;
    let mut sets = config.params.clone();
    sets.extend(cli_sets.iter().cloned());
    let outages = o
        .gps_outages
        .iter()
        .map(|g| {
            g.parse::<Outage>().map_err(|_| {
                bad_args(format!(
                    "--gps-outage '{g}' is not START_S:END_S with 0 <= START_S < END_S"
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Read {
        sets,
        cli_sets,
        outages,
        config,
    })
}

/// `--set`s as typed: each name resolved (`K1` is SANS_K1) and its value checked.
fn parse_sets(sets: &[String]) -> Result<Vec<(String, f64)>, Failure> {
    use sans::params::{parse_set, ParamError};
    sets.iter()
        .map(|s| match parse_set(s) {
            Ok((name, value)) => Ok((name.to_string(), value)),
            Err(ParamError::Syntax(_)) => Err(bad_args(format!(
                "--set '{s}' is not NAME=VALUE with a number as VALUE"
            ))),
            Err(e) => Err(bad_args(format!("--set {s}: {e}"))),
        })
        .collect()
}

/// Refuses a `--set` of a simulator parameter (`SIM_…`) where there is no simulation for it to
/// change; `place` says what runs instead ("sans replay").
fn no_simulator_sets(sets: &[(String, f64)], place: &str) -> Result<(), Failure> {
    match sets.iter().find(|(n, _)| sans::params::is_simulator(n)) {
        Some((n, v)) => Err(bad_args(format!(
            "--set {n}={v}: {n} changes the simulated sensors, and {place} has none (it is for sans sim, sans compare and sans run without [[input]] tables)"
        ))),
        None => Ok(()),
    }
}

/// What a file that `sans replay` could not read as a log looks like, from its first line, and
/// the command that reads it; `None` when it looks like nothing the program reads.
fn kind_hint(path: &std::path::Path) -> Option<String> {
    let mut head = vec![0u8; 4096];
    let n = std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read(&mut f, &mut head))
        .ok()?;
    let text = String::from_utf8_lossy(&head[..n]);
    let first = text
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))?;
    let has = |c: &str| first.split(',').any(|h| h.trim() == c);
    let what = if has("gyr_x_rad_s") {
        "a BROAD recording: add --format broad"
    } else if has("t_s") && has("roll_deg") {
        "the CSV of a run (sans sim or sans replay --out), which `sans plot` draws"
    } else if has("reference_deg") && has("compass_deg") {
        "a compass swing, which `sans calibrate compass` fits"
    } else if (has("mx") && has("my")) || has("mag_x_ut") {
        "raw magnetometer readings, which `sans calibrate mag` fits"
    } else {
        return None;
    };
    let shown: String = first.chars().take(60).collect();
    let more = if first.chars().count() > 60 {
        "…"
    } else {
        ""
    };
    Some(format!("its first line '{shown}{more}' says it is {what}"))
}

/// A log `sans replay` and `sans tune` read, or the one-line error with [`kind_hint`]'s hint.
fn read_log_or_hint(
    path: &std::path::Path,
    params: &sans::params::Params,
    nmea_mounting: sans::inputs::nmea::NmeaMounting,
) -> Result<sans::replay::Log, Failure> {
    sans::replay::read_log(path, params, nmea_mounting).map_err(|e| {
        let hint = match &e {
            sans::replay::LogError::Io { .. } => None,
            _ => kind_hint(path),
        };
        bad_args(match hint {
            Some(h) => format!("{e}; {h}"),
            None => e.to_string(),
        })
    })
}

/// Whether a write failed because its reader closed the pipe (`| head`), however wrapped (the
/// csv crate wraps an I/O error in its own).
fn closed_pipe(e: &std::io::Error) -> bool {
    e.kind() == BrokenPipe
        || e.get_ref()
            .and_then(|inner| inner.downcast_ref::<csv::Error>())
            .is_some_and(|c| matches!(c.kind(), csv::ErrorKind::Io(i) if i.kind() == BrokenPipe))
}

/// Standard output, where a closed pipe (`| head`) is not a failure and never a panic.
fn print_out(text: &str) -> Result<(), Failure> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|_| out.flush()) {
        Err(e) if !closed_pipe(&e) => Err(Failure {
            code: 1,
            message: format!("cannot write to standard output: {e}"),
        }),
        _ => Ok(()),
    }
}

/// The names of the options that were given, in the order listed: for a refusal that names
/// every option that cannot take effect ("--sim, --seed are for …").
fn given(options: &[(&'static str, bool)]) -> Vec<&'static str> {
    options
        .iter()
        .filter(|(_, g)| *g)
        .map(|(name, _)| *name)
        .collect()
}

/// How an NMEA log's instruments are mounted: as the config's first NMEA `[[input]]` says, or
/// the default mounting without one.
fn nmea_mounting(config: &Config) -> sans::inputs::nmea::NmeaMounting {
    config
        .inputs
        .iter()
        .find(|i| i.format == sans::inputs::Format::Nmea)
        .map(|i| i.mounting.nmea())
        .unwrap_or_default()
}

/// The outcome of writing to `out` ("-": standard output): `Ok(true)` written; `Ok(false)` the
/// reader closed standard output (`| head`) and has all it wanted, a quiet stop; otherwise a
/// failure (exit 1) naming the file.
fn written(result: std::io::Result<()>, out: &str) -> Result<bool, Failure> {
    match result {
        Ok(()) => Ok(true),
        Err(e) if out == "-" && closed_pipe(&e) => Ok(false),
        Err(e) => Err(Failure {
            code: 1,
            message: format!("cannot write '{out}': {e}"),
        }),
    }
}

/// A log's parameters: the defaults, the log's own values, the user's over them; a value the
/// log's does not allow is named with the log.
fn over_log(
    log: &sans::replay::Log,
    user: &[(String, f64)],
    path: &std::path::Path,
) -> Result<sans::params::Params, Failure> {
    sans::params::Params::with_values(log.params.iter().chain(user))
        .map_err(|e| bad_args(format!("{}: {e}", path.display())))
}
