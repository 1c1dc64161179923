//! Issue 16, items 1 and 3, in both filters: a disturbed magnetic field is detected from its
//! strength and dip and not fused (the heading coasts on the gyros, fusion resumes after), a
//! hard-iron offset fixed to the body is learnt on a turning sensor, and rest detected from the
//! IMU updates the gyro biases.

use nalgebra::{Rotation3, Vector3};
use sans::estimator::{Estimator, FilterConfig, FilterKind, NavFilter, NavState, Rejection};
use sans::measurement::*;
use sans::params::Params;

const G: f64 = 9.80665;
/// The Earth's field in NED (µT): 20 north, 45 down; the declination is set to 0.
const FIELD_NED_UT: [f64; 3] = [20.0, 0.0, 45.0];
/// The IMU and the magnetometer run at 100 Hz.
const DT_S: f64 = 0.01;

/// How the sensor moves after 25 s (still before: the calibration at rest takes the first 20 s).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Motion {
    Still,
    /// Level, yawing to and fro through 172°.
    Yaw,
    /// Rocking ±23° in roll and ±17° in pitch while turning at 0.5 rad/s.
    Tumble,
}

/// Roll, pitch, yaw (rad) at `t_s`.
fn attitude(t_s: f64, motion: Motion) -> (f64, f64, f64) {
    let t = (t_s - 25.0).max(0.0);
    match motion {
        Motion::Still => (0.0, 0.0, 0.3),
        Motion::Yaw => (0.0, 0.0, 1.5 * (1.0 - (0.2 * t).cos())),
        Motion::Tumble => (0.4 * (0.3 * t).sin(), 0.3 * (0.23 * t).sin(), 0.5 * t),
    }
}

/// Body rates (rad/s, FRD) at `t_s`, from the Euler angles' rates (central differences).
fn rates(t_s: f64, motion: Motion) -> Vector3<f64> {
    let h = 1e-5;
    let (a, b) = (attitude(t_s - h, motion), attitude(t_s + h, motion));
    let (r, p, _) = attitude(t_s, motion);
    let (dr, dp, dy) = (
        (b.0 - a.0) / (2.0 * h),
        (b.1 - a.1) / (2.0 * h),
        (b.2 - a.2) / (2.0 * h),
    );
    Vector3::new(
        dr - p.sin() * dy,
        r.cos() * dp + r.sin() * p.cos() * dy,
        -r.sin() * dp + r.cos() * p.cos() * dy,
    )
}

fn body_to_ned(t_s: f64, motion: Motion) -> Rotation3<f64> {
    let (r, p, y) = attitude(t_s, motion);
    Rotation3::from_euler_angles(r, p, y)
}

struct Run {
    kind: FilterKind,
    sets: Vec<(&'static str, f64)>,
    motion: Motion,
    duration_s: f64,
    /// The gyro's bias at a time, rad/s.
    gyro_bias: fn(f64) -> Vector3<f64>,
    /// What a magnet adds to the field at a time (µT, body axes), given the attitude.
    magnet: fn(f64, &Rotation3<f64>) -> Vector3<f64>,
    with_mag: bool,
    /// A water-speed log reading 0 m/s at 10 Hz (a moored vehicle).
    with_log: bool,
}

impl Run {
    fn new(kind: FilterKind) -> Self {
        Run {
            kind,
            sets: Vec::new(),
            motion: Motion::Yaw,
            duration_s: 180.0,
            gyro_bias: |_| Vector3::zeros(),
            magnet: |_, _| Vector3::zeros(),
            with_mag: true,
            with_log: false,
        }
    }

    /// Runs the filter; `each` sees the state and the true attitude after every sample.
    fn go(&self, each: &mut dyn FnMut(&NavState, &Rotation3<f64>)) -> NavState {
        let mut p = Params::default();
        p.set("SANS_DECL_AUTO", 0.0).unwrap();
        p.set("SANS_DEV_EN", 0.0).unwrap();
        for (n, v) in &self.sets {
            p.set(n, *v).unwrap();
        }
        let mut f = NavFilter::new(FilterConfig {
            kind: self.kind,
            ..FilterConfig::from_params(&p)
        });
        let field_ned = Vector3::from(FIELD_NED_UT);
        let n = (self.duration_s / DT_S) as u32;
        for k in 0..n {
            let t = f64::from(k) * DT_S;
            // The rate over the interval the sample covers, from its time stamp on.
            let r = body_to_ned(t, self.motion);
            f.handle(&Measurement {
                t_s: t,
                sample: Sample::Imu(ImuSample {
                    gyro_rad_s: rates(t + 0.5 * DT_S, self.motion) + (self.gyro_bias)(t),
                    accel_m_s2: r.inverse() * Vector3::new(0.0, 0.0, -G),
                }),
            });
            if self.with_mag {
                let tm = t + 0.001;
                let rm = body_to_ned(tm, self.motion);
                f.handle(&Measurement {
                    t_s: tm,
                    sample: Sample::Magnetometer(MagnetometerSample {
                        field_body: rm.inverse() * field_ned + (self.magnet)(tm, &rm),
                    }),
                });
            }
            if self.with_log && k % 10 == 0 {
                f.handle(&Measurement {
                    t_s: t + 0.002,
                    sample: Sample::WaterSpeed(WaterSpeedSample { speed_m_s: 0.0 }),
                });
            }
            each(&f.state(), &r);
        }
        f.state()
    }
}

/// The heading error, degrees, wrapped to ±180°.
fn heading_err_deg(s: &NavState, truth: &Rotation3<f64>) -> f64 {
    let (_, _, yaw) = truth.euler_angles();
    let d = (s.yaw_rad - yaw).to_degrees();
    (d + 540.0).rem_euclid(360.0) - 180.0
}

const BOTH: [FilterKind; 2] = [FilterKind::Complementary, FilterKind::Kalman];

/// A magnet near the sensor from 60 to 100 s, east of it, its field 25 to 45 µT as the
/// distance changes (a diver's torch, a passing boat's motor). A magnet that kept one field
/// would after SANS_MAG_NEW_S be a new normal: nothing tells it from a new place.
fn magnet_nearby(t_s: f64, r: &Rotation3<f64>) -> Vector3<f64> {
    if (60.0..100.0).contains(&t_s) {
        let strength_ut = 35.0 + 10.0 * (0.5 * (t_s - 60.0)).sin();
        r.inverse() * Vector3::new(0.0, strength_ut, 0.0)
    } else {
        Vector3::zeros()
    }
}

#[test]
fn a_magnet_near_the_sensor_for_40_s_is_rejected_the_heading_holds_and_fusion_resumes() {
    for kind in BOTH {
        let mut run = Run::new(kind);
        run.magnet = magnet_nearby;
        let (mut worst_in, mut worst_after) = (0.0f64, 0.0f64);
        let mut rejected_at_100 = 0;
        let mut accepted = (0, 0);
        let s = run.go(&mut |s, truth| {
            let e = heading_err_deg(s, truth).abs();
            if (60.0..100.0).contains(&s.t_s) {
                worst_in = worst_in.max(e);
            }
            if s.t_s > 105.0 {
                worst_after = worst_after.max(e);
            }
            if s.t_s <= 100.0 {
                rejected_at_100 = s.counters.reasons[Rejection::MagDisturbed as usize];
                accepted.0 = s.counters.of(Sensor::Compass).accepted;
            }
            accepted.1 = s.counters.of(Sensor::Compass).accepted;
        });
        let rejected = s.counters.reasons[Rejection::MagDisturbed as usize];
        eprintln!(
            "{kind:?}: worst heading error {worst_in:.3}° with the magnet, {worst_after:.3}° \
             after; {rejected} rejected; accepted {} by 100 s, {} at the end",
            accepted.0, accepted.1
        );
        // Measured: 0.02° (complementary) and 0.00° (Kalman) with the magnet and after; 4055
        // rejected: the magnet's 4000 samples less the few the low-pass lets through as it
        // comes, and the 0.5 s of proving after it went.
        assert!(worst_in < 0.5, "{kind:?}: {worst_in:.2}° with the magnet");
        assert!(worst_after < 0.5, "{kind:?}: {worst_after:.2}° after it");
        assert!(
            (3950..=4100).contains(&rejected) && rejected - rejected_at_100 <= 60,
            "{kind:?}: {rejected} rejected, {rejected_at_100} by 100 s"
        );
        // Every one a compass rejection; the few the low-pass lets through as the magnet
        // comes are far off the heading, and outliers.
        let compass_rejected = s.counters.of(Sensor::Compass).rejected;
        assert!(
            (rejected..=rejected + 10).contains(&compass_rejected),
            "{kind:?}: {compass_rejected} compass rejections"
        );
        // Fusion resumes: 75 s of samples after the magnet went, less the 0.5 s of proving.
        assert!(accepted.1 - accepted.0 > 7400, "{kind:?}: {accepted:?}");

        // Without the check the magnet's pull (51° to 66°) is taken.
        run.sets = vec![("SANS_MAG_NORM", 0.0), ("SANS_MAG_DIP", 0.0)];
        let mut worst_unchecked = 0.0f64;
        run.go(&mut |s, truth| {
            if (60.0..100.0).contains(&s.t_s) {
                worst_unchecked = worst_unchecked.max(heading_err_deg(s, truth).abs());
            }
        });
        eprintln!("{kind:?}: without the check {worst_unchecked:.1}°");
        assert!(worst_unchecked > 10.0, "{kind:?}: {worst_unchecked:.2}°");
    }
}

/// A magnet fixed to the board from 40 s on: (8, −5, 6) µT in body axes.
fn magnet_on_board(t_s: f64, _: &Rotation3<f64>) -> Vector3<f64> {
    if t_s >= 40.0 {
        Vector3::new(8.0, -5.0, 6.0)
    } else {
        Vector3::zeros()
    }
}

#[test]
fn a_hard_iron_offset_on_a_tumbling_sensor_is_learnt_to_within_1_ut_and_then_fused() {
    for kind in BOTH {
        let mut run = Run::new(kind);
        run.motion = Motion::Tumble;
        run.duration_s = 240.0;
        run.magnet = magnet_on_board;
        run.sets = vec![("SANS_MAG_HI_TAU", 10.0)];
        let mut worst_late = 0.0f64;
        let mut accepted_200 = 0;
        let s = run.go(&mut |s, truth| {
            if s.t_s > 200.0 {
                worst_late = worst_late.max(heading_err_deg(s, truth).abs());
            } else {
                accepted_200 = s.counters.of(Sensor::Compass).accepted;
            }
        });
        let accepted_late = s.counters.of(Sensor::Compass).accepted - accepted_200;
        let offset = s.mag_hard_iron_body;
        let err = (offset - Vector3::new(8.0, -5.0, 6.0)).norm();
        eprintln!(
            "{kind:?}: offset {offset:.2?} µT ({err:.3} µT off), heading within \
             {worst_late:.3}° after 200 s, {accepted_late} fused in the last 40 s"
        );
        assert!(err < 1.0, "{kind:?}: {offset:?}");
        assert!(worst_late < 1.0, "{kind:?}: {worst_late:.2}°");
        // The corrected field is the Earth's again, and is fused.
        assert!(accepted_late > 3900, "{kind:?}: {accepted_late}");
    }
}

#[test]
fn rest_detected_from_the_imu_learns_a_bias_that_moved_after_the_calibration() {
    // The gyro's bias steps by (0.3, −0.2, 0.4) °/s at 30 s, after the calibration at rest;
    // the unit stays at rest, no magnetometer.
    let bias = |t: f64| {
        if t >= 30.0 {
            Vector3::new(0.3, -0.2, 0.4).map(f64::to_radians)
        } else {
            Vector3::zeros()
        }
    };
    // The complementary filter detects rest only with a water speed or GPS to say the unit is
    // not cruising steadily: here a log reading 0, as on a moored vehicle.
    for (kind, with_log) in [
        (FilterKind::Complementary, true),
        (FilterKind::Kalman, false),
        (FilterKind::Kalman, true),
    ] {
        let mut run = Run::new(kind);
        run.duration_s = 60.0;
        run.motion = Motion::Still;
        run.gyro_bias = bias;
        run.with_mag = false;
        run.with_log = with_log;
        let s = run.go(&mut |_, _| {});
        let err = (s.gyro_bias_rad_s - bias(60.0)).norm().to_degrees();
        run.sets = vec![("SANS_REST_S", 0.0)];
        let off = run.go(&mut |_, _| {});
        let err_off = (off.gyro_bias_rad_s - bias(60.0)).norm().to_degrees();
        eprintln!("{kind:?} (log {with_log}): bias error {err:.4} °/s with rest detection, {err_off:.4} without");
        assert!(err < 0.01, "{kind:?}: {err:.4} °/s");
        assert!(err_off > 0.3, "{kind:?}: {err_off:.4} °/s");
    }
    // Without a log or GPS the complementary filter cannot tell rest from a steady cruise, and
    // leaves the biases to its slow low-pass.
    let mut run = Run::new(FilterKind::Complementary);
    run.duration_s = 60.0;
    run.motion = Motion::Still;
    run.gyro_bias = bias;
    run.with_mag = false;
    let s = run.go(&mut |_, _| {});
    let err = (s.gyro_bias_rad_s - bias(60.0)).norm().to_degrees();
    assert!(err > 0.3, "learnt {err:.4} °/s without a speed reference");
}

#[test]
fn kalman_offset_states_prove_a_magnet_fixed_to_the_board_and_never_a_magnet_nearby() {
    // SANS_KF_MAGB with its defaults (the low-pass SANS_MAG_HI_TAU off): a magnet fixed to the
    // board from 40 s on is disturbed at first, turns with the body, is proven a new offset
    // and becomes the states; the corrected field is then fused.
    let mut run = Run::new(FilterKind::Kalman);
    run.motion = Motion::Tumble;
    run.duration_s = 240.0;
    run.magnet = magnet_on_board;
    let mut worst_late = 0.0f64;
    let mut resets_40 = 0;
    let s = run.go(&mut |s, truth| {
        if s.t_s < 40.0 {
            resets_40 = s.counters.resets;
        }
        if s.t_s > 120.0 {
            worst_late = worst_late.max(heading_err_deg(s, truth).abs());
        }
    });
    let err = (s.mag_hard_iron_body - Vector3::new(8.0, -5.0, 6.0)).norm();
    eprintln!(
        "offset {:.2?} µT ({err:.3} off), heading within {worst_late:.3}° after 120 s, resets {}",
        s.mag_hard_iron_body,
        s.counters.resets - resets_40
    );
    assert!(err < 1.0, "offset {:?}", s.mag_hard_iron_body);
    assert!(worst_late < 1.0, "heading {worst_late:.2}° off after 120 s");
    assert!(s.counters.resets > resets_40, "no offset was proven");

    // A magnet nearby (fixed in the world, see magnet_nearby) is never taken as an offset.
    let mut run = Run::new(FilterKind::Kalman);
    run.magnet = magnet_nearby;
    let mut largest = 0.0f64;
    run.go(&mut |s, _| largest = largest.max(s.mag_hard_iron_body.norm()));
    eprintln!("nearby magnet: offset at most {largest:.4} µT");
    assert!(
        largest < 0.1,
        "a world-fixed magnet learnt as {largest:.3} µT"
    );
}
