//! `sans tune`: the gains that minimise an error on a recording, found by Nelder–Mead (argmin),
//! as the paper tuned K1 on a tilt table and K3, K4 on a bench (its section III), but by an
//! optimiser instead of by eye.
//!
//! Each evaluation replays the whole log through the filter with candidate values (the
//! [`crate::replay`] machinery `sans replay` uses, so a figure printed here is the figure
//! `sans replay` gives with the same parameters) and measures one of two errors:
//!
//! - [`Objective::DeadReckoning`]: GPS withheld in windows; the mean over the windows of the
//!   distance from the estimate (carried to the fix's time) to the first logged fix after each,
//!   m. With explicit outages, one replay with all of them (as `sans replay --gps-outage`);
//!   without, the back-to-back windows of [`crate::replay::dr_windows`], each replayed on its own.
//! - [`Objective::Attitude`]: the RMS over the output rows of the total rotation angle between
//!   the filter's attitude and a reference attitude ([`Reference`], e.g. a tilt table's
//!   encoders), degrees.
//!
//! The optimiser works in a transformed space where every value is inside its registry range:
//! value = min + (max − min) · σ(u), σ the logistic function. Near the lower bound (where gains
//! live: K1 = 0.1 of [0, 10]) a step in u is a factor on the gain, so the search is scale-free
//! there; no candidate is ever outside [min, max]. The first simplex moves each gain by a step
//! of 0.7 in u (about a factor of 2 near the lower bound). The loop is deterministic (no random
//! numbers, a fixed order of evaluations) and bounded by `max_iters`.

pub mod sim_record;

use crate::estimator::angles::wrap_pi;
use crate::offline::{Outage, Row};
use crate::params::{index_of, registry, ParamDef, ParamError, ParamKind, Params};
use crate::replay::{self, Log};
use argmin::core::observers::{Observe, ObserverMode};
use argmin::core::{CostFunction, Error as ArgminError, Executor, IterState, State, KV};
use argmin::solver::neldermead::NelderMead;
use nalgebra::UnitQuaternion;
use std::cell::Cell;
use std::path::Path;

/// Parameters the input decoders apply while the log is read, not the filter: a log's
/// measurements are decoded once, before the optimisation, so these cannot be tuned.
pub const DECODING_PARAMS: [&str; 3] = ["SANS_GPS_LAT", "SANS_RHO", "SANS_P_SURF"];

/// The default `--max-iters`: Nelder–Mead iterations (one to three replays each, n + 1 for a
/// shrink). Two gains converge in 40 to 80.
pub const DEFAULT_MAX_ITERS: u64 = 100;

/// The first simplex's step in the transformed space (about a factor of 2 on a gain near its
/// lower bound).
const SIMPLEX_STEP: f64 = 0.7;

/// A value the optimiser starts from is kept this far (a fraction of the range) inside its
/// bounds: the transform cannot start from a bound itself (σ(u) = 0 has no finite u).
const START_INSET: f64 = 1e-3;

/// Nelder-Mead rounds at most, each from the best point of the one before.
const MAX_ROUNDS: usize = 5;

/// The first simplex of a round: `u` and one vertex a step from it along each axis, toward
/// the middle of the range, where there is room.
fn simplex_around(u: &[f64]) -> Vec<Vec<f64>> {
    let mut simplex = vec![u.to_vec()];
    for i in 0..u.len() {
        let mut v = u.to_vec();
        v[i] += if u[i] > 0.0 {
            -SIMPLEX_STEP
        } else {
            SIMPLEX_STEP
        };
        simplex.push(v);
    }
    simplex
}

/// Tuned values are rounded to this many significant digits before the final evaluation, so
/// that the figure printed, the values printed and the file written all agree.
const SIGNIFICANT_DIGITS: i32 = 4;

/// A set of gains whose error cannot be measured (no fix after a window, no row in the
/// reference's span) costs this much: it is never the best, and the simplex moves away.
const UNMEASURABLE: f64 = 1e30;

/// Why tuning could not run. Every message names what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    #[error("--tune {0}: unknown parameter (see `sans params`; K1 is short for SANS_K1)")]
    Unknown(String),
    #[error("--tune {0}: a whole-number setting, not a gain; choose it with --set")]
    NotReal(&'static str),
    #[error("--tune {0}: applied when the log is decoded, not by the filter; set it with --set")]
    Decoding(&'static str),
    #[error("--tune {0}: named twice")]
    Twice(&'static str),
    #[error("--tune needs at least one parameter")]
    Nothing,
    #[error("--max-iters must be at least 1")]
    NoIterations,
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error("reference '{path}': {why}")]
    Reference { path: String, why: String },
    #[error("reference '{path}' line {line}: {why}")]
    ReferenceLine {
        path: String,
        line: usize,
        why: String,
    },
    #[error("{0}")]
    Unmeasurable(String),
}

/// A reference attitude: a table of times and Euler angles (roll, pitch, yaw: body FRD to NED,
/// rad, the filter's convention), linearly interpolated (yaw across its wrap).
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    /// Seconds on the log's clock (a recording's run time; an NMEA log's from its first fix),
    /// strictly increasing.
    pub t_s: Vec<f64>,
    /// (roll, pitch, yaw), rad.
    pub euler_rad: Vec<[f64; 3]>,
}

impl Reference {
    /// Reads a CSV with a header: `t_s` and the angles in degrees, as `roll_deg`, `pitch_deg`,
    /// `yaw_deg` (a tilt table's encoder log, or a `sans replay --out` CSV), or
    /// `true_roll_deg`, `true_pitch_deg`, `true_yaw_deg` when those are present and filled (a
    /// `sans sim --out` CSV: its truth). Other columns are ignored.
    pub fn load(path: &Path) -> Result<Reference, TuneError> {
        let shown = path.display().to_string();
        let whole = |why: String| TuneError::Reference {
            path: shown.clone(),
            why,
        };
        let mut r = csv::ReaderBuilder::new()
            .has_headers(true)
            .from_path(path)
            .map_err(|e| whole(format!("cannot read: {e}")))?;
        let header = r
            .headers()
            .map_err(|e| whole(format!("no header: {e}")))?
            .clone();
        let column = |name: &str| header.iter().position(|h| h.trim() == name);
        let records: Vec<csv::StringRecord> = r
            .records()
            .collect::<Result<_, _>>()
            .map_err(|e| whole(format!("not CSV: {e}")))?;
        let truth = ["true_roll_deg", "true_pitch_deg", "true_yaw_deg"];
        let plain = ["roll_deg", "pitch_deg", "yaw_deg"];
        let truth_cols: Option<Vec<usize>> = truth.iter().map(|c| column(c)).collect();
        let use_truth = truth_cols.as_ref().is_some_and(|cols| {
            records
                .first()
                .is_some_and(|rec| cols.iter().all(|&i| !rec.get(i).unwrap_or("").is_empty()))
        });
        let names = if use_truth { truth } else { plain };
        let t_col = column("t_s").ok_or_else(|| whole("no column 't_s'".into()))?;
        let cols: Vec<usize> = names
            .iter()
            .map(|n| column(n).ok_or_else(|| whole(format!("no column '{n}'"))))
            .collect::<Result<_, _>>()?;
        let mut out = Reference {
            t_s: Vec::with_capacity(records.len()),
            euler_rad: Vec::with_capacity(records.len()),
        };
        for (k, rec) in records.iter().enumerate() {
            let line = k + 2;
            let field = |i: usize, name: &str| -> Result<f64, TuneError> {
                let s = rec.get(i).unwrap_or("").trim();
                s.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| TuneError::ReferenceLine {
                        path: shown.clone(),
                        line,
                        why: format!("column '{name}': '{s}' is not a finite number"),
                    })
            };
            let t = field(t_col, "t_s")?;
            if out.t_s.last().is_some_and(|&prev| t < prev) {
                return Err(TuneError::ReferenceLine {
                    path: shown.clone(),
                    line,
                    why: format!("t_s {t} goes back in time"),
                });
            }
            let mut e = [0.0; 3];
            for (j, (&c, n)) in cols.iter().zip(names).enumerate() {
                e[j] = field(c, n)?.to_radians();
            }
            // A row at the time of the one before replaces it: `sans replay --out` can write
            // two rows of one instant (rounded output times), the later the newer estimate.
            if out.t_s.last() == Some(&t) {
                *out.euler_rad.last_mut().expect("a time has its angles") = e;
                continue;
            }
            out.t_s.push(t);
            out.euler_rad.push(e);
        }
        if out.t_s.len() < 2 {
            return Err(whole("fewer than two rows".into()));
        }
        Ok(out)
    }

    /// The reference attitude at `t_s`, `None` outside its span. `hint` is where the last
    /// look-up ended (rows come in time order), updated.
    fn at(&self, t_s: f64, hint: &mut usize) -> Option<UnitQuaternion<f64>> {
        let n = self.t_s.len();
        if !(t_s >= self.t_s[0] && t_s <= self.t_s[n - 1]) {
            return None;
        }
        if *hint >= n - 1 || self.t_s[*hint] > t_s {
            *hint = 0;
        }
        while *hint + 1 < n - 1 && self.t_s[*hint + 1] <= t_s {
            *hint += 1;
        }
        let i = *hint;
        let (t0, t1) = (self.t_s[i], self.t_s[i + 1]);
        let f = (t_s - t0) / (t1 - t0);
        let (a, b) = (self.euler_rad[i], self.euler_rad[i + 1]);
        let lerp = |x: f64, y: f64| x + f * (y - x);
        // Yaw across its wrap: 359° to 1° passes through 0°, not 180°.
        let yaw = a[2] + f * wrap_pi(b[2] - a[2]);
        Some(UnitQuaternion::from_euler_angles(
            lerp(a[0], b[0]),
            lerp(a[1], b[1]),
            yaw,
        ))
    }
}

/// RMS over `rows` (those with `t_s >= from_s` inside the reference's span) of the total
/// rotation angle between the row's attitude and the reference's, degrees; with the number of
/// rows used. `None` when no row is usable.
pub fn attitude_rms_deg(rows: &[Row], reference: &Reference, from_s: f64) -> Option<(f64, usize)> {
    let mut hint = 0;
    let (mut sum, mut n) = (0.0, 0usize);
    for r in rows.iter().filter(|r| r.t_s >= from_s) {
        let Some(q_ref) = reference.at(r.t_s, &mut hint) else {
            continue;
        };
        let q = UnitQuaternion::from_euler_angles(
            r.roll_deg.to_radians(),
            r.pitch_deg.to_radians(),
            r.yaw_deg.to_radians(),
        );
        let angle_deg = q.rotation_to(&q_ref).angle().to_degrees();
        sum += angle_deg * angle_deg;
        n += 1;
    }
    (n > 0).then(|| ((sum / n as f64).sqrt(), n))
}

/// What is minimised.
#[derive(Debug, Clone, PartialEq)]
pub enum Objective {
    /// Dead reckoning with GPS withheld: the mean error, m, at the first fix after each window.
    DeadReckoning(DrWindows),
    /// The RMS total attitude error, degrees, against a reference, over the output rows from
    /// `from_s` on (the end of the calibration at rest, `SANS_CAL_S` of the starting values).
    Attitude { reference: Reference, from_s: f64 },
}

/// The dead-reckoning windows.
#[derive(Debug, Clone, PartialEq)]
pub enum DrWindows {
    /// Given outages, all withheld in one replay.
    Outages(Vec<Outage>),
    /// Back-to-back windows of `length_s` from `first_s` (as `sans replay --dr-windows`).
    BackToBack { first_s: f64, length_s: f64 },
}

impl Objective {
    /// The unit its value is in.
    pub fn unit(&self) -> &'static str {
        match self {
            Objective::DeadReckoning(_) => "m",
            Objective::Attitude { .. } => "deg",
        }
    }
}

/// The error of `params` on `log`, and how many windows or rows it was measured on.
/// An error names why it cannot be measured.
pub fn evaluate(
    log: &Log,
    params: &Params,
    objective: &Objective,
) -> Result<(f64, usize), TuneError> {
    match objective {
        Objective::DeadReckoning(DrWindows::Outages(outages)) => {
            let out = replay::replay(log, params, outages)?;
            let mut errs = Vec::with_capacity(outages.len());
            for o in outages {
                let first_after = out.fixes.iter().find(|f| f.t_s >= o.end_s && !f.withheld);
                match first_after.and_then(|f| f.err_m) {
                    Some(e) => errs.push(e),
                    None => {
                        return Err(TuneError::Unmeasurable(format!(
                            "--outage {}:{}: no fix used after it to measure the error against",
                            o.start_s, o.end_s
                        )))
                    }
                }
            }
            Ok((errs.iter().sum::<f64>() / errs.len() as f64, errs.len()))
        }
        Objective::DeadReckoning(DrWindows::BackToBack { first_s, length_s }) => {
            let w = replay::dr_windows(log, params, *first_s, *length_s)?;
            if w.is_empty() {
                return Err(TuneError::Unmeasurable(format!(
                    "no {length_s} s window from {first_s} s ends before the log's last fix: give --outage, or a smaller --dr-windows or --dr-start"
                )));
            }
            Ok((
                w.iter().map(|w| w.filter_err_m).sum::<f64>() / w.len() as f64,
                w.len(),
            ))
        }
        Objective::Attitude { reference, from_s } => {
            let out = replay::replay(log, params, &[])?;
            attitude_rms_deg(&out.rows, reference, *from_s).ok_or_else(|| {
                TuneError::Unmeasurable(format!(
                    "no output row from {from_s} s on lies within the reference's {:.1} to {:.1} s",
                    reference.t_s[0],
                    reference.t_s[reference.t_s.len() - 1]
                ))
            })
        }
    }
}

/// `--tune` names to registry entries: `K1` is short for `SANS_K1` (any name without its
/// `SANS_` prefix); case as the registry spells it, or lower case.
pub fn resolve_names(names: &[String]) -> Result<Vec<&'static ParamDef>, TuneError> {
    let mut out: Vec<&'static ParamDef> = Vec::new();
    for raw in names {
        let n = raw.trim().to_ascii_uppercase();
        let def = index_of(&n)
            .or_else(|| index_of(&format!("SANS_{n}")))
            .map(|i| &registry()[i])
            .ok_or_else(|| TuneError::Unknown(raw.trim().to_string()))?;
        if def.kind != ParamKind::Real {
            return Err(TuneError::NotReal(def.name));
        }
        if DECODING_PARAMS.contains(&def.name) {
            return Err(TuneError::Decoding(def.name));
        }
        if out.iter().any(|d| d.name == def.name) {
            return Err(TuneError::Twice(def.name));
        }
        out.push(def);
    }
    if out.is_empty() {
        return Err(TuneError::Nothing);
    }
    Ok(out)
}

/// What to tune.
pub struct TuneRequest<'a> {
    /// The log, as [`crate::replay::predecode`] leaves it (or raw: the same result, slower).
    pub log: &'a Log,
    /// Every parameter as the tuning starts: the log's own, then --config and --set.
    pub start: Params,
    pub tuned: Vec<&'static ParamDef>,
    pub objective: Objective,
    pub max_iters: u64,
}

/// What tuning found.
#[derive(Debug, Clone)]
pub struct Tuned {
    /// (name, value before, value after), in the order given.
    pub values: Vec<(&'static str, f64, f64)>,
    /// Every parameter with the tuned values in place.
    pub params: Params,
    pub error_before: f64,
    pub error_after: f64,
    /// Windows or rows each error was measured on.
    pub samples: usize,
    pub iterations: u64,
    /// Replays of the log (each evaluation of a dead-reckoning objective without --outage
    /// replays it once per window, and once more).
    pub evaluations: u64,
    /// Why the search stopped.
    pub stopped: String,
    /// Whether the search improved on the starting values (else they are kept).
    pub improved: bool,
}

fn logistic(u: f64) -> f64 {
    1.0 / (1.0 + (-u).exp())
}

/// u of a value, the value kept [`START_INSET`] of its range inside its bounds.
fn to_u(def: &ParamDef, v: f64) -> f64 {
    let f = ((v - def.min) / (def.max - def.min)).clamp(START_INSET, 1.0 - START_INSET);
    (f / (1.0 - f)).ln()
}

fn from_u(def: &ParamDef, u: f64) -> f64 {
    // Clamped: rounding in the transform must never step outside the registry's range.
    (def.min + (def.max - def.min) * logistic(u)).clamp(def.min, def.max)
}

/// `v` to [`SIGNIFICANT_DIGITS`], kept in range.
fn round_significant(def: &ParamDef, v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v.clamp(def.min, def.max);
    }
    let scale = 10f64.powi(SIGNIFICANT_DIGITS - 1 - v.abs().log10().floor() as i32);
    let r = (v * scale).round() / scale;
    // Parsed back from its shortest text so the file and the evaluation hold one f64.
    let r: f64 = format!("{r}").parse().unwrap_or(r);
    r.clamp(def.min, def.max)
}

#[derive(Clone, Copy)]
struct Problem<'a> {
    req: &'a TuneRequest<'a>,
    replays_per_evaluation: u64,
    evaluations: &'a Cell<u64>,
}

impl Problem<'_> {
    fn params_at(&self, u: &[f64]) -> Result<Params, ParamError> {
        let mut p = self.req.start.clone();
        for (def, ui) in self.req.tuned.iter().zip(u) {
            p.set(def.name, from_u(def, *ui))?;
        }
        Ok(p)
    }
}

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, u: &Self::Param) -> Result<f64, ArgminError> {
        self.evaluations
            .set(self.evaluations.get() + self.replays_per_evaluation);
        // argmin unwraps the costs of its first simplex: an error is a cost, never an Err.
        Ok(self
            .params_at(u)
            .ok()
            .and_then(|p| evaluate(self.req.log, &p, &self.req.objective).ok())
            .map(|(e, _)| e)
            .filter(|e| e.is_finite())
            .unwrap_or(UNMEASURABLE))
    }
}

/// Shows the iterations on a progress bar.
struct Progress {
    bar: indicatif::ProgressBar,
    unit: &'static str,
    /// Iterations of the rounds before this one.
    done_iters: u64,
}

impl Observe<IterState<Vec<f64>, (), (), (), (), f64>> for Progress {
    fn observe_iter(
        &mut self,
        state: &IterState<Vec<f64>, (), (), (), (), f64>,
        _kv: &KV,
    ) -> Result<(), ArgminError> {
        self.bar.set_position(self.done_iters + state.get_iter());
        self.bar
            .set_message(format!("best {:.4} {}", state.get_best_cost(), self.unit));
        Ok(())
    }
}

/// Runs the search. `bar` shows its progress (hidden when it should not be drawn).
pub fn tune(req: &TuneRequest, bar: &indicatif::ProgressBar) -> Result<Tuned, TuneError> {
    if req.max_iters == 0 {
        return Err(TuneError::NoIterations);
    }
    // The starting values' error, which also proves the objective measurable on this log.
    let (error_before, samples) = evaluate(req.log, &req.start, &req.objective)?;
    let replays_per_evaluation = match &req.objective {
        Objective::DeadReckoning(DrWindows::BackToBack { .. }) => samples as u64 + 1,
        _ => 1,
    };
    let evaluations = Cell::new(replays_per_evaluation);
    let u0: Vec<f64> = req
        .tuned
        .iter()
        .map(|d| to_u(d, req.start.get(d.name)))
        .collect();
    let problem = Problem {
        req,
        replays_per_evaluation,
        evaluations: &evaluations,
    };
    // Converged when the simplex's errors agree to 1e-4 of the starting error.
    let tolerance = (error_before * 1e-4).max(1e-12);
    bar.set_length(req.max_iters);
    bar.set_message(format!("start {error_before:.4} {}", req.objective.unit()));
    // Nelder-Mead stops when its vertices' errors agree, which can happen by chance with the
    // simplex still large (two vertices either side of a minimum); so it is started again from
    // its best point with a fresh simplex, until a round improves by less than the tolerance.
    let (mut best_u, mut best_cost) = (u0, error_before);
    let mut iterations = 0;
    let mut stopped = String::new();
    for round in 0..MAX_ROUNDS {
        let (round_iters, round_best, round_u) =
            nelder_mead_round(problem, &best_u, tolerance, iterations, bar)?;
        iterations += round_iters;
        let gain = best_cost - round_best;
        if gain > 0.0 {
            if let Some(u) = round_u {
                best_u = u;
                best_cost = round_best;
            }
        }
        if iterations >= req.max_iters {
            stopped = format!("stopped at --max-iters {}", req.max_iters);
            break;
        }
        if round > 0 && gain < tolerance {
            stopped = format!(
                "converged: {} rounds, the last improving the error by less than {tolerance:.2e}",
                round + 1
            );
            break;
        }
        stopped = format!("stopped after {MAX_ROUNDS} rounds");
    }
    bar.finish_and_clear();
    let (params, error_after, improved) = keep_if_better(req, &best_u, error_before)?;
    evaluations.set(evaluations.get() + replays_per_evaluation);
    Ok(Tuned {
        values: req
            .tuned
            .iter()
            .map(|d| (d.name, req.start.get(d.name), params.get(d.name)))
            .collect(),
        params,
        error_before,
        error_after,
        samples,
        iterations,
        evaluations: evaluations.get(),
        stopped,
        improved,
    })
}

/// One Nelder-Mead round from `start_u` with a fresh simplex, stopping when its vertices'
/// errors agree to `tolerance` or at the iterations left after `done_iters`: its iterations,
/// best error and best point.
fn nelder_mead_round(
    problem: Problem,
    start_u: &[f64],
    tolerance: f64,
    done_iters: u64,
    bar: &indicatif::ProgressBar,
) -> Result<(u64, f64, Option<Vec<f64>>), TuneError> {
    let req = problem.req;
    let result = Executor::new(
        problem,
        NelderMead::new(simplex_around(start_u))
            .with_sd_tolerance(tolerance)
            .map_err(|e| TuneError::Unmeasurable(format!("Nelder-Mead: {e}")))?,
    )
    .configure(|s| s.max_iters(req.max_iters - done_iters))
    .add_observer(
        Progress {
            bar: bar.clone(),
            unit: req.objective.unit(),
            done_iters,
        },
        ObserverMode::Always,
    )
    .run()
    .map_err(|e| TuneError::Unmeasurable(format!("Nelder-Mead: {e}")))?;
    let state = result.state();
    Ok((
        state.get_iter(),
        state.get_best_cost(),
        state.get_best_param().cloned(),
    ))
}

/// The values at `best_u`, rounded, with their error (one more evaluation) when that beats
/// `error_before`; else the starting values: (values, error, improved).
fn keep_if_better(
    req: &TuneRequest,
    best_u: &[f64],
    error_before: f64,
) -> Result<(Params, f64, bool), TuneError> {
    let mut candidate = req.start.clone();
    for (def, u) in req.tuned.iter().zip(best_u) {
        candidate.set(def.name, round_significant(def, from_u(def, *u)))?;
    }
    let after = evaluate(req.log, &candidate, &req.objective);
    Ok(match after {
        Ok((e, _)) if e < error_before => (candidate, e, true),
        // Never worse than where it started: the starting values stand.
        _ => (req.start.clone(), error_before, false),
    })
}

/// A value as TOML that reads back as the same f64.
fn toml_value(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains(['.', 'e', 'E']) {
        s
    } else {
        format!("{s}.0")
    }
}

/// Writes the tuned parameters in the configuration's `[params]` format (`--config FILE`, and
/// `sans run --param-file`), atomically: a temporary file beside it, flushed, renamed over it.
/// The file holds every parameter whose value is not the registry default or differs from the
/// log's own, so that `sans replay LOG --config FILE` runs with exactly the values the error
/// after tuning was measured with. `header` lines become comments.
pub fn write_params(
    path: &Path,
    tuned: &Tuned,
    log_params: &[(String, f64)],
    header: &str,
) -> std::io::Result<()> {
    let mut text = String::new();
    for line in header.lines() {
        text.push_str(&format!("# {line}\n"));
    }
    text.push_str("[params]\n");
    for (def, v) in tuned.params.iter() {
        let from_log = log_params.iter().rev().find(|(n, _)| n == def.name);
        let needed = v != def.default || from_log.is_some_and(|(_, l)| *l != v);
        if let Some((_, before, _)) = tuned.values.iter().find(|(n, _, _)| *n == def.name) {
            text.push_str(&format!(
                "{} = {}  # tuned, was {}\n",
                def.name,
                toml_value(v),
                before
            ));
        } else if needed {
            text.push_str(&format!("{} = {}\n", def.name, toml_value(v)));
        }
    }
    crate::atomic_file::write(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_transform_stays_in_range_and_round_trips() {
        let k1 = &registry()[index_of("SANS_K1").unwrap()];
        for v in [0.1, 0.5, 2.0, 9.0] {
            assert!((from_u(k1, to_u(k1, v)) - v).abs() < 1e-12);
        }
        for u in [
            -1e6,
            -50.0,
            0.0,
            50.0,
            1e6,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ] {
            let v = from_u(k1, u);
            assert!(k1.validate(v).is_ok(), "u {u} gave {v}");
        }
        // A start at a bound is moved just inside it.
        assert!((from_u(k1, to_u(k1, 0.0)) - 0.01).abs() < 1e-12);
    }

    #[test]
    fn names_resolve_with_or_without_prefix_and_bad_ones_are_named() {
        let n = |s: &[&str]| resolve_names(&s.iter().map(|x| x.to_string()).collect::<Vec<_>>());
        let got: Vec<&str> = n(&["K1", "sans_k2", "SANS_KF_GPS_SD"])
            .unwrap()
            .iter()
            .map(|d| d.name)
            .collect();
        assert_eq!(got, ["SANS_K1", "SANS_K2", "SANS_KF_GPS_SD"]);
        let err = |s: &[&str]| n(s).unwrap_err().to_string();
        assert!(err(&["K9"]).contains("K9: unknown parameter"));
        assert!(err(&["FILTER"]).contains("SANS_FILTER: a whole-number setting"));
        assert!(err(&["GPS_LAT"]).contains("SANS_GPS_LAT: applied when the log is decoded"));
        assert!(err(&["K1", "SANS_K1"]).contains("SANS_K1: named twice"));
        assert!(err(&[]).contains("at least one"));
    }

    #[test]
    fn rounding_keeps_four_digits_and_the_range() {
        let k4 = &registry()[index_of("SANS_K4").unwrap()];
        assert_eq!(round_significant(k4, 0.0123456), 0.01235);
        assert_eq!(round_significant(k4, 0.99999), 1.0);
    }

    #[test]
    fn reference_interpolates_yaw_across_north() {
        let r = Reference {
            t_s: vec![0.0, 1.0],
            euler_rad: vec![
                [0.0, 0.0, 359f64.to_radians()],
                [0.0, 0.0, 1f64.to_radians()],
            ],
        };
        let q = r.at(0.5, &mut 0).unwrap();
        let (_, _, yaw) = q.euler_angles();
        assert!(yaw.abs() < 1e-9, "{}", yaw.to_degrees());
        assert!(r.at(1.5, &mut 0).is_none());
    }
}
