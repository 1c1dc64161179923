//! Magnetometer calibration and tilt-compensated heading: PURE arithmetic on a field vector.
//!
//! Frames: body FRD (x forward, y right, z down), NED; angles in radians; roll right side down
//! positive, pitch nose up positive, heading clockwise from magnetic north (the yaw of the
//! ZYX Euler angles, as [`crate::measurement`] uses them). Any one unit of field throughout
//! (µT, gauss): nothing here depends on it.

use nalgebra::{Matrix3, Rotation3, Vector3};
use std::f64::consts::TAU;

/// A horizontal field smaller than this fraction of the field's magnitude gives no heading
/// (an inclination steeper than 89.94°, or no field at all): its direction is noise's.
pub const MIN_HORIZONTAL_RATIO: f64 = 1e-3;

/// A hard- and soft-iron calibration: `corrected = soft_iron · (raw − hard_iron)`.
///
/// `hard_iron` is the offset of the field the vehicle's own magnetised parts add, in the
/// magnetometer's unit; `soft_iron` (row-major, `soft_iron[row][column]`) undoes the
/// distortion of the Earth's field by the vehicle's soft iron and the sensor's own scale and
/// cross-axis errors (the matrix an ellipsoid fit gives). The default changes nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagCalibration {
    pub hard_iron: [f64; 3],
    pub soft_iron: [[f64; 3]; 3],
}

impl Default for MagCalibration {
    fn default() -> Self {
        Self {
            hard_iron: [0.0; 3],
            soft_iron: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        }
    }
}

impl MagCalibration {
    /// The corrected field of a raw reading, same axes and unit.
    pub fn apply(&self, raw: [f64; 3]) -> [f64; 3] {
        let s = &self.soft_iron;
        let soft = Matrix3::new(
            s[0][0], s[0][1], s[0][2], //
            s[1][0], s[1][1], s[1][2], //
            s[2][0], s[2][1], s[2][2],
        );
        let corrected = soft * (Vector3::from(raw) - Vector3::from(self.hard_iron));
        corrected.into()
    }
}

/// Magnetic heading, rad in [0, 2π), clockwise from magnetic north, of a field measured in
/// body FRD axes when the body is at the given roll and pitch.
///
/// The field is levelled, rotated back by roll then pitch (`R_y(pitch) · R_x(roll) · m`), into
/// the frame that differs from NED only by the heading ψ; there the field is
/// (H cos ψ, −H sin ψ, Z), H its horizontal strength, so ψ = atan2(−y, x). `None` when a value
/// is not finite or the horizontal field is too small ([`MIN_HORIZONTAL_RATIO`]).
pub fn tilt_compensated_heading_rad(
    field_body: [f64; 3],
    roll_rad: f64,
    pitch_rad: f64,
) -> Option<f64> {
    if !(field_body.iter().all(|v| v.is_finite()) && roll_rad.is_finite() && pitch_rad.is_finite())
    {
        return None;
    }
    let m = Vector3::from(field_body);
    // nalgebra's Euler angles are ZYX: from_euler_angles(r, p, y) = R_z(y) · R_y(p) · R_x(r),
    // body to navigation; with yaw 0 it is the levelling rotation.
    let level = Rotation3::from_euler_angles(roll_rad, pitch_rad, 0.0) * m;
    let horizontal = level.x.hypot(level.y);
    if horizontal <= MIN_HORIZONTAL_RATIO * m.norm() {
        return None;
    }
    let heading = (-level.y).atan2(level.x).rem_euclid(TAU);
    // rem_euclid of a tiny negative angle rounds to 2π itself, outside [0, 2π).
    Some(if heading >= TAU { 0.0 } else { heading })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The field of 20 µT to magnetic north and 45 µT down (inclination 66°, as in Europe),
    /// as a magnetometer in body axes reads it at the given attitude.
    fn body_field(roll_deg: f64, pitch_deg: f64, yaw_deg: f64) -> [f64; 3] {
        let ned = Vector3::new(20.0, 0.0, 45.0);
        let body_to_ned = Rotation3::from_euler_angles(
            roll_deg.to_radians(),
            pitch_deg.to_radians(),
            yaw_deg.to_radians(),
        );
        (body_to_ned.inverse() * ned).into()
    }

    fn angle_diff(a: f64, b: f64) -> f64 {
        (a - b + std::f64::consts::PI).rem_euclid(TAU) - std::f64::consts::PI
    }

    #[test]
    fn heading_is_recovered_at_many_attitudes() {
        let attitudes = [
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 90.0),
            (0.0, 0.0, 180.0),
            (0.0, 0.0, 270.0),
            (30.0, -20.0, 300.0),
            (-45.0, 10.0, 45.0),
            (10.0, 60.0, 135.0),
            (170.0, 5.0, 200.0),
            (-25.0, -80.0, 10.0),
            (5.0, 3.0, 359.9),
        ];
        for (r, p, y) in attitudes {
            let h =
                tilt_compensated_heading_rad(body_field(r, p, y), r.to_radians(), p.to_radians())
                    .unwrap_or_else(|| panic!("{r} {p} {y}"));
            assert!((0.0..TAU).contains(&h), "{h}");
            assert!(
                angle_diff(h, y.to_radians()).abs() < 1e-9,
                "roll {r} pitch {p} yaw {y}: {}",
                h.to_degrees()
            );
        }
    }

    #[test]
    fn a_known_case_by_hand() {
        // Level, nose east (yaw 90°): north is to the left, so the field reads −20 µT on y.
        let m = body_field(0.0, 0.0, 90.0);
        assert!((m[0]).abs() < 1e-12 && (m[1] + 20.0).abs() < 1e-12 && (m[2] - 45.0).abs() < 1e-12);
        let h = tilt_compensated_heading_rad([0.0, -20.0, 45.0], 0.0, 0.0).unwrap();
        assert!((h - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        // Ignoring the tilt would be wrong by degrees: roll 30°, pitch −20°, yaw 300°.
        let tilted = body_field(30.0, -20.0, 300.0);
        let untilted = tilt_compensated_heading_rad(tilted, 0.0, 0.0).unwrap();
        assert!(angle_diff(untilted, 300f64.to_radians()).abs() > 5f64.to_radians());
    }

    #[test]
    fn heading_just_west_of_north_stays_below_two_pi() {
        let h = tilt_compensated_heading_rad([20.0, 1e-15, 45.0], 0.0, 0.0).unwrap();
        assert!((0.0..TAU).contains(&h), "{h}");
        let h = tilt_compensated_heading_rad([20.0, -0.0, 45.0], 0.0, 0.0).unwrap();
        assert_eq!(h, 0.0);
    }

    #[test]
    fn no_heading_without_a_horizontal_field_or_with_nan() {
        // At the magnetic pole (all vertical), and no field.
        assert_eq!(
            tilt_compensated_heading_rad([0.0, 0.0, 50.0], 0.0, 0.0),
            None
        );
        assert_eq!(tilt_compensated_heading_rad([0.0; 3], 0.0, 0.0), None);
        // A vertical field seen at a tilt is still vertical once levelled.
        let pole: [f64; 3] = (Rotation3::from_euler_angles(0.3, 0.1, 1.0).inverse()
            * Vector3::new(0.0, 0.0, 50.0))
        .into();
        assert_eq!(tilt_compensated_heading_rad(pole, 0.3, 0.1), None);
        assert_eq!(
            tilt_compensated_heading_rad([f64::NAN, 0.0, 45.0], 0.0, 0.0),
            None
        );
        assert_eq!(
            tilt_compensated_heading_rad([20.0, 0.0, 45.0], f64::INFINITY, 0.0),
            None
        );
        assert_eq!(
            tilt_compensated_heading_rad([20.0, 0.0, 45.0], 0.0, f64::NAN),
            None
        );
    }

    #[test]
    fn default_calibration_changes_nothing() {
        let raw = [12.5, -3.25, 40.0];
        assert_eq!(MagCalibration::default().apply(raw), raw);
    }

    #[test]
    fn calibration_undoes_a_known_hard_and_soft_iron_distortion() {
        // The vehicle adds 7, −4, 2.5 µT and its soft iron scales and skews the field by D.
        let d = Matrix3::new(1.2, 0.05, -0.02, 0.05, 0.9, 0.03, -0.02, 0.03, 1.05);
        let hard = Vector3::new(7.0, -4.0, 2.5);
        let inv = d.try_inverse().unwrap();
        let cal = MagCalibration {
            hard_iron: hard.into(),
            soft_iron: [
                [inv[(0, 0)], inv[(0, 1)], inv[(0, 2)]],
                [inv[(1, 0)], inv[(1, 1)], inv[(1, 2)]],
                [inv[(2, 0)], inv[(2, 1)], inv[(2, 2)]],
            ],
        };
        for (r, p, y) in [(0.0, 0.0, 0.0), (30.0, -20.0, 300.0), (-10.0, 15.0, 123.0)] {
            let truth = Vector3::from(body_field(r, p, y));
            let raw: [f64; 3] = (d * truth + hard).into();
            let corrected = cal.apply(raw);
            for k in 0..3 {
                assert!(
                    (corrected[k] - truth[k]).abs() < 1e-9,
                    "{corrected:?} {truth:?}"
                );
            }
            let h =
                tilt_compensated_heading_rad(corrected, r.to_radians(), p.to_radians()).unwrap();
            assert!(angle_diff(h, y.to_radians()).abs() < 1e-9);
            // Uncorrected, the same reading points elsewhere.
            let wrong = tilt_compensated_heading_rad(raw, r.to_radians(), p.to_radians()).unwrap();
            assert!(angle_diff(wrong, y.to_radians()).abs() > 1f64.to_radians());
        }
        // Row-major: the matrix's second row multiplies the offset-free reading into y.
        let shear = MagCalibration {
            hard_iron: [1.0, 0.0, 0.0],
            soft_iron: [[1.0, 0.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        };
        assert_eq!(shear.apply([4.0, 1.0, 0.0]), [3.0, 7.0, 0.0]);
    }
}
