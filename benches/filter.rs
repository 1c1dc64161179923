//! Speed of the estimator and of a whole simulated mission.
//!
//! Targets (issue 2, on the 2-core CI machine): at most 300 ns per IMU step of the complementary
//! filter, and a 1-hour mission at 100 Hz simulated and filtered in under 1 s; the Kalman
//! filter's figures beside them. docs/performance.md holds the measured figures.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use sans::estimator::{Estimator, FilterConfig, FilterKind, NavFilter};
use sans::offline::{run, RunRequest};
use std::time::Duration;

mod steps;
use steps::{compass, imu, speed};

/// A filter past its calibration (40 s), with a compass and a water speed held: every IMU step
/// then runs the whole attitude, bias and velocity path. Returns it and its time, s.
fn navigating_filter(kind: FilterKind) -> (NavFilter, f64) {
    let mut f = NavFilter::new(FilterConfig {
        kind,
        ..FilterConfig::default()
    });
    let mut t = 0.0;
    for k in 0..4000u64 {
        t = k as f64 * 0.01;
        f.handle(&imu(t, k));
        if k % 10 == 0 {
            f.handle(&compass(t));
            f.handle(&speed(t));
        }
    }
    assert!(f.state().aligned);
    (f, t)
}

fn filter_step(c: &mut Criterion) {
    for (kind, name, speed_first) in [
        (
            FilterKind::Complementary,
            "complementary filter: one IMU step",
            false,
        ),
        (FilterKind::Kalman, "Kalman filter: one IMU step", false),
        // The Kalman filter sorts an instant's measurements: speed before compass makes it
        // take every tenth instant back and use it again.
        (
            FilterKind::Kalman,
            "Kalman filter: one IMU step, speed before compass",
            true,
        ),
    ] {
        let (mut f, mut t) = navigating_filter(kind);
        let mut k = 0u64;
        c.bench_function(name, |b| {
            b.iter(|| {
                // Keep the compass and speed live: one of each per 10 IMU steps, as in the
                // unit, and in its order (the simulator's, and an NMEA talker's HDG then VHW).
                t += 0.01;
                k += 1;
                f.handle(black_box(&imu(t, k)));
                if k % 10 == 0 {
                    if speed_first {
                        f.handle(&speed(t));
                        f.handle(&compass(t));
                    } else {
                        f.handle(&compass(t));
                        f.handle(&speed(t));
                    }
                }
            })
        });
    }
}

fn mission(c: &mut Criterion) {
    let mut g = c.benchmark_group("auv-survey");
    g.sample_size(10).measurement_time(Duration::from_secs(8));
    for (filter, name) in [
        (0.0, "1 h at 100 Hz, simulated and filtered (complementary)"),
        (1.0, "1 h at 100 Hz, simulated and filtered (Kalman)"),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let req = RunRequest::new("auv-survey")
                    .duration(3600.0)
                    .set("SANS_FILTER", filter);
                black_box(run(&req).unwrap().rows.len())
            })
        });
    }
    g.finish();
}

criterion_group!(benches, filter_step, mission);
criterion_main!(benches);
