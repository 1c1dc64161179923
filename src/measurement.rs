//! Timestamped measurements in SI units: the only input the estimator knows.
//!
//! Frames: body FRD (x forward, y right, z down); navigation NED. Angles in radians. Times are
//! seconds of a monotonic clock chosen by whoever feeds the estimator (the simulator's time, the
//! arrival clock of `sans run`, a log's own time); the estimator only ever takes differences.

use nalgebra::Vector3;

/// One measurement and the time it was taken.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// Time of validity, seconds of the feeder's monotonic clock.
    pub t_s: f64,
    pub sample: Sample,
}

/// What was measured.
#[derive(Debug, Clone, PartialEq)]
pub enum Sample {
    Imu(ImuSample),
    Compass(CompassSample),
    Magnetometer(MagnetometerSample),
    WaterSpeed(WaterSpeedSample),
    Depth(DepthSample),
    Gps(GpsFix),
}

impl Sample {
    /// The sensor that produced the sample, for counters and health.
    pub fn sensor(&self) -> Sensor {
        match self {
            Sample::Imu(_) => Sensor::Imu,
            Sample::Compass(_) | Sample::Magnetometer(_) => Sensor::Compass,
            Sample::WaterSpeed(_) => Sensor::WaterSpeed,
            Sample::Depth(_) => Sensor::Depth,
            Sample::Gps(_) => Sensor::Gps,
        }
    }
}

/// The sensors the estimator knows, as indices into per-sensor counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Sensor {
    Imu = 0,
    Compass = 1,
    WaterSpeed = 2,
    Depth = 3,
    Gps = 4,
}

impl Sensor {
    pub const ALL: [Sensor; 5] = [
        Sensor::Imu,
        Sensor::Compass,
        Sensor::WaterSpeed,
        Sensor::Depth,
        Sensor::Gps,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Sensor::Imu => "imu",
            Sensor::Compass => "compass",
            Sensor::WaterSpeed => "water_speed",
            Sensor::Depth => "depth",
            Sensor::Gps => "gps",
        }
    }
}

/// A strapdown IMU sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Angular rate (p, q, r), rad/s, body FRD, right-handed (positive r turns the nose right).
    pub gyro_rad_s: Vector3<f64>,
    /// Specific force f = a − g, m/s², body FRD. Level and at rest it reads (0, 0, −9.81).
    pub accel_m_s2: Vector3<f64>,
}

/// A heading reading: a tilt-compensated compass such as the TCM2, or a heading sentence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompassSample {
    /// Heading as read, rad, clockwise from the north that `north` names.
    pub heading_rad: f64,
    pub north: HeadingNorth,
    /// The magnetic variation the instrument reports (NMEA HDG, RMC), rad, east positive; used
    /// instead of the filter's own declination for this reading.
    pub variation_rad: Option<f64>,
    /// The compass's own pitch (nose up positive), rad, when it reports one.
    pub pitch_rad: Option<f64>,
    /// The compass's own roll (right side down positive), rad, when it reports one.
    pub roll_rad: Option<f64>,
}

impl CompassSample {
    /// A compass's own reading, with no attitude and no variation.
    pub fn compass(heading_rad: f64) -> Self {
        CompassSample {
            heading_rad,
            north: HeadingNorth::Compass,
            variation_rad: None,
            pitch_rad: None,
            roll_rad: None,
        }
    }
}

/// What a heading is measured from, which says what corrections it still needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeadingNorth {
    /// The compass's own reading: the deviation table applies, then the declination.
    Compass,
    /// Magnetic north, already corrected for deviation: only the declination applies.
    Magnetic,
    /// True north: used as it is.
    True,
}

/// A raw 3-axis magnetometer, calibrated (hard and soft iron removed) and turned to body axes.
/// The filter levels it with its own roll and pitch to get a heading, then treats that heading
/// as a compass reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagnetometerSample {
    /// Magnetic field, body FRD, any unit (only the direction is used).
    pub field_body: Vector3<f64>,
}

/// Speed through the water along body x, m/s (a paddle wheel, or a constant typed in).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WaterSpeedSample {
    pub speed_m_s: f64,
}

/// Depth below the surface, m, positive down (a pressure sensor).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthSample {
    pub depth_m: f64,
}

/// GPS fix quality, as in NMEA GGA and MAVLink GPS_FIX_TYPE.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum FixType {
    NoFix,
    Fix2d,
    Fix3d,
    Dgps,
    RtkFloat,
    RtkFixed,
}

/// One GPS (or DGPS) fix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsFix {
    /// WGS-84 latitude, degrees, north positive.
    pub lat_deg: f64,
    /// WGS-84 longitude, degrees, east positive.
    pub lon_deg: f64,
    /// Height, m (above the ellipsoid or mean sea level as the receiver reports).
    pub alt_m: f64,
    pub fix: FixType,
    /// Horizontal dilution of precision; `None` when the receiver does not say (NMEA RMC, GLL).
    pub hdop: Option<f64>,
    /// Satellites used; `None` when the receiver does not say.
    pub satellites: Option<u8>,
    /// Course over ground, rad, clockwise from true north.
    pub cog_rad: Option<f64>,
    /// Speed over ground, m/s.
    pub sog_m_s: Option<f64>,
    /// UTC time of the fix, seconds since 1970-01-01 (gives the date for the magnetic model).
    pub utc_unix_s: Option<f64>,
}
