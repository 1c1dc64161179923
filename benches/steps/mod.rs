//! The measurements of a filter step's benchmark, shared by `benches/filter.rs` (timed by
//! criterion) and `examples/step_instructions.rs` (counted by valgrind), so that both measure
//! the same step: an IMU sample every 10 ms, a compass heading and a water speed every tenth.

use nalgebra::Vector3;
use sans::measurement::{
    CompassSample, HeadingNorth, ImuSample, Measurement, Sample, WaterSpeedSample,
};

/// IMU sample `k` at `t_s`: a slow turn, level, with a little wobble.
pub fn imu(t_s: f64, k: u64) -> Measurement {
    let wobble = (k % 7) as f64 * 1e-4;
    Measurement {
        t_s,
        sample: Sample::Imu(ImuSample {
            gyro_rad_s: Vector3::new(0.01 + wobble, -0.02, 0.05),
            accel_m_s2: Vector3::new(0.1, -0.05 + wobble, -9.8),
        }),
    }
}

/// A compass heading of 1 rad from magnetic north.
pub fn compass(t_s: f64) -> Measurement {
    Measurement {
        t_s,
        sample: Sample::Compass(CompassSample {
            heading_rad: 1.0,
            north: HeadingNorth::Compass,
            variation_rad: None,
            pitch_rad: None,
            roll_rad: None,
        }),
    }
}

/// A water speed of 1.5 m/s.
pub fn speed(t_s: f64) -> Measurement {
    Measurement {
        t_s,
        sample: Sample::WaterSpeed(WaterSpeedSample { speed_m_s: 1.5 }),
    }
}
