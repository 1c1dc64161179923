//! A scenario run through the filter offline, as fast as the machine allows, and its CSV.
//! Shared by `sans sim`, the tests and the benchmarks.

use crate::estimator::angles::wrap_2pi;
use crate::estimator::geo::LocalFrame;
use crate::estimator::{Counters, FilterConfig, NavState};
use crate::measurement::{Measurement, Sensor};
use crate::params::{deviation_name, ParamError, Params};
use crate::replay::Runner;
use crate::sim::{find_scenario, Simulation, Truth, SCENARIOS};
use std::io::Write;

/// A window of simulated time in which GPS is withheld from the filter, s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outage {
    pub start_s: f64,
    pub end_s: f64,
}

impl Outage {
    pub fn contains(&self, t_s: f64) -> bool {
        t_s >= self.start_s && t_s < self.end_s
    }
}

impl std::str::FromStr for Outage {
    type Err = RunError;
    /// `START_S:END_S`.
    fn from_str(s: &str) -> Result<Self, RunError> {
        let bad = || RunError::BadOutage(s.to_string());
        let (a, b) = s.split_once(':').ok_or_else(bad)?;
        let start_s: f64 = a.trim().parse().map_err(|_| bad())?;
        let end_s: f64 = b.trim().parse().map_err(|_| bad())?;
        if !(start_s.is_finite() && end_s.is_finite() && start_s >= 0.0 && end_s > start_s) {
            return Err(bad());
        }
        Ok(Outage { start_s, end_s })
    }
}

/// Why a run could not start.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("unknown scenario '{0}' (known: {known})", known = scenario_names())]
    UnknownScenario(String),
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error("duration {0} s is not a positive number of seconds of at most 30 days")]
    BadDuration(f64),
    #[error("GPS outage '{0}' is not START_S:END_S with 0 <= START_S < END_S")]
    BadOutage(String),
}

fn scenario_names() -> String {
    SCENARIOS
        .iter()
        .map(|s| s.name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRequest {
    pub scenario: String,
    pub seed: u64,
    /// `None`: the scenario's own length.
    pub duration_s: Option<f64>,
    /// `NAME=VALUE` overrides, applied last, in order.
    pub sets: Vec<(String, f64)>,
    pub gps_outages: Vec<Outage>,
    /// Sensors whose every sample is withheld from the filter (a sensor that is not fitted).
    pub withheld_sensors: Vec<Sensor>,
}

impl RunRequest {
    pub fn new(scenario: &str) -> Self {
        RunRequest {
            scenario: scenario.to_string(),
            seed: 1,
            duration_s: None,
            sets: Vec::new(),
            gps_outages: Vec::new(),
            withheld_sensors: Vec::new(),
        }
    }
    /// Checks everything a run would refuse (scenario, duration, parameters) without running.
    pub fn validate(&self) -> Result<(), RunError> {
        let scenario = find_scenario(&self.scenario)
            .ok_or_else(|| RunError::UnknownScenario(self.scenario.clone()))?;
        let d = self
            .duration_s
            .unwrap_or(scenario.build().default_duration_s);
        if !(d.is_finite() && d > 0.0 && d <= 30.0 * 86_400.0) {
            return Err(RunError::BadDuration(d));
        }
        let mut p = Params::default();
        for (name, value) in &self.sets {
            p.set(name, *value)?;
        }
        Ok(())
    }

    pub fn without(mut self, sensor: Sensor) -> Self {
        self.withheld_sensors.push(sensor);
        self
    }
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
    pub fn duration(mut self, s: f64) -> Self {
        self.duration_s = Some(s);
        self
    }
    pub fn set(mut self, name: &str, value: f64) -> Self {
        self.sets.push((name.to_string(), value));
        self
    }
    pub fn outage(mut self, start_s: f64, end_s: f64) -> Self {
        self.gps_outages.push(Outage { start_s, end_s });
        self
    }
}

/// One output row: the estimate and the truth at one instant. Angles in degrees, yaw in
/// [0, 360); positions in the filter's NED frame, m. A replayed log has no truth (NaN, written
/// empty) but may have the logged GPS fix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub t_s: f64,
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub yaw_deg: f64,
    pub vel_n_m_s: f64,
    pub vel_e_m_s: f64,
    pub pos_n_m: f64,
    pub pos_e_m: f64,
    pub depth_m: f64,
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    pub cur_n_m_s: f64,
    pub cur_e_m_s: f64,
    /// A GPS fix was fused since the previous row.
    pub gps_used: bool,
    pub true_roll_deg: f64,
    pub true_pitch_deg: f64,
    pub true_yaw_deg: f64,
    pub true_pos_n_m: f64,
    pub true_pos_e_m: f64,
    pub true_depth_m: f64,
    pub true_cur_n_m_s: f64,
    pub true_cur_e_m_s: f64,
    /// The last compass or magnetometer heading, corrected (true), degrees in [0, 360): the raw
    /// heading beside the filtered `yaw_deg`; empty before the first.
    pub compass_deg: Option<f64>,
    /// The logged fix of a replay, on the first row after it.
    pub gps_lat_deg: Option<f64>,
    pub gps_lon_deg: Option<f64>,
    /// Horizontal distance from the estimate at the logged fix's time (before the fix was used)
    /// to the fix, m.
    pub err_m: Option<f64>,
}

impl Row {
    /// The row of an estimate with no truth (NaN) and no logged fix.
    pub fn estimate(s: &NavState, gps_used: bool) -> Row {
        let nan = f64::NAN;
        Row {
            t_s: s.t_s,
            roll_deg: s.roll_rad.to_degrees(),
            pitch_deg: s.pitch_rad.to_degrees(),
            yaw_deg: wrap_2pi(s.yaw_rad).to_degrees(),
            vel_n_m_s: s.vel_ne_m_s.x,
            vel_e_m_s: s.vel_ne_m_s.y,
            pos_n_m: s.pos_ne_m.x,
            pos_e_m: s.pos_ne_m.y,
            depth_m: s.depth_m,
            lat_deg: s.position.map(|p| p.lat_deg),
            lon_deg: s.position.map(|p| p.lon_deg),
            cur_n_m_s: s.current_ne_m_s.x,
            cur_e_m_s: s.current_ne_m_s.y,
            gps_used,
            true_roll_deg: nan,
            true_pitch_deg: nan,
            true_yaw_deg: nan,
            true_pos_n_m: nan,
            true_pos_e_m: nan,
            true_depth_m: nan,
            true_cur_n_m_s: nan,
            true_cur_e_m_s: nan,
            compass_deg: s.compass_heading_rad.map(|h| wrap_2pi(h).to_degrees()),
            gps_lat_deg: None,
            gps_lon_deg: None,
            err_m: None,
        }
    }

    /// Horizontal distance from the estimate to the truth, m.
    pub fn horizontal_error_m(&self) -> f64 {
        (self.pos_n_m - self.true_pos_n_m).hypot(self.pos_e_m - self.true_pos_e_m)
    }
}

/// The CSV header, in column order; a replay adds [`GPS_COLUMNS`].
pub const CSV_HEADER: [&str; 23] = [
    "t_s",
    "roll_deg",
    "pitch_deg",
    "yaw_deg",
    "vel_n_m_s",
    "vel_e_m_s",
    "pos_n_m",
    "pos_e_m",
    "depth_m",
    "lat_deg",
    "lon_deg",
    "cur_n_m_s",
    "cur_e_m_s",
    "gps_used",
    "true_roll_deg",
    "true_pitch_deg",
    "true_yaw_deg",
    "true_pos_n_m",
    "true_pos_e_m",
    "true_depth_m",
    "true_cur_n_m_s",
    "true_cur_e_m_s",
    "compass_deg",
];

/// The columns a replay of a log with GPS adds.
pub const GPS_COLUMNS: [&str; 3] = ["gps_lat_deg", "gps_lon_deg", "err_m"];

/// The result of a run.
#[derive(Debug, Clone)]
pub struct RunOutput {
    pub rows: Vec<Row>,
    /// The parameters the filter ran with.
    pub params: Params,
    /// The filter's final state.
    pub last: NavState,
    pub counters: Counters,
    /// GPS fixes withheld by --gps-outage.
    pub gps_withheld: u64,
}

impl RunOutput {
    /// Root mean square of the horizontal error over rows with `t_s >= from_s`, m.
    pub fn horizontal_rms_m(&self, from_s: f64) -> f64 {
        let e: Vec<f64> = self
            .rows
            .iter()
            .filter(|r| r.t_s >= from_s)
            .map(|r| r.horizontal_error_m().powi(2))
            .collect();
        (e.iter().sum::<f64>() / e.len().max(1) as f64).sqrt()
    }
}

/// Parameters for a scenario: registry defaults, then the experiment's own values, then its
/// compass table when its compass was calibrated, then the user's.
fn compose_params(
    scenario_params: &[(&'static str, f64)],
    table: Option<[f64; crate::params::DEVIATION_ENTRIES]>,
    sets: &[(String, f64)],
) -> Result<Params, ParamError> {
    let mut p = Params::default();
    for (name, value) in scenario_params {
        p.set(name, *value)?;
    }
    if let Some(t) = table {
        for (i, v) in t.iter().enumerate() {
            p.set(deviation_name(i), *v)?;
        }
    }
    for (name, value) in sets {
        p.set(name, *value)?;
    }
    Ok(p)
}

/// A scenario ready to run: its simulation, the parameters it runs with, the filter's
/// configuration. Shared by [`run`] and `sans run`.
pub struct Prepared {
    pub sim: Simulation,
    pub params: Params,
    /// The configuration beyond the parameters (the origin when it is given, the date).
    pub filter_config: FilterConfig,
    pub duration_s: f64,
}

impl Prepared {
    /// The filter configuration for (possibly changed) parameters, keeping what is not a
    /// parameter.
    pub fn config_for(&self, params: &Params) -> FilterConfig {
        self.filter_config.with_params(params)
    }

    /// The pipeline for this simulation with `params`: no decoders (the simulation hands over
    /// measurements), the request's GPS outages and withheld sensors.
    pub fn runner(&self, params: &Params, req: &RunRequest) -> Runner {
        let mut r = Runner::new(
            params.clone(),
            self.filter_config.clone(),
            Vec::new(),
            req.gps_outages.clone(),
        );
        r.withhold_sensors(&req.withheld_sensors);
        // A simulation's fixes are its own; only a replay's are scored afterwards.
        r.forget_fixes();
        r
    }
}

/// Builds the simulation and the parameters of a request.
pub fn prepare(req: &RunRequest) -> Result<Prepared, RunError> {
    req.validate()?;
    let spec = find_scenario(&req.scenario).expect("validated").build();
    let duration_s = req.duration_s.unwrap_or(spec.default_duration_s);
    let origin_given = spec.origin_given;
    let calibrated = spec.calibrated_compass;
    let scenario_params = spec.params.clone();
    let mut sim = Simulation::new(spec, req.seed);
    let table = calibrated.then(|| sim.sensors().calibrated_deviation_table_deg());
    let params = compose_params(&scenario_params, table, &req.sets)?;
    let gps_interval_s = params.get("SIM_GPS_INT");
    if gps_interval_s > 0.0 {
        sim.sensors_mut().set_gps_interval_s(gps_interval_s);
    }
    sim.set_gps_latency_s(params.get("SIM_GPS_LAT"));
    let mut cfg = FilterConfig::from_params(&params);
    if origin_given {
        cfg.origin = Some(sim.start());
    }
    cfg.utc_at_t0_s = Some(sim.utc_at_t0_s());
    Ok(Prepared {
        sim,
        params,
        filter_config: cfg,
        duration_s,
    })
}

/// Runs a scenario through the filter its parameters choose (SANS_FILTER), keeping every row.
pub fn run(req: &RunRequest) -> Result<RunOutput, RunError> {
    let mut rows = Vec::new();
    let mut out = run_each(req, |row| {
        rows.push(row);
        true
    })?;
    out.rows = rows;
    Ok(out)
}

/// [`run`], handing each row to `each` as it is made instead of keeping them, so that a long
/// simulation needs no memory for its rows; `each` returns false to stop the run there. The
/// output's `rows` is empty.
pub fn run_each(
    req: &RunRequest,
    mut each: impl FnMut(Row) -> bool,
) -> Result<RunOutput, RunError> {
    let prepared = prepare(req)?;
    let params = prepared.params.clone();
    let mut runner = prepared.runner(&params, req);
    let mut source = SimSource::new(prepared, Some(req.duration_s));
    'run: while source.step(&mut runner).is_some() {
        for row in runner.take_rows() {
            if !each(row) {
                break 'run;
            }
        }
    }
    let done = runner.finish();
    Ok(RunOutput {
        rows: Vec::new(),
        params,
        counters: done.last.counters,
        last: done.last,
        gps_withheld: done.gps_withheld,
    })
}

/// The simulation as an input source: one step of it at a time, its measurements handed to a
/// [`Runner`] (the pipeline every source shares), as fast as the caller asks. `sans sim`, the
/// tests and compare step it unpaced; `sans run --sim` steps it up to the wall clock × speedup.
pub struct SimSource {
    sim: Simulation,
    /// Steps taken.
    steps: u64,
    /// Steps the run lasts (its duration over the step); `None`: until stopped.
    last_step: Option<u64>,
    /// Simulated time reached, s: the sum of the steps (as `sans run` has always paced it).
    t_s: f64,
    buf: Vec<Measurement>,
    truth: Option<Truth>,
}

impl SimSource {
    /// `duration_s`: `Some(None)` the scenario's own length (`prepared.duration_s`),
    /// `Some(Some(s))` that many simulated seconds, `None` until stopped.
    pub fn new(prepared: Prepared, duration_s: Option<Option<f64>>) -> SimSource {
        let dt_s = prepared.sim.dt_s();
        let last_step =
            duration_s.map(|d| (d.unwrap_or(prepared.duration_s) / dt_s).round() as u64);
        SimSource {
            sim: prepared.sim,
            steps: 0,
            last_step,
            t_s: 0.0,
            buf: Vec::with_capacity(8),
            truth: None,
        }
    }

    /// One step, its measurements given to `runner`; the measurements, or `None` when the
    /// duration is over.
    pub fn step(&mut self, runner: &mut Runner) -> Option<&[Measurement]> {
        self.advance()?;
        let truth = self.truth.as_ref().expect("advance set it");
        runner.sim_step(truth, &self.sim, &self.buf);
        Some(&self.buf)
    }

    /// One step without a filter (a recording, a first pass, compare's several runners): the
    /// truth, the measurements and the simulation, or `None` when the duration is over.
    pub fn step_alone(&mut self) -> Option<(&Truth, &[Measurement], &Simulation)> {
        self.advance()?;
        Some((
            self.truth.as_ref().expect("advance set it"),
            &self.buf,
            &self.sim,
        ))
    }

    fn advance(&mut self) -> Option<()> {
        if self.last_step.is_some_and(|last| self.steps >= last) {
            return None;
        }
        self.buf.clear();
        self.truth = Some(self.sim.step(&mut self.buf));
        self.steps += 1;
        self.t_s += self.sim.dt_s();
        Some(())
    }

    /// Steps until the simulated time reaches `target_s`, at most `max_steps` of them (a paced
    /// run's catch-up is bounded, so that a stalled machine never makes the unit unresponsive);
    /// `each` sees every step's measurements. Returns the steps taken.
    pub fn step_until(
        &mut self,
        target_s: f64,
        max_steps: usize,
        runner: &mut Runner,
        mut each: impl FnMut(&[Measurement]),
    ) -> usize {
        let mut steps = 0;
        while self.t_s < target_s && steps < max_steps {
            let Some(ms) = self.step(runner) else { break };
            each(ms);
            steps += 1;
        }
        steps
    }

    /// Simulated seconds so far.
    pub fn t_s(&self) -> f64 {
        self.t_s
    }

    /// The duration is over.
    pub fn finished(&self) -> bool {
        self.last_step.is_some_and(|last| self.steps >= last)
    }

    pub fn sim(&self) -> &Simulation {
        &self.sim
    }
}

/// The row of a state with the truth beside it, in the filter's own frame (`frame`: the
/// filter's origin's, when it has one), so that every error is absolute.
pub fn make_row(
    s: &NavState,
    truth: &Truth,
    sim: &Simulation,
    frame: Option<&LocalFrame>,
    gps_used: bool,
) -> Row {
    let v = &truth.vehicle;
    // The truth in the filter's frame, so that an error is absolute. Before the filter has an
    // origin it navigates from where it started, which is the simulator's own origin.
    let true_ned = match frame {
        Some(f) if f.origin != sim.start() => {
            f.to_ned(
                &sim.frame()
                    .to_geo([v.pos_ned_m.x, v.pos_ned_m.y, v.pos_ned_m.z]),
            )
        }
        _ => [v.pos_ned_m.x, v.pos_ned_m.y, v.pos_ned_m.z],
    };
    Row {
        true_roll_deg: v.euler_rad.x.to_degrees(),
        true_pitch_deg: v.euler_rad.y.to_degrees(),
        true_yaw_deg: wrap_2pi(v.euler_rad.z).to_degrees(),
        true_pos_n_m: true_ned[0],
        true_pos_e_m: true_ned[1],
        true_depth_m: v.pos_ned_m.z,
        true_cur_n_m_s: truth.current_ne_m_s.x,
        true_cur_e_m_s: truth.current_ne_m_s.y,
        ..Row::estimate(s, gps_used)
    }
}

/// Writes rows as CSV with [`CSV_HEADER`], and [`GPS_COLUMNS`] when `gps_columns`; latitude and
/// longitude are empty before the filter has an origin, the truth when there is none.
/// Resolution: 1 mm, 0.1 mm/s, 0.0001°, 1e-8° of latitude and longitude.
pub fn write_csv<W: Write>(rows: &[Row], gps_columns: bool, out: W) -> std::io::Result<()> {
    let mut w = CsvRows::new(out, gps_columns)?;
    w.write(rows)?;
    w.flush()
}

/// The CSV of [`write_csv`], written as the rows come (a long `sans run --out`).
pub struct CsvRows<W: Write> {
    w: csv::Writer<W>,
    gps_columns: bool,
    ryu: ryu::Buffer,
}

impl<W: Write> CsvRows<W> {
    /// Starts the file: its header.
    pub fn new(out: W, gps_columns: bool) -> std::io::Result<Self> {
        let mut w = csv::Writer::from_writer(out);
        if gps_columns {
            w.write_record(CSV_HEADER.iter().chain(GPS_COLUMNS.iter()))?;
        } else {
            w.write_record(CSV_HEADER)?;
        }
        Ok(CsvRows {
            w,
            gps_columns,
            ryu: ryu::Buffer::new(),
        })
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.w.flush()
    }

    pub fn write(&mut self, rows: &[Row]) -> std::io::Result<()> {
        let CsvRows {
            w,
            gps_columns,
            ryu,
        } = self;
        // Rounded to the resolution, then printed shortest-exact by ryu: a tenth of the time
        // of format!("{:.3}"), which was a third of a whole `sans sim` run.
        let mut put = |w: &mut csv::Writer<W>, x: Option<f64>, decimals: i32| match x {
            None => w.write_field(""),
            Some(x) if !x.is_finite() => w.write_field(""),
            Some(x) => {
                let scale = 10f64.powi(decimals);
                let v = (x * scale).round() / scale + 0.0; // + 0.0 turns −0 into 0
                w.write_field(ryu.format(v).trim_end_matches(".0"))
            }
        };
        for r in rows {
            let (mm, deg, m_s, ll) = (3, 4, 4, 8);
            for (v, d) in [
                (r.t_s, mm),
                (r.roll_deg, deg),
                (r.pitch_deg, deg),
                (r.yaw_deg, deg),
                (r.vel_n_m_s, m_s),
                (r.vel_e_m_s, m_s),
                (r.pos_n_m, mm),
                (r.pos_e_m, mm),
                (r.depth_m, mm),
            ] {
                put(w, Some(v), d)?;
            }
            put(w, r.lat_deg, ll)?;
            put(w, r.lon_deg, ll)?;
            put(w, Some(r.cur_n_m_s), m_s)?;
            put(w, Some(r.cur_e_m_s), m_s)?;
            w.write_field(if r.gps_used { "1" } else { "0" })?;
            for (v, d) in [
                (r.true_roll_deg, deg),
                (r.true_pitch_deg, deg),
                (r.true_yaw_deg, deg),
                (r.true_pos_n_m, mm),
                (r.true_pos_e_m, mm),
                (r.true_depth_m, mm),
                (r.true_cur_n_m_s, m_s),
                (r.true_cur_e_m_s, m_s),
            ] {
                put(w, Some(v), d)?;
            }
            put(w, r.compass_deg, deg)?;
            if *gps_columns {
                put(w, r.gps_lat_deg, ll)?;
                put(w, r.gps_lon_deg, ll)?;
                put(w, r.err_m, mm)?;
            }
            w.write_record(None::<&[u8]>)?;
        }
        Ok(())
    }
}
