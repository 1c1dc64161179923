//! The compass deviation table from a swing or from GPS course over ground.
//!
//! Sign and argument, as [`crate::estimator::compass::DeviationTable`] applies them:
//! **magnetic heading = compass reading + deviation(compass reading)**, degrees clockwise. The
//! deviation is fitted as the classic compass-adjuster's series of the reading ψ,
//!
//! ```text
//! deviation(ψ) = A + B sin ψ + C cos ψ + D sin 2ψ + E cos 2ψ
//! ```
//!
//! (A: a constant offset, the compass turned in its mount; B, C: the first harmonic, hard iron
//! of the vehicle; D, E: the second, its soft iron), by least squares, then sampled every 10°
//! into `SANS_DEV_000` .. `SANS_DEV_350`. Five coefficients from 36 or more readings average the
//! reference's own error (the paper's transit: 0.5°) instead of copying it into the table, and
//! a heading the swing missed gets the series' value rather than a straight line across the gap.

use super::{rms_max, CalibError};
use crate::estimator::angles::wrap_pi;
use crate::estimator::compass::{wmm_declination_rad, DeviationTable};
use crate::measurement::{HeadingNorth, Measurement, Sample};
use crate::params::{deviation_name, Params, DEVIATION_ENTRIES, DEVIATION_STEP_DEG};
use crate::replay::Log;
use nalgebra::{DMatrix, DVector};

/// Fewer points than this cannot fit five coefficients with any redundancy.
pub const MIN_POINTS: usize = 8;
/// The largest gap between fitted compass readings, degrees: the second harmonic has a period
/// of 180°, and across a wider gap the series is a guess (the paper swung every 10°).
pub const MAX_GAP_DEG: f64 = 60.0;
/// A single reading further than this from its reference is not deviation but a mistake (true
/// against magnetic, the columns swapped, a compass mounted backwards); the table's own range
/// is ±30°.
pub const MAX_DEVIATION_DEG: f64 = 30.0;

/// One comparison: what the compass read and the magnetic heading it should have read, degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pair {
    pub compass_deg: f64,
    pub magnetic_deg: f64,
}

impl Pair {
    /// magnetic − reading, wrapped to ±180°: the deviation this pair measured, degrees.
    pub fn deviation_deg(&self) -> f64 {
        wrap_pi((self.magnetic_deg - self.compass_deg).to_radians()).to_degrees()
    }
}

/// The series' coefficients, degrees of deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coefficients {
    pub a_deg: f64,
    pub b_deg: f64,
    pub c_deg: f64,
    pub d_deg: f64,
    pub e_deg: f64,
}

impl Coefficients {
    /// Deviation, degrees, at a compass reading in degrees.
    pub fn deviation_deg(&self, reading_deg: f64) -> f64 {
        let p = reading_deg.to_radians();
        self.a_deg
            + self.b_deg * p.sin()
            + self.c_deg * p.cos()
            + self.d_deg * (2.0 * p).sin()
            + self.e_deg * (2.0 * p).cos()
    }

    /// The table the unit interpolates: the series at 0°, 10°, ..., 350°.
    pub fn table_deg(&self) -> [f64; DEVIATION_ENTRIES] {
        std::array::from_fn(|i| self.deviation_deg((i * DEVIATION_STEP_DEG) as f64))
    }
}

/// Residuals of the points in one 10° sector of compass reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SectorResidual {
    /// The sector's start, degrees of reading (0, 10, ..., 350).
    pub from_deg: f64,
    pub points: usize,
    /// Mean of (magnetic − reading) over its points: the error without a table, degrees.
    pub before_deg: f64,
    /// Mean of (magnetic − corrected reading) with the fitted table, degrees.
    pub after_deg: f64,
}

/// A fitted deviation table and how well it explains its data.
#[derive(Debug, Clone, PartialEq)]
pub struct CompassFit {
    pub coefficients: Coefficients,
    /// `SANS_DEV_000` .. `SANS_DEV_350`, degrees.
    pub table_deg: [f64; DEVIATION_ENTRIES],
    pub points: usize,
    /// RMS and largest |magnetic − reading| over the points: the error without a table, degrees.
    pub before_rms_deg: f64,
    pub before_max_deg: f64,
    /// The same after the table as the unit applies it (linear between entries), degrees.
    pub after_rms_deg: f64,
    pub after_max_deg: f64,
    /// The largest gap between the fitted readings, degrees.
    pub largest_gap_deg: f64,
    /// The sectors with points, in order of reading.
    pub sectors: Vec<SectorResidual>,
}

impl CompassFit {
    /// The parameters that load this table: SANS_DEV_EN = 1 and the 36 entries, degrees, to
    /// 0.001°.
    pub fn params(&self) -> Vec<(String, f64)> {
        let mut p = vec![("SANS_DEV_EN".to_string(), 1.0)];
        for (i, d) in self.table_deg.iter().enumerate() {
            p.push((deviation_name(i).to_string(), (d * 1000.0).round() / 1000.0));
        }
        p
    }
}

/// Largest circular gap, degrees, between the readings (360 for fewer than one).
fn largest_gap_deg(readings_deg: &[f64]) -> f64 {
    let mut r: Vec<f64> = readings_deg.iter().map(|d| d.rem_euclid(360.0)).collect();
    if r.is_empty() {
        return 360.0;
    }
    r.sort_by(f64::total_cmp);
    let wrap = r[0] + 360.0 - r[r.len() - 1];
    r.windows(2).map(|w| w[1] - w[0]).fold(wrap, f64::max)
}

/// Fits the deviation series to the pairs by least squares and samples it into the table.
/// Refused: fewer than [`MIN_POINTS`], a gap in the readings wider than [`MAX_GAP_DEG`], a pair
/// that disagrees by more than [`MAX_DEVIATION_DEG`], a table entry beyond ±30°.
pub fn fit(pairs: &[Pair]) -> Result<CompassFit, CalibError> {
    let gap = check_pairs(pairs)?;
    let coefficients = least_squares(pairs)?;
    let table_deg = coefficients.table_deg();
    check_table(&table_deg)?;
    let table = DeviationTable::from_degrees(&table_deg);
    let after = |p: &Pair| {
        let corrected = table.correct(p.compass_deg.to_radians()).to_degrees();
        wrap_pi((p.magnetic_deg - corrected).to_radians()).to_degrees()
    };
    let (before_rms_deg, before_max_deg) = rms_max(pairs.iter().map(Pair::deviation_deg));
    let (after_rms_deg, after_max_deg) = rms_max(pairs.iter().map(after));
    Ok(CompassFit {
        coefficients,
        table_deg,
        points: pairs.len(),
        before_rms_deg,
        before_max_deg,
        after_rms_deg,
        after_max_deg,
        largest_gap_deg: gap,
        sectors: sector_residuals(pairs, after),
    })
}

/// The refusals before a fit (too few pairs, one not finite or too far apart, a gap in the
/// readings too wide); the largest gap in the readings, degrees, when none applies.
fn check_pairs(pairs: &[Pair]) -> Result<f64, CalibError> {
    if pairs.len() < MIN_POINTS {
        return Err(CalibError::Data(format!(
            "{} points (swing readings, or for --from-gps 10° sectors with enough pairs): at least {MIN_POINTS} are needed, over all headings (the paper swung the compass through 360° every 10°: 36)",
            pairs.len()
        )));
    }
    if let Some(p) = pairs
        .iter()
        .find(|p| !(p.compass_deg.is_finite() && p.magnetic_deg.is_finite()))
    {
        return Err(CalibError::Data(format!(
            "a reading is not a finite number: compass {}, reference {}",
            p.compass_deg, p.magnetic_deg
        )));
    }
    if let Some(p) = pairs
        .iter()
        .find(|p| p.deviation_deg().abs() > MAX_DEVIATION_DEG)
    {
        return Err(CalibError::Data(format!(
            "at compass reading {:.1}° the reference says {:.1}°, {:.1}° apart: more than the {MAX_DEVIATION_DEG}° a deviation table holds (reference true instead of magnetic? columns swapped? compass mounted backwards?)",
            p.compass_deg,
            p.magnetic_deg,
            p.deviation_deg()
        )));
    }
    let readings: Vec<f64> = pairs.iter().map(|p| p.compass_deg).collect();
    let gap = largest_gap_deg(&readings);
    if gap > MAX_GAP_DEG {
        return Err(CalibError::Data(format!(
            "the compass readings leave a gap of {gap:.0}° (at most {MAX_GAP_DEG:.0}°): swing through every heading, or for --from-gps run on more headings"
        )));
    }
    Ok(gap)
}

/// The deviation series' coefficients by least squares (SVD), refused when the readings do
/// not determine them.
fn least_squares(pairs: &[Pair]) -> Result<Coefficients, CalibError> {
    let n = pairs.len();
    let x = DMatrix::from_fn(n, 5, |i, j| {
        let p = pairs[i].compass_deg.to_radians();
        match j {
            0 => 1.0,
            1 => p.sin(),
            2 => p.cos(),
            3 => (2.0 * p).sin(),
            _ => (2.0 * p).cos(),
        }
    });
    let y = DVector::from_iterator(n, pairs.iter().map(Pair::deviation_deg));
    let svd = x.svd(true, true);
    // With the gap check passed the columns are independent; a tiny singular value would still
    // mean a coefficient the data do not determine.
    let s = &svd.singular_values;
    if s.min() < 1e-6 * s.max() {
        return Err(CalibError::Data(
            "the readings do not determine the deviation series (too few distinct headings)".into(),
        ));
    }
    let beta = svd
        .solve(&y, 1e-12)
        .map_err(|e| CalibError::Data(format!("least squares failed: {e}")))?;
    Ok(Coefficients {
        a_deg: beta[0],
        b_deg: beta[1],
        c_deg: beta[2],
        d_deg: beta[3],
        e_deg: beta[4],
    })
}

/// A table entry beyond ±[`MAX_DEVIATION_DEG`] refused: such data are not compass deviation.
fn check_table(table_deg: &[f64]) -> Result<(), CalibError> {
    if let Some((i, d)) = table_deg
        .iter()
        .enumerate()
        .find(|(_, d)| d.abs() > MAX_DEVIATION_DEG)
    {
        return Err(CalibError::Data(format!(
            "the fitted deviation at {}° is {d:.1}°, beyond the table's ±{MAX_DEVIATION_DEG}°: the data do not look like compass deviation",
            i * DEVIATION_STEP_DEG
        )));
    }
    Ok(())
}

/// The mean deviation before and after the correction (`after`) in each 10° sector of the
/// compass reading that holds a pair.
fn sector_residuals(pairs: &[Pair], after: impl Fn(&Pair) -> f64) -> Vec<SectorResidual> {
    let mut sums = [(0usize, 0.0, 0.0); DEVIATION_ENTRIES];
    for p in pairs {
        let i = ((p.compass_deg.rem_euclid(360.0) / DEVIATION_STEP_DEG as f64) as usize)
            .min(DEVIATION_ENTRIES - 1);
        sums[i].0 += 1;
        sums[i].1 += p.deviation_deg();
        sums[i].2 += after(p);
    }
    sums.iter()
        .enumerate()
        .filter(|(_, s)| s.0 > 0)
        .map(|(i, s)| SectorResidual {
            from_deg: (i * DEVIATION_STEP_DEG) as f64,
            points: s.0,
            before_deg: s.1 / s.0 as f64,
            after_deg: s.2 / s.0 as f64,
        })
        .collect()
}

/// A swing: the CSV columns `reference_deg` (the magnetic heading of the reference, a transit
/// or a pelorus sight, degrees) and `compass_deg` (what the compass read, degrees), one row per
/// heading, other columns ignored.
pub fn read_swing(path: &std::path::Path) -> Result<Vec<Pair>, CalibError> {
    let t = super::read_csv(path, &[&["reference_deg"], &["compass_deg"]])?;
    Ok(t.rows
        .iter()
        .map(|r| Pair {
            magnetic_deg: r[0],
            compass_deg: r[1],
        })
        .collect())
}

/// How compass readings are paired with GPS course over ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsOptions {
    /// Fixes slower than this over ground are not used, m/s: at a walk COG is noise.
    pub min_speed_m_s: f64,
    /// Fixes where the course turns faster than this are not used, deg/s (measured from the
    /// previous fix): in a turn COG lags the heading and the vehicle skids.
    pub max_turn_deg_s: f64,
    /// A compass reading further than this from the fix in time is not its pair, s.
    pub max_dt_s: f64,
    /// The magnetic declination, degrees east; `None`: the reading's own variation (NMEA HDG),
    /// else the World Magnetic Model at the fix's position and date.
    pub declination_deg: Option<f64>,
    /// 10° sectors with fewer pairs than this are left out of the fit.
    pub min_per_sector: usize,
}

impl Default for GpsOptions {
    fn default() -> Self {
        GpsOptions {
            min_speed_m_s: 1.0,
            max_turn_deg_s: 3.0,
            max_dt_s: 0.5,
            declination_deg: None,
            min_per_sector: 5,
        }
    }
}

/// What the pairing of a log found.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GpsPairing {
    pub fixes: usize,
    pub with_course: usize,
    pub fast_enough: usize,
    pub steady: usize,
    /// Steady fixes with a compass reading close enough in time: the pairs.
    pub paired: usize,
    /// Compass readings of any north, and those already magnetic or true (not fitted).
    pub headings: usize,
    pub headings_not_compass: usize,
    /// Sectors of 10° with at least `min_per_sector` pairs, each one point of the fit.
    pub sectors_used: usize,
}

struct Fix {
    t_s: f64,
    cog_deg: f64,
    sog_m_s: f64,
    lat_deg: f64,
    lon_deg: f64,
    utc_s: Option<f64>,
}

/// Pairs a log's compass readings with its GPS course over ground: each steady fix at speed
/// with the compass reading nearest in time; magnetic reference = COG − declination. Then one
/// point per 10° sector of reading (the mean reading and the mean deviation of its pairs), so
/// that the long straight legs of a survey do not outweigh the headings it crossed briefly.
///
/// COG is the track over ground: leeway (wind) and the current's set both turn it away from
/// the heading, and the fit takes that as deviation. Use runs in calm water, at speed.
pub fn pairs_from_log(
    log: &Log,
    params: &Params,
    opts: &GpsOptions,
) -> Result<(Vec<Pair>, GpsPairing), CalibError> {
    let measurements = super::log_measurements(log, params);
    let mut stats = GpsPairing::default();
    let (fixes, mut headings) = fixes_and_readings(&measurements, &mut stats);
    if headings.is_empty() {
        return Err(CalibError::Data(format!(
            "the log has no compass readings to calibrate ({} heading readings, {} of them already magnetic or true: HDT, or HDG with its deviation field; a magnetometer is calibrated with `sans calibrate mag`)",
            stats.headings, stats.headings_not_compass
        )));
    }
    if fixes.is_empty() {
        return Err(CalibError::Data(format!(
            "the log has no GPS fixes with course and speed over ground ({} fixes; NMEA: RMC or VTG give them)",
            stats.fixes
        )));
    }
    headings.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut pairs = Vec::new();
    let mut no_date = false;
    for (k, f) in fixes.iter().enumerate() {
        if f.sog_m_s < opts.min_speed_m_s {
            continue;
        }
        stats.fast_enough += 1;
        if !steady(&fixes, k, opts) {
            continue;
        }
        stats.steady += 1;
        let Some(&(t_h, reading_deg, variation_deg)) = nearest_reading(&headings, f.t_s) else {
            continue;
        };
        if (t_h - f.t_s).abs() > opts.max_dt_s {
            continue;
        }
        let Some(decl_deg) = declination_deg(log, f, opts, variation_deg) else {
            no_date = true;
            continue;
        };
        stats.paired += 1;
        pairs.push(Pair {
            compass_deg: reading_deg,
            magnetic_deg: (f.cog_deg - decl_deg).rem_euclid(360.0),
        });
    }
    if pairs.is_empty() {
        return Err(no_pairs(&stats, opts, no_date));
    }
    // Outliers first (a gust, a wave): a pair more than MAX_DEVIATION_DEG away says nothing
    // about deviation.
    pairs.retain(|p| p.deviation_deg().abs() <= MAX_DEVIATION_DEG);
    let points = sector_means(&pairs, opts.min_per_sector);
    stats.sectors_used = points.len();
    Ok((points, stats))
}

/// A compass reading: (t_s, reading deg, variation deg).
type Reading = (f64, f64, Option<f64>);

/// The log's fixes with course and speed, and its compass readings (not the magnetic or true
/// headings), counted into `stats`.
fn fixes_and_readings(
    measurements: &[Measurement],
    stats: &mut GpsPairing,
) -> (Vec<Fix>, Vec<Reading>) {
    let mut fixes = Vec::new();
    let mut headings = Vec::new();
    for m in measurements {
        match &m.sample {
            Sample::Gps(f) => {
                stats.fixes += 1;
                if let (Some(c), Some(s)) = (f.cog_rad, f.sog_m_s) {
                    stats.with_course += 1;
                    fixes.push(Fix {
                        t_s: m.t_s,
                        cog_deg: c.to_degrees(),
                        sog_m_s: s,
                        lat_deg: f.lat_deg,
                        lon_deg: f.lon_deg,
                        utc_s: f.utc_unix_s,
                    });
                }
            }
            Sample::Compass(c) => {
                stats.headings += 1;
                if c.north == HeadingNorth::Compass && c.heading_rad.is_finite() {
                    headings.push((
                        m.t_s,
                        c.heading_rad.to_degrees().rem_euclid(360.0),
                        c.variation_rad.map(f64::to_degrees),
                    ));
                } else {
                    stats.headings_not_compass += 1;
                }
            }
            _ => {}
        }
    }
    (fixes, headings)
}

/// Whether fix `k` is steady: the course from the previous fix (within 5 s, itself at speed)
/// turns slowly enough.
fn steady(fixes: &[Fix], k: usize, opts: &GpsOptions) -> bool {
    let f = &fixes[k];
    k > 0 && {
        let p = &fixes[k - 1];
        let dt = f.t_s - p.t_s;
        dt > 0.0
            && dt <= 5.0
            && p.sog_m_s >= opts.min_speed_m_s
            && (wrap_pi((f.cog_deg - p.cog_deg).to_radians()).to_degrees() / dt).abs()
                <= opts.max_turn_deg_s
    }
}

/// The compass reading nearest in time to `t_s` (`headings` sorted by time).
fn nearest_reading(headings: &[Reading], t_s: f64) -> Option<&Reading> {
    let i = headings.partition_point(|h| h.0 < t_s);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|j| headings.get(j))
        .min_by(|a, b| (a.0 - t_s).abs().total_cmp(&(b.0 - t_s).abs()))
}

/// The declination at fix `f`, degrees: the one given, else the reading's variation, else the
/// World Magnetic Model's at the fix's date (`None` without a date).
fn declination_deg(
    log: &Log,
    f: &Fix,
    opts: &GpsOptions,
    variation_deg: Option<f64>,
) -> Option<f64> {
    let utc = f.utc_s.or(log.utc_at_t0_s.map(|u| u + f.t_s));
    match (opts.declination_deg, variation_deg) {
        (Some(d), _) => Some(d),
        (None, Some(v)) => Some(v),
        (None, None) => utc
            .and_then(|u| wmm_declination_rad(f.lat_deg, f.lon_deg, 0.0, u))
            .map(f64::to_degrees),
    }
}

/// Why no pair was made: no date for the declination, or the counts of each step.
fn no_pairs(stats: &GpsPairing, opts: &GpsOptions, no_date: bool) -> CalibError {
    CalibError::Data(if no_date {
        "no date for the World Magnetic Model's declination (the log has no UTC date): give --decl-deg".to_string()
    } else {
        format!(
            "no compass reading pairs with a steady fix at speed: {} fixes with course, {} at {} m/s or more, {} steady (turning at most {} deg/s), none with a compass reading within {} s",
            stats.with_course, stats.fast_enough, opts.min_speed_m_s, stats.steady, opts.max_turn_deg_s, opts.max_dt_s
        )
    })
}

/// One point per 10° sector of reading with at least `min_per_sector` pairs: the mean reading
/// and the mean deviation of its pairs.
fn sector_means(pairs: &[Pair], min_per_sector: usize) -> Vec<Pair> {
    let mut sectors = vec![Vec::new(); DEVIATION_ENTRIES];
    for p in pairs {
        let i = ((p.compass_deg / DEVIATION_STEP_DEG as f64) as usize).min(DEVIATION_ENTRIES - 1);
        sectors[i].push(*p);
    }
    sectors
        .iter()
        .filter(|s| s.len() >= min_per_sector.max(1))
        .map(|s| {
            // Circular means: a sector never straddles 0°, but a mean deviation stays small.
            let n = s.len() as f64;
            let (sin, cos) = s.iter().fold((0.0, 0.0), |(a, b), p| {
                let r = p.compass_deg.to_radians();
                (a + r.sin(), b + r.cos())
            });
            let reading = sin.atan2(cos).to_degrees().rem_euclid(360.0);
            let dev = s.iter().map(Pair::deviation_deg).sum::<f64>() / n;
            Pair {
                compass_deg: reading,
                magnetic_deg: reading + dev,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gap_is_circular() {
        assert_eq!(largest_gap_deg(&[350.0, 10.0, 180.0]), 170.0);
        assert_eq!(largest_gap_deg(&[0.0, 90.0, 180.0, 270.0]), 90.0);
        assert_eq!(largest_gap_deg(&[]), 360.0);
    }

    #[test]
    fn exact_series_is_recovered_exactly() {
        let c = Coefficients {
            a_deg: 0.5,
            b_deg: -2.0,
            c_deg: 1.5,
            d_deg: 0.7,
            e_deg: -0.4,
        };
        let pairs: Vec<Pair> = (0..36)
            .map(|i| {
                let r = i as f64 * 10.0 + 3.0;
                Pair {
                    compass_deg: r,
                    magnetic_deg: r + c.deviation_deg(r),
                }
            })
            .collect();
        let f = fit(&pairs).unwrap();
        assert!((f.coefficients.b_deg - c.b_deg).abs() < 1e-9);
        assert!((f.coefficients.e_deg - c.e_deg).abs() < 1e-9);
        assert!(f.after_rms_deg < 0.05 && f.before_rms_deg > 1.5, "{f:?}");
    }
}
