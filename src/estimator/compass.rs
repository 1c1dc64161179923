//! Compass corrections: the heading-dependent deviation table (the paper's fix after its
//! Fig. 11) and the magnetic declination (15° at Monterey in the paper; here from the World
//! Magnetic Model or a parameter).

use super::angles::wrap_2pi;
use crate::params::{DEVIATION_ENTRIES, DEVIATION_STEP_DEG};
use world_magnetic_model::time::Date;
use world_magnetic_model::uom::si::angle::degree;
use world_magnetic_model::uom::si::f32::{Angle, Length};
use world_magnetic_model::uom::si::length::meter;
use world_magnetic_model::GeomagneticField;

/// Deviation as a function of the compass reading, sampled every 10° and interpolated linearly,
/// wrapping from 350° back to 0°. Sign: magnetic heading = reading + deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviationTable {
    /// Deviation, rad, at readings 0°, 10°, ..., 350°.
    pub entries_rad: [f64; DEVIATION_ENTRIES],
}

impl DeviationTable {
    pub fn zero() -> Self {
        DeviationTable {
            entries_rad: [0.0; DEVIATION_ENTRIES],
        }
    }

    pub fn from_degrees(entries_deg: &[f64; DEVIATION_ENTRIES]) -> Self {
        let mut entries_rad = [0.0; DEVIATION_ENTRIES];
        for (r, d) in entries_rad.iter_mut().zip(entries_deg) {
            *r = d.to_radians();
        }
        DeviationTable { entries_rad }
    }

    /// Deviation, rad, at a compass reading (rad, any value: it is wrapped first).
    pub fn deviation_rad(&self, reading_rad: f64) -> f64 {
        let step = (DEVIATION_STEP_DEG as f64).to_radians();
        let x = wrap_2pi(reading_rad) / step;
        // wrap_2pi gives [0, 2π), so x is in [0, 36); the float can still round up to 36.0.
        let i = (x.floor() as usize).min(DEVIATION_ENTRIES - 1);
        let frac = (x - i as f64).clamp(0.0, 1.0);
        let a = self.entries_rad[i];
        let b = self.entries_rad[(i + 1) % DEVIATION_ENTRIES];
        a + (b - a) * frac
    }

    /// Magnetic heading, rad in [0, 2π), from a compass reading.
    pub fn correct(&self, reading_rad: f64) -> f64 {
        wrap_2pi(reading_rad + self.deviation_rad(reading_rad))
    }
}

/// Days from the Julian day number epoch to 1970-01-01.
const UNIX_EPOCH_JULIAN_DAY: i64 = 2_440_588;

/// Magnetic declination (east positive), rad, from the World Magnetic Model at a WGS-84 point
/// and a UTC time (seconds since 1970). `None` where the model has no answer (a date outside the
/// bundled models' validity, a height outside −1 km to 850 km).
pub fn wmm_declination_rad(lat_deg: f64, lon_deg: f64, alt_m: f64, utc_unix_s: f64) -> Option<f64> {
    if !(utc_unix_s.is_finite() && lat_deg.is_finite() && lon_deg.is_finite() && alt_m.is_finite())
    {
        return None;
    }
    let day = (utc_unix_s / 86_400.0).floor() as i64 + UNIX_EPOCH_JULIAN_DAY;
    let date = Date::from_julian_day(i32::try_from(day).ok()?).ok()?;
    let field = GeomagneticField::new(
        Length::new::<meter>(alt_m as f32),
        Angle::new::<degree>(lat_deg as f32),
        Angle::new::<degree>(lon_deg as f32),
        date,
    )
    .ok()?;
    let d = field.declination().get::<degree>() as f64;
    d.is_finite().then(|| d.to_radians())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_linearly_and_wraps_past_350() {
        let mut deg = [0.0; DEVIATION_ENTRIES];
        deg[0] = 2.0;
        deg[1] = 4.0;
        deg[35] = -2.0;
        let t = DeviationTable::from_degrees(&deg);
        let at = |h: f64| t.deviation_rad(h.to_radians()).to_degrees();
        assert!((at(5.0) - 3.0).abs() < 1e-9);
        assert!((at(355.0) - 0.0).abs() < 1e-9);
        assert!((at(-5.0) - 0.0).abs() < 1e-9);
        assert!((at(360.0) - 2.0).abs() < 1e-9);
        assert!((at(720.0 + 10.0) - 4.0).abs() < 1e-9);
        // 359.9° reads 1.96° short: the corrected heading wraps past north to 1.86°, not 361.86°.
        let c = t.correct(359.9_f64.to_radians()).to_degrees();
        assert!((c - 1.86).abs() < 1e-9, "{c}");
    }

    #[test]
    fn wmm_declination_at_monterey_is_east_and_about_12_degrees() {
        // 2026-12-01 00:00 UTC.
        let t = 1_796_083_200.0;
        let d = wmm_declination_rad(36.6, -121.9, 0.0, t)
            .unwrap()
            .to_degrees();
        assert!(d > 11.0 && d < 14.0, "{d}");
        assert!(wmm_declination_rad(36.6, -121.9, 0.0, f64::NAN).is_none());
        // 1999 is before the bundled models.
        assert!(wmm_declination_rad(36.6, -121.9, 0.0, 930_000_000.0).is_none());
    }
}
