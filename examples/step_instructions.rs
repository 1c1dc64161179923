//! Runs N IMU steps of a navigating filter (the bench's `navigating_filter` loop), for an
//! instruction count under valgrind that does not depend on the machine's load:
//! `tools/bench-instructions.sh` runs it at two N and divides the difference.
use nalgebra::Vector3;
use sans::estimator::{Estimator, FilterConfig, FilterKind, NavFilter};
use sans::measurement::{
    CompassSample, HeadingNorth, ImuSample, Measurement, Sample, WaterSpeedSample,
};

fn main() {
    let mut args = std::env::args().skip(1);
    let kind = match args.next().as_deref() {
        Some("kalman") => FilterKind::Kalman,
        _ => FilterKind::Complementary,
    };
    let steps: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(10_000);
    let mut f = NavFilter::new(FilterConfig {
        kind,
        ..FilterConfig::default()
    });
    let compass = |t_s| Measurement {
        t_s,
        sample: Sample::Compass(CompassSample {
            heading_rad: 1.0,
            north: HeadingNorth::Compass,
            variation_rad: None,
            pitch_rad: None,
            roll_rad: None,
        }),
    };
    let speed = |t_s| Measurement {
        t_s,
        sample: Sample::WaterSpeed(WaterSpeedSample { speed_m_s: 1.5 }),
    };
    // 4000 steps to align (the calibration), then the measured ones.
    for k in 0..4000 + steps {
        let t = k as f64 * 0.01;
        let wobble = (k % 7) as f64 * 1e-4;
        f.handle(&Measurement {
            t_s: t,
            sample: Sample::Imu(ImuSample {
                gyro_rad_s: Vector3::new(0.01 + wobble, -0.02, 0.05),
                accel_m_s2: Vector3::new(0.1, -0.05 + wobble, -9.8),
            }),
        });
        if k % 10 == 0 {
            f.handle(&compass(t));
            f.handle(&speed(t));
        }
    }
    println!("{}", f.state().aligned);
}
