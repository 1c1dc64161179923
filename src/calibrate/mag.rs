//! Hard and soft iron of a 3-axis magnetometer from an ellipsoid fit.
//!
//! Turned through every orientation in a uniform field, an ideal magnetometer's readings lie on
//! a sphere; the vehicle's magnetised parts (hard iron) move its centre, its soft iron and the
//! sensor's own scale and cross-axis errors make it an ellipsoid. The fit finds the quadric
//! `(raw − h)ᵀ M (raw − h) = 1` by linear least squares on
//! `a x² + b y² + c z² + 2f yz + 2g xz + 2h xy + 2p x + 2q y + 2r z = 1`, and gives the unit's
//! calibration ([`MagCalibration`]: `corrected = soft_iron · (raw − hard_iron)`) as
//! `hard_iron = h` and `soft_iron = R · M^½`, the symmetric square root scaled by R = det(M)^(−1/6)
//! so that its determinant is 1: the corrected field has the ellipsoid's mean radius, in the
//! file's unit, and lies on a sphere. Sensor axes throughout (the `[[input]]` keys are applied
//! before `axes`); any unit, kept.

use super::CalibError;
use crate::calibrate::mag_correction::MagCalibration;
use nalgebra::{DMatrix, DVector, Matrix3, SymmetricEigen, Vector3};

/// Fewer readings than this do not fit nine coefficients with any redundancy.
pub const MIN_SAMPLES: usize = 30;
/// The smallest spread of the readings' directions (the least eigenvalue of the covariance of
/// the corrected unit vectors; a full sphere gives 1/3, a level turn, a circle, 0): below it
/// the readings cover too few orientations to tell an ellipsoid from a sphere.
pub const MIN_DIRECTION_SPREAD: f64 = 0.01;

/// The spread of the field's strength over the readings, in the file's unit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    pub mean: f64,
    /// Standard deviation of |B|.
    pub std: f64,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    fn of(magnitudes: impl Iterator<Item = f64>) -> Spread {
        let v: Vec<f64> = magnitudes.collect();
        let n = v.len().max(1) as f64;
        let mean = v.iter().sum::<f64>() / n;
        let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        Spread {
            mean,
            std,
            min: v.iter().cloned().fold(f64::INFINITY, f64::min),
            max: v.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        }
    }
    /// Standard deviation as a percentage of the mean.
    pub fn std_percent(&self) -> f64 {
        100.0 * self.std / self.mean
    }
}

/// A fitted calibration and what it did to the data.
#[derive(Debug, Clone, PartialEq)]
pub struct MagFit {
    pub calibration: MagCalibration,
    /// The corrected field's strength (the ellipsoid's mean radius), file unit.
    pub radius: f64,
    pub samples: usize,
    /// |raw| and |corrected| over the readings.
    pub before: Spread,
    pub after: Spread,
    /// The least eigenvalue of the corrected directions' covariance ([`MIN_DIRECTION_SPREAD`]).
    pub direction_spread: f64,
}

/// Fits hard and soft iron to raw readings (sensor axes, any one unit).
pub fn fit(raw: &[[f64; 3]]) -> Result<MagFit, CalibError> {
    let (v, mean, scale) = centred(raw)?;
    let n = v.len();
    let u: Vec<Vector3<f64>> = v.iter().map(|x| (x - mean) / scale).collect();
    let (quad, lin) = quadric(&u)?;
    let (soft, centre_u, radius) = ellipsoid(quad, lin, scale)?;
    let hard = mean + centre_u * scale;
    let calibration = MagCalibration {
        hard_iron: hard.into(),
        soft_iron: std::array::from_fn(|i| std::array::from_fn(|j| soft[(i, j)])),
    };
    let corrected: Vec<Vector3<f64>> = v.iter().map(|x| soft * (x - hard)).collect();
    let direction_spread = direction_spread(&corrected);
    if direction_spread < MIN_DIRECTION_SPREAD {
        return Err(CalibError::Data(format!(
            "the readings' directions spread {direction_spread:.4} in their narrowest axis (at least {MIN_DIRECTION_SPREAD}; a full sphere 0.333): turn the sensor through every orientation, nose up and down, rolled both ways"
        )));
    }
    let fit = MagFit {
        calibration,
        radius,
        samples: n,
        before: Spread::of(v.iter().map(|x| x.norm())),
        after: Spread::of(corrected.iter().map(|c| c.norm())),
        direction_spread,
    };
    if ![fit.radius, fit.after.std, fit.before.std]
        .iter()
        .all(|x| x.is_finite())
        || fit.calibration.hard_iron.iter().any(|x| !x.is_finite())
    {
        return Err(not_ellipsoid());
    }
    Ok(fit)
}

/// The readings as vectors, their mean and their RMS distance from it.
type Centred = (Vec<Vector3<f64>>, Vector3<f64>, f64);

/// The readings as vectors, with their mean and RMS distance from it (the scale that brings
/// them to order one: the squares of raw counts would ruin the conditioning); refused when too
/// few, not finite, or all the same.
fn centred(raw: &[[f64; 3]]) -> Result<Centred, CalibError> {
    if raw.len() < MIN_SAMPLES {
        return Err(CalibError::Data(format!(
            "{} magnetometer readings: at least {MIN_SAMPLES} are needed, taken while turning the sensor through every orientation",
            raw.len()
        )));
    }
    if raw.iter().flatten().any(|v| !v.is_finite()) {
        return Err(CalibError::Data(
            "a magnetometer reading is not a finite number".into(),
        ));
    }
    let n = raw.len();
    let v: Vec<Vector3<f64>> = raw.iter().map(|r| Vector3::from(*r)).collect();
    let mean = v.iter().sum::<Vector3<f64>>() / n as f64;
    let scale = (v.iter().map(|x| (x - mean).norm_squared()).sum::<f64>() / n as f64).sqrt();
    if scale.is_nan() || scale <= 0.0 {
        return Err(CalibError::Data(
            "every magnetometer reading is the same: the sensor was not turned".into(),
        ));
    }
    Ok((v, mean, scale))
}

/// The quadric uᵀ·Q·u + 2·lᵀ·u = 1 through the centred readings `u` by least squares: (Q, l).
fn quadric(u: &[Vector3<f64>]) -> Result<(Matrix3<f64>, Vector3<f64>), CalibError> {
    let n = u.len();
    let d = DMatrix::from_fn(n, 9, |i, j| {
        let (x, y, z) = (u[i].x, u[i].y, u[i].z);
        match j {
            0 => x * x,
            1 => y * y,
            2 => z * z,
            3 => 2.0 * y * z,
            4 => 2.0 * x * z,
            5 => 2.0 * x * y,
            6 => 2.0 * x,
            7 => 2.0 * y,
            _ => 2.0 * z,
        }
    });
    let svd = d.svd(true, true);
    let s = &svd.singular_values;
    if s.min() < 1e-6 * s.max() {
        return Err(CalibError::Data(
            "the readings cover too few orientations for an ellipsoid (a level turn is a circle): turn the sensor through every orientation, nose up and down, rolled both ways".into(),
        ));
    }
    let coef = svd
        .solve(&DVector::from_element(n, 1.0), 1e-12)
        .map_err(|e| CalibError::Data(format!("least squares failed: {e}")))?;
    let (a, b, c, f, g, h) = (coef[0], coef[1], coef[2], coef[3], coef[4], coef[5]);
    let quad = Matrix3::new(a, h, g, h, b, f, g, f, c);
    let lin = Vector3::new(coef[6], coef[7], coef[8]);
    Ok((quad, lin))
}

/// The quadric (`quad`, `lin`) of readings centred and divided by `scale` as an ellipsoid:
/// the soft-iron matrix (in the file's unit, mapping it onto a sphere of the same volume), the
/// centre (centred units) and the sphere's radius (the file's unit); refused when the quadric is
/// not an ellipsoid.
fn ellipsoid(
    quad: Matrix3<f64>,
    lin: Vector3<f64>,
    scale: f64,
) -> Result<(Matrix3<f64>, Vector3<f64>, f64), CalibError> {
    let inv = quad.try_inverse().ok_or_else(not_ellipsoid)?;
    let centre_u = -(inv * lin);
    let k = 1.0 + centre_u.dot(&(quad * centre_u));
    if k.is_nan() || k <= 0.0 {
        return Err(not_ellipsoid());
    }
    let m_u = quad / k;
    let eig = SymmetricEigen::new(m_u);
    if eig.eigenvalues.iter().any(|&l| l.is_nan() || l <= 0.0) {
        return Err(not_ellipsoid());
    }
    // Back to the file's unit: raw = mean + scale·u, so M_raw = M_u / scale².
    let eigenvalues_raw = eig.eigenvalues / (scale * scale);
    let radius = eigenvalues_raw.iter().product::<f64>().powf(-1.0 / 6.0);
    let sqrt_m = eig.eigenvectors
        * Matrix3::from_diagonal(&eigenvalues_raw.map(f64::sqrt))
        * eig.eigenvectors.transpose();
    Ok((sqrt_m * radius, centre_u, radius))
}

fn not_ellipsoid() -> CalibError {
    CalibError::Data(
        "the readings do not lie on an ellipsoid (the fit is another quadric): a field that changed while recording (a magnet, a motor), or too few orientations".into(),
    )
}

/// How many orientations the corrected readings cover: the least eigenvalue of their
/// directions' covariance (0 for one direction, 1/3 for a full sphere).
fn direction_spread(corrected: &[Vector3<f64>]) -> f64 {
    let n = corrected.len();
    let dirs: Vec<Vector3<f64>> = corrected.iter().map(|c| c / c.norm().max(1e-300)).collect();
    let dir_mean = dirs.iter().sum::<Vector3<f64>>() / n as f64;
    let cov = dirs
        .iter()
        .map(|d| (d - dir_mean) * (d - dir_mean).transpose())
        .sum::<Matrix3<f64>>()
        / n as f64;
    SymmetricEigen::new(cov).eigenvalues.min()
}

/// Reads raw readings from a CSV: columns `mx,my,mz` (any one unit), or BROAD's
/// `mag_x_ut,mag_y_ut,mag_z_ut`, other columns ignored.
pub fn read_raw(path: &std::path::Path) -> Result<Vec<[f64; 3]>, CalibError> {
    let t = super::read_csv(
        path,
        &[
            &["mx", "mag_x_ut", "mag_x"],
            &["my", "mag_y_ut", "mag_y"],
            &["mz", "mag_z_ut", "mag_z"],
        ],
    )?;
    Ok(t.rows.iter().map(|r| [r[0], r[1], r[2]]).collect())
}

/// The `[[input]]` keys of a fit, TOML, to paste into the magnetometer's table.
pub fn snippet(fit: &MagFit, source: &str) -> String {
    let c = &fit.calibration;
    let row = |r: &[f64; 3]| format!("[{:.6}, {:.6}, {:.6}]", r[0], r[1], r[2]);
    format!(
        "# sans calibrate mag {source}: {} readings; |B| {:.3} ± {:.3} ({:.2} %) before, {:.3} ± {:.3} ({:.2} %) after, in the file's unit\n\
         # Paste into the magnetometer's [[input]] table (sensor axes; corrected = soft_iron · (raw − hard_iron)):\n\
         hard_iron = {}\n\
         soft_iron = [{}, {}, {}]\n",
        fit.samples,
        fit.before.mean,
        fit.before.std,
        fit.before.std_percent(),
        fit.after.mean,
        fit.after.std,
        fit.after.std_percent(),
        row(&c.hard_iron),
        row(&c.soft_iron[0]),
        row(&c.soft_iron[1]),
        row(&c.soft_iron[2]),
    )
}
