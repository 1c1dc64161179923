//! Online calibration of a water-speed log against GPS (SANS_LC_*): what a per-log tuning by
//! hand learnt, learnt while GPS is there and frozen while it is not.
//!
//! The model of the ground velocity, north and east (m/s), of a boat whose log reads `u` (m/s,
//! as read, before any scale) along the true heading ψ (rad, from north, clockwise):
//!
//! ```text
//! v_ground = a·w + (b0 + b1·cos ψ + b2·sin ψ)·J·w + c,     w = u·(cos ψ, sin ψ),
//! ```
//!
//! with J the turn by +90° (J·(n, e) = (−e, n): to starboard of the heading). So
//! * `a` is the log wheel's scale (true speed through the water = a · reading);
//! * `b0/a` is a constant compass-to-log heading offset, rad, positive to starboard (a compass
//!   mounted askew, a mean leeway);
//! * `b1/a`, `b2/a` are its once-per-turn part, rad: leeway to leeward, `λ·sin(ψ_wind − ψ)` for
//!   a wind from ψ_wind, is exactly such a term, and so is a compass's semicircular deviation;
//! * `c` is the current (set and drift), north and east, m/s.
//!
//! It is linear in θ = (a, b0, b1, b2, c_n, c_e), so a six-state Kalman filter fits it to GPS:
//! between two fixes the regressor H (2×6) is integrated over the filter's own steps, and the
//! GPS displacement Δz = (∫H dt)·θ + noise is the measurement. The parameters are random walks
//! (leeway changes with each tack, a current with the tide), so their covariance grows with time
//! and the newest fixes weigh most; every estimate is clamped to physical bounds after each
//! update; without GPS nothing is updated, so the dead reckoning runs on the last estimate.
//! Nor is anything learnt from a displacement over which the heading turned faster than
//! [`LOGCAL_TURN_MAX_RAD_S`] on average: the model holds on a steady course only.
//! The estimator is pure: time comes from its caller's timestamps only.

use nalgebra::{SMatrix, SVector, Vector2};

/// Number of states: a, b0, b1, b2, c_n, c_e.
const N: usize = 6;
type Vec6 = SVector<f64, N>;
type Mat6 = SMatrix<f64, N, N>;
type Mat26 = SMatrix<f64, 2, N>;

/// Bounds of the learnt scale `a`: a log reading a third low or high is already a broken one.
pub const LOGCAL_SCALE_MIN: f64 = 0.67;
pub const LOGCAL_SCALE_MAX: f64 = 1.5;
/// Bound of the constant heading offset b0/a, rad (20°).
pub const LOGCAL_OFFSET_MAX_RAD: f64 = 0.35;
/// Bound of each once-per-turn term b1/a, b2/a, rad (12°: a sailing boat's leeway close-hauled).
pub const LOGCAL_HARMONIC_MAX_RAD: f64 = 0.21;
/// A displacement over a longer gap between fixes is not fused (s). Within it, a gap is fused
/// only when the water speed was there at every step (an AUV's dive between two surfacings is
/// the most telling displacement it gets); beyond it the parameters' random walk has made the
/// interval's own mean of them too unlike their value at either end.
pub const LOGCAL_MAX_GAP_S: f64 = 600.0;
/// Correlation time of the velocity the model does not explain, s: its error in a displacement
/// over Δt grows as σ_v·√(Δt·τ), a random walk, not as σ_v·Δt.
const LOGCAL_VEL_CORR_S: f64 = 1.0;
/// Innovation gate on the fused displacement, squared Mahalanobis distance (2 degrees of
/// freedom: 0.9999 quantile ≈ 18.4); a fix that jumped, or a tack's few seconds of turning,
/// is not learnt from.
const LOGCAL_GATE_CHI2: f64 = 18.4;

/// A displacement over which the heading turned faster than this on average (rad/s, 4°/s) is
/// not learnt from. In a turn the model does not hold: the hull skids before its leeway settles
/// on the new tack, the paddle wheel sees flow across it and reads low, a damped compass lags the
/// turn (0.5 s of lag at 4°/s puts the track 2° off), and the heading sampled once a second is
/// not the mean heading of the second. A tack (80–100° in 10–20 s) is well above it; a boat
/// holding a course, with integer-degree headings stepping by 1° in a second, well below. The
/// χ² gate does not catch these: the filter is uncertain enough of its offsets, early on or
/// after its random walk has grown, to find a turn's displacement believable and learn from it.
/// Chosen on the two Irene logs (docs/sailing-logs.md).
pub const LOGCAL_TURN_MAX_RAD_S: f64 = 4.0 * std::f64::consts::PI / 180.0;

/// The learning's configuration (SANS_LC_*), SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogCalConfig {
    /// Learn at all (SANS_LC_EN).
    pub enabled: bool,
    /// Prior 1σ of the scale `a` around 1.
    pub scale_sd: f64,
    /// Prior 1σ of each heading-offset term around 0, rad.
    pub offset_sd_rad: f64,
    /// Prior 1σ of the current per axis around 0, m/s.
    pub current_sd_m_s: f64,
    /// Random walk of the scale, 1/√s.
    pub scale_rw_per_sqrt_s: f64,
    /// Random walk of each heading-offset term, rad/√s.
    pub offset_rw_rad_per_sqrt_s: f64,
    /// Random walk of the current per axis, m/s/√s.
    pub current_rw_m_s_per_sqrt_s: f64,
    /// 1σ white error of a GPS position per axis, m (each displacement has two).
    pub gps_sd_m: f64,
    /// 1σ of the velocity the model does not explain (turns, waves, heading lag), m/s per axis.
    pub velocity_sd_m_s: f64,
}

/// The learnt calibration with its covariance, and the regressor since the last fix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogCalibration {
    x: Vec6,
    p: Mat6,
    /// ∫H dt since the last fix, m per unit of θ.
    acc: Mat26,
    /// Time integrated into `acc`, s.
    acc_dt_s: f64,
    /// False when a step since the last fix had no water speed (the model did not hold).
    acc_valid: bool,
    /// Heading turned through since the last fix, rad (the sum of each step's |Δψ|).
    acc_turn_rad: f64,
    /// True heading at the last step integrated, rad.
    last_psi_rad: Option<f64>,
    /// Time and position (north, east, m) of the last fix, the start of the displacement.
    last_fix: Option<(f64, Vector2<f64>)>,
    /// Fixes learnt from, and fixes refused by the gate.
    pub updates: u64,
    pub gated: u64,
}

impl LogCalibration {
    pub fn new(cfg: &LogCalConfig) -> Self {
        let o = cfg.offset_sd_rad.powi(2);
        let c = cfg.current_sd_m_s.powi(2);
        LogCalibration {
            x: Vec6::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            p: Mat6::from_diagonal(&Vec6::new(cfg.scale_sd.powi(2), o, o, o, c, c)),
            acc: Mat26::zeros(),
            acc_dt_s: 0.0,
            acc_valid: true,
            acc_turn_rad: 0.0,
            last_psi_rad: None,
            last_fix: None,
            updates: 0,
            gated: 0,
        }
    }

    /// The log's scale: true speed through the water = scale · reading.
    pub fn scale(&self) -> f64 {
        self.x[0]
    }

    /// The heading offset at true heading `psi_rad`, rad, positive to starboard: the angle from
    /// the heading to the track through the water.
    pub fn offset_rad(&self, psi_rad: f64) -> f64 {
        let (s, c) = psi_rad.sin_cos();
        (self.x[1] + self.x[2] * c + self.x[3] * s) / self.x[0]
    }

    /// The learnt current, north and east, m/s.
    pub fn current_ne_m_s(&self) -> Vector2<f64> {
        Vector2::new(self.x[4], self.x[5])
    }

    /// 1σ of the scale and of the constant heading offset (rad), from the covariance.
    pub fn sd(&self) -> (f64, f64) {
        (self.p[(0, 0)].sqrt(), self.p[(1, 1)].sqrt())
    }

    /// The velocity through the water, north and east (m/s), of the reading `w_ne_m_s` (the raw
    /// log speed along the true heading `psi_rad`): a·w + b(ψ)·J·w.
    pub fn water_velocity_ne_m_s(&self, w_ne_m_s: Vector2<f64>, psi_rad: f64) -> Vector2<f64> {
        let (s, c) = psi_rad.sin_cos();
        let b = self.x[1] + self.x[2] * c + self.x[3] * s;
        w_ne_m_s * self.x[0] + Vector2::new(-w_ne_m_s.y, w_ne_m_s.x) * b
    }

    /// One step of the filter of `dt_s` with the raw reading `w_ne_m_s` along `psi_rad` held, or
    /// `None` when there was no water speed (then the displacement to the next fix is not
    /// learnt from).
    pub fn integrate(&mut self, dt_s: f64, w_ne_m_s: Option<Vector2<f64>>, psi_rad: f64) {
        if self.last_fix.is_none() || dt_s <= 0.0 {
            return;
        }
        if let Some(prev) = self.last_psi_rad.replace(psi_rad) {
            let turn = (psi_rad - prev).rem_euclid(std::f64::consts::TAU);
            self.acc_turn_rad += turn.min(std::f64::consts::TAU - turn);
        }
        let Some(w) = w_ne_m_s else {
            self.acc_valid = false;
            return;
        };
        let (s, c) = psi_rad.sin_cos();
        let jw = Vector2::new(-w.y, w.x);
        let cols = [w, jw, jw * c, jw * s, Vector2::x(), Vector2::y()];
        for (j, col) in cols.iter().enumerate() {
            self.acc[(0, j)] += col.x * dt_s;
            self.acc[(1, j)] += col.y * dt_s;
        }
        self.acc_dt_s += dt_s;
    }

    /// Forgets the displacement under way (a GPS reset, a time rebase): the next fix starts anew.
    pub fn restart(&mut self) {
        self.last_fix = None;
        self.acc = Mat26::zeros();
        self.acc_dt_s = 0.0;
        self.acc_valid = true;
        self.acc_turn_rad = 0.0;
        self.last_psi_rad = None;
    }

    /// A GPS fix at `t_s`, north and east `z_ne_m` (m): the displacement since the last fix is
    /// fused when the model held over it (water speed throughout, a course held); returns
    /// whether it was.
    pub fn fix(&mut self, cfg: &LogCalConfig, t_s: f64, z_ne_m: Vector2<f64>) -> bool {
        let prev = self.last_fix.replace((t_s, z_ne_m));
        let (acc, acc_dt, valid) = (self.acc, self.acc_dt_s, self.acc_valid);
        let turning = self.acc_turn_rad > LOGCAL_TURN_MAX_RAD_S * acc_dt;
        self.acc = Mat26::zeros();
        self.acc_dt_s = 0.0;
        self.acc_valid = true;
        self.acc_turn_rad = 0.0;
        let Some((t0, z0)) = prev else { return false };
        let dt = t_s - t0;
        if !(valid && !turning && dt > 0.0 && dt <= LOGCAL_MAX_GAP_S && acc_dt > 0.5 * dt) {
            return false;
        }
        // The parameters wandered over the interval.
        let q = Vec6::new(
            cfg.scale_rw_per_sqrt_s.powi(2),
            cfg.offset_rw_rad_per_sqrt_s.powi(2),
            cfg.offset_rw_rad_per_sqrt_s.powi(2),
            cfg.offset_rw_rad_per_sqrt_s.powi(2),
            cfg.current_rw_m_s_per_sqrt_s.powi(2),
            cfg.current_rw_m_s_per_sqrt_s.powi(2),
        ) * dt;
        for i in 0..N {
            self.p[(i, i)] += q[i];
        }
        let r = 2.0 * cfg.gps_sd_m.powi(2) + cfg.velocity_sd_m_s.powi(2) * dt * LOGCAL_VEL_CORR_S;
        let nu = (z_ne_m - z0) - acc * self.x;
        let s = acc * self.p * acc.transpose() + nalgebra::Matrix2::identity() * r;
        let Some(s_inv) = s.try_inverse() else {
            return false;
        };
        if (nu.transpose() * s_inv * nu)[(0, 0)] > LOGCAL_GATE_CHI2 {
            self.gated += 1;
            return false;
        }
        let k = self.p * acc.transpose() * s_inv;
        self.x += k * nu;
        // Joseph form: the covariance stays symmetric and positive over hours of updates.
        let ikh = Mat6::identity() - k * acc;
        self.p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        self.clamp();
        self.updates += 1;
        true
    }

    /// Keeps every estimate within its physical bounds, so that no run of odd fixes carries the
    /// dead reckoning off.
    fn clamp(&mut self) {
        let a = self.x[0].clamp(LOGCAL_SCALE_MIN, LOGCAL_SCALE_MAX);
        self.x[0] = a;
        self.x[1] = self.x[1].clamp(-LOGCAL_OFFSET_MAX_RAD * a, LOGCAL_OFFSET_MAX_RAD * a);
        for i in 2..4 {
            self.x[i] = self.x[i].clamp(-LOGCAL_HARMONIC_MAX_RAD * a, LOGCAL_HARMONIC_MAX_RAD * a);
        }
    }

    /// Bounds the current to `max_m_s` (SANS_CUR_MAX).
    pub fn clamp_current(&mut self, max_m_s: f64) {
        let c = Vector2::new(self.x[4], self.x[5]);
        let n = c.norm();
        if n > max_m_s {
            self.x[4] *= max_m_s / n;
            self.x[5] *= max_m_s / n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;
    use rand::{Rng, SeedableRng};
    use rand_xoshiro::Xoshiro256PlusPlus;

    fn cfg() -> LogCalConfig {
        crate::estimator::FilterConfig::from_params(&Params::default()).log_cal
    }

    /// A sailing boat at 1 Hz: true speed through the water 2.5 m/s (a little swell on it),
    /// tacking between 40° and 320° every 150 s, with a current of (0.15, −0.10) m/s. Its log
    /// reads `read_factor` × the true speed, and it moves through the water `offset_deg` to
    /// starboard of its compass heading. GPS positions carry 0.5 m of noise and are rounded to
    /// the 1.85 m of a 3-decimal-minute NMEA fix. `gps(t)` says whether a fix arrives at t s.
    /// Returns the calibration and the dead-reckoning error at the end, m.
    fn sail(
        seconds: u32,
        read_factor: f64,
        offset_deg: f64,
        gps: impl Fn(u32) -> bool,
        lc: &mut LogCalibration,
        mut on_step: impl FnMut(u32, &LogCalibration),
    ) -> f64 {
        let c = cfg();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let current = Vector2::new(0.15, -0.10);
        let (mut truth, mut dr) = (Vector2::zeros(), Vector2::zeros());
        for k in 0..seconds {
            let t = k as f64;
            let heading = if (k / 150) % 2 == 0 { 40.0_f64 } else { 320.0 }.to_radians();
            let u_true = 2.5 + 0.2 * (t / 7.0).sin();
            let track = heading + offset_deg.to_radians();
            truth += Vector2::new(track.cos(), track.sin()) * u_true + current;
            let reading = u_true * read_factor;
            let w = Vector2::new(heading.cos(), heading.sin()) * reading;
            lc.integrate(1.0, Some(w), heading);
            dr += lc.water_velocity_ne_m_s(w, heading) + lc.current_ne_m_s();
            if gps(k) {
                let noisy =
                    truth + Vector2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5));
                let z = (noisy / 1.85).map(f64::round) * 1.85;
                lc.fix(&c, t + 1.0, z);
                dr = truth;
            }
            on_step(k, lc);
        }
        (dr - truth).norm()
    }

    #[test]
    fn a_log_reading_10_percent_low_and_5_degrees_off_is_learnt_in_20_minutes_of_gps() {
        let mut lc = LogCalibration::new(&cfg());
        sail(1200, 0.9, 5.0, |_| true, &mut lc, |_, _| {});
        let scale = lc.scale();
        let offsets = [40.0_f64, 320.0].map(|h| lc.offset_rad(h.to_radians()).to_degrees());
        let cur = lc.current_ne_m_s();
        eprintln!(
            "scale {scale:.4}, offsets {offsets:?} deg, current {cur:?}, sd {:?}",
            lc.sd()
        );
        // True speed = reading / 0.9.
        assert!((scale - 1.0 / 0.9).abs() < 0.02, "scale {scale}");
        for o in offsets {
            assert!((o - 5.0).abs() < 1.0, "offset {o} deg");
        }
        assert!(
            (cur - Vector2::new(0.15, -0.10)).norm() < 0.05,
            "current {cur:?}"
        );
        assert!(lc.updates > 1100, "{} updates", lc.updates);
    }

    #[test]
    fn without_gps_the_calibration_is_frozen_and_the_dead_reckoning_stays_close_for_10_minutes() {
        // 20 min with GPS, then 10 min without.
        let mut lc = LogCalibration::new(&cfg());
        let mut at_loss = None;
        let end_err = sail(
            1800,
            0.9,
            5.0,
            |k| k < 1200,
            &mut lc,
            |k, lc| {
                if k == 1199 {
                    at_loss = Some(*lc);
                }
            },
        );
        let before = at_loss.unwrap();
        // Nothing learnt without GPS: the estimates are those at the loss.
        assert_eq!(lc.x, before.x);
        assert_eq!(
            (lc.scale(), lc.current_ne_m_s()),
            (before.scale(), before.current_ne_m_s())
        );
        // 1500 m sailed in the 10 min: plain dead reckoning (scale 1, no offset, no current)
        // would be off by 10 % of it, 9 % more for the offset, and 108 m of current.
        eprintln!("end of 10 min without GPS: {end_err:.1} m");
        assert!(
            end_err < 25.0,
            "dead reckoning off by {end_err} m after 10 min"
        );
    }

    #[test]
    fn a_leeway_to_leeward_that_changes_side_at_each_tack_is_learnt_as_the_once_per_turn_offset() {
        // Wind from 0°: leeway λ·sin(0° − ψ) with λ = 7.78°, i.e. 5° to port on the starboard
        // tack (heading 40°), 5° to starboard on the port tack (320°), none running (180°).
        let mut lc = LogCalibration::new(&cfg());
        let c = cfg();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let mut truth = Vector2::zeros();
        let leeway = |heading: f64| -7.78_f64.to_radians() * heading.sin();
        let velocity = |heading: f64, u: f64| {
            let track = heading + leeway(heading);
            Vector2::new(track.cos(), track.sin()) * u
        };
        for k in 0..2700u32 {
            let heading = [40.0_f64, 320.0, 180.0][(k / 150) as usize % 3].to_radians();
            let u = 2.5 + 0.2 * (k as f64 / 7.0).sin();
            truth += velocity(heading, u);
            let w = Vector2::new(heading.cos(), heading.sin()) * u;
            lc.integrate(1.0, Some(w), heading);
            let z = truth + Vector2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5));
            lc.fix(&c, k as f64 + 1.0, z);
        }
        for h in [40.0_f64, 320.0, 180.0] {
            let h = h.to_radians();
            let learnt = lc.offset_rad(h).to_degrees();
            let true_deg = leeway(h).to_degrees();
            eprintln!(
                "heading {:.0}°: leeway learnt {learnt:.2}°, true {true_deg:.2}°",
                h.to_degrees()
            );
            assert!(
                (learnt - true_deg).abs() < 1.0,
                "{learnt} against {true_deg}"
            );
        }
        assert!((lc.scale() - 1.0).abs() < 0.02, "scale {}", lc.scale());
        assert!(
            lc.current_ne_m_s().norm() < 0.05,
            "current {:?}",
            lc.current_ne_m_s()
        );
    }

    #[test]
    fn fixes_that_jump_about_never_carry_the_estimates_beyond_their_bounds() {
        let c = cfg();
        let mut lc = LogCalibration::new(&c);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let mut z = Vector2::zeros();
        let mut heading = 0.0;
        for k in 0..5000u32 {
            // Any course, held for 20 s legs (a turn is not learnt from at all).
            if k % 20 == 0 {
                heading = rng.random_range(0.0..std::f64::consts::TAU);
            }
            lc.integrate(
                1.0,
                Some(Vector2::new(heading.cos(), heading.sin()) * 2.0),
                heading,
            );
            // A receiver walking 0–20 m a second in any direction.
            z += Vector2::new(rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0));
            lc.fix(&c, k as f64 + 1.0, z);
            lc.clamp_current(5.0);
            assert!((LOGCAL_SCALE_MIN..=LOGCAL_SCALE_MAX).contains(&lc.scale()));
            let max = (LOGCAL_OFFSET_MAX_RAD + 2.0 * LOGCAL_HARMONIC_MAX_RAD) * 1.0001;
            assert!(lc.offset_rad(heading).abs() <= max);
            assert!(lc.current_ne_m_s().norm() <= 5.0 + 1e-9);
            assert!(lc.p.iter().all(|v| v.is_finite()));
        }
        // The clamps were exercised: the odd fixes were learnt from, not all refused.
        eprintln!("{} updates, {} gated", lc.updates, lc.gated);
        assert!(lc.updates > 50, "{} updates", lc.updates);
    }

    #[test]
    fn a_displacement_over_a_turn_is_not_learnt_from_and_one_on_a_course_held_is() {
        let c = cfg();
        let mut lc = LogCalibration::new(&c);
        lc.fix(&c, 0.0, Vector2::zeros());
        let (mut pos, mut t) = (Vector2::zeros(), 0.0);
        // Four steps of 0.25 s at 2 m/s read; the boat makes good 2.2 m along the last heading
        // (a scale of 1.1).
        let mut second = |lc: &mut LogCalibration, psi_deg: [f64; 4]| {
            for psi in psi_deg {
                let psi = psi.to_radians();
                lc.integrate(0.25, Some(Vector2::new(psi.cos(), psi.sin()) * 2.0), psi);
            }
            let psi = psi_deg[3].to_radians();
            pos += Vector2::new(psi.cos(), psi.sin()) * 2.2;
            t += 1.0;
            lc.fix(&c, t, pos)
        };
        assert!(second(&mut lc, [90.0; 4]));
        // Turning through 6.5° in the second (6.5°/s, a slow tack): not learnt from, nothing
        // changes.
        let before = lc.x;
        assert!(!second(&mut lc, [88.0, 89.5, 91.0, 92.5]));
        assert_eq!(lc.x, before);
        // Back on course: 3.5° in the second (3.5°/s; its first step turns from the last heading
        // of the second before), then steady: both learnt from.
        assert!(second(&mut lc, [91.5, 90.5, 89.5, 89.0]));
        assert!(second(&mut lc, [89.0; 4]));
        // Heading north: 0° to 359° to 1°, 3° in a second the short way, not 357°.
        assert!(!second(&mut lc, [0.0; 4]));
        assert!(second(&mut lc, [359.5, 359.0, 0.0, 1.0]));
        assert_eq!((lc.updates, lc.gated), (4, 0));
        assert!(lc.scale() > 1.0, "{}", lc.scale());
    }

    #[test]
    fn a_displacement_without_water_speed_throughout_or_over_10_minutes_is_not_learnt_from() {
        let c = cfg();
        let mut lc = LogCalibration::new(&c);
        lc.fix(&c, 0.0, Vector2::zeros());
        for k in 0..30 {
            let w = (k != 12).then(|| Vector2::new(2.0, 0.0));
            lc.integrate(1.0, w, 0.0);
        }
        // 30 s at 2 m/s read, 90 m made good: a scale of 1.5, were it believed.
        assert!(!lc.fix(&c, 30.0, Vector2::new(90.0, 0.0)));
        for _ in 0..601 {
            lc.integrate(1.0, Some(Vector2::new(2.0, 0.0)), 0.0);
        }
        assert!(!lc.fix(&c, 631.0, Vector2::new(90.0 + 1803.0, 0.0)));
        assert_eq!(lc.scale(), 1.0);
        // With the water speed at every step, a dive's 120 s between two fixes is learnt from.
        for _ in 0..120 {
            lc.integrate(1.0, Some(Vector2::new(2.0, 0.0)), 0.0);
        }
        assert!(lc.fix(&c, 751.0, Vector2::new(1893.0 + 246.0, 0.0)));
        assert!(lc.scale() > 1.0, "{}", lc.scale());
    }
}
