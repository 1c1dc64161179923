//! The estimator: PURE. Measurements in, state out; no I/O, no clock, no async runtime.
//!
//! Time comes only from the measurements' timestamps, so the same inputs give bit-identical
//! outputs and a recording is a test. Failures are data (rejections, resets, counted), never
//! errors that stop anything.

pub mod angles;
pub mod compass;
pub mod complementary;
pub mod geo;

use crate::measurement::{Measurement, Sensor};
use crate::params::Params;
use compass::DeviationTable;
use geo::GeoPoint;
use nalgebra::{Vector2, Vector3};

pub use complementary::ComplementaryFilter;

/// How the magnetic declination is found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Declination {
    /// From the World Magnetic Model at the unit's position and date; `fallback_rad` until both
    /// are known.
    Auto { fallback_rad: f64 },
    /// A fixed value, rad, east positive.
    Fixed(f64),
}

/// The validated configuration of a filter, built from the parameter registry plus what is not a
/// parameter (a surveyed start point, a date).
#[derive(Debug, Clone, PartialEq)]
pub struct FilterConfig {
    /// Tilt reference gain, 1/s.
    pub k1_per_s: f64,
    /// Compass gain, 1/s.
    pub k2_per_s: f64,
    /// Water-speed gain, 1/s.
    pub k3_per_s: f64,
    /// Fraction of a fix's mean velocity error taken into the current.
    pub k4: f64,
    /// Fraction of each fix's along-heading velocity error, relative to the water speed, added
    /// to the water-speed scale (0: the scale stays 1, as in the paper).
    pub k5: f64,
    /// Position reset weight at a fix, (0, 1].
    pub kp: f64,
    /// Gyro bias low-pass time constant, s.
    pub bias_tau_s: f64,
    /// Calibration at rest at start, s.
    pub calibration_s: f64,
    /// Remove the vehicle's own acceleration from the tilt reference.
    pub accel_compensation: bool,
    /// Ignore the tilt reference while | |f| − g | exceeds this, m/s².
    pub accel_gate_m_s2: f64,
    pub declination: Declination,
    /// `None` when the table is disabled.
    pub deviation: Option<DeviationTable>,
    pub gps_hdop_max: f64,
    pub gps_min_satellites: u8,
    /// Speed between fixes above which a fix is a jump, m/s.
    pub gps_max_speed_m_s: f64,
    pub current_max_m_s: f64,
    /// Origin of the NED frame when the run may begin without GPS (a surveyed start point);
    /// `None`: the first valid GPS fix.
    pub origin: Option<GeoPoint>,
    /// UTC time at t = 0 of the measurement clock, s since 1970, when known (for the magnetic
    /// model before any GPS fix has given a date).
    pub utc_at_t0_s: Option<f64>,
}

impl FilterConfig {
    /// The configuration from parameter values (every value already validated by the registry).
    pub fn from_params(p: &Params) -> Self {
        let decl_rad = p.get("SANS_DECL_DEG").to_radians();
        FilterConfig {
            k1_per_s: p.get("SANS_K1"),
            k2_per_s: p.get("SANS_K2"),
            k3_per_s: p.get("SANS_K3"),
            k4: p.get("SANS_K4"),
            k5: p.get("SANS_K5"),
            kp: p.get("SANS_KP"),
            bias_tau_s: p.get("SANS_BIAS_TAU"),
            calibration_s: p.get("SANS_CAL_S"),
            accel_compensation: p.get("SANS_ACC_COMP") != 0.0,
            accel_gate_m_s2: p.get("SANS_ACC_GATE"),
            declination: if p.get("SANS_DECL_AUTO") != 0.0 {
                Declination::Auto {
                    fallback_rad: decl_rad,
                }
            } else {
                Declination::Fixed(decl_rad)
            },
            deviation: (p.get("SANS_DEV_EN") != 0.0)
                .then(|| DeviationTable::from_degrees(&p.deviation_table_deg())),
            gps_hdop_max: p.get("SANS_GPS_HDOP"),
            gps_min_satellites: p.get("SANS_GPS_SATS") as u8,
            gps_max_speed_m_s: p.get("SANS_GPS_VMAX"),
            current_max_m_s: p.get("SANS_CUR_MAX"),
            origin: None,
            utc_at_t0_s: None,
        }
    }
}

impl FilterConfig {
    /// This configuration with new parameter values, keeping what is not a parameter (the
    /// origin, the date).
    pub fn with_params(&self, p: &Params) -> Self {
        FilterConfig {
            origin: self.origin,
            utc_at_t0_s: self.utc_at_t0_s,
            ..FilterConfig::from_params(p)
        }
    }
}

impl Default for FilterConfig {
    fn default() -> Self {
        FilterConfig::from_params(&Params::default())
    }
}

/// Why an input was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Rejection {
    /// A NaN or infinite time or value.
    NotFinite,
    /// Older than the state, or not newer than the last sample of the same sensor.
    Stale,
    /// Outside physical limits (a heading of 720°, a negative speed, 16 g).
    Absurd,
    /// A GPS fix too far from the last one for the time between them.
    Jump,
    /// A GPS fix of too poor a quality (no fix, HDOP, satellites).
    Quality,
}

/// Per-sensor counts of accepted and rejected inputs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SensorCounters {
    pub accepted: u64,
    pub rejected: u64,
}

/// What the filter has counted since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Indexed by [`Sensor`] as usize.
    pub sensors: [SensorCounters; 5],
    /// Rejections by reason, indexed by [`Rejection`] as usize, all sensors together.
    pub reasons: [u64; 5],
    /// The state held a non-finite value and was restored from its last good copy.
    pub state_restores: u64,
    /// The input clock went backwards for good and the filter re-based its time.
    pub time_rebases: u64,
}

impl Counters {
    pub fn of(&self, s: Sensor) -> SensorCounters {
        self.sensors[s as usize]
    }
    pub fn total_rejected(&self) -> u64 {
        self.sensors.iter().map(|c| c.rejected).sum()
    }
}

/// The navigation solution at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct NavState {
    /// Time of validity, s, of the measurement clock.
    pub t_s: f64,
    /// Roll, rad, in (−π, π], right side down positive.
    pub roll_rad: f64,
    /// Pitch, rad, in [−π/2, π/2], nose up positive.
    pub pitch_rad: f64,
    /// Yaw (true heading), rad, in [0, 2π), clockwise from true north.
    pub yaw_rad: f64,
    /// Body rates (p, q, r) from the latest IMU sample less the estimated biases, rad/s, body
    /// FRD; zero without an IMU.
    pub rates_rad_s: Vector3<f64>,
    /// Ground velocity, north and east, m/s.
    pub vel_ne_m_s: Vector2<f64>,
    /// Position from the origin, north and east, m.
    pub pos_ne_m: Vector2<f64>,
    /// Depth, m, positive down (the NED down position).
    pub depth_m: f64,
    /// Origin of the NED frame, when one is known.
    pub origin: Option<GeoPoint>,
    /// The position as WGS-84, when an origin is known.
    pub position: Option<GeoPoint>,
    /// Apparent water current, north and east, m/s (the velocity the water moves the vehicle).
    pub current_ne_m_s: Vector2<f64>,
    /// Learnt factor of the water-speed sensor (true speed = factor · reading); 1 unless
    /// SANS_K5 > 0.
    pub speed_scale: f64,
    /// Estimated gyro biases (p, q, r), rad/s, body FRD.
    pub gyro_bias_rad_s: Vector3<f64>,
    /// Declination in use, rad, east positive.
    pub declination_rad: f64,
    /// The calibration at rest has finished.
    pub aligned: bool,
    /// Number of GPS fixes fused so far.
    pub gps_fixes_used: u64,
    /// Time of the last fused GPS fix, s.
    pub last_gps_t_s: Option<f64>,
    /// Which sensors have delivered recently, indexed by [`Sensor`].
    pub live: [bool; 5],
    /// Last compass innovation (corrected heading − estimate), rad.
    pub compass_innovation_rad: f64,
    /// Last water-speed innovation (measured − estimated speed along x), m/s.
    pub water_speed_innovation_m_s: f64,
    /// Last GPS innovation (fix − predicted position), north and east, m.
    pub gps_innovation_ne_m: Vector2<f64>,
    pub counters: Counters,
}

/// The interface every estimator offers (the complementary filter now, the Kalman filter later).
pub trait Estimator {
    /// Takes one measurement. Bad measurements are rejected and counted, never panicked on.
    fn handle(&mut self, m: &Measurement);
    /// The solution at the time of the newest measurement taken.
    fn state(&self) -> NavState;
    /// Replaces the configuration while running; gains apply from the next measurement on.
    fn set_config(&mut self, cfg: FilterConfig);
    /// Starts a new calibration at rest (MAV_CMD_PREFLIGHT_CALIBRATION): biases and attitude are
    /// taken again over `calibration_s`; position, velocity and current are kept.
    fn begin_calibration(&mut self);
}
