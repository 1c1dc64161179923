//! Runs N IMU steps of a navigating filter (the measurements of the criterion bench's step, benches/steps/), for an
//! instruction count under valgrind that does not depend on the machine's load:
//! `tools/bench-instructions.sh` runs it at two N and divides the difference.
use sans::estimator::{Estimator, FilterConfig, FilterKind, NavFilter};

#[path = "../benches/steps/mod.rs"]
mod steps;
use steps::{compass, imu, speed};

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
    // 4000 steps to align (the calibration; they are in both counts the script takes, and
    // cancel), then the measured ones, in the unit's order: IMU, then compass and speed every
    // tenth. The loop is the one the counts of docs/performance.md were taken with.
    for k in 0..4000 + steps {
        let t = k as f64 * 0.01;
        f.handle(&imu(t, k));
        if k % 10 == 0 {
            f.handle(&compass(t));
            f.handle(&speed(t));
        }
    }
    println!("{}", f.state().aligned);
}
