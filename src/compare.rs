//! `sans compare`: the complementary filter (SANS_FILTER = 0) and the Kalman filter
//! (SANS_FILTER = 1) side by side, on the same inputs, in one markdown table.
//!
//! Three sources, each filter fed exactly the same measurements:
//!
//! * **the scenarios** (the simulator, Monte Carlo over seeds 1..=N): one simulation feeds both
//!   filters, each in its own [`Runner`] (the pipeline of `sans sim`), and from the last GPS fix
//!   at or before half the run a fork of each runner that gets no more GPS (dead reckoning);
//!   every metric is computed from the runners' rows;
//! * **the real NMEA log** (`irene-2014-06-18.nmea`): [`crate::replay::dr_windows`], 192 s
//!   windows without GPS, with `configs/sailing-log.toml`'s parameters;
//! * **the BROAD recordings**: [`crate::replay::broad`], BROAD's orientation metric, with the
//!   peers' published figures beside ours.
//!
//! Every metric is defined in [`METRICS`] (the command's help and docs/compare.md say the same).

use crate::config::Config;
use crate::estimator::angles::wrap_pi;
use crate::estimator::{Rejection, Uncertainty};
use crate::measurement::Sample;
use crate::offline::{self, Row, RunError, RunRequest};
use crate::params::{ParamError, Params};
use crate::replay::{self, broad, Runner};
use crate::sim::{find_scenario, sensors::SpeedSensor};
use nalgebra::{UnitQuaternion, Vector2};
use std::path::{Path, PathBuf};

/// Dead-reckoning horizons: the error this long after the last GPS fix, s (1, 3.2, 10 min).
pub const DR_HORIZONS_S: [f64; 3] = [60.0, 192.0, 600.0];
/// The current has converged once its error stays below this, m/s (half auv-survey's 0.3 m/s
/// current: what knowing nothing about it gives).
pub const CURRENT_CONVERGED_M_S: f64 = 0.15;
/// The NMEA log's dead-reckoning windows, s, and where the first starts (the filters learn the
/// current and the log's scale first), as in docs/results.md's sailing-log table.
pub const NMEA_WINDOW_S: f64 = 192.0;
pub const NMEA_FIRST_WINDOW_S: f64 = 300.0;
/// The NMEA logs' folder and the BROAD trials' in the data directory
/// ([`crate::data::data_dir`]); every `*.nmea` of the first is compared.
pub const NMEA_DIR: &str = "nmea";
/// The log of the first sailing-log figures of docs/results.md (tests use it).
pub const NMEA_LOG: &str = "nmea/irene-2014-06-18.nmea";
pub const BROAD_DIR: &str = "broad";
/// The nine shared BROAD trials, and whether each is in the tuning set (values were chosen on
/// it) or in the report set (never looked at for a choice): the fixed split of docs/results.md.
pub const BROAD_TRIALS: [(&str, Split); 9] = [
    ("01_undisturbed_slow_rotation_A", Split::Tuning),
    ("06_undisturbed_fast_rotation_A", Split::Report),
    ("07_undisturbed_fast_rotation_B", Split::Tuning),
    ("16_undisturbed_fast_translation_B", Split::Report),
    ("26_disturbed_phone_vibration_A", Split::Report),
    ("28_disturbed_stationary_magnet_A", Split::Tuning),
    ("30_disturbed_stationary_magnet_C", Split::Report),
    ("32_disturbed_attached_magnet_1cm", Split::Tuning),
    ("35_disturbed_attached_magnet_4cm", Split::Report),
];

/// Which side of the fixed split a BROAD trial is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    Tuning,
    Report,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Tuning => "tuning set",
            Split::Report => "report set",
        }
    }
}

/// The peers' RMSEs (total, heading, inclination, degrees) per trial in [`BROAD_TRIALS`]'s
/// order, from `tests/data/broad/README.md` ("Reference numbers").
pub const BROAD_PEERS: [(&str, [[f64; 3]; 9]); 3] = [
    (
        "VQF offline 9D (peer)",
        [
            [3.372, 3.351, 0.371],
            [4.108, 4.039, 0.752],
            [1.710, 1.415, 0.959],
            [0.576, 0.386, 0.427],
            [1.470, 1.377, 0.515],
            [2.383, 2.243, 0.805],
            [4.299, 4.184, 0.986],
            [1.713, 1.672, 0.373],
            [1.410, 1.342, 0.432],
        ],
    ),
    (
        "VQF online 9D (peer)",
        [
            [1.986, 1.893, 0.599],
            [4.034, 3.953, 0.804],
            [1.755, 1.426, 1.023],
            [0.742, 0.510, 0.539],
            [1.754, 1.662, 0.561],
            [4.042, 3.858, 1.206],
            [2.574, 2.250, 1.250],
            [7.673, 7.652, 0.560],
            [1.086, 0.864, 0.658],
        ],
    ),
    (
        "gyro-only strapdown from truth (peer)",
        [
            [10.560, 7.258, 7.683],
            [2.229, 0.680, 2.123],
            [4.223, 2.418, 3.462],
            [4.209, 0.661, 4.157],
            [2.559, 1.855, 1.763],
            [10.199, 6.776, 7.631],
            [14.010, 10.990, 8.710],
            [4.302, 4.223, 0.823],
            [6.281, 5.844, 2.304],
        ],
    ),
];

/// Every `*.nmea` file of a folder, sorted by name (an unreadable folder gives none, and the
/// caller's existence check names it).
pub fn nmea_logs_in(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "nmea"))
        .collect();
    v.sort();
    v
}
/// The parameters the NMEA logs are replayed with (docs/results.md, "Dead reckoning on the
/// sailing logs").
const SAILING_LOG_TOML: &str = include_str!("../configs/sailing-log.toml");

/// The table's columns, in order.
pub const COLUMNS: [&str; 14] = [
    "source",
    "filter",
    "attitude RMS °",
    "heading RMS °",
    "inclination RMS °",
    "DR 1 min m",
    "DR 3.2 min m",
    "DR 10 min m",
    "current RMS m/s",
    "current converged s",
    "1σ position %",
    "1σ heading %",
    "1σ current %",
    "mag rejected",
];

/// What each column means (the command's long help and docs/compare.md carry the same text).
pub const METRICS: &str = "\
Scenarios (the simulator; seeds 1..=N, each cell the mean ± the standard deviation over the
seeds; one simulation feeds both filters the same measurements, sampled at SANS_OUT_HZ):
  attitude RMS     RMS of the rotation angle of q_est ⊗ q_true* (the whole attitude error),
                   from the end of the calibration at rest (SANS_CAL_S) to the end
  heading RMS      RMS of the yaw difference, wrapped to ±180°, same samples
  inclination RMS  RMS of the tilt part of the error (BROAD's inclination: the swing left when
                   the rotation about the vertical is taken out), same samples
  DR T m           dead reckoning: a copy of each filter gets no GPS after the last fix at or
                   before half the run; its horizontal distance to the truth T after that fix
                   (1 min, 3.2 min, 10 min); — when the run ends sooner
  current RMS      RMS of |current estimate − true current| over the second half of the run;
                   the true current is the simulator's water current, or where the water speed
                   is typed in (bench-current, golf-cart) the apparent current the paper's filter
                   learns: ground velocity less the typed speed along the true heading
  converged        the first time after which that error stays below 0.15 m/s to the end
                   (mean over the seeds that converge; \"never\" when none does)
  1σ position      Kalman only: the fraction of samples (after the calibration) whose north
                   and east position errors each lie within ±1σ of the filter's own covariance
                   (uncertainty.pose), both axes pooled; ≈ 68 % is honest
  1σ heading       the same for the yaw error against the yaw's σ
  1σ current       the same for the north and east current errors (uncertainty.current_ne)
NMEA logs (every DATA/nmea/*.nmea, configs/sailing-log.toml's parameters):
  DR 3.2 min       the error at the first fix after each back-to-back 192 s window without
                   GPS (from 300 s on; `sans replay LOG --dr-windows 192`), mean ± standard
                   deviation over the windows, then the median and its ratio to plain dead
                   reckoning's median (the log's heading and water speed from the last fix, no
                   current); \"sailing logs\": the median of those ratios and the worst log's
BROAD (the nine trials; BROAD's own metric, `sans replay --format broad`):
  attitude, heading, inclination RMS are BROAD's total, heading (the rotation of the error
  about the vertical) and inclination RMSE over the movement samples; the peers' rows are the
  figures published with the data (VQF 2.1.2 offline and online, gyro-only from the truth);
  the means: over the tuning set (01 07 28 32, where values were chosen), over the report set
  (06 16 26 30 35, never used for a choice), and \"BROAD mean\" over all nine
  mag rejected     magnetometer samples not fused because the field was disturbed (its
                   strength or dip off the reference: the reason \"magnetic disturbance\")";

/// What to compare.
#[derive(Debug, Clone)]
pub struct CompareRequest {
    /// Scenario names (`sans scenarios`).
    pub scenarios: Vec<String>,
    /// Seeds 1..=seeds of every scenario.
    pub seeds: u64,
    /// Simulated seconds of every scenario; `None`: each one's own length.
    pub duration_s: Option<f64>,
    /// Parameters applied to every source after its own (a config's, then `--set`);
    /// SANS_FILTER is then set to 0 and 1.
    pub sets: Vec<(String, f64)>,
    /// The NMEA logs (none: not compared).
    pub nmea_logs: Vec<PathBuf>,
    /// The directory of the BROAD trials; `None`: not compared.
    pub broad_dir: Option<PathBuf>,
    /// Worker threads (the jobs are scenario seeds, the NMEA log per filter, BROAD trials).
    pub threads: usize,
}

/// Why a comparison could not run. Every message names what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error(transparent)]
    Run(#[from] RunError),
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error(transparent)]
    Log(#[from] replay::LogError),
    #[error("{0}")]
    Request(String),
}

/// Both filters' metrics on one seed of one scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeedMetrics {
    pub attitude_rms_deg: f64,
    pub heading_rms_deg: f64,
    pub inclination_rms_deg: f64,
    /// Horizontal error [`DR_HORIZONS_S`] after the last fix at or before half the run, GPS
    /// withheld from then on, m; `None` when the run ends sooner (or has no such fix).
    pub dr_m: [Option<f64>; 3],
    /// RMS of the current error over the second half of the run, m/s.
    pub current_rms_m_s: f64,
    /// The first time after which the current error stays below [`CURRENT_CONVERGED_M_S`], s;
    /// `None`: it never does.
    pub current_converged_s: Option<f64>,
    /// Fractions of samples within ±1σ (position, heading, current); `None` without a
    /// covariance (the complementary filter).
    pub coverage: Option<[f64; 3]>,
}

/// Root mean square, accumulated.
#[derive(Debug, Clone, Copy, Default)]
struct Rms {
    sum_sq: f64,
    n: usize,
}

impl Rms {
    fn add(&mut self, x: f64) {
        self.sum_sq += x * x;
        self.n += 1;
    }
    fn value(&self) -> f64 {
        (self.sum_sq / self.n.max(1) as f64).sqrt()
    }
}

/// A fraction of samples inside their ±1σ, accumulated.
#[derive(Debug, Clone, Copy, Default)]
struct Inside {
    inside: usize,
    n: usize,
}

impl Inside {
    fn add(&mut self, error: f64, sd: f64) {
        self.inside += usize::from(error.abs() <= sd);
        self.n += 1;
    }
    fn fraction(&self) -> f64 {
        self.inside as f64 / self.n.max(1) as f64
    }
}

/// One filter's accumulators over a run with GPS, fed the runner's rows.
#[derive(Debug, Default)]
struct Track {
    attitude: Rms,
    heading: Rms,
    inclination: Rms,
    current: Rms,
    /// The first sample of the last stretch whose current error is below the threshold.
    current_converged_s: Option<f64>,
    position_in: Inside,
    heading_in: Inside,
    current_in: Inside,
    has_covariance: bool,
}

/// The attitude errors of a row against its truth columns: total rotation, yaw, tilt, rad. The
/// quaternions are rebuilt from the roll, pitch and yaw (Z-Y-X, body FRD to NED) of each side.
fn attitude_errors_rad(row: &Row) -> (f64, f64, f64) {
    let q = |roll_deg: f64, pitch_deg: f64, yaw_deg: f64| {
        let q = UnitQuaternion::from_euler_angles(
            roll_deg.to_radians(),
            pitch_deg.to_radians(),
            yaw_deg.to_radians(),
        );
        [q.w, q.i, q.j, q.k]
    };
    // BROAD's split works in any frame whose third axis is the vertical (NED's down is).
    let b = broad::sample_errors(
        &q(row.roll_deg, row.pitch_deg, row.yaw_deg),
        &q(row.true_roll_deg, row.true_pitch_deg, row.true_yaw_deg),
    );
    let yaw_rad = wrap_pi((row.yaw_deg - row.true_yaw_deg).to_radians());
    (b.total_rad, yaw_rad, b.inclination_rad)
}

impl Track {
    /// Takes one row (the estimate with the truth beside it); `current_ne_m_s` is the current
    /// the filter should have learnt at the row's instant, `uncertainty` the filter's own
    /// covariance at that instant (a row does not carry it; `None` without one).
    fn sample(
        &mut self,
        row: &Row,
        uncertainty: Option<&Uncertainty>,
        current_ne_m_s: Vector2<f64>,
        after_calibration: bool,
        second_half: bool,
    ) {
        let cur_err = (
            row.cur_n_m_s - current_ne_m_s.x,
            row.cur_e_m_s - current_ne_m_s.y,
        );
        let cur_norm = cur_err.0.hypot(cur_err.1);
        // The start of the last stretch below the threshold, so far.
        if cur_norm >= CURRENT_CONVERGED_M_S {
            self.current_converged_s = None;
        } else if self.current_converged_s.is_none() {
            self.current_converged_s = Some(row.t_s);
        }
        if second_half {
            self.current.add(cur_norm);
        }
        if !after_calibration {
            return;
        }
        let (total, yaw, incl) = attitude_errors_rad(row);
        self.attitude.add(total);
        self.heading.add(yaw);
        self.inclination.add(incl);
        if let Some(u) = uncertainty {
            self.has_covariance = true;
            let sd = |v: f64| v.max(0.0).sqrt();
            self.position_in
                .add(row.pos_n_m - row.true_pos_n_m, sd(u.pose[(0, 0)]));
            self.position_in
                .add(row.pos_e_m - row.true_pos_e_m, sd(u.pose[(1, 1)]));
            self.heading_in.add(yaw, sd(u.pose[(5, 5)]));
            self.current_in.add(cur_err.0, sd(u.current_ne[(0, 0)]));
            self.current_in.add(cur_err.1, sd(u.current_ne[(1, 1)]));
        }
    }

    fn finish(&self, dr_m: [Option<f64>; 3]) -> SeedMetrics {
        SeedMetrics {
            attitude_rms_deg: self.attitude.value().to_degrees(),
            heading_rms_deg: self.heading.value().to_degrees(),
            inclination_rms_deg: self.inclination.value().to_degrees(),
            dr_m,
            current_rms_m_s: self.current.value(),
            current_converged_s: self.current_converged_s,
            coverage: self.has_covariance.then(|| {
                [
                    self.position_in.fraction(),
                    self.heading_in.fraction(),
                    self.current_in.fraction(),
                ]
            }),
        }
    }
}

/// The current a filter should learn, north and east, m/s: the simulator's water current; or,
/// where the water speed is typed in, the apparent current, ground velocity less the typed speed
/// along the true heading (the paper's bench: −10 ft/s north; its golf cart: the excess speed).
fn apparent_current_ne_m_s(truth: &crate::sim::Truth, speed: &SpeedSensor) -> Vector2<f64> {
    match *speed {
        SpeedSensor::Typed {
            value_m_s,
            from_s,
            until_s,
            ..
        } => {
            let u = if (from_s..until_s).contains(&truth.t_s) {
                value_m_s
            } else {
                0.0
            };
            let e = truth.vehicle.euler_rad;
            let along = u * e.y.cos();
            truth.vel_ned_m_s.xy() - Vector2::new(along * e.z.cos(), along * e.z.sin())
        }
        _ => truth.current_ne_m_s,
    }
}

/// The parameters of `base` with SANS_FILTER = `filter`.
fn with_filter(base: &Params, filter: f64) -> Params {
    let mut p = base.clone();
    p.set("SANS_FILTER", filter)
        .expect("0 and 1 are SANS_FILTER's values");
    p
}

/// Half the run, s, and the time of the last GPS fix at or before it, where the dead reckoning
/// starts: a first pass of the simulation alone (it is seeded: the second pass gives the same
/// measurements).
fn dr_start_s(req: &RunRequest) -> Result<(f64, Option<f64>), RunError> {
    let probe = offline::prepare(req)?;
    let half_s = probe.duration_s / 2.0;
    let mut probe = offline::SimSource::new(probe, Some(None));
    let mut dr_from_s = None;
    while let Some((t, ms, _)) = probe.step_alone() {
        if t.t_s > half_s {
            break;
        }
        if ms.iter().any(|m| matches!(m.sample, Sample::Gps(_))) {
            dr_from_s = Some(t.t_s);
        }
    }
    Ok((half_s, dr_from_s))
}

/// One filter on one seed: its runner, the accumulators of its rows, and its dead-reckoning
/// copy once forked.
struct Lane {
    runner: Runner,
    track: Track,
    /// The copy that gets no GPS after the fix; dropped once every horizon is measured.
    dr: Option<Runner>,
    dr_m: [Option<f64>; 3],
}

impl Lane {
    /// The copy of this runner from now on, GPS withheld for every fix taken after the one at
    /// `fix_stamp_s` (the fix just fused), with a row at every simulation step of `dt_s`.
    fn fork_dead_reckoning(&mut self, fix_stamp_s: f64, dt_s: f64) {
        let mut copy = self
            .runner
            .fork()
            .expect("a simulation's runner has no decoders");
        // Fixes are stamped at the simulation's steps, so the next one is a step later at
        // least (the fixes in flight with SIM_GPS_LAT included): half a step sorts them.
        copy.withhold_gps_from(fix_stamp_s + 0.5 * dt_s);
        // The horizons are measured at the first simulation step at or after them: the copy's
        // output rate is the step's (within SANS_OUT_HZ's range; at its top, the first row at
        // or after the horizon).
        let mut p = copy.params.clone();
        let max_hz = crate::params::resolve("SANS_OUT_HZ").map_or(f64::INFINITY, |d| d.max);
        p.set("SANS_OUT_HZ", (1.0 / dt_s).min(max_hz))
            .expect("in SANS_OUT_HZ's range");
        copy.set_params(p);
        self.dr = Some(copy);
    }

    /// Takes the copy's rows of this step: the horizontal error at the first row at or after
    /// each horizon from `from_s`.
    fn dead_reckoning_rows(&mut self, from_s: f64) {
        let Some(copy) = self.dr.as_mut() else { return };
        for row in copy.take_rows() {
            for (j, h) in DR_HORIZONS_S.iter().enumerate() {
                if self.dr_m[j].is_none() && row.t_s >= from_s + h {
                    self.dr_m[j] = Some(row.horizontal_error_m());
                }
            }
        }
        if self.dr_m.iter().all(Option::is_some) {
            self.dr = None;
        }
    }
}

/// One seed of one scenario: both filters, each in its own [`Runner`], on the same simulation,
/// and each one's dead-reckoning copy (the runner forked at the last GPS fix at or before half
/// the run, GPS withheld from then on). Every metric comes from the runners' rows.
/// `[complementary, Kalman]`.
pub fn scenario_seed(
    scenario: &str,
    seed: u64,
    duration_s: Option<f64>,
    sets: &[(String, f64)],
) -> Result<[SeedMetrics; 2], RunError> {
    let mut req = RunRequest::new(scenario).seed(seed);
    req.duration_s = duration_s;
    req.sets = sets.to_vec();
    let (half_s, dr_from_s) = dr_start_s(&req)?;

    let told_speed = find_scenario(scenario)
        .expect("prepared, so it exists")
        .build()
        .sensors
        .speed;
    let prepared = offline::prepare(&req)?;
    let cal_s = prepared.params.get("SANS_CAL_S");
    let dt_s = prepared.sim.dt_s();
    let mut lanes = [0.0, 1.0].map(|f| Lane {
        runner: prepared.runner(&with_filter(&prepared.params, f), &req),
        track: Track::default(),
        dr: None,
        dr_m: [None; 3],
    });
    let mut source = offline::SimSource::new(prepared, Some(None));
    while let Some((truth, ms, sim)) = source.step_alone() {
        let current = apparent_current_ne_m_s(truth, &told_speed);
        // The fix the dead reckoning starts from is in this step's measurements.
        let fork_at = dr_from_s
            .filter(|&s| s == truth.t_s)
            .and_then(|_| ms.iter().rev().find(|m| matches!(m.sample, Sample::Gps(_))))
            .map(|m| m.t_s);
        for lane in lanes.iter_mut() {
            lane.runner.sim_step(truth, sim, ms);
            if let Some(copy) = lane.dr.as_mut() {
                copy.sim_step(truth, sim, ms);
            }
            if let Some(fix_stamp_s) = fork_at {
                lane.fork_dead_reckoning(fix_stamp_s, dt_s);
            }
            if let Some(from_s) = dr_from_s {
                lane.dead_reckoning_rows(from_s);
            }
            let rows = lane.runner.take_rows();
            // A row is made at this step or not at all (one per output period, by time): the
            // covariance is the runner's state now, the instant the row was made.
            let uncertainty = if rows.is_empty() || truth.t_s < cal_s {
                None
            } else {
                lane.runner.state().uncertainty
            };
            for row in &rows {
                lane.track.sample(
                    row,
                    uncertainty.as_ref(),
                    current,
                    row.t_s >= cal_s,
                    row.t_s >= half_s,
                );
            }
        }
    }
    Ok(lanes.map(|l| l.track.finish(l.dr_m)))
}

/// The NMEA log's dead-reckoning windows with SANS_FILTER = `filter`: (the filter's error at
/// the end of each window, plain dead reckoning's), m.
pub fn nmea_windows(
    path: &Path,
    sets: &[(String, f64)],
    filter: f64,
) -> Result<(Vec<f64>, Vec<f64>), CompareError> {
    let config = Config::parse(SAILING_LOG_TOML, "configs/sailing-log.toml")
        .map_err(|e| CompareError::Request(e.to_string()))?;
    let params = with_filter(
        &Params::with_values(config.params.iter().chain(sets))?,
        filter,
    );
    let log = replay::read_log(path, &params, Default::default())?;
    let windows = replay::dr_windows(&log, &params, NMEA_FIRST_WINDOW_S, NMEA_WINDOW_S)?;
    Ok((
        windows.iter().map(|w| w.filter_err_m).collect(),
        windows.iter().map(|w| w.plain_err_m).collect(),
    ))
}

/// A BROAD trial through both filters: `[complementary, Kalman]` RMSEs, each with the count of
/// magnetometer samples rejected in a disturbed field.
pub fn broad_trial(
    path: &Path,
    sets: &[(String, f64)],
) -> Result<[(broad::Rmse, u64); 2], CompareError> {
    let trial = broad::read(path)?;
    let sets: Vec<(&str, f64)> = sets.iter().map(|(n, v)| (n.as_str(), *v)).collect();
    let params = Params::with_values(broad::DEFAULT_PARAMS.iter().chain(&sets))?;
    let mut out = [None, None];
    for (k, f) in [0.0, 1.0].into_iter().enumerate() {
        let (q, counters) = broad::replay_counted(&trial, &with_filter(&params, f));
        let rejected = counters.reasons[Rejection::MagDisturbed as usize];
        out[k] = trial.rmse(&q).map(|r| (r, rejected));
    }
    match out {
        [Some(c), Some(k)] => Ok([c, k]),
        _ => Err(CompareError::Request(format!(
            "'{}': no movement sample with truth to score",
            path.display()
        ))),
    }
}

/// One line of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct TableRow {
    pub source: String,
    pub filter: String,
    /// The cells after `source` and `filter`, in [`COLUMNS`]' order.
    pub cells: Vec<String>,
}

/// The comparison's table (markdown when displayed).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Table {
    pub rows: Vec<TableRow>,
}

impl std::fmt::Display for Table {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "| {} |", COLUMNS.join(" | "))?;
        writeln!(
            f,
            "|{}",
            COLUMNS
                .iter()
                .enumerate()
                .map(|(i, _)| if i < 2 { "---|" } else { "---:|" })
                .collect::<String>()
        )?;
        for r in &self.rows {
            writeln!(
                f,
                "| {} | {} | {} |",
                r.source,
                r.filter,
                r.cells.join(" | ")
            )?;
        }
        Ok(())
    }
}

const NONE: &str = "—";

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// "mean ± standard deviation" (n − 1 in the denominator) to `decimals`; the mean alone for
/// one value; "—" for none.
/// The median (the mean of the middle two for an even count); NaN for none.
fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

fn stat(v: &[f64], decimals: usize) -> String {
    match v.len() {
        0 => NONE.into(),
        1 => format!("{:.*}", decimals, v[0]),
        n => {
            let m = mean(v);
            let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
            format!("{m:.decimals$} ± {sd:.decimals$}")
        }
    }
}

/// The cells of one filter on one scenario over its seeds.
fn scenario_cells(seeds: &[SeedMetrics]) -> Vec<String> {
    let col = |f: &dyn Fn(&SeedMetrics) -> Option<f64>, scale: f64, decimals: usize| {
        let v: Vec<f64> = seeds.iter().filter_map(f).map(|x| x * scale).collect();
        // A metric some seeds lack (a dead reckoning past the run's end) is not averaged over
        // the others: it is missing.
        if v.len() < seeds.len() {
            NONE.to_string()
        } else {
            stat(&v, decimals)
        }
    };
    let converged: Vec<f64> = seeds.iter().filter_map(|s| s.current_converged_s).collect();
    let never = seeds.len() - converged.len();
    let converged_cell = match (converged.len(), never) {
        (0, _) => "never".to_string(),
        (_, 0) => stat(&converged, 0),
        (_, n) => format!("{} ({n} never)", stat(&converged, 0)),
    };
    vec![
        col(&|s| Some(s.attitude_rms_deg), 1.0, 2),
        col(&|s| Some(s.heading_rms_deg), 1.0, 2),
        col(&|s| Some(s.inclination_rms_deg), 1.0, 2),
        col(&|s| s.dr_m[0], 1.0, 1),
        col(&|s| s.dr_m[1], 1.0, 1),
        col(&|s| s.dr_m[2], 1.0, 1),
        col(&|s| Some(s.current_rms_m_s), 1.0, 3),
        converged_cell,
        col(&|s| s.coverage.map(|c| c[0]), 100.0, 0),
        col(&|s| s.coverage.map(|c| c[1]), 100.0, 0),
        col(&|s| s.coverage.map(|c| c[2]), 100.0, 0),
        NONE.to_string(),
    ]
}

/// Cells with only the three attitude columns (BROAD) or only DR 3.2 min (the NMEA log).
fn attitude_only(total: String, heading: String, inclination: String) -> Vec<String> {
    let mut c = vec![NONE.to_string(); COLUMNS.len() - 2];
    c[0] = total;
    c[1] = heading;
    c[2] = inclination;
    c
}

fn dr_only(dr: String) -> Vec<String> {
    let mut c = vec![NONE.to_string(); COLUMNS.len() - 2];
    c[4] = dr;
    c
}

/// One unit of work for the threads.
enum Job {
    Seed { scenario: usize, seed: u64 },
    Nmea { log: usize, filter: f64 },
    Broad { trial: usize },
}

enum Done {
    Seed([SeedMetrics; 2]),
    Nmea((Vec<f64>, Vec<f64>)),
    Broad([(broad::Rmse, u64); 2]),
}

const FILTER_NAMES: [&str; 2] = ["complementary", "Kalman"];

/// Runs the comparison. Inputs are checked (scenarios, parameters, duration, paths) before
/// anything runs.
pub fn run(req: &CompareRequest) -> Result<Table, CompareError> {
    let broad_paths = check_request(req)?;
    let results = run_jobs(req, &broad_paths)?;
    // In the jobs' order: scenario by scenario and seed by seed, each NMEA log's two filters,
    // the BROAD trials.
    let mut table = Table::default();
    let mut results = results.into_iter();
    scenario_rows(req, &mut results, &mut table);
    nmea_rows(req, &mut results, &mut table);
    broad_rows(results, &mut table);
    Ok(table)
}

/// Checks the request before any job runs; the BROAD trials' paths.
fn check_request(req: &CompareRequest) -> Result<Vec<PathBuf>, CompareError> {
    if req.seeds == 0 {
        return Err(CompareError::Request("--seeds must be at least 1".into()));
    }
    for s in &req.scenarios {
        let mut r = RunRequest::new(s);
        r.duration_s = req.duration_s;
        r.sets = req.sets.clone();
        r.validate()?;
    }
    // The data may be absent (a checkout whose BROAD trials were never fetched, a run from
    // another directory): say where it was looked for and how to get it, before any job runs.
    let exists = |p: &Path, what: &str| {
        if p.exists() {
            Ok(())
        } else {
            Err(CompareError::Request(format!(
                "{what} '{}' does not exist: run {fetch} in the repository (or {fetch} --from \
                 DIR), or point --data or {env} at a directory holding nmea/ and broad/ \
                 (default: ./{default}); see also --nmea-log, --broad-dir, --no-nmea, --no-broad",
                p.display(),
                fetch = crate::data::FETCH_COMMAND,
                env = crate::data::DATA_ENV,
                default = crate::data::DEFAULT_DATA_DIR,
            )))
        }
    };
    for p in &req.nmea_logs {
        exists(p, "NMEA log")?;
    }
    let broad_paths: Vec<PathBuf> = match &req.broad_dir {
        Some(d) => BROAD_TRIALS
            .iter()
            .map(|(t, _)| d.join(format!("{t}.csv")))
            .collect(),
        None => Vec::new(),
    };
    for p in &broad_paths {
        exists(p, "BROAD trial")?;
    }
    Ok(broad_paths)
}

/// Every job on `req.threads` threads, each result in the jobs' order.
fn run_jobs(req: &CompareRequest, broad_paths: &[PathBuf]) -> Result<Vec<Done>, CompareError> {
    // The scenarios' seeds first (the longest jobs), so that the threads finish together.
    let mut jobs = Vec::new();
    for i in 0..req.scenarios.len() {
        for seed in 1..=req.seeds {
            jobs.push(Job::Seed { scenario: i, seed });
        }
    }
    for log in 0..req.nmea_logs.len() {
        jobs.extend([0.0, 1.0].map(|filter| Job::Nmea { log, filter }));
    }
    jobs.extend((0..broad_paths.len()).map(|trial| Job::Broad { trial }));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let done: std::sync::Mutex<Vec<Option<Result<Done, CompareError>>>> =
        std::sync::Mutex::new((0..jobs.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..req.threads.max(1).min(jobs.len().max(1)) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(job) = jobs.get(i) else { break };
                let result = match job {
                    Job::Seed { scenario, seed } => {
                        scenario_seed(&req.scenarios[*scenario], *seed, req.duration_s, &req.sets)
                            .map(Done::Seed)
                            .map_err(CompareError::from)
                    }
                    Job::Nmea { log, filter } => {
                        nmea_windows(&req.nmea_logs[*log], &req.sets, *filter).map(Done::Nmea)
                    }
                    Job::Broad { trial } => {
                        broad_trial(&broad_paths[*trial], &req.sets).map(Done::Broad)
                    }
                };
                done.lock().expect("no worker panics holding it")[i] = Some(result);
            });
        }
    });
    let done = done.into_inner().expect("no worker panics holding it");
    done.into_iter()
        .map(|d| d.expect("every job ran"))
        .collect()
}

/// Each scenario's two rows, over its seeds.
fn scenario_rows(
    req: &CompareRequest,
    results: &mut impl Iterator<Item = Done>,
    table: &mut Table,
) {
    for name in &req.scenarios {
        let seeds: Vec<[SeedMetrics; 2]> = results
            .by_ref()
            .take(req.seeds as usize)
            .filter_map(|d| match d {
                Done::Seed(m) => Some(m),
                _ => None,
            })
            .collect();
        for (k, filter) in FILTER_NAMES.iter().enumerate() {
            let per_seed: Vec<SeedMetrics> = seeds.iter().map(|m| m[k]).collect();
            table.rows.push(TableRow {
                source: name.clone(),
                filter: filter.to_string(),
                cells: scenario_cells(&per_seed),
            });
        }
    }
}

/// Per log: each filter's windows (mean ± sd, the median and its ratio to plain dead
/// reckoning's median, the target), plain's; then the ratios over the logs.
fn nmea_rows(req: &CompareRequest, results: &mut impl Iterator<Item = Done>, table: &mut Table) {
    let mut ratios: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for p in &req.nmea_logs {
        let source = p
            .file_name()
            .map_or_else(|| p.display().to_string(), |f| f.to_string_lossy().into());
        let runs: Vec<(Vec<f64>, Vec<f64>)> = results
            .by_ref()
            .take(2)
            .filter_map(|d| match d {
                Done::Nmea(w) => Some(w),
                _ => None,
            })
            .collect();
        let plain = runs.first().map(|r| r.1.clone()).unwrap_or_default();
        let plain_median = median(&plain);
        for (k, (filter_m, _)) in runs.iter().enumerate() {
            let ratio = median(filter_m) / plain_median;
            ratios[k].push(ratio);
            table.rows.push(TableRow {
                source: source.clone(),
                filter: FILTER_NAMES[k].into(),
                cells: dr_only(format!(
                    "{} (median {:.1}, {ratio:.2} × plain)",
                    stat(filter_m, 1),
                    median(filter_m)
                )),
            });
        }
        table.rows.push(TableRow {
            source,
            filter: "plain dead reckoning".into(),
            cells: dr_only(format!("{} (median {plain_median:.1})", stat(&plain, 1))),
        });
    }
    if !req.nmea_logs.is_empty() {
        for (k, r) in ratios.iter().enumerate() {
            let worst = r.iter().copied().fold(f64::NAN, f64::max);
            table.rows.push(TableRow {
                source: format!("sailing logs ({})", r.len()),
                filter: FILTER_NAMES[k].into(),
                cells: dr_only(format!(
                    "{:.2} × plain (median ratio; worst log {worst:.2})",
                    median(r)
                )),
            });
        }
    }
}

/// Each BROAD trial's rows (both filters, the peers), then the split's means and all nine's.
fn broad_rows(results: impl Iterator<Item = Done>, table: &mut Table) {
    // Per estimator, the (total, heading, inclination) of each trial, for the mean rows.
    let mut ours: [Vec<[f64; 3]>; 2] = [Vec::new(), Vec::new()];
    let f3 = |v: f64| format!("{v:.3}");
    for (t, d) in results.enumerate() {
        let Done::Broad(r) = d else { continue };
        let source = format!("BROAD {}", &BROAD_TRIALS[t].0[..2]);
        for (k, (rmse, rejected)) in r.iter().enumerate() {
            let v = [rmse.total_deg, rmse.heading_deg, rmse.inclination_deg];
            ours[k].push(v);
            let mut cells = attitude_only(f3(v[0]), f3(v[1]), f3(v[2]));
            cells[COLUMNS.len() - 3] = rejected.to_string();
            table.rows.push(TableRow {
                source: source.clone(),
                filter: FILTER_NAMES[k].into(),
                cells,
            });
        }
        for (name, figures) in BROAD_PEERS {
            let v = figures[t];
            table.rows.push(TableRow {
                source: source.clone(),
                filter: name.into(),
                cells: attitude_only(f3(v[0]), f3(v[1]), f3(v[2])),
            });
        }
    }
    if ours[0].len() == BROAD_TRIALS.len() {
        let peers = BROAD_PEERS.map(|(name, f)| (name, f.to_vec()));
        let rows: Vec<(&str, Vec<[f64; 3]>)> = FILTER_NAMES
            .iter()
            .zip(ours.iter())
            .map(|(n, v)| (*n, v.clone()))
            .chain(peers)
            .collect();
        // The split's two means, then all nine: a figure of the tuning set was chosen on it.
        for split in [Some(Split::Tuning), Some(Split::Report), None] {
            let trials: Vec<usize> = (0..BROAD_TRIALS.len())
                .filter(|&t| split.is_none_or(|s| BROAD_TRIALS[t].1 == s))
                .collect();
            let source = match split {
                Some(s) => {
                    let ids: Vec<&str> = trials.iter().map(|&t| &BROAD_TRIALS[t].0[..2]).collect();
                    format!("BROAD mean, {} ({})", s.name(), ids.join(" "))
                }
                None => "BROAD mean".into(),
            };
            for (name, v) in &rows {
                let m = |i: usize| {
                    f3(trials.iter().map(|&t| v[t][i]).sum::<f64>() / trials.len() as f64)
                };
                table.rows.push(TableRow {
                    source: source.clone(),
                    filter: name.to_string(),
                    cells: attitude_only(m(0), m(1), m(2)),
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stat_gives_mean_and_sample_standard_deviation() {
        assert_eq!(stat(&[], 1), "—");
        assert_eq!(stat(&[2.25], 1), "2.2");
        assert_eq!(stat(&[1.0, 3.0], 2), "2.00 ± 1.41");
    }

    #[test]
    fn the_table_has_every_column_in_each_row() {
        let t = Table {
            rows: vec![TableRow {
                source: "s".into(),
                filter: "f".into(),
                cells: dr_only("1.0".into()),
            }],
        };
        let text = t.to_string();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3);
        for l in lines {
            assert_eq!(l.matches('|').count(), COLUMNS.len() + 1, "{l}");
        }
    }
}
