//! `sans tune`: the gains that minimise an error on a log.

use super::{
    bad_args, nmea_mounting, no_simulator_sets, over_log, print_out, read_log_or_hint,
    read_overrides, Failure, Read,
};
use crate::cli;
use sans::inputs::nmea::NmeaMounting;
use sans::offline::{Outage, RunError};
use sans::params::{ParamDef, Params};
use sans::tune::{self, DrWindows, Objective, Tuned};
use std::path::PathBuf;

/// What `sans tune` minimises, as far as it is known before the log is read (the attitude
/// objective's start, SANS_CAL_S, is the log's value or the user's).
pub enum Goal {
    DeadReckoning(DrWindows),
    Attitude(tune::Reference),
}

/// `sans tune`'s arguments, checked.
pub struct TuneConfig {
    pub log: PathBuf,
    /// The config's `[params]` then the `--set`s, applied over the log's own.
    pub user: Vec<(String, f64)>,
    /// The user's values over the defaults: checked before the log is read.
    pub checked: Params,
    /// How an NMEA log's instruments are mounted (the config's first NMEA input).
    pub nmea_mounting: NmeaMounting,
    pub tuned: Vec<&'static ParamDef>,
    pub goal: Goal,
    pub max_iters: u64,
    pub write_params: Option<PathBuf>,
}

impl TuneConfig {
    /// Every argument checked before the log is read: minutes of tuning never end on a typo.
    pub fn from_args(a: cli::TuneArgs) -> Result<TuneConfig, Failure> {
        let Read {
            sets: user,
            cli_sets,
            config,
            ..
        } = read_overrides(&cli::Overrides {
            config: a.config.clone(),
            sets: a.sets.clone(),
            gps_outages: Vec::new(),
        })?;
        no_simulator_sets(&cli_sets, "sans tune")?;
        let names = if a.tune.is_empty() {
            match a.objective {
                cli::TuneObjective::Dr => vec!["SANS_K3".to_string(), "SANS_K4".to_string()],
                cli::TuneObjective::Attitude => {
                    vec!["SANS_K1".to_string(), "SANS_K2".to_string()]
                }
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
        let goal = goal(&a)?;
        let checked = Params::with_values(&user).map_err(RunError::from)?;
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
        Ok(TuneConfig {
            log: a.log,
            user,
            checked,
            nmea_mounting: nmea_mounting(&config),
            tuned,
            goal,
            max_iters: a.max_iters,
            write_params: a.write_params,
        })
    }
}

/// The objective's options checked against each other: `--outage` or `--dr-windows` and
/// `--dr-start` for dead reckoning, `--reference` (loaded) for attitude.
fn goal(a: &cli::TuneArgs) -> Result<Goal, Failure> {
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
    Ok(match (objective_kind, &a.reference) {
        (cli::TuneObjective::Attitude, None) => return Err(bad_args(
            "--objective attitude needs --reference FILE.csv (t_s, roll_deg, pitch_deg, yaw_deg)"
                .into(),
        )),
        (cli::TuneObjective::Attitude, Some(path)) => {
            Goal::Attitude(tune::Reference::load(path).map_err(|e| bad_args(e.to_string()))?)
        }
        _ if !outages.is_empty() => Goal::DeadReckoning(DrWindows::Outages(outages)),
        _ => Goal::DeadReckoning(DrWindows::BackToBack {
            first_s: dr_start,
            length_s: dr_windows,
        }),
    })
}

/// `sans tune`: every argument checked before the log is read, then the search.
pub fn run(a: cli::TuneArgs) -> Result<(), Failure> {
    let c = TuneConfig::from_args(a)?;
    let log = read_log_or_hint(&c.log, &c.checked, c.nmea_mounting)?;
    let start = over_log(&log, &c.user, &c.log)?;
    eprintln!("sans: {} {}: {}", log.kind, c.log.display(), log.summary);
    let objective = match c.goal {
        Goal::Attitude(reference) => Objective::Attitude {
            reference,
            from_s: start.get("SANS_CAL_S"),
        },
        Goal::DeadReckoning(windows) => Objective::DeadReckoning(windows),
    };
    let decoded = sans::replay::predecode(&log, &start);
    let req = tune::TuneRequest {
        log: &decoded,
        start,
        tuned: c.tuned,
        objective,
        max_iters: c.max_iters,
    };
    let started = std::time::Instant::now();
    let result =
        tune::tune(&req, &progress_bar(c.max_iters)).map_err(|e| bad_args(e.to_string()))?;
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
    report(&result, &what, unit, started.elapsed().as_secs_f64())?;
    for w in tune_warnings(&result, &req.objective) {
        eprintln!("sans: warning: {w}");
    }
    if let Some(path) = &c.write_params {
        let header = format!(
            "SANS parameters tuned by `sans tune {}` ({what}: {} -> {} {unit}).\nLoad with --config FILE (sans replay, sans sim, sans tune) or as sans run's --param-file.",
            c.log.display(),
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

/// The search's progress on a terminal's standard error; hidden otherwise (a pipe, a log).
fn progress_bar(max_iters: u64) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let b = indicatif::ProgressBar::new(max_iters);
    b.set_style(
        indicatif::ProgressStyle::with_template(
            "sans: tuning [{bar:30}] {pos}/{len} iterations, {msg}, {elapsed}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    b
}

/// The gains before and after, and the error, as a table on standard output; the search's
/// figures on standard error (`what` the error is, in `unit`, after `elapsed_s`).
fn report(result: &Tuned, what: &str, unit: &str, elapsed_s: f64) -> Result<(), Failure> {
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
        elapsed_s,
        result.stopped
    );
    Ok(())
}

/// What makes a tuning result doubtful: a gain that ended on a bound of its search range (the
/// best value may lie beyond it, or the error not depend on it), an error measured on one
/// window (gains fitted to one window's errors).
fn tune_warnings(result: &Tuned, objective: &Objective) -> Vec<String> {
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
    if matches!(objective, Objective::DeadReckoning(_)) && result.samples == 1 {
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
