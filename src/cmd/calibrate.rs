//! `sans calibrate`: compass deviation, magnetometer iron, gyro biases. Each fit's figures go
//! to standard error, the result to standard output (a config snippet) and to the file asked
//! for.

use super::{bad_args, given, nmea_mounting, print_out, read_log_or_hint, Failure};
use crate::cli::{self, CompassArgs, GyroArgs, MagArgs};
use sans::calibrate::{self, compass, gyro, mag, CalibError};
use sans::config::Config;
use sans::offline::RunError;
use sans::params::Params;
use std::path::{Path, PathBuf};

pub fn run(what: cli::Calibrate) -> Result<(), Failure> {
    match what {
        cli::Calibrate::Compass(a) => compass_table(CompassConfig::from_args(a)?),
        cli::Calibrate::Mag(a) => mag_iron(a),
        cli::Calibrate::Gyro(a) => gyro_biases(a),
    }
}

/// A calibration error: a file that cannot be written is a failure (1), the rest the user's
/// input to fix (2).
fn fail(e: CalibError) -> Failure {
    Failure {
        code: match e {
            CalibError::Write { .. } => 1,
            _ => 2,
        },
        message: e.to_string(),
    }
}

/// The config of `--config` (or none) and its `[params]` over the defaults.
fn load_params(config: Option<&Path>) -> Result<(Config, Params), Failure> {
    let config = match config {
        Some(path) => Config::load(path).map_err(|e| bad_args(e.to_string()))?,
        None => Config::default(),
    };
    let params = Params::with_values(&config.params).map_err(RunError::from)?;
    Ok((config, params))
}

/// Where `sans calibrate compass` takes its pairs of reading and magnetic heading from.
pub enum CompassSource {
    /// A swing CSV (reference_deg, compass_deg).
    Swing,
    /// `--from-gps`: a log's compass against GPS course over ground.
    Gps {
        opts: compass::GpsOptions,
        /// The config whose `[params]` and first NMEA input apply to the log.
        config: Option<PathBuf>,
    },
}

/// `sans calibrate compass`'s arguments, checked.
pub struct CompassConfig {
    pub file: PathBuf,
    pub source: CompassSource,
    pub write_params: Option<PathBuf>,
}

impl CompassConfig {
    pub fn from_args(a: CompassArgs) -> Result<CompassConfig, Failure> {
        if !a.from_gps {
            let given = given(&[
                ("--min-speed", a.min_speed.is_some()),
                ("--max-turn", a.max_turn.is_some()),
                ("--decl-deg", a.decl_deg.is_some()),
                ("--config", a.config.is_some()),
            ]);
            if let Some(first) = given.first() {
                return Err(bad_args(format!(
                    "{first} is for --from-gps (a log's compass against GPS course over ground): add --from-gps, or leave {} out for a swing CSV",
                    given.join(", ")
                )));
            }
            return Ok(CompassConfig {
                file: a.file,
                source: CompassSource::Swing,
                write_params: a.write_params,
            });
        }
        let (min_speed, max_turn) = (a.min_speed.unwrap_or(1.0), a.max_turn.unwrap_or(3.0));
        for (name, v) in [("--min-speed", min_speed), ("--max-turn", max_turn)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad_args(format!("{name} {v} is not a positive number")));
            }
        }
        if a.decl_deg
            .is_some_and(|d| !(d.is_finite() && d.abs() <= 180.0))
        {
            return Err(bad_args(format!(
                "--decl-deg {} is not a number in [-180, 180]",
                a.decl_deg.unwrap_or(0.0)
            )));
        }
        let opts = compass::GpsOptions {
            min_speed_m_s: min_speed,
            max_turn_deg_s: max_turn,
            declination_deg: a.decl_deg,
            ..Default::default()
        };
        Ok(CompassConfig {
            file: a.file,
            source: CompassSource::Gps {
                opts,
                config: a.config,
            },
            write_params: a.write_params,
        })
    }
}

/// `sans calibrate compass`: the deviation table SANS_DEV_000..350 fitted to the pairs.
fn compass_table(c: CompassConfig) -> Result<(), Failure> {
    let shown = c.file.display().to_string();
    let pairs = match &c.source {
        CompassSource::Swing => swing_pairs(&c.file)?,
        CompassSource::Gps { opts, config } => gps_pairs(&c.file, opts, config.as_deref())?,
    };
    let f = compass::fit(&pairs).map_err(|e| fail(CalibError::Data(format!("{shown}: {e}"))))?;
    let co = &f.coefficients;
    eprintln!(
        "sans: {} points, largest gap {:.0}°; deviation = {:+.3} {:+.3} sinψ {:+.3} cosψ {:+.3} sin2ψ {:+.3} cos2ψ deg",
        f.points, f.largest_gap_deg, co.a_deg, co.b_deg, co.c_deg, co.d_deg, co.e_deg
    );
    eprintln!(
        "sans: magnetic − reading: RMS {:.3}°, max {:.3}° without the table; RMS {:.3}°, max {:.3}° with it",
        f.before_rms_deg, f.before_max_deg, f.after_rms_deg, f.after_max_deg
    );
    eprintln!("sans: per 10° of reading: from_deg points before_deg after_deg");
    for s in &f.sectors {
        eprintln!(
            "sans:   {:5.0} {:4} {:+7.3} {:+7.3}",
            s.from_deg, s.points, s.before_deg, s.after_deg
        );
    }
    let from_gps = matches!(c.source, CompassSource::Gps { .. });
    let header = format!(
        "sans calibrate compass{} {shown}: {} points; magnetic - reading RMS {:.3} deg before, {:.3} deg after\nmagnetic = reading + deviation(reading), deviation = {:+.3} {:+.3} sin {:+.3} cos {:+.3} sin2 {:+.3} cos2 deg",
        if from_gps { " --from-gps" } else { "" },
        f.points, f.before_rms_deg, f.after_rms_deg, co.a_deg, co.b_deg, co.c_deg, co.d_deg, co.e_deg
    );
    let values = f.params();
    if let Some(path) = &c.write_params {
        calibrate::write_params(path, &values, &header).map_err(fail)?;
        eprintln!("sans: wrote the table to {}", path.display());
    }
    let mut text: String = header.lines().map(|l| format!("# {l}\n")).collect();
    text.push_str("[params]\n");
    for (n, v) in &values {
        text.push_str(&format!("{n} = {v:?}\n"));
    }
    print_out(&text)
}

/// A log's compass readings paired with GPS course over ground, with what was kept said.
fn gps_pairs(
    file: &Path,
    opts: &compass::GpsOptions,
    config: Option<&Path>,
) -> Result<Vec<compass::Pair>, Failure> {
    let (config, params) = load_params(config)?;
    let log = read_log_or_hint(file, &params, nmea_mounting(&config))?;
    let (points, s) = compass::pairs_from_log(&log, &params, opts).map_err(fail)?;
    eprintln!(
        "sans: {} {}: {} fixes, {} with course, {} at {} m/s or more, {} steady (turning {} deg/s at most), {} paired with a compass reading; {} sectors of 10° with {} pairs or more",
        log.kind, file.display(), s.fixes, s.with_course, s.fast_enough, opts.min_speed_m_s, s.steady, opts.max_turn_deg_s, s.paired, s.sectors_used, opts.min_per_sector
    );
    eprintln!("sans: caveat: course over ground includes leeway and the current's set; they are fitted as deviation");
    Ok(points)
}

/// A swing CSV's pairs; a file of another kind gets the hint of what would read it.
fn swing_pairs(file: &Path) -> Result<Vec<compass::Pair>, Failure> {
    compass::read_swing(file).map_err(|e| {
        let wrong_kind = match &e {
            CalibError::Read(sans::replay::LogError::Content { why, .. }) => {
                why.starts_with("no column")
            }
            // Not text: a .tlog, say.
            CalibError::Read(sans::replay::LogError::Io { source, .. }) => {
                source.kind() == std::io::ErrorKind::InvalidData
            }
            _ => false,
        };
        let mut f = fail(e);
        if wrong_kind {
            f.message += "; a swing CSV has the columns reference_deg and compass_deg, and a log (NMEA, a recording, a .tlog) needs --from-gps";
        }
        f
    })
}

/// `sans calibrate mag`: hard and soft iron from an ellipsoid fit, as `[[input]]` keys.
fn mag_iron(a: MagArgs) -> Result<(), Failure> {
    let MagArgs { file, write } = a;
    let raw = mag::read_raw(&file).map_err(fail)?;
    let shown = file.display().to_string();
    let f = mag::fit(&raw).map_err(|e| fail(CalibError::Data(format!("{shown}: {e}"))))?;
    eprintln!(
        "sans: {} readings; |B| mean {:.3}, std {:.3} ({:.2} %), {:.3} to {:.3} before; mean {:.3}, std {:.3} ({:.2} %), {:.3} to {:.3} after (the file's unit); directions spread {:.3}",
        f.samples, f.before.mean, f.before.std, f.before.std_percent(), f.before.min, f.before.max,
        f.after.mean, f.after.std, f.after.std_percent(), f.after.min, f.after.max, f.direction_spread
    );
    let text = mag::snippet(&f, &shown);
    if let Some(path) = write {
        calibrate::write_atomic(&path, &text).map_err(fail)?;
        eprintln!("sans: wrote the [[input]] keys to {}", path.display());
    }
    print_out(&text)
}

/// `sans calibrate gyro`: the biases from a recording at rest, a CSV (sensor axes) or any log
/// `sans replay` reads (body axes, after the mounting).
fn gyro_biases(a: GyroArgs) -> Result<(), Failure> {
    let GyroArgs { log, config } = a;
    let (_, params) = load_params(config.as_deref())?;
    let head = std::fs::read(&log).map_err(|source| {
        fail(CalibError::from(sans::replay::LogError::Io {
            path: log.display().to_string(),
            source,
        }))
    })?;
    let first_line = String::from_utf8_lossy(&head[..head.len().min(4096)])
        .lines()
        .find(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .unwrap_or("")
        .to_ascii_lowercase();
    let csv = first_line.split(',').any(|h| {
        let h = h.trim();
        h == "gx" || h == "gyr_x_rad_s"
    });
    let (data, axes) = if csv {
        (
            gyro::from_csv(&log).map_err(fail)?,
            "the file's sensor axes",
        )
    } else {
        // The default NMEA mounting: of --config only the [params] are applied here.
        let l = read_log_or_hint(&log, &params, Default::default())?;
        (
            gyro::from_log(&l, &params).map_err(fail)?,
            "body FRD, after the inputs' mounting",
        )
    };
    let shown = log.display().to_string();
    let b = gyro::estimate(&data, params.get("SANS_CAL_S"))
        .map_err(|e| fail(CalibError::Data(format!("{shown}: {e}"))))?;
    print_out(&gyro::report(&b, &shown, axes))
}
