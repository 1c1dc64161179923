//! `sans replay`: a log through the filter (a recording, NMEA, a .tlog), or a BROAD trial.

use super::{
    bad_args, closed_pipe, no_simulator_sets, open_out, parse_sets, print_out, read_log_or_hint,
    read_overrides, Failure, Read,
};
use crate::cli::{self, LogFormat, ReplayArgs};
use sans::offline::{self, RunError};

pub fn run(a: ReplayArgs) -> Result<(), Failure> {
    let ReplayArgs {
        log,
        format,
        overrides,
        out,
        dr_windows,
        dr_start,
    } = a;
    match format {
        LogFormat::Broad => replay_broad(log, &overrides, out, dr_windows.or(dr_start)),
        LogFormat::Auto => replay(log, &overrides, out, dr_windows, dr_start),
    }
}

fn replay(
    log_path: std::path::PathBuf,
    overrides: &cli::Overrides,
    out: Option<String>,
    dr_windows: Option<f64>,
    dr_start: Option<f64>,
) -> Result<(), Failure> {
    use sans::replay;
    let Read {
        sets: user,
        outages,
        config,
    } = read_overrides(overrides)?;
    no_simulator_sets(&parse_sets(&overrides.sets)?, "sans replay")?;
    if dr_start.is_some() && dr_windows.is_none() {
        return Err(bad_args(
            "--dr-start is where the first --dr-windows window starts: give --dr-windows SECONDS too, or leave --dr-start out".into(),
        ));
    }
    let dr_start = dr_start.unwrap_or(300.0);
    if out.as_deref() == Some("-") && dr_windows.is_some() {
        return Err(bad_args(
            "--out - and --dr-windows would both write to standard output: give --out a file"
                .into(),
        ));
    }
    if let Some(w) = dr_windows {
        if !(w.is_finite() && w > 0.0) {
            return Err(bad_args(format!(
                "--dr-windows {w} is not a positive number of seconds"
            )));
        }
    }
    if !(dr_start.is_finite() && dr_start >= 0.0) {
        return Err(bad_args(format!(
            "--dr-start {dr_start} is not a number of seconds >= 0"
        )));
    }
    // An NMEA log's instruments are mounted as the config's first NMEA input says.
    let nmea_mounting = config
        .inputs
        .iter()
        .find(|i| i.format == sans::inputs::Format::Nmea)
        .map(|i| i.mounting.nmea())
        .unwrap_or_default();
    // The user's values are checked before the log is read; the log's own come first.
    let mut params = sans::params::Params::default();
    for (n, v) in &user {
        params.set(n, *v).map_err(RunError::from)?;
    }
    let mut sink = out.as_deref().map(open_out).transpose()?;
    let log = read_log_or_hint(&log_path, &params, nmea_mounting)?;
    let mut params = sans::params::Params::default();
    for (n, v) in log.params.iter().chain(user.iter()) {
        params
            .set(n, *v)
            .map_err(|e| bad_args(format!("{}: {e}", log_path.display())))?;
    }
    let result = replay::replay(&log, &params, &outages).map_err(|e| bad_args(e.to_string()))?;
    // Options that could not take effect on this log are refused before anything is written.
    let span = match (result.fixes.first(), result.fixes.last()) {
        (Some(a), Some(b)) => format!(
            "its {} fixes are from {:.0} s to {:.0} s on its clock",
            result.fixes.len(),
            a.t_s,
            b.t_s
        ),
        _ => "it has no GPS fix".to_string(),
    };
    if let Some(o) = outages
        .iter()
        .find(|o| !result.fixes.iter().any(|f| o.contains(f.t_s)))
    {
        return Err(bad_args(format!(
            "--gps-outage {}:{} withholds no fix of {}: {span}",
            o.start_s,
            o.end_s,
            log_path.display()
        )));
    }
    if let Some(length_s) = dr_windows {
        let last_fix_s = result.fixes.last().map_or(f64::NEG_INFINITY, |f| f.t_s);
        if dr_start + length_s >= last_fix_s {
            return Err(bad_args(format!(
                "no {length_s} s window from {dr_start} s (--dr-windows, --dr-start) ends before the last fix of {}: {span}; give a smaller --dr-windows or --dr-start",
                log_path.display()
            )));
        }
    }
    eprintln!("sans: {} {}: {}", log.kind, log_path.display(), log.summary);
    if let Some(sink) = sink.as_mut() {
        // A recording's CSV is laid out as its live run's; a raw log's has GPS if it had fixes.
        let gps = if log.inputs.is_empty() {
            !result.fixes.is_empty()
        } else {
            replay::gps_columns(&log.inputs)
        };
        match offline::write_csv(&result.rows, gps, std::io::BufWriter::new(sink)) {
            // A reader that closed standard output (`| head`) has all it wanted.
            Err(e) if closed_pipe(&e) && out.as_deref() == Some("-") => return Ok(()),
            Err(e) => {
                return Err(Failure {
                    code: 1,
                    message: format!("cannot write '{}': {e}", out.as_deref().unwrap_or("")),
                })
            }
            Ok(()) => {}
        }
    }
    let c = &result.last.counters;
    let errs: Vec<f64> = result
        .fixes
        .iter()
        .filter(|f| f.withheld)
        .filter_map(|f| f.err_m)
        .collect();
    eprintln!(
        "sans: {} rows, {:.0} s; GPS fixes fused {}, withheld {}{}; inputs rejected {}",
        result.rows.len(),
        result.rows.last().map_or(0.0, |r| r.t_s),
        result.last.gps_fixes_used,
        result.gps_withheld,
        if errs.is_empty() {
            String::new()
        } else {
            format!(
                " (error at withheld fixes: max {:.1} m)",
                errs.iter().cloned().fold(0.0, f64::max)
            )
        },
        c.total_rejected()
    );
    for (name, s) in &result.inputs {
        eprintln!(
            "sans: input {name}: {} bytes, {} used, {} unused, {} malformed",
            s.bytes, s.used, s.unused, s.malformed
        );
    }
    if let Some(length_s) = dr_windows {
        let windows = replay::dr_windows(&log, &params, dr_start, length_s)
            .map_err(|e| bad_args(e.to_string()))?;
        if windows.is_empty() {
            return Err(bad_args(format!(
                "no {length_s} s window from {dr_start} s (--dr-windows, --dr-start) has a fix before it and one after it: {span}"
            )));
        }
        let mut table =
            String::from("window_start_s,window_end_s,distance_m,filter_err_m,plain_dr_err_m\n");
        for w in &windows {
            table += &format!(
                "{:.0},{:.0},{:.1},{:.1},{:.1}\n",
                w.start_s, w.end_s, w.distance_m, w.filter_err_m, w.plain_err_m
            );
        }
        print_out(&table)?;
        let mean = |f: fn(&replay::Window) -> f64| {
            windows.iter().map(f).sum::<f64>() / windows.len().max(1) as f64
        };
        let better = windows
            .iter()
            .filter(|w| w.filter_err_m < w.plain_err_m)
            .count();
        eprintln!(
            "sans: {} windows of {length_s} s: mean error filter {:.1} m, plain dead reckoning {:.1} m; filter better in {better}",
            windows.len(),
            mean(|w| w.filter_err_m),
            mean(|w| w.plain_err_m),
        );
    }
    Ok(())
}

/// `sans replay --format broad`: a BROAD recording through the filter, its q_ES per sample to
/// `--out`, and BROAD's RMSEs when the file has the truth.
fn replay_broad(
    log_path: std::path::PathBuf,
    overrides: &cli::Overrides,
    out: Option<String>,
    dr_windows: Option<f64>,
) -> Result<(), Failure> {
    use sans::replay::broad;
    let Read {
        sets: user,
        outages,
        ..
    } = read_overrides(overrides)?;
    // A BROAD recording has no GPS to withhold.
    if !outages.is_empty() || dr_windows.is_some() {
        return Err(bad_args(
            "--gps-outage, --dr-windows and --dr-start need GPS; a BROAD recording has none".into(),
        ));
    }
    no_simulator_sets(&parse_sets(&overrides.sets)?, "sans replay")?;
    let mut params = sans::params::Params::default();
    for (n, v) in broad::DEFAULT_PARAMS {
        params.set(n, v).map_err(RunError::from)?;
    }
    for (n, v) in &user {
        params.set(n, *v).map_err(RunError::from)?;
    }
    let mut sink = out.as_deref().map(open_out).transpose()?;
    let trial = broad::read(&log_path).map_err(|e| {
        // A log of another kind read as BROAD: the kind it is, told as `sans replay` tells it.
        let other = match std::fs::read(&log_path) {
            Ok(b) if b.starts_with(sans::replay::record::MAGIC.as_bytes()) => Some("a recording"),
            Ok(b) if b.first().is_some_and(|c| *c == b'$' || *c == b'!') => Some("an NMEA log"),
            // A .tlog: each frame after its 8-byte time, a MAVLink 2 or 1 start byte.
            Ok(b) if matches!(b.get(8), Some(0xFD | 0xFE)) => Some("a .tlog"),
            _ => None,
        };
        bad_args(match other {
            Some(kind) => format!("{e}; it looks like {kind}: leave --format broad out"),
            None => e.to_string(),
        })
    })?;
    let q_es = broad::replay(&trial, &params);
    if let Some(sink) = sink.as_mut() {
        match broad::write_estimates(&trial.t_s, &q_es, sink) {
            Err(e) if closed_pipe(&e) && out.as_deref() == Some("-") => return Ok(()),
            Err(e) => {
                return Err(Failure {
                    code: 1,
                    message: format!("cannot write '{}': {e}", out.as_deref().unwrap_or("")),
                })
            }
            Ok(()) => {}
        }
    }
    let span_s = trial.t_s.last().unwrap_or(&0.0) - trial.t_s[0];
    eprintln!(
        "sans: BROAD recording {}: {} samples over {span_s:.2} s, filter {}",
        log_path.display(),
        trial.t_s.len(),
        if params.get("SANS_FILTER") == 1.0 {
            "Kalman"
        } else {
            "complementary"
        }
    );
    match trial.rmse(&q_es) {
        Some(r) => eprintln!(
            "sans: BROAD RMSE over {} movement samples ({} with truth): total {:.3} deg, heading {:.3} deg, inclination {:.3} deg",
            r.movement_samples, r.used_samples, r.total_deg, r.heading_deg, r.inclination_deg
        ),
        None if trial.truth_es.is_some() => {
            eprintln!("sans: no movement sample with truth: no BROAD RMSE")
        }
        None => eprintln!("sans: no truth columns: no BROAD RMSE"),
    }
    Ok(())
}
