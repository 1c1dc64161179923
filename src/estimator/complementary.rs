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
use super::common::{
    reference_field_ned, resolve_heading, same_step, Clock, CompassHeld, HardIron, LogVerdict,
    MagFieldCheck, MagVerdict, RestDetector, COMPASS_TIMEOUT_S, GPS_DELAY_MAX_S, GRAVITY_M_S2,
    IMU_HOLD_S, REST_MAX_SPEED_M_S, REST_MAX_VELOCITY_M_S, SPEED_TIMEOUT_S,
};
use super::interface::{Bookkeeping, Held, Solution};
use super::logcal::LogCalibration;
use super::{Estimator, FilterConfig, NavState, Rejection};
use crate::calibrate::mag_correction::tilt_compensated_heading_rad;
use crate::measurement::{CompassSample, GpsFix, ImuSample, Measurement, Sample, Sensor};
use nalgebra::{Matrix3, UnitQuaternion, Vector2, Vector3};
use std::collections::VecDeque;

/// Time constant of the low-pass on the differentiated water speed (s): a paddle wheel's noise
/// differentiated at 10 Hz is far larger than any real du/dt.
const SPEED_RATE_TAU_S: f64 = 2.0;
/// Slack added to the GPS jump limit, m (DGPS noise, a receiver's own filter settling).
const GPS_JUMP_SLACK_M: f64 = 25.0;
/// After this many jumps in a row the fixes are believed and the position is reset to them.
const GPS_JUMPS_BEFORE_RESET: u32 = 5;
/// The water-speed scale is learnt only above this speed (m/s): below it a log wheel's
/// threshold, not its scale, makes the error.
const SCALE_MIN_SPEED_M_S: f64 = 0.5;
/// Bounds of the learnt water-speed scale.
const SPEED_SCALE_MIN: f64 = 0.5;
const SPEED_SCALE_MAX: f64 = 2.0;
/// How long compass headings must stay beyond `SANS_HDG_GATE` to be believed, s: longer than a
/// spike (a thruster's field switching, a burst of bad samples), short against the gyro drift
/// that would make the heading really that far off.
pub const HEADING_GATE_HOLD_S: f64 = 3.0;
/// At rest the biases move toward the mean rate with this time constant, s: fast against the
/// bias's own drift, slow against the rest detector's 0.5 s low-pass.
const REST_BIAS_TAU_S: f64 = 2.0;
/// A tilt error beyond 90° whose sine is below this has no direction to correct along (the
/// measured down is the estimated up to rounding); the next sample's noise gives it one.
const TILT_MIN_SIN: f64 = 1e-12;

/// The numeric state; copied after every good step so a non-finite value can be undone.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Core {
    /// The attitude, body FRD to NED: what the filter integrates and corrects. A quaternion
    /// has no attitude where it cannot turn (the Euler angles' T is singular at ±90° of pitch).
    q: UnitQuaternion<f64>,
    /// Roll, pitch and yaw (ZYX, rad) exactly as a reference set them ([`Core::set_euler`]);
    /// `None` once the gyros have turned `q`, when [`Core::euler`] derives them from it. Derived
    /// only when asked: the IMU step needs the rotation matrix, not the angles, and three
    /// inverse trigonometric functions per step were most of its time.
    euler_set_rad: Option<Vector3<f64>>,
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
    /// Sets the attitude (body FRD to NED) and its Euler angles.
    fn set_q(&mut self, q: UnitQuaternion<f64>) {
        self.q = q;
        self.euler_set_rad = None;
    }

    /// Roll (−π, π], pitch [−π/2, π/2], yaw [0, 2π) of the attitude (ZYX), rad.
    fn euler(&self) -> Vector3<f64> {
        self.euler_set_rad.unwrap_or_else(|| {
            let (roll, pitch, yaw) = self.q.euler_angles();
            // nalgebra may give a roll of −π itself; the outputs keep it in (−π, π].
            Vector3::new(wrap_pi(roll), pitch, wrap_2pi(yaw))
        })
    }

    /// The yaw of [`Core::euler`] from the rotation matrix `r` of `q` (body FRD to NED), rad
    /// [0, 2π): one arctangent where the angles take three.
    fn yaw_rad(&self, r: &Matrix3<f64>) -> f64 {
        match self.euler_set_rad {
            Some(e) => e.z,
            // Away from ±90° of pitch, nalgebra's ZYX yaw is this arctangent; at the
            // singularity it picks its own convention, which the full derivation keeps.
            None if r[(2, 0)].abs() < 1.0 - f64::EPSILON => wrap_2pi(r[(1, 0)].atan2(r[(0, 0)])),
            None => self.euler().z,
        }
    }

    /// The yaw alone, rad [0, 2π): [`Core::yaw_rad`] on `q`'s rotation matrix, for a reference
    /// that needs the heading and not the tilt (a derivation of all three angles costs about
    /// three times one arctangent, and the compass comes ten times a second).
    fn yaw(&self) -> f64 {
        self.yaw_rad(self.q.to_rotation_matrix().matrix())
    }

    /// Sets the attitude from roll, pitch (within ±π/2) and yaw (ZYX, rad), as the references
    /// give them. The angles are kept as given, not taken back from `q`: a reference that sets
    /// one of them (the accelerometers roll and pitch, the compass yaw) leaves the others bit
    /// for bit, so the order of an instant's measurements changes nothing.
    fn set_euler(&mut self, roll_rad: f64, pitch_rad: f64, yaw_rad: f64) {
        self.q = UnitQuaternion::from_euler_angles(roll_rad, pitch_rad, yaw_rad);
        self.euler_set_rad = Some(Vector3::new(
            wrap_pi(roll_rad),
            pitch_rad,
            wrap_2pi(yaw_rad),
        ));
    }

    fn is_finite(&self) -> bool {
        self.q.coords.iter().all(|v| v.is_finite())
            && self
                .euler_set_rad
                .is_none_or(|e| e.iter().all(|v| v.is_finite()))
            && self.vel_water_ne_m_s.iter().all(|v| v.is_finite())
            && self.pos_ne_m.iter().all(|v| v.is_finite())
            && self.cur_ne_m_s.iter().all(|v| v.is_finite())
            && self.bias_rad_s.iter().all(|v| v.is_finite())
            && self.depth_m.is_finite()
            && self.speed_scale.is_finite()
    }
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
    /// Time, held readings (the compass's as corrected), origin, declination, calibration at
    /// rest, fixes used, innovations and counters, kept as the Kalman filter keeps them.
    book: Bookkeeping<CompassHeld>,
    /// Low-passed d(speed)/dt, m/s².
    speed_rate_m_s2: f64,
    clock: Clock,
    yaw_initialised: bool,
    /// Recent (time, position) of the state, to fuse a late GPS fix at its own time.
    pos_history: VecDeque<(f64, Vector2<f64>)>,
    gps_jumps_in_row: u32,
    /// Since when compass headings have been beyond the heading gate, s.
    heading_gated_since: Option<f64>,
    factors: GainFactors,
    /// The log's calibration learnt from GPS (SANS_LC_EN); unused when off.
    logcal: LogCalibration,
    /// Whether the magnetometer's field is the Earth's, from its strength and dip.
    mag_check: MagFieldCheck,
    /// The magnetometer's hard-iron offset, body axes, and the last magnetometer time, s.
    hard_iron: HardIron,
    mag_t_s: Option<f64>,
    rest: RestDetector,
    /// The IMU sample held has not been through rest detection yet; the time of the last that
    /// was, s.
    rest_pending: bool,
    rest_t_s: Option<f64>,
}

impl ComplementaryFilter {
    pub fn new(cfg: FilterConfig) -> Self {
        ComplementaryFilter {
            core: Core {
                q: UnitQuaternion::identity(),
                euler_set_rad: Some(Vector3::zeros()),
                vel_water_ne_m_s: Vector2::zeros(),
                pos_ne_m: Vector2::zeros(),
                cur_ne_m_s: Vector2::zeros(),
                bias_rad_s: Vector3::zeros(),
                depth_m: 0.0,
                speed_scale: 1.0,
            },
            book: Bookkeeping::new(&cfg),
            speed_rate_m_s2: 0.0,
            clock: Clock::default(),
            yaw_initialised: false,
            pos_history: VecDeque::with_capacity(512),
            gps_jumps_in_row: 0,
            heading_gated_since: None,
            factors: GainFactors {
                dt_s: f64::NAN,
                k1: 0.0,
                k2: 0.0,
                k3: 0.0,
            },
            logcal: LogCalibration::new(&cfg.log_cal),
            mag_check: MagFieldCheck::default(),
            hard_iron: HardIron::default(),
            mag_t_s: None,
            rest: RestDetector::default(),
            rest_pending: false,
            rest_t_s: None,
            cfg,
        }
    }

    /// A filter that carries on from another estimator's solution (a switch of SANS_FILTER):
    /// aligned, at the solution's time, with its attitude, velocity, position, current, biases,
    /// origin and counters. Held samples start afresh: the next of each sensor arrives soon.
    pub fn from_state(cfg: FilterConfig, s: &NavState) -> Self {
        let mut f = ComplementaryFilter::new(cfg);
        f.core = Core {
            q: UnitQuaternion::identity(),
            euler_set_rad: Some(Vector3::zeros()),
            vel_water_ne_m_s: s.vel_ne_m_s - s.current_ne_m_s,
            pos_ne_m: s.pos_ne_m,
            cur_ne_m_s: s.current_ne_m_s,
            bias_rad_s: s.gyro_bias_rad_s,
            depth_m: s.depth_m,
            speed_scale: s.speed_scale,
        };
        f.core.set_q(s.attitude);
        f.book = Bookkeeping::from_state(&f.cfg, s);
        f.yaw_initialised = s.aligned;
        f
    }

    fn factors(&mut self, dt_s: f64) -> GainFactors {
        if !same_step(self.factors.dt_s, dt_s) {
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

    /// What this filter holds of its own on the old clock, after the time base moved
    /// ([`Bookkeeping::admit`]): dropped, the calibration of the log restarted.
    fn rebased(&mut self) {
        self.heading_gated_since = None;
        self.mag_check.rebased();
        self.mag_t_s = None;
        self.rest.reset();
        self.rest_pending = false;
        self.rest_t_s = None;
        self.pos_history.clear();
        self.logcal.restart();
    }

    /// Ends the calibration at rest: biases from the mean rates, attitude from the mean
    /// specific force and the mean compass heading.
    fn finish_alignment(&mut self) {
        let a = self.book.align;
        let e = self.core.euler();
        let (mut roll, mut pitch, mut yaw) = (e.x, e.y, e.z);
        if let (Some(bias), Some(tilt)) = (a.gyro_mean_rad_s(), a.tilt_rad()) {
            self.core.bias_rad_s = bias;
            (roll, pitch) = tilt;
        }
        if a.compass_samples > 0 {
            yaw = a.heading_rad(self.book.decl.rad);
            self.yaw_initialised = true;
        }
        self.core.set_euler(roll, pitch, yaw);
        self.book.align.done = true;
    }

    /// Brings the state from its time to `t_s` with the held samples.
    // Long: the paper's Fig. 2 step (attitude, biases, velocity, position) in the order of its
    // equations, every part on the one rotation matrix of the step's start; split, the parts
    // would pass a dozen shared locals between them, and the step is the unit's hot path.
    fn propagate_to(&mut self, t_s: f64) {
        let Some(t0) = self.book.t_s else {
            self.book.t_s = Some(t_s);
            return;
        };
        let dt = t_s - t0;
        if dt <= 0.0 {
            return;
        }
        self.book.t_s = Some(t_s);
        if self.book.align.due(t_s, self.cfg.calibration_s) {
            self.finish_alignment();
        }
        self.detect_rest();

        let imu_dt = self
            .book
            .imu
            .map_or(0.0, |h| (h.t_s + IMU_HOLD_S - t0).clamp(0.0, dt));
        let compass = self
            .book
            .compass
            .filter(|h| t0 - h.t_s <= COMPASS_TIMEOUT_S)
            .map(|h| (self.book.decl.true_heading_rad(&h.value), h.value));
        let scale = self.core.speed_scale;
        let speed_read = self
            .book
            .speed
            .filter(|h| t0 - h.t_s <= SPEED_TIMEOUT_S)
            .map(|h| h.value);
        let speed = speed_read.map(|u| u * scale);
        let g = self.factors(dt);
        let c = &mut self.core;
        // Forward Euler: everything in this step uses the attitude at its start, so one
        // rotation matrix R (body FRD to NED) serves the corrections, gravity and the velocity.
        let r = *c.q.to_rotation_matrix().matrix();
        let yaw = c.yaw_rad(&r);
        // Local down in body axes, the third row of R, (−sin θ, sin φ cos θ, cos φ cos θ): the
        // axis of a pure heading change, and gravity's direction.
        let down_body = Vector3::new(r[(2, 0)], r[(2, 1)], r[(2, 2)]);

        if self.book.align.done {
            if imu_dt > 0.0 {
                let imu = self
                    .book
                    .imu
                    .expect("imu_dt > 0 implies a held sample")
                    .value;
                let w = imu.gyro_rad_s - c.bias_rad_s;
                // The paper integrates the Euler angles through T(φ, θ), singular at ±90° of
                // pitch. Here the body rates turn the quaternion, and each of the paper's
                // corrections is the small body rotation that makes the same change of
                // attitude: its T⁻¹·(ΔφK1, ΔθK1, ΔψK2), the vector its bias law already uses.
                let mut body_corr = Vector3::zeros();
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
                let f_norm = f.norm();
                if (f_norm - GRAVITY_M_S2).abs() <= self.cfg.accel_gate_m_s2 {
                    // K1: turn the estimated down toward the measured one, −f/|f|, about the
                    // axis square to both, by K1·|f|/g·sin(angle) (and no faster than at 90°).
                    // Level and at rest its x and y components are the paper's K1·(φ_a − φ̂)
                    // and K1·(θ_a − θ̂) to first order; unlike them it is defined at any
                    // attitude (φ_a means nothing with the body's x axis vertical). Linear in
                    // f, it sums the vehicle's own acceleration as a change of velocity, which
                    // comes back out when the vehicle slows or turns back (the paper's asin
                    // forms, or a normalised f, would leave a part of each swing in the tilt).
                    let mut corr = (f / -GRAVITY_M_S2).cross(&down_body);
                    if f.dot(&down_body) > 0.0 {
                        // Beyond 90° sin falls again; at 180° it would not turn at all.
                        let sin_a = corr.norm();
                        if sin_a > TILT_MIN_SIN {
                            corr *= f_norm / GRAVITY_M_S2 / sin_a;
                        }
                    }
                    body_corr += corr * g.k1;
                }
                if let Some((psi_c, _)) = compass {
                    // K2: a turn about local down by the wrapped heading error, which changes
                    // the yaw alone, exactly as the paper's ψ̂ += K2·(ψ_c − ψ̂).
                    body_corr += down_body * (g.k2 * wrap_pi(psi_c - yaw));
                }
                // Bias: low-pass of the corrections as body rates (the paper's T⁻¹·corrections).
                // Integrated over Δt the rate form −(1/τ)·body_corr/Δt·Δt loses its Δt.
                c.bias_rad_s -= body_corr / self.cfg.bias_tau_s;
                let turn = UnitQuaternion::from_scaled_axis(w * imu_dt + body_corr);
                let mut q = c.q * turn;
                // Rounding would slowly stretch it off the unit sphere.
                q.renormalize_fast();
                c.set_q(q);
            } else if let Some((psi_c, h)) = compass {
                // No IMU: attitude from the compass alone.
                let e = c.euler();
                let roll = h.roll_rad.unwrap_or(e.x);
                let pitch = h.pitch_rad.unwrap_or(e.y);
                c.set_euler(roll, pitch, psi_c);
            }
        }

        // Velocity through the water and position. Without an IMU the compass has just set
        // the attitude, and the water speed goes along that heading, not the previous one.
        let (r, yaw) = if imu_dt > 0.0 {
            (r, yaw)
        } else {
            let r = *c.q.to_rotation_matrix().matrix();
            (r, c.yaw_rad(&r))
        };
        let water_ne = if self.cfg.log_cal.enabled {
            // The reading along the heading, through the learnt scale and heading offset.
            // (cos θ cos ψ, cos θ sin ψ): the body's x axis, north and east, the first column of R.
            let read_ne = speed_read.map(|u| Vector2::new(u * r[(0, 0)], u * r[(1, 0)]));
            self.logcal.integrate(dt, read_ne, yaw);
            read_ne.map(|w| self.logcal.water_velocity_ne_m_s(w, yaw))
        } else {
            speed.map(|u| Vector2::new(u * r[(0, 0)], u * r[(1, 0)]))
        };
        if imu_dt > 0.0 {
            let f = self
                .book
                .imu
                .expect("imu_dt > 0 implies a held sample")
                .value
                .accel_m_s2;
            // Gravity removed in body axes (filter.md), then turned to north and east by R.
            let a_body = f + down_body * GRAVITY_M_S2;
            // Along x, the axis the log measures: what the stuck-log check expects of it.
            self.book.log.carry(a_body.x * imu_dt);
            let a_n = r.row(0).transpose().dot(&a_body);
            let a_e = r.row(1).transpose().dot(&a_body);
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

    /// Moves the position, and the recent positions a late fix is compared with: without them
    /// the next late fix would find the error this correction removed, and take it again.
    fn shift_position(&mut self, d_ne_m: Vector2<f64>) {
        self.core.pos_ne_m += d_ne_m;
        for (_, p) in self.pos_history.iter_mut() {
            *p += d_ne_m;
        }
    }

    /// The position the state had at `t_s` (linear between the recorded steps), or the current
    /// one for a time at or after the state's.
    fn position_at(&self, t_s: f64) -> Vector2<f64> {
        if self.book.t_s.is_none_or(|t| t_s >= t) {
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

    /// Rest detection on the IMU sample held, once the instant it came in is over (so that
    /// the water speed of the same instant is known whatever the order they came in): at rest
    /// the biases move toward the mean rate.
    fn detect_rest(&mut self) {
        let Some(Held { t_s, value: s }) = self.book.imu.filter(|_| self.rest_pending) else {
            return;
        };
        self.rest_pending = false;
        let speed_m_s = self
            .book
            .speed
            .filter(|h| t_s - h.t_s <= SPEED_TIMEOUT_S)
            .map(|h| h.value * self.core.speed_scale);
        // Without a water speed or GPS nothing says how fast the unit goes: a steady cruise or a
        // slow steady turn looks like rest to the IMU, and would put the turn into the biases
        // (auv-survey without its log: 20.8 m median error at the fixes against 2.0 m). So this
        // filter detects rest only with one of them.
        if speed_m_s.is_none() && !self.book.live(Sensor::Gps) {
            return;
        }
        // The velocity means something only with GPS (without it, it is the accelerometers'
        // integral, which wanders).
        let moving = speed_m_s.is_some_and(|u| u > REST_MAX_SPEED_M_S)
            || (self.book.live(Sensor::Gps)
                && (self.core.vel_water_ne_m_s + self.core.cur_ne_m_s).norm()
                    > REST_MAX_VELOCITY_M_S);
        let dt = self
            .rest_t_s
            .map_or(0.0, |t0| (t_s - t0).clamp(0.0, IMU_HOLD_S));
        self.rest_t_s = Some(t_s);
        if let Some(rate) = self
            .rest
            .update(t_s, &s.gyro_rad_s, &s.accel_m_s2, moving, &self.cfg)
            .filter(|_| self.book.align.done)
        {
            // At rest the mean rate is the bias (the attitude corrections' low-pass is far
            // slower, SANS_BIAS_TAU).
            let a = -(-dt / REST_BIAS_TAU_S).exp_m1();
            self.core.bias_rad_s += a * (rate - self.core.bias_rad_s);
        }
    }

    fn take_imu(&mut self, t_s: f64, s: ImuSample) {
        if !self.book.align.done {
            self.book.align.take_imu(t_s, s.gyro_rad_s, s.accel_m_s2);
            let (roll, pitch) = self
                .book
                .align
                .tilt_rad()
                .expect("an IMU sample was just taken");
            self.core.set_euler(roll, pitch, self.core.euler().z);
            if self.cfg.calibration_s <= 0.0 {
                self.finish_alignment();
            }
        }
        self.rest_pending = true;
        self.book.imu = Some(Held { t_s, value: s });
    }

    /// A magnetometer sample: its hard-iron offset removed, judged by its strength and dip
    /// (levelled with the filter's roll and pitch) and, in the Earth's field, levelled into a
    /// heading as a compass reading.
    fn take_magnetometer(&mut self, t_s: f64, field_body: Vector3<f64>) -> Result<(), Rejection> {
        let e = self.core.euler();
        let (roll, pitch, yaw) = (e.x, e.y, e.z);
        let field = field_body - self.hard_iron.offset_body;
        if self.book.align.done && self.yaw_initialised {
            let dt = self.mag_t_s.map_or(0.0, |t| t_s - t);
            self.mag_t_s = Some(t_s);
            let level = UnitQuaternion::from_euler_angles(roll, pitch, 0.0) * field;
            let horizontal = level.x.hypot(level.y);
            let (norm, dip) = (field.norm(), level.z.atan2(horizontal));
            if let Some((n0, d0)) = self.mag_check.reference() {
                let reference = reference_field_ned(n0, d0, self.book.decl.rad);
                let q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
                let tau = self.cfg.mag_hard_iron_tau_s;
                self.hard_iron.update(&field_body, &q, &reference, dt, tau);
            }
            let rate = self
                .book
                .imu
                .map_or(0.0, |h| (h.value.gyro_rad_s - self.core.bias_rad_s).norm());
            if self.mag_check.check(t_s, norm, dip, rate, &self.cfg) == MagVerdict::Disturbed {
                // The heading coasts on the gyros from now: the last heading held is not
                // pulled toward for the compass's timeout (the body turns meanwhile), and the
                // heading gate's clock is not run by a field that is not believed.
                self.book.compass = None;
                self.heading_gated_since = None;
                return Err(Rejection::MagDisturbed);
            }
            self.mag_check.learn(norm, dip, dt);
        }
        match tilt_compensated_heading_rad(field.into(), roll, pitch) {
            Some(h) => self.take_compass(t_s, CompassSample::compass(h)),
            None => Err(Rejection::Absurd),
        }
    }

    fn take_compass(&mut self, t_s: f64, s: CompassSample) -> Result<(), Rejection> {
        let held = resolve_heading(&self.cfg, &s);
        let psi_c = wrap_2pi(self.book.decl.true_heading_rad(&held));
        let innovation_rad = wrap_pi(psi_c - self.core.yaw());
        let gate = self.cfg.heading_gate_rad;
        if self.book.align.done && self.yaw_initialised && self.book.live(Sensor::Imu) && gate > 0.0
        {
            // A spike (a motor's field, a bad sample) is far from the gyro-carried heading for
            // a moment; a heading that stays far is the truth the gyros missed, and is taken.
            if innovation_rad.abs() > gate {
                let since = *self.heading_gated_since.get_or_insert(t_s);
                if t_s - since < HEADING_GATE_HOLD_S {
                    self.book.compass_innovation_rad = innovation_rad;
                    self.book.compass_heading_rad = Some(psi_c);
                    return Err(Rejection::Outlier);
                }
            } else {
                self.heading_gated_since = None;
            }
        }
        if !self.book.align.done {
            self.book.align.take_heading(t_s, &held);
            let e = self.core.euler();
            self.core
                .set_euler(e.x, e.y, self.book.align.heading_rad(self.book.decl.rad));
        } else if !self.yaw_initialised || !self.book.live(Sensor::Imu) {
            // First heading after the calibration, or no IMU: the compass is the attitude.
            let e = self.core.euler();
            let (mut roll, mut pitch) = (e.x, e.y);
            self.yaw_initialised = true;
            if !self.book.live(Sensor::Imu) {
                pitch = s.pitch_rad.unwrap_or(pitch);
                roll = s.roll_rad.unwrap_or(roll);
            }
            self.core.set_euler(roll, pitch, psi_c);
        }
        self.book.compass_innovation_rad = wrap_pi(psi_c - self.core.yaw());
        self.book.compass_heading_rad = Some(psi_c);
        self.book.compass = Some(Held { t_s, value: held });
        Ok(())
    }

    fn take_speed(&mut self, t_s: f64, reading_m_s: f64) -> Result<(), Rejection> {
        // The body's x axis, north and east, is the first column of R, cos θ·(cos ψ, sin ψ): the
        // velocity along the heading is its dot product over cos θ, the speed along the axis
        // that over cos θ again (no angle derived, as in the IMU step).
        let r = self.core.q.to_rotation_matrix();
        let axis_ne = Vector2::new(r[(0, 0)], r[(1, 0)]);
        let cp = axis_ne.norm();
        let along = if cp > 0.0 {
            self.core.vel_water_ne_m_s.dot(&axis_ne) / (cp * cp.max(1e-3))
        } else {
            0.0
        };
        self.book.water_speed_innovation_m_s = reading_m_s * self.core.speed_scale - along;
        let verdict = self.book.log.check(
            t_s,
            reading_m_s,
            self.core.speed_scale,
            self.cfg.log_jump_m_s,
            self.book.align.done,
        );
        let u = match verdict {
            LogVerdict::Use => reading_m_s,
            LogVerdict::Frozen { hold_m_s } => hold_m_s,
        };
        self.speed_rate_m_s2 = match self.book.speed {
            Some(prev) if t_s - prev.t_s > 0.0 && t_s - prev.t_s <= SPEED_TIMEOUT_S => {
                let dt = t_s - prev.t_s;
                let raw = (u - prev.value) / dt;
                let a = -(-dt / SPEED_RATE_TAU_S).exp_m1();
                self.speed_rate_m_s2 + a * (raw - self.speed_rate_m_s2)
            }
            _ => 0.0,
        };
        self.book.speed = Some(Held { t_s, value: u });
        match verdict {
            LogVerdict::Use => Ok(()),
            LogVerdict::Frozen { .. } => Err(Rejection::Stuck),
        }
    }

    fn take_gps(&mut self, t_s: f64, fix: &GpsFix) -> Result<(), Rejection> {
        let Some(z) = self.book.fix_ne_m(&self.cfg, t_s, fix) else {
            // The first valid fix is the origin.
            self.core.pos_ne_m = Vector2::zeros();
            self.logcal.fix(&self.cfg.log_cal, t_s, Vector2::zeros());
            return Ok(());
        };
        if let Some((t_last, z_last)) = self.book.last_fix {
            let allowed = self.cfg.gps_max_speed_m_s * (t_s - t_last) + GPS_JUMP_SLACK_M;
            if (z - z_last).norm() > allowed {
                self.gps_jumps_in_row += 1;
                if self.gps_jumps_in_row < GPS_JUMPS_BEFORE_RESET {
                    return Err(Rejection::Jump);
                }
                // The fixes agree with each other and not with the past: believe them.
                self.shift_position(z - self.core.pos_ne_m);
                self.book.fix_used(t_s, z);
                self.logcal.restart();
                self.logcal.fix(&self.cfg.log_cal, t_s, z);
                self.gps_jumps_in_row = 0;
                return Ok(());
            }
        }
        self.gps_jumps_in_row = 0;
        // The difference is taken before the reset (the diagram's note), against the position
        // the filter had at the fix's own time when the fix arrived late.
        let e = z - self.position_at(t_s);
        self.book.gps_innovation_ne_m = e;
        let speed_live = self
            .book
            .speed
            .is_some_and(|h| t_s - h.t_s <= SPEED_TIMEOUT_S);
        if self.cfg.log_cal.enabled && speed_live {
            // The learnt calibration replaces K4 and K5: the current and the scale are its own.
            self.logcal.fix(&self.cfg.log_cal, t_s, z);
            self.logcal.clamp_current(self.cfg.current_max_m_s);
            self.core.cur_ne_m_s = self.logcal.current_ne_m_s();
            self.core.speed_scale = self.logcal.scale();
        } else if let Some((t_last, _)) = self.book.last_fix {
            let dt = (t_s - t_last).max(0.05);
            if self.cfg.log_cal.enabled {
                // No water speed: what the log calibration learns does not apply; start afresh.
                self.logcal.restart();
                self.logcal.fix(&self.cfg.log_cal, t_s, z);
            }
            if speed_live {
                let u = self.book.speed.map_or(0.0, |h| h.value);
                if self.cfg.k5 > 0.0 && u * self.core.speed_scale > SCALE_MIN_SPEED_M_S {
                    // The part of the velocity error along the heading, relative to the speed,
                    // is the log's scale error, once turns have averaged the current out of it.
                    let (sy, cy) = self.core.euler().z.sin_cos();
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
        self.shift_position(e * self.cfg.kp);
        self.book.fix_fused(&self.cfg, t_s, fix, z);
        Ok(())
    }
}

impl Estimator for ComplementaryFilter {
    fn handle(&mut self, m: &Measurement) {
        let sensor = m.sample.sensor();
        let admitted = self.book.admit(&mut self.clock, &self.cfg, m);
        if admitted.rebased {
            self.rebased();
        }
        if admitted.admission.is_none() {
            return;
        }
        // A late fix is compared with the position of its own time (`position_at`).
        let good = self.core;
        self.propagate_to(m.t_s);
        let used = match &m.sample {
            Sample::Imu(s) => {
                self.take_imu(m.t_s, *s);
                Ok(())
            }
            Sample::Compass(s) => self.take_compass(m.t_s, *s),
            Sample::Magnetometer(s) => match self.take_magnetometer(m.t_s, s.field_body) {
                Err(Rejection::Absurd) => return self.book.reject(sensor, Rejection::Absurd),
                other => other,
            },
            Sample::WaterSpeed(s) => self.take_speed(m.t_s, s.speed_m_s),
            Sample::Depth(s) => {
                self.core.depth_m = s.depth_m;
                self.book.depth_t_s = Some(m.t_s);
                Ok(())
            }
            Sample::Gps(fix) => self.take_gps(m.t_s, fix),
        };
        if let Err(why) = used {
            // The state was still propagated to the measurement's time; only it is unused.
            self.clock.used(sensor, m.t_s);
            return self.book.reject(sensor, why);
        }
        if !self.core.is_finite() {
            // Cannot happen with validated inputs; if it ever does, the state is never NaN.
            self.core = good;
            self.book.counters.state_restores += 1;
        }
        self.clock.used(sensor, m.t_s);
        self.book.accept(sensor);
    }

    fn state(&self) -> NavState {
        let c = &self.core;
        let euler_rad = c.euler();
        self.book.nav_state(Solution {
            estimator: super::FilterKind::Complementary,
            attitude: c.q,
            roll_rad: euler_rad.x,
            pitch_rad: euler_rad.y,
            yaw_rad: euler_rad.z,
            uncertainty: None,
            vel_ne_m_s: c.vel_water_ne_m_s + c.cur_ne_m_s,
            pos_ne_m: c.pos_ne_m,
            depth_m: c.depth_m,
            current_ne_m_s: c.cur_ne_m_s,
            speed_scale: c.speed_scale,
            gyro_bias_rad_s: c.bias_rad_s,
            mag_hard_iron_body: self.hard_iron.offset_body,
        })
    }

    fn begin_calibration(&mut self) {
        self.book.begin_calibration();
    }

    fn set_config(&mut self, cfg: FilterConfig) {
        self.book.configure(&cfg);
        self.cfg = cfg;
        self.factors.dt_s = f64::NAN;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measurement::MagnetometerSample;
    use crate::params::Params;

    /// No declination, no deviation table, no calibration at rest unless `cal_s` > 0.
    fn config(cal_s: f64) -> FilterConfig {
        let mut p = Params::default();
        for (n, v) in [
            ("SANS_DECL_AUTO", 0.0),
            ("SANS_DECL_DEG", 0.0),
            ("SANS_DEV_EN", 0.0),
            ("SANS_CAL_S", cal_s),
        ] {
            p.set(n, v).unwrap();
        }
        FilterConfig::from_params(&p)
    }

    fn imu(t_s: f64, gyro_rad_s: Vector3<f64>, q_true: &UnitQuaternion<f64>) -> Measurement {
        Measurement {
            t_s,
            sample: Sample::Imu(ImuSample {
                gyro_rad_s,
                accel_m_s2: q_true.inverse_transform_vector(&Vector3::new(0.0, 0.0, -GRAVITY_M_S2)),
            }),
        }
    }

    /// The Earth's field at about 66° of dip, µT, NED (magnetic north).
    const FIELD_NED_UT: [f64; 3] = [20.0, 0.0, 45.0];

    fn mag(t_s: f64, q_true: &UnitQuaternion<f64>) -> Measurement {
        Measurement {
            t_s,
            sample: Sample::Magnetometer(MagnetometerSample {
                field_body: q_true.inverse_transform_vector(&Vector3::from(FIELD_NED_UT)),
            }),
        }
    }

    /// One IMU step from an estimate off the level truth by small angles, next to the paper's
    /// Euler-angle update: φ̂ += K1'·(φ_a − φ̂), θ̂ += K1'·(θ_a − θ̂), ψ̂ += K2'·(ψ_c − ψ̂), with
    /// K' = 1 − e^(−K·Δt) and no rates.
    #[test]
    fn at_small_angles_a_step_is_the_papers_euler_update() {
        let cfg = config(0.0);
        let dt = 0.01;
        let k1 = -(-cfg.k1_per_s * dt).exp_m1();
        let k2 = -(-cfg.k2_per_s * dt).exp_m1();
        let level = UnitQuaternion::identity();
        let mut f = ComplementaryFilter::new(cfg);
        f.handle(&imu(0.0, Vector3::zeros(), &level));
        f.handle(&Measurement {
            t_s: 0.0,
            sample: Sample::Compass(CompassSample::compass(0.0)),
        });
        assert!(f.book.align.done && f.yaw_initialised);
        let e0 = Vector3::new(0.5f64, -0.3, 1.0).map(f64::to_radians);
        f.core.set_euler(e0.x, e0.y, e0.z);
        f.handle(&imu(dt, Vector3::zeros(), &level));
        let step = f.core.euler() - e0;
        let paper = Vector3::new(-k1 * e0.x, -k1 * e0.y, -k2 * e0.z);
        for i in 0..3 {
            // Second order in the 1° errors: within 2 % of the step.
            assert!(
                (step[i] - paper[i]).abs() <= 0.02 * paper[i].abs(),
                "axis {i}: step {:e} rad, the paper's {:e}",
                step[i],
                paper[i]
            );
        }
    }

    /// Tilted 30° in roll and 20° in pitch, a heading error alone is corrected by turning the
    /// yaw alone, as the paper's ψ̂ += K2'·(ψ_c − ψ̂) does at any attitude.
    #[test]
    fn tilted_the_compass_correction_changes_the_yaw_alone() {
        let cfg = config(0.0);
        let dt = 0.01;
        let k2 = -(-cfg.k2_per_s * dt).exp_m1();
        let (roll, pitch) = (30f64.to_radians(), 20f64.to_radians());
        let truth = UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
        let mut f = ComplementaryFilter::new(cfg);
        f.handle(&imu(0.0, Vector3::zeros(), &truth));
        f.handle(&Measurement {
            t_s: 0.0,
            sample: Sample::Compass(CompassSample::compass(0.0)),
        });
        let psi0 = 5f64.to_radians();
        f.core.set_euler(roll, pitch, psi0);
        f.handle(&imu(dt, Vector3::zeros(), &truth));
        let e = f.core.euler();
        assert!((e.x - roll).abs() < 1e-12, "roll moved {:e}", e.x - roll);
        assert!((e.y - pitch).abs() < 1e-12, "pitch moved {:e}", e.y - pitch);
        let want = psi0 * (1.0 - k2);
        assert!((e.z - want).abs() < 1e-12, "yaw {} want {want}", e.z);
    }

    /// The body's attitude error against the truth, degrees.
    fn error_deg(f: &ComplementaryFilter, q_true: &UnitQuaternion<f64>) -> f64 {
        f.state().attitude.angle_to(q_true).to_degrees()
    }

    /// A unit calibrated on its side (roll 90°), then tumbled through pitch ±90° and upside
    /// down for a minute, with perfect sensors: the Euler angles' T is singular on the way,
    /// the quaternion is not. The paper's Euler-angle filter clamped pitch at 89.94° and lost
    /// itself here (BROAD 07: 51° RMS).
    #[test]
    fn on_its_side_and_tumbled_through_pitch_90_the_attitude_follows() {
        let mut f = ComplementaryFilter::new(config(20.0));
        let dt = 0.01;
        let mut q_true = UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.3, 2.0);
        let mut max_pitch_deg = 0.0f64;
        let mut worst_deg = 0.0f64;
        for k in 0..8000 {
            let t = k as f64 * dt;
            // At rest for the calibration, then turning mostly about body z, which lies
            // horizontal on the side: the nose swings up and down through the vertical.
            let w = if t < 20.0 {
                Vector3::zeros()
            } else {
                Vector3::new(0.2, 0.3, 1.8) * (0.6 + 0.4 * (0.3 * t).sin())
            };
            f.handle(&imu(t, w, &q_true));
            f.handle(&mag(t, &q_true));
            if t >= 20.0 {
                worst_deg = worst_deg.max(error_deg(&f, &q_true));
            }
            max_pitch_deg = max_pitch_deg.max(q_true.euler_angles().1.abs().to_degrees());
            q_true *= UnitQuaternion::from_scaled_axis(w * dt);
            let s = f.state();
            assert!(
                s.pitch_rad.abs() <= std::f64::consts::FRAC_PI_2
                    && s.yaw_rad < std::f64::consts::TAU,
                "{s:?}"
            );
        }
        assert!(
            max_pitch_deg > 88.5,
            "the truth reached pitch {max_pitch_deg:.1}°"
        );
        // Perfect sensors: what is left is the step's first order against the truth's.
        assert!(worst_deg < 0.5, "attitude error up to {worst_deg:.3}°");
        assert_eq!(f.state().counters.total_rejected(), 0);
    }

    /// Started 179° off (the estimate upside down against the accelerometers), the tilt
    /// correction does not stall where the sine of the error vanishes: it turns as fast as at
    /// 90° (90° in 15.5 s at K1 = 0.1), then as the paper's, and is back within 80 s (with the
    /// sine alone, 4.4° would be left). The bias law is slowed here: a recovery this large
    /// would teach it a false bias of 0.17 °/s at the paper's 1000 s (1.7° of tilt).
    #[test]
    fn an_estimate_upside_down_comes_back() {
        let mut cfg = config(0.0);
        cfg.bias_tau_s = 1e9;
        let k1 = cfg.k1_per_s;
        let truth = UnitQuaternion::identity();
        let mut f = ComplementaryFilter::new(cfg);
        f.handle(&imu(0.0, Vector3::zeros(), &truth));
        f.core.set_euler(179f64.to_radians(), 0.0, 0.0);
        let dt = 0.01;
        let steps = (8.0 / k1 / dt) as usize;
        for k in 1..=steps {
            f.handle(&imu(k as f64 * dt, Vector3::zeros(), &truth));
        }
        let left = error_deg(&f, &truth);
        assert!(left < 1.0, "{left:.2}° left after {} s", steps as f64 * dt);
        assert!(
            left > 0.01,
            "{left:.3}°: the recovery is not what the test measures"
        );
    }
}
