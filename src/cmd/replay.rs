//! `sans replay`: a log through the filter (a recording, NMEA, a .tlog), or a BROAD trial.

use super::{
    bad_args, nmea_mounting, no_simulator_sets, open_out, over_log, print_out, read_log_or_hint,
    read_overrides, written, Failure, Read,
};
use crate::cli::{LogFormat, ReplayArgs};
use sans::inputs::nmea::NmeaMounting;
use sans::offline::{self, Outage, RunError};
use sans::params::Params;
use sans::replay::{self, broad, Log, ReplayOutput};
use std::path::PathBuf;

/// `--dr-windows` and `--dr-start`: back-to-back windows without GPS, s on the log's clock.
#[derive(Debug, Clone, Copy)]
pub struct DrWindows {
    pub first_s: f64,
    pub length_s: f64,
}

/// `sans replay`'s arguments for a log (a recording, NMEA, a .tlog), checked.
pub struct ReplayConfig {
    pub log: PathBuf,
    /// The config's `[params]` then the `--set`s, applied over the log's own.
    pub user: Vec<(String, f64)>,
    /// The user's values over the defaults: checked before the log is read.
    pub checked: Params,
    pub outages: Vec<Outage>,
    /// The output CSV, "-" for standard output.
    pub out: Option<String>,
    pub dr: Option<DrWindows>,
    /// How an NMEA log's instruments are mounted (the config's first NMEA input).
    pub nmea_mounting: NmeaMounting,
}

/// `sans replay --format broad`'s arguments, checked.
pub struct BroadConfig {
    pub log: PathBuf,
    /// BROAD's magnetic-north start ([`broad::DEFAULT_PARAMS`]), then the user's.
    pub params: Params,
    /// The estimates' CSV, "-" for standard output.
    pub out: Option<String>,
}

pub fn run(a: ReplayArgs) -> Result<(), Failure> {
    match a.format {
        LogFormat::Broad => replay_broad(BroadConfig::from_args(a)?),
        LogFormat::Auto => replay_log(ReplayConfig::from_args(a)?),
    }
}

impl ReplayConfig {
    /// Every argument checked before the log is read; what depends on the log (an outage
    /// that withholds nothing, windows past its last fix) is checked once it is replayed.
    pub fn from_args(a: ReplayArgs) -> Result<ReplayConfig, Failure> {
        let Read {
            sets: user,
            cli_sets,
            outages,
            config,
        } = read_overrides(&a.overrides)?;
        no_simulator_sets(&cli_sets, "sans replay")?;
        if a.dr_start.is_some() && a.dr_windows.is_none() {
            return Err(bad_args(
                "--dr-start is where the first --dr-windows window starts: give --dr-windows SECONDS too, or leave --dr-start out".into(),
            ));
        }
        let dr_start = a.dr_start.unwrap_or(300.0);
        if a.out.as_deref() == Some("-") && a.dr_windows.is_some() {
            return Err(bad_args(
                "--out - and --dr-windows would both write to standard output: give --out a file"
                    .into(),
            ));
        }
        if let Some(w) = a.dr_windows {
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
        let checked = Params::with_values(&user).map_err(RunError::from)?;
        Ok(ReplayConfig {
            log: a.log,
            user,
            checked,
            outages,
            out: a.out,
            dr: a.dr_windows.map(|length_s| DrWindows {
                first_s: dr_start,
                length_s,
            }),
            nmea_mounting: nmea_mounting(&config),
        })
    }
}

/// `sans replay LOG`: the rows to `--out`, the run's figures on standard error, the
/// `--dr-windows` table on standard output.
fn replay_log(c: ReplayConfig) -> Result<(), Failure> {
    let sink = c.out.as_deref().map(open_out).transpose()?;
    let log = read_log_or_hint(&c.log, &c.checked, c.nmea_mounting)?;
    let params = over_log(&log, &c.user, &c.log)?;
    let result = replay::replay(&log, &params, &c.outages).map_err(|e| bad_args(e.to_string()))?;
    let span = fix_span(&result);
    refuse_ineffective(&c, &result, &span)?;
    eprintln!("sans: {} {}: {}", log.kind, c.log.display(), log.summary);
    if let (Some(sink), Some(out)) = (sink, c.out.as_deref()) {
        // A recording's CSV is laid out as its live run's; a raw log's has GPS if it had fixes.
        let gps = if log.inputs.is_empty() {
            !result.fixes.is_empty()
        } else {
            replay::gps_columns(&log.inputs)
        };
        let w = offline::write_csv(&result.rows, gps, std::io::BufWriter::new(sink));
        if !written(w, out)? {
            return Ok(());
        }
    }
    print_summary(&result);
    match c.dr {
        Some(dr) => dr_table(&log, &params, dr, &span),
        None => Ok(()),
    }
}

/// The log's fixes, for a refusal: "its 12 fixes are from 3 s to 620 s on its clock".
fn fix_span(result: &ReplayOutput) -> String {
    match (result.fixes.first(), result.fixes.last()) {
        (Some(a), Some(b)) => format!(
            "its {} fixes are from {:.0} s to {:.0} s on its clock",
            result.fixes.len(),
            a.t_s,
            b.t_s
        ),
        _ => "it has no GPS fix".to_string(),
    }
}

/// Options that could not take effect on this log are refused before anything is written.
fn refuse_ineffective(c: &ReplayConfig, result: &ReplayOutput, span: &str) -> Result<(), Failure> {
    if let Some(o) = c
        .outages
        .iter()
        .find(|o| !result.fixes.iter().any(|f| o.contains(f.t_s)))
    {
        return Err(bad_args(format!(
            "--gps-outage {}:{} withholds no fix of {}: {span}",
            o.start_s,
            o.end_s,
            c.log.display()
        )));
    }
    if let Some(DrWindows { first_s, length_s }) = c.dr {
        let last_fix_s = result.fixes.last().map_or(f64::NEG_INFINITY, |f| f.t_s);
        if first_s + length_s >= last_fix_s {
            return Err(bad_args(format!(
                "no {length_s} s window from {first_s} s (--dr-windows, --dr-start) ends before the last fix of {}: {span}; give a smaller --dr-windows or --dr-start",
                c.log.display()
            )));
        }
    }
    Ok(())
}

/// The replay's figures on standard error: rows, fixes, the error at withheld fixes, each
/// input's bytes.
fn print_summary(result: &ReplayOutput) {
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
}

/// `--dr-windows`: each window replayed on its own, the table on standard output, the means on
/// standard error.
fn dr_table(log: &Log, params: &Params, dr: DrWindows, span: &str) -> Result<(), Failure> {
    let DrWindows { first_s, length_s } = dr;
    let windows =
        replay::dr_windows(log, params, first_s, length_s).map_err(|e| bad_args(e.to_string()))?;
    if windows.is_empty() {
        return Err(bad_args(format!(
            "no {length_s} s window from {first_s} s (--dr-windows, --dr-start) has a fix before it and one after it: {span}"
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
    Ok(())
}

impl BroadConfig {
    /// Every argument checked before the trial is read.
    pub fn from_args(a: ReplayArgs) -> Result<BroadConfig, Failure> {
        let Read {
            sets: user,
            cli_sets,
            outages,
            ..
        } = read_overrides(&a.overrides)?;
        // A BROAD recording has no GPS to withhold.
        if !outages.is_empty() || a.dr_windows.or(a.dr_start).is_some() {
            return Err(bad_args(
                "--gps-outage, --dr-windows and --dr-start need GPS; a BROAD recording has none"
                    .into(),
            ));
        }
        no_simulator_sets(&cli_sets, "sans replay")?;
        let start: Vec<(String, f64)> = broad::DEFAULT_PARAMS
            .iter()
            .map(|(n, v)| (n.to_string(), *v))
            .collect();
        let params = Params::with_values(start.iter().chain(&user)).map_err(RunError::from)?;
        Ok(BroadConfig {
            log: a.log,
            params,
            out: a.out,
        })
    }
}

/// `sans replay --format broad`: a BROAD recording through the filter, its q_ES per sample to
/// `--out`, and BROAD's RMSEs when the file has the truth.
fn replay_broad(c: BroadConfig) -> Result<(), Failure> {
    let BroadConfig { log, params, out } = c;
    let sink = out.as_deref().map(open_out).transpose()?;
    let trial = broad::read(&log).map_err(|e| {
        // A log of another kind read as BROAD: the kind it is, told as `sans replay` tells it.
        let other = match std::fs::read(&log) {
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
    if let (Some(mut sink), Some(out)) = (sink, out.as_deref()) {
        if !written(broad::write_estimates(&trial.t_s, &q_es, &mut sink), out)? {
            return Ok(());
        }
    }
    let span_s = trial.t_s.last().unwrap_or(&0.0) - trial.t_s[0];
    eprintln!(
        "sans: BROAD recording {}: {} samples over {span_s:.2} s, filter {}",
        log.display(),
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
