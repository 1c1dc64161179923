//! BROAD recordings (Laidig et al., *Data* 2021, 6(7), 72; `tests/data/broad/README.md`):
//! a 9-axis IMU and its optical truth orientation as CSV, replayed through the filter, and
//! BROAD's own error metric.
//!
//! Frames and conventions:
//!
//! * **S**, the IMU's sensor frame, is z up: at rest its accelerometer reads +g along the axis
//!   that points up. The unit's body frame **B** is FRD (z down, at rest (0, 0, −g)). S turns
//!   into B by a proper rotation, 180° about x: x_B = x_S, y_B = −y_S, z_B = −z_S
//!   ([`body_from_sensor`]). A mirror (z_B = −z_S alone) would make the gyro left-handed.
//! * The filter's attitude q_NB turns body FRD into NED (`v_N = q_NB v_B q_NB*`). BROAD wants
//!   sensor-to-ENU, q_ES = q_EN ⊗ q_NB ⊗ q_BS ([`enu_from_sensor`]), with q_EN the NED→ENU
//!   rotation (north ↔ y, east ↔ x, down ↔ −z: 180° about (1, 1, 0)/√2).
//! * BROAD's world frame has **magnetic** north, so the replay's parameters start from
//!   [`DEFAULT_PARAMS`]: no declination, no deviation table.
//! * Quaternions are Hamilton, stored `[w, x, y, z]`; q and −q are the same rotation.

use super::LogError;
use crate::estimator::{Counters, Estimator, FilterConfig, NavFilter};
use crate::measurement::{ImuSample, MagnetometerSample, Measurement, Sample};
use crate::params::Params;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::io::Write;

/// Parameters a BROAD replay starts from, over the registry's defaults and under the user's
/// `--config` and `--set`: its truth is in a magnetic-north frame, and its magnetometer has no
/// deviation table.
pub const DEFAULT_PARAMS: [(&str, f64); 3] = [
    ("SANS_DECL_AUTO", 0.0),
    ("SANS_DECL_DEG", 0.0),
    ("SANS_DEV_EN", 0.0),
];

/// The sampling period of every BROAD trial, s (f_s = 2000/7 Hz); `broad_error.py` matches
/// estimate rows to samples with it.
pub const SAMPLE_PERIOD_S: f64 = 0.0035;

/// A quaternion `[w, x, y, z]`, not necessarily of unit length (the truth may be NaN).
pub type Quat = [f64; 4];

/// One recording: a row per IMU sample. Sensor vectors are in the sensor frame S.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// Sample times, s, strictly increasing.
    pub t_s: Vec<f64>,
    /// Angular rate, rad/s, frame S.
    pub gyro_s_rad_s: Vec<Vector3<f64>>,
    /// Specific force, m/s², frame S (+g up at rest).
    pub accel_s_m_s2: Vec<Vector3<f64>>,
    /// Magnetic field, µT, frame S.
    pub mag_s_ut: Vec<Vector3<f64>>,
    /// Truth q_ES (sensor to magnetic-north ENU), when the file has the `opt_q*` columns; NaN
    /// where the optical system lost the body.
    pub truth_es: Option<Vec<Quat>>,
    /// BROAD's movement mask (errors count only where it is set), when the file has it.
    pub movement: Option<Vec<bool>>,
}

/// The sensor columns a replay needs, in the order [`Trial`] keeps them.
const SENSOR_COLUMNS: [&str; 10] = [
    "t_s",
    "gyr_x_rad_s",
    "gyr_y_rad_s",
    "gyr_z_rad_s",
    "acc_x_m_s2",
    "acc_y_m_s2",
    "acc_z_m_s2",
    "mag_x_ut",
    "mag_y_ut",
    "mag_z_ut",
];
const TRUTH_COLUMNS: [&str; 4] = ["opt_qw", "opt_qx", "opt_qy", "opt_qz"];
const MOVEMENT_COLUMN: &str = "movement";

/// Reads a BROAD CSV (see [`parse`]).
pub fn read(path: &std::path::Path) -> Result<Trial, LogError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| LogError::Io {
        path: shown.clone(),
        source,
    })?;
    parse(&text, &shown)
}

/// Parses a BROAD CSV: a header line naming the columns (found by name, in any order, others
/// ignored), then one line per sample, `,`-separated, LF or CR LF. The sensor columns and
/// `t_s` must be finite numbers with `t_s` strictly increasing; the truth may be `nan`; the
/// movement mask 0 or 1. Truth and movement are optional together: both or neither. `path` is
/// for the messages, which name the line and the column.
pub fn parse(text: &str, path: &str) -> Result<Trial, LogError> {
    let mut lines = text.lines().enumerate();
    let Some((_, first)) = lines.next() else {
        return Err(content(path, "empty file: no header line".into()));
    };
    let columns = Columns::read(first, path)?;
    let has_truth = columns.truth.is_some();
    let mut trial = Trial {
        t_s: Vec::new(),
        gyro_s_rad_s: Vec::new(),
        accel_s_m_s2: Vec::new(),
        mag_s_ut: Vec::new(),
        truth_es: has_truth.then(Vec::new),
        movement: has_truth.then(Vec::new),
    };
    let mut fields: Vec<&str> = Vec::with_capacity(columns.header.len());
    for (i, line) in lines {
        let line = line.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        let at = |why: String| LogError::Line {
            path: path.to_string(),
            line: i + 1,
            why,
        };
        fields.clear();
        fields.extend(line.split(','));
        let (s, truth) = columns.row(&fields, trial.t_s.last().copied(), &at)?;
        trial.t_s.push(s[0]);
        trial.gyro_s_rad_s.push(Vector3::new(s[1], s[2], s[3]));
        trial.accel_s_m_s2.push(Vector3::new(s[4], s[5], s[6]));
        trial.mag_s_ut.push(Vector3::new(s[7], s[8], s[9]));
        if let (Some(all_q), Some(all_moving), Some((q, moving))) =
            (trial.truth_es.as_mut(), trial.movement.as_mut(), truth)
        {
            all_q.push(q);
            all_moving.push(moving);
        }
    }
    if trial.t_s.is_empty() {
        return Err(content(path, "no samples after the header".into()));
    }
    Ok(trial)
}

fn content(path: &str, why: String) -> LogError {
    LogError::Content {
        path: path.to_string(),
        why,
    }
}

/// One sample line: the sensor values in [`SENSOR_COLUMNS`] order, and the truth quaternion
/// and movement flag when the file has them.
type Row = ([f64; 10], Option<(Quat, bool)>);

/// A BROAD CSV's header: where each column the replay reads is.
struct Columns<'a> {
    /// The header's names, trimmed.
    header: Vec<&'a str>,
    /// The fields of [`SENSOR_COLUMNS`], in that order.
    sensors: Vec<usize>,
    /// The fields of [`TRUTH_COLUMNS`] and of [`MOVEMENT_COLUMN`], when the file has them.
    truth: Option<([usize; 4], usize)>,
}

impl<'a> Columns<'a> {
    /// The header line `line` (line 1): every sensor column, and the truth and movement both
    /// or neither.
    fn read(line: &'a str, path: &str) -> Result<Self, LogError> {
        let header: Vec<&str> = line
            .trim_end_matches('\r')
            .split(',')
            .map(str::trim)
            .collect();
        let find = |name: &str| header.iter().position(|h| *h == name);
        let missing = |name: &str| {
            content(path, format!(
                "no column '{name}' in the header (line 1; a BROAD CSV has t_s, gyr_*_rad_s, acc_*_m_s2, mag_*_ut, opt_q*, movement)"
            ))
        };
        let need = |name: &str| find(name).ok_or_else(|| missing(name));
        let sensors = SENSOR_COLUMNS
            .iter()
            .map(|c| need(c))
            .collect::<Result<Vec<_>, _>>()?;
        let truth_idx: Vec<Option<usize>> = TRUTH_COLUMNS.iter().map(|c| find(c)).collect();
        let movement_idx = find(MOVEMENT_COLUMN);
        let has_truth = truth_idx.iter().all(Option::is_some) && movement_idx.is_some();
        if !has_truth && (truth_idx.iter().any(Option::is_some) || movement_idx.is_some()) {
            // Half a truth would be silently ignored: say which part is missing.
            let absent = TRUTH_COLUMNS
                .iter()
                .chain([MOVEMENT_COLUMN].iter())
                .zip(truth_idx.iter().chain([movement_idx].iter()))
                .find(|(_, i)| i.is_none())
                .map_or(MOVEMENT_COLUMN, |(c, _)| *c);
            return Err(missing(absent));
        }
        let truth = match (truth_idx.as_slice(), movement_idx) {
            ([Some(w), Some(x), Some(y), Some(z)], Some(m)) => Some(([*w, *x, *y, *z], m)),
            _ => None,
        };
        Ok(Columns {
            header,
            sensors,
            truth,
        })
    }

    /// One sample line's `fields`: the sensor values (finite, `t_s` after `last_t_s`), and the
    /// truth quaternion and movement flag when the file has them; `at` makes the line's error.
    fn row(
        &self,
        fields: &[&str],
        last_t_s: Option<f64>,
        at: &dyn Fn(String) -> LogError,
    ) -> Result<Row, LogError> {
        let header = &self.header;
        if fields.len() != header.len() {
            return Err(at(format!(
                "{} fields, but the header names {} columns",
                fields.len(),
                header.len()
            )));
        }
        let number = |col: usize| -> Result<f64, LogError> {
            let s = fields[col].trim();
            s.parse::<f64>()
                .map_err(|_| at(format!("column '{}': '{s}' is not a number", header[col])))
        };
        let mut s = [0.0; 10];
        for (k, col) in self.sensors.iter().enumerate() {
            let v = number(*col)?;
            if !v.is_finite() {
                return Err(at(format!(
                    "column '{}': {v} is not a finite number (only the truth may be NaN)",
                    header[*col]
                )));
            }
            s[k] = v;
        }
        if let Some(last) = last_t_s {
            if s[0] <= last {
                return Err(at(format!(
                    "column 't_s': {} is not after the previous sample's {last}",
                    s[0]
                )));
            }
        }
        let Some((truth_cols, movement_col)) = self.truth else {
            return Ok((s, None));
        };
        let mut q = [0.0; 4];
        for (k, col) in truth_cols.into_iter().enumerate() {
            let v = number(col)?;
            // NaN is the optical system's lost body; an infinity is not a quaternion.
            if v.is_infinite() {
                return Err(at(format!(
                    "column '{}': {v} is not a quaternion component",
                    header[col]
                )));
            }
            q[k] = v;
        }
        let m = number(movement_col)?;
        if m != 0.0 && m != 1.0 {
            return Err(at(format!("column '{MOVEMENT_COLUMN}': {m} is not 0 or 1")));
        }
        Ok((s, Some((q, m == 1.0))))
    }
}

/// A vector of the sensor frame S (z up) in the unit's body frame FRD: 180° about x.
pub fn body_from_sensor(v_s: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v_s.x, -v_s.y, -v_s.z)
}

/// q_BS: the sensor frame S to body FRD, 180° about x.
fn q_body_from_sensor() -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, 1.0, 0.0, 0.0))
}

/// q_EN: NED to ENU, 180° about (1, 1, 0)/√2 (north → y, east → x, down → −z).
fn q_enu_from_ned() -> UnitQuaternion<f64> {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, h, h, 0.0))
}

/// The filter's attitude q_NB (body FRD → NED) as BROAD's sensor-to-ENU q_ES =
/// q_EN ⊗ q_NB ⊗ q_BS, `[w, x, y, z]` with w ≥ 0.
pub fn enu_from_sensor(q_nb: &UnitQuaternion<f64>) -> Quat {
    let q = (q_enu_from_ned() * q_nb * q_body_from_sensor()).into_inner();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

/// Runs a trial through the filter that `params` choose: at each sample, the IMU and then the
/// magnetometer, both turned into body FRD. Returns q_ES per sample.
///
/// Timing: an IMU sample is stamped at the start of the interval it covers, the previous
/// sample's time (the first one, one period before its own). The recorded rates are the mean
/// over the interval that ends at their time stamp, as a MEMS IMU's own filter and decimation
/// make them: integrating the gyro from the truth that way follows it to 3.31° total RMSE in
/// trial 07 against 4.22° stamped at their own time (10.43 / 9.80° against 10.56 / 10.20° in
/// trials 01 / 28).
pub fn replay(trial: &Trial, params: &Params) -> Vec<Quat> {
    replay_counted(trial, params).0
}

/// [`replay`], with the filter's counters at the end (rejections by reason, per sensor).
pub fn replay_counted(trial: &Trial, params: &Params) -> (Vec<Quat>, Counters) {
    let mut filter = NavFilter::new(FilterConfig::from_params(params));
    let mut out = Vec::with_capacity(trial.t_s.len());
    for (i, &t_s) in trial.t_s.iter().enumerate() {
        let interval_start_s = match i {
            0 => t_s - trial.t_s.get(1).map_or(0.0, |t1| t1 - t_s),
            _ => trial.t_s[i - 1],
        };
        filter.handle(&Measurement {
            t_s: interval_start_s,
            sample: Sample::Imu(ImuSample {
                gyro_rad_s: body_from_sensor(&trial.gyro_s_rad_s[i]),
                accel_m_s2: body_from_sensor(&trial.accel_s_m_s2[i]),
            }),
        });
        filter.handle(&Measurement {
            t_s,
            sample: Sample::Magnetometer(MagnetometerSample {
                field_body: body_from_sensor(&trial.mag_s_ut[i]),
            }),
        });
        out.push(enu_from_sensor(&filter.state().attitude));
    }
    (out, filter.state().counters)
}

/// Writes `t_s,qw,qx,qy,qz`, one row per sample, every value shortest-exact (so that
/// `broad_error.py` reads the very values the Rust metric saw).
pub fn write_estimates<W: Write>(t_s: &[f64], q_es: &[Quat], out: W) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(out);
    let mut b = ryu::Buffer::new();
    writeln!(w, "t_s,qw,qx,qy,qz")?;
    for (t, q) in t_s.iter().zip(q_es) {
        write!(w, "{}", b.format(*t))?;
        for v in q {
            write!(w, ",{}", b.format(*v))?;
        }
        writeln!(w)?;
    }
    w.flush()
}

/// One sample's errors, rad: BROAD's total, heading and inclination (NaN where either
/// quaternion is NaN).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleErrors {
    pub total_rad: f64,
    pub heading_rad: f64,
    pub inclination_rad: f64,
}

fn normalized(q: &Quat) -> Quat {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// The Hamilton product a ⊗ b of `[w, x, y, z]` quaternions.
fn product(a: &Quat, b: &Quat) -> Quat {
    let [w1, x1, y1, z1] = *a;
    let [w2, x2, y2, z2] = *b;
    [
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ]
}

/// BROAD's errors of an estimate against the truth (`broad_utils.py`'s calculateRMSE, as
/// `broad_error.py` does it): both normalised, the error q_e = q_est ⊗ q_opt* in the earth
/// frame, normalised; total = 2·acos(|w|), heading = 2·atan(|z / w|) (the twist about the
/// vertical), inclination = 2·acos(√(w² + z²)) (the swing about a horizontal axis).
pub fn sample_errors(q_est: &Quat, q_opt: &Quat) -> SampleErrors {
    let e = normalized(q_est);
    let o = normalized(q_opt);
    let [w, _, _, z] = normalized(&product(&e, &[o[0], -o[1], -o[2], -o[3]]));
    SampleErrors {
        total_rad: 2.0 * w.abs().clamp(0.0, 1.0).acos(),
        heading_rad: 2.0 * (z / w).abs().atan(),
        inclination_rad: 2.0 * (w * w + z * z).sqrt().clamp(0.0, 1.0).acos(),
    }
}

/// BROAD's RMSEs over the movement samples, degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rmse {
    pub total_deg: f64,
    pub heading_deg: f64,
    pub inclination_deg: f64,
    /// Samples with movement set.
    pub movement_samples: usize,
    /// Of those, the ones with a finite error (numpy's nanmean drops the others: truth lost).
    pub used_samples: usize,
}

/// BROAD's metric: for each error, √(nanmean(e²)) over the samples whose movement is set, in
/// degrees. `None` when no movement sample has a finite error (nanmean of nothing).
pub fn rmse(q_est: &[Quat], truth: &[Quat], movement: &[bool]) -> Option<Rmse> {
    let (mut sum, mut n_moving) = ([0.0; 3], 0);
    let mut used = [0usize; 3];
    for ((e, o), _) in q_est
        .iter()
        .zip(truth)
        .zip(movement)
        .filter(|(_, moving)| **moving)
    {
        n_moving += 1;
        let s = sample_errors(e, o);
        for (k, v) in [s.total_rad, s.heading_rad, s.inclination_rad]
            .into_iter()
            .enumerate()
        {
            if !v.is_nan() {
                sum[k] += v * v;
                used[k] += 1;
            }
        }
    }
    if used[0] == 0 {
        return None;
    }
    let deg = |k: usize| (sum[k] / used[k].max(1) as f64).sqrt().to_degrees();
    Some(Rmse {
        total_deg: deg(0),
        heading_deg: deg(1),
        inclination_deg: deg(2),
        movement_samples: n_moving,
        used_samples: used[0],
    })
}

impl Trial {
    /// BROAD's metric of estimates (one per sample) against this trial's truth; `None` without
    /// truth or without a usable movement sample.
    pub fn rmse(&self, q_es: &[Quat]) -> Option<Rmse> {
        rmse(q_es, self.truth_es.as_ref()?, self.movement.as_ref()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rotate(q: &Quat, v: Vector3<f64>) -> Vector3<f64> {
        UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])) * v
    }

    #[test]
    fn sensor_aligned_with_enu_is_the_identity() {
        // S = ENU (x east, y north, z up) is body FRD facing east, level: yaw 90°.
        let q_nb = UnitQuaternion::from_euler_angles(0.0, 0.0, 90f64.to_radians());
        let q = enu_from_sensor(&q_nb);
        for (a, b) in q.iter().zip([1.0, 0.0, 0.0, 0.0]) {
            assert!((a - b).abs() < 1e-12, "{q:?}");
        }
        // And the accelerometer's +g up in S is (0, 0, −g) in FRD.
        assert_eq!(
            body_from_sensor(&Vector3::new(0.0, 0.0, 9.81)),
            Vector3::new(0.0, 0.0, -9.81)
        );
    }

    #[test]
    fn q_es_maps_sensor_vectors_as_q_nb_maps_body_vectors() {
        let q_nb = UnitQuaternion::from_euler_angles(0.3, -0.7, 2.1);
        let q = enu_from_sensor(&q_nb);
        let v_s = Vector3::new(0.2, -1.3, 0.8);
        let v_n = q_nb * body_from_sensor(&v_s);
        let v_e = rotate(&q, v_s);
        // ENU of a NED vector: (east, north, up).
        let want = Vector3::new(v_n.y, v_n.x, -v_n.z);
        assert!((v_e - want).norm() < 1e-12, "{v_e} vs {want}");
        assert!(q[0] >= 0.0);
    }

    #[test]
    fn errors_split_into_heading_and_inclination() {
        let truth = [1.0, 0.0, 0.0, 0.0];
        // 30° about the vertical: all heading.
        let h = (15f64).to_radians();
        let e = sample_errors(&[h.cos(), 0.0, 0.0, h.sin()], &truth);
        assert!((e.total_rad.to_degrees() - 30.0).abs() < 1e-9);
        assert!((e.heading_rad.to_degrees() - 30.0).abs() < 1e-9);
        assert!(e.inclination_rad.to_degrees().abs() < 1e-6);
        // 10° about east, of the sign-flipped quaternion: all inclination.
        let i = (5f64).to_radians();
        let e = sample_errors(&[-i.cos(), -i.sin(), 0.0, 0.0], &truth);
        assert!((e.total_rad.to_degrees() - 10.0).abs() < 1e-9);
        assert!(e.heading_rad.abs() < 1e-12);
        assert!((e.inclination_rad.to_degrees() - 10.0).abs() < 1e-6);
        // Lost truth: NaN, which the RMSE leaves out.
        let nan = [f64::NAN; 4];
        assert!(sample_errors(&truth, &nan).total_rad.is_nan());
        let r = rmse(&[truth, truth], &[nan, truth], &[true, true]).unwrap();
        assert_eq!((r.movement_samples, r.used_samples), (2, 1));
        assert_eq!(r.total_deg, 0.0);
        assert!(rmse(&[truth], &[nan], &[true]).is_none());
        assert!(rmse(&[truth], &[truth], &[false]).is_none());
    }

    const HEADER: &str = "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,mag_x_ut,mag_y_ut,mag_z_ut,opt_qw,opt_qx,opt_qy,opt_qz,movement";

    #[test]
    fn parses_by_header_name_with_nan_truth_and_crlf() {
        // Columns in another order, one extra, CR LF line ends.
        let text = "movement,extra,opt_qz,opt_qy,opt_qx,opt_qw,mag_z_ut,mag_y_ut,mag_x_ut,acc_z_m_s2,acc_y_m_s2,acc_x_m_s2,gyr_z_rad_s,gyr_y_rad_s,gyr_x_rad_s,t_s\r\n\
                    0,7,0,0,0,1,-38,15,0.2,9.9,-0.3,-0.2,0.005,-0.004,-0.001,0\r\n\
                    1,7,nan,nan,nan,nan,-38,15,0.2,9.9,-0.3,-0.2,0.005,-0.004,-0.001,0.0035\r\n";
        let t = parse(text, "t.csv").unwrap();
        assert_eq!(t.t_s, [0.0, 0.0035]);
        assert_eq!(t.gyro_s_rad_s[0], Vector3::new(-0.001, -0.004, 0.005));
        assert_eq!(t.accel_s_m_s2[1], Vector3::new(-0.2, -0.3, 9.9));
        assert_eq!(t.mag_s_ut[0], Vector3::new(0.2, 15.0, -38.0));
        assert_eq!(t.truth_es.as_ref().unwrap()[0], [1.0, 0.0, 0.0, 0.0]);
        assert!(t.truth_es.as_ref().unwrap()[1][0].is_nan());
        assert_eq!(t.movement.unwrap(), [false, true]);
        // Without the truth columns: sensors only.
        let t = parse(
            "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,mag_x_ut,mag_y_ut,mag_z_ut\n0,0,0,0,0,0,9.8,20,0,-40\n",
            "s.csv",
        )
        .unwrap();
        assert!(t.truth_es.is_none() && t.movement.is_none());
    }

    #[test]
    fn bad_input_is_refused_with_file_line_and_column() {
        let row = "0,0,0,0,0,0,9.8,20,0,-40,1,0,0,0,0";
        let err = |text: &str| parse(text, "b.csv").unwrap_err().to_string();
        let e = err(&format!("{}\n{row}\n", HEADER.replace(",mag_y_ut", "")));
        assert!(e.contains("'b.csv'") && e.contains("'mag_y_ut'"), "{e}");
        let e = err(&format!(
            "{HEADER}\n{row}\n{}\n",
            row.replace("9.8", "9,8x")
        ));
        assert!(e.contains("line 3") && e.contains("16 fields"), "{e}");
        let e = err(&format!(
            "{HEADER}\n{row}\n{}\n",
            "0.0035,0,0,0,0,0,abc,20,0,-40,1,0,0,0,0"
        ));
        assert!(
            e.contains("'b.csv' line 3") && e.contains("'acc_z_m_s2'") && e.contains("'abc'"),
            "{e}"
        );
        let e = err(&format!("{HEADER}\n{}\n", row.replace("9.8", "nan")));
        assert!(e.contains("line 2") && e.contains("finite"), "{e}");
        let e = err(&format!("{HEADER}\n{row}\n{row}\n"));
        assert!(e.contains("line 3") && e.contains("'t_s'"), "{e}");
        let e = err(&format!("{HEADER}\n{}\n", &row[..row.len() - 1]));
        assert!(e.contains("line 2") && e.contains("'movement'"), "{e}");
        let e = err(&format!("{HEADER}\n{}2\n", &row[..row.len() - 1]));
        assert!(e.contains("0 or 1"), "{e}");
        assert!(err("").contains("no header"));
        assert!(err(&format!("{HEADER}\n")).contains("no samples"));
        // Half a truth is refused, not ignored.
        let e = err(&format!("{}\n", HEADER.replace(",opt_qy", "")));
        assert!(e.contains("'opt_qy'"), "{e}");
    }
}
