//! What both estimators do the same way: checking a sample, admitting it in time (stale, late,
//! a clock that jumped), turning a compass reading into a heading, the magnetic declination,
//! and the calibration at rest. PURE, like the filters.

use super::angles::wrap_2pi;
use super::compass::wmm_declination_rad;
use super::geo::{GeoPoint, LocalFrame};
use super::{Declination, FilterConfig, Rejection};
use crate::measurement::{CompassSample, FixType, HeadingNorth, Measurement, Sample, Sensor};
use nalgebra::Vector3;

/// Standard gravity, m/s².
pub const GRAVITY_M_S2: f64 = 9.80665;
/// A GPS fix may be this much older than the state (its latency) and still be fused at its own
/// time (s): SANS_GPS_LAT's maximum, for acoustic and other late fixes.
pub const GPS_DELAY_MAX_S: f64 = 10.0;
/// An IMU sample is held for at most this long; past it the IMU counts as missing (s).
pub const IMU_HOLD_S: f64 = 0.1;
/// A compass reading older than this is not used as a reference (s).
pub const COMPASS_TIMEOUT_S: f64 = 1.0;
/// A water speed older than this is not used (s). Wheel and paddle sensors report at 1–10 Hz.
pub const SPEED_TIMEOUT_S: f64 = 2.5;
/// Depth older than this marks the depth sensor as not live (s); the value itself is held.
pub const DEPTH_TIMEOUT_S: f64 = 2.0;
/// GPS counts as live for this long after a fused fix (s).
pub const GPS_LIVE_S: f64 = 3.0;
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

/// Checks a sample's values; `Err` names why it cannot be used.
pub fn validate(cfg: &FilterConfig, sample: &Sample) -> Result<(), Rejection> {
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
                || g.hdop.is_some_and(|h| !(h.is_finite() && h <= cfg.gps_hdop_max))
                || g.satellites
                    .is_some_and(|n| n < cfg.gps_min_satellites)
            {
                return Err(Rejection::Quality);
            }
        }
    }
    Ok(())
}

/// What to do with a measurement, by its time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Admission {
    /// At or after the state's time: propagate to it and use it.
    Now,
    /// A GPS fix older than the state, within [`GPS_DELAY_MAX_S`]: fuse it at its own time.
    LateGps,
    /// The input clock jumped back for good: re-base the filter's time on it, then use it.
    Rebase,
    Reject(Rejection),
}

/// The time checks of every input: the newest time of each sensor, and the count of
/// measurements in a row from a clock that seems to have jumped back.
#[derive(Debug, Clone, Copy, Default)]
pub struct Clock {
    /// Time of the newest accepted sample of each sensor.
    pub last_t_s: [Option<f64>; 5],
    stale_in_row: u32,
}

impl Clock {
    /// Decides what to do with `m`, given the time the state is valid at.
    pub fn admit(&mut self, state_t_s: Option<f64>, m: &Measurement) -> Admission {
        let sensor = m.sample.sensor();
        if !m.t_s.is_finite() {
            return Admission::Reject(Rejection::NotFinite);
        }
        let mut admission = Admission::Now;
        if let Some(t) = state_t_s.filter(|t| m.t_s < *t) {
            if matches!(m.sample, Sample::Gps(_)) && t - m.t_s <= GPS_DELAY_MAX_S {
                admission = Admission::LateGps;
            } else if t - m.t_s > CLOCK_JUMP_S {
                self.stale_in_row += 1;
                if self.stale_in_row < CLOCK_JUMP_COUNT {
                    return Admission::Reject(Rejection::Stale);
                }
                admission = Admission::Rebase;
            } else {
                return Admission::Reject(Rejection::Stale);
            }
        }
        if admission != Admission::Rebase
            && self.last_t_s[sensor as usize].is_some_and(|last| m.t_s <= last)
        {
            return Admission::Reject(Rejection::Stale);
        }
        admission
    }

    /// The measurement passed its checks.
    pub fn passed(&mut self) {
        self.stale_in_row = 0;
    }

    /// The measurement was used (or, for a GPS fix, looked at): later ones of the sensor must be
    /// newer.
    pub fn used(&mut self, sensor: Sensor, t_s: f64) {
        self.last_t_s[sensor as usize] = Some(t_s);
    }

    /// Forgets every sensor's time, after a re-base onto a new clock.
    pub fn rebased(&mut self) {
        *self = Clock::default();
    }
}

/// A compass reading as the filters hold it: corrected for deviation; magnetic when
/// `declination_applies`, else already true (the instrument gave its variation, or true north).
#[derive(Debug, Clone, Copy)]
pub struct CompassHeld {
    pub heading_rad: f64,
    pub declination_applies: bool,
    pub pitch_rad: Option<f64>,
    pub roll_rad: Option<f64>,
}

/// A reading as the filters hold it: the deviation table applied to a compass's own reading,
/// the instrument's variation to a magnetic one that comes with it.
pub fn resolve_heading(cfg: &FilterConfig, s: &CompassSample) -> CompassHeld {
    let base = match (&cfg.deviation, s.north) {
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

/// The magnetic declination in use, from the parameter or the World Magnetic Model.
#[derive(Debug, Clone, Copy, Default)]
pub struct MagneticDeclination {
    /// Declination, rad, east positive.
    pub rad: f64,
    /// Where and when it was last taken from the magnetic model.
    pub from: Option<(GeoPoint, f64)>,
}

impl MagneticDeclination {
    pub fn new(cfg: &FilterConfig) -> Self {
        let mut d = MagneticDeclination::default();
        d.configure(cfg);
        if let (Some(origin), Some(utc)) = (cfg.origin, cfg.utc_at_t0_s) {
            d.update(cfg, origin, utc);
        }
        d
    }

    /// Applies a (new) configuration: a fixed value, or the model again where it was last asked.
    pub fn configure(&mut self, cfg: &FilterConfig) {
        match cfg.declination {
            Declination::Fixed(d) => {
                self.rad = d;
                self.from = None;
            }
            Declination::Auto { fallback_rad } => match self.from {
                Some((p, utc)) => self.update(cfg, p, utc),
                None => self.rad = fallback_rad,
            },
        }
    }

    /// Takes the declination from the magnetic model at `p` and UTC time `utc_s`, when in auto
    /// mode and the model answers.
    pub fn update(&mut self, cfg: &FilterConfig, p: GeoPoint, utc_s: f64) {
        if !matches!(cfg.declination, Declination::Auto { .. }) {
            return;
        }
        if let Some(d) = wmm_declination_rad(p.lat_deg, p.lon_deg, p.alt_m, utc_s) {
            self.rad = d;
            self.from = Some((p, utc_s));
        }
    }

    /// After a fused fix at `p`: asks the model again when the vehicle has moved far.
    pub fn on_fix(&mut self, cfg: &FilterConfig, p: GeoPoint, utc_s: Option<f64>) {
        let Some(u) = utc_s else { return };
        let moved = self.from.is_none_or(|(q, _)| {
            let d = LocalFrame::new(q).to_ned(&p);
            d[0].hypot(d[1]) > DECLINATION_RECOMPUTE_M
        });
        if moved {
            self.update(cfg, p, u);
        }
    }

    /// A held reading as a true heading, rad (not wrapped).
    pub fn true_heading_rad(&self, h: &CompassHeld) -> f64 {
        if h.declination_applies {
            h.heading_rad + self.rad
        } else {
            h.heading_rad
        }
    }
}

/// Sums taken during the calibration at rest.
#[derive(Debug, Clone, Copy, Default)]
pub struct Alignment {
    pub start_t_s: Option<f64>,
    pub done: bool,
    pub imu_samples: u32,
    pub gyro_sum: Vector3<f64>,
    pub accel_sum: Vector3<f64>,
    pub compass_samples: u32,
    heading_sin_sum: f64,
    heading_cos_sum: f64,
    /// The summed headings are magnetic (the declination is added at the end).
    declination_applies: bool,
}

impl Alignment {
    pub fn take_heading(&mut self, t_s: f64, h: &CompassHeld) {
        self.start_t_s.get_or_insert(t_s);
        self.compass_samples += 1;
        self.heading_sin_sum += h.heading_rad.sin();
        self.heading_cos_sum += h.heading_rad.cos();
        self.declination_applies = h.declination_applies;
    }

    pub fn take_imu(&mut self, t_s: f64, gyro_rad_s: Vector3<f64>, accel_m_s2: Vector3<f64>) {
        self.start_t_s.get_or_insert(t_s);
        self.imu_samples += 1;
        self.gyro_sum += gyro_rad_s;
        self.accel_sum += accel_m_s2;
    }

    /// The calibration has lasted `calibration_s` at `t_s`.
    pub fn due(&self, t_s: f64, calibration_s: f64) -> bool {
        !self.done && self.start_t_s.is_some_and(|s| t_s - s >= calibration_s)
    }

    /// The mean heading so far, true, rad.
    pub fn heading_rad(&self, declination_rad: f64) -> f64 {
        let decl = if self.declination_applies {
            declination_rad
        } else {
            0.0
        };
        wrap_2pi(self.heading_sin_sum.atan2(self.heading_cos_sum) + decl)
    }

    /// Roll and pitch of the mean specific force so far, rad.
    pub fn tilt_rad(&self) -> Option<(f64, f64)> {
        (self.imu_samples > 0)
            .then(|| tilt_from_specific_force(&(self.accel_sum / self.imu_samples as f64)))
    }

    /// The mean gyro rate so far, rad/s.
    pub fn gyro_mean_rad_s(&self) -> Option<Vector3<f64>> {
        (self.imu_samples > 0).then(|| self.gyro_sum / self.imu_samples as f64)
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

/// A log judged for being stuck reports at least this often (s): water-speed logs report at
/// 1–10 Hz (with some jitter). Longer intervals are a wheel's slow revolutions as the vehicle
/// stops, and the zero that follows them its "no pulse" timeout, not a fouled log.
const LOG_INTERVAL_MAX_S: f64 = 1.25;
/// A reading of zero after one at or below this (m/s, about 1.5 kn) is a paddle wheel stalling
/// as the vehicle slows (the sailing logs' wheels read 1.0–1.1 kn, then 0), not a fouled wheel,
/// which stops at a speed where it turned freely.
const LOG_STALL_MAX_M_S: f64 = 0.8;

/// What to do with a water-speed reading, from [`StuckLog::check`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LogVerdict {
    /// A live reading: use it.
    Use,
    /// The log has stopped (or this reading is a spike): dead-reckon on `hold_m_s`, the last
    /// reading believed, instead of this one.
    Frozen { hold_m_s: f64 },
}

/// Watches the water-speed log for the way a paddle wheel fouled by weed, or a sensor whose
/// output froze, fails: at its next sample the reading drops to a value the accelerometers did
/// not see the vehicle slow to, and then stays there exactly. Readings are quantised, so an
/// exactly repeated value is normal at a steady speed; it is the drop, on time, below the last
/// reading and below that reading plus the speed change the accelerometers measured since
/// (along the heading), that marks a stuck log. A rise is never judged (a log starting up, a typed speed switched on),
/// nor a zero that comes late, as a wheel's "no pulse for 2 s" does when the vehicle stops.
/// Only with accelerometers: without them (a boat's instruments, the NMEA logs) nothing says
/// the vehicle did not slow, and a drop is believed. Nor is a zero judged that follows a reading
/// of at most [`LOG_STALL_MAX_M_S`]: that is a paddle wheel stalling as the boat slows (on
/// `psaros33-2014-08-21` at 4088 s the log read 1.0 kn, then 0 while the boat drifted to rest,
/// and the filter dead-reckoned on 1.0 kn for 250 s: 65 m off at the end of a 192 s window
/// against plain dead reckoning's 12 m).
/// While it stays stuck the filter dead-reckons on the last reading it believed: a survey
/// vehicle holds its thrust, and the next GPS fix corrects what a change of speed meanwhile
/// did. The first reading that differs from the stuck value is believed again (the wheel
/// turns), so a single spike is held out for one sample only.
///
/// The filter's own velocity is not the reference: a complementary filter pulls it toward the
/// last reading (K3), which hides the braking the accelerometers saw.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StuckLog {
    /// The last reading believed, with its time (s).
    good: Option<(f64, f64)>,
    /// The time between the last two readings believed, s.
    interval_s: Option<f64>,
    /// Speed change along the heading since the last reading believed, from the
    /// accelerometers, m/s (true speed, not reading units).
    dv_m_s: f64,
    /// The value the log is stuck on.
    stuck_m_s: Option<f64>,
    /// The accelerometers have been carried since the last reading believed: without them
    /// (a boat's instruments with no IMU) nothing says the vehicle did not slow.
    accel_seen: bool,
}

impl StuckLog {
    /// Adds the accelerometers' speed change along the heading over one IMU step, m/s.
    #[inline]
    pub fn carry(&mut self, dv_along_m_s: f64) {
        self.dv_m_s += dv_along_m_s;
        self.accel_seen = true;
    }

    /// Judges `reading_m_s` at `t_s`. `speed_scale`: true speed = scale · reading;
    /// `jump_m_s` is SANS_LOG_JUMP (0 = never judged stuck); `aligned`: the attitude, and so
    /// the accelerometers' speed change, means something.
    pub fn check(
        &mut self,
        t_s: f64,
        reading_m_s: f64,
        speed_scale: f64,
        jump_m_s: f64,
        aligned: bool,
    ) -> LogVerdict {
        if let Some((t_good_s, hold_m_s)) = self.good {
            let still_stuck = self.stuck_m_s == Some(reading_m_s);
            // On time: a log reporting at 1 Hz or faster, no later than half an interval
            // after the reading was due.
            let on_time = self
                .interval_s
                .is_some_and(|dt| dt <= LOG_INTERVAL_MAX_S && t_s - t_good_s <= 1.5 * dt);
            // Below the last reading, and below what the accelerometers made of it since (a
            // wheel that has not turned yet as the vehicle sets off has not dropped).
            let predicted_m_s = hold_m_s + self.dv_m_s / speed_scale;
            let stalled = reading_m_s == 0.0 && hold_m_s <= LOG_STALL_MAX_M_S;
            let dropped = self.stuck_m_s.is_none()
                && aligned
                && self.accel_seen
                && !stalled
                && jump_m_s > 0.0
                && on_time
                && hold_m_s.min(predicted_m_s) - reading_m_s > jump_m_s;
            if still_stuck || dropped {
                self.stuck_m_s = Some(reading_m_s);
                return LogVerdict::Frozen { hold_m_s };
            }
        }
        self.stuck_m_s = None;
        self.interval_s = self.good.map(|(t, _)| t_s - t);
        self.good = Some((t_s, reading_m_s));
        self.dv_m_s = 0.0;
        self.accel_seen = false;
        LogVerdict::Use
    }

    /// The log is judged stuck.
    pub fn stuck(&self) -> bool {
        self.stuck_m_s.is_some()
    }

    /// While the log is judged stuck: the value it is stuck on and the speed dead-reckoned
    /// on instead, m/s.
    pub fn held(&self) -> Option<(f64, f64)> {
        self.stuck_m_s.zip(self.good.map(|(_, u)| u))
    }
}

#[cfg(test)]
mod tests {
    use super::{LogVerdict, StuckLog};

    const JUMP: f64 = 0.5;

    /// Feeds readings at 1 Hz with the accelerometers seeing no acceleration between them; the
    /// verdicts.
    fn verdicts(readings: &[f64]) -> Vec<LogVerdict> {
        let mut log = StuckLog::default();
        (readings.iter().enumerate())
            .map(|(i, &u)| {
                log.carry(0.0);
                log.check(i as f64, u, 1.0, JUMP, true)
            })
            .collect()
    }

    #[test]
    fn a_wheel_stalling_as_a_boat_slows_or_a_drop_no_accelerometer_saw_is_believed() {
        const KN: f64 = 1852.0 / 3600.0;
        // psaros33-2014-08-21 at 4086–4090 s: the wheel reads 1.1, 1.0 kn, then 0 as the boat
        // drifts to a stop (0.8 kn over the ground). With the accelerometers seeing nothing it
        // is still a stall, not a fouled wheel: it was dead-reckoned on at 1 kn for 250 s.
        let stall = [1.1 * KN, 1.0 * KN, 0.0, 0.0, 0.0];
        assert!(verdicts(&stall).iter().all(|v| *v == LogVerdict::Use));
        // The same drop from 3 kn, which a wheel turns freely at, is a stuck log...
        let fouled = [3.0 * KN, 3.0 * KN, 0.0, 0.0];
        let v = verdicts(&fouled);
        assert_eq!(v[2], LogVerdict::Frozen { hold_m_s: 3.0 * KN });
        assert_eq!(v[3], LogVerdict::Frozen { hold_m_s: 3.0 * KN });
        // ...but only with accelerometers to say the vehicle did not slow: a boat's
        // instruments without an IMU (the NMEA logs) stop just as well as they foul.
        let mut log = StuckLog::default();
        for (i, u) in fouled.iter().enumerate() {
            assert_eq!(log.check(i as f64, *u, 1.0, JUMP, true), LogVerdict::Use);
        }
        assert!(!log.stuck());
    }

    #[test]
    fn a_log_that_drops_to_zero_and_stays_is_held_at_its_last_speed_until_it_turns() {
        let v = verdicts(&[1.5, 1.52, 0.0, 0.0, 0.0, 1.49]);
        let held = LogVerdict::Frozen { hold_m_s: 1.52 };
        // Judged from the second reading on (the first interval is known then).
        assert_eq!(v[..2], [LogVerdict::Use, LogVerdict::Use]);
        assert_eq!(v[2..5], [held, held, held]);
        assert_eq!(v[5], LogVerdict::Use);
    }

    #[test]
    fn a_spike_is_held_out_for_one_sample_and_a_steady_quantised_log_never() {
        // A spike: the next reading differs from it, so it is believed.
        let v = verdicts(&[1.5, 1.5, 0.0, 1.5]);
        assert_eq!(v[2], LogVerdict::Frozen { hold_m_s: 1.5 });
        assert_eq!(v[3], LogVerdict::Use);
        // A log that repeats its value exactly at a steady speed (a 0.1 kn step) is fine.
        assert!(verdicts(&[1.5; 20]).iter().all(|v| *v == LogVerdict::Use));
        // A rise is not judged (a log starting up, a typed speed switched on).
        assert!(verdicts(&[1.5, 2.5, 2.5])
            .iter()
            .all(|v| *v == LogVerdict::Use));
        // Nor a zero that comes late: a wheel's "no pulse for 2 s" at a stop.
        let mut log = StuckLog::default();
        for (t, u) in [(0.0, 1.5), (0.5, 1.5), (1.0, 1.5), (3.0, 0.0)] {
            assert_eq!(log.check(t, u, 1.0, JUMP, true), LogVerdict::Use, "t {t}");
        }
        // Nor one after slow readings (a wheel's revolutions as the vehicle stops).
        for (t, u) in [(4.5, 1.5), (6.0, 1.5), (7.0, 0.0)] {
            assert_eq!(log.check(t, u, 1.0, JUMP, true), LogVerdict::Use, "t {t}");
        }
        // Nor a drop while calibrating, nor with SANS_LOG_JUMP = 0 (each after a rise to 3 m/s).
        for (t, u, jump, aligned) in [
            (7.5, 3.0, JUMP, true),
            (8.0, 0.0, JUMP, false),
            (8.5, 3.0, JUMP, true),
            (9.0, 0.0, 0.0, true),
        ] {
            log.carry(0.0);
            assert_eq!(
                log.check(t, u, 1.0, jump, aligned),
                LogVerdict::Use,
                "t {t}"
            );
        }
    }

    #[test]
    fn braking_the_accelerometers_saw_is_believed_and_the_same_drop_without_it_is_not() {
        let run = |dv_m_s: f64| {
            let mut log = StuckLog::default();
            log.check(0.0, 3.0, 1.0, JUMP, true);
            log.check(0.5, 3.0, 1.0, JUMP, true);
            // dv over 0.5 s in 50 IMU steps (-1.0: 2 m/s² of braking).
            for _ in 0..50 {
                log.carry(dv_m_s / 50.0);
            }
            log.check(1.0, 2.0, 1.0, JUMP, true)
        };
        assert_eq!(run(-0.2), LogVerdict::Frozen { hold_m_s: 3.0 });
        assert_eq!(run(-1.0), LogVerdict::Use);
        // A log still at 0 as the vehicle sets off has not dropped.
        let mut log = StuckLog::default();
        log.check(0.0, 0.0, 1.0, JUMP, true);
        log.check(1.0, 0.0, 1.0, JUMP, true);
        log.carry(1.3);
        assert_eq!(log.check(2.0, 0.0, 1.0, JUMP, true), LogVerdict::Use);
        // In reading units: a log reading 2× the true speed, its 1 m/s drop is 0.5 m/s true.
        let mut log = StuckLog::default();
        log.check(0.0, 6.0, 0.5, JUMP, true);
        log.check(0.5, 6.0, 0.5, JUMP, true);
        log.carry(-0.5);
        assert_eq!(log.check(1.0, 5.0, 0.5, JUMP, true), LogVerdict::Use);
    }
}

/// The field strength and dip are low-passed with this time constant before they are judged
/// (s): one MEMS sample's noise is 1–2 % of the strength, a magnet's effect lasts far longer.
const MAG_CURRENT_TAU_S: f64 = 0.05;
/// The reference strength and dip follow the accepted field with this time constant (s): the
/// Earth's field changes over kilometres, a slow drift of the sensor's offset over minutes.
const MAG_REF_TAU_S: f64 = 30.0;
/// After a disturbance the field must be believable this long before it is fused again (s): a
/// magnet that sweeps past looks right for a moment between two wrong fields.
const MAG_MIN_UNDISTURBED_S: f64 = 0.5;
/// A different field that stays the same (within the tolerances) is the new normal after
/// SANS_MAG_NEW_S of turning faster than this (rad/s, 10 °/s), or three times as long otherwise:
/// an offset fixed to the body changes its apparent strength and dip as the body turns, the
/// Earth's field (or a new place's) does not.
const MAG_NEW_MIN_RATE_RAD_S: f64 = 10.0 * std::f64::consts::PI / 180.0;
const MAG_NEW_SLOW_FACTOR: f64 = 3.0;

/// What the magnetometer check makes of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MagVerdict {
    /// The Earth's field, as far as strength and dip tell: fuse it.
    Use,
    /// A disturbed field (a magnet, a motor, steel nearby), or one that has not yet been
    /// believable for [`MAG_MIN_UNDISTURBED_S`]: do not fuse it; the heading coasts on the gyros.
    Disturbed,
}

/// Magnetic disturbance detection from the field's strength and dip (VQF's idea: Laidig and
/// Seel, "VQF: Highly accurate IMU orientation estimation with bias estimation and magnetic
/// disturbance rejection", Information Fusion 2023). A field whose low-passed strength differs
/// from the reference by more than SANS_MAG_NORM, or whose dip differs by more than
/// SANS_MAG_DIP, is not fused; fusion resumes once the field has been within both for
/// [`MAG_MIN_UNDISTURBED_S`]. The reference is the first field judged after the calibration at
/// rest, and follows accepted fields slowly ([`MAG_REF_TAU_S`]). A different field that stays
/// consistent with itself becomes the reference (see [`MAG_NEW_MIN_RATE_RAD_S`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MagFieldCheck {
    /// Reference strength (sensor units, µT on BROAD) and dip (rad, positive down).
    reference: Option<(f64, f64)>,
    /// Low-passed strength and dip, and the time of the last sample, s.
    current: Option<(f64, f64, f64)>,
    /// Since when the field has been within the tolerances, s.
    undisturbed_since: Option<f64>,
    /// A candidate new normal (strength, dip) and the time it has been consistent for, s.
    candidate: Option<(f64, f64, f64)>,
    /// The last verdict was [`MagVerdict::Disturbed`].
    disturbed: bool,
}

impl MagFieldCheck {
    /// Judges a field of strength `norm` and dip `dip_rad` (positive down) at `t_s`, the body
    /// turning at `rate_rad_s`. `norm_tol` is a fraction, `dip_tol_rad` rad; either ≤ 0 turns the
    /// check off. `new_normal_s` as SANS_MAG_NEW_S.
    pub fn check(
        &mut self,
        t_s: f64,
        norm: f64,
        dip_rad: f64,
        rate_rad_s: f64,
        cfg: &FilterConfig,
    ) -> MagVerdict {
        let dt = self
            .current
            .map_or(0.0, |(_, _, t)| (t_s - t).clamp(0.0, 1.0));
        let a = -(-dt / MAG_CURRENT_TAU_S).exp_m1();
        let (n, d) = match self.current {
            Some((n0, d0, _)) if dt > 0.0 => (n0 + a * (norm - n0), d0 + a * (dip_rad - d0)),
            Some((n0, d0, _)) => (n0, d0),
            None => (norm, dip_rad),
        };
        self.current = Some((n, d, t_s));
        let (norm_tol, dip_tol) = (cfg.mag_norm_tol, cfg.mag_dip_tol_rad);
        let Some((n_ref, d_ref)) = self.reference else {
            self.reference = Some((n, d));
            self.undisturbed_since = Some(t_s);
            return self.verdict(MagVerdict::Use);
        };
        if norm_tol <= 0.0 || dip_tol <= 0.0 {
            return self.verdict(MagVerdict::Use);
        }
        let off = |n0: f64, d0: f64| (n / n0 - 1.0).abs() > norm_tol || (d - d0).abs() > dip_tol;
        if !off(n_ref, d_ref) {
            self.candidate = None;
            let since = *self.undisturbed_since.get_or_insert(t_s);
            let ok = t_s - since >= MAG_MIN_UNDISTURBED_S || !self.disturbed;
            return self.verdict(if ok {
                MagVerdict::Use
            } else {
                MagVerdict::Disturbed
            });
        }
        self.undisturbed_since = None;
        let weight = if rate_rad_s >= MAG_NEW_MIN_RATE_RAD_S {
            1.0
        } else {
            1.0 / MAG_NEW_SLOW_FACTOR
        };
        self.candidate = match self.candidate {
            Some((n0, d0, held_s)) if !off(n0, d0) => Some((n0, d0, held_s + weight * dt)),
            _ => Some((n, d, 0.0)),
        };
        if let Some((n0, d0, held_s)) = self.candidate {
            if cfg.mag_new_normal_s > 0.0 && held_s >= cfg.mag_new_normal_s {
                // A field that stayed the same through turns (or long without them): the new
                // normal, a new place or a new payload.
                self.reference = Some((n0, d0));
                self.candidate = None;
                self.undisturbed_since = Some(t_s);
                return self.verdict(MagVerdict::Use);
            }
        }
        self.verdict(MagVerdict::Disturbed)
    }

    fn verdict(&mut self, v: MagVerdict) -> MagVerdict {
        self.disturbed = v == MagVerdict::Disturbed;
        v
    }

    /// The last verdict was [`MagVerdict::Disturbed`].
    pub fn disturbed(&self) -> bool {
        self.disturbed
    }

    /// The reference field: strength (sensor units) and dip (rad, positive down).
    pub fn reference(&self) -> Option<(f64, f64)> {
        self.reference
    }

    /// A fused field of strength `norm` and dip `dip_rad` over `dt_s`: the reference follows it.
    pub fn learn(&mut self, norm: f64, dip_rad: f64, dt_s: f64) {
        if let Some((n0, d0)) = self.reference.as_mut() {
            let a = -(-dt_s.clamp(0.0, 1.0) / MAG_REF_TAU_S).exp_m1();
            *n0 += a * (norm - *n0);
            *d0 += a * (dip_rad - *d0);
        }
    }

    /// After the clock was re-based: the timers start again, the reference is kept.
    pub fn rebased(&mut self) {
        self.current = None;
        self.undisturbed_since = None;
        self.candidate = None;
    }
}

/// A slow estimate of a hard-iron offset (a magnet, a steel part fixed to the body, µT or
/// the sensor's units, body axes): the low-pass, with time constant SANS_MAG_HI_TAU, of what the
/// measured field has beyond the reference field turned into the body. An offset fixed to the
/// body stays put in body axes while the body turns; the errors of the attitude and of the
/// reference turn with it and average out.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct HardIron {
    /// The estimated offset, body axes, sensor units.
    pub offset_body: Vector3<f64>,
}

impl HardIron {
    /// Takes the measured field `field_body` (offset not removed), the attitude body → NED and
    /// the reference field in NED, over `dt_s`. `tau_s` ≤ 0: not estimated (held at zero).
    pub fn update(
        &mut self,
        field_body: &Vector3<f64>,
        body_to_ned: &nalgebra::UnitQuaternion<f64>,
        reference_ned: &Vector3<f64>,
        dt_s: f64,
        tau_s: f64,
    ) {
        if tau_s <= 0.0 {
            self.offset_body = Vector3::zeros();
            return;
        }
        let expected = body_to_ned.inverse_transform_vector(reference_ned);
        let a = -(-dt_s.clamp(0.0, 1.0) / tau_s).exp_m1();
        self.offset_body += a * (field_body - expected - self.offset_body);
    }
}

/// The reference field in NED from its strength, dip (rad, positive down) and the declination
/// (rad, east positive): magnetic north lies at the declination east of true north.
pub fn reference_field_ned(norm: f64, dip_rad: f64, declination_rad: f64) -> Vector3<f64> {
    let (sd, cd) = dip_rad.sin_cos();
    let (se, ce) = declination_rad.sin_cos();
    Vector3::new(norm * cd * ce, norm * cd * se, norm * sd)
}

/// Whether a step of `dt_s` is the one a factor was cached for (`cached_s`; NaN: none yet).
/// Timestamps like k·0.01 s give steps that differ in their last bits; a relative 1e-9 changes
/// a factor 1 − e^(−Δt/τ) by far less than its own rounding, and saves an exponential a step.
pub fn same_step(cached_s: f64, dt_s: f64) -> bool {
    (cached_s - dt_s).abs() <= 1e-9 * dt_s
}

/// The low-pass of the gyro and accelerometer that rest detection compares each sample with, s.
const REST_FILTER_TAU_S: f64 = 0.5;
/// The rate given as the bias at rest is the low-pass of this long ago (s), kept every
/// [`REST_HISTORY_STEP_S`]: when motion starts, the low-pass takes it in for about half a
/// second before a sample strays past SANS_REST_GYR, and that start of a turn is no bias.
const REST_DELAY_S: f64 = 1.0;
const REST_HISTORY_STEP_S: f64 = 0.1;
const REST_HISTORY: usize = 12;
/// A unit whose water speed reads more than this (m/s), or whose aided velocity is more than
/// [`REST_MAX_VELOCITY_M_S`], is not at rest however steady its IMU: a vehicle cruising
/// straight or turning slowly at a steady rate reads as steady, and that rate is not a bias.
pub const REST_MAX_SPEED_M_S: f64 = 0.1;
pub const REST_MAX_VELOCITY_M_S: f64 = 0.2;

/// Rest detection from the data: the gyro and the accelerometer steady (each sample within
/// SANS_REST_GYR and SANS_REST_ACC of their low-pass, the low-passed rate itself below
/// SANS_REST_GYR) for SANS_REST_S, and not `moving` by what the filter knows of its speed (a
/// log, GPS). At rest the mean rate is the gyro bias.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RestDetector {
    /// Low-passed rate (rad/s) and specific force (m/s²), body axes, and the last sample's time.
    lp: Option<(Vector3<f64>, Vector3<f64>, f64)>,
    /// Since when the unit has been steady, s.
    steady_since: Option<f64>,
    /// The low-passed rate every [`REST_HISTORY_STEP_S`] while steady, oldest first: (time s,
    /// rate rad/s), `len` of them.
    history: [(f64, Vector3<f64>); REST_HISTORY],
    len: usize,
    /// The low-pass's factor for the last step: (step s, factor). An IMU at a fixed rate gives
    /// the same step every sample, and the exponential was a tenth of the filter step's time.
    lp_factor: (f64, f64),
}

impl RestDetector {
    /// Takes an IMU sample; at rest (steady for SANS_REST_S), the low-passed rate, rad/s.
    /// SANS_REST_S = 0 turns detection off; `moving`: the water speed or the aided velocity
    /// says the unit moves.
    pub fn update(
        &mut self,
        t_s: f64,
        gyro_rad_s: &Vector3<f64>,
        accel_m_s2: &Vector3<f64>,
        moving: bool,
        cfg: &FilterConfig,
    ) -> Option<Vector3<f64>> {
        if cfg.rest_min_s <= 0.0 {
            return None;
        }
        let (g, f) = match self.lp {
            Some((g0, f0, t0)) => {
                let dt = (t_s - t0).clamp(0.0, 1.0);
                if !same_step(self.lp_factor.0, dt) {
                    self.lp_factor = (dt, -(-dt / REST_FILTER_TAU_S).exp_m1());
                }
                let a = self.lp_factor.1;
                (g0 + a * (gyro_rad_s - g0), f0 + a * (accel_m_s2 - f0))
            }
            None => (*gyro_rad_s, *accel_m_s2),
        };
        self.lp = Some((g, f, t_s));
        let th_g2 = cfg.rest_gyro_rad_s * cfg.rest_gyro_rad_s;
        let th_a2 = cfg.rest_accel_m_s2 * cfg.rest_accel_m_s2;
        let steady = !moving
            && (gyro_rad_s - g).norm_squared() < th_g2
            && g.norm_squared() < th_g2
            && (accel_m_s2 - f).norm_squared() < th_a2;
        if !steady {
            self.steady_since = None;
            self.len = 0;
            return None;
        }
        let since = *self.steady_since.get_or_insert(t_s);
        if self.len == 0 || t_s - self.history[self.len - 1].0 >= REST_HISTORY_STEP_S {
            if self.len == REST_HISTORY {
                self.history.copy_within(1.., 0);
                self.len -= 1;
            }
            self.history[self.len] = (t_s, g);
            self.len += 1;
        }
        if t_s - since < cfg.rest_min_s + REST_DELAY_S {
            return None;
        }
        // The newest kept rate at least REST_DELAY_S old.
        self.history[..self.len]
            .iter()
            .rev()
            .find(|(t, _)| t_s - t >= REST_DELAY_S)
            .map(|(_, rate)| *rate)
    }

    /// Starts again (a re-based clock).
    pub fn reset(&mut self) {
        *self = RestDetector::default();
    }
}
