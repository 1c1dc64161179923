//! Gyro biases from a recording at rest.
//!
//! At rest a gyro reads its bias plus noise (and the Earth's rotation, 15 °/h at most, which a
//! MEMS gyro cannot tell from its bias and which is taken as bias here as it is by the unit's
//! own calibration at rest). The bias is the mean rate; its standard error comes from the means
//! of [`BLOCKS`] consecutive blocks, not from the per-sample noise, because gyro noise is not
//! white: a bias that wanders makes the blocks disagree and the error honestly larger.
//!
//! The unit has no parameter for a fixed gyro bias: it measures the bias itself over the first
//! `SANS_CAL_S` seconds of every start (and of every MAV_CMD_PREFLIGHT_CALIBRATION) and then
//! tracks it with the time constant `SANS_BIAS_TAU`. This calibration says what that
//! measurement would find on this recording, and whether the vehicle was still enough for it.

use super::CalibError;
use crate::measurement::Sample;
use crate::params::Params;
use crate::replay::{Log, LogError};
use nalgebra::Vector3;

/// Blocks the recording is cut into for the standard error.
pub const BLOCKS: usize = 10;
pub const MIN_SAMPLES: usize = 100;
/// Shorter than this, s, the mean is mostly noise (the unit's own calibration takes 20 s).
pub const MIN_DURATION_S: f64 = 5.0;
/// Per-axis standard deviation of the rate above which the vehicle was moving, rad/s
/// (1.1 °/s: ten times the noise of the unit's simulated MEMS gyro at 100 Hz, about BROAD's
/// at rest).
pub const MAX_RATE_STD_RAD_S: f64 = 0.02;
/// A mean rate above this, rad/s (2.9 °/s), is a turn, not a bias.
pub const MAX_BIAS_RAD_S: f64 = 0.05;
/// Per-axis standard deviation of the specific force above which the vehicle was moving, m/s².
pub const MAX_ACCEL_STD_M_S2: f64 = 0.2;
/// Gravity's direction (the mean specific force of the first and the last block) turning more
/// than this, degrees, is a slow rotation the rates alone could hide in the "bias".
pub const MAX_TILT_CHANGE_DEG: f64 = 1.0;

/// A recording at rest: rates, rad/s, and specific force, m/s², in the axes they are given in
/// (body FRD from a recording's decoders, the file's sensor axes from a CSV).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RestData {
    pub t_s: Vec<f64>,
    pub gyro_rad_s: Vec<Vector3<f64>>,
    /// Empty when the source has no accelerometer.
    pub accel_m_s2: Vec<Vector3<f64>>,
}

/// The biases found.
#[derive(Debug, Clone, PartialEq)]
pub struct GyroBias {
    /// Mean rate over the recording, rad/s, per axis.
    pub bias_rad_s: Vector3<f64>,
    /// Its standard error from the block means, rad/s.
    pub std_error_rad_s: Vector3<f64>,
    /// The per-sample standard deviation of the rate (the noise), rad/s.
    pub rate_std_rad_s: Vector3<f64>,
    /// What the unit's calibration at rest would find: the mean over the first `SANS_CAL_S`.
    pub first_cal_s_bias_rad_s: Vector3<f64>,
    pub cal_s: f64,
    pub samples: usize,
    pub duration_s: f64,
    /// Per-axis standard deviation of the specific force, m/s², and its mean magnitude; `None`
    /// without an accelerometer.
    pub accel_std_m_s2: Option<Vector3<f64>>,
    pub accel_mean_norm_m_s2: Option<f64>,
    pub tilt_change_deg: Option<f64>,
}

fn mean(v: &[Vector3<f64>]) -> Vector3<f64> {
    v.iter().sum::<Vector3<f64>>() / v.len().max(1) as f64
}

fn std(v: &[Vector3<f64>]) -> Vector3<f64> {
    let m = mean(v);
    (v.iter()
        .map(|x| (x - m).component_mul(&(x - m)))
        .sum::<Vector3<f64>>()
        / v.len().max(1) as f64)
        .map(f64::sqrt)
}

/// The biases of a recording at rest, or why it was not at rest. `cal_s` is SANS_CAL_S.
pub fn estimate(d: &RestData, cal_s: f64) -> Result<GyroBias, CalibError> {
    let duration_s = check_samples(d)?;
    let n = d.gyro_rad_s.len();
    let bias = mean(&d.gyro_rad_s);
    let rate_std = std(&d.gyro_rad_s);
    check_rates(&bias, &rate_std)?;
    let (accel_std, accel_norm, tilt) = if d.accel_m_s2.is_empty() {
        (None, None, None)
    } else {
        let (s, norm, change) = accel_at_rest(&d.accel_m_s2)?;
        (Some(s), Some(norm), Some(change))
    };
    let t0 = d.t_s[0];
    let first_n = d.t_s.partition_point(|t| t - t0 < cal_s).max(1);
    Ok(GyroBias {
        bias_rad_s: bias,
        std_error_rad_s: std_error(&d.gyro_rad_s),
        rate_std_rad_s: rate_std,
        first_cal_s_bias_rad_s: mean(&d.gyro_rad_s[..first_n]),
        cal_s,
        samples: n,
        duration_s,
        accel_std_m_s2: accel_std,
        accel_mean_norm_m_s2: accel_norm,
        tilt_change_deg: tilt,
    })
}

/// The recording's duration, s; refused with too few samples, too short, or a sample not
/// finite.
fn check_samples(d: &RestData) -> Result<f64, CalibError> {
    let n = d.gyro_rad_s.len();
    if n < MIN_SAMPLES {
        return Err(CalibError::Data(format!(
            "{n} gyro samples: at least {MIN_SAMPLES} are needed (record at least {MIN_DURATION_S} s at rest)"
        )));
    }
    let duration_s = d.t_s[n - 1] - d.t_s[0];
    if duration_s.is_nan() || duration_s < MIN_DURATION_S {
        return Err(CalibError::Data(format!(
            "{duration_s:.1} s at rest: at least {MIN_DURATION_S} s are needed (the unit itself takes SANS_CAL_S, 20 s)"
        )));
    }
    if d.gyro_rad_s
        .iter()
        .chain(&d.accel_m_s2)
        .any(|v| !v.iter().all(|x| x.is_finite()))
    {
        return Err(CalibError::Data("a sample is not a finite number".into()));
    }
    Ok(duration_s)
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// Refused: a rate that varies (`rate_std`, rad/s) or a mean rate (`bias`) too large for rest.
fn check_rates(bias: &Vector3<f64>, rate_std: &Vector3<f64>) -> Result<(), CalibError> {
    if let Some(i) = (0..3).find(|&i| rate_std[i] > MAX_RATE_STD_RAD_S) {
        return Err(CalibError::Data(format!(
            "not at rest: the {} rate varies by {:.4} rad/s ({:.2} deg/s) standard deviation, more than {MAX_RATE_STD_RAD_S} rad/s",
            AXES[i],
            rate_std[i],
            rate_std[i].to_degrees()
        )));
    }
    if let Some(i) = (0..3).find(|&i| bias[i].abs() > MAX_BIAS_RAD_S) {
        return Err(CalibError::Data(format!(
            "not at rest: the mean {} rate is {:.4} rad/s ({:.2} deg/s), more than a gyro bias ({MAX_BIAS_RAD_S} rad/s): the vehicle was turning",
            AXES[i],
            bias[i],
            bias[i].to_degrees()
        )));
    }
    Ok(())
}

/// The specific force's per-axis standard deviation (m/s²), mean magnitude (m/s²) and the
/// turn of gravity's direction between the first and last block (degrees); refused when any
/// says the vehicle moved, or the magnitude is not gravity's.
fn accel_at_rest(accel: &[Vector3<f64>]) -> Result<(Vector3<f64>, f64, f64), CalibError> {
    let s = std(accel);
    if let Some(i) = (0..3).find(|&i| s[i] > MAX_ACCEL_STD_M_S2) {
        return Err(CalibError::Data(format!(
            "not at rest: the {} specific force varies by {:.3} m/s² standard deviation, more than {MAX_ACCEL_STD_M_S2} m/s² (vibration, waves, handling)",
            AXES[i], s[i]
        )));
    }
    let norm = mean(accel).norm();
    if !(8.8..=10.8).contains(&norm) {
        return Err(CalibError::Data(format!(
            "the mean specific force is {norm:.2} m/s², not gravity's 9.81: is the accelerometer in m/s²?"
        )));
    }
    let k = accel.len() / BLOCKS;
    let first = mean(&accel[..k.max(1)]);
    let last = mean(&accel[accel.len() - k.max(1)..]);
    let change = first.angle(&last).to_degrees();
    if change > MAX_TILT_CHANGE_DEG {
        return Err(CalibError::Data(format!(
            "not at rest: gravity's direction turned {change:.2}° between the start and the end (at most {MAX_TILT_CHANGE_DEG}°): a slow rotation"
        )));
    }
    Ok((s, norm, change))
}

/// The bias's standard error from the means of [`BLOCKS`] consecutive blocks, rad/s.
fn std_error(gyro: &[Vector3<f64>]) -> Vector3<f64> {
    let k = gyro.len() / BLOCKS;
    let blocks: Vec<Vector3<f64>> = (0..BLOCKS)
        .map(|b| mean(&gyro[b * k..(b + 1) * k]))
        .collect();
    let block_mean = mean(&blocks);
    let block_var = blocks
        .iter()
        .map(|x| (x - block_mean).component_mul(&(x - block_mean)))
        .sum::<Vector3<f64>>()
        / (BLOCKS - 1) as f64;
    block_var.map(|v| (v / BLOCKS as f64).sqrt())
}

/// The IMU samples of a log `sans replay` reads (body FRD, after the inputs' mounting).
pub fn from_log(log: &Log, params: &Params) -> Result<RestData, CalibError> {
    let mut d = RestData::default();
    for m in super::log_measurements(log, params) {
        if let Sample::Imu(s) = m.sample {
            d.t_s.push(m.t_s);
            d.gyro_rad_s.push(s.gyro_rad_s);
            d.accel_m_s2.push(s.accel_m_s2);
        }
    }
    if d.t_s.is_empty() {
        return Err(CalibError::Data(
            "the log has no IMU samples (a recording of an IMU input, a .tlog with IMU messages, or a CSV with gx,gy,gz)".into(),
        ));
    }
    Ok(d)
}

/// A CSV of rates: `t_s`, `gx,gy,gz` (rad/s) and optionally `ax,ay,az` (m/s²), or BROAD's
/// `gyr_*_rad_s` and `acc_*_m_s2`; sensor axes as the file gives them.
pub fn from_csv(path: &std::path::Path) -> Result<RestData, CalibError> {
    let gyro = super::read_csv(
        path,
        &[
            &["t_s"],
            &["gx", "gyr_x_rad_s"],
            &["gy", "gyr_y_rad_s"],
            &["gz", "gyr_z_rad_s"],
        ],
    )?;
    let accel = super::read_csv(
        path,
        &[
            &["ax", "acc_x_m_s2"],
            &["ay", "acc_y_m_s2"],
            &["az", "acc_z_m_s2"],
        ],
    );
    let mut d = RestData {
        t_s: gyro.rows.iter().map(|r| r[0]).collect(),
        gyro_rad_s: gyro
            .rows
            .iter()
            .map(|r| Vector3::new(r[1], r[2], r[3]))
            .collect(),
        accel_m_s2: Vec::new(),
    };
    if let Ok(a) = accel {
        d.accel_m_s2 = a
            .rows
            .iter()
            .map(|r| Vector3::new(r[0], r[1], r[2]))
            .collect();
    }
    if d.t_s.windows(2).any(|w| w[1] < w[0]) {
        return Err(CalibError::from(LogError::Content {
            path: path.display().to_string(),
            why: "t_s goes backwards".into(),
        }));
    }
    Ok(d)
}

/// What to print: the biases, and what the unit does with them.
pub fn report(b: &GyroBias, source: &str, axes: &str) -> String {
    let per = |v: &Vector3<f64>, e: &Vector3<f64>| {
        format!(
            "x {:+.6} ± {:.6}, y {:+.6} ± {:.6}, z {:+.6} ± {:.6} rad/s ({:+.3}, {:+.3}, {:+.3} deg/s)",
            v.x,
            e.x,
            v.y,
            e.y,
            v.z,
            e.z,
            v.x.to_degrees(),
            v.y.to_degrees(),
            v.z.to_degrees()
        )
    };
    let mut s = format!(
        "# sans calibrate gyro {source}: {} samples over {:.1} s at rest ({axes})\n\
         # gyro bias (mean rate ± standard error of {BLOCKS} block means): {}\n\
         # rate noise (standard deviation): {:.5}, {:.5}, {:.5} rad/s\n",
        b.samples,
        b.duration_s,
        per(&b.bias_rad_s, &b.std_error_rad_s),
        b.rate_std_rad_s.x,
        b.rate_std_rad_s.y,
        b.rate_std_rad_s.z,
    );
    if let (Some(a), Some(n), Some(t)) =
        (b.accel_std_m_s2, b.accel_mean_norm_m_s2, b.tilt_change_deg)
    {
        s.push_str(&format!(
            "# at rest: specific force {n:.3} m/s², varying {:.4}, {:.4}, {:.4} m/s²; gravity turned {t:.3}°\n",
            a.x, a.y, a.z
        ));
    } else {
        s.push_str("# no accelerometer: stillness checked on the rates alone\n");
    }
    let f = &b.first_cal_s_bias_rad_s;
    s.push_str(&format!(
        "# The unit has no parameter for a fixed gyro bias: it measures it itself in the calibration at\n\
         # rest over the first SANS_CAL_S = {} s of every start, and would find here\n\
         # {:+.6}, {:+.6}, {:+.6} rad/s, then tracks it (SANS_BIAS_TAU). SANS_FILTER_STATUS shows it live.\n",
        b.cal_s, f.x, f.y, f.z
    ));
    s
}
