//! The one parameter registry.
//!
//! Every tunable value of the unit is declared here once, with its default, range, unit and
//! description. `sans params`, `--set NAME=VALUE`, the config file, the MAVLink parameter service
//! and the tuning tools all read and write values through [`Params`], so a name, a range or a
//! default can never disagree between two of them.
//!
//! Names are at most 16 characters (the MAVLink `param_id` limit). Values are `f64` here; on
//! MAVLink they travel as REAL32, which is why nothing that needs more than 7 significant digits
//! (a latitude, say) is a parameter: those live in the configuration.

use std::fmt;
use std::sync::LazyLock;

/// The kind of value a parameter holds. Every parameter is a number; some must be whole numbers
/// (flags, counts), which is checked on every set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    /// Any finite value in range.
    Real,
    /// A whole number in range (flags are 0 or 1).
    Integer,
}

/// The declaration of one parameter.
#[derive(Debug, Clone)]
pub struct ParamDef {
    /// At most 16 ASCII characters, upper case.
    pub name: &'static str,
    pub default: f64,
    pub min: f64,
    pub max: f64,
    pub kind: ParamKind,
    /// Unit as printed by `sans params` ("1/s", "deg", "m/s", "" for pure numbers).
    pub unit: &'static str,
    pub description: &'static str,
}

/// Heading step of the compass deviation table, in degrees: the paper swung the compass
/// "taking measurements every 10°".
pub const DEVIATION_STEP_DEG: usize = 10;
/// Number of entries in the deviation table (0°, 10°, ..., 350°).
pub const DEVIATION_ENTRIES: usize = 360 / DEVIATION_STEP_DEG;

const fn p(
    name: &'static str,
    default: f64,
    min: f64,
    max: f64,
    kind: ParamKind,
    unit: &'static str,
    description: &'static str,
) -> ParamDef {
    ParamDef {
        name,
        default,
        min,
        max,
        kind,
        unit,
        description,
    }
}

use ParamKind::{Integer, Real};

const BASE: &[ParamDef] = &[
    p("SANS_FILTER", 0.0, 0.0, 1.0, Integer, "",
      "Estimator: 0 = the paper's complementary filter, 1 = the error-state Kalman filter (switchable while running, without a jump)"),
    p("SANS_K1", 0.1, 0.0, 10.0, Real, "1/s",
      "Gain of the accelerometer tilt reference on roll and pitch (1/K1 is the time constant; paper: 0.1)"),
    p("SANS_K2", 0.1, 0.0, 10.0, Real, "1/s",
      "Gain of the compass on heading (paper: 0.5, lowered to 0.1 = 10 s after the compass work)"),
    p("SANS_K3", 2.0, 0.0, 50.0, Real, "1/s",
      "Gain of the water speed on the inertial velocity (paper: 2.0)"),
    p("SANS_K4", 0.02, 0.0, 1.0, Real, "",
      "Fraction of each GPS fix's mean velocity error (position error / time since the last fix) added to the current estimate (paper: 0.01 to 1.0)"),
    p("SANS_K5", 0.0, 0.0, 0.5, Real, "",
      "Fraction of each GPS fix's along-heading velocity error, relative to the water speed, taken into the water-speed scale (0 = off, the paper's filter; 0.002 learns a log's scale in minutes)"),
    p("SANS_KP", 0.5, 0.01, 1.0, Real, "",
      "Weight of the position reset at a GPS fix (1 = hard reset to the fix; below 1 smooths GPS noise)"),
    p("SANS_BIAS_TAU", 1000.0, 10.0, 100000.0, Real, "s",
      "Time constant of the gyro bias low-pass filter (paper: 1000 s)"),
    p("SANS_CAL_S", 20.0, 0.0, 600.0, Real, "s",
      "Length of the calibration at rest at start: gyro rates averaged into the biases, attitude from the averaged accelerometers and compass (0 = none)"),
    p("SANS_ACC_COMP", 1.0, 0.0, 1.0, Integer, "",
      "1 = remove the vehicle's own acceleration (du/dt along x, u*r along y, -u*q along z) from the accelerometer tilt reference"),
    p("SANS_ACC_GATE", 50.0, 0.1, 50.0, Real, "m/s^2",
      "Complementary filter: the tilt reference is ignored while the specific force magnitude differs from g by more than this (a shock beyond 5 g at the default; the vehicle's own swings, summed linearly, average out over 1/K1)"),
    p("SANS_HDG_GATE", 30.0, 0.0, 180.0, Real, "deg",
      "Complementary filter: a compass heading further than this from the filter's is rejected as an outlier until such headings have lasted 3 s; 0 = off (the paper's filter)"),
    p("SANS_LOG_JUMP", 0.5, 0.0, 10.0, Real, "m/s",
      "A water speed that drops at its next sample this far below the last one, and below it plus the accelerometers' speed change since, and then repeats exactly, is a stuck log: the filter dead-reckons on the last speed it believed until the reading changes; 0 = off"),
    p("SANS_MAG_NORM", 8.0, 0.0, 100.0, Real, "%",
      "Both filters: a magnetometer field whose strength differs from the reference (learnt after the calibration at rest, followed slowly) by more than this is disturbed and not fused; the heading coasts on the gyros (0 = no check)"),
    p("SANS_MAG_DIP", 6.0, 0.0, 90.0, Real, "deg",
      "Both filters: a magnetometer field whose dip differs from the reference by more than this is disturbed and not fused (0 = no check)"),
    p("SANS_MAG_NEW_S", 20.0, 0.0, 3600.0, Real, "s",
      "Both filters: a disturbed field that stays the same this long while the unit turns (three times as long otherwise) is the new reference (0 = never)"),
    p("SANS_MAG_HI_TAU", 0.0, 0.0, 3600.0, Real, "s",
      "Both filters: time constant of the hard-iron estimate, the magnetometer's offset fixed to the body, learnt from the field beyond the reference in body axes (0 = none)"),
    p("SANS_REST_GYR", 2.0, 0.0, 20.0, Real, "deg/s",
      "Both filters: rest detection, each gyro sample within this of its 0.5 s low-pass and that low-pass below it (0 = off)"),
    p("SANS_REST_ACC", 0.5, 0.0, 10.0, Real, "m/s^2",
      "Both filters: rest detection, each accelerometer sample within this of its 0.5 s low-pass"),
    p("SANS_REST_S", 1.5, 0.0, 600.0, Real, "s",
      "Both filters: steady this long is rest, and at rest the gyro biases are learnt from the mean rate (0 = off)"),
    p("SANS_DECL_AUTO", 1.0, 0.0, 1.0, Integer, "",
      "1 = magnetic declination from the World Magnetic Model at the unit's position and date; 0 = SANS_DECL_DEG"),
    p("SANS_DECL_DEG", 0.0, -180.0, 180.0, Real, "deg",
      "Magnetic declination, east positive (used when SANS_DECL_AUTO = 0 or no position and date are known yet)"),
    p("SANS_DEV_EN", 1.0, 0.0, 1.0, Integer, "",
      "1 = apply the compass deviation table SANS_DEV_000 .. SANS_DEV_350"),
    p("SANS_GPS_HDOP", 5.0, 0.5, 99.0, Real, "",
      "GPS fixes with a larger HDOP are rejected"),
    p("SANS_GPS_SATS", 4.0, 0.0, 30.0, Integer, "",
      "GPS fixes with fewer satellites are rejected"),
    p("SANS_GPS_VMAX", 15.0, 0.5, 100.0, Real, "m/s",
      "A fix further from the last accepted one than this speed allows (plus 25 m) is rejected as a jump"),
    p("SANS_CUR_MAX", 5.0, 0.1, 20.0, Real, "m/s",
      "Largest current the filter will estimate; the estimate is clamped to it"),
    p("SANS_LC_EN", 0.0, 0.0, 1.0, Integer, "",
      "Complementary filter: 1 = learn the water-speed log's calibration from GPS while it is there (scale, heading offset and its once-per-turn part, which holds leeway, and the current) and dead-reckon on it, frozen, without GPS; replaces K4 and K5 (0 = the paper's filter)"),
    p("SANS_LC_SCALE_SD", 0.2, 0.01, 0.5, Real, "",
      "Log calibration: 1-sigma prior of the log's scale around 1 (learnt within 0.67..1.5)"),
    p("SANS_LC_HDG_SD", 10.0, 0.1, 20.0, Real, "deg",
      "Log calibration: 1-sigma prior of the heading offset and of each of its once-per-turn terms (bounded to 20 and 12 deg)"),
    p("SANS_LC_CUR_SD", 0.3, 0.01, 5.0, Real, "m/s",
      "Log calibration: 1-sigma prior of the current per axis (bounded by SANS_CUR_MAX)"),
    p("SANS_LC_SCALE_RW", 0.0005, 0.0, 0.05, Real, "1/sqrt(s)",
      "Log calibration: random walk of the log's scale (weeds, a fouled wheel)"),
    p("SANS_LC_HDG_RW", 0.02, 0.0, 2.0, Real, "deg/sqrt(s)",
      "Log calibration: random walk of each heading-offset term (leeway changes with the wind and each tack)"),
    p("SANS_LC_CUR_RW", 0.0005, 0.0, 0.1, Real, "m/s/sqrt(s)",
      "Log calibration: random walk of the current per axis (tide, wind drift, across the area)"),
    p("SANS_LC_GPS_SD", 0.5, 0.05, 50.0, Real, "m",
      "Log calibration: 1-sigma white error of a GPS position per axis"),
    p("SANS_LC_VEL_SD", 0.3, 0.01, 5.0, Real, "m/s",
      "Log calibration: 1-sigma of the ground velocity the model does not explain (turns, waves, heading lag) per axis"),
    p("SANS_KF_GATE", 5.0, 2.0, 100.0, Real, "sigma",
      "Kalman: innovation gate; a measurement further than this many standard deviations from the prediction is rejected and counted"),
    p("SANS_KF_RESET_S", 10.0, 1.0, 600.0, Real, "s",
      "Kalman: a GPS fix or heading rejected by the gate for this long in a row is taken as a persistent offset, and the state is reset to it (reset_counter)"),
    p("SANS_KF_GPS_SD", 1.0, 0.05, 50.0, Real, "m",
      "Kalman: 1-sigma white noise of a GPS fix per axis at HDOP 1 (scaled by HDOP when the receiver gives it)"),
    p("SANS_KF_GPSB_SD", 1.5, 0.0, 50.0, Real, "m",
      "Kalman: 1-sigma of the slowly wandering GPS error (multipath, DGPS corrections) per axis"),
    p("SANS_KF_GPSB_TAU", 60.0, 1.0, 3600.0, Real, "s",
      "Kalman: time constant of the wandering GPS error"),
    p("SANS_KF_CUR_SD", 0.1, 0.01, 5.0, Real, "m/s",
      "Kalman: 1-sigma per axis of the water current's changes over SANS_KF_CUR_TAU (in time, and across the survey area)"),
    p("SANS_KF_CUR_TAU", 3600.0, 10.0, 100000.0, Real, "s",
      "Kalman: time constant of the water current"),
    p("SANS_KF_SPD_SD", 0.05, 0.005, 2.0, Real, "m/s",
      "Kalman: 1-sigma noise of the water speed"),
    p("SANS_KF_SLIP_SD", 0.1, 0.005, 2.0, Real, "m/s",
      "Kalman: 1-sigma of the sideways water velocity (the vehicle moves through the water along its x axis)"),
    p("SANS_KF_HDG_SD", 2.0, 0.05, 45.0, Real, "deg",
      "Kalman: 1-sigma of a compass heading (noise, residual deviation, motor interference)"),
    p("SANS_KF_STILL_SD", 3.0, 0.1, 100.0, Real, "m/s",
      "Kalman: a unit with no water speed and no GPS (bench, hand-held, moored) is taken to stay about one place, its velocity 0 +- this; it holds roll and pitch"),
    p("SANS_KF_SCALE_SD", 0.05, 0.0, 0.5, Real, "",
      "Kalman: 1-sigma prior of the water-speed scale error (0 = the scale is taken as 1, as SANS_K5 = 0)"),
    p("SANS_KF_REST_SD", 0.05, 0.001, 10.0, Real, "deg/s",
      "Kalman: at rest (SANS_REST_S) the mean gyro rate is fused as the gyro biases every 20 ms with this 1-sigma (the samples are correlated: wider than their noise)"),
    p("SANS_KF_MAGB", 1.0, 0.0, 1.0, Integer, "",
      "Kalman: 1 = the magnetometer's hard-iron offset (a magnet or steel fixed to the sensor) is three body-axis states, learnt with the whole field vector; a disturbed field that turns with the body is taken as a new offset (0 = heading-only fusion with the SANS_MAG_HI_TAU low-pass)"),
    p("SANS_KF_MAGB_SD", 0.01, 0.0, 100.0, Real, "%",
      "Kalman: 1-sigma per axis of the hard-iron offset before a disturbance proves a new one, in % of the Earth's field strength (small: a calibrated magnetometer, whose residual errors are not an offset the states could learn without taking the heading's information); bounded at twice the field (0 = not estimated)"),
    p("SANS_KF_MAGB_RW", 0.002, 0.0, 10.0, Real, "%/sqrt(s)",
      "Kalman: random walk of the hard-iron offset, % of the Earth's field strength per square-root second (its drift with temperature, a nearby part magnetised)"),
    p("SANS_KF_MAGB_TRN", 90.0, 0.0, 3600.0, Real, "deg",
      "Kalman: a disturbed field whose excess over the Earth's stays one vector in body axes while the unit turns this much is a new hard-iron offset (a magnet fixed to the sensor), and becomes the offset states (0 = never)"),
    p("SANS_OUT_HZ", 10.0, 0.1, 100.0, Real, "Hz",
      "Rate of output rows of `sans sim`, `sans replay` and `sans run --out`"),
    p("SANS_ODOM", 0.0, 0.0, 2.0, Integer, "",
      "ODOMETRY to the autopilot: 0 off, 1 ArduPilot/ArduSub frames (LOCAL_FRD/BODY_FRD), 2 PX4 frames (LOCAL_NED/BODY_FRD)"),
    p("SANS_SR_ODOM", 10.0, 0.0, 50.0, Real, "Hz",
      "Rate of ODOMETRY (ArduPilot: 10, PX4: 30)"),
    p("SANS_SR_VPD", 0.0, 0.0, 50.0, Real, "Hz",
      "Rate of VISION_POSITION_DELTA to ArduSub, as a DVL sends it (0 = off)"),
    p("SANS_GPS_IN", 0.0, 0.0, 1.0, Integer, "",
      "Send the raw GPS fixes (never the fused solution) to the autopilot as GPS_INPUT (ArduPilot GPS1_TYPE = 14)"),
    p("SANS_SURF_FIX", 0.0, 0.0, 2.0, Integer, "",
      "At the first fix after a dive, send it to the autopilot: 0 off, 1 MAV_CMD_EXTERNAL_POSITION_ESTIMATE (ArduPilot), 2 GLOBAL_POSITION_SENSOR (PX4)"),
    p("SANS_GPS_LAT", 0.0, 0.0, 10.0, Real, "s",
      "GPS latency: a fix is taken as valid this long before it arrived (fused at its own time, up to 10 s late)"),
    p("SANS_RHO", 1025.0, 990.0, 1050.0, Real, "kg/m^3",
      "Water density for depth from pressure (sea water 1025, fresh water 997)"),
    p("SANS_P_SURF", 101325.0, 80000.0, 110000.0, Real, "Pa",
      "Absolute pressure at the surface, for depth from pressure"),
    p("SANS_SILENT_S", 3.0, 0.5, 60.0, Real, "s",
      "A real sensor that has delivered nothing for this long is reported lost"),
    p("SANS_SR_ATT", 10.0, 0.0, 50.0, Real, "Hz",
      "MAVLink rate of ATTITUDE and ATTITUDE_QUATERNION (0 = off)"),
    p("SANS_SR_POS", 5.0, 0.0, 50.0, Real, "Hz",
      "MAVLink rate of GLOBAL_POSITION_INT, LOCAL_POSITION_NED and their _COV (0 = off)"),
    p("SANS_SR_CUR", 1.0, 0.0, 50.0, Real, "Hz",
      "MAVLink rate of SANS_CURRENT and its NAMED_VALUE_FLOAT mirrors CUR_N, CUR_E (0 = off)"),
    p("SANS_SR_STAT", 1.0, 0.0, 50.0, Real, "Hz",
      "MAVLink rate of SANS_FILTER_STATUS, ESTIMATOR_STATUS and SYS_STATUS (0 = off)"),
    p("SANS_SR_GPS", 1.0, 0.0, 50.0, Real, "Hz",
      "MAVLink rate of GPS_RAW_INT, the last fix received (0 = off)"),
    p("SIM_GPS_LAT", 0.0, 0.0, 10.0, Real, "s",
      "Simulator: each GPS fix is delivered this long after the time it was taken (an acoustic or late fix)"),
    p("SIM_GPS_INT", 0.0, 0.0, 3600.0, Real, "s",
      "Simulator: one GPS fix every this many seconds while the antenna is up (0 = the scenario's own)"),
];

macro_rules! deviation_defs {
    ($($deg:literal),*) => {
        [$(p(concat!("SANS_DEV_", $deg), 0.0, -30.0, 30.0, Real, "deg",
             concat!("Compass deviation at compass reading ", $deg,
                     " deg, added to the reading (magnetic = reading + deviation); linear between entries"))),*]
    };
}

const DEVIATION: [ParamDef; DEVIATION_ENTRIES] = deviation_defs!(
    "000", "010", "020", "030", "040", "050", "060", "070", "080", "090", "100", "110", "120",
    "130", "140", "150", "160", "170", "180", "190", "200", "210", "220", "230", "240", "250",
    "260", "270", "280", "290", "300", "310", "320", "330", "340", "350"
);

static REGISTRY: LazyLock<Vec<ParamDef>> = LazyLock::new(|| {
    let mut all: Vec<ParamDef> = BASE.to_vec();
    all.extend_from_slice(&DEVIATION);
    all
});

/// Every parameter, in a fixed order (the MAVLink `param_index`).
pub fn registry() -> &'static [ParamDef] {
    &REGISTRY
}

/// Index of a parameter by name (case-sensitive, as on MAVLink).
pub fn index_of(name: &str) -> Option<usize> {
    registry().iter().position(|d| d.name == name)
}

/// Name of the deviation-table entry `i` (0 = 000°, 35 = 350°).
pub fn deviation_name(i: usize) -> &'static str {
    DEVIATION[i].name
}

/// Why a value was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("unknown parameter '{0}' (see `sans params`)")]
    Unknown(String),
    #[error("{name} = {value} is not a finite number")]
    NotFinite { name: &'static str, value: f64 },
    #[error("{name} = {value} is out of range [{min}, {max}]")]
    OutOfRange {
        name: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("{name} = {value} must be a whole number")]
    NotInteger { name: &'static str, value: f64 },
    #[error("'{0}' is not NAME=VALUE with a number as VALUE")]
    Syntax(String),
}

impl ParamDef {
    /// Checks a candidate value against this declaration.
    pub fn validate(&self, value: f64) -> Result<f64, ParamError> {
        if !value.is_finite() {
            return Err(ParamError::NotFinite {
                name: self.name,
                value,
            });
        }
        if value < self.min || value > self.max {
            return Err(ParamError::OutOfRange {
                name: self.name,
                value,
                min: self.min,
                max: self.max,
            });
        }
        if self.kind == ParamKind::Integer && value.fract() != 0.0 {
            return Err(ParamError::NotInteger {
                name: self.name,
                value,
            });
        }
        Ok(value)
    }
}

/// A full set of parameter values, always valid: every value passed its declaration's checks.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    values: Vec<f64>,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            values: registry().iter().map(|d| d.default).collect(),
        }
    }
}

impl Params {
    /// Value by name; panics only on a name that is not in the registry, which is a programming
    /// error: every `"SANS_…"` and `"SIM_…"` literal in src/ is checked against the registry by
    /// the `every_name_used_in_code_exists` test (tests/all/params.rs).
    pub fn get(&self, name: &str) -> f64 {
        match index_of(name) {
            Some(i) => self.values[i],
            None => panic!("parameter {name} is not in the registry"),
        }
    }

    /// Value by registry index.
    pub fn get_index(&self, i: usize) -> Option<f64> {
        self.values.get(i).copied()
    }

    /// Sets a value after validating it; on error nothing changes.
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), ParamError> {
        let i = index_of(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        self.values[i] = registry()[i].validate(value)?;
        Ok(())
    }

    /// The defaults, then each `(name, value)` in order (a later one wins): a config's
    /// `[params]`, a log's own, the user's `--set`s. The first value refused stops it.
    pub fn with_values<'a, N: AsRef<str> + 'a>(
        values: impl IntoIterator<Item = &'a (N, f64)>,
    ) -> Result<Params, ParamError> {
        let mut p = Params::default();
        for (name, value) in values {
            p.set(name.as_ref(), *value)?;
        }
        Ok(p)
    }

    /// Parses and applies `NAME=VALUE`.
    pub fn set_from_str(&mut self, assignment: &str) -> Result<(), ParamError> {
        let (name, value) = parse_assignment(assignment)?;
        self.set(name, value)
    }

    /// The deviation table, degrees, entry i at compass reading `i * 10°`.
    pub fn deviation_table_deg(&self) -> [f64; DEVIATION_ENTRIES] {
        let first = index_of(DEVIATION[0].name).expect("deviation table is registered");
        let mut table = [0.0; DEVIATION_ENTRIES];
        table.copy_from_slice(&self.values[first..first + DEVIATION_ENTRIES]);
        table
    }

    /// `(definition, value)` for every parameter, in registry order.
    pub fn iter(&self) -> impl Iterator<Item = (&'static ParamDef, f64)> + '_ {
        registry().iter().zip(self.values.iter().copied())
    }
}

/// A registry entry by the name a user typed: the registry's spelling, or lower case, or
/// without the `SANS_` prefix (`K1`, `k1` and `SANS_K1` are all `SANS_K1`), as `sans tune
/// --tune` and `--set` take them. A `SIM_` name has no short form.
pub fn resolve(typed: &str) -> Option<&'static ParamDef> {
    let upper = typed.trim().to_ascii_uppercase();
    index_of(&upper)
        .or_else(|| index_of(&format!("SANS_{upper}")))
        .map(|i| &registry()[i])
}

/// Whether a parameter is the simulator's (`SIM_…`): it changes the simulated sensors, so it
/// takes effect only where there is a simulation (`sans sim`, `sans compare`, `sans run`
/// without `[[input]]` tables).
pub fn is_simulator(name: &str) -> bool {
    name.starts_with("SIM_")
}

/// `--set NAME=VALUE` as a user types it: the name resolved as by [`resolve`] (so `K1=0.3`
/// sets SANS_K1), the value checked against its declaration.
pub fn parse_set(assignment: &str) -> Result<(&'static str, f64), ParamError> {
    let (typed, value) = parse_assignment(assignment)?;
    let def = resolve(typed).ok_or_else(|| ParamError::Unknown(typed.to_string()))?;
    Ok((def.name, def.validate(value)?))
}

/// Splits `NAME=VALUE` and parses the number.
pub fn parse_assignment(assignment: &str) -> Result<(&str, f64), ParamError> {
    let (name, value) = assignment
        .split_once('=')
        .ok_or_else(|| ParamError::Syntax(assignment.to_string()))?;
    let name = name.trim();
    let value: f64 = value
        .trim()
        .parse()
        .map_err(|_| ParamError::Syntax(assignment.to_string()))?;
    Ok((name, value))
}

/// `sans params`: one line per parameter.
pub struct Listing;

impl fmt::Display for Listing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{:<16} {:>10} {:>23} {:<6} description",
            "name", "default", "range", "unit"
        )?;
        for d in registry() {
            let range = format!("[{}, {}]", d.min, d.max);
            writeln!(
                f,
                "{:<16} {:>10} {:>23} {:<6} {}",
                d.name, d.default, range, d.unit, d.description
            )?;
        }
        Ok(())
    }
}

/// `sans params --toml`: a configuration file with every parameter at its default, each with its
/// description, range and unit as a comment. configs/default.toml is this output.
pub struct TomlListing;

impl fmt::Display for TomlListing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "# SANS configuration: every parameter at its default (`sans params --toml`)."
        )?;
        writeln!(f, "#")?;
        writeln!(f, "# `sans sim SCENARIO --config FILE` applies [params] over the scenario's own values and")?;
        writeln!(
            f,
            "# under --set. Names, ranges and units are those of `sans params`. Flags take 0/1."
        )?;
        writeln!(f, "\n[params]")?;
        for d in registry() {
            let unit = if d.unit.is_empty() {
                String::new()
            } else {
                format!(", {}", d.unit)
            };
            writeln!(f, "# {} [{}, {}{}]", d.description, d.min, d.max, unit)?;
            writeln!(f, "{} = {}", d.name, d.default)?;
        }
        Ok(())
    }
}

/// `sans params --markdown`: the registry as the Markdown page docs/parameters.md (a test keeps
/// the committed page equal to this output, as configs/default.toml is kept equal to
/// [`TomlListing`]). One table row per parameter; a `|` in a description is escaped so that it
/// cannot split a cell.
pub struct MarkdownListing;

impl fmt::Display for MarkdownListing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "# Parameters")?;
        writeln!(f)?;
        writeln!(
            f,
            "Every parameter of the unit, from its one registry (`src/params.rs`). This page is the"
        )?;
        writeln!(
            f,
            "output of `sans params --markdown`; a test (`tests/all/docs.rs`) fails when it differs, so"
        )?;
        writeln!(
            f,
            "regenerate it with `cargo run --release -- params --markdown > docs/parameters.md`. How a"
        )?;
        writeln!(
            f,
            "value is chosen (defaults, scenario, `--config`, `--set`, the parameter file) is in"
        )?;
        writeln!(
            f,
            "[configuration.md](configuration.md). Every value travels on MAVLink as REAL32; \"integer\""
        )?;
        writeln!(f, "parameters take whole numbers only (flags are 0 or 1).")?;
        writeln!(f)?;
        writeln!(f, "| name | default | range | unit | kind | description |")?;
        writeln!(f, "|---|---:|---|---|---|---|")?;
        for d in registry() {
            let kind = match d.kind {
                ParamKind::Real => "real",
                ParamKind::Integer => "integer",
            };
            writeln!(
                f,
                "| `{}` | {} | [{}, {}] | {} | {} | {} |",
                d.name,
                d.default,
                d.min,
                d.max,
                d.unit,
                kind,
                d.description.replace('|', "\\|")
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_fit_mavlink_and_are_unique() {
        let mut seen = std::collections::HashSet::new();
        for d in registry() {
            assert!(d.name.len() <= 16, "{} is longer than 16", d.name);
            assert!(d.name.is_ascii());
            assert!(seen.insert(d.name), "{} declared twice", d.name);
            assert!(
                d.validate(d.default).is_ok(),
                "default of {} invalid",
                d.name
            );
        }
    }

    #[test]
    fn with_values_applies_in_order_and_stops_at_the_first_refused() {
        let defaults = Params::default();
        let values = vec![
            ("SANS_K1".to_string(), 0.3),
            ("SANS_K2".to_string(), 0.05),
            ("SANS_K1".to_string(), 0.4),
        ];
        let p = Params::with_values(&values).unwrap();
        // A later value of the same name wins; the others keep their defaults.
        assert_eq!(p.get("SANS_K1"), 0.4);
        assert_eq!(p.get("SANS_K2"), 0.05);
        assert_eq!(p.get("SANS_K3"), defaults.get("SANS_K3"));
        let bad = [("SANS_K2", 0.05), ("SANS_K1", 11.0), ("NOPE", 1.0)];
        assert!(matches!(
            Params::with_values(&bad),
            Err(ParamError::OutOfRange {
                name: "SANS_K1",
                ..
            })
        ));
        let none: [(&str, f64); 0] = [];
        assert_eq!(Params::with_values(&none).unwrap(), defaults);
    }

    #[test]
    fn set_validates_and_leaves_value_on_error() {
        let mut p = Params::default();
        assert!(p.set("SANS_K1", 0.3).is_ok());
        assert_eq!(p.get("SANS_K1"), 0.3);
        assert!(matches!(
            p.set("SANS_K1", f64::NAN),
            Err(ParamError::NotFinite { .. })
        ));
        assert!(matches!(
            p.set("SANS_K1", 11.0),
            Err(ParamError::OutOfRange { .. })
        ));
        assert!(matches!(
            p.set("SANS_ACC_COMP", 0.5),
            Err(ParamError::NotInteger { .. })
        ));
        assert!(matches!(p.set("NOPE", 1.0), Err(ParamError::Unknown(_))));
        assert!(matches!(
            p.set_from_str("SANS_K1"),
            Err(ParamError::Syntax(_))
        ));
        assert_eq!(p.get("SANS_K1"), 0.3);
    }

    #[test]
    fn set_takes_short_and_lower_case_names_as_tune_does() {
        assert_eq!(parse_set("K1=0.3"), Ok(("SANS_K1", 0.3)));
        assert_eq!(parse_set("k1 = 0.3"), Ok(("SANS_K1", 0.3)));
        assert_eq!(parse_set("SANS_KF_GATE=7"), Ok(("SANS_KF_GATE", 7.0)));
        assert_eq!(parse_set("sim_gps_int=10"), Ok(("SIM_GPS_INT", 10.0)));
        assert_eq!(
            parse_set("K9=1"),
            Err(ParamError::Unknown("K9".to_string()))
        );
        assert!(matches!(
            parse_set("K1=50"),
            Err(ParamError::OutOfRange {
                name: "SANS_K1",
                ..
            })
        ));
        assert!(is_simulator("SIM_GPS_INT") && !is_simulator("SANS_GPS_LAT"));
    }

    #[test]
    fn deviation_table_round_trips() {
        let mut p = Params::default();
        p.set("SANS_DEV_090", 2.5).unwrap();
        let t = p.deviation_table_deg();
        assert_eq!(t[9], 2.5);
        assert_eq!(deviation_name(9), "SANS_DEV_090");
        assert_eq!(t.iter().filter(|v| **v != 0.0).count(), 1);
    }
}
