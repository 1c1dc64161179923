//! `sans`: parse the command line, run, map errors to exit codes (2: bad arguments, 1: failure).
//! Every error is one line `sans: error: …` on standard error; `--help` and `--version` print
//! and exit 0.

mod cli;

use clap::Parser;
use cli::{Cli, Command};
use sans::config::Config;
use sans::link::LinkSpec;
use sans::mavlink::component::{Identity, DEFAULT_PERIPHERAL_COMPID};
use sans::offline::{self, Outage, RunError, RunRequest};
use sans::params::{Listing, MarkdownListing, TomlListing};
use sans::run::{RunOptions, StartError};
use std::io::ErrorKind::BrokenPipe;
use std::io::Write;
use std::process::ExitCode;

/// An error and the exit code it maps to.
struct Failure {
    code: u8,
    message: String,
}

impl From<RunError> for Failure {
    fn from(e: RunError) -> Self {
        Failure {
            code: 2,
            message: e.to_string(),
        }
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                // What was asked for, wrapped to the terminal; a closed pipe is no failure.
                let _ = e.print();
                return ExitCode::SUCCESS;
            }
            let args: Vec<String> = std::env::args_os()
                .map(|a| a.to_string_lossy().into_owned())
                .collect();
            eprintln!("sans: error: {}", cli::error_line(&e, &args));
            return ExitCode::from(2);
        }
    };
    match dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("sans: error: {}", f.message);
            ExitCode::from(f.code)
        }
    }
}

fn dispatch(command: Command) -> Result<(), Failure> {
    match command {
        Command::Sim {
            scenario,
            seed,
            duration,
            overrides,
            out,
            record,
        } => {
            let mut req = RunRequest::new(&scenario).seed(seed);
            if let Some(d) = duration {
                if !(d.is_finite() && d > 0.0 && d <= 30.0 * 86_400.0) {
                    return Err(bad_args(format!(
                        "--duration {d} is not a positive number of seconds (at most 30 days)"
                    )));
                }
            }
            req.duration_s = duration;
            let o = read_overrides(&overrides)?;
            req.sets = o.sets;
            req.gps_outages = o.outages;
            req.validate()?;
            let length_s = match duration {
                Some(d) => d,
                None => sans::sim::find_scenario(&scenario)
                    .map_or(f64::INFINITY, |s| s.build().default_duration_s),
            };
            // An outage that cannot withhold anything is refused, not run in silence.
            if let Some(g) = req.gps_outages.iter().find(|g| g.start_s >= length_s) {
                return Err(bad_args(format!(
                    "--gps-outage {}:{} starts at or after the run's end ({length_s:.1} s simulated): it would withhold nothing",
                    g.start_s, g.end_s
                )));
            }
            if out.is_none() && !req.gps_outages.is_empty() {
                return Err(bad_args(
                    "--gps-outage withholds GPS from the filter, which runs only for --out; the recording of --record holds every fix".into(),
                ));
            }
            // Open the outputs before running: an unwritable path fails before minutes of simulation.
            let mut sink = out.as_deref().map(open_out).transpose()?;
            if let Some(path) = &record {
                record_simulation(&req, path)?;
            }
            let Some(sink) = sink.as_mut() else {
                return Ok(());
            };
            let out = out.unwrap_or_default();
            let cannot_write = |e: std::io::Error| Failure {
                code: 1,
                message: format!("cannot write '{out}': {e}"),
            };
            // A reader that closed standard output (`| head`) has all it wanted: a quiet stop.
            let closed = |e: &std::io::Error| out == "-" && closed_pipe(e);
            // Rows are written as they come, not kept: a day's simulation at 10 Hz is 864 000.
            let mut csv = match offline::CsvRows::new(std::io::BufWriter::new(sink), false) {
                Ok(c) => c,
                Err(e) if closed(&e) => return Ok(()),
                Err(e) => return Err(cannot_write(e)),
            };
            let mut failed = None;
            let (mut n, mut sum_sq_m2, mut last_row) = (0u64, 0.0, None);
            let result = offline::run_each(&req, |row| {
                if let Err(e) = csv.write(std::slice::from_ref(&row)) {
                    failed = Some(e);
                    return false;
                }
                let err_m = row.horizontal_error_m();
                n += 1;
                sum_sq_m2 += err_m * err_m;
                last_row = Some((row.t_s, err_m));
                true
            })?;
            match failed.map_or_else(|| csv.flush(), Err) {
                Err(e) if closed(&e) => return Ok(()),
                Err(e) => return Err(cannot_write(e)),
                Ok(()) => {}
            }
            let c = &result.counters;
            let (last_t_s, last_err_m) = last_row.unwrap_or((0.0, 0.0));
            eprintln!(
                "sans: {} rows, {:.0} s simulated; horizontal error RMS {:.2} m, final {:.2} m; GPS fixes fused {}, withheld {}; inputs rejected {}",
                n,
                last_t_s,
                (sum_sq_m2 / n.max(1) as f64).sqrt(),
                last_err_m,
                result.last.gps_fixes_used,
                result.gps_withheld,
                c.total_rejected(),
            );
            Ok(())
        }
        Command::Run {
            config,
            sets,
            links,
            sim,
            seed,
            speedup,
            duration,
            standalone: _,
            peripheral,
            sysid,
            compid,
            param_file,
            record,
            out,
            http,
            no_http,
            print_http_token,
        } => {
            let bad = |message: String| Failure { code: 2, message };
            let sets = parse_sets(&sets)?;
            if print_http_token {
                let Some(path) = config.as_deref() else {
                    return Err(bad(
                        "--print-http-token needs --config FILE, the config with the [signing] key the token is made from".into(),
                    ));
                };
                let loaded = sans::config::Config::load(path).map_err(|e| bad(e.to_string()))?;
                let Some(key) = loaded.signing_key else {
                    return Err(bad(format!(
                        "{}: no [signing] key, so web writes need no token",
                        path.display()
                    )));
                };
                return print_out(&format!("{}\n", sans::web::write_token(&key.0)));
            }
            // With [[input]] tables the unit runs on those sensors: the simulation's options
            // could not take effect.
            if let Some(path) = &config {
                let loaded = Config::load(path).map_err(|e| bad(e.to_string()))?;
                if !loaded.inputs.is_empty() {
                    let given: Vec<&str> = [
                        ("--sim", sim.is_some()),
                        ("--seed", seed.is_some()),
                        ("--speedup", speedup.is_some()),
                    ]
                    .iter()
                    .filter(|(_, g)| *g)
                    .map(|(n, _)| *n)
                    .collect();
                    if !given.is_empty() {
                        return Err(bad(format!(
                            "{} {} for the built-in simulation, but {} has [[input]] tables: the unit runs on those sensors (leave {} out, or use a config without [[input]])",
                            given.join(", "),
                            if given.len() == 1 { "is" } else { "are" },
                            path.display(),
                            if given.len() == 1 { "it" } else { "them" },
                        )));
                    }
                    no_simulator_sets(
                        &sets,
                        &format!("a run on the [[input]] tables of {}", path.display()),
                    )?;
                }
            }
            let speedup = speedup.unwrap_or(1.0);
            if !(speedup.is_finite() && speedup > 0.0 && speedup <= 10_000.0) {
                return Err(bad(format!(
                    "--speedup {speedup} is not a number in (0, 10000]"
                )));
            }
            if duration.is_some_and(|d| !(d.is_finite() && d > 0.0)) {
                return Err(bad(format!(
                    "--duration {} is not a positive number of seconds",
                    duration.unwrap_or(0.0)
                )));
            }
            if sysid == Some(0) {
                return Err(bad("--sysid 0 is the broadcast id; use 1 to 255".into()));
            }
            let identity = if peripheral {
                let compid = compid.unwrap_or(DEFAULT_PERIPHERAL_COMPID);
                if compid == 0 || compid == 1 {
                    return Err(bad(format!(
                        "--compid {compid} is not for a peripheral (1 is the autopilot's, 0 broadcast)"
                    )));
                }
                Identity::peripheral(sysid, compid)
            } else {
                if compid.is_some_and(|c| c != 1) {
                    return Err(bad(
                        "--compid is for --peripheral; standalone the unit is component 1".into(),
                    ));
                }
                Identity {
                    system_id: sysid.unwrap_or(1),
                    ..Identity::standalone()
                }
            };
            let links = if links.is_empty() {
                vec!["udpout:127.0.0.1:14550".to_string()]
            } else {
                links
            };
            let links = links
                .iter()
                .map(|l| l.parse::<LinkSpec>())
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| bad(e.to_string()))?;
            let param_file = param_file.unwrap_or_else(default_param_file);
            let opts = RunOptions {
                scenario: sim.unwrap_or_else(|| "auv-survey".to_string()),
                seed: seed.unwrap_or(1),
                speedup,
                sets,
                duration_s: duration,
                links,
                identity,
                config,
                param_file,
                record,
                out,
                http: match (http, no_http) {
                    (_, true) => None,
                    (Some(addr), false) => Some((addr, true)),
                    (None, false) => Some((
                        sans::web::DEFAULT_ADDR.parse().expect("a socket address"),
                        false,
                    )),
                },
            };
            sans::run::run(opts).map_err(|e| Failure {
                code: match e {
                    StartError::Runtime(_) => 1,
                    _ => 2,
                },
                message: e.to_string(),
            })
        }
        Command::Replay {
            log,
            format: cli::LogFormat::Broad,
            overrides,
            out,
            dr_windows,
            dr_start,
        } => replay_broad(log, &overrides, out, dr_windows.or(dr_start)),
        Command::Replay {
            log,
            format: cli::LogFormat::Auto,
            overrides,
            out,
            dr_windows,
            dr_start,
        } => replay(log, &overrides, out, dr_windows, dr_start),
        Command::Compare {
            seeds,
            scenarios,
            duration,
            data,
            nmea_log,
            broad_dir,
            no_nmea,
            no_broad,
            threads,
            config,
            sets,
        } => {
            use sans::compare;
            let o = read_overrides(&cli::Overrides {
                config,
                sets,
                gps_outages: Vec::new(),
            })?;
            if threads == Some(0) {
                return Err(bad_args("--threads must be at least 1".into()));
            }
            // --data is where the NMEA log and the BROAD trials are looked for by default.
            let nmea_from_data = !no_nmea && nmea_log.is_empty();
            let broad_from_data = !no_broad && broad_dir.is_none();
            if data.is_some() && !nmea_from_data && !broad_from_data {
                return Err(bad_args(
                    "--data is where the NMEA log and the BROAD trials are found, and neither is read from it here (--nmea-log/--no-nmea and --broad-dir/--no-broad): leave --data out".into(),
                ));
            }
            let data = sans::data::data_dir(data.as_deref());
            let req = compare::CompareRequest {
                scenarios: if scenarios.is_empty() {
                    sans::sim::SCENARIOS
                        .iter()
                        .map(|s| s.name.to_string())
                        .collect()
                } else {
                    scenarios
                },
                seeds,
                duration_s: duration,
                sets: o.sets,
                nmea_logs: match (no_nmea, nmea_log.is_empty()) {
                    (true, _) => Vec::new(),
                    (false, true) => compare::nmea_logs_in(&data.join(compare::NMEA_DIR)),
                    (false, false) => nmea_log,
                },
                broad_dir: (!no_broad).then(|| broad_dir.unwrap_or(data.join(compare::BROAD_DIR))),
                threads: threads
                    .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
            };
            let started = std::time::Instant::now();
            let table = compare::run(&req).map_err(|e| bad_args(e.to_string()))?;
            print_out(&table.to_string())?;
            eprintln!(
                "sans: compared {} scenario(s) over seeds 1..={}{}{} in {:.1} s",
                req.scenarios.len(),
                req.seeds,
                if !req.nmea_logs.is_empty() {
                    ", the NMEA logs"
                } else {
                    ""
                },
                if req.broad_dir.is_some() {
                    ", BROAD"
                } else {
                    ""
                },
                started.elapsed().as_secs_f64()
            );
            Ok(())
        }
        Command::Calibrate { what } => calibrate(what),
        Command::Plot { csv, out } => plot(&csv, &out),
        Command::Tune(a) => tune_command(a),
        Command::Scenarios => {
            let list: String = sans::sim::SCENARIOS
                .iter()
                .map(|s| format!("{:<14} {}\n", s.name, s.summary))
                .collect();
            print_out(&list)
        }
        Command::Params { toml, markdown } => {
            if markdown {
                print_out(&MarkdownListing.to_string())
            } else if toml {
                print_out(&TomlListing.to_string())
            } else {
                print_out(&Listing.to_string())
            }
        }
    }
}

/// `sans plot`: the figures of a run's CSV; the files written on standard output, one a line,
/// and a note on standard error for each figure skipped.
fn plot(csv: &std::path::Path, out: &std::path::Path) -> Result<(), Failure> {
    use sans::plot::PlotError;
    let outcome = sans::plot::plot(csv, out).map_err(|e| Failure {
        // Bad input is the user's to fix (2); an output that cannot be written is a failure (1).
        code: match e {
            PlotError::OutDir { .. } | PlotError::Write { .. } => 1,
            _ => 2,
        },
        message: e.to_string(),
    })?;
    for (name, why) in &outcome.skipped {
        eprintln!("sans: {name} skipped: {why}");
    }
    let list: String = outcome
        .written
        .iter()
        .map(|p| format!("{}\n", p.display()))
        .collect();
    print_out(&list)?;
    eprintln!(
        "sans: {} figures ({} files) in {}",
        outcome.written.len() / 2,
        outcome.written.len(),
        out.display()
    );
    Ok(())
}

/// ~/.local/state/sans/params.toml (the XDG state directory), or ./sans-params.toml without a
/// home directory.
fn default_param_file() -> std::path::PathBuf {
    match std::env::var_os("XDG_STATE_HOME").or_else(|| {
        std::env::var_os("HOME").map(|h| {
            let mut p = std::path::PathBuf::from(h);
            p.push(".local/state");
            p.into_os_string()
        })
    }) {
        Some(base) => std::path::PathBuf::from(base).join("sans/params.toml"),
        None => std::path::PathBuf::from("sans-params.toml"),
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
    outages: Vec<Outage>,
    config: Config,
}

fn read_overrides(o: &cli::Overrides) -> Result<Read, Failure> {
    let config = match &o.config {
        Some(path) => Config::load(path).map_err(|e| bad_args(e.to_string()))?,
        None => Config::default(),
    };
    let mut sets = config.params.clone();
    sets.extend(parse_sets(&o.sets)?);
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

/// `sans calibrate`: the fit, its figures on standard error, the result on standard output (a
/// config snippet) and in the file asked for.
fn calibrate(what: cli::Calibrate) -> Result<(), Failure> {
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

/// `sans sim --record FILE`: the simulated sensors as a recording, written beside the file and
/// renamed over it when complete.
fn record_simulation(req: &RunRequest, path: &std::path::Path) -> Result<(), Failure> {
    let cannot = |e: std::io::Error| Failure {
        code: 1,
        message: format!("cannot write '{}': {e}", path.display()),
    };
    use sans::tune::sim_record;
    let prepared = sans::offline::prepare(req)?;
    let done =
        sans::atomic_file::write_with(path, |w| sim_record::write_recording(req, prepared, w));
    match done {
        Ok(d) => {
            eprintln!(
                "sans: recorded {:.0} s of {} (seed {}) to {}: {} chunks, {} GPS fixes",
                d.duration_s,
                req.scenario,
                req.seed,
                path.display(),
                d.chunks,
                d.gps_fixes
            );
            Ok(())
        }
        Err(e) => Err(cannot(e)),
    }
}

/// `sans tune`: every argument checked before the log is read, then the search.
fn tune_command(a: cli::TuneArgs) -> Result<(), Failure> {
    use sans::tune::{self, DrWindows, Objective};
    let Read {
        sets: user, config, ..
    } = read_overrides(&cli::Overrides {
        config: a.config.clone(),
        sets: a.sets.clone(),
        gps_outages: Vec::new(),
    })?;
    no_simulator_sets(&parse_sets(&a.sets)?, "sans tune")?;
    let names = if a.tune.is_empty() {
        match a.objective {
            cli::TuneObjective::Dr => vec!["SANS_K3".to_string(), "SANS_K4".to_string()],
            cli::TuneObjective::Attitude => vec!["SANS_K1".to_string(), "SANS_K2".to_string()],
        }
    } else {
        a.tune.clone()
    };
    let tuned = tune::resolve_names(&names).map_err(|e| bad_args(e.to_string()))?;
    if let Some(d) = tuned.iter().find(|d| sans::params::is_simulator(d.name)) {
        return Err(bad_args(format!(
            "--tune {}: a simulator parameter, and a log replays no simulation: the error cannot depend on it",
            d.name
        )));
    }
    if a.max_iters == 0 {
        return Err(bad_args("--max-iters must be at least 1".into()));
    }
    let outages = a
        .outages
        .iter()
        .map(|g| {
            g.parse::<Outage>().map_err(|_| {
                bad_args(format!(
                    "--outage '{g}' is not START_S:END_S with 0 <= START_S < END_S"
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let objective_kind = a.objective;
    if objective_kind == cli::TuneObjective::Attitude && !outages.is_empty() {
        return Err(bad_args(
            "--outage is for --objective dr; attitude is measured with GPS".into(),
        ));
    }
    if objective_kind == cli::TuneObjective::Dr && a.reference.is_some() {
        return Err(bad_args("--reference is for --objective attitude".into()));
    }
    let back_to_back = a.dr_windows.is_some() || a.dr_start.is_some();
    if back_to_back && objective_kind == cli::TuneObjective::Attitude {
        return Err(bad_args(
            "--dr-windows and --dr-start are for --objective dr; attitude is measured with GPS"
                .into(),
        ));
    }
    if back_to_back && !outages.is_empty() {
        return Err(bad_args(
            "--dr-windows and --dr-start place back-to-back windows, which --outage replaces: give one or the other".into(),
        ));
    }
    let (dr_windows, dr_start) = (a.dr_windows.unwrap_or(192.0), a.dr_start.unwrap_or(300.0));
    if !(dr_windows.is_finite() && dr_windows > 0.0) {
        return Err(bad_args(format!(
            "--dr-windows {dr_windows} is not a positive number of seconds"
        )));
    }
    if !(dr_start.is_finite() && dr_start >= 0.0) {
        return Err(bad_args(format!(
            "--dr-start {dr_start} is not a number of seconds >= 0"
        )));
    }
    let reference = match (objective_kind, &a.reference) {
        (cli::TuneObjective::Attitude, None) => return Err(bad_args(
            "--objective attitude needs --reference FILE.csv (t_s, roll_deg, pitch_deg, yaw_deg)"
                .into(),
        )),
        (cli::TuneObjective::Attitude, Some(path)) => {
            Some(tune::Reference::load(path).map_err(|e| bad_args(e.to_string()))?)
        }
        _ => None,
    };
    let mut check = sans::params::Params::default();
    for (n, v) in &user {
        check.set(n, *v).map_err(RunError::from)?;
    }
    // Fail on an unwritable --write-params now, not after minutes of tuning.
    if let Some(path) = &a.write_params {
        let dir = path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(std::path::Path::new("."));
        if !dir.is_dir() {
            return Err(Failure {
                code: 1,
                message: format!(
                    "cannot write '{}': {} is not a directory",
                    path.display(),
                    dir.display()
                ),
            });
        }
    }
    let nmea_mounting = config
        .inputs
        .iter()
        .find(|i| i.format == sans::inputs::Format::Nmea)
        .map(|i| i.mounting.nmea())
        .unwrap_or_default();
    let log = read_log_or_hint(&a.log, &check, nmea_mounting)?;
    let mut start = sans::params::Params::default();
    for (n, v) in log.params.iter().chain(user.iter()) {
        start
            .set(n, *v)
            .map_err(|e| bad_args(format!("{}: {e}", a.log.display())))?;
    }
    eprintln!("sans: {} {}: {}", log.kind, a.log.display(), log.summary);
    let objective = match reference {
        Some(reference) => Objective::Attitude {
            reference,
            from_s: start.get("SANS_CAL_S"),
        },
        None if !outages.is_empty() => Objective::DeadReckoning(DrWindows::Outages(outages)),
        None => Objective::DeadReckoning(DrWindows::BackToBack {
            first_s: dr_start,
            length_s: dr_windows,
        }),
    };
    let decoded = sans::replay::predecode(&log, &start);
    let req = tune::TuneRequest {
        log: &decoded,
        start: start.clone(),
        tuned,
        objective,
        max_iters: a.max_iters,
    };
    use std::io::IsTerminal;
    let bar = if std::io::stderr().is_terminal() {
        let b = indicatif::ProgressBar::new(a.max_iters);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "sans: tuning [{bar:30}] {pos}/{len} iterations, {msg}, {elapsed}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let started = std::time::Instant::now();
    let result = tune::tune(&req, &bar).map_err(|e| bad_args(e.to_string()))?;
    let unit = req.objective.unit();
    let what = match &req.objective {
        Objective::Attitude { from_s, .. } => format!(
            "RMS attitude error over {} rows from {from_s} s",
            result.samples
        ),
        Objective::DeadReckoning(DrWindows::Outages(_)) => format!(
            "mean dead-reckoning error at the first fix after {} outage(s)",
            result.samples
        ),
        Objective::DeadReckoning(DrWindows::BackToBack { first_s, length_s }) => format!(
            "mean dead-reckoning error at the first fix after {} windows of {length_s} s from {first_s} s",
            result.samples
        ),
    };
    let mut table = format!("{:<16} {:>12} {:>12}\n", "parameter", "before", "after");
    for (name, before, after) in &result.values {
        table += &format!("{name:<16} {before:>12} {after:>12}\n");
    }
    table += &format!(
        "{:<16} {:>12} {:>12}\n",
        format!("error, {unit}"),
        significant(result.error_before),
        significant(result.error_after)
    );
    print_out(&table)?;
    eprintln!(
        "sans: {what}: {} -> {} {unit}{}; {} iterations, {} replays in {:.1} s, {}",
        significant(result.error_before),
        significant(result.error_after),
        if result.improved {
            ""
        } else {
            " (no better values found: the starting ones are kept)"
        },
        result.iterations,
        result.evaluations,
        started.elapsed().as_secs_f64(),
        result.stopped
    );
    for w in tune_warnings(&result, &req.objective) {
        eprintln!("sans: warning: {w}");
    }
    if let Some(path) = &a.write_params {
        let header = format!(
            "SANS parameters tuned by `sans tune {}` ({what}: {} -> {} {unit}).\nLoad with --config FILE (sans replay, sans sim, sans tune) or as sans run's --param-file.",
            a.log.display(),
            significant(result.error_before),
            significant(result.error_after)
        );
        tune::write_params(path, &result, &log.params, &header).map_err(|e| Failure {
            code: 1,
            message: format!("cannot write '{}': {e}", path.display()),
        })?;
        eprintln!("sans: wrote {}", path.display());
    }
    Ok(())
}

/// What makes a tuning result doubtful: a gain that ended on a bound of its search range (the
/// best value may lie beyond it, or the error not depend on it), an error measured on one
/// window (gains fitted to one window's errors).
fn tune_warnings(result: &sans::tune::Tuned, objective: &sans::tune::Objective) -> Vec<String> {
    let mut out = Vec::new();
    for (name, _, after) in &result.values {
        let Some(def) = sans::params::resolve(name) else {
            continue;
        };
        // Within 1 % of the range: the logistic search never reaches a bound itself, and
        // there its steps in the value have shrunk a hundredfold.
        let near = |b: f64| (after - b).abs() <= 1e-2 * (def.max - def.min);
        if let Some(bound) = [def.min, def.max].into_iter().find(|b| near(*b)) {
            out.push(format!(
                "{name} ended at {after}, within 1 % of its range [{}, {}] from the bound {bound}: the best value may lie beyond it, or the error not depend on {name}",
                def.min, def.max
            ));
        }
    }
    if matches!(objective, sans::tune::Objective::DeadReckoning(_)) && result.samples == 1 {
        out.push(
            "the error is one window's: the gains fit that window and may not hold on others; give more windows (a smaller --dr-windows or --dr-start, or more --outage)".into(),
        );
    }
    out
}

/// An error figure to 4 significant digits (0.3349, 12.71, 8.123e-5).
fn significant(x: f64) -> String {
    if x != 0.0 && x.abs() < 1e-3 {
        format!("{x:.3e}")
    } else {
        let digits = (3 - x.abs().max(1e-3).log10().floor() as i32).max(0) as usize;
        format!("{x:.digits$}")
    }
}
