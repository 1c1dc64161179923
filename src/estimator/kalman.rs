//! The error-state Kalman filter (SANS_FILTER = 1): the asynchronous Kalman filter the paper
//! announced (its reference [26]), grown to the whole navigation problem, with the defects that
//! `../shared/reference/filter.md` lists corrected.
//!
//! Nominal state: attitude as a unit quaternion q (body FRD → NED, so no attitude is
//! singular), ground velocity north/east, position north/east, water current north/east, gyro
//! biases, the wandering GPS error north/east, the water-speed scale, and the magnetometer's
//! hard-iron offset in body axes. The filter tracks the 18 errors of that state (attitude error
//! as a small rotation in NED, `δθ`, with `q_true = exp(δθ) ⊗ q`) and their covariance P. Depth,
//! measured directly by the pressure sensor, is a scalar of its own.
//!
//! * Propagation: the gyro (less its bias) turns q, the accelerometer (gravity removed, turned
//!   to NED) is the control input of the velocity, the position integrates the ground
//!   velocity (carried forward: defect 1), the current and the GPS error are first-order
//!   Gauss–Markov with physical time constants (current slow, GPS error faster: defect 2).
//! * Each measurement is fused when it arrives, at its own rate: a compass heading, or a
//!   magnetometer's whole field vector with the hard-iron offset (SANS_KF_MAGB; it corrects
//!   the yaw, the gyro biases and the offset, never the tilt, so a disturbed field never tilts
//!   the attitude; a disturbed field proven fixed to the body is a new offset), the water
//!   speed with the vehicle's sideways water velocity taken as zero, a GPS fix with a real noise
//!   (defect 3), all in Joseph form. Roll and pitch come from the accelerometer through the
//!   velocity, as in an aided inertial system: a tilt error makes the velocity grow at g·δθ,
//!   which the water speed, the GPS, or (a unit with neither) the knowledge that it stays about
//!   one place, correct. The vehicle's own accelerations are in the model, not errors of a
//!   gravity reference.
//! * Every innovation is gated: beyond SANS_KF_GATE standard deviations the measurement is
//!   rejected and counted; a GPS fix or a heading that stays away for SANS_KF_RESET_S is a
//!   persistent offset, and the state is reset to it (`Counters::resets`).
//! * A GPS fix that arrives late is fused at the time it was taken: the filter keeps
//!   snapshots of itself and the measurements since, goes back, fuses the fix, and takes the
//!   later measurements again.
//!
//! * Without GPS the current, the water-speed scale and the GPS error are not corrected
//!   ([`GPS_ONLY_STATES`]): only an absolute position observes them.
//!
//! Choices beyond the thesis: the accelerometer as a control input (defect 4); current and GPS
//! error are separated by the history of fixes and the manoeuvres (defect 5), not at one fix.
//! `docs/kalman-accuracy.md` gives the figures of the magnetometer and outage choices.

use super::angles::{wrap_2pi, wrap_pi};
use super::common::{
    reference_field_ned, resolve_heading, Admission, Clock, HardIron, LogVerdict, MagFieldCheck,
    MagVerdict, RestDetector, GPS_DELAY_MAX_S, IMU_HOLD_S, REST_MAX_SPEED_M_S,
    REST_MAX_VELOCITY_M_S, SPEED_TIMEOUT_S,
};
use super::interface::{Bookkeeping, Held, Solution};
use super::{Estimator, FilterConfig, NavState, Rejection, Uncertainty};
use crate::measurement::{GpsFix, ImuSample, Measurement, Sample, Sensor};
use nalgebra::{Matrix2, Matrix3, Matrix6, SMatrix, SVector, UnitQuaternion, Vector2, Vector3};
use std::collections::VecDeque;

/// Error-state size and the index of each block.
const N: usize = 18;
const TH: usize = 0;
const VEL: usize = 3;
const POS: usize = 5;
const CUR: usize = 7;
const BG: usize = 9;
const BP: usize = 12;
const SC: usize = 14;
const MB: usize = 15;

/// Which states a measurement may correct: bit i for error state i (see [`KalmanFilter::fuse`]).
const ALL_STATES: u32 = (1 << N) - 1;
const fn states(first: usize, count: usize) -> u32 {
    ((1 << count) - 1) << first
}
/// What only an absolute position reference (GPS) observes: the current (ground velocity less
/// water velocity), the water-speed scale and the GPS's own error. Without GPS a water speed
/// measures ground velocity less current, and the inertial velocity it is compared with drifts
/// at g·tilt: the filter would take that drift, and a wheel's lag on a start, for a current and
/// carry it through the whole outage (golf-cart-dr: 0.06 m/s, 13 m in 3.2 min). These states
/// are then "consider" states: their covariance and correlations are kept (the Joseph form holds
/// for any gain), their values are not corrected.
const GPS_ONLY_STATES: u32 = states(CUR, 2) | states(SC, 1) | states(BP, 2);
/// What the magnetometer corrects: the rotation about the vertical, the gyro biases and the
/// hard-iron offset. Never the tilt (a disturbed field must not tilt the attitude; roll and
/// pitch are the accelerometers'), nor velocity or position through their correlations.
const MAG_STATES: u32 = states(TH + 2, 1) | states(BG, 3) | states(MB, 3);
/// A hard-iron offset is bounded at this many times the Earth's field strength (a magnet that
/// close saturates a MEMS magnetometer).
const MAG_BIAS_BOUND: f64 = 2.0;
/// A candidate new offset is judged over at least this many 20 ms windows.
const MAG_OFFSET_MIN_WINDOWS: u32 = 25;
/// ... and is an offset fixed to the body when the excesses' scatter about their mean in body
/// axes is below this fraction of their scatter about their mean in NED (a field fixed in the
/// world, or an attitude error, is one vector in NED and turns in body axes).
const MAG_OFFSET_SCATTER_RATIO: f64 = 0.25;

type Mat = SMatrix<f64, N, N>;

/// The covariance is propagated, the magnetometer fused and (a unit with no log or GPS) the
/// velocity held near zero, at most this often (s): the mean field over 20 ms is a better
/// heading than one noisy sample, and an 18×18 propagation at every 285 Hz IMU sample would be
/// most of the filter's work.
const COV_STEP_S: f64 = 0.02;
/// A snapshot of the filter every this long (s), to go back to for a late GPS fix.
const SNAPSHOT_S: f64 = 0.1;
/// Gyro angle random walk, rad/√s (0.1 °/s/√Hz: the white noise of the simulator's gyro,
/// doubled for its scale error on turns).
const GYRO_ARW: f64 = 0.1 * std::f64::consts::PI / 180.0;
/// Attitude noise per radian turned (the gyro's scale and axis errors on turns), rad/rad: the
/// value that does best on the BROAD recordings; the simulated vehicle is insensitive to it.
const GYRO_SCALE_SD: f64 = 0.0003;
/// Gyro bias instability, rad/s, and its correlation time, s.
const GYRO_BIAS_SD: f64 = 0.02 * std::f64::consts::PI / 180.0;
const GYRO_BIAS_TAU_S: f64 = 300.0;
/// Velocity random walk, m/s/√s: the accelerometer bias and noise, and the vehicle's own
/// manoeuvres when there is no IMU.
const VEL_RW_IMU: f64 = 0.03;
const VEL_RW_NO_IMU: f64 = 0.3;
/// Position random walk, m/√s (numerical floor).
const POS_RW: f64 = 0.01;
/// Random walk of the water-speed scale, 1/√s.
const SCALE_RW: f64 = 1e-4;
/// What a compass's heading keeps of error whatever the averaging (the deviation left after the
/// table, the magnetic model's declination error), 1σ, rad; and without a deviation table.
const HEADING_SYSTEMATIC_SD: f64 = 0.5 * std::f64::consts::PI / 180.0;
const HEADING_UNCALIBRATED_SD: f64 = 2.0 * std::f64::consts::PI / 180.0;
/// The current before any fix, 1σ per axis, m/s: unknown, up to a few knots (the paper's bench
/// learns 10 ft/s).
const CURRENT_PRIOR_SD: f64 = 2.0;
/// 1σ of the vertical velocity, which the filter does not estimate, m/s.
const VERTICAL_VEL_SD_M_S: f64 = 0.1;
/// 1σ of the depth sensor, m.
const DEPTH_SD_M: f64 = 0.05;
/// Priors after the calibration at rest: tilt, rad; gyro bias, rad/s (the mean at rest is
/// good to a few hundredths of a °/s; without a calibration the turn-on bias is ±0.5 °/s);
/// velocity, m/s; heading without a compass, rad.
const TILT_PRIOR_SD: f64 = 2.0 * std::f64::consts::PI / 180.0;
const BIAS_PRIOR_CAL_SD: f64 = 0.05 * std::f64::consts::PI / 180.0;
const BIAS_PRIOR_SD: f64 = 0.5 * std::f64::consts::PI / 180.0;
const VEL_PRIOR_SD: f64 = 0.5;
const HEADING_PRIOR_SD: f64 = std::f64::consts::PI;
/// Bounds of the water-speed scale.
const SPEED_SCALE_MIN: f64 = 0.5;
const SPEED_SCALE_MAX: f64 = 2.0;
/// Below this water speed a paddle wheel may have stalled (reads 0): the reading is trusted
/// less, m/s.
const STALL_SPEED_M_S: f64 = 0.25;

/// The nominal state. Frames: NED, body FRD.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Nominal {
    /// Body FRD → NED.
    q: UnitQuaternion<f64>,
    /// Ground velocity, north and east, m/s.
    vel_ne_m_s: Vector2<f64>,
    /// Position from the origin, north and east, m.
    pos_ne_m: Vector2<f64>,
    /// Apparent water current, north and east, m/s.
    cur_ne_m_s: Vector2<f64>,
    /// Gyro biases, rad/s, body FRD.
    bias_rad_s: Vector3<f64>,
    /// The GPS's own slowly wandering error, north and east, m (fix = position + this).
    gps_bias_ne_m: Vector2<f64>,
    /// True water speed = scale · reading.
    speed_scale: f64,
    /// Depth, m, down, and its variance, m².
    depth_m: f64,
    depth_var_m2: f64,
    /// The magnetometer's hard-iron offset, body FRD, sensor units (raw = true field + this).
    mag_bias_body: Vector3<f64>,
}

impl Nominal {
    fn is_finite(&self) -> bool {
        let q = self.q.as_ref().coords;
        q.iter().all(|v| v.is_finite())
            && self.vel_ne_m_s.iter().all(|v| v.is_finite())
            && self.pos_ne_m.iter().all(|v| v.is_finite())
            && self.cur_ne_m_s.iter().all(|v| v.is_finite())
            && self.bias_rad_s.iter().all(|v| v.is_finite())
            && self.gps_bias_ne_m.iter().all(|v| v.is_finite())
            && self.speed_scale.is_finite()
            && self.depth_m.is_finite()
            && self.depth_var_m2.is_finite()
            && self.mag_bias_body.iter().all(|v| v.is_finite())
    }
}

/// Innovation test ratios of the last measurement of each kind (1 = at the gate).
#[derive(Debug, Clone, Copy, Default)]
struct Ratios {
    gps: f64,
    heading: f64,
    speed: f64,
    depth: f64,
}

/// Everything that changes with the measurements (cloned for the snapshots).
#[derive(Debug, Clone)]
struct Core {
    /// Time, held readings (of the heading only its time), origin, declination, calibration
    /// at rest, fixes used, innovations and counters, kept as the complementary filter keeps
    /// them; here in the core, so that a snapshot holds them too.
    book: Bookkeeping<()>,
    x: Nominal,
    p: Mat,
    /// Time not yet applied to P, s (the covariance is propagated every [`COV_STEP_S`]).
    p_pending_s: f64,
    /// Time of the last stationary-platform pseudo-measurement, s.
    still_t_s: Option<f64>,
    /// A water-speed sample has been seen: the unit has a log, and is not a stationary platform.
    speed_seen: bool,
    /// A heading has been fused (before it, the yaw is unknown and its prior is wide).
    heading_known: bool,
    /// Magnetometer samples in NED summed since the window began, their strengths, the count.
    mag_sum: Vector3<f64>,
    mag_norm_sum: f64,
    mag_n: u32,
    mag_window_t_s: Option<f64>,
    /// Whether the field is the Earth's, from its strength and dip against the reference.
    mag_check: MagFieldCheck,
    /// The magnetometer's hard-iron offset, body axes, sensor units: the low-pass, used when
    /// the offset is not a state (SANS_KF_MAGB = 0).
    hard_iron: HardIron,
    /// The offset states' prior variance (sensor units²) and the Earth's field strength, known
    /// once the disturbance check has its reference; 0 before (the states are not estimated).
    mag_bias_prior_var: f64,
    mag_field_norm: f64,
    /// A new offset being proven while the field is judged disturbed.
    mag_offset: Option<OffsetCandidate>,
    /// Rest detection, and the time of the last rest (zero-rate) update, s.
    rest: RestDetector,
    rest_t_s: Option<f64>,
    /// Since when GPS fixes, and headings, have been rejected by the gate, s.
    gps_rejected_since: Option<f64>,
    heading_rejected_since: Option<f64>,
    ratios: Ratios,
}

/// A disturbed field's excesses over the Earth's, in body axes and in NED, since they began to
/// be one vector in body axes.
#[derive(Debug, Clone, Copy, Default)]
struct OffsetCandidate {
    /// Sums of the excesses (sensor units) and of their squared lengths, body and NED; their
    /// count; the angle turned meanwhile (rad).
    sum_body: Vector3<f64>,
    sq_body: f64,
    sum_ned: Vector3<f64>,
    sq_ned: f64,
    n: u32,
    turned_rad: f64,
}

impl OffsetCandidate {
    fn take(&mut self, body: Vector3<f64>, ned: Vector3<f64>, turned_rad: f64) {
        self.sum_body += body;
        self.sq_body += body.norm_squared();
        self.sum_ned += ned;
        self.sq_ned += ned.norm_squared();
        self.n += 1;
        self.turned_rad += turned_rad;
    }

    fn mean_body(&self) -> Vector3<f64> {
        self.sum_body / f64::from(self.n.max(1))
    }

    /// Mean squared distance from the mean, body axes and NED.
    fn scatter(&self) -> (f64, f64) {
        let n = f64::from(self.n.max(1));
        (
            (self.sq_body / n - (self.sum_body / n).norm_squared()).max(0.0),
            (self.sq_ned / n - (self.sum_ned / n).norm_squared()).max(0.0),
        )
    }
}

/// The Kalman filter. See the module documentation.
#[derive(Debug, Clone)]
pub struct KalmanFilter {
    cfg: FilterConfig,
    clock: Clock,
    core: Core,
    /// Snapshots of the core, oldest first, one every [`SNAPSHOT_S`], over [`GPS_DELAY_MAX_S`].
    snapshots: VecDeque<Core>,
    /// Every measurement used since the oldest snapshot, in the order used.
    recent: VecDeque<Measurement>,
    /// The core before the current instant's first measurement that is not an IMU sample,
    /// and how many measurements of `recent`'s tail it has not seen: what an instant's
    /// measurements are used again from when one comes out of order (see
    /// [`KalmanFilter::take_now`]).
    instant_base: Option<(Core, usize)>,
}

/// A sparse N×N matrix: its nonzero entries (row, column, value).
#[derive(Default)]
struct Sparse {
    entries: [(usize, usize, f64); 32],
    n: usize,
}

impl Sparse {
    fn push(&mut self, row: usize, col: usize, v: f64) {
        if v != 0.0 {
            self.entries[self.n] = (row, col, v);
            self.n += 1;
        }
    }

    fn entries(&self) -> &[(usize, usize, f64)] {
        &self.entries[..self.n]
    }
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The rotation vector as a unit quaternion.
fn rotation(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*v)
}

impl KalmanFilter {
    pub fn new(cfg: FilterConfig) -> Self {
        let core = Core {
            book: Bookkeeping::new(&cfg),
            x: Nominal {
                q: UnitQuaternion::identity(),
                vel_ne_m_s: Vector2::zeros(),
                pos_ne_m: Vector2::zeros(),
                cur_ne_m_s: Vector2::zeros(),
                bias_rad_s: Vector3::zeros(),
                gps_bias_ne_m: Vector2::zeros(),
                speed_scale: 1.0,
                depth_m: 0.0,
                depth_var_m2: 100.0,
                mag_bias_body: Vector3::zeros(),
            },
            p: Mat::zeros(),
            p_pending_s: 0.0,
            still_t_s: None,
            speed_seen: false,
            heading_known: false,
            mag_sum: Vector3::zeros(),
            mag_norm_sum: 0.0,
            mag_n: 0,
            mag_window_t_s: None,
            mag_check: MagFieldCheck::default(),
            hard_iron: HardIron::default(),
            mag_bias_prior_var: 0.0,
            mag_field_norm: 0.0,
            mag_offset: None,
            rest: RestDetector::default(),
            rest_t_s: None,
            gps_rejected_since: None,
            heading_rejected_since: None,
            ratios: Ratios::default(),
        };
        let mut f = KalmanFilter {
            cfg,
            clock: Clock::default(),
            core,
            snapshots: VecDeque::new(),
            recent: VecDeque::new(),
            instant_base: None,
        };
        f.core.p = f.prior(false, false);
        f
    }

    /// A filter that carries on from another estimator's solution (a switch of SANS_FILTER),
    /// with its covariance when it has one, else this filter's priors.
    pub fn from_state(cfg: FilterConfig, s: &NavState) -> Self {
        let mut f = KalmanFilter::new(cfg);
        let c = &mut f.core;
        c.book = Bookkeeping::from_state(&f.cfg, s);
        c.x.q = s.attitude;
        c.x.vel_ne_m_s = s.vel_ne_m_s;
        c.x.pos_ne_m = s.pos_ne_m;
        c.x.cur_ne_m_s = s.current_ne_m_s;
        c.x.bias_rad_s = s.gyro_bias_rad_s;
        c.x.speed_scale = s.speed_scale;
        c.x.depth_m = s.depth_m;
        c.x.depth_var_m2 = DEPTH_SD_M * DEPTH_SD_M;
        if f.cfg.kalman.mag_bias {
            // Its covariance opens when the disturbance check has a reference strength.
            c.x.mag_bias_body = s.mag_hard_iron_body;
        }
        c.heading_known = s.aligned;
        f.core.p = f.prior(s.aligned, true);
        if let Some(u) = &s.uncertainty {
            let p = &mut f.core.p;
            p.fixed_view_mut::<2, 2>(POS, POS)
                .copy_from(&u.pose.fixed_view::<2, 2>(0, 0));
            p.fixed_view_mut::<2, 2>(VEL, VEL)
                .copy_from(&u.vel_ned.fixed_view::<2, 2>(0, 0));
            p.fixed_view_mut::<2, 2>(CUR, CUR).copy_from(&u.current_ne);
            p.fixed_view_mut::<3, 3>(BG, BG).copy_from(&u.gyro_bias);
        } else if s.last_gps_t_s.is_some() {
            // The complementary filter has no covariance: its heuristic horizontal accuracy.
            let h = s.horizontal_sd_m();
            if h.is_finite() {
                f.core.p[(POS, POS)] = h * h;
                f.core.p[(POS + 1, POS + 1)] = h * h;
            }
        }
        f
    }

    /// The covariance before any measurement, or after the calibration at rest (`aligned`);
    /// `heading` when the heading is already known.
    fn prior(&self, aligned: bool, heading: bool) -> Mat {
        let k = &self.cfg.kalman;
        let mut p = Mat::zeros();
        let tilt = if aligned { TILT_PRIOR_SD } else { 0.5 };
        let yaw = if heading {
            k.heading_sd_rad
        } else {
            HEADING_PRIOR_SD
        };
        let bias = if aligned && self.cfg.calibration_s > 0.0 {
            BIAS_PRIOR_CAL_SD
        } else {
            BIAS_PRIOR_SD
        };
        let pos = if self.cfg.origin.is_some() {
            1.0
        } else {
            100.0
        };
        let d = [
            (TH, tilt),
            (TH + 1, tilt),
            (TH + 2, yaw),
            (VEL, VEL_PRIOR_SD),
            (VEL + 1, VEL_PRIOR_SD),
            (POS, pos),
            (POS + 1, pos),
            (CUR, CURRENT_PRIOR_SD.max(k.current_sd_m_s)),
            (CUR + 1, CURRENT_PRIOR_SD.max(k.current_sd_m_s)),
            (BG, bias),
            (BG + 1, bias),
            (BG + 2, bias),
            (BP, k.gps_bias_sd_m),
            (BP + 1, k.gps_bias_sd_m),
            (SC, k.speed_scale_sd),
        ];
        for (i, sd) in d {
            p[(i, i)] = sd * sd;
        }
        for i in 0..3 {
            p[(MB + i, MB + i)] = self.core.mag_bias_prior_var;
        }
        p
    }

    /// What this filter holds of its own on the old clock, after the time base moved
    /// ([`Bookkeeping::admit`]): the gates' clocks, the detectors, and the snapshots and
    /// measurements a late fix would go back to.
    fn rebased(&mut self) {
        let c = &mut self.core;
        c.gps_rejected_since = None;
        c.heading_rejected_since = None;
        c.mag_check.rebased();
        c.rest.reset();
        c.rest_t_s = None;
        self.snapshots.clear();
        self.recent.clear();
        self.instant_base = None;
    }

    // ----- propagation -----

    /// Brings the state from its time to `t_s` with the held IMU sample.
    fn propagate_to(&mut self, t_s: f64) {
        let Some(t0) = self.core.book.t_s else {
            self.core.book.t_s = Some(t_s);
            return;
        };
        let dt = t_s - t0;
        if dt <= 0.0 {
            return;
        }
        self.core.book.t_s = Some(t_s);
        if self.core.book.align.due(t_s, self.cfg.calibration_s) {
            self.finish_alignment();
        }
        if !self.core.book.align.done {
            // Calibrating: the attitude is held, but a vehicle that moves is still carried.
            self.core.x.pos_ne_m += self.core.x.vel_ne_m_s * dt;
            return;
        }
        let imu_dt = self
            .core
            .book
            .imu
            .map_or(0.0, |h| (h.t_s + IMU_HOLD_S - t0).clamp(0.0, dt));
        let c = &mut self.core;
        if imu_dt > 0.0 {
            let imu = c.book.imu.expect("imu_dt > 0 implies a held sample").value;
            let w = imu.gyro_rad_s - c.x.bias_rad_s;
            // Specific force turned to NED with the attitude at the start of the step, gravity
            // added back: the vehicle's acceleration (filter.md's accelerometer input).
            let f_n = c.x.q * imu.accel_m_s2;
            let a_ne = Vector2::new(f_n.x, f_n.y);
            // Along the heading, the axis the log measures: what the stuck-log check expects.
            let fwd = c.x.q * Vector3::x();
            let fwd_ne = Vector2::new(fwd.x, fwd.y);
            if fwd_ne.norm() > 0.1 {
                c.book.log.carry(a_ne.dot(&fwd_ne) / fwd_ne.norm() * imu_dt);
            }
            c.x.q *= rotation(&(w * imu_dt));
            c.x.pos_ne_m += (c.x.vel_ne_m_s + 0.5 * a_ne * imu_dt) * imu_dt;
            c.x.vel_ne_m_s += a_ne * imu_dt;
            c.x.pos_ne_m += c.x.vel_ne_m_s * (dt - imu_dt);
        } else {
            c.x.pos_ne_m += c.x.vel_ne_m_s * dt;
        }
        let k = &self.cfg.kalman;
        let decay = |tau: f64| (-dt / tau).exp();
        c.x.gps_bias_ne_m *= decay(k.gps_bias_tau_s);
        c.x.depth_var_m2 += 0.01 * dt;
        c.p_pending_s += dt;
        if c.p_pending_s >= COV_STEP_S {
            self.propagate_covariance();
        }
    }

    /// Applies the time not yet applied to P: P ← Φ P Φᵀ + Q over it, Φ = I + A·Δt with A at the
    /// current state (the step is short: 20 ms at most between measurements).
    // Long: the transition's sparse entries (the error-state model, term by term), then
    // Φ P Φᵀ + Q over them instead of two dense 18 × 18 products; the model reads as one list.
    fn propagate_covariance(&mut self) {
        let dt = self.core.p_pending_s;
        if dt <= 0.0 {
            return;
        }
        self.core.p_pending_s = 0.0;
        let k = self.cfg.kalman;
        let c = &mut self.core;
        let r = c.x.q.to_rotation_matrix().into_inner();
        let imu = c
            .book
            .imu
            .filter(|h| c.book.t_s.is_some_and(|t| t - h.t_s <= IMU_HOLD_S * 2.0));
        // Φ = I + F with F sparse (at most 24 entries): Φ P Φᵀ = A + A Fᵀ with A = P + F P,
        // a few rows and columns instead of two dense 18×18 products.
        let mut f = Sparse::default();
        if let Some(h) = imu {
            // δθ̇ = −R δb; δv̇ = −[f_n]× δθ (north and east rows).
            let f_n = r * h.value.accel_m_s2;
            let fx = -skew(&f_n) * dt;
            for i in 0..3 {
                for j in 0..3 {
                    f.push(TH + i, BG + j, -r[(i, j)] * dt);
                }
                for j in 0..2 {
                    f.push(VEL + j, TH + i, fx[(j, i)]);
                }
            }
        }
        f.push(POS, VEL, dt);
        f.push(POS + 1, VEL + 1, dt);
        let cur = (-dt / k.current_tau_s).exp();
        let gb = (-dt / GYRO_BIAS_TAU_S).exp();
        let gpsb = (-dt / k.gps_bias_tau_s).exp();
        for i in 0..2 {
            f.push(CUR + i, CUR + i, cur - 1.0);
            f.push(BP + i, BP + i, gpsb - 1.0);
        }
        for i in 0..3 {
            f.push(BG + i, BG + i, gb - 1.0);
        }
        let mut q = SVector::<f64, N>::zeros();
        let vel_rw = if imu.is_some() {
            VEL_RW_IMU
        } else {
            VEL_RW_NO_IMU
        };
        // A gyro's scale error turns into attitude error in proportion to the rotation.
        let w = imu.map_or(0.0, |h| (h.value.gyro_rad_s - c.x.bias_rad_s).norm());
        let q_att = (GYRO_ARW * GYRO_ARW + (GYRO_SCALE_SD * w).powi(2)) * dt;
        for i in 0..3 {
            q[TH + i] = q_att;
            q[BG + i] = GYRO_BIAS_SD.powi(2) * (1.0 - gb * gb);
        }
        for i in 0..2 {
            q[VEL + i] = vel_rw * vel_rw * dt;
            q[POS + i] = POS_RW * POS_RW * dt;
            q[CUR + i] = k.current_sd_m_s * k.current_sd_m_s * (1.0 - cur * cur);
            q[BP + i] = k.gps_bias_sd_m * k.gps_bias_sd_m * (1.0 - gpsb * gpsb);
        }
        if k.speed_scale_sd > 0.0 {
            q[SC] = SCALE_RW * SCALE_RW * dt;
        }
        let prior_var = c.mag_bias_prior_var;
        if prior_var > 0.0 {
            // A random walk in proportion to the field (SANS_KF_MAGB_RW), the variance held at
            // most at the prior's: an offset never seen corrected is as unknown as at the start.
            let rw2 = k.mag_bias_rw_per_sqrt_s.powi(2) * prior_var / k.mag_bias_sd.powi(2);
            for i in 0..3 {
                let j = MB + i;
                q[j] = (rw2 * dt).min((prior_var - c.p[(j, j)]).max(0.0));
            }
        }
        let mut a = c.p;
        for &(i, j, v) in f.entries() {
            for col in 0..N {
                a[(i, col)] += v * c.p[(j, col)];
            }
        }
        let mut p = a;
        for &(i, j, v) in f.entries() {
            for row in 0..N {
                p[(row, i)] += v * a[(row, j)];
            }
        }
        c.p = p + Mat::from_diagonal(&q);
    }

    /// The states a measurement other than a GPS fix may correct: all but the current, the
    /// water-speed scale and the GPS error while there is no GPS ([`GPS_ONLY_STATES`]).
    fn free_states(&self) -> u32 {
        if self.core.book.live(Sensor::Gps) {
            ALL_STATES
        } else {
            ALL_STATES & !GPS_ONLY_STATES
        }
    }

    // ----- the update -----

    /// Fuses a measurement of M values: innovation ν = z − h(x), its Jacobian H and noise R.
    /// Gated per axis (ν_i² ≤ gate² · S_ii); `Err(ratio)` when rejected, `Ok(ratio)` when
    /// fused, the ratio being the largest ν_i² / (gate² · S_ii). Only the states of `free` (bit
    /// i: error state i) are corrected; the others are consider states (Schmidt): their rows of
    /// the gain are zero, and the Joseph form keeps P the covariance of that gain.
    fn fuse<const M: usize>(
        &mut self,
        nu: SVector<f64, M>,
        h: SMatrix<f64, M, N>,
        r: SMatrix<f64, M, M>,
        gated: bool,
        free: u32,
    ) -> Result<f64, f64> {
        self.propagate_covariance();
        let c = &mut self.core;
        let pht = c.p * h.transpose();
        let s = h * pht + r;
        let gate2 = self.cfg.kalman.gate_sigma * self.cfg.kalman.gate_sigma;
        let ratio = (0..M)
            .map(|i| nu[i] * nu[i] / (gate2 * s[(i, i)].max(1e-12)))
            .fold(0.0, f64::max);
        if gated && ratio > 1.0 {
            return Err(ratio);
        }
        let Some(s_inv) = s.try_inverse() else {
            return Err(f64::INFINITY);
        };
        let mut kg = pht * s_inv;
        if free != ALL_STATES {
            for i in (0..N).filter(|i| free & (1 << i) == 0) {
                kg.row_mut(i).fill(0.0);
            }
        }
        let dx = kg * nu;
        // The Joseph form (I − KH) P (I − KH)ᵀ + K R Kᵀ, right for any gain (the consider
        // states' rows are zero), expanded: P − K (PHᵀ)ᵀ − PHᵀ Kᵀ + K S Kᵀ, products of N×M
        // and M×N instead of N×N; symmetrised against the rounding.
        let kpht = kg * pht.transpose();
        let ks = kg * s;
        c.p = c.p - kpht - kpht.transpose() + ks * kg.transpose();
        c.p = 0.5 * (c.p + c.p.transpose());
        if self.cfg.kalman.speed_scale_sd <= 0.0 {
            c.p.row_mut(SC).fill(0.0);
            c.p.column_mut(SC).fill(0.0);
        }
        self.inject(&dx);
        Ok(ratio)
    }

    /// Adds an estimated error to the nominal state.
    fn inject(&mut self, dx: &SVector<f64, N>) {
        let x = &mut self.core.x;
        let dth = Vector3::new(dx[TH], dx[TH + 1], dx[TH + 2]);
        x.q = rotation(&dth) * x.q;
        x.vel_ne_m_s += Vector2::new(dx[VEL], dx[VEL + 1]);
        x.pos_ne_m += Vector2::new(dx[POS], dx[POS + 1]);
        x.cur_ne_m_s += Vector2::new(dx[CUR], dx[CUR + 1]);
        x.bias_rad_s += Vector3::new(dx[BG], dx[BG + 1], dx[BG + 2]);
        x.gps_bias_ne_m += Vector2::new(dx[BP], dx[BP + 1]);
        x.speed_scale = (x.speed_scale + dx[SC]).clamp(SPEED_SCALE_MIN, SPEED_SCALE_MAX);
        let n = x.cur_ne_m_s.norm();
        if n > self.cfg.current_max_m_s {
            x.cur_ne_m_s *= self.cfg.current_max_m_s / n;
        }
        x.mag_bias_body += Vector3::new(dx[MB], dx[MB + 1], dx[MB + 2]);
        self.bound_mag_bias();
    }

    /// Holds the hard-iron offset within [`MAG_BIAS_BOUND`] times the field's strength.
    fn bound_mag_bias(&mut self) {
        let bound = MAG_BIAS_BOUND * self.core.mag_field_norm;
        let b = &mut self.core.x.mag_bias_body;
        let n = b.norm();
        if bound > 0.0 && n > bound {
            *b *= bound / n;
        }
    }

    /// Yaw (rad, ZYX) of the nominal attitude, and its Jacobian with respect to δθ.
    fn yaw_and_jacobian(&self) -> Option<(f64, Vector3<f64>)> {
        let c = self.core.x.q * Vector3::x();
        let n = c.x * c.x + c.y * c.y;
        // Nose straight up or down: the heading is undefined.
        if n < 1e-4 {
            return None;
        }
        let yaw = c.y.atan2(c.x);
        Some((yaw, Vector3::new(-c.z * c.x / n, -c.z * c.y / n, 1.0)))
    }

    /// A unit with no log and no GPS (on a bench, hand-held, on a mooring) stays about one
    /// place: its velocity is taken as 0 ± SANS_KF_STILL_SD. Through the accelerometer's path
    /// into the velocity this is what holds roll and pitch: a tilt error makes the velocity grow
    /// at g·δθ; unlike the specific force taken as gravity, the vehicle's own accelerations
    /// average out of it.
    fn fuse_still(&mut self) {
        let mut h = SMatrix::<f64, 2, N>::zeros();
        h[(0, VEL)] = 1.0;
        h[(1, VEL + 1)] = 1.0;
        let sd = self.cfg.kalman.still_sd_m_s;
        let nu = -self.core.x.vel_ne_m_s;
        let free = self.free_states();
        let _ = self.fuse(nu, h, Matrix2::identity() * (sd * sd), false, free);
    }

    /// A heading innovation `nu_rad` (measured − estimated, rad), its Jacobian with respect to
    /// δθ, and its noise (1σ, rad). Gated; a heading that stays away for SANS_KF_RESET_S resets
    /// the attitude's rotation about the vertical to it.
    fn fuse_heading(
        &mut self,
        t_s: f64,
        nu_rad: f64,
        jac: Vector3<f64>,
        sd_rad: f64,
    ) -> Result<(), Rejection> {
        self.core.book.compass_innovation_rad = nu_rad;
        if let Some((yaw, _)) = self.yaw_and_jacobian() {
            self.core.book.compass_heading_rad = Some(wrap_2pi(yaw + nu_rad));
        }
        if !self.core.heading_known {
            // The first heading: the yaw is taken from it (the prior is a whole turn).
            self.turn_yaw(nu_rad, sd_rad);
            return Ok(());
        }
        let h = SMatrix::<f64, 1, N>::from_fn(|_, j| {
            if (TH..TH + 3).contains(&j) {
                jac[j - TH]
            } else {
                0.0
            }
        });
        let r = SMatrix::<f64, 1, 1>::new(sd_rad * sd_rad);
        let free = self.free_states();
        match self.fuse(SVector::<f64, 1>::new(nu_rad), h, r, true, free) {
            Ok(ratio) => {
                self.core.ratios.heading = ratio;
                self.core.heading_rejected_since = None;
                Ok(())
            }
            Err(ratio) => {
                self.core.ratios.heading = ratio;
                let since = *self.core.heading_rejected_since.get_or_insert(t_s);
                if t_s - since >= self.cfg.kalman.reset_after_s {
                    // Away for too long: the attitude drifted, not the compass.
                    self.turn_yaw(nu_rad, sd_rad);
                    self.core.heading_rejected_since = None;
                    self.core.book.count_reset();
                    return Ok(());
                }
                Err(Rejection::Outlier)
            }
        }
    }

    /// A compass heading (true, rad): the yaw of the ZYX Euler angles.
    fn fuse_compass(&mut self, t_s: f64, heading_rad: f64) -> Result<(), Rejection> {
        let (yaw, jac) = self.yaw_and_jacobian().ok_or(Rejection::Absurd)?;
        let sd = self.cfg.kalman.heading_sd_rad;
        self.fuse_heading(t_s, wrap_pi(heading_rad - yaw), jac, sd)
    }

    /// Turns the attitude by `angle_rad` about the vertical (NED down) and resets the
    /// covariance of that rotation to `sd_rad`².
    fn turn_yaw(&mut self, angle_rad: f64, sd_rad: f64) {
        self.propagate_covariance();
        self.core.x.q = rotation(&Vector3::new(0.0, 0.0, angle_rad)) * self.core.x.q;
        let p = &mut self.core.p;
        p.row_mut(TH + 2).fill(0.0);
        p.column_mut(TH + 2).fill(0.0);
        p[(TH + 2, TH + 2)] = sd_rad * sd_rad;
        self.core.heading_known = true;
    }

    /// A magnetometer sample: turned to NED with the current attitude and averaged over
    /// [`COV_STEP_S`] (a MEMS magnetometer's noise is a few degrees of heading per sample at
    /// hundreds of hertz), less the hard-iron offset, then fused whole ([`Self::fuse_field`],
    /// SANS_KF_MAGB = 1) or as a heading (SANS_KF_MAGB = 0).
    fn take_magnetometer(&mut self, t_s: f64, field_body: Vector3<f64>) -> Result<(), Rejection> {
        let states = self.cfg.kalman.mag_bias;
        let offset = if states {
            self.core.x.mag_bias_body
        } else {
            self.core.hard_iron.offset_body
        };
        let field = field_body - offset;
        let norm = field.norm();
        if norm <= 0.0 {
            return Err(Rejection::Absurd);
        }
        let c = &mut self.core;
        c.book.compass = Some(Held { t_s, value: () });
        c.mag_sum += c.x.q * field;
        c.mag_norm_sum += norm;
        c.mag_n += 1;
        let start = *c.mag_window_t_s.get_or_insert(t_s);
        if t_s - start < COV_STEP_S {
            // The samples of a window share its verdict: the last one's until it closes.
            return match c.mag_check.disturbed() {
                true => Err(Rejection::MagDisturbed),
                false => Ok(()),
            };
        }
        let n = f64::from(c.mag_n);
        let (m_n, norm) = (c.mag_sum / n, c.mag_norm_sum / n);
        c.mag_sum = Vector3::zeros();
        c.mag_norm_sum = 0.0;
        c.mag_n = 0;
        c.mag_window_t_s = Some(t_s);
        let dt = t_s - start;
        let horizontal = m_n.x.hypot(m_n.y);
        if horizontal < 1e-3 * norm {
            return Err(Rejection::Absurd);
        }
        let dip = m_n.z.atan2(horizontal);
        let rate = c
            .book
            .imu
            .map_or(0.0, |h| (h.value.gyro_rad_s - c.x.bias_rad_s).norm());
        // The hard-iron offset: what the raw field has beyond the reference, in body axes.
        if let (Some((n0, d0)), false) = (c.mag_check.reference(), states) {
            let reference = reference_field_ned(n0, d0, c.book.decl.rad);
            let tau = self.cfg.mag_hard_iron_tau_s;
            c.hard_iron.update(&field_body, &c.x.q, &reference, dt, tau);
        }
        // A disturbed field (a magnet, a motor, steel nearby) differs in strength or dip from
        // the Earth's as learnt; it is not used, and the heading coasts on the gyros. With the
        // offset a state, what is judged is the field less the offset learnt.
        let verdict = c.mag_check.check(t_s, norm, dip, rate, &self.cfg);
        if states {
            return self.fuse_field(t_s, m_n, norm, dip, dt, rate, verdict);
        }
        let c = &mut self.core;
        if verdict == MagVerdict::Disturbed {
            // Nor is a heading reset to be based on it: a heading must stay away in a field
            // believable all along (a magnet that comes and goes would otherwise pass the
            // check now and then with a wrong heading, and after SANS_KF_RESET_S take it).
            c.heading_rejected_since = None;
            return Err(Rejection::MagDisturbed);
        }
        // Magnetic north as the current attitude sees it; with the right heading it lies at
        // the declination east of true north.
        // A rotation about the vertical moves that azimuth one for one; tilt is left to the
        // accelerometers (a disturbed field must never tilt the attitude).
        let nu = wrap_pi(self.core.book.decl.rad - m_n.y.atan2(m_n.x));
        let sd = self.cfg.kalman.heading_sd_rad;
        self.fuse_heading(t_s, nu, Vector3::z(), sd)?;
        self.core.mag_check.learn(norm, dip, dt);
        Ok(())
    }

    /// A 20 ms window of the magnetometer with the offset as states (SANS_KF_MAGB): `field_ned`
    /// the mean of the samples less the offset, turned to NED, of strength `norm` and dip
    /// `dip_rad`, over `dt_s`, the body turning at `rate_rad_s`, judged `verdict`.
    ///
    /// A field judged the Earth's is fused whole: ν = field − reference (NED), with
    /// ν ≈ [m]×·δθ + R·δb for an attitude error δθ and an offset error δb (body axes, R body →
    /// NED), noise SANS_KF_HDG_SD × the horizontal strength per axis (the heading's weight is
    /// the heading-only fusion's); only the yaw, the gyro biases and the offset are corrected.
    /// A disturbed field is not fused; its excess over the Earth's in body axes is proven as a
    /// new offset fixed to the body ([`Self::prove_offset`]).
    #[allow(clippy::too_many_arguments)]
    fn fuse_field(
        &mut self,
        t_s: f64,
        field_ned: Vector3<f64>,
        norm: f64,
        dip_rad: f64,
        dt_s: f64,
        rate_rad_s: f64,
        verdict: MagVerdict,
    ) -> Result<(), Rejection> {
        let Some((n0, d0)) = self.core.mag_check.reference() else {
            return Err(Rejection::MagDisturbed);
        };
        let k = self.cfg.kalman;
        if self.core.mag_bias_prior_var == 0.0 && k.mag_bias_sd > 0.0 {
            // The first reference: the offset's covariance opens, in proportion to the field.
            let var = (k.mag_bias_sd * n0).powi(2);
            self.core.mag_bias_prior_var = var;
            self.core.mag_field_norm = n0;
            for i in 0..3 {
                self.core.p[(MB + i, MB + i)] = var;
            }
        }
        let m_ref = reference_field_ned(n0, d0, self.core.book.decl.rad);
        let r_nb = self.core.x.q.to_rotation_matrix().into_inner();
        if verdict == MagVerdict::Disturbed {
            // Nor is a heading reset to be based on it (see take_magnetometer).
            self.core.heading_rejected_since = None;
            // What the raw field has beyond the Earth's, NED and body axes.
            let excess_ned = field_ned - m_ref + r_nb * self.core.x.mag_bias_body;
            let excess_body = r_nb.transpose() * excess_ned;
            let tol = self.cfg.mag_norm_tol * n0;
            self.prove_offset(excess_body, excess_ned, rate_rad_s * dt_s, tol);
            return Err(Rejection::MagDisturbed);
        }
        self.core.mag_offset = None;
        // Magnetic north as the current attitude sees it lies at the declination east of true
        // north with the right heading: the heading innovation, for the first heading, a reset
        // and the reports.
        let nu_heading = wrap_pi(self.core.book.decl.rad - field_ned.y.atan2(field_ned.x));
        let sd_heading = k.heading_sd_rad;
        self.core.book.compass_innovation_rad = nu_heading;
        if let Some((yaw, _)) = self.yaw_and_jacobian() {
            self.core.book.compass_heading_rad = Some(wrap_2pi(yaw + nu_heading));
        }
        if !self.core.heading_known {
            self.turn_yaw(nu_heading, sd_heading);
            return Ok(());
        }
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, TH).copy_from(&skew(&m_ref));
        h.fixed_view_mut::<3, 3>(0, MB).copy_from(&r_nb);
        let sd = (sd_heading * n0 * d0.cos()).max(1e-9);
        let r = Matrix3::identity() * (sd * sd);
        match self.fuse(field_ned - m_ref, h, r, true, MAG_STATES) {
            Ok(ratio) => {
                self.core.ratios.heading = ratio;
                self.core.heading_rejected_since = None;
                self.core.mag_check.learn(norm, dip_rad, dt_s);
                Ok(())
            }
            Err(ratio) => {
                self.core.ratios.heading = ratio;
                let since = *self.core.heading_rejected_since.get_or_insert(t_s);
                if t_s - since >= k.reset_after_s {
                    // Away for too long in a believable field: the attitude drifted.
                    self.turn_yaw(nu_heading, sd_heading);
                    self.core.heading_rejected_since = None;
                    self.core.book.count_reset();
                    return Ok(());
                }
                Err(Rejection::Outlier)
            }
        }
    }

    /// Takes a disturbed field's excess over the Earth's, `excess_body` (body axes, sensor
    /// units) and `excess_ned` (the same in NED), the body having turned `turned_rad` since the
    /// last. While the excesses stay within `tol` of their mean in body axes they are one
    /// candidate. Once the body has turned SANS_KF_MAGB_TRN with it, it is judged: an offset
    /// fixed to the body (a magnet on the sensor) when its scatter in body axes is both within
    /// `tol` and well below its scatter in NED ([`MAG_OFFSET_SCATTER_RATIO`]); it then becomes
    /// the offset states, with a covariance of (tol/3)² per axis. Anything else (a field fixed
    /// in the world, an attitude error) starts the candidate over, and the offset learnt before
    /// is kept for when the disturbance goes away.
    fn prove_offset(
        &mut self,
        excess_body: Vector3<f64>,
        excess_ned: Vector3<f64>,
        turned_rad: f64,
        tol: f64,
    ) {
        let turn = self.cfg.kalman.mag_offset_turn_rad;
        if self.core.mag_bias_prior_var == 0.0 || turn <= 0.0 {
            return;
        }
        let c = self.core.mag_offset.get_or_insert_with(Default::default);
        if c.n > 0 && (excess_body - c.mean_body()).norm() > tol {
            *c = OffsetCandidate::default();
        }
        c.take(excess_body, excess_ned, turned_rad);
        if c.n < MAG_OFFSET_MIN_WINDOWS || c.turned_rad < turn {
            return;
        }
        let (body, ned) = c.scatter();
        let offset = c.mean_body();
        self.core.mag_offset = None;
        if body > tol * tol || body > MAG_OFFSET_SCATTER_RATIO * ned {
            return;
        }
        self.propagate_covariance();
        self.core.x.mag_bias_body = offset;
        self.bound_mag_bias();
        let p = &mut self.core.p;
        for i in MB..MB + 3 {
            p.row_mut(i).fill(0.0);
            p.column_mut(i).fill(0.0);
            p[(i, i)] = (tol / 3.0).powi(2);
        }
        self.core.book.count_reset();
    }

    /// At rest the mean gyro rate (`rate_rad_s`, body axes) is the bias: fused as a
    /// measurement of the bias states, at most every [`COV_STEP_S`].
    fn fuse_rest(&mut self, t_s: f64, rate_rad_s: Vector3<f64>) {
        if self.core.rest_t_s.is_some_and(|t| t_s - t < COV_STEP_S) {
            return;
        }
        self.core.rest_t_s = Some(t_s);
        let mut h = SMatrix::<f64, 3, N>::zeros();
        for i in 0..3 {
            h[(i, BG + i)] = 1.0;
        }
        let nu = rate_rad_s - self.core.x.bias_rad_s;
        let sd = self.cfg.kalman.rest_bias_sd_rad_s;
        let r = Matrix3::identity() * (sd * sd);
        let free = self.free_states();
        let _ = self.fuse(nu, h, r, false, free);
    }

    fn take_speed(&mut self, t_s: f64, reading_m_s: f64) -> Result<(), Rejection> {
        self.core.book.speed = Some(Held {
            t_s,
            value: reading_m_s,
        });
        self.core.speed_seen = true;
        let jump_m_s = self.cfg.log_jump_m_s;
        if !self.core.book.align.done {
            let u = reading_m_s;
            // Not judged, but remembered as believed.
            let scale = self.core.x.speed_scale;
            self.core.book.log.check(t_s, u, scale, jump_m_s, false);
            // Calibrating: the water speed along the heading is the velocity.
            let (_, _, yaw) = self.core.x.q.euler_angles();
            self.core.x.vel_ne_m_s = Vector2::new(yaw.cos(), yaw.sin()) * u;
            return Ok(());
        }
        let x = self.core.x;
        let c_b = x.q * Vector3::x();
        let cos_pitch = c_b.x.hypot(c_b.y);
        if cos_pitch < 0.1 {
            return Err(Rejection::Absurd);
        }
        let d = Vector2::new(c_b.x, c_b.y) / cos_pitch;
        let d_perp = Vector2::new(-d.y, d.x);
        let w = x.vel_ne_m_s - x.cur_ne_m_s;
        let s = x.speed_scale;
        let k = s * cos_pitch;
        let u_pred = d.dot(&w) / k;
        self.core.book.water_speed_innovation_m_s = (reading_m_s - u_pred) * s;
        let verdict = self
            .core
            .book
            .log
            .check(t_s, reading_m_s, s, jump_m_s, true);
        let u = match verdict {
            LogVerdict::Use => reading_m_s,
            LogVerdict::Frozen { hold_m_s } => hold_m_s,
        };
        self.core.book.speed = Some(Held { t_s, value: u });
        let nu = SVector::<f64, 2>::new(u - u_pred, -d_perp.dot(&w));
        let mut h = SMatrix::<f64, 2, N>::zeros();
        for i in 0..2 {
            h[(0, VEL + i)] = d[i] / k;
            h[(0, CUR + i)] = -d[i] / k;
            h[(1, VEL + i)] = d_perp[i];
            h[(1, CUR + i)] = -d_perp[i];
        }
        h[(0, TH + 2)] = d_perp.dot(&w) / k;
        h[(0, SC)] = -u_pred / s;
        h[(1, TH + 2)] = -d.dot(&w);
        let free = self.free_states();
        if free & GPS_ONLY_STATES == 0 && self.core.book.gps_fixes_used == 0 {
            // No GPS yet: the current is only its prior (0 ± a few knots) and the scale 1; they
            // are held and taken as known here. As consider states their prior's uncertainty
            // would leave the water speed almost no weight against the drifting inertial
            // velocity. Once GPS has taught them, they stay consider states through an outage,
            // and their uncertainty reaches the position's (the 1σ stays honest on a dive).
            for j in [CUR, CUR + 1, SC] {
                h.column_mut(j).fill(0.0);
            }
        }
        let kf = &self.cfg.kalman;
        // A paddle wheel stalls below about 0.25 m/s: a low reading says little.
        let along = if u < STALL_SPEED_M_S {
            kf.speed_sd_m_s.max(STALL_SPEED_M_S)
        } else {
            kf.speed_sd_m_s
        };
        let r = Matrix2::new(along * along, 0.0, 0.0, kf.slip_sd_m_s * kf.slip_sd_m_s);
        let fused = self.fuse(nu, h, r, true, free);
        self.core.ratios.speed = fused.unwrap_or_else(|ratio| ratio);
        match (verdict, fused) {
            (LogVerdict::Frozen { .. }, _) => Err(Rejection::Stuck),
            (LogVerdict::Use, Ok(_)) => Ok(()),
            (LogVerdict::Use, Err(_)) => Err(Rejection::Outlier),
        }
    }

    fn take_gps(&mut self, t_s: f64, fix: &GpsFix) -> Result<(), Rejection> {
        let kf = self.cfg.kalman;
        let sd = kf.gps_sd_m * fix.hdop.unwrap_or(1.0).max(0.5);
        let Some(z) = self.core.book.fix_ne_m(&self.cfg, t_s, fix) else {
            // The first valid fix is the origin.
            let c = &mut self.core;
            c.x.pos_ne_m = Vector2::zeros();
            c.x.gps_bias_ne_m = Vector2::zeros();
            for i in 0..2 {
                c.p.row_mut(POS + i).fill(0.0);
                c.p.column_mut(POS + i).fill(0.0);
                c.p[(POS + i, POS + i)] = sd * sd;
            }
            return Ok(());
        };
        let x = self.core.x;
        let nu = z - (x.pos_ne_m + x.gps_bias_ne_m);
        self.core.book.gps_innovation_ne_m = nu;
        if !self.core.book.align.done {
            // Still at rest: the fix is the position.
            self.core.x.pos_ne_m = z - x.gps_bias_ne_m;
            self.core.book.fix_used(t_s, z);
            return Ok(());
        }
        let mut h = SMatrix::<f64, 2, N>::zeros();
        for i in 0..2 {
            h[(i, POS + i)] = 1.0;
            h[(i, BP + i)] = 1.0;
        }
        let r = Matrix2::identity() * (sd * sd);
        match self.fuse(nu, h, r, true, ALL_STATES) {
            Ok(ratio) => {
                self.core.ratios.gps = ratio;
                self.core.gps_rejected_since = None;
            }
            Err(ratio) => {
                self.core.ratios.gps = ratio;
                let since = *self.core.gps_rejected_since.get_or_insert(t_s);
                if t_s - since < kf.reset_after_s {
                    return Err(Rejection::Outlier);
                }
                // The fixes have disagreed with the filter for too long: believe them, and the
                // GPS error model that could not explain them starts again.
                let c = &mut self.core;
                c.x.pos_ne_m = z;
                c.x.gps_bias_ne_m = Vector2::zeros();
                for i in [POS, POS + 1, BP, BP + 1] {
                    c.p.row_mut(i).fill(0.0);
                    c.p.column_mut(i).fill(0.0);
                }
                for i in 0..2 {
                    c.p[(POS + i, POS + i)] = sd * sd;
                    c.p[(BP + i, BP + i)] = kf.gps_bias_sd_m * kf.gps_bias_sd_m;
                }
                c.gps_rejected_since = None;
                c.book.count_reset();
            }
        }
        self.core.book.fix_fused(&self.cfg, t_s, fix, z);
        Ok(())
    }

    fn take_imu(&mut self, t_s: f64, s: ImuSample) {
        if !self.core.book.align.done {
            self.core
                .book
                .align
                .take_imu(t_s, s.gyro_rad_s, s.accel_m_s2);
            let (roll, pitch) = self
                .core
                .book
                .align
                .tilt_rad()
                .expect("an IMU sample was just taken");
            let (_, _, yaw) = self.core.x.q.euler_angles();
            self.core.x.q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
            self.core.book.imu = Some(Held { t_s, value: s });
            if self.cfg.calibration_s <= 0.0 {
                self.finish_alignment();
            }
            return;
        }
        self.core.book.imu = Some(Held { t_s, value: s });
        let aided = self.core.speed_seen || self.core.book.live(Sensor::Gps);
        let c = &self.core;
        let moving = c.book.speed.is_some_and(|h| {
            t_s - h.t_s <= SPEED_TIMEOUT_S && h.value * c.x.speed_scale > REST_MAX_SPEED_M_S
        }) || (aided && c.x.vel_ne_m_s.norm() > REST_MAX_VELOCITY_M_S);
        if let Some(rate) =
            self.core
                .rest
                .update(t_s, &s.gyro_rad_s, &s.accel_m_s2, moving, &self.cfg)
        {
            self.fuse_rest(t_s, rate);
        }
        if !aided && self.core.still_t_s.is_none_or(|g| t_s - g >= COV_STEP_S) {
            self.core.still_t_s = Some(t_s);
            self.fuse_still();
        }
    }

    /// Ends the calibration at rest: biases from the mean rates, tilt from the mean specific
    /// force, heading from the mean compass reading; the covariance from the priors.
    fn finish_alignment(&mut self) {
        let a = self.core.book.align;
        let (mut roll, mut pitch, mut yaw) = self.core.x.q.euler_angles();
        if let (Some(bias), Some(tilt)) = (a.gyro_mean_rad_s(), a.tilt_rad()) {
            self.core.x.bias_rad_s = bias;
            (roll, pitch) = tilt;
        }
        let heading = a.compass_samples > 0;
        if heading {
            yaw = a.heading_rad(self.core.book.decl.rad);
        }
        self.core.x.q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
        self.core.book.align.done = true;
        self.core.heading_known = heading || self.core.heading_known;
        let keep_pos = self.core.p.fixed_view::<2, 2>(POS, POS).into_owned();
        self.core.p = self.prior(true, self.core.heading_known);
        self.core
            .p
            .fixed_view_mut::<2, 2>(POS, POS)
            .copy_from(&keep_pos);
        self.core.p_pending_s = 0.0;
    }

    /// Uses one measurement that passed the checks, at or after the state's time.
    fn process(&mut self, m: &Measurement) -> Result<(), Rejection> {
        self.propagate_to(m.t_s);
        match &m.sample {
            Sample::Imu(s) => {
                self.take_imu(m.t_s, *s);
                Ok(())
            }
            Sample::Compass(s) => {
                let held = resolve_heading(&self.cfg, s);
                let heading = wrap_2pi(self.core.book.decl.true_heading_rad(&held));
                self.core.book.compass = Some(Held {
                    t_s: m.t_s,
                    value: (),
                });
                self.core.book.compass_heading_rad = Some(heading);
                if !self.core.book.align.done {
                    self.core.book.align.take_heading(m.t_s, &held);
                    let (roll, pitch, _) = self.core.x.q.euler_angles();
                    let yaw = self.core.book.align.heading_rad(self.core.book.decl.rad);
                    self.core.x.q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
                    return Ok(());
                }
                if !self.core.book.live(Sensor::Imu) {
                    // No IMU: the compass is the attitude.
                    let (mut roll, mut pitch, _) = self.core.x.q.euler_angles();
                    pitch = s.pitch_rad.unwrap_or(pitch);
                    roll = s.roll_rad.unwrap_or(roll);
                    self.core.x.q = UnitQuaternion::from_euler_angles(roll, pitch, heading);
                    self.turn_yaw(0.0, self.cfg.kalman.heading_sd_rad);
                    return Ok(());
                }
                self.fuse_compass(m.t_s, heading)
            }
            Sample::Magnetometer(s) => {
                if !self.core.book.align.done {
                    // Levelled with the tilt of the calibration, as a compass reading.
                    let (roll, pitch, _) = self.core.x.q.euler_angles();
                    let h = crate::calibrate::mag_correction::tilt_compensated_heading_rad(
                        s.field_body.into(),
                        roll,
                        pitch,
                    )
                    .ok_or(Rejection::Absurd)?;
                    let cs = crate::measurement::CompassSample::compass(h);
                    let held = resolve_heading(&self.cfg, &cs);
                    self.core.book.align.take_heading(m.t_s, &held);
                    let yaw = self.core.book.align.heading_rad(self.core.book.decl.rad);
                    self.core.x.q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
                    self.core.book.compass = Some(Held {
                        t_s: m.t_s,
                        value: (),
                    });
                    self.core.book.compass_heading_rad =
                        Some(wrap_2pi(self.core.book.decl.true_heading_rad(&held)));
                    return Ok(());
                }
                self.take_magnetometer(m.t_s, s.field_body)
            }
            Sample::WaterSpeed(s) => self.take_speed(m.t_s, s.speed_m_s),
            Sample::Depth(s) => {
                let x = &mut self.core.x;
                let var = DEPTH_SD_M * DEPTH_SD_M;
                let nu = s.depth_m - x.depth_m;
                let sv = x.depth_var_m2 + var;
                let gate2 = self.cfg.kalman.gate_sigma * self.cfg.kalman.gate_sigma;
                self.core.ratios.depth = nu * nu / (gate2 * sv);
                let k = x.depth_var_m2 / sv;
                x.depth_m += k * nu;
                x.depth_var_m2 *= 1.0 - k;
                self.core.book.depth_t_s = Some(m.t_s);
                Ok(())
            }
            Sample::Gps(fix) => self.take_gps(m.t_s, fix),
        }
    }

    /// Processes `m` and counts it; the state is restored when it would hold a non-finite value.
    fn process_counted(&mut self, m: &Measurement) -> Result<(), Rejection> {
        let sensor = m.sample.sensor();
        let good = (self.core.x, self.core.p);
        let result = self.process(m);
        if !self.core.x.is_finite() || self.core.p.iter().any(|v| !v.is_finite()) {
            // Cannot happen with validated inputs; if it ever does, the state is never NaN.
            (self.core.x, self.core.p) = good;
            self.core.book.counters.state_restores += 1;
        }
        match result {
            Ok(()) => self.core.book.accept(sensor),
            Err(why) => self.core.book.reject(sensor, why),
        }
        result
    }

    /// Keeps what a late fix needs: a snapshot every [`SNAPSHOT_S`] and the measurements
    /// since the oldest one.
    fn remember(&mut self, m: &Measurement) {
        let t = self.core.book.t_s.unwrap_or(m.t_s);
        self.snapshot_if_due(m.t_s);
        while self.snapshots.len() > 1
            && self.snapshots[1]
                .book
                .t_s
                .is_some_and(|ts| t - ts > GPS_DELAY_MAX_S)
        {
            self.snapshots.pop_front();
        }
        let oldest = self.snapshots.front().and_then(|s| s.book.t_s).unwrap_or(t);
        while self.recent.front().is_some_and(|r| r.t_s < oldest) {
            self.recent.pop_front();
        }
    }

    /// Fuses a GPS fix older than the state at its own time: back to the newest snapshot at or
    /// before it, the fix, then every later measurement again.
    fn fuse_late(&mut self, fix: &Measurement) {
        let Some(i) = self
            .snapshots
            .iter()
            .rposition(|s| s.book.t_s.is_some_and(|t| t <= fix.t_s))
        else {
            // Older than anything kept: counted as stale.
            return self.core.book.reject(Sensor::Gps, Rejection::Stale);
        };
        let counters = self.core.book.counters;
        let t_snap = self.snapshots[i].book.t_s;
        self.core = self.snapshots[i].clone();
        self.snapshots.truncate(i + 1);
        self.instant_base = None;
        // `recent` is in time order (late fixes are kept at their own time, after the other
        // measurements of that instant: GPS comes last in an instant).
        let first = self
            .recent
            .partition_point(|r| t_snap.is_some_and(|t| r.t_s <= t));
        let fix_at = self.recent.partition_point(|r| r.t_s <= fix.t_s);
        self.recent.insert(fix_at, fix.clone());
        let again: Vec<Measurement> = self.recent.drain(first..).collect();
        let mut outcome = Ok(());
        for (k, m) in again.into_iter().enumerate() {
            self.snapshot_if_due(m.t_s);
            let r = self.use_in_order(m);
            if first + k == fix_at {
                outcome = r;
            }
        }
        // The measurements taken again were counted once already.
        self.core.book.counters = counters;
        match outcome {
            Ok(()) => self.core.book.accept(Sensor::Gps),
            Err(why) => self.core.book.reject(Sensor::Gps, why),
        }
    }

    /// Uses a measurement at or after the state's time, whatever order the measurements of its
    /// instant come in: in the order of their sensors ([`Sensor`]'s: IMU, heading, water
    /// speed, depth, GPS), so that, say, a water speed is taken along the heading of its own
    /// instant. Those in that order (the usual case) are used as they come; one that should
    /// have come before some already used takes the instant back to [`Self::instant_base`]
    /// and its measurements are used again, sorted.
    fn take_now(&mut self, m: &Measurement) {
        let rank = m.sample.sensor() as usize;
        let early = self.core.book.t_s == Some(m.t_s)
            && self
                .recent
                .back()
                .is_some_and(|r| r.t_s == m.t_s && r.sample.sensor() as usize > rank);
        let base = if early {
            self.instant_base.take()
        } else {
            None
        };
        let Some((base, n)) = base else {
            let _ = self.use_in_order(m.clone());
            return;
        };
        self.core = base;
        let mut again: Vec<Measurement> = self.recent.drain(self.recent.len() - n..).collect();
        let at = again.partition_point(|r| r.sample.sensor() as usize <= rank);
        again.insert(at, m.clone());
        for r in again {
            let _ = self.use_in_order(r);
        }
    }

    /// Uses `m` and keeps it in `recent`; keeps the core in [`Self::instant_base`] before the
    /// first measurement of an instant that a later one may have to precede.
    fn use_in_order(&mut self, m: Measurement) -> Result<(), Rejection> {
        if self.core.book.t_s != Some(m.t_s) {
            self.instant_base = None;
        }
        match &mut self.instant_base {
            Some((_, n)) => *n += 1,
            None if m.sample.sensor() != Sensor::Imu => {
                self.instant_base = Some((self.core.clone(), 1));
            }
            None => {}
        }
        let r = self.process_counted(&m);
        self.recent.push_back(m);
        r
    }

    /// Takes a snapshot when one is due, before a measurement at `t_next_s`: only between
    /// instants, so that a snapshot holds every measurement at or before its time.
    fn snapshot_if_due(&mut self, t_next_s: f64) {
        let t = self.core.book.t_s.unwrap_or(0.0);
        if self.core.book.t_s == Some(t_next_s) {
            return;
        }
        if self
            .snapshots
            .back()
            .is_none_or(|s| s.book.t_s.is_none_or(|ts| t - ts >= SNAPSHOT_S))
        {
            self.snapshots.push_back(self.core.clone());
        }
    }

    /// Euler angles' covariance from δθ's: J = T(φ, θ)·Rᵀ maps a small rotation in NED to
    /// (roll, pitch, yaw) changes.
    fn euler_jacobian(&self) -> Matrix3<f64> {
        let (roll, pitch, _) = self.core.x.q.euler_angles();
        let (sr, cr) = roll.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let cp = if cp.abs() < 1e-3 {
            1e-3f64.copysign(cp)
        } else {
            cp
        };
        let t = Matrix3::new(
            1.0,
            sr * sp / cp,
            cr * sp / cp,
            0.0,
            cr,
            -sr,
            0.0,
            sr / cp,
            cr / cp,
        );
        t * self.core.x.q.to_rotation_matrix().into_inner().transpose()
    }

    fn uncertainty(&self) -> Uncertainty {
        let p = &self.core.p;
        // Pose: rows (north, east, down) positions and (roll, pitch, yaw).
        let mut g = SMatrix::<f64, 6, N>::zeros();
        g[(0, POS)] = 1.0;
        g[(1, POS + 1)] = 1.0;
        g.fixed_view_mut::<3, 3>(3, TH)
            .copy_from(&self.euler_jacobian());
        let mut pose: Matrix6<f64> = g * p * g.transpose();
        pose[(2, 2)] = self.core.x.depth_var_m2;
        if self.core.book.compass.is_some() {
            // The filter takes compass errors as white; the deviation a compass keeps and the
            // magnetic model's declination error are not, and no averaging removes them.
            let calibrated = self
                .cfg
                .deviation
                .is_some_and(|t| t.entries_rad.iter().any(|d| *d != 0.0));
            let sd = if calibrated {
                HEADING_SYSTEMATIC_SD
            } else {
                HEADING_UNCALIBRATED_SD
            };
            pose[(5, 5)] += sd * sd;
        }
        let mut vel = Matrix3::zeros();
        vel.fixed_view_mut::<2, 2>(0, 0)
            .copy_from(&p.fixed_view::<2, 2>(VEL, VEL));
        // Not estimated: a small vehicle's climb rate, from the depth sensor's own rate.
        vel[(2, 2)] = VERTICAL_VEL_SD_M_S * VERTICAL_VEL_SD_M_S;
        Uncertainty {
            pose,
            vel_ned: vel,
            current_ne: p.fixed_view::<2, 2>(CUR, CUR).into_owned(),
            gyro_bias: p.fixed_view::<3, 3>(BG, BG).into_owned(),
            gps_ratio: self.core.ratios.gps,
            heading_ratio: self.core.ratios.heading,
            speed_ratio: self.core.ratios.speed,
            depth_ratio: self.core.ratios.depth,
        }
    }
}

impl Estimator for KalmanFilter {
    fn handle(&mut self, m: &Measurement) {
        let admitted = self.core.book.admit(&mut self.clock, &self.cfg, m);
        if admitted.rebased {
            self.rebased();
        }
        let Some(admission) = admitted.admission else {
            return;
        };
        self.clock.used(m.sample.sensor(), m.t_s);
        if admission == Admission::LateGps {
            return self.fuse_late(m);
        }
        self.remember(m);
        self.take_now(m);
    }

    fn state(&self) -> NavState {
        let c = &self.core;
        let x = &c.x;
        let (roll, pitch, yaw) = x.q.euler_angles();
        c.book.nav_state(Solution {
            estimator: super::FilterKind::Kalman,
            attitude: x.q,
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rad: wrap_2pi(yaw),
            uncertainty: c.book.align.done.then(|| self.uncertainty()),
            vel_ne_m_s: x.vel_ne_m_s,
            pos_ne_m: x.pos_ne_m,
            depth_m: x.depth_m,
            current_ne_m_s: x.cur_ne_m_s,
            speed_scale: x.speed_scale,
            gyro_bias_rad_s: x.bias_rad_s,
            mag_hard_iron_body: if self.cfg.kalman.mag_bias {
                x.mag_bias_body
            } else {
                c.hard_iron.offset_body
            },
        })
    }

    fn set_config(&mut self, cfg: FilterConfig) {
        self.core.book.configure(&cfg);
        self.cfg = cfg;
        // The core changes here, outside any measurement: an instant is not taken back past it.
        self.instant_base = None;
        if self.cfg.kalman.speed_scale_sd <= 0.0 {
            self.core.x.speed_scale = 1.0;
        } else if self.core.p[(SC, SC)] == 0.0 {
            let sd = self.cfg.kalman.speed_scale_sd;
            self.core.p[(SC, SC)] = sd * sd;
        }
    }

    fn begin_calibration(&mut self) {
        self.instant_base = None;
        self.core.book.begin_calibration();
    }
}
