//! Property tests (proptest) of both filters: for any finite inputs in physical ranges the
//! state stays finite with its angles in range, and the order of simultaneous measurements
//! does not change the result.

use crate::common::state_problem;
use nalgebra::Vector3;
use proptest::prelude::*;
use sans::estimator::{Estimator, FilterConfig, FilterKind, NavFilter, NavState};
use sans::measurement::*;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// The point the fixes are scattered around (Monterey Bay, where the paper's trials ran).
const LAT0_DEG: f64 = 36.6;
const LON0_DEG: f64 = -121.9;

/// Sampling period of the IMU, s; the other sensors come at some of its instants.
const DT_S: f64 = 0.01;

/// What arrives at one instant: always an IMU sample, and perhaps the slower sensors.
#[derive(Debug, Clone)]
struct Instant {
    gyro: [f64; 3],
    accel: [f64; 3],
    compass: Option<(f64, Option<(f64, f64)>)>,
    speed: Option<f64>,
    depth: Option<f64>,
    fix: Option<(f64, f64, f64, u8)>,
    /// Picks the order the instant's measurements are handed over in (see [`shuffled`]).
    order: u64,
}

/// One instant's inputs, each within the range a small AUV's sensors can report:
/// |ω| ≤ 35 rad/s (each axis within ±20), |f| ≤ 160 m/s² (each axis within ±92), a heading
/// anywhere on the circle with a tilt within the compass's own ±90°/±180°, water speed
/// 0–20 m/s, depth 0–500 m, and fixes within about a kilometre of one point.
fn instant() -> impl Strategy<Value = Instant> {
    instant_within(20.0, 92.0, 0.0)
}

/// An instant whose rates are within ±`gyro` rad/s per axis and whose specific force is
/// within ±`accel` m/s² per axis of (0, 0, −`g`).
fn instant_within(gyro: f64, accel: f64, g: f64) -> impl Strategy<Value = Instant> {
    (
        prop::array::uniform3(-gyro..gyro),
        prop::array::uniform3(-accel..accel).prop_map(move |[x, y, z]| [x, y, z - g]),
        prop::option::weighted(
            0.3,
            (0.0..TAU, prop::option::of((-FRAC_PI_2..FRAC_PI_2, -PI..PI))),
        ),
        prop::option::weighted(0.3, 0.0f64..20.0),
        prop::option::weighted(0.3, 0.0f64..500.0),
        prop::option::weighted(0.1, (-0.01f64..0.01, -0.01f64..0.01, 0.5f64..5.0, 4u8..15)),
        any::<u64>(),
    )
        .prop_map(|(gyro, accel, compass, speed, depth, fix, order)| Instant {
            gyro,
            accel,
            compass,
            speed,
            depth,
            fix,
            order,
        })
}

/// A run of instants; some begin at rest (the calibration at start needs it) and then move.
fn run() -> impl Strategy<Value = Vec<Instant>> {
    prop::collection::vec(instant(), 1..400)
}

/// A calm run: a vehicle turning at up to 0.5 rad/s per axis, its specific force within
/// 2 m/s² per axis of gravity's, with the other sensors as in [`run`].
///
/// It begins with an instant of only an IMU sample and a compass heading, so that the first
/// heading is not the one the order matters most for.
fn calm_run() -> impl Strategy<Value = Vec<Instant>> {
    prop::collection::vec(instant_within(0.5, 2.0, 9.80665), 1..400).prop_map(|mut v| {
        v.insert(
            0,
            Instant {
                gyro: [0.0; 3],
                accel: [0.0, 0.0, -9.80665],
                compass: Some((1.0, None)),
                speed: None,
                depth: None,
                fix: None,
                order: 0,
            },
        );
        v
    })
}

/// The measurements of one instant at `t_s`, in a fixed order.
fn measurements(t_s: f64, i: &Instant) -> Vec<Measurement> {
    let mut out = vec![Measurement {
        t_s,
        sample: Sample::Imu(ImuSample {
            gyro_rad_s: Vector3::from(i.gyro),
            accel_m_s2: Vector3::from(i.accel),
        }),
    }];
    if let Some((heading_rad, tilt)) = i.compass {
        out.push(Measurement {
            t_s,
            sample: Sample::Compass(CompassSample {
                pitch_rad: tilt.map(|t| t.0),
                roll_rad: tilt.map(|t| t.1),
                ..CompassSample::compass(heading_rad)
            }),
        });
    }
    if let Some(speed_m_s) = i.speed {
        out.push(Measurement {
            t_s,
            sample: Sample::WaterSpeed(WaterSpeedSample { speed_m_s }),
        });
    }
    if let Some(depth_m) = i.depth {
        out.push(Measurement {
            t_s,
            sample: Sample::Depth(DepthSample { depth_m }),
        });
    }
    if let Some((dlat, dlon, hdop, satellites)) = i.fix {
        out.push(Measurement {
            t_s,
            sample: Sample::Gps(GpsFix {
                lat_deg: LAT0_DEG + dlat,
                lon_deg: LON0_DEG + dlon,
                alt_m: 0.0,
                fix: FixType::Dgps,
                hdop: Some(hdop),
                satellites: Some(satellites),
                cog_rad: None,
                sog_m_s: None,
                utc_unix_s: None,
            }),
        });
    }
    out
}

/// `ms` in an order drawn from `seed` (Fisher–Yates with a SplitMix64 stream), so that a
/// failing case shrinks and replays with its order.
fn shuffled(mut ms: Vec<Measurement>, mut seed: u64) -> Vec<Measurement> {
    for k in (1..ms.len()).rev() {
        seed = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = seed;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ms.swap(k, (z % (k as u64 + 1)) as usize);
    }
    ms
}

/// The filter of `kind` with the magnetic model off (a fixed declination), so that the
/// property is about the filter and not about the model's date handling.
fn filter(kind: FilterKind) -> NavFilter {
    let mut p = sans::params::Params::default();
    p.set("SANS_DECL_AUTO", 0.0).unwrap();
    NavFilter::new(FilterConfig {
        kind,
        ..FilterConfig::from_params(&p)
    })
}

/// Runs `instants` through a `kind` filter, each instant's measurements in the fixed order or
/// (when `shuffle`) in the order the instant draws, checking the state after every one.
fn feed(kind: FilterKind, instants: &[Instant], shuffle: bool) -> Result<NavState, TestCaseError> {
    let mut f = filter(kind);
    for (k, i) in instants.iter().enumerate() {
        let ms = measurements(k as f64 * DT_S, i);
        let ms = if shuffle { shuffled(ms, i.order) } else { ms };
        for m in &ms {
            f.handle(m);
        }
        check_state(&f.state())?;
    }
    Ok(f.state())
}

/// Every number in the state finite, and each angle in its documented range.
fn check_state(s: &NavState) -> Result<(), TestCaseError> {
    match state_problem(s) {
        Some(why) => Err(TestCaseError::fail(why)),
        None => Ok(()),
    }
}

proptest! {
    // 256 cases of up to 400 instants, each run twice through each filter: about a second in
    // release, so `cargo test --release` stays quick.
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn the_complementary_filter_stays_finite_in_range_and_order_free(instants in run()) {
        let a = feed(FilterKind::Complementary, &instants, false)?;
        let mut b = feed(FilterKind::Complementary, &instants, true)?;
        // The last innovations are residuals against the state each measurement found (the
        // water speed's against a velocity the same instant's IMU step may already have
        // moved): diagnostics that record the order by definition. The state itself, every
        // other field, is exactly equal.
        b.compass_innovation_rad = a.compass_innovation_rad;
        b.water_speed_innovation_m_s = a.water_speed_innovation_m_s;
        b.gps_innovation_ne_m = a.gps_innovation_ne_m;
        prop_assert_eq!(a, b);
    }

    #[test]
    fn the_kalman_filter_stays_finite_and_in_range(instants in run()) {
        feed(FilterKind::Kalman, &instants, false)?;
        feed(FilterKind::Kalman, &instants, true)?;
    }

    // The Kalman filter uses an instant's measurements in one order whatever order they came
    // in (an out-of-order one takes the instant back and uses them again, sorted): the whole
    // state, innovations included, is the same bit for bit. Before that, a water speed in the
    // same instant as a compass reading was taken along the old or the new heading by order,
    // and the velocities differed by metres per second.
    #[test]
    fn the_kalman_filter_is_order_free(instants in run()) {
        let a = feed(FilterKind::Kalman, &instants, false)?;
        let b = feed(FilterKind::Kalman, &instants, true)?;
        prop_assert_eq!(a, b);
    }

    #[test]
    fn the_kalman_filter_is_order_free_on_a_calm_run(instants in calm_run()) {
        let a = feed(FilterKind::Kalman, &instants, false)?;
        let b = feed(FilterKind::Kalman, &instants, true)?;
        prop_assert_eq!(a, b);
    }
}
