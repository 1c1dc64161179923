//! Replaying what real sensors said: a recording of `sans run` (bit for bit), an NMEA 0183 log,
//! a MAVLink telemetry log (.tlog). Each reader turns its file into [`Event`]s on one clock
//! ([`read_log`] and [`broad::read`] read the file; [`record::Recorder`] writes a recording to
//! any writer); the [`Runner`], PURE (events in, rows out, no I/O and no clock), puts them
//! through the filter and makes the output rows, the logged fixes' errors and the plain dead
//! reckoning they are compared with. A BROAD IMU recording
//! ([`broad`], `--format broad`) has no GPS and is scored by its orientation alone: it goes
//! straight through the filter to one attitude per sample.
//!
//! ```text
//! record / .nmea / .tlog --Event--> Runner (InputDecoder -> filter -> rows, fix errors)
//! ```

pub mod broad;
pub mod nmea_log;
pub mod record;
pub mod tlog;

use crate::estimator::angles::wrap_2pi;
use crate::estimator::geo::LocalFrame;
use crate::estimator::{Estimator, FilterConfig, NavFilter, NavState};
use crate::inputs::nmea::NmeaMounting;
use crate::inputs::{InputDecoder, InputSpec, Tuning};
use crate::measurement::{FixType, HeadingNorth, Measurement, Sample, Sensor};
use crate::offline::{Outage, Row};
use crate::params::{ParamError, Params};
use crate::sim::{Simulation, Truth};
use nalgebra::Vector2;

/// One thing that happened, on the run's clock (s).
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// Bytes an input received.
    Bytes {
        t_s: f64,
        input: usize,
        bytes: Vec<u8>,
        datagram: bool,
    },
    /// A measurement already decoded (a log read by its own reader).
    Measurement(Measurement),
    /// A measurement decoded from an input's bytes ahead of the run ([`predecode`]): taken as
    /// the bytes' measurements are, its row waiting until its instant is complete, so that a
    /// predecoded log gives the rows of the raw one.
    Decoded(Measurement),
    /// A parameter set while running (MAVLink PARAM_SET).
    Param { t_s: f64, name: String, value: f64 },
    /// MAV_CMD_PREFLIGHT_CALIBRATION: a new calibration at rest.
    Calibrate { t_s: f64 },
    /// A filter restart (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN of the unit).
    Restart { t_s: f64 },
}

/// A fix of the log, and how far the estimates were from it when it came.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoggedFix {
    pub t_s: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Withheld from the filter by a GPS outage.
    pub withheld: bool,
    /// The filter's estimate at the fix's time, before it was used, to the fix, m; `None` before
    /// the filter has an origin.
    pub err_m: Option<f64>,
    /// The same for plain dead reckoning (heading and water speed only, no current), m.
    pub plain_err_m: Option<f64>,
}

/// Heading and speed integrated from the last fix: the baseline the filter must beat.
#[derive(Debug, Clone, Copy, Default)]
struct PlainDr {
    pos_ne_m: Option<Vector2<f64>>,
    t_s: f64,
    heading_rad: Option<f64>,
    speed_m_s: Option<f64>,
}

impl PlainDr {
    fn advance(&mut self, t_s: f64) {
        if let (Some(p), Some(h), Some(u)) =
            (self.pos_ne_m.as_mut(), self.heading_rad, self.speed_m_s)
        {
            let dt = t_s - self.t_s;
            if dt > 0.0 {
                *p += Vector2::new(h.cos(), h.sin()) * (u * dt);
            }
        }
        self.t_s = self.t_s.max(t_s);
    }
    /// Where it would be at `t_s`, without moving it.
    fn at(&self, t_s: f64) -> Option<Vector2<f64>> {
        let mut c = *self;
        c.advance(t_s);
        c.pos_ne_m
    }
}

/// What a replay gives.
#[derive(Debug, Clone)]
pub struct ReplayOutput {
    pub rows: Vec<Row>,
    pub fixes: Vec<LoggedFix>,
    pub last: NavState,
    pub gps_withheld: u64,
    /// Per input: (name, stats).
    pub inputs: Vec<(String, crate::inputs::InputStats)>,
}

/// The filter and everything around it that every source shares (a replay, `sans run` on real
/// inputs or on the simulation, `sans sim`, compare, tune): decoders -> filter -> rows, GPS
/// outages, withheld sensors, the truth columns of a simulation. PURE: it is given the bytes
/// or measurements and their times, and reads no file and no clock.
pub struct Runner {
    filter: NavFilter,
    base: FilterConfig,
    pub params: Params,
    pub decoders: Vec<InputDecoder>,
    tuning: Tuning,
    outages: Vec<Outage>,
    out_period_s: f64,
    next_row_s: f64,
    rows: Vec<Row>,
    pending_fix: Option<LoggedFix>,
    fixes: Vec<LoggedFix>,
    frame: Option<LocalFrame>,
    plain: PlainDr,
    gps_withheld: u64,
    fixes_at_last_row: u64,
    scratch: Vec<Measurement>,
    keep_fixes: bool,
    /// Sensors whose every measurement is dropped before the filter (a sensor not fitted).
    withheld_sensors: Vec<Sensor>,
    /// The frame the truth columns of a simulated row are put in: the filter's origin's, kept
    /// until the origin changes.
    truth_frame: Option<LocalFrame>,
    /// The time of the decoded bytes' newest measurements, whose row (when one is due) waits
    /// until every measurement of that instant is in.
    open_instant_s: Option<f64>,
}

impl Runner {
    /// `base` carries what is not a parameter (the UTC time at t = 0, when known).
    pub fn new(
        params: Params,
        base: FilterConfig,
        inputs: Vec<InputSpec>,
        outages: Vec<Outage>,
    ) -> Self {
        Runner {
            filter: NavFilter::new(base.with_params(&params)),
            base,
            tuning: Tuning::from_params(&params),
            out_period_s: 1.0 / params.get("SANS_OUT_HZ"),
            params,
            decoders: inputs.into_iter().map(InputDecoder::new).collect(),
            outages,
            next_row_s: f64::NEG_INFINITY,
            rows: Vec::new(),
            pending_fix: None,
            fixes: Vec::new(),
            frame: None,
            plain: PlainDr::default(),
            gps_withheld: 0,
            fixes_at_last_row: 0,
            scratch: Vec::new(),
            keep_fixes: true,
            withheld_sensors: Vec::new(),
            truth_frame: None,
            open_instant_s: None,
        }
    }

    /// Drops every measurement of these sensors before the filter sees it.
    pub fn withhold_sensors(&mut self, sensors: &[Sensor]) {
        self.withheld_sensors = sensors.to_vec();
    }

    /// Withholds every GPS fix whose time is `t_s` or later, to the end: one more outage, with
    /// no end (compare's dead reckoning from a fix).
    pub fn withhold_gps_from(&mut self, t_s: f64) {
        self.outages.push(Outage {
            start_s: t_s,
            end_s: f64::INFINITY,
        });
    }

    /// A copy of this runner as it is now (its rows not taken yet left to it), to be run on
    /// beside it (compare's dead-reckoning copy, which then gets other outages). `None` when it
    /// has decoders (real inputs, a recording), whose half-read frames are not copied: only a
    /// runner that is handed measurements (a simulation's, [`crate::offline::Prepared::runner`])
    /// forks.
    pub fn fork(&self) -> Option<Runner> {
        if !self.decoders.is_empty() {
            return None;
        }
        // Every field by name (no `..`), so that a new one must be given a copy here.
        Some(Runner {
            filter: self.filter.clone(),
            base: self.base.clone(),
            params: self.params.clone(),
            decoders: Vec::new(),
            tuning: self.tuning,
            outages: self.outages.clone(),
            out_period_s: self.out_period_s,
            next_row_s: self.next_row_s,
            // The rows not taken yet are the original's.
            rows: Vec::new(),
            pending_fix: self.pending_fix,
            fixes: self.fixes.clone(),
            frame: self.frame,
            plain: self.plain,
            gps_withheld: self.gps_withheld,
            fixes_at_last_row: self.fixes_at_last_row,
            scratch: Vec::new(),
            keep_fixes: self.keep_fixes,
            withheld_sensors: self.withheld_sensors.clone(),
            truth_frame: self.truth_frame,
            open_instant_s: self.open_instant_s,
        })
    }

    fn config(&self) -> FilterConfig {
        self.base.with_params(&self.params)
    }

    pub fn state(&self) -> NavState {
        self.filter.state()
    }

    /// Replaces the parameters (all of them: the MAVLink service owns the set).
    pub fn set_params(&mut self, params: Params) {
        self.params = params;
        self.tuning = Tuning::from_params(&self.params);
        self.out_period_s = 1.0 / self.params.get("SANS_OUT_HZ");
        self.filter.set_config(self.config());
    }

    pub fn event(&mut self, e: &Event) -> Result<(), ParamError> {
        match e {
            Event::Bytes {
                t_s,
                input,
                bytes,
                datagram,
            } => {
                self.bytes(*t_s, *input, bytes, *datagram);
            }
            Event::Measurement(m) => self.measurement(m),
            Event::Decoded(m) => self.decoded(m),
            Event::Param { name, value, .. } => {
                let mut p = self.params.clone();
                p.set(name, *value)?;
                self.set_params(p);
            }
            Event::Calibrate { .. } => self.filter.begin_calibration(),
            Event::Restart { .. } => self.filter = NavFilter::new(self.config()),
        }
        Ok(())
    }

    /// Bytes an input received at `t_s`: decoded, and every measurement they complete taken.
    /// Returns those measurements (for the caller's bookkeeping: which sensors spoke).
    pub fn bytes(
        &mut self,
        t_s: f64,
        input: usize,
        bytes: &[u8],
        datagram: bool,
    ) -> &[Measurement] {
        let mut out = std::mem::take(&mut self.scratch);
        out.clear();
        if let Some(d) = self.decoders.get_mut(input) {
            d.feed(t_s, bytes, datagram, &self.tuning, &mut out);
        }
        for m in &out {
            self.decoded(m);
        }
        self.scratch = out;
        &self.scratch
    }

    /// A measurement decoded from an input's bytes. Several inputs speak at one instant (a
    /// recorded simulation's line and NMEA inputs): its row holds all of them, as a simulated
    /// row holds its whole step.
    fn decoded(&mut self, m: &Measurement) {
        self.close_instant_before(m.t_s);
        self.fuse(m);
        self.open_instant_s = Some(self.open_instant_s.map_or(m.t_s, |o| o.max(m.t_s)));
    }

    /// The row of the open instant, if one is due, once the stream has passed it (`t_s` later).
    fn close_instant_before(&mut self, t_s: f64) {
        if let Some(open_s) = self.open_instant_s {
            if t_s > open_s {
                self.close_instant();
            }
        }
    }

    /// The row of the decoded bytes' last instant, if one is due: at the end of a replay, or
    /// when a live run stops.
    pub fn close_instant(&mut self) {
        if let Some(open_s) = self.open_instant_s.take() {
            if self.row_due(open_s) {
                let s = self.filter.state();
                self.maybe_row(&s);
            }
        }
    }

    /// Takes one measurement and makes the row that is due at its time (a replay's rows, one
    /// measurement at a time).
    pub fn measurement(&mut self, m: &Measurement) {
        self.close_instant_before(m.t_s);
        self.fuse(m);
        // The state (positions through WGS-84, live flags) is built only when a row may be due:
        // this runs for every measurement, 100 times a second and more.
        if self.row_due(m.t_s) {
            let s = self.filter.state();
            self.maybe_row(&s);
        }
    }

    /// One step of the simulation: its measurements (all at `truth.t_s`) taken, then the row
    /// due at that time, with the truth beside the estimate. The rule is the replay's (a row
    /// per output period, by time); only the instant is the whole step, not each measurement,
    /// so that a simulated row holds every sensor of its step.
    pub fn sim_step(&mut self, truth: &Truth, sim: &Simulation, measurements: &[Measurement]) {
        for m in measurements {
            self.fuse(m);
        }
        if !self.row_due(truth.t_s) {
            return;
        }
        let periods = (truth.t_s / self.out_period_s + 1e-6).floor();
        self.next_row_s = (periods + 1.0) * self.out_period_s;
        // A simulated row carries the truth instead of the logged fix.
        self.pending_fix = None;
        let s = self.filter.state();
        if self.truth_frame.map(|f| f.origin) != s.origin {
            self.truth_frame = s.origin.map(LocalFrame::new);
        }
        self.rows.push(crate::offline::make_row(
            &s,
            truth,
            sim,
            self.truth_frame.as_ref(),
            s.gps_fixes_used > self.fixes_at_last_row,
        ));
        self.fixes_at_last_row = s.gps_fixes_used;
    }

    /// Takes one measurement, making no row: drops a withheld sensor's, notes a fix's error
    /// before the filter sees it, withholds GPS in an outage (the one place that does), runs
    /// plain dead reckoning beside the filter.
    fn fuse(&mut self, m: &Measurement) {
        if self.withheld_sensors.contains(&m.sample.sensor()) {
            return;
        }
        self.plain.advance(m.t_s);
        match &m.sample {
            // A receiver without a fix (an autopilot's GPS_RAW_INT with no GPS fitted, at 0°,
            // 0°) is no fix to withhold or to score: the filter rejects it, and counts it.
            Sample::Gps(fix) if fix.fix == FixType::NoFix => self.filter.handle(m),
            Sample::Gps(fix) => {
                let withheld = self.outages.iter().any(|o| o.contains(m.t_s));
                let s = self.filter.state();
                let at_fix = self.frame.map(|f| {
                    let ned = f.to_ned(&crate::estimator::geo::GeoPoint::new(
                        fix.lat_deg,
                        fix.lon_deg,
                        0.0,
                    ));
                    Vector2::new(ned[0], ned[1])
                });
                let logged = LoggedFix {
                    t_s: m.t_s,
                    lat_deg: fix.lat_deg,
                    lon_deg: fix.lon_deg,
                    withheld,
                    err_m: at_fix.map(|z| {
                        // The estimate carried to the fix's time with its own velocity.
                        (s.pos_ne_m + s.vel_ne_m_s * (m.t_s - s.t_s).max(0.0) - z).norm()
                    }),
                    plain_err_m: at_fix
                        .zip(self.plain.at(m.t_s))
                        .map(|(z, p)| (p - z).norm()),
                };
                if self.keep_fixes {
                    self.fixes.push(logged);
                }
                self.pending_fix = Some(logged);
                if withheld {
                    self.gps_withheld += 1;
                } else {
                    self.filter.handle(m);
                    if self.frame.is_none() {
                        self.frame = self.filter.state().origin.map(LocalFrame::new);
                    }
                    if let Some(z) = at_fix.or_else(|| self.frame.map(|_| Vector2::zeros())) {
                        self.plain.pos_ne_m = Some(z);
                        self.plain.t_s = m.t_s;
                    }
                }
            }
            Sample::Compass(c) => {
                self.filter.handle(m);
                // Plain dead reckoning only scores the kept fixes; its heading needs the state
                // (built through WGS-84), which a simulation or a live run need not pay for.
                if !self.keep_fixes {
                    return;
                }
                let decl = match (c.north, c.variation_rad) {
                    (HeadingNorth::True, _) => 0.0,
                    (_, Some(v)) => v,
                    (_, None) => self.filter.state().declination_rad,
                };
                self.plain.heading_rad = Some(wrap_2pi(c.heading_rad + decl));
            }
            Sample::WaterSpeed(w) => {
                self.filter.handle(m);
                self.plain.speed_m_s = Some(w.speed_m_s);
            }
            _ => self.filter.handle(m),
        }
    }

    /// A row is due at `t_s`: at or after the next multiple of the period, give or take the
    /// rounding of times that are multiples in decimal (0.3 s, 9.1 s) but not in binary.
    fn row_due(&self, t_s: f64) -> bool {
        t_s >= self.next_row_s - 1e-6 * self.out_period_s
    }

    fn maybe_row(&mut self, s: &NavState) {
        if !self.row_due(s.t_s) {
            return;
        }
        // The next multiple of the period after this time; the 1e-6 keeps a time that is a
        // multiple in decimal (9.1 s at 0.1 s: 90.99999… periods in binary) from giving a row
        // at 9.1 s and another a sample later.
        let periods = (s.t_s / self.out_period_s + 1e-6).floor();
        self.next_row_s = (periods + 1.0) * self.out_period_s;
        let fix = self.pending_fix.take();
        self.rows.push(Row {
            gps_lat_deg: fix.map(|f| f.lat_deg),
            gps_lon_deg: fix.map(|f| f.lon_deg),
            err_m: fix.and_then(|f| f.err_m),
            ..Row::estimate(s, s.gps_fixes_used > self.fixes_at_last_row)
        });
        self.fixes_at_last_row = s.gps_fixes_used;
    }

    /// The rows made so far, taken away (a long run writes them as it goes).
    pub fn take_rows(&mut self) -> Vec<Row> {
        std::mem::take(&mut self.rows)
    }

    /// Stops keeping the logged fixes (a live run or a simulation never reads them back), and
    /// with them the plain dead reckoning that scores them.
    pub fn forget_fixes(&mut self) {
        self.keep_fixes = false;
    }

    pub fn finish(mut self) -> ReplayOutput {
        self.close_instant();
        ReplayOutput {
            last: self.filter.state(),
            rows: self.rows,
            fixes: self.fixes,
            gps_withheld: self.gps_withheld,
            inputs: self
                .decoders
                .iter()
                .map(|d| (d.spec.name.clone(), d.stats))
                .collect(),
        }
    }
}

/// Whether the CSV of a run on these inputs has the GPS columns: when one of them feeds GPS
/// (the same answer live and in the replay of its recording, so the two files are identical).
pub fn gps_columns(inputs: &[InputSpec]) -> bool {
    inputs.iter().any(|i| i.feeds.contains(&Sensor::Gps))
}

/// A log read into events, ready to run.
#[derive(Debug, Clone)]
pub struct Log {
    pub events: Vec<Event>,
    /// The inputs that `Event::Bytes` refer to (a recording's), else empty.
    pub inputs: Vec<InputSpec>,
    /// Parameters the log brings (a recording's), applied before the user's `--set`.
    pub params: Vec<(String, f64)>,
    /// UTC time at t = 0, when the log knows it.
    pub utc_at_t0_s: Option<f64>,
    pub kind: &'static str,
    /// What the reader made of the file, for the user.
    pub summary: String,
}

/// Why a log could not be read. Every message names the file and, where it can, the line.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("cannot read '{path}': {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("'{path}' line {line}: {why}")]
    Line {
        path: String,
        line: usize,
        why: String,
    },
    #[error("'{path}': {why}")]
    Content { path: String, why: String },
}

/// Reads any log `sans replay` knows, by its content: a recording starts with its magic line,
/// an NMEA log with `$` or `!`, anything else is taken as a .tlog.
/// `params` gives the GPS latency and the depth-from-pressure values the decoders apply;
/// `nmea_mounting` the heading offset and speed scale of an NMEA log's instruments.
pub fn read_log(
    path: &std::path::Path,
    params: &Params,
    nmea_mounting: NmeaMounting,
) -> Result<Log, LogError> {
    let shown = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| LogError::Io {
        path: shown.clone(),
        source,
    })?;
    if bytes.starts_with(record::MAGIC.as_bytes()) {
        record::parse(&bytes, &shown)
    } else if bytes.first().is_some_and(|b| *b == b'$' || *b == b'!') {
        nmea_log::parse(&bytes, &shown, params.get("SANS_GPS_LAT"), nmea_mounting)
    } else {
        tlog::parse(&bytes, &shown, &Tuning::from_params(params))
    }
}

/// Runs a log through a runner with `params` and GPS withheld in `outages`.
pub fn replay(log: &Log, params: &Params, outages: &[Outage]) -> Result<ReplayOutput, ParamError> {
    let base = FilterConfig {
        utc_at_t0_s: log.utc_at_t0_s,
        ..FilterConfig::from_params(params)
    };
    let mut r = Runner::new(params.clone(), base, log.inputs.clone(), outages.to_vec());
    for e in &log.events {
        r.event(e)?;
    }
    Ok(r.finish())
}

/// One dead-reckoning window: GPS withheld for its length, the error at the first fix after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub start_s: f64,
    pub end_s: f64,
    /// The filter's error at the first fix after the window, m.
    pub filter_err_m: f64,
    /// Plain dead reckoning's error at the same fix, m.
    pub plain_err_m: f64,
    /// Distance the vehicle covered over ground in the window (fix to fix), m.
    pub distance_m: f64,
}

/// Back-to-back windows of `length_s`, from `first_s` on, each replayed on its own (GPS before
/// and after it is used), so that every window starts from a filter that had GPS.
pub fn dr_windows(
    log: &Log,
    params: &Params,
    first_s: f64,
    length_s: f64,
) -> Result<Vec<Window>, ParamError> {
    let all = replay(log, params, &[])?;
    let last_fix_s = all.fixes.last().map_or(0.0, |f| f.t_s);
    let mut windows = Vec::new();
    let mut start_s = first_s;
    while start_s + length_s < last_fix_s {
        let end_s = start_s + length_s;
        let out = replay(log, params, &[Outage { start_s, end_s }])?;
        let first_after = out.fixes.iter().find(|f| f.t_s >= end_s && !f.withheld);
        let last_before = out.fixes.iter().rev().find(|f| f.t_s < start_s);
        if let (Some(f), Some(b)) = (first_after, last_before) {
            if let (Some(e), Some(p)) = (f.err_m, f.plain_err_m) {
                let frame = LocalFrame::new(crate::estimator::geo::GeoPoint::new(
                    b.lat_deg, b.lon_deg, 0.0,
                ));
                let d = frame.to_ned(&crate::estimator::geo::GeoPoint::new(
                    f.lat_deg, f.lon_deg, 0.0,
                ));
                windows.push(Window {
                    start_s,
                    end_s,
                    filter_err_m: e,
                    plain_err_m: p,
                    distance_m: d[0].hypot(d[1]),
                });
            }
        }
        start_s = end_s;
    }
    Ok(windows)
}

/// The log with every input's bytes decoded into measurements, once: the decoders do not
/// depend on the filter's parameters (only on the tuning's `DECODING_PARAMS`, which `sans tune` does not tune), so
/// every evaluation then runs the filter alone. Parameter events stay in place (the filter
/// takes them) and also change the decoders' values from their time on, as in a replay.
pub fn predecode(log: &Log, params: &Params) -> Log {
    if log.inputs.is_empty() {
        return log.clone();
    }
    let mut decoders: Vec<InputDecoder> =
        log.inputs.iter().cloned().map(InputDecoder::new).collect();
    let mut current = params.clone();
    let mut tuning = Tuning::from_params(&current);
    let mut events = Vec::with_capacity(log.events.len());
    let mut out = Vec::new();
    for e in &log.events {
        match e {
            Event::Bytes {
                t_s,
                input,
                bytes,
                datagram,
            } => {
                out.clear();
                if let Some(d) = decoders.get_mut(*input) {
                    d.feed(*t_s, bytes, *datagram, &tuning, &mut out);
                }
                events.extend(out.drain(..).map(Event::Decoded));
            }
            Event::Param { name, value, .. } => {
                // An invalid set is left for the replay to refuse, as `sans replay` does.
                if current.set(name, *value).is_ok() {
                    tuning = Tuning::from_params(&current);
                }
                events.push(e.clone());
            }
            other => events.push(other.clone()),
        }
    }
    Log {
        events,
        inputs: Vec::new(),
        ..log.clone()
    }
}
