//! The estimator on hand-made inputs: bad readings rejected and counted, angles wrapped, the
//! state never NaN, the order of simultaneous measurements irrelevant.

use crate::common::state_problem;
use nalgebra::Vector3;
use sans::estimator::{
    ComplementaryFilter, Estimator, FilterConfig, FilterKind, NavFilter, Rejection,
};
use sans::measurement::*;

const G: f64 = 9.80665;

fn imu(t_s: f64) -> Measurement {
    Measurement {
        t_s,
        sample: Sample::Imu(ImuSample {
            gyro_rad_s: Vector3::new(0.001, -0.002, 0.003),
            accel_m_s2: Vector3::new(0.0, 0.0, -G),
        }),
    }
}

fn compass(t_s: f64, heading_deg: f64) -> Measurement {
    Measurement {
        t_s,
        sample: Sample::Compass(CompassSample {
            heading_rad: heading_deg.to_radians(),
            north: HeadingNorth::Compass,
            variation_rad: None,
            pitch_rad: None,
            roll_rad: None,
        }),
    }
}

fn speed(t_s: f64, speed_m_s: f64) -> Measurement {
    Measurement {
        t_s,
        sample: Sample::WaterSpeed(WaterSpeedSample { speed_m_s }),
    }
}

fn depth(t_s: f64, depth_m: f64) -> Measurement {
    Measurement {
        t_s,
        sample: Sample::Depth(DepthSample { depth_m }),
    }
}

fn gps(t_s: f64, lat_deg: f64, lon_deg: f64) -> Measurement {
    Measurement {
        t_s,
        sample: Sample::Gps(GpsFix {
            lat_deg,
            lon_deg,
            alt_m: 0.0,
            fix: FixType::Dgps,
            hdop: Some(1.0),
            satellites: Some(9),
            cog_rad: None,
            sog_m_s: None,
            utc_unix_s: None,
        }),
    }
}

/// Both estimators on the same configuration: the complementary filter, then the Kalman filter.
fn filters(cfg: FilterConfig) -> [NavFilter; 2] {
    [FilterKind::Complementary, FilterKind::Kalman].map(|kind| {
        NavFilter::new(FilterConfig {
            kind,
            ..cfg.clone()
        })
    })
}

fn fixed_declination() -> FilterConfig {
    let mut p = sans::params::Params::default();
    p.set("SANS_DECL_AUTO", 0.0).unwrap();
    FilterConfig::from_params(&p)
}

/// 40 s at rest: IMU at 100 Hz, compass and speed at 10 Hz, GPS at 1 Hz.
fn at_rest(f: &mut impl Estimator, heading: impl Fn(u32) -> f64, seconds: u32) {
    for k in 0..seconds * 100 {
        let t = k as f64 * 0.01;
        f.handle(&imu(t));
        if k % 10 == 0 {
            f.handle(&compass(t, heading(k)));
            f.handle(&speed(t, 0.0));
            f.handle(&depth(t, 1.0));
        }
        if k % 100 == 0 {
            f.handle(&gps(t, 36.6, -121.9));
        }
    }
}

#[test]
fn calibration_at_rest_finds_the_gyro_biases_and_the_heading() {
    for mut f in filters(fixed_declination()) {
        at_rest(&mut f, |_| 123.0, 40);
        let s = f.state();
        assert!(s.aligned);
        assert!((s.gyro_bias_rad_s - Vector3::new(0.001, -0.002, 0.003)).norm() < 1e-6);
        assert!(
            (s.yaw_rad.to_degrees() - 123.0).abs() < 0.01,
            "{}",
            s.yaw_rad.to_degrees()
        );
        assert!(s.roll_rad.abs() < 1e-6 && s.pitch_rad.abs() < 1e-6);
        assert!(s.origin.is_some() && s.pos_ne_m.norm() < 1e-6);
    }
}

#[test]
fn heading_wraps_across_north() {
    for mut f in filters(fixed_declination()) {
        // Readings alternate between 359° and 1°: the truth is north, not south.
        at_rest(&mut f, |k| if (k / 10) % 2 == 0 { 359.0 } else { 1.0 }, 60);
        let yaw = f.state().yaw_rad.to_degrees();
        let off = yaw.min(360.0 - yaw);
        assert!(off < 1.5 && (0.0..360.0).contains(&yaw), "yaw {yaw}");
    }
}

#[test]
fn complementary_a_compass_step_of_45_degrees_is_gated_for_3_s_then_followed() {
    use sans::estimator::ComplementaryFilter;
    let mut f = ComplementaryFilter::new(fixed_declination());
    at_rest(&mut f, |_| 100.0, 40);
    let rejected = |f: &ComplementaryFilter| f.state().counters.of(Sensor::Compass).rejected;
    assert_eq!(rejected(&f), 0);
    // The compass now says 145° for good (a new magnetic environment, or the truth).
    let mut yaw_at_2_9 = 0.0;
    for k in 0..6000u32 {
        let t = 40.0 + k as f64 * 0.01;
        f.handle(&imu(t));
        if k % 10 == 0 {
            f.handle(&compass(t, 145.0));
        }
        if k == 290 {
            yaw_at_2_9 = f.state().yaw_rad.to_degrees();
        }
    }
    // Gated for 3 s at 10 Hz (30 samples), then taken; the heading untouched meanwhile.
    assert_eq!(rejected(&f), 30);
    assert!((yaw_at_2_9 - 100.0).abs() < 0.1, "{yaw_at_2_9}");
    let yaw = f.state().yaw_rad.to_degrees();
    assert!((yaw - 145.0).abs() < 0.5, "yaw {yaw} after 57 s of 145°");
    // With SANS_HDG_GATE = 0 (the paper's filter) nothing is gated.
    let mut p = sans::params::Params::default();
    p.set("SANS_DECL_AUTO", 0.0).unwrap();
    p.set("SANS_HDG_GATE", 0.0).unwrap();
    let mut f = ComplementaryFilter::new(FilterConfig::from_params(&p));
    at_rest(&mut f, |_| 100.0, 40);
    f.handle(&imu(40.0));
    f.handle(&compass(40.0, 145.0));
    assert_eq!(rejected(&f), 0);
}

#[test]
fn bad_inputs_are_rejected_counted_per_sensor_and_leave_the_state_finite() {
    for mut f in filters(fixed_declination()) {
        at_rest(&mut f, |_| 90.0, 40);
        let before = f.state();
        let t = 40.0;
        let nan_gyro = Measurement {
            t_s: t,
            sample: Sample::Imu(ImuSample {
                gyro_rad_s: Vector3::new(f64::NAN, 0.0, 0.0),
                accel_m_s2: Vector3::new(0.0, 0.0, -G),
            }),
        };
        let huge_accel = Measurement {
            t_s: t,
            sample: Sample::Imu(ImuSample {
                gyro_rad_s: Vector3::zeros(),
                accel_m_s2: Vector3::new(1000.0, 0.0, -G),
            }),
        };
        for m in [
            imu(f64::NAN),
            nan_gyro,
            huge_accel,
            imu(10.0), // out of order
            compass(t, 720.0),
            compass(t, f64::INFINITY),
            speed(t, -1.0),
            speed(t, f64::NAN),
            depth(t, f64::NAN),
            depth(t, -500.0),
            gps(t, 200.0, 0.0),
            gps(t, f64::NAN, 0.0),
            gps(37.9, 36.6, -121.9), // older than the state by more than a GPS latency
        ] {
            f.handle(&m);
        }
        let s = f.state();
        assert_eq!(state_problem(&s), None);
        let rejected =
            |sensor: Sensor| s.counters.of(sensor).rejected - before.counters.of(sensor).rejected;
        assert_eq!(rejected(Sensor::Imu), 4);
        assert_eq!(rejected(Sensor::Compass), 2);
        assert_eq!(rejected(Sensor::WaterSpeed), 2);
        assert_eq!(rejected(Sensor::Depth), 2);
        assert_eq!(rejected(Sensor::Gps), 3);
        let why =
            |r: Rejection| s.counters.reasons[r as usize] - before.counters.reasons[r as usize];
        assert_eq!(why(Rejection::NotFinite), 6);
        assert_eq!(why(Rejection::Stale), 2);
        assert_eq!(why(Rejection::Absurd), 5);
        // Nothing moved.
        assert!((s.pos_ne_m - before.pos_ne_m).norm() < 1e-3);
        assert!((s.yaw_rad - before.yaw_rad).abs() < 1e-3);
    }
}

#[test]
fn complementary_a_500_m_gps_jump_a_second_later_is_rejected_and_a_persistent_one_accepted_after_five(
) {
    let mut f = ComplementaryFilter::new(fixed_declination());
    at_rest(&mut f, |_| 0.0, 40);
    let jumped_lat = 36.6 + 500.0 / 111_000.0;
    let mut t = 40.0;
    for i in 0..5 {
        // Keep the IMU and the other sensors coming between fixes.
        for k in 1..=100 {
            f.handle(&imu(t + k as f64 * 0.01));
        }
        t += 1.0;
        f.handle(&gps(t, jumped_lat, -121.9));
        let s = f.state();
        if i < 4 {
            assert!(
                s.pos_ne_m.norm() < 1.0,
                "fix {i} moved the position to {:?}",
                s.pos_ne_m
            );
            assert_eq!(s.counters.of(Sensor::Gps).rejected, i + 1);
        } else {
            assert!(
                (s.pos_ne_m.x - 500.0).abs() < 5.0,
                "five agreeing fixes are believed"
            );
        }
    }
}

#[test]
fn the_order_of_simultaneous_measurements_does_not_matter() {
    let run = |kind: FilterKind, reverse: bool| {
        let mut f = NavFilter::new(FilterConfig {
            kind,
            ..fixed_declination()
        });
        for k in 0..4000u32 {
            let t = k as f64 * 0.01;
            let mut batch = vec![imu(t)];
            if k % 10 == 0 {
                batch.push(compass(t, 10.0 + (k as f64 * 0.01).sin()));
                batch.push(speed(t, if k > 3000 { 1.0 } else { 0.0 }));
                batch.push(depth(t, 2.0));
            }
            if reverse {
                batch.reverse();
            }
            for m in &batch {
                f.handle(m);
            }
        }
        f.state()
    };
    // The complementary filter's steps commute exactly; the Kalman filter sorts an instant's
    // measurements (its updates are linearised about the state each finds, so they do not
    // commute): both give the same state, bit for bit, for either order.
    for kind in [FilterKind::Complementary, FilterKind::Kalman] {
        assert_eq!(run(kind, false), run(kind, true), "{kind:?}");
    }
}

#[test]
fn a_clock_that_jumps_back_for_good_is_followed_after_fifty_samples() {
    for mut f in filters(fixed_declination()) {
        at_rest(&mut f, |_| 45.0, 40);
        let mut taken_before = 0;
        for k in 0..200u32 {
            let t = 5.0 + k as f64 * 0.01;
            f.handle(&imu(t));
            if k == 48 {
                taken_before = f.state().counters.of(Sensor::Imu).rejected;
            }
        }
        let s = f.state();
        assert_eq!(taken_before, 49);
        assert_eq!(s.counters.time_rebases, 1);
        assert!((s.t_s - (5.0 + 199.0 * 0.01)).abs() < 1e-9);
        assert_eq!(state_problem(&s), None);
    }
}

/// The books are kept once for both filters (`estimator::interface`): after the same session
/// and a clock jump they agree on everything they share, and the jump dropped the readings held
/// on the old clock while the last fix kept its age.
#[test]
fn both_filters_keep_the_same_books_through_a_clock_jump() {
    let states = filters(fixed_declination()).map(|mut f| {
        at_rest(&mut f, |_| 45.0, 40);
        // Fifty IMU samples 34.5 s back in time: the fiftieth re-bases the time base.
        for k in 0..50u32 {
            f.handle(&imu(5.0 + k as f64 * 0.01));
        }
        f.state()
    });
    for s in &states {
        assert_eq!(s.counters.time_rebases, 1);
        assert_eq!(s.counters.of(Sensor::Imu).rejected, 49);
        assert_eq!(s.gps_fixes_used, 40);
        // The last fix, at 39.0 s, was 0.99 s old at the jump (the state at 39.99 s).
        let t_fix = s.last_gps_t_s.expect("fixes were used");
        assert!(
            (t_fix - (5.49 - 0.99)).abs() < 1e-9,
            "last fix at {t_fix} s"
        );
        let mut live = [false; 5];
        live[Sensor::Imu as usize] = true;
        live[Sensor::Gps as usize] = true;
        assert_eq!(s.live, live, "{:?}", s.estimator);
        assert_eq!(
            s.origin.map(|o| (o.lat_deg, o.lon_deg)),
            Some((36.6, -121.9))
        );
    }
    let [c, k] = &states;
    assert_eq!(c.counters, k.counters);
    assert_eq!(c.t_s, k.t_s);
    assert_eq!(c.last_gps_t_s, k.last_gps_t_s);
    assert_eq!(c.origin, k.origin);
    assert_eq!(c.declination_rad, k.declination_rad);
    assert_eq!(c.aligned, k.aligned);
}

#[test]
fn with_no_imu_at_all_attitude_is_the_compass_straight_away() {
    for mut f in filters(fixed_declination()) {
        for k in 0..400u32 {
            let t = k as f64 * 0.1;
            f.handle(&Measurement {
                t_s: t,
                sample: Sample::Compass(CompassSample {
                    heading_rad: (200.0 + k as f64 * 0.1).to_radians(),
                    north: HeadingNorth::Compass,
                    variation_rad: None,
                    pitch_rad: Some(0.05),
                    roll_rad: Some(-0.1),
                }),
            });
        }
        let s = f.state();
        assert!(s.aligned);
        assert!(
            (s.yaw_rad.to_degrees() - (200.0 + 39.9)).abs() < 1e-6,
            "{}",
            s.yaw_rad.to_degrees()
        );
        assert!((s.pitch_rad - 0.05).abs() < 1e-9 && (s.roll_rad + 0.1).abs() < 1e-9);
    }
}

/// Moving east at 1 m/s from rest, IMU-free: compass 90° and water speed 1 m/s at 10 Hz.
fn moving_east(f: &mut impl Estimator, from_s: f64, to_s: f64) {
    let mut t = from_s;
    while t < to_s {
        f.handle(&compass(t, 90.0));
        f.handle(&speed(t, 1.0));
        t += 0.1;
    }
}

#[test]
fn a_late_gps_fix_is_fused_against_the_position_at_its_own_time() {
    let lon_per_m = 1.0 / (111_320.0 * 36.6f64.to_radians().cos());
    // The fix is taken at 25 s, where the vehicle is 25 m east, and arrives 0.5 s later.
    let innovation = |kind: FilterKind, stamped_s: f64| {
        let mut f = NavFilter::new(FilterConfig {
            kind,
            ..fixed_declination()
        });
        f.handle(&gps(0.0, 36.6, -121.9));
        moving_east(&mut f, 0.0, 25.5);
        f.handle(&gps(stamped_s, 36.6, -121.9 + 25.0 * lon_per_m));
        let s = f.state();
        assert_eq!(s.counters.of(Sensor::Gps).accepted, 2);
        s.gps_innovation_ne_m
    };
    for kind in [FilterKind::Complementary, FilterKind::Kalman] {
        // Stamped with its time of validity (arrival less the latency): it agrees to 5 cm.
        let e = innovation(kind, 25.0);
        assert!(e.norm() < 0.05, "{kind:?}: late fix innovation {e}");
        // Stamped on arrival, it looks 0.5 m behind.
        let e = innovation(kind, 25.55);
        assert!(
            (e.y + 0.5).abs() < 0.1 && e.x.abs() < 0.05,
            "{kind:?}: arrival-time innovation {e}"
        );
    }
}

#[test]
fn headings_from_true_north_or_with_their_own_variation_skip_the_declination() {
    let mut p = sans::params::Params::default();
    p.set("SANS_DECL_AUTO", 0.0).unwrap();
    p.set("SANS_DECL_DEG", 15.0).unwrap();
    let heading_after = |kind: FilterKind, north: HeadingNorth, variation_deg: Option<f64>| {
        let mut f = NavFilter::new(FilterConfig {
            kind,
            ..FilterConfig::from_params(&p)
        });
        for k in 0..300u32 {
            f.handle(&Measurement {
                t_s: k as f64 * 0.1,
                sample: Sample::Compass(CompassSample {
                    heading_rad: 100f64.to_radians(),
                    north,
                    variation_rad: variation_deg.map(f64::to_radians),
                    pitch_rad: None,
                    roll_rad: None,
                }),
            });
        }
        f.state().yaw_rad.to_degrees()
    };
    let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
    for k in [FilterKind::Complementary, FilterKind::Kalman] {
        assert!(close(heading_after(k, HeadingNorth::Compass, None), 115.0));
        assert!(close(heading_after(k, HeadingNorth::Magnetic, None), 115.0));
        assert!(close(
            heading_after(k, HeadingNorth::Magnetic, Some(-3.0)),
            97.0
        ));
        assert!(close(heading_after(k, HeadingNorth::True, None), 100.0));
    }
}

#[test]
fn a_raw_magnetometer_is_levelled_with_the_estimated_attitude() {
    // Level, 20 µT north and 45 µT down seen from a heading of 250° (magnetic).
    let yaw = 250f64.to_radians();
    let field = Vector3::new(20.0 * yaw.cos(), -20.0 * yaw.sin(), 45.0);
    for mut f in filters(fixed_declination()) {
        for k in 0..3000u32 {
            let t = k as f64 * 0.01;
            f.handle(&imu(t));
            if k % 10 == 0 {
                f.handle(&Measurement {
                    t_s: t + 0.001,
                    sample: Sample::Magnetometer(MagnetometerSample { field_body: field }),
                });
            }
        }
        let s = f.state();
        assert!(
            (s.yaw_rad.to_degrees() - 250.0).abs() < 0.1,
            "{}",
            s.yaw_rad.to_degrees()
        );
        assert!(s.live[Sensor::Compass as usize]);
        // A field with no horizontal part gives no heading, and is counted.
        f.handle(&Measurement {
            t_s: 31.0,
            sample: Sample::Magnetometer(MagnetometerSample {
                field_body: Vector3::new(0.0, 0.0, 45.0),
            }),
        });
        assert_eq!(f.state().counters.of(Sensor::Compass).rejected, 1);
    }
}
