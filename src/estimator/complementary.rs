//! The 12-state constant-gain complementary filter of the paper (its Fig. 2; the thesis's
//! Fig. 2.1), with the choices written down in `../shared/reference/filter.md`:
//!
//! * attitude: gyro rates through T, pulled toward the accelerometer tilt (K1) and the compass
//!   heading (K2); gyro biases low-passed (τ_b) from the corrections mapped back to body rates;
//! * velocity: the accelerometers with gravity removed, turned to NED by R, integrated, and pulled
//!   toward the water speed turned by R (K3); ground velocity = water velocity + apparent current;
//! * at each GPS fix: e = fix − prediction, taken before the reset; current += K4·e/Δt;
//!   position += KP·e.
//!
//! Every sensor is held (zero-order) from its last sample, so the filter propagates from one
//! measurement's time to the next whatever arrives, and runs on with any sensor missing: no IMU
//! (attitude straight from the compass, velocity straight from the water speed), no water speed
//! (inertial velocity, corrected by GPS, current held), no GPS (dead reckoning). Corrections use
//! the exact discrete factor 1 − e^(−K·Δt), which stays stable over any gap.

use super::angles::{wrap_2pi, wrap_pi};
use super::compass::wmm_declination_rad;
use super::geo::{GeoPoint, LocalFrame};
use super::{Counters, Declination, Estimator, FilterConfig, NavState, Rejection};
use crate::measurement::{
    CompassSample, FixType, GpsFix, HeadingNorth, ImuSample, Measurement, Sample, Sensor,
};
use crate::sensors::mag::tilt_compensated_heading_rad;
use nalgebra::{Vector2, Vector3};
use std::collections::VecDeque;

/// Standard gravity, m/s².
pub const GRAVITY_M_S2: f64 = 9.80665;

/// An IMU sample is held for at most this long; past it the IMU counts as missing (s).
const IMU_HOLD_S: f64 = 0.1;
/// A compass reading older than this is not used as a reference (s).
const COMPASS_TIMEOUT_S: f64 = 1.0;
/// A water speed older than this is not used (s). Wheel and paddle sensors report at 1–10 Hz.
const SPEED_TIMEOUT_S: f64 = 2.5;
/// Depth older than this marks the depth sensor as not live (s); the value itself is held.
const DEPTH_TIMEOUT_S: f64 = 2.0;
/// GPS counts as live for this long after a fused fix (s).
const GPS_LIVE_S: f64 = 3.0;
/// Time constant of the low-pass on the differentiated water speed (s): a paddle wheel's noise
/// differentiated at 10 Hz is far larger than any real du/dt.
const SPEED_RATE_TAU_S: f64 = 2.0;
/// Slack added to the GPS jump limit, m (DGPS noise, a receiver's own filter settling).
const GPS_JUMP_SLACK_M: f64 = 25.0;
/// After this many jumps in a row the fixes are believed and the position is reset to them.
const GPS_JUMPS_BEFORE_RESET: u32 = 5;
/// A measurement this much older than the state counts toward a clock jump (s) ...
const CLOCK_JUMP_S: f64 = 1.0;
/// ... and this many of them in a row re-base the filter's time on the new clock.
const CLOCK_JUMP_COUNT: u32 = 50;
/// Recompute the magnetic declination when the vehicle has moved this far (m).
const DECLINATION_RECOMPUTE_M: f64 = 20_000.0;
/// Largest credible gyro rate (rad/s, about 2000 °/s) and specific force (m/s², 16 g).
const GYRO_MAX_RAD_S: f64 = 35.0;
const ACCEL_MAX_M_S2: f64 = 160.0;
/// Largest credible speed through water (m/s) and depth (m).
const SPEED_MAX_M_S: f64 = 20.0;
const DEPTH_MIN_M: f64 = -10.0;
const DEPTH_MAX_M: f64 = 11_000.0;
/// A GPS fix may be this much older than the state (its latency) and still be fused against the
/// position the filter had at the fix's time (s).
const GPS_DELAY_MAX_S: f64 = 2.0;
/// The water-speed scale is learnt only above this speed (m/s): below it a log wheel's
/// threshold, not its scale, makes the error.
const SCALE_MIN_SPEED_M_S: f64 = 0.5;
/// Bounds of the learnt water-speed scale.
const SPEED_SCALE_MIN: f64 = 0.5;
const SPEED_SCALE_MAX: f64 = 2.0;
/// Pitch is kept off ±90°, where T is singular.
const PITCH_LIMIT_RAD: f64 = std::f64::consts::FRAC_PI_2 - 1e-3;

/// A sample held from the time it was taken.
#[derive(Debug, Clone, Copy)]
struct Held<T> {
    t_s: f64,
    value: T,
}

/// The compass reading as the filter holds it: corrected for deviation; magnetic when
/// `declination_applies`, else already true (the instrument gave its variation, or true north).
#[derive(Debug, Clone, Copy)]
struct CompassHeld {
    heading_rad: f64,
    declination_applies: bool,
    pitch_rad: Option<f64>,
    roll_rad: Option<f64>,
}

/// The numeric state; copied after every good step so a non-finite value can be undone.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Core {
    /// Roll, pitch, yaw, rad.
    euler_rad: Vector3<f64>,
    /// Velocity through the water, north and east, m/s (the first integrator of Fig. 2).
    vel_water_ne_m_s: Vector2<f64>,
    /// Position, north and east of the origin, m.
    pos_ne_m: Vector2<f64>,
    /// Apparent current, north and east, m/s.
    cur_ne_m_s: Vector2<f64>,
    /// Gyro biases, rad/s, body FRD.
    bias_rad_s: Vector3<f64>,
    /// Depth, m, down.
    depth_m: f64,
    /// Factor of the water-speed sensor: true speed = factor · reading.
    speed_scale: f64,
}

impl Core {
    fn is_finite(&self) -> bool {
        self.euler_rad.iter().all(|v| v.is_finite())
            && self.vel_water_ne_m_s.iter().all(|v| v.is_finite())
            && self.pos_ne_m.iter().all(|v| v.is_finite())
            && self.cur_ne_m_s.iter().all(|v| v.is_finite())
            && self.bias_rad_s.iter().all(|v| v.is_finite())
            && self.depth_m.is_finite()
            && self.speed_scale.is_finite()
    }
}

/// Sums taken during the calibration at rest.
#[derive(Debug, Clone, Copy, Default)]
struct Alignment {
    start_t_s: Option<f64>,
    done: bool,
    imu_samples: u32,
    gyro_sum: Vector3<f64>,
    accel_sum: Vector3<f64>,
    compass_samples: u32,
    heading_sin_sum: f64,
    heading_cos_sum: f64,
    /// The summed headings are magnetic (the declination is added at the end).
    declination_applies: bool,
}

/// The discrete gain factors 1 − e^(−K·Δt), cached for the last Δt (the IMU's period).
#[derive(Debug, Clone, Copy)]
struct GainFactors {
    dt_s: f64,
    k1: f64,
    k2: f64,
    k3: f64,
}

/// The paper's filter. See the module documentation.
#[derive(Debug, Clone)]
pub struct ComplementaryFilter {
    cfg: FilterConfig,
    core: Core,
    /// The time the state is valid at; `None` before the first measurement.
    t_s: Option<f64>,
    imu: Option<Held<ImuSample>>,
    compass: Option<Held<CompassHeld>>,
    speed: Option<Held<f64>>,
    /// Low-passed d(speed)/dt, m/s².
    speed_rate_m_s2: f64,
    depth_t_s: Option<f64>,
    /// Time of the newest accepted sample of each sensor.
    last_t_s: [Option<f64>; 5],
    align: Alignment,
    yaw_initialised: bool,
    frame: Option<LocalFrame>,
    declination_rad: f64,
    /// Where and when the declination was last taken from the magnetic model.
    declination_from: Option<(GeoPoint, f64)>,
    /// Time and position of the last accepted fix.
    last_fix: Option<(f64, Vector2<f64>)>,
    /// Recent (time, position) of the state, to fuse a late GPS fix at its own time.
    pos_history: VecDeque<(f64, Vector2<f64>)>,
    gps_jumps_in_row: u32,
    gps_fixes_used: u64,
    stale_in_row: u32,
    compass_innovation_rad: f64,
    water_speed_innovation_m_s: f64,
    gps_innovation_ne_m: Vector2<f64>,
    counters: Counters,
    factors: GainFactors,
}

impl ComplementaryFilter {
    pub fn new(cfg: FilterConfig) -> Self {
        let mut f = ComplementaryFilter {
            core: Core {
                euler_rad: Vector3::zeros(),
                vel_water_ne_m_s: Vector2::zeros(),
                pos_ne_m: Vector2::zeros(),
                cur_ne_m_s: Vector2::zeros(),
                bias_rad_s: Vector3::zeros(),
                depth_m: 0.0,
                speed_scale: 1.0,
            },
            t_s: None,
            imu: None,
            compass: None,
            speed: None,
            speed_rate_m_s2: 0.0,
            depth_t_s: None,
            last_t_s: [None; 5],
            align: Alignment::default(),
            yaw_initialised: false,
            frame: cfg.origin.map(LocalFrame::new),
            declination_rad: 0.0,
            declination_from: None,
            last_fix: None,
            pos_history: VecDeque::with_capacity(512),
            gps_jumps_in_row: 0,
            gps_fixes_used: 0,
            stale_in_row: 0,
            compass_innovation_rad: 0.0,
            water_speed_innovation_m_s: 0.0,
            gps_innovation_ne_m: Vector2::zeros(),
            counters: Counters::default(),
            factors: GainFactors {
                dt_s: f64::NAN,
                k1: 0.0,
                k2: 0.0,
                k3: 0.0,
            },
            cfg,
        };
        f.apply_declination_config();
        if let (Some(origin), Some(utc)) = (f.cfg.origin, f.cfg.utc_at_t0_s) {
            f.update_declination(origin, utc);
        }
        f
    }

    fn reject(&mut self, sensor: Sensor, why: Rejection) {
        self.counters.sensors[sensor as usize].rejected += 1;
        self.counters.reasons[why as usize] += 1;
    }

    fn apply_declination_config(&mut self) {
        match self.cfg.declination {
            Declination::Fixed(d) => {
                self.declination_rad = d;
                self.declination_from = None;
            }
            Declination::Auto { fallback_rad } => {
                if self.declination_from.is_none() {
                    self.declination_rad = fallback_rad;
                }
            }
        }
    }

    /// Takes the declination from the magnetic model at `p` and UTC time `utc_s`, when in auto
    /// mode and the model answers.
    fn update_declination(&mut self, p: GeoPoint, utc_s: f64) {
        if !matches!(self.cfg.declination, Declination::Auto { .. }) {
            return;
        }
        if let Some(d) = wmm_declination_rad(p.lat_deg, p.lon_deg, p.alt_m, utc_s) {
            self.declination_rad = d;
            self.declination_from = Some((p, utc_s));
        }
    }

    fn factors(&mut self, dt_s: f64) -> GainFactors {
        // Timestamps like k·0.01 give steps that differ in their last bits; a relative 1e-9
        // changes the factors by far less than their own rounding, and saves three exp per step.
        if (self.factors.dt_s - dt_s).abs() > 1e-9 * dt_s || self.factors.dt_s.is_nan() {
            let f = |k: f64| -(-k * dt_s).exp_m1();
            self.factors = GainFactors {
                dt_s,
                k1: f(self.cfg.k1_per_s),
                k2: f(self.cfg.k2_per_s),
                k3: f(self.cfg.k3_per_s),
            };
        }
        self.factors
    }

    /// Checks a sample's values; `Err` names why it cannot be used.
    fn validate(&self, sample: &Sample) -> Result<(), Rejection> {
        let finite3 = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        match sample {
            Sample::Imu(s) => {
                if !finite3(&s.gyro_rad_s) || !finite3(&s.accel_m_s2) {
                    return Err(Rejection::NotFinite);
                }
                if s.gyro_rad_s.amax() > GYRO_MAX_RAD_S || s.accel_m_s2.amax() > ACCEL_MAX_M_S2 {
                    return Err(Rejection::Absurd);
                }
            }
            Sample::Compass(c) => {
                let opt_finite = |o: Option<f64>| o.is_none_or(f64::is_finite);
                if !c.heading_rad.is_finite()
                    || !opt_finite(c.pitch_rad)
                    || !opt_finite(c.roll_rad)
                    || !opt_finite(c.variation_rad)
                {
                    return Err(Rejection::NotFinite);
                }
                let tau = std::f64::consts::TAU;
                if c.heading_rad.abs() > tau
                    || c.variation_rad
                        .is_some_and(|v| v.abs() > std::f64::consts::PI)
                    || c.pitch_rad
                        .is_some_and(|p| p.abs() > std::f64::consts::FRAC_PI_2)
                    || c.roll_rad.is_some_and(|r| r.abs() > std::f64::consts::PI)
                {
                    return Err(Rejection::Absurd);
                }
            }
            Sample::Magnetometer(m) => {
                if !finite3(&m.field_body) {
                    return Err(Rejection::NotFinite);
                }
            }
            Sample::WaterSpeed(w) => {
                if !w.speed_m_s.is_finite() {
                    return Err(Rejection::NotFinite);
                }
                if !(0.0..=SPEED_MAX_M_S).contains(&w.speed_m_s) {
                    return Err(Rejection::Absurd);
                }
            }
            Sample::Depth(d) => {
                if !d.depth_m.is_finite() {
                    return Err(Rejection::NotFinite);
                }
                if !(DEPTH_MIN_M..=DEPTH_MAX_M).contains(&d.depth_m) {
                    return Err(Rejection::Absurd);
                }
            }
            Sample::Gps(g) => {
                if !(g.lat_deg.is_finite() && g.lon_deg.is_finite() && g.alt_m.is_finite()) {
                    return Err(Rejection::NotFinite);
                }
                if !GeoPoint::new(g.lat_deg, g.lon_deg, g.alt_m).is_valid() {
                    return Err(Rejection::Absurd);
                }
                if g.fix < FixType::Fix2d
                    // What the receiver does not report cannot be gated on.
                    || g.hdop.is_some_and(|h| !(h.is_finite() && h <= self.cfg.gps_hdop_max))
                    || g.satellites
                        .is_some_and(|n| n < self.cfg.gps_min_satellites)
                {
                    return Err(Rejection::Quality);
                }
            }
        }
        Ok(())
    }

    /// Moves the filter's time base to `t_s` after the input clock jumped back for good. Held
    /// samples are dropped (their times are on the old clock); the last fix keeps its age.
    fn rebase_time(&mut self, t_s: f64) {
        let old = self.t_s.unwrap_or(t_s);
        let shift = t_s - old;
        self.t_s = Some(t_s);
        self.imu = None;
        self.compass = None;
        self.speed = None;
        self.depth_t_s = None;
        self.last_t_s = [None; 5];
        if let Some((t, p)) = self.last_fix {
            self.last_fix = Some((t + shift, p));
        }
        self.pos_history.clear();
        if let Some(start) = self.align.start_t_s.as_mut() {
            *start += shift;
        }
        self.stale_in_row = 0;
        self.counters.time_rebases += 1;
    }

    /// Ends the calibration at rest: biases from the mean rates, attitude from the mean
    /// specific force and the mean compass heading.
    fn finish_alignment(&mut self) {
        let a = self.align;
        if a.imu_samples > 0 {
            let n = a.imu_samples as f64;
            self.core.bias_rad_s = a.gyro_sum / n;
            let (roll, pitch) = tilt_from_specific_force(&(a.accel_sum / n));
            self.core.euler_rad.x = roll;
            self.core.euler_rad.y = pitch;
        }
        if a.compass_samples > 0 {
            self.core.euler_rad.z = self.aligned_heading_rad();
            self.yaw_initialised = true;
        }
        self.align.done = true;
    }

    /// The mean heading of the calibration at rest, true, rad.
    fn aligned_heading_rad(&self) -> f64 {
        let a = &self.align;
        let decl = if a.declination_applies {
            self.declination_rad
        } else {
            0.0
        };
        wrap_2pi(a.heading_sin_sum.atan2(a.heading_cos_sum) + decl)
    }

    /// A held compass reading as a true heading, rad (not wrapped).
    fn true_heading_rad(&self, h: &CompassHeld) -> f64 {
        if h.declination_applies {
            h.heading_rad + self.declination_rad
        } else {
            h.heading_rad
        }
    }

    /// Brings the state from its time to `t_s` with the held samples.
    fn propagate_to(&mut self, t_s: f64) {
        let Some(t0) = self.t_s else {
            self.t_s = Some(t_s);
            return;
        };
        let dt = t_s - t0;
        if dt <= 0.0 {
            return;
        }
        self.t_s = Some(t_s);
        if !self.align.done
            && self
                .align
                .start_t_s
                .is_some_and(|s| t_s - s >= self.cfg.calibration_s)
        {
            self.finish_alignment();
        }

        let imu_dt = self
            .imu
            .map_or(0.0, |h| (h.t_s + IMU_HOLD_S - t0).clamp(0.0, dt));
        let compass = self
            .compass
            .filter(|h| t0 - h.t_s <= COMPASS_TIMEOUT_S)
            .map(|h| (self.true_heading_rad(&h.value), h.value));
        let scale = self.core.speed_scale;
        let speed = self
            .speed
            .filter(|h| t0 - h.t_s <= SPEED_TIMEOUT_S)
            .map(|h| h.value * scale);
        let g = self.factors(dt);
        let c = &mut self.core;
        // Forward Euler: everything in this step uses the attitude at its start, so one set of
        // sines serves T, R and gravity.
        let (sr, cr) = c.euler_rad.x.sin_cos();
        let (sp, cp) = c.euler_rad.y.sin_cos();
        let (sy, cy) = c.euler_rad.z.sin_cos();

        if self.align.done {
            if imu_dt > 0.0 {
                let imu = self.imu.expect("imu_dt > 0 implies a held sample").value;
                let w = imu.gyro_rad_s - c.bias_rad_s;
                let tp = sp / cp;
                // T(φ, θ): body rates to Euler rates.
                let euler_rate = Vector3::new(
                    w.x + sr * tp * w.y + cr * tp * w.z,
                    cr * w.y - sr * w.z,
                    (sr * w.y + cr * w.z) / cp,
                );
                let mut corr = Vector3::zeros();
                // The tilt reference assumes the accelerometers sense only gravity; remove
                // the known part of the vehicle's own acceleration first (filter.md).
                let mut f = imu.accel_m_s2;
                if self.cfg.accel_compensation {
                    if let Some(u) = speed {
                        f.x -= self.speed_rate_m_s2;
                        f.y -= u * w.z;
                        f.z += u * w.y;
                    }
                }
                if (f.norm() - GRAVITY_M_S2).abs() <= self.cfg.accel_gate_m_s2 {
                    let (roll_a, pitch_a) = tilt_from_specific_force(&f);
                    corr.x = g.k1 * wrap_pi(roll_a - c.euler_rad.x);
                    corr.y = g.k1 * (pitch_a - c.euler_rad.y);
                }
                if let Some((psi_c, _)) = compass {
                    corr.z = g.k2 * wrap_pi(psi_c - c.euler_rad.z);
                }
                // Bias: low-pass of the corrections mapped back to body rates (T⁻¹).
                // Integrated over Δt the rate form −(1/τ)·T⁻¹·corr/Δt·Δt loses its Δt.
                let body_corr = Vector3::new(
                    corr.x - sp * corr.z,
                    cr * corr.y + sr * cp * corr.z,
                    -sr * corr.y + cr * cp * corr.z,
                );
                c.bias_rad_s -= body_corr / self.cfg.bias_tau_s;
                c.euler_rad += euler_rate * imu_dt + corr;
            } else if let Some((psi_c, h)) = compass {
                // No IMU: attitude from the compass alone.
                c.euler_rad.z = psi_c;
                if let Some(p) = h.pitch_rad {
                    c.euler_rad.y = p;
                }
                if let Some(r) = h.roll_rad {
                    c.euler_rad.x = r;
                }
            }
            c.euler_rad.x = wrap_pi(c.euler_rad.x);
            c.euler_rad.y = c.euler_rad.y.clamp(-PITCH_LIMIT_RAD, PITCH_LIMIT_RAD);
            c.euler_rad.z = wrap_2pi(c.euler_rad.z);
        }

        // Velocity through the water and position.
        let water_ne = speed.map(|u| Vector2::new(u * cp * cy, u * cp * sy));
        if imu_dt > 0.0 {
            let f = self
                .imu
                .expect("imu_dt > 0 implies a held sample")
                .value
                .accel_m_s2;
            // Gravity removed in body axes (filter.md), then turned to north and east by R.
            let ax = f.x - GRAVITY_M_S2 * sp;
            let ay = f.y + GRAVITY_M_S2 * sr * cp;
            let az = f.z + GRAVITY_M_S2 * cr * cp;
            let a_n = cy * cp * ax + (cy * sp * sr - sy * cr) * ay + (cy * sp * cr + sy * sr) * az;
            let a_e = sy * cp * ax + (sy * sp * sr + cy * cr) * ay + (sy * sp * cr - cy * sr) * az;
            c.vel_water_ne_m_s += Vector2::new(a_n, a_e) * imu_dt;
            if let Some(wn) = water_ne {
                c.vel_water_ne_m_s += (wn - c.vel_water_ne_m_s) * g.k3;
            }
        } else if let Some(wn) = water_ne {
            c.vel_water_ne_m_s = wn;
        }
        c.pos_ne_m += (c.vel_water_ne_m_s + c.cur_ne_m_s) * dt;
        let pos = c.pos_ne_m;
        while self
            .pos_history
            .front()
            .is_some_and(|(t, _)| t_s - t > GPS_DELAY_MAX_S)
        {
            self.pos_history.pop_front();
        }
        self.pos_history.push_back((t_s, pos));
    }

    /// The position the state had at `t_s` (linear between the recorded steps), or the current
    /// one for a time at or after the state's.
    fn position_at(&self, t_s: f64) -> Vector2<f64> {
        if self.t_s.is_none_or(|t| t_s >= t) {
            return self.core.pos_ne_m;
        }
        let i = self.pos_history.partition_point(|(t, _)| *t < t_s);
        match (
            i.checked_sub(1).and_then(|j| self.pos_history.get(j)),
            self.pos_history.get(i),
        ) {
            (Some(&(ta, pa)), Some(&(tb, pb))) if tb > ta => {
                pa + (pb - pa) * ((t_s - ta) / (tb - ta))
            }
            (_, Some(&(_, p))) | (Some(&(_, p)), None) => p,
            (None, None) => self.core.pos_ne_m,
        }
    }

    fn take_imu(&mut self, t_s: f64, s: ImuSample) {
        if !self.align.done {
            let a = &mut self.align;
            a.start_t_s.get_or_insert(t_s);
            a.imu_samples += 1;
            a.gyro_sum += s.gyro_rad_s;
            a.accel_sum += s.accel_m_s2;
            let (roll, pitch) = tilt_from_specific_force(&(a.accel_sum / a.imu_samples as f64));
            self.core.euler_rad.x = roll;
            self.core.euler_rad.y = pitch;
            if self.cfg.calibration_s <= 0.0 {
                self.finish_alignment();
            }
        }
        self.imu = Some(Held { t_s, value: s });
    }

    /// A reading as the filter holds it: the deviation table applied to a compass's own
    /// reading, the instrument's variation to a magnetic one that comes with it.
    fn resolve_heading(&self, s: &CompassSample) -> CompassHeld {
        let base = match (&self.cfg.deviation, s.north) {
            (Some(table), HeadingNorth::Compass) => table.correct(s.heading_rad),
            _ => wrap_2pi(s.heading_rad),
        };
        let (heading_rad, declination_applies) = match (s.north, s.variation_rad) {
            (HeadingNorth::True, _) => (base, false),
            (_, Some(v)) => (wrap_2pi(base + v), false),
            (_, None) => (base, true),
        };
        CompassHeld {
            heading_rad,
            declination_applies,
            pitch_rad: s.pitch_rad,
            roll_rad: s.roll_rad,
        }
    }

    fn take_compass(&mut self, t_s: f64, s: CompassSample) {
        let held = self.resolve_heading(&s);
        let psi_c = wrap_2pi(self.true_heading_rad(&held));
        if !self.align.done {
            let a = &mut self.align;
            a.start_t_s.get_or_insert(t_s);
            a.compass_samples += 1;
            a.heading_sin_sum += held.heading_rad.sin();
            a.heading_cos_sum += held.heading_rad.cos();
            a.declination_applies = held.declination_applies;
            self.core.euler_rad.z = self.aligned_heading_rad();
        } else if !self.yaw_initialised || !self.live(Sensor::Imu) {
            // First heading after the calibration, or no IMU: the compass is the attitude.
            self.core.euler_rad.z = psi_c;
            self.yaw_initialised = true;
            if !self.live(Sensor::Imu) {
                if let Some(p) = s.pitch_rad {
                    self.core.euler_rad.y = p.clamp(-PITCH_LIMIT_RAD, PITCH_LIMIT_RAD);
                }
                if let Some(r) = s.roll_rad {
                    self.core.euler_rad.x = r;
                }
            }
        }
        self.compass_innovation_rad = wrap_pi(psi_c - self.core.euler_rad.z);
        self.compass = Some(Held { t_s, value: held });
    }

    fn take_speed(&mut self, t_s: f64, u: f64) {
        self.speed_rate_m_s2 = match self.speed {
            Some(prev) if t_s - prev.t_s > 0.0 && t_s - prev.t_s <= SPEED_TIMEOUT_S => {
                let dt = t_s - prev.t_s;
                let raw = (u - prev.value) / dt;
                let a = -(-dt / SPEED_RATE_TAU_S).exp_m1();
                self.speed_rate_m_s2 + a * (raw - self.speed_rate_m_s2)
            }
            _ => 0.0,
        };
        let cp = self.core.euler_rad.y.cos();
        let (sy, cy) = self.core.euler_rad.z.sin_cos();
        let along = self.core.vel_water_ne_m_s.dot(&Vector2::new(cy, sy)) / cp.max(1e-3);
        self.water_speed_innovation_m_s = u * self.core.speed_scale - along;
        self.speed = Some(Held { t_s, value: u });
    }

    fn take_gps(&mut self, t_s: f64, fix: &GpsFix) -> Result<(), Rejection> {
        let p = GeoPoint::new(fix.lat_deg, fix.lon_deg, fix.alt_m);
        let utc = fix
            .utc_unix_s
            .or_else(|| self.cfg.utc_at_t0_s.map(|u| u + t_s));
        let frame = match self.frame {
            Some(f) => f,
            None => {
                // The first valid fix is the origin.
                let f = LocalFrame::new(p);
                self.frame = Some(f);
                self.core.pos_ne_m = Vector2::zeros();
                self.last_fix = Some((t_s, Vector2::zeros()));
                if let Some(u) = utc {
                    self.update_declination(p, u);
                }
                self.gps_fixes_used += 1;
                return Ok(());
            }
        };
        let ned = frame.to_ned(&p);
        let z = Vector2::new(ned[0], ned[1]);
        if let Some((t_last, z_last)) = self.last_fix {
            let allowed = self.cfg.gps_max_speed_m_s * (t_s - t_last) + GPS_JUMP_SLACK_M;
            if (z - z_last).norm() > allowed {
                self.gps_jumps_in_row += 1;
                if self.gps_jumps_in_row < GPS_JUMPS_BEFORE_RESET {
                    return Err(Rejection::Jump);
                }
                // The fixes agree with each other and not with the past: believe them.
                self.core.pos_ne_m = z;
                self.last_fix = Some((t_s, z));
                self.gps_jumps_in_row = 0;
                self.gps_fixes_used += 1;
                return Ok(());
            }
        }
        self.gps_jumps_in_row = 0;
        // The difference is taken before the reset (the diagram's note), against the position
        // the filter had at the fix's own time when the fix arrived late.
        let e = z - self.position_at(t_s);
        self.gps_innovation_ne_m = e;
        if let Some((t_last, _)) = self.last_fix {
            let dt = (t_s - t_last).max(0.05);
            let speed_live = self.speed.is_some_and(|h| t_s - h.t_s <= SPEED_TIMEOUT_S);
            if speed_live {
                let u = self.speed.map_or(0.0, |h| h.value);
                if self.cfg.k5 > 0.0 && u * self.core.speed_scale > SCALE_MIN_SPEED_M_S {
                    // The part of the velocity error along the heading, relative to the speed,
                    // is the log's scale error, once turns have averaged the current out of it.
                    let (sy, cy) = self.core.euler_rad.z.sin_cos();
                    let along_m_s = (e / dt).dot(&Vector2::new(cy, sy));
                    self.core.speed_scale = (self.core.speed_scale + self.cfg.k5 * along_m_s / u)
                        .clamp(SPEED_SCALE_MIN, SPEED_SCALE_MAX);
                }
                let c = &mut self.core.cur_ne_m_s;
                *c += e * (self.cfg.k4 / dt);
                let n = c.norm();
                if n > self.cfg.current_max_m_s {
                    *c *= self.cfg.current_max_m_s / n;
                }
            } else {
                // No water speed: the error is the inertial velocity's, not the current's.
                self.core.vel_water_ne_m_s += e * (self.cfg.k4 / dt);
            }
        }
        self.core.pos_ne_m += e * self.cfg.kp;
        self.last_fix = Some((t_s, z));
        self.gps_fixes_used += 1;
        if let Some(u) = utc {
            let moved = self.declination_from.is_none_or(|(q, _)| {
                let d = LocalFrame::new(q).to_ned(&p);
                d[0].hypot(d[1]) > DECLINATION_RECOMPUTE_M
            });
            if moved {
                self.update_declination(p, u);
            }
        }
        Ok(())
    }

    fn live(&self, sensor: Sensor) -> bool {
        let Some(t) = self.t_s else { return false };
        let age = |h: Option<f64>, limit: f64| h.is_some_and(|ht| t - ht <= limit);
        match sensor {
            Sensor::Imu => age(self.imu.map(|h| h.t_s), IMU_HOLD_S * 2.0),
            Sensor::Compass => age(self.compass.map(|h| h.t_s), COMPASS_TIMEOUT_S),
            Sensor::WaterSpeed => age(self.speed.map(|h| h.t_s), SPEED_TIMEOUT_S),
            Sensor::Depth => age(self.depth_t_s, DEPTH_TIMEOUT_S),
            Sensor::Gps => age(self.last_fix.map(|f| f.0), GPS_LIVE_S),
        }
    }
}

/// Roll and pitch (rad) of a specific force in body axes, as if it were gravity alone.
/// atan2 forms of the paper's θ = asin(f_x/g), φ = −asin(f_y/(g·cos θ)): the same at rest, but
/// free of the asin domain and of the accelerometers' scale error.
#[inline]
pub fn tilt_from_specific_force(f: &Vector3<f64>) -> (f64, f64) {
    let roll = (-f.y).atan2(-f.z);
    // sqrt, not hypot: the components are of order g, far from overflow, and hypot is slow.
    let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
    (roll, pitch)
}

impl Estimator for ComplementaryFilter {
    fn handle(&mut self, m: &Measurement) {
        let sensor = m.sample.sensor();
        if !m.t_s.is_finite() {
            return self.reject(sensor, Rejection::NotFinite);
        }
        let late_gps = matches!(m.sample, Sample::Gps(_))
            && self
                .t_s
                .is_some_and(|t| m.t_s < t && t - m.t_s <= GPS_DELAY_MAX_S);
        if let Some(t) = self.t_s.filter(|_| !late_gps) {
            if m.t_s < t {
                if t - m.t_s > CLOCK_JUMP_S {
                    self.stale_in_row += 1;
                    if self.stale_in_row < CLOCK_JUMP_COUNT {
                        return self.reject(sensor, Rejection::Stale);
                    }
                    self.rebase_time(m.t_s);
                } else {
                    return self.reject(sensor, Rejection::Stale);
                }
            }
        }
        if self.last_t_s[sensor as usize].is_some_and(|last| m.t_s <= last) {
            return self.reject(sensor, Rejection::Stale);
        }
        if let Err(why) = self.validate(&m.sample) {
            return self.reject(sensor, why);
        }
        self.stale_in_row = 0;
        let good = self.core;
        self.propagate_to(m.t_s);
        match &m.sample {
            Sample::Imu(s) => self.take_imu(m.t_s, *s),
            Sample::Compass(s) => self.take_compass(m.t_s, *s),
            Sample::Magnetometer(s) => {
                let (roll, pitch) = (self.core.euler_rad.x, self.core.euler_rad.y);
                match tilt_compensated_heading_rad(s.field_body.into(), roll, pitch) {
                    Some(h) => self.take_compass(m.t_s, CompassSample::compass(h)),
                    None => return self.reject(sensor, Rejection::Absurd),
                }
            }
            Sample::WaterSpeed(s) => self.take_speed(m.t_s, s.speed_m_s),
            Sample::Depth(s) => {
                self.core.depth_m = s.depth_m;
                self.depth_t_s = Some(m.t_s);
            }
            Sample::Gps(fix) => {
                if let Err(why) = self.take_gps(m.t_s, fix) {
                    // The state was still propagated to the fix's time; only the fix is unused.
                    self.last_t_s[sensor as usize] = Some(m.t_s);
                    return self.reject(sensor, why);
                }
            }
        }
        if !self.core.is_finite() {
            // Cannot happen with validated inputs; if it ever does, the state is never NaN.
            self.core = good;
            self.counters.state_restores += 1;
        }
        self.last_t_s[sensor as usize] = Some(m.t_s);
        self.counters.sensors[sensor as usize].accepted += 1;
    }

    fn state(&self) -> NavState {
        let c = &self.core;
        let pos_ned = [c.pos_ne_m.x, c.pos_ne_m.y, c.depth_m];
        let mut live = [false; 5];
        for s in Sensor::ALL {
            live[s as usize] = self.live(s);
        }
        NavState {
            t_s: self.t_s.unwrap_or(0.0),
            rates_rad_s: match self.imu {
                Some(h) if self.live(Sensor::Imu) => h.value.gyro_rad_s - c.bias_rad_s,
                _ => Vector3::zeros(),
            },
            roll_rad: c.euler_rad.x,
            pitch_rad: c.euler_rad.y,
            yaw_rad: c.euler_rad.z,
            vel_ne_m_s: c.vel_water_ne_m_s + c.cur_ne_m_s,
            pos_ne_m: c.pos_ne_m,
            depth_m: c.depth_m,
            origin: self.frame.map(|f| f.origin),
            position: self.frame.map(|f| f.to_geo(pos_ned)),
            current_ne_m_s: c.cur_ne_m_s,
            speed_scale: c.speed_scale,
            gyro_bias_rad_s: c.bias_rad_s,
            declination_rad: self.declination_rad,
            aligned: self.align.done,
            gps_fixes_used: self.gps_fixes_used,
            last_gps_t_s: self.last_fix.map(|f| f.0),
            live,
            compass_innovation_rad: self.compass_innovation_rad,
            water_speed_innovation_m_s: self.water_speed_innovation_m_s,
            gps_innovation_ne_m: self.gps_innovation_ne_m,
            counters: self.counters,
        }
    }

    fn begin_calibration(&mut self) {
        self.align = Alignment::default();
    }

    fn set_config(&mut self, cfg: FilterConfig) {
        if self.frame.is_none() {
            self.frame = cfg.origin.map(LocalFrame::new);
        }
        self.cfg = cfg;
        self.factors.dt_s = f64::NAN;
        self.apply_declination_config();
        if let Some((p, utc)) = self.declination_from {
            self.update_declination(p, utc);
        }
    }
}
