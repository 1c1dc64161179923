//! `sans calibrate`: compass deviation, magnetometer iron, gyro biases.

use super::{bad_args, print_out, read_log_or_hint, Failure};
use crate::cli;
use sans::config::Config;
use sans::offline::RunError;

/// `sans calibrate`: the fit, its figures on standard error, the result on standard output (a
/// config snippet) and in the file asked for.
pub fn run(what: cli::Calibrate) -> Result<(), Failure> {
    use sans::calibrate::{self, compass, gyro, mag, CalibError};
    let fail = |e: CalibError| Failure {
        code: match e {
            CalibError::Write { .. } => 1,
            _ => 2,
        },
        message: e.to_string(),
    };
    let load_params =
        |config: &Option<std::path::PathBuf>| -> Result<(Config, sans::params::Params), Failure> {
            let config = match config {
                Some(path) => Config::load(path).map_err(|e| bad_args(e.to_string()))?,
                None => Config::default(),
            };
            let mut params = sans::params::Params::default();
            for (n, v) in &config.params {
                params.set(n, *v).map_err(RunError::from)?;
            }
            Ok((config, params))
        };
    match what {
        cli::Calibrate::Compass {
            file,
            from_gps,
            min_speed,
            max_turn,
            decl_deg,
            config,
            write_params,
        } => {
            let shown = file.display().to_string();
            if !from_gps {
                let given: Vec<&str> = [
                    ("--min-speed", min_speed.is_some()),
                    ("--max-turn", max_turn.is_some()),
                    ("--decl-deg", decl_deg.is_some()),
                    ("--config", config.is_some()),
                ]
                .iter()
                .filter(|(_, g)| *g)
                .map(|(n, _)| *n)
                .collect();
                if let Some(first) = given.first() {
                    return Err(bad_args(format!(
                        "{first} is for --from-gps (a log's compass against GPS course over ground): add --from-gps, or leave {} out for a swing CSV",
                        given.join(", ")
                    )));
                }
            }
            let (min_speed, max_turn) = (min_speed.unwrap_or(1.0), max_turn.unwrap_or(3.0));
            let pairs = if from_gps {
                for (name, v) in [("--min-speed", min_speed), ("--max-turn", max_turn)] {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(bad_args(format!("{name} {v} is not a positive number")));
                    }
                }
                if decl_deg.is_some_and(|d| !(d.is_finite() && d.abs() <= 180.0)) {
                    return Err(bad_args(format!(
                        "--decl-deg {} is not a number in [-180, 180]",
                        decl_deg.unwrap_or(0.0)
                    )));
                }
                let (config, params) = load_params(&config)?;
                let nmea_mounting = config
                    .inputs
                    .iter()
                    .find(|i| i.format == sans::inputs::Format::Nmea)
                    .map(|i| i.mounting.nmea())
                    .unwrap_or_default();
                let log = read_log_or_hint(&file, &params, nmea_mounting)?;
                let opts = compass::GpsOptions {
                    min_speed_m_s: min_speed,
                    max_turn_deg_s: max_turn,
                    declination_deg: decl_deg,
                    ..Default::default()
                };
                let (points, s) = compass::pairs_from_log(&log, &params, &opts).map_err(fail)?;
                eprintln!(
                    "sans: {} {shown}: {} fixes, {} with course, {} at {min_speed} m/s or more, {} steady (turning {max_turn} deg/s at most), {} paired with a compass reading; {} sectors of 10° with {} pairs or more",
                    log.kind, s.fixes, s.with_course, s.fast_enough, s.steady, s.paired, s.sectors_used, opts.min_per_sector
                );
                eprintln!("sans: caveat: course over ground includes leeway and the current's set; they are fitted as deviation");
                points
            } else {
                compass::read_swing(&file).map_err(|e| {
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
                })?
            };
            let f = compass::fit(&pairs)
                .map_err(|e| fail(CalibError::Data(format!("{shown}: {e}"))))?;
            let c = &f.coefficients;
            eprintln!(
                "sans: {} points, largest gap {:.0}°; deviation = {:+.3} {:+.3} sinψ {:+.3} cosψ {:+.3} sin2ψ {:+.3} cos2ψ deg",
                f.points, f.largest_gap_deg, c.a_deg, c.b_deg, c.c_deg, c.d_deg, c.e_deg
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
            let header = format!(
                "sans calibrate compass{} {shown}: {} points; magnetic - reading RMS {:.3} deg before, {:.3} deg after\nmagnetic = reading + deviation(reading), deviation = {:+.3} {:+.3} sin {:+.3} cos {:+.3} sin2 {:+.3} cos2 deg",
                if from_gps { " --from-gps" } else { "" },
                f.points, f.before_rms_deg, f.after_rms_deg, c.a_deg, c.b_deg, c.c_deg, c.d_deg, c.e_deg
            );
            let values = f.params();
            if let Some(path) = write_params {
                calibrate::write_params(&path, &values, &header).map_err(fail)?;
                eprintln!("sans: wrote the table to {}", path.display());
            }
            let mut text: String = header.lines().map(|l| format!("# {l}\n")).collect();
            text.push_str("[params]\n");
            for (n, v) in &values {
                text.push_str(&format!("{n} = {v:?}\n"));
            }
            print_out(&text)?;
            Ok(())
        }
        cli::Calibrate::Mag { file, write } => {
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
            print_out(&text)?;
            Ok(())
        }
        cli::Calibrate::Gyro { log, config } => {
            let (_, params) = load_params(&config)?;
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
                let l = read_log_or_hint(&log, &params, Default::default())?;
                (
                    gyro::from_log(&l, &params).map_err(fail)?,
                    "body FRD, after the inputs' mounting",
                )
            };
            let shown = log.display().to_string();
            let b = gyro::estimate(&data, params.get("SANS_CAL_S"))
                .map_err(|e| fail(CalibError::Data(format!("{shown}: {e}"))))?;
            print_out(&gyro::report(&b, &shown, axes))?;
            Ok(())
        }
    }
}
