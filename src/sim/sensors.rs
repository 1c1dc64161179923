//! Sensor error models, no kinder than the SANS hardware (the table in
//! `../shared/reference/filter.md`). Every random quantity is drawn from its own seeded stream,
//! so that a seed fixes every sample and changing one sensor's rate does not change another's
//! noise.

use super::vehicle::{Kinematics, VehicleState};
use crate::estimator::angles::wrap_2pi;
use crate::measurement::{
    CompassSample, DepthSample, FixType, GpsFix, HeadingNorth, ImuSample, Sample, WaterSpeedSample,
};
use crate::params::{DEVIATION_ENTRIES, DEVIATION_STEP_DEG};
use nalgebra::{Vector2, Vector3};
use rand::{Rng, RngCore, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

type Stream = Xoshiro256PlusPlus;

fn normal(rng: &mut Stream) -> f64 {
    StandardNormal.sample(rng)
}

fn normal3(rng: &mut Stream) -> Vector3<f64> {
    Vector3::new(normal(rng), normal(rng), normal(rng))
}

/// ±1 with equal odds.
fn sign(rng: &mut Stream) -> f64 {
    if rng.random::<bool>() {
        1.0
    } else {
        -1.0
    }
}

/// A first-order Gauss–Markov process with standard deviation `sigma` and time constant `tau_s`,
/// stepped exactly.
#[derive(Debug, Clone, Copy)]
struct GaussMarkov {
    value: f64,
    sigma: f64,
    tau_s: f64,
}

impl GaussMarkov {
    fn new(sigma: f64, tau_s: f64, rng: &mut Stream) -> Self {
        GaussMarkov {
            value: sigma * normal(rng),
            sigma,
            tau_s,
        }
    }
    fn step(&mut self, dt_s: f64, rng: &mut Stream) -> f64 {
        let phi = (-dt_s / self.tau_s).exp();
        self.value = self.value * phi + self.sigma * (1.0 - phi * phi).sqrt() * normal(rng);
        self.value
    }
}

/// How the water-speed input is produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SpeedSensor {
    /// A paddle wheel: scale error, noise, reads 0 below the stall speed.
    PaddleWheel {
        rate_hz: f64,
        scale_error: f64,
        noise_m_s: f64,
        stall_m_s: f64,
    },
    /// A constant typed into the filter program (the paper's bench and first golf-cart tests):
    /// 0 before `from_s`, `value_m_s` from then on, noise-free.
    Typed {
        rate_hz: f64,
        value_m_s: f64,
        from_s: f64,
        /// Back to 0 from this time on (the end of the drive).
        until_s: f64,
    },
    /// A trailed bicycle wheel with a reed switch: one reading per revolution, speed =
    /// circumference / time between pulses; 0 after 2 s without a pulse.
    Wheel {
        circumference_m: f64,
        scale_error: f64,
    },
}

/// How GPS fixes come.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsModel {
    /// One fix every this many seconds while available.
    pub interval_s: f64,
    /// White noise per horizontal axis, m.
    pub white_m: f64,
    /// Gauss–Markov wander per horizontal axis, m, and its time constant, s.
    pub wander_m: f64,
    pub wander_tau_s: f64,
    /// Fixes only while the antenna is out of the water (depth below this), m.
    pub antenna_depth_m: f64,
    /// The receiver needs this long at the surface before its first fix, s.
    pub reacquire_s: f64,
}

impl GpsModel {
    /// DGPS on land (bench, golf cart): 0.3 m white plus 0.5 m wander (τ 60 s).
    pub fn land(interval_s: f64) -> Self {
        GpsModel {
            interval_s,
            white_m: 0.3,
            wander_m: 0.5,
            wander_tau_s: 60.0,
            antenna_depth_m: 0.3,
            reacquire_s: 4.0,
        }
    }
    /// DGPS at sea (wave splash, multipath): 1 m white plus 1.5 m wander.
    pub fn sea(interval_s: f64) -> Self {
        GpsModel {
            white_m: 1.0,
            wander_m: 1.5,
            ..GpsModel::land(interval_s)
        }
    }
}

/// The error budget of the whole sensor suite. Defaults are filter.md's table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorConfig {
    pub imu_rate_hz: f64,
    /// Turn-on bias drawn uniformly in ±this, per axis, rad/s.
    pub gyro_bias_max_rad_s: f64,
    /// Bias instability (Gauss–Markov σ, τ 300 s), rad/s.
    pub gyro_instability_rad_s: f64,
    /// Angle random walk, rad/s/√Hz.
    pub gyro_noise_rad_s_rt_hz: f64,
    pub gyro_scale_error: f64,
    /// Bias per axis (sign drawn), m/s².
    pub accel_bias_m_s2: f64,
    /// m/s²/√Hz.
    pub accel_noise_m_s2_rt_hz: f64,
    pub accel_scale_error: f64,
    pub compass_rate_hz: f64,
    /// White noise, rad RMS.
    pub compass_noise_rad: f64,
    /// Amplitude of the first- and second-harmonic deviation (cos-shaped: largest north and
    /// south), rad; the table can remove these.
    pub compass_deviation_rad: [f64; 2],
    /// Third-harmonic deviation the 10° table cannot know about (what "remains"), rad.
    pub compass_residual_rad: f64,
    /// Mean time between vibration spikes, s; their size range, rad; their length range, s.
    pub compass_spike_interval_s: f64,
    pub compass_spike_rad: (f64, f64),
    pub compass_spike_s: (f64, f64),
    /// Motor interference while the motor runs, rad.
    pub compass_motor_rad: f64,
    pub speed: SpeedSensor,
    pub depth_rate_hz: f64,
    pub depth_noise_m: f64,
    pub gps: GpsModel,
}

impl SensorConfig {
    /// The SANS-like suite: filter.md's table, with a paddle wheel and DGPS at sea.
    pub fn sans() -> Self {
        let deg = f64::to_radians;
        SensorConfig {
            imu_rate_hz: 100.0,
            gyro_bias_max_rad_s: deg(0.5),
            gyro_instability_rad_s: deg(0.02),
            gyro_noise_rad_s_rt_hz: deg(0.05),
            gyro_scale_error: 0.01,
            accel_bias_m_s2: 0.02,
            accel_noise_m_s2_rt_hz: 0.003,
            accel_scale_error: 0.005,
            compass_rate_hz: 10.0,
            compass_noise_rad: deg(0.5),
            compass_deviation_rad: [deg(2.0), deg(1.0)],
            compass_residual_rad: deg(0.5),
            compass_spike_interval_s: 30.0,
            compass_spike_rad: (deg(3.0), deg(8.0)),
            compass_spike_s: (0.1, 0.5),
            compass_motor_rad: deg(0.5),
            speed: SpeedSensor::PaddleWheel {
                rate_hz: 5.0,
                scale_error: 0.05,
                noise_m_s: 0.05,
                stall_m_s: 0.25,
            },
            depth_rate_hz: 10.0,
            depth_noise_m: 0.05,
            gps: GpsModel::sea(1.0),
        }
    }
}

/// The drawn errors and running state of every sensor.
pub struct Sensors {
    cfg: SensorConfig,
    gyro_bias: Vector3<f64>,
    gyro_gm: [GaussMarkov; 3],
    gyro_scale: Vector3<f64>,
    accel_bias: Vector3<f64>,
    accel_scale: Vector3<f64>,
    /// Phases of the deviation harmonics, rad, and the sign of the first.
    dev_phase: [f64; 3],
    dev_sign: f64,
    spike_until_s: f64,
    spike_rad: f64,
    motor_phase: f64,
    speed_scale: f64,
    wheel_distance_m: f64,
    wheel_last_pulse_s: Option<f64>,
    wheel_last_report_s: f64,
    gps_gm: [GaussMarkov; 2],
    gps_surfaced_at_s: Option<f64>,
    gps_next_fix_s: f64,
    imu_rng: Stream,
    compass_rng: Stream,
    speed_rng: Stream,
    depth_rng: Stream,
    gps_rng: Stream,
}

impl Sensors {
    pub fn new(cfg: SensorConfig, seed: u64) -> Self {
        let mut master = Stream::seed_from_u64(seed);
        let mut stream = || Stream::seed_from_u64(master.next_u64());
        let mut draw = stream();
        let b = cfg.gyro_bias_max_rad_s;
        let gyro_bias = Vector3::from_fn(|_, _| draw.random_range(-b..=b));
        let gyro_gm =
            [(); 3].map(|_| GaussMarkov::new(cfg.gyro_instability_rad_s, 300.0, &mut draw));
        let gyro_scale = Vector3::from_fn(|_, _| 1.0 + cfg.gyro_scale_error * sign(&mut draw));
        let accel_bias = Vector3::from_fn(|_, _| cfg.accel_bias_m_s2 * sign(&mut draw));
        let accel_scale = Vector3::from_fn(|_, _| 1.0 + cfg.accel_scale_error * sign(&mut draw));
        // Deviation phases near 0 so that it stays largest on north–south headings.
        let dev_phase = [(); 3].map(|_| draw.random_range(-0.35..=0.35));
        let dev_sign = sign(&mut draw);
        let motor_phase = draw.random_range(0.0..std::f64::consts::TAU);
        let speed_scale = 1.0
            + match cfg.speed {
                SpeedSensor::PaddleWheel { scale_error, .. }
                | SpeedSensor::Wheel { scale_error, .. } => scale_error * sign(&mut draw),
                SpeedSensor::Typed { .. } => 0.0,
            };
        let gps_gm =
            [(); 2].map(|_| GaussMarkov::new(cfg.gps.wander_m, cfg.gps.wander_tau_s, &mut draw));
        Sensors {
            cfg,
            gyro_bias,
            gyro_gm,
            gyro_scale,
            accel_bias,
            accel_scale,
            dev_phase,
            dev_sign,
            spike_until_s: f64::NEG_INFINITY,
            spike_rad: 0.0,
            motor_phase,
            speed_scale,
            wheel_distance_m: 0.0,
            wheel_last_pulse_s: None,
            wheel_last_report_s: 0.0,
            gps_gm,
            gps_surfaced_at_s: None,
            gps_next_fix_s: 0.0,
            imu_rng: stream(),
            compass_rng: stream(),
            speed_rng: stream(),
            depth_rng: stream(),
            gps_rng: stream(),
        }
    }

    /// Changes the GPS fix interval, s (the paper's Fig. 8 had fixes every 10 s). The random
    /// streams are untouched, so every other sensor's samples stay the same.
    pub fn set_gps_interval_s(&mut self, interval_s: f64) {
        self.cfg.gps.interval_s = interval_s;
    }

    /// The true gyro biases at this moment (turn-on plus instability), rad/s.
    pub fn gyro_bias_rad_s(&self) -> Vector3<f64> {
        self.gyro_bias
            + Vector3::new(
                self.gyro_gm[0].value,
                self.gyro_gm[1].value,
                self.gyro_gm[2].value,
            )
    }

    pub fn imu(&mut self, k: &Kinematics, dt_s: f64) -> Sample {
        for gm in &mut self.gyro_gm {
            gm.step(dt_s, &mut self.imu_rng);
        }
        let bias = self.gyro_bias_rad_s();
        let rng = &mut self.imu_rng;
        let rt_hz = self.cfg.imu_rate_hz.sqrt();
        let gyro = k.gyro_rad_s.component_mul(&self.gyro_scale)
            + bias
            + normal3(rng) * (self.cfg.gyro_noise_rad_s_rt_hz * rt_hz);
        let accel = k.specific_force_m_s2.component_mul(&self.accel_scale)
            + self.accel_bias
            + normal3(rng) * (self.cfg.accel_noise_m_s2_rt_hz * rt_hz);
        Sample::Imu(ImuSample {
            gyro_rad_s: gyro,
            accel_m_s2: accel,
        })
    }

    /// The table-able part of the deviation, rad, as a function of magnetic heading: what the
    /// compass reading falls short of the magnetic heading by.
    fn deviation_harmonics(&self, mag_rad: f64) -> f64 {
        let [a1, a2] = self.cfg.compass_deviation_rad;
        self.dev_sign * a1 * (mag_rad + self.dev_phase[0]).cos()
            + a2 * (2.0 * mag_rad + self.dev_phase[1]).cos()
    }

    fn deviation_total(&self, mag_rad: f64) -> f64 {
        self.deviation_harmonics(mag_rad)
            + self.cfg.compass_residual_rad * (3.0 * mag_rad + self.dev_phase[2]).sin()
    }

    /// The deviation table a careful compass swing would give, degrees at compass readings
    /// 0°, 10°, ...: the harmonics, not the residual.
    pub fn calibrated_deviation_table_deg(&self) -> [f64; DEVIATION_ENTRIES] {
        let mut t = [0.0; DEVIATION_ENTRIES];
        for (i, e) in t.iter_mut().enumerate() {
            let reading = ((i * DEVIATION_STEP_DEG) as f64).to_radians();
            // Magnetic heading m with reading = m − d(m): fixed point m = reading + d(m).
            let mut m = reading;
            for _ in 0..8 {
                m = reading + self.deviation_harmonics(m);
            }
            *e = (m - reading).to_degrees();
        }
        t
    }

    /// A compass reading of the true magnetic heading `mag_rad`.
    pub fn compass(&mut self, t_s: f64, mag_rad: f64, v: &VehicleState, motor_on: bool) -> Sample {
        let cfg = self.cfg;
        let rng = &mut self.compass_rng;
        if t_s >= self.spike_until_s {
            self.spike_rad = 0.0;
            let p = 1.0 / (cfg.compass_rate_hz * cfg.compass_spike_interval_s);
            if rng.random::<f64>() < p {
                let (lo, hi) = cfg.compass_spike_rad;
                let (dlo, dhi) = cfg.compass_spike_s;
                self.spike_rad = sign(rng) * rng.random_range(lo..=hi);
                self.spike_until_s = t_s + rng.random_range(dlo..=dhi);
            }
        }
        let motor = if motor_on {
            cfg.compass_motor_rad * (std::f64::consts::TAU * 3.7 * t_s + self.motor_phase).sin()
        } else {
            0.0
        };
        let noise = cfg.compass_noise_rad * normal(rng);
        let tilt_noise = 0.2_f64.to_radians();
        let pitch = v.euler_rad.y + tilt_noise * normal(rng);
        let roll = v.euler_rad.x + tilt_noise * normal(rng);
        let reading = mag_rad - self.deviation_total(mag_rad) + noise + motor + self.spike_rad;
        Sample::Compass(CompassSample {
            heading_rad: wrap_2pi(reading),
            north: HeadingNorth::Compass,
            variation_rad: None,
            pitch_rad: Some(pitch),
            roll_rad: Some(roll),
        })
    }

    /// Water speed due at `t_s` (tick period `dt_s`), if any. `speed_m_s` is the true speed
    /// through the water (or over the ground for a wheel).
    pub fn water_speed(
        &mut self,
        t_s: f64,
        tick: u64,
        speed_m_s: f64,
        dt_s: f64,
    ) -> Option<Sample> {
        let every = |rate_hz: f64| {
            let n = ((1.0 / rate_hz) / dt_s).round().max(1.0) as u64;
            tick % n == 0
        };
        let value = match self.cfg.speed {
            SpeedSensor::PaddleWheel {
                rate_hz,
                noise_m_s,
                stall_m_s,
                ..
            } => {
                if !every(rate_hz) {
                    return None;
                }
                let noise = noise_m_s * normal(&mut self.speed_rng);
                if speed_m_s < stall_m_s {
                    0.0
                } else {
                    (speed_m_s * self.speed_scale + noise).max(0.0)
                }
            }
            SpeedSensor::Typed {
                rate_hz,
                value_m_s,
                from_s,
                until_s,
            } => {
                if !every(rate_hz) {
                    return None;
                }
                if t_s >= from_s && t_s < until_s {
                    value_m_s
                } else {
                    0.0
                }
            }
            SpeedSensor::Wheel {
                circumference_m, ..
            } => {
                self.wheel_distance_m += speed_m_s * dt_s;
                if self.wheel_distance_m >= circumference_m {
                    self.wheel_distance_m -= circumference_m;
                    let prev = self.wheel_last_pulse_s.replace(t_s);
                    self.wheel_last_report_s = t_s;
                    match prev {
                        Some(p) if t_s - p < 2.0 => circumference_m * self.speed_scale / (t_s - p),
                        _ => return None,
                    }
                } else if t_s - self.wheel_last_report_s >= 1.0
                    && self.wheel_last_pulse_s.is_none_or(|p| t_s - p >= 2.0)
                {
                    self.wheel_last_report_s = t_s;
                    0.0
                } else {
                    return None;
                }
            }
        };
        Some(Sample::WaterSpeed(WaterSpeedSample { speed_m_s: value }))
    }

    pub fn depth(&mut self, depth_m: f64) -> Sample {
        Sample::Depth(DepthSample {
            depth_m: depth_m + self.cfg.depth_noise_m * normal(&mut self.depth_rng),
        })
    }

    /// Steps the receiver's error processes; returns its horizontal error (north, east), m, when
    /// a fix is due at `t_s`.
    pub fn gps_error(&mut self, t_s: f64, depth_m: f64, dt_s: f64) -> Option<Vector2<f64>> {
        let g = self.cfg.gps;
        let rng = &mut self.gps_rng;
        let wander = Vector2::new(
            self.gps_gm[0].step(dt_s, rng),
            self.gps_gm[1].step(dt_s, rng),
        );
        if depth_m >= g.antenna_depth_m {
            self.gps_surfaced_at_s = None;
            return None;
        }
        let since = *self.gps_surfaced_at_s.get_or_insert(t_s);
        // Before the first fix of a start or a surfacing the receiver searches.
        if t_s - since < g.reacquire_s || t_s + 1e-9 < self.gps_next_fix_s {
            return None;
        }
        self.gps_next_fix_s = t_s + g.interval_s;
        Some(wander + Vector2::new(normal(rng), normal(rng)) * g.white_m)
    }

    /// A fix with the given error at a true point.
    pub fn gps_fix(
        &mut self,
        lat_deg: f64,
        lon_deg: f64,
        alt_m: f64,
        vel_ne: Vector2<f64>,
        utc_unix_s: f64,
    ) -> Sample {
        let rng = &mut self.gps_rng;
        let vel = vel_ne + Vector2::new(normal(rng), normal(rng)) * 0.1;
        Sample::Gps(GpsFix {
            lat_deg,
            lon_deg,
            alt_m,
            fix: FixType::Dgps,
            hdop: Some(0.9 + 0.2 * rng.random::<f64>()),
            satellites: Some(rng.random_range(7..=11)),
            cog_rad: Some(wrap_2pi(vel.y.atan2(vel.x))),
            sog_m_s: Some(vel.norm()),
            utc_unix_s: Some(utc_unix_s),
        })
    }
}
