//! The estimator: PURE. Measurements in, state out; no I/O, no clock, no async runtime.
//!
//! Time comes only from the measurements' timestamps, so the same inputs give bit-identical
//! outputs and a recording is a test. Failures are data (rejections, resets, counted), never
//! errors that stop anything.

pub mod angles;
pub mod common;
pub mod compass;
pub mod complementary;
pub mod geo;
pub mod interface;
pub mod kalman;
pub mod logcal;
pub mod select;

use crate::measurement::{Measurement, Sensor};
use crate::params::Params;
use compass::DeviationTable;
use geo::GeoPoint;
use nalgebra::{Matrix2, Matrix3, Matrix6, UnitQuaternion, Vector2, Vector3};

pub use complementary::ComplementaryFilter;
pub use kalman::KalmanFilter;
pub use select::NavFilter;

/// Which estimator runs (SANS_FILTER).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FilterKind {
    /// The paper's constant-gain complementary filter.
    Complementary = 0,
    /// The error-state Kalman filter.
    Kalman = 1,
}

/// The Kalman filter's noise model and gates (SANS_KF_*), SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KalmanConfig {
    /// Innovation gate, standard deviations.
    pub gate_sigma: f64,
    /// A measurement rejected by the gate this long in a row resets the state to it, s.
    pub reset_after_s: f64,
    /// GPS white noise per axis at HDOP 1, m.
    pub gps_sd_m: f64,
    /// Wandering GPS error (Gauss–Markov) 1σ per axis, m, and its time constant, s.
    pub gps_bias_sd_m: f64,
    pub gps_bias_tau_s: f64,
    /// Current (Gauss–Markov) 1σ per axis, m/s, and its time constant, s.
    pub current_sd_m_s: f64,
    pub current_tau_s: f64,
    /// Water-speed noise, m/s.
    pub speed_sd_m_s: f64,
    /// Sideways water velocity (non-holonomic constraint), m/s.
    pub slip_sd_m_s: f64,
    /// Compass heading noise, rad.
    pub heading_sd_rad: f64,
    /// Velocity of a unit with no log and no GPS, taken as 0 ± this, m/s.
    pub still_sd_m_s: f64,
    /// Prior 1σ of the water-speed scale error (0: not estimated).
    pub speed_scale_sd: f64,
    /// At rest (see [`common::RestDetector`]) the mean gyro rate is fused as the biases with
    /// this 1σ per axis, rad/s, every 20 ms.
    pub rest_bias_sd_rad_s: f64,
    /// The magnetometer's hard-iron offset is estimated as three body-axis states.
    pub mag_bias: bool,
    /// Its prior 1σ per axis, and its random walk per √s, as fractions of the Earth's field
    /// strength (the reference of the disturbance check).
    pub mag_bias_sd: f64,
    pub mag_bias_rw_per_sqrt_s: f64,
    /// A disturbed field's excess that stays one vector in body axes while the body turns this
    /// much is a new offset, rad (0: never).
    pub mag_offset_turn_rad: f64,
}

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
    /// The estimator that runs.
    pub kind: FilterKind,
    /// The Kalman filter's noise model.
    pub kalman: KalmanConfig,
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
    /// Complementary filter: a compass heading further than this from the filter's (rad) is
    /// an outlier until such headings have lasted [`complementary::HEADING_GATE_HOLD_S`];
    /// 0 = no gate.
    pub heading_gate_rad: f64,
    /// Both filters: a water speed that drops at its next sample more than this (m/s) below
    /// the last one, and below it plus the accelerometers' speed change since, and then
    /// repeats exactly, is a stuck log ([`common::StuckLog`]); 0 = never judged stuck.
    pub log_jump_m_s: f64,
    /// Both filters: a magnetometer field whose strength differs from the reference by more
    /// than this fraction, or whose dip by more than `mag_dip_tol_rad` (rad), is not fused
    /// ([`common::MagFieldCheck`]); either 0 = no check.
    pub mag_norm_tol: f64,
    pub mag_dip_tol_rad: f64,
    /// A different field consistent with itself for this long while turning (three times as
    /// long otherwise) is the new reference, s; 0 = never.
    pub mag_new_normal_s: f64,
    /// Time constant of the hard-iron offset estimate ([`common::HardIron`]), s; 0 = none.
    pub mag_hard_iron_tau_s: f64,
    /// Rest detection ([`common::RestDetector`]): gyro deviation and rate below
    /// `rest_gyro_rad_s` (rad/s), accelerometer deviation below `rest_accel_m_s2` (m/s²), for
    /// `rest_min_s` (s; 0 = off); at rest the gyro biases are learnt from the mean rate.
    pub rest_gyro_rad_s: f64,
    pub rest_accel_m_s2: f64,
    pub rest_min_s: f64,
    pub declination: Declination,
    /// `None` when the table is disabled.
    pub deviation: Option<DeviationTable>,
    pub gps_hdop_max: f64,
    pub gps_min_satellites: u8,
    /// Speed between fixes above which a fix is a jump, m/s.
    pub gps_max_speed_m_s: f64,
    pub current_max_m_s: f64,
    /// Online calibration of the water-speed log against GPS (SANS_LC_*; the complementary
    /// filter's).
    pub log_cal: logcal::LogCalConfig,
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
            kind: if p.get("SANS_FILTER") == 1.0 {
                FilterKind::Kalman
            } else {
                FilterKind::Complementary
            },
            kalman: KalmanConfig {
                gate_sigma: p.get("SANS_KF_GATE"),
                reset_after_s: p.get("SANS_KF_RESET_S"),
                gps_sd_m: p.get("SANS_KF_GPS_SD"),
                gps_bias_sd_m: p.get("SANS_KF_GPSB_SD"),
                gps_bias_tau_s: p.get("SANS_KF_GPSB_TAU"),
                current_sd_m_s: p.get("SANS_KF_CUR_SD"),
                current_tau_s: p.get("SANS_KF_CUR_TAU"),
                speed_sd_m_s: p.get("SANS_KF_SPD_SD"),
                slip_sd_m_s: p.get("SANS_KF_SLIP_SD"),
                heading_sd_rad: p.get("SANS_KF_HDG_SD").to_radians(),
                still_sd_m_s: p.get("SANS_KF_STILL_SD"),
                speed_scale_sd: p.get("SANS_KF_SCALE_SD"),
                rest_bias_sd_rad_s: p.get("SANS_KF_REST_SD").to_radians(),
                mag_bias: p.get("SANS_KF_MAGB") != 0.0,
                mag_bias_sd: p.get("SANS_KF_MAGB_SD") / 100.0,
                mag_bias_rw_per_sqrt_s: p.get("SANS_KF_MAGB_RW") / 100.0,
                mag_offset_turn_rad: p.get("SANS_KF_MAGB_TRN").to_radians(),
            },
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
            heading_gate_rad: p.get("SANS_HDG_GATE").to_radians(),
            log_jump_m_s: p.get("SANS_LOG_JUMP"),
            mag_norm_tol: p.get("SANS_MAG_NORM") / 100.0,
            mag_dip_tol_rad: p.get("SANS_MAG_DIP").to_radians(),
            mag_new_normal_s: p.get("SANS_MAG_NEW_S"),
            mag_hard_iron_tau_s: p.get("SANS_MAG_HI_TAU"),
            rest_gyro_rad_s: p.get("SANS_REST_GYR").to_radians(),
            rest_accel_m_s2: p.get("SANS_REST_ACC"),
            rest_min_s: p.get("SANS_REST_S"),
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
            log_cal: logcal::LogCalConfig {
                enabled: p.get("SANS_LC_EN") != 0.0,
                scale_sd: p.get("SANS_LC_SCALE_SD"),
                offset_sd_rad: p.get("SANS_LC_HDG_SD").to_radians(),
                current_sd_m_s: p.get("SANS_LC_CUR_SD"),
                scale_rw_per_sqrt_s: p.get("SANS_LC_SCALE_RW"),
                offset_rw_rad_per_sqrt_s: p.get("SANS_LC_HDG_RW").to_radians(),
                current_rw_m_s_per_sqrt_s: p.get("SANS_LC_CUR_RW"),
                gps_sd_m: p.get("SANS_LC_GPS_SD"),
                velocity_sd_m_s: p.get("SANS_LC_VEL_SD"),
            },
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
    /// Further from the prediction than the Kalman filter's innovation gate (a GPS glitch, a
    /// compass or water-speed spike).
    Outlier,
    /// A water speed from a log judged stuck (see [`common::StuckLog`]): the filter
    /// dead-reckons on the last speed it believed instead.
    Stuck,
    /// A magnetometer sample in a disturbed field: its strength or dip differs from the
    /// reference (see [`common::MagFieldCheck`]); the heading coasts on the gyros.
    MagDisturbed,
}

impl Rejection {
    pub const ALL: [Rejection; 8] = [
        Rejection::NotFinite,
        Rejection::Stale,
        Rejection::Absurd,
        Rejection::Jump,
        Rejection::Quality,
        Rejection::Outlier,
        Rejection::Stuck,
        Rejection::MagDisturbed,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Rejection::NotFinite => "not finite",
            Rejection::Stale => "stale",
            Rejection::Absurd => "absurd",
            Rejection::Jump => "jump",
            Rejection::Quality => "quality",
            Rejection::Outlier => "outlier",
            Rejection::Stuck => "stuck",
            Rejection::MagDisturbed => "magnetic disturbance",
        }
    }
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
    pub reasons: [u64; Rejection::ALL.len()],
    /// The state held a non-finite value and was restored from its last good copy.
    pub state_restores: u64,
    /// The input clock went backwards for good and the filter re-based its time.
    pub time_rebases: u64,
    /// The state was reset to a measurement it had rejected for too long (a persistent GPS
    /// offset, a heading that stayed away): the position, or the heading, stepped.
    pub resets: u64,
}

impl Counters {
    pub fn of(&self, s: Sensor) -> SensorCounters {
        self.sensors[s as usize]
    }
    pub fn total_rejected(&self) -> u64 {
        self.sensors.iter().map(|c| c.rejected).sum()
    }
}

/// The Kalman filter's own uncertainty of its solution: covariances (SI units, squared) and
/// innovation test ratios (innovation² / (gate² · innovation variance): 1 is the gate).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Uncertainty {
    /// Covariance of (north, east, down position, m; roll, pitch, yaw, rad), the order of
    /// ODOMETRY's pose_covariance.
    pub pose: Matrix6<f64>,
    /// Covariance of the ground velocity (north, east, down), m²/s².
    pub vel_ned: Matrix3<f64>,
    /// Covariance of the current (north, east), m²/s².
    pub current_ne: Matrix2<f64>,
    /// Covariance of the gyro biases (p, q, r), rad²/s².
    pub gyro_bias: Matrix3<f64>,
    /// Test ratio of the last GPS fix.
    pub gps_ratio: f64,
    /// Test ratio of the last heading (compass or magnetometer).
    pub heading_ratio: f64,
    /// Test ratio of the last water speed.
    pub speed_ratio: f64,
    /// Test ratio of the last depth.
    pub depth_ratio: f64,
}

impl Uncertainty {
    /// 1σ of the horizontal position, m: the square root of the larger eigenvalue of its
    /// covariance (the semi-major axis of the 1σ ellipse).
    pub fn horizontal_sd_m(&self) -> f64 {
        let a = self.pose[(0, 0)];
        let b = self.pose[(0, 1)];
        let d = self.pose[(1, 1)];
        let m = 0.5 * (a + d);
        (m + (0.25 * (a - d) * (a - d) + b * b).sqrt())
            .max(0.0)
            .sqrt()
    }
    /// 1σ of the depth, m.
    pub fn vertical_sd_m(&self) -> f64 {
        self.pose[(2, 2)].max(0.0).sqrt()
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
    /// The same attitude as a unit quaternion turning body FRD into NED
    /// (v_ned = q · v_body · q*), free of the Euler angles' singularity at ±90° pitch.
    pub attitude: UnitQuaternion<f64>,
    /// The estimator that produced this solution.
    pub estimator: FilterKind,
    /// The estimator's own uncertainty; `None` for the complementary filter, which has none.
    pub uncertainty: Option<Uncertainty>,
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
    /// Estimated hard-iron offset of the magnetometer, body FRD, its units (µT on BROAD): the
    /// Kalman filter's states (SANS_KF_MAGB), else the SANS_MAG_HI_TAU low-pass (zero when 0).
    pub mag_hard_iron_body: Vector3<f64>,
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
    /// The last heading the compass or magnetometer gave, corrected for deviation and
    /// declination (true), rad, in [0, 2π): the raw heading beside the filtered `yaw_rad`.
    pub compass_heading_rad: Option<f64>,
    /// Last compass innovation (corrected heading − estimate), rad.
    pub compass_innovation_rad: f64,
    /// Last water-speed innovation (measured − estimated speed along x), m/s.
    pub water_speed_innovation_m_s: f64,
    /// While the water-speed log is judged stuck: (the reading it is stuck on, the speed
    /// dead-reckoned on instead), m/s (see [`common::StuckLog`]).
    pub speed_log_stuck_m_s: Option<(f64, f64)>,
    /// Last GPS innovation (fix − predicted position), north and east, m.
    pub gps_innovation_ne_m: Vector2<f64>,
    pub counters: Counters,
}

impl NavState {
    /// 1σ horizontal position accuracy, m: the Kalman filter's own; for the complementary
    /// filter, which has no covariance, a heuristic that grows from the DGPS figure by 2 % of
    /// the distance a 1.5 m/s vehicle covers without GPS. NaN before any fix.
    pub fn horizontal_sd_m(&self) -> f64 {
        match (&self.uncertainty, self.last_gps_t_s) {
            (Some(u), _) => u.horizontal_sd_m(),
            (None, Some(t)) => 2.0 + 0.03 * (self.t_s - t).max(0.0),
            (None, None) => f64::NAN,
        }
    }
}

/// The interface every estimator offers (the complementary filter, the Kalman filter).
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
