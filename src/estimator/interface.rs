//! The bookkeeping both estimators keep under their maths, written once (as PX4's EKF2 keeps
//! its `EstimatorInterface` under the filter): the time the state is valid at, the readings
//! held from their last sample, the local frame and its first-fix origin, the magnetic
//! declination, the calibration at rest, the record of GPS fixes used, the innovations
//! reported, the counters, and from them which sensors are live and the shared part of the
//! [`NavState`]. The admission of a measurement (its time, its values) and the re-basing of the
//! time base after a clock jump are done here, and counted here. PURE, like the filters.
//!
//! What a filter keeps of its own (its state and covariance, gates and their clocks, detectors
//! whose use is maths) it keeps beside this, and it supplies the maths-specific part of the
//! solution as a [`Solution`].

use super::common::{
    validate, Admission, Alignment, Clock, MagneticDeclination, StuckLog, COMPASS_TIMEOUT_S,
    DEPTH_TIMEOUT_S, GPS_LIVE_S, IMU_HOLD_S, SPEED_TIMEOUT_S,
};
use super::geo::{GeoPoint, LocalFrame};
use super::{Counters, FilterConfig, FilterKind, NavState, Rejection, Uncertainty};
use crate::measurement::{GpsFix, ImuSample, Measurement, Sensor};
use nalgebra::{UnitQuaternion, Vector2, Vector3};

/// A sample held (zero-order) from the time it was taken, s of the measurement clock.
#[derive(Debug, Clone, Copy)]
pub struct Held<T> {
    pub t_s: f64,
    pub value: T,
}

/// The outcome of [`Bookkeeping::admit`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Admitted {
    /// The input clock jumped back for good and the shared time base was moved onto the new
    /// one; the filter forgets what it holds of its own on the old clock. Set even when the
    /// measurement is then rejected for its values.
    pub rebased: bool,
    /// [`Admission::Now`] or [`Admission::LateGps`]; `None` when the measurement was rejected
    /// (and counted).
    pub admission: Option<Admission>,
}

/// The maths-specific part of a solution, which each filter supplies to
/// [`Bookkeeping::nav_state`]; units and frames as [`NavState`]'s fields of the same names.
#[derive(Debug, Clone, Copy)]
pub struct Solution {
    pub estimator: FilterKind,
    /// Body FRD to NED.
    pub attitude: UnitQuaternion<f64>,
    /// Roll (−π, π], pitch [−π/2, π/2], yaw [0, 2π), rad.
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    pub uncertainty: Option<Uncertainty>,
    /// Ground velocity, north and east, m/s.
    pub vel_ne_m_s: Vector2<f64>,
    /// North and east of the origin, m; depth, m, down.
    pub pos_ne_m: Vector2<f64>,
    pub depth_m: f64,
    pub current_ne_m_s: Vector2<f64>,
    pub speed_scale: f64,
    /// Gyro biases, rad/s, body FRD: also what the held IMU rates are reported less.
    pub gyro_bias_rad_s: Vector3<f64>,
    pub mag_hard_iron_body: Vector3<f64>,
}

/// See the module documentation. `H` is what a filter holds of the last heading (the
/// complementary filter its corrected reading, the Kalman filter nothing but its time).
#[derive(Debug, Clone)]
pub struct Bookkeeping<H> {
    /// The time the state is valid at, s; `None` before the first measurement.
    pub t_s: Option<f64>,
    pub imu: Option<Held<ImuSample>>,
    /// The last heading taken (compass, or magnetometer levelled or fused).
    pub compass: Option<Held<H>>,
    /// The water speed dead-reckoned on, m/s: the last reading, or the held one of a stuck log.
    pub speed: Option<Held<f64>>,
    pub log: StuckLog,
    /// Time of the last depth, s (the value is the filter's state).
    pub depth_t_s: Option<f64>,
    pub align: Alignment,
    /// The NED frame; `None` until an origin is known (configured, or the first valid fix).
    pub frame: Option<LocalFrame>,
    pub decl: MagneticDeclination,
    /// Time (s) and position (north and east of the origin, m) of the last fix used.
    pub last_fix: Option<(f64, Vector2<f64>)>,
    pub gps_fixes_used: u64,
    /// The innovations reported in [`NavState`] (see its fields of the same names).
    pub compass_innovation_rad: f64,
    pub compass_heading_rad: Option<f64>,
    pub water_speed_innovation_m_s: f64,
    pub gps_innovation_ne_m: Vector2<f64>,
    pub counters: Counters,
}

impl<H: Copy> Bookkeeping<H> {
    /// Before any measurement: the configured origin, if any, and the configured declination.
    pub fn new(cfg: &FilterConfig) -> Self {
        Bookkeeping {
            t_s: None,
            imu: None,
            compass: None,
            speed: None,
            log: StuckLog::default(),
            depth_t_s: None,
            align: Alignment::default(),
            frame: cfg.origin.map(LocalFrame::new),
            decl: MagneticDeclination::new(cfg),
            last_fix: None,
            gps_fixes_used: 0,
            compass_innovation_rad: 0.0,
            compass_heading_rad: None,
            water_speed_innovation_m_s: 0.0,
            gps_innovation_ne_m: Vector2::zeros(),
            counters: Counters::default(),
        }
    }

    /// Carrying on from another estimator's solution (a switch of SANS_FILTER): its time,
    /// calibration state, origin, declination (when found automatically), last fix and
    /// counters. Held readings start afresh: the next of each sensor arrives soon.
    pub fn from_state(cfg: &FilterConfig, s: &NavState) -> Self {
        let mut b = Bookkeeping::new(cfg);
        b.t_s = Some(s.t_s);
        b.align.done = s.aligned;
        b.frame = s.origin.map(LocalFrame::new).or(b.frame);
        if matches!(cfg.declination, super::Declination::Auto { .. }) {
            b.decl.rad = s.declination_rad;
        }
        b.last_fix = s.last_gps_t_s.map(|t| (t, s.pos_ne_m));
        b.gps_fixes_used = s.gps_fixes_used;
        b.counters = s.counters;
        b
    }

    /// A new configuration: an origin configured now applies if none is known yet; the
    /// declination follows the new settings.
    pub fn configure(&mut self, cfg: &FilterConfig) {
        if self.frame.is_none() {
            self.frame = cfg.origin.map(LocalFrame::new);
        }
        self.decl.configure(cfg);
    }

    /// Starts a new calibration at rest.
    pub fn begin_calibration(&mut self) {
        self.align = Alignment::default();
    }

    /// The checks every measurement passes before a filter's maths sees it: its time against
    /// the state's and the sensor's last (re-basing the time base when the clock jumped back
    /// for good), then its values ([`validate`]). A rejection is counted here.
    #[inline]
    pub fn admit(&mut self, clock: &mut Clock, cfg: &FilterConfig, m: &Measurement) -> Admitted {
        let sensor = m.sample.sensor();
        let mut out = Admitted {
            rebased: false,
            admission: None,
        };
        let admission = match clock.admit(self.t_s, m) {
            Admission::Reject(why) => {
                self.reject(sensor, why);
                return out;
            }
            Admission::Rebase => {
                self.rebase_time(m.t_s);
                clock.rebased();
                out.rebased = true;
                Admission::Now
            }
            a => a,
        };
        if let Err(why) = validate(cfg, &m.sample) {
            self.reject(sensor, why);
            return out;
        }
        clock.passed();
        out.admission = Some(admission);
        out
    }

    /// Moves the time base to `t_s` after the input clock jumped back for good. Held readings are dropped (their times are on the old clock); the last fix
    /// and a calibration under way keep their age.
    fn rebase_time(&mut self, t_s: f64) {
        let shift = t_s - self.t_s.unwrap_or(t_s);
        self.t_s = Some(t_s);
        self.imu = None;
        self.compass = None;
        self.speed = None;
        self.log = StuckLog::default();
        self.depth_t_s = None;
        if let Some((t, _)) = self.last_fix.as_mut() {
            *t += shift;
        }
        if let Some(start) = self.align.start_t_s.as_mut() {
            *start += shift;
        }
        self.counters.time_rebases += 1;
    }

    /// Counts a measurement of `sensor` not used, and why.
    #[inline]
    pub fn reject(&mut self, sensor: Sensor, why: Rejection) {
        self.counters.sensors[sensor as usize].rejected += 1;
        self.counters.reasons[why as usize] += 1;
    }

    /// Counts a measurement of `sensor` used.
    #[inline]
    pub fn accept(&mut self, sensor: Sensor) {
        self.counters.sensors[sensor as usize].accepted += 1;
    }

    /// Counts a reset of the state to a measurement it had rejected for too long.
    pub fn count_reset(&mut self) {
        self.counters.resets += 1;
    }

    /// Whether `sensor` has delivered recently (a stuck log's speed is not live).
    #[inline]
    pub fn live(&self, sensor: Sensor) -> bool {
        let Some(t) = self.t_s else { return false };
        let age = |h: Option<f64>, limit: f64| h.is_some_and(|ht| t - ht <= limit);
        match sensor {
            Sensor::Imu => age(self.imu.map(|h| h.t_s), IMU_HOLD_S * 2.0),
            Sensor::Compass => age(self.compass.map(|h| h.t_s), COMPASS_TIMEOUT_S),
            Sensor::WaterSpeed => {
                age(self.speed.map(|h| h.t_s), SPEED_TIMEOUT_S) && !self.log.stuck()
            }
            Sensor::Depth => age(self.depth_t_s, DEPTH_TIMEOUT_S),
            Sensor::Gps => age(self.last_fix.map(|f| f.0), GPS_LIVE_S),
        }
    }

    /// A GPS fix taken at `t_s` in the local frame: north and east of the origin, m. `None`
    /// when no origin was known: the fix becomes the origin (position 0, counted as used, the
    /// declination taken there), and the filter sets its own position to it.
    pub fn fix_ne_m(&mut self, cfg: &FilterConfig, t_s: f64, fix: &GpsFix) -> Option<Vector2<f64>> {
        let (p, utc) = fix_point(cfg, t_s, fix);
        let Some(frame) = self.frame else {
            self.frame = Some(LocalFrame::new(p));
            if let Some(u) = utc {
                self.decl.update(cfg, p, u);
            }
            self.fix_used(t_s, Vector2::zeros());
            return None;
        };
        let ned = frame.to_ned(&p);
        Some(Vector2::new(ned[0], ned[1]))
    }

    /// Records a fix at `t_s`, `z_ne_m` north and east of the origin (m), as used.
    pub fn fix_used(&mut self, t_s: f64, z_ne_m: Vector2<f64>) {
        self.last_fix = Some((t_s, z_ne_m));
        self.gps_fixes_used += 1;
    }

    /// [`Self::fix_used`] for a fix fused into the state, whose place and date also update the
    /// declination.
    pub fn fix_fused(&mut self, cfg: &FilterConfig, t_s: f64, fix: &GpsFix, z_ne_m: Vector2<f64>) {
        self.fix_used(t_s, z_ne_m);
        let (p, utc) = fix_point(cfg, t_s, fix);
        self.decl.on_fix(cfg, p, utc);
    }

    /// The solution: the filter's `s` and what is kept here.
    pub fn nav_state(&self, s: Solution) -> NavState {
        let mut live = [false; 5];
        for sensor in Sensor::ALL {
            live[sensor as usize] = self.live(sensor);
        }
        let pos_ned = [s.pos_ne_m.x, s.pos_ne_m.y, s.depth_m];
        NavState {
            t_s: self.t_s.unwrap_or(0.0),
            roll_rad: s.roll_rad,
            pitch_rad: s.pitch_rad,
            yaw_rad: s.yaw_rad,
            attitude: s.attitude,
            estimator: s.estimator,
            uncertainty: s.uncertainty,
            rates_rad_s: match self.imu {
                Some(h) if live[Sensor::Imu as usize] => h.value.gyro_rad_s - s.gyro_bias_rad_s,
                _ => Vector3::zeros(),
            },
            vel_ne_m_s: s.vel_ne_m_s,
            pos_ne_m: s.pos_ne_m,
            depth_m: s.depth_m,
            origin: self.frame.map(|f| f.origin),
            position: self.frame.map(|f| f.to_geo(pos_ned)),
            current_ne_m_s: s.current_ne_m_s,
            speed_scale: s.speed_scale,
            gyro_bias_rad_s: s.gyro_bias_rad_s,
            mag_hard_iron_body: s.mag_hard_iron_body,
            declination_rad: self.decl.rad,
            aligned: self.align.done,
            gps_fixes_used: self.gps_fixes_used,
            last_gps_t_s: self.last_fix.map(|f| f.0),
            live,
            compass_heading_rad: self.compass_heading_rad,
            compass_innovation_rad: self.compass_innovation_rad,
            water_speed_innovation_m_s: self.water_speed_innovation_m_s,
            speed_log_stuck_m_s: self.log.held(),
            gps_innovation_ne_m: self.gps_innovation_ne_m,
            counters: self.counters,
        }
    }
}

/// A fix's position, and its UTC time (s since 1970): the receiver's, else from the
/// configured date of the measurement clock, else unknown.
fn fix_point(cfg: &FilterConfig, t_s: f64, fix: &GpsFix) -> (GeoPoint, Option<f64>) {
    let p = GeoPoint::new(fix.lat_deg, fix.lon_deg, fix.alt_m);
    let utc = fix.utc_unix_s.or_else(|| cfg.utc_at_t0_s.map(|u| u + t_s));
    (p, utc)
}
