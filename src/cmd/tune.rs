//! `sans tune`: the gains that minimise an error on a log.

use super::{
    bad_args, no_simulator_sets, parse_sets, print_out, read_log_or_hint, read_overrides, Failure,
    Read,
};
use crate::cli;
use sans::offline::{Outage, RunError};

/// `sans tune`: every argument checked before the log is read, then the search.
pub fn run(a: cli::TuneArgs) -> Result<(), Failure> {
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
