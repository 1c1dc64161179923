//! The unit as an autopilot's external navigation source: PURE (messages and the time in,
//! messages out). Neither ArduPilot nor PX4 navigates on another component's
//! GLOBAL_POSITION_INT or ATTITUDE; they take external navigation through the messages here
//! (`../shared/reference/mavlink.md`, "Autopilots"):
//!
//! * ODOMETRY, in ArduPilot's frames (`MAV_FRAME_LOCAL_FRD` / `MAV_FRAME_BODY_FRD`: any other
//!   pair is dropped silently by `GCS_MAVLINK::handle_odometry`) or PX4's (`MAV_FRAME_LOCAL_NED`
//!   / `MAV_FRAME_BODY_FRD`), position relative to the autopilot's EKF origin;
//! * VISION_POSITION_DELTA, as the DVL drivers send it to ArduSub;
//! * GPS_INPUT, with only the raw fixes the unit received (never the fused solution: the
//!   autopilot would count the IMU twice);
//! * at the first fix after a dive, MAV_CMD_EXTERNAL_POSITION_ESTIMATE (ArduPilot) or
//!   GLOBAL_POSITION_SENSOR (PX4).
//!
//! The EKF origin: the autopilot's is read (MAV_CMD_REQUEST_MESSAGE for GPS_GLOBAL_ORIGIN) and
//! set with SET_GPS_GLOBAL_ORIGIN only when it has none, never moved. Time: the unit's own boot
//! clock until a TIMESYNC exchange with the autopilot has given the offset, then the autopilot's
//! clock, in `time_usec` and in the unit's TIMESYNC replies alike, so a PX4 that converts with
//! its own exchange finds an offset of zero. ODOMETRY waits for both handshakes, so its time
//! base never changes under it.

use super::covariance::{unknown, upper_triangle};
use super::dialect::sans::*;
use super::telemetry::{estimator_type, gps_fix_type};
use crate::estimator::angles::wrap_pi;
use crate::estimator::geo::{GeoPoint, LocalFrame};
use crate::estimator::{FilterKind, NavState, Uncertainty};
use crate::measurement::{FixType, GpsFix, Sensor};
use crate::params::Params;
use nalgebra::{Matrix3, Matrix6, Rotation3, UnitQuaternion, Vector3};

/// Which frames ODOMETRY is sent in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flavour {
    Off,
    ArduPilot,
    Px4,
}

impl Flavour {
    fn of(v: f64) -> Flavour {
        match v as u8 {
            1 => Flavour::ArduPilot,
            2 => Flavour::Px4,
            _ => Flavour::Off,
        }
    }
}

/// What to send, from the parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedConfig {
    pub odometry: Flavour,
    pub odometry_hz: f64,
    /// VISION_POSITION_DELTA rate, Hz; 0: off.
    pub delta_hz: f64,
    pub gps_input: bool,
    pub surface_fix: Flavour,
}

impl FeedConfig {
    pub fn from_params(p: &Params) -> Self {
        FeedConfig {
            odometry: Flavour::of(p.get("SANS_ODOM")),
            odometry_hz: p.get("SANS_SR_ODOM"),
            delta_hz: p.get("SANS_SR_VPD"),
            gps_input: p.get("SANS_GPS_IN") != 0.0,
            surface_fix: Flavour::of(p.get("SANS_SURF_FIX")),
        }
    }
    pub fn any(&self) -> bool {
        self.odometry != Flavour::Off
            || self.delta_hz > 0.0
            || self.gps_input
            || self.surface_fix != Flavour::Off
    }
}

/// The autopilot's EKF origin as the unit knows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Origin {
    /// Not heard yet: asking.
    Asking {
        requests: u32,
    },
    /// The autopilot has none and ours was sent: asking again to see it taken.
    Set {
        requests: u32,
    },
    Known(GeoPoint),
}

/// Requests for the origin before the autopilot is taken to have none.
const ORIGIN_REQUESTS: u32 = 3;
/// TIMESYNC requests before the autopilot is taken not to answer.
const TIMESYNC_REQUESTS: u32 = 3;
const REQUEST_PERIOD_US: u64 = 1_000_000;
/// Once the clock is settled, a TIMESYNC exchange this often, µs: an autopilot that rebooted
/// between two heartbeats (its boot clock back at 0), or whose clock jumped, is found by its
/// answer, and the stamps follow its clock.
const RESYNC_PERIOD_US: u64 = 10_000_000;
/// An offset that moves this much from one exchange to the next is a jump of the autopilot's
/// clock, not drift or the link's jitter, µs.
const CLOCK_JUMP_US: i64 = 1_000_000;
/// A position that moves this much more than its velocity says between two ODOMETRY is a
/// reset (a GPS fix after a dive), m.
const JUMP_M: f64 = 3.0;
/// A fix this long after the previous one ends a dive, s.
const DIVE_S: f64 = 30.0;
/// GPS time: 1980-01-06 in UNIX seconds, and GPS − UTC (leap seconds since 1980, 2017 on).
const GPS_EPOCH_UNIX_S: f64 = 315_964_800.0;
const GPS_LEAP_S: f64 = 18.0;

/// The state of the feed of one autopilot.
#[derive(Debug, Clone)]
pub struct Feed {
    pub origin: Origin,
    /// Autopilot clock − unit clock, µs, once a TIMESYNC exchange has given it.
    pub clock_offset_us: Option<i64>,
    timesync_requests: u32,
    /// The `ts1` of our last TIMESYNC request, ns.
    timesync_pending_ns: Option<i64>,
    pub reset_counter: u8,
    /// The filter's own reset count (`Counters::resets`) at the last ODOMETRY.
    last_filter_resets: Option<u64>,
    next_request_us: u64,
    next_odometry_us: u64,
    next_delta_us: u64,
    /// (state time s, north, east, down) of the last ODOMETRY, for jump detection: on the
    /// state's own clock, which a sped-up simulation runs faster than the wall.
    last_odometry: Option<(f64, Vector3<f64>)>,
    last_delta_us: Option<u64>,
    last_euler: Option<Vector3<f64>>,
    last_fix_t_s: Option<f64>,
    next_resync_us: u64,
    /// The autopilot's clock in its last TIMESYNC answer, ns: a boot clock only goes back
    /// when it reboots.
    last_autopilot_ns: Option<i64>,
    /// The origin the autopilot had before it was lost or rebooted: given back to it if it
    /// comes back with none, so that the positions it gets do not move.
    previous_origin: Option<GeoPoint>,
}

/// Texts the feed wants said (the component's STATUSTEXT).
pub type Texts = Vec<(MavSeverity, String)>;

impl Default for Feed {
    fn default() -> Self {
        Feed {
            origin: Origin::Asking { requests: 0 },
            clock_offset_us: None,
            timesync_requests: 0,
            timesync_pending_ns: None,
            reset_counter: 0,
            last_filter_resets: None,
            next_request_us: 0,
            next_odometry_us: 0,
            next_delta_us: 0,
            last_odometry: None,
            last_delta_us: None,
            last_euler: None,
            last_fix_t_s: None,
            next_resync_us: 0,
            last_autopilot_ns: None,
            previous_origin: None,
        }
    }
}

impl Feed {
    /// The unit's clock as the autopilot should read it, µs.
    pub fn autopilot_time_us(&self, unit_us: u64) -> u64 {
        (unit_us as i64 + self.clock_offset_us.unwrap_or(0)).max(0) as u64
    }

    fn timesync_done(&self) -> bool {
        self.clock_offset_us.is_some() || self.timesync_requests >= TIMESYNC_REQUESTS
    }

    /// The autopilot came back after a silence (a link dropped and restored), or rebooted:
    /// read its origin again (a rebooted ArduPilot has none until it is given one) and sync
    /// its clock again before anything more goes out, and step `reset_counter`, since what it
    /// gets next does not continue what it got last.
    pub fn restart_handshake(&mut self) {
        if let Origin::Known(p) = self.origin {
            self.previous_origin = Some(p);
        }
        self.origin = Origin::Asking { requests: 0 };
        self.clock_offset_us = None;
        self.last_autopilot_ns = None;
        self.timesync_requests = 0;
        self.timesync_pending_ns = None;
        self.next_request_us = 0;
        self.reset_counter = self.reset_counter.wrapping_add(1);
        self.last_odometry = None;
        self.last_delta_us = None;
        self.last_euler = None;
    }

    /// A message from the autopilot (system `sysid`, component 1).
    pub fn handle(&mut self, msg: &MavMessage, now_us: u64, texts: &mut Texts) {
        match msg {
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                let p = GeoPoint::new(
                    o.latitude as f64 * 1e-7,
                    o.longitude as f64 * 1e-7,
                    o.altitude as f64 * 1e-3,
                );
                match self.origin {
                    Origin::Known(q) if q == p => {}
                    Origin::Known(_) => {
                        // The autopilot rebooted with another origin: follow it, and say that
                        // the position jumped.
                        self.origin = Origin::Known(p);
                        self.reset_counter = self.reset_counter.wrapping_add(1);
                        self.last_odometry = None;
                        texts.push((
                            MavSeverity::MAV_SEVERITY_WARNING,
                            "autopilot EKF origin changed".into(),
                        ));
                    }
                    _ if self.previous_origin.is_some_and(|q| q != p) => {
                        // Back with another origin than it had: our positions follow it
                        // (`reset_counter` was stepped when it was lost).
                        self.origin = Origin::Known(p);
                        texts.push((
                            MavSeverity::MAV_SEVERITY_WARNING,
                            "autopilot EKF origin changed".into(),
                        ));
                    }
                    _ => {
                        self.origin = Origin::Known(p);
                        texts.push((
                            MavSeverity::MAV_SEVERITY_INFO,
                            format!("EKF origin {:.6} {:.6}", p.lat_deg, p.lon_deg),
                        ));
                    }
                }
            }
            MavMessage::TIMESYNC(t) if t.tc1 != 0 && Some(t.ts1) == self.timesync_pending_ns => {
                let now_ns = (now_us * 1000) as i64;
                let rtt_ns = now_ns - t.ts1;
                // The autopilot read its clock halfway through the round trip.
                let offset_ns = t.tc1 - (t.ts1 + now_ns) / 2;
                let offset_us = offset_ns / 1000;
                self.timesync_pending_ns = None;
                if self.last_autopilot_ns.is_some_and(|last| t.tc1 < last) {
                    // A boot clock that went back: a reboot between two heartbeats.
                    texts.push((
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "autopilot rebooted: reading its origin again".into(),
                    ));
                    self.restart_handshake();
                }
                match self.clock_offset_us {
                    None => texts.push((
                        MavSeverity::MAV_SEVERITY_INFO,
                        format!("timesync: rtt {:.1} ms", rtt_ns as f64 * 1e-6),
                    )),
                    // Forward, or back less than the time since the last answer: the clock
                    // stalled or jumped (a SITL starved of CPU lost 1.8 s in 10 s here).
                    // Followed, and said.
                    Some(old) if (offset_us - old).abs() > CLOCK_JUMP_US => texts.push((
                        MavSeverity::MAV_SEVERITY_WARNING,
                        format!(
                            "autopilot clock jumped {:+.1} s",
                            (offset_us - old) as f64 * 1e-6
                        ),
                    )),
                    // Drift: followed quietly.
                    Some(_) => {}
                }
                self.last_autopilot_ns = Some(t.tc1);
                self.clock_offset_us = Some(offset_us);
            }
            _ => {}
        }
    }

    /// The time of a state valid at `valid_us` of the unit's clock, as sent.
    fn stamp(&self, valid_us: u64) -> u64 {
        self.autopilot_time_us(valid_us)
    }

    /// What is due at `now_us` for autopilot `sysid`; `valid_us`: when the state was valid on
    /// the unit's clock.
    pub fn tick(
        &mut self,
        cfg: &FeedConfig,
        sysid: u8,
        now_us: u64,
        valid_us: u64,
        nav: &NavState,
        texts: &mut Texts,
    ) -> Vec<MavMessage> {
        let mut out = Vec::new();
        if !cfg.any() {
            return out;
        }
        if now_us >= self.next_request_us {
            self.next_request_us = now_us + REQUEST_PERIOD_US;
            out.extend(self.request_timesync(sysid, now_us));
            out.extend(self.origin_handshake(sysid, now_us, nav, texts));
        }
        let Origin::Known(origin) = self.origin else {
            return out;
        };
        if !self.timesync_done() || !nav.aligned {
            return out;
        }
        let Some(pose) = Pose::of(nav, &origin) else {
            return out;
        };
        if cfg.odometry != Flavour::Off && cfg.odometry_hz > 0.0 && now_us >= self.next_odometry_us
        {
            self.next_odometry_us = next_due(self.next_odometry_us, now_us, cfg.odometry_hz);
            out.push(self.odometry(cfg.odometry, &pose, nav, valid_us));
        }
        if cfg.delta_hz > 0.0 && now_us >= self.next_delta_us {
            self.next_delta_us = next_due(self.next_delta_us, now_us, cfg.delta_hz);
            out.extend(self.position_delta(&pose, nav, valid_us));
        }
        out
    }

    /// A TIMESYNC request, until the clock is settled once a second, then every
    /// RESYNC_PERIOD_US (if the autopilot answers at all).
    fn request_timesync(&mut self, sysid: u8, now_us: u64) -> Option<MavMessage> {
        let resync = self.clock_offset_us.is_some() && now_us >= self.next_resync_us;
        if self.timesync_done() && !resync {
            return None;
        }
        if self.clock_offset_us.is_none() {
            self.timesync_requests += 1;
        }
        self.next_resync_us = now_us + RESYNC_PERIOD_US;
        let ts1 = (now_us * 1000) as i64;
        self.timesync_pending_ns = Some(ts1);
        Some(MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1,
            target_system: sysid,
            target_component: 1,
        }))
    }

    /// The next step of learning the autopilot's origin: ask for it, or after
    /// ORIGIN_REQUESTS unanswered requests give it ours.
    fn origin_handshake(
        &mut self,
        sysid: u8,
        now_us: u64,
        nav: &NavState,
        texts: &mut Texts,
    ) -> Option<MavMessage> {
        match self.origin {
            Origin::Asking { requests } if requests >= ORIGIN_REQUESTS => {
                // No answer: the autopilot has no origin. Give it ours, once we have one.
                // One it had before it was lost comes first: its positions stay put.
                let o = self.previous_origin.or(nav.origin)?;
                let set = set_origin(sysid, &o, self.stamp(now_us));
                self.origin = Origin::Set { requests: 0 };
                texts.push((
                    MavSeverity::MAV_SEVERITY_INFO,
                    "autopilot has no EKF origin: setting ours".into(),
                ));
                Some(set)
            }
            Origin::Asking { requests } | Origin::Set { requests } => {
                match &mut self.origin {
                    Origin::Asking { requests: r } | Origin::Set { requests: r } => {
                        *r = requests + 1
                    }
                    Origin::Known(_) => {}
                }
                Some(request_origin(sysid))
            }
            Origin::Known(_) => None,
        }
    }

    /// ODOMETRY of `pose`, stepping the reset counter on a jump of the position or a reset
    /// the filter reports.
    fn odometry(
        &mut self,
        flavour: Flavour,
        pose: &Pose,
        nav: &NavState,
        valid_us: u64,
    ) -> MavMessage {
        let jumped = self.last_odometry.is_some_and(|(t_s, p)| {
            let dt = (nav.t_s - t_s).max(0.0);
            ((pose.pos - p) - pose.vel_ned * dt).xy().norm() > JUMP_M
        });
        // The Kalman filter says when it reset its position or heading to measurements it
        // had rejected for too long; a heading reset moves no position. A count that goes
        // down is a new filter (a restart), whose jump, if any, the test above sees.
        let resets = nav.counters.resets;
        let filter_reset = self.last_filter_resets.is_some_and(|r| resets > r);
        self.last_filter_resets = Some(resets);
        // One step for one reset, seen both ways or one.
        if jumped || filter_reset {
            self.reset_counter = self.reset_counter.wrapping_add(1);
        }
        self.last_odometry = Some((nav.t_s, pose.pos));
        let q = UnitQuaternion::from_rotation_matrix(&pose.r);
        let frame_id = match flavour {
            Flavour::Px4 => MavFrame::MAV_FRAME_LOCAL_NED,
            _ => MavFrame::MAV_FRAME_LOCAL_FRD,
        };
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: self.stamp(valid_us),
            frame_id,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            x: pose.pos.x as f32,
            y: pose.pos.y as f32,
            z: pose.pos.z as f32,
            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            vx: pose.vel_body.x as f32,
            vy: pose.vel_body.y as f32,
            vz: pose.vel_body.z as f32,
            rollspeed: nav.rates_rad_s.x as f32,
            pitchspeed: nav.rates_rad_s.y as f32,
            yawspeed: nav.rates_rad_s.z as f32,
            pose_covariance: pose_covariance(nav),
            velocity_covariance: velocity_covariance(nav, &pose.r),
            reset_counter: self.reset_counter,
            estimator_type: odometry_estimator_type(flavour, nav.estimator),
            quality: pose.quality,
        })
    }

    /// VISION_POSITION_DELTA since the last one (none for the first, or no time passed).
    fn position_delta(&mut self, pose: &Pose, nav: &NavState, valid_us: u64) -> Option<MavMessage> {
        let euler = Vector3::new(nav.roll_rad, nav.pitch_rad, nav.yaw_rad);
        let last = self.last_delta_us.zip(self.last_euler);
        self.last_delta_us = Some(valid_us);
        self.last_euler = Some(euler);
        let (t_us, e0) = last?;
        let dt_us = valid_us.saturating_sub(t_us);
        if dt_us == 0 {
            return None;
        }
        // The move from the velocity, as a DVL measures it: a GPS reset of the position is
        // not a movement of the vehicle.
        let d = pose.vel_body * (dt_us as f64 * 1e-6);
        Some(MavMessage::VISION_POSITION_DELTA(
            VISION_POSITION_DELTA_DATA {
                time_usec: self.stamp(valid_us),
                time_delta_usec: dt_us,
                angle_delta: [
                    wrap_pi(euler.x - e0.x) as f32,
                    (euler.y - e0.y) as f32,
                    wrap_pi(euler.z - e0.z) as f32,
                ],
                position_delta: [d.x as f32, d.y as f32, d.z as f32],
                confidence: pose.quality.max(0) as f32,
            },
        ))
    }

    /// A raw fix as the GPS delivered it, received at `now_us`: GPS_INPUT, and after a dive
    /// the surface fix.
    pub fn raw_fix(
        &mut self,
        cfg: &FeedConfig,
        sysid: u8,
        fix: &GpsFix,
        t_s: f64,
        now_us: u64,
    ) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let surfaced = self.last_fix_t_s.is_some_and(|t| t_s - t >= DIVE_S);
        self.last_fix_t_s = Some(t_s);
        // Not before the clock is settled: a time base that changes under a stream is a jump.
        if fix.fix < FixType::Fix2d || !self.timesync_done() {
            return out;
        }
        let stamp = self.stamp(now_us);
        if cfg.gps_input {
            out.push(gps_input(fix, stamp));
        }
        if surfaced {
            let accuracy = fix.hdop.map_or(f32::NAN, |h| (h * 2.5) as f32);
            match cfg.surface_fix {
                Flavour::ArduPilot => out.push(MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                    target_system: sysid,
                    target_component: 1,
                    frame: MavFrame::MAV_FRAME_GLOBAL as u8,
                    command: MavCmd::MAV_CMD_EXTERNAL_POSITION_ESTIMATE as u16,
                    // Seconds of the sender's clock, wrapped at 250 s as the message asks.
                    param1: ((stamp as f64 * 1e-6) % 250.0) as f32,
                    param2: 0.0,
                    param3: accuracy,
                    param4: f32::NAN,
                    x: (fix.lat_deg * 1e7).round() as i32,
                    y: (fix.lon_deg * 1e7).round() as i32,
                    z: f32::NAN,
                    ..Default::default()
                })),
                Flavour::Px4 => out.push(MavMessage::GLOBAL_POSITION_SENSOR(
                    GLOBAL_POSITION_SENSOR_DATA {
                        target_system: sysid,
                        target_component: 1,
                        id: 0,
                        time_usec: stamp,
                        processing_time: 0,
                        source: GlobalPositionSrc::GLOBAL_POSITION_SRC_GNSS,
                        flags: GlobalPositionFlags::empty(),
                        lat: (fix.lat_deg * 1e7).round() as i32,
                        lon: (fix.lon_deg * 1e7).round() as i32,
                        alt_ellipsoid: f32::NAN,
                        alt: fix.alt_m as f32,
                        eph: accuracy,
                        epv: f32::NAN,
                    },
                )),
                Flavour::Off => {}
            }
        }
        out
    }
}

/// SET_GPS_GLOBAL_ORIGIN: superseded in common.xml by MAV_CMD_DO_SET_GLOBAL_ORIGIN (2025), but
/// that is what ArduPilot and PX4 releases in service take.
#[allow(deprecated)]
fn set_origin(sysid: u8, o: &GeoPoint, time_usec: u64) -> MavMessage {
    MavMessage::SET_GPS_GLOBAL_ORIGIN(SET_GPS_GLOBAL_ORIGIN_DATA {
        target_system: sysid,
        latitude: (o.lat_deg * 1e7).round() as i32,
        longitude: (o.lon_deg * 1e7).round() as i32,
        altitude: (o.alt_m * 1e3).round() as i32,
        time_usec,
    })
}

fn request_origin(sysid: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: sysid,
        target_component: 1,
        command: MavCmd::MAV_CMD_REQUEST_MESSAGE as u16,
        param1: 49.0, // GPS_GLOBAL_ORIGIN
        ..Default::default()
    })
}

/// The next due time of a stream of `hz` that was due at `due_us`: one period on, never a
/// burst after a stall.
fn next_due(due_us: u64, now_us: u64, hz: f64) -> u64 {
    let period = (1e6 / hz).round() as u64;
    let next = due_us + period;
    if next <= now_us {
        now_us + period
    } else {
        next
    }
}

/// The state as the autopilot is sent it, in its origin's frame.
struct Pose {
    /// North, east from the autopilot's origin and depth below the surface, m: the autopilots
    /// take the vertical from their own pressure sensor (EK3_SRC1_POSZ = 1), and the surface
    /// is the frame's level.
    pos: Vector3<f64>,
    /// Velocity north, east, down (down taken as zero), m/s.
    vel_ned: Vector3<f64>,
    /// The same velocity in the body frame (forward, right, down), m/s.
    vel_body: Vector3<f64>,
    /// Body to NED.
    r: Rotation3<f64>,
    /// ODOMETRY's quality, 0..100 (-1: invalid).
    quality: i8,
}

impl Pose {
    /// The pose of `nav` from `origin`; `None` before the state has a position.
    fn of(nav: &NavState, origin: &GeoPoint) -> Option<Pose> {
        let position = nav.position?;
        let ned = LocalFrame::new(*origin).to_ned(&position);
        let vel_ned = Vector3::new(nav.vel_ne_m_s.x, nav.vel_ne_m_s.y, 0.0);
        let r = Rotation3::from_euler_angles(nav.roll_rad, nav.pitch_rad, nav.yaw_rad);
        Some(Pose {
            pos: Vector3::new(ned[0], ned[1], nav.depth_m),
            vel_ned,
            vel_body: r.inverse() * vel_ned,
            r,
            quality: quality(nav),
        })
    }
}

/// 100 with a fix just fused, falling to 10 over ten minutes without GPS; −1 before the
/// calibration at rest has finished (the ODOMETRY convention for "failed").
fn quality(nav: &NavState) -> i8 {
    if !nav.aligned {
        return -1;
    }
    match nav.last_gps_t_s {
        Some(t) => (100.0 - 0.15 * (nav.t_s - t).max(0.0)).clamp(10.0, 100.0) as i8,
        None => 10,
    }
}

/// ODOMETRY's `estimator_type`. ArduPilot does not read it: the filter's own type
/// ([`estimator_type`]). PX4's mavlink_receiver (v1.14 on) passes ODOMETRY to EKF2 only with
/// UNKNOWN, NAIVE, VISION or VIO, and drops GPS, GPS_INS, LIDAR and AUTOPILOT as unsupported:
/// the complementary filter goes as NAIVE, which it is; the Kalman filter, GPS_INS, as
/// UNKNOWN, the one accepted value that is not false of it.
fn odometry_estimator_type(flavour: Flavour, kind: FilterKind) -> MavEstimatorType {
    match (flavour, kind) {
        (Flavour::Px4, FilterKind::Kalman) => MavEstimatorType::MAV_ESTIMATOR_TYPE_UNKNOWN,
        _ => estimator_type(kind),
    }
}

/// One gyro sample's noise, rad/s, 1σ: what the body rates carry besides the bias error.
const RATE_NOISE_RAD_S: f64 = 0.01;

/// ODOMETRY's pose covariance, (x, y, z, roll, pitch, yaw), upper triangle.
///
/// Both flavours send the position as north, east and depth (ArduPilot's `LOCAL_FRD` being the
/// north-aligned frame its EKF fuses as it arrives, PX4's `LOCAL_NED`) and the attitude as the
/// quaternion of the same roll, pitch and yaw, body FRD to NED: the frames of the Kalman
/// filter's pose covariance itself, so J = I and it goes out as it is. (The autopilot's origin
/// is not the filter's, but a shift of origin moves no covariance.)
///
/// The complementary filter has none: its heuristic accuracy (as in ESTIMATOR_STATUS), 0.1 m
/// in depth, 1° in roll and pitch, 2° in heading; NaN in the first element (unknown, as
/// ODOMETRY defines it) before any fix.
fn pose_covariance(nav: &NavState) -> [f32; 21] {
    if let Some(u) = &nav.uncertainty {
        return upper_triangle(&u.pose);
    }
    let h = nav.horizontal_sd_m();
    if !h.is_finite() {
        return unknown();
    }
    let (tilt, yaw) = (1f64.to_radians(), 2f64.to_radians());
    upper_triangle(&Matrix6::from_diagonal(&nalgebra::Vector6::new(
        h * h,
        h * h,
        0.01,
        tilt * tilt,
        tilt * tilt,
        yaw * yaw,
    )))
}

/// ODOMETRY's velocity covariance, (vx, vy, vz, rollspeed, pitchspeed, yawspeed) in
/// `child_frame_id` = BODY_FRD, upper triangle; `r` turns body FRD into NED.
///
/// The velocity goes out in the body frame, v_b = Rᵀ v_ned, so Σ_b = J Σ Jᵀ over the NED
/// velocity and the attitude: J_v = Rᵀ (at 90° of yaw the body x is east, and vx's variance
/// is the east one); an error δe of (roll, pitch, yaw) turns the body by δθ_b = T⁻¹ δe
/// (T⁻¹: Euler rates to body rates) and the velocity by [v_b]× δθ_b, so J_e = [v_b]× T⁻¹ (a
/// yaw error of σ at a speed u is u·σ of sideways velocity). The state has no
/// velocity–attitude cross-covariance: the two are taken as uncorrelated. The rates are the
/// gyro less its bias: the bias's covariance plus one sample's noise.
///
/// The complementary filter has none: 0.1 m/s horizontally with a water-speed sensor, 0.5
/// without, 0.05 m/s vertically, 0.01 rad/s on the rates.
fn velocity_covariance(nav: &NavState, r: &Rotation3<f64>) -> [f32; 21] {
    let mut c = Matrix6::zeros();
    match &nav.uncertainty {
        Some(u) => {
            let vel_ned = Vector3::new(nav.vel_ne_m_s.x, nav.vel_ne_m_s.y, 0.0);
            c.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&body_velocity_covariance(u, r, &vel_ned));
            c.fixed_view_mut::<3, 3>(3, 3).copy_from(
                &(u.gyro_bias + Matrix3::identity() * (RATE_NOISE_RAD_S * RATE_NOISE_RAD_S)),
            );
        }
        None => {
            // The water speed's noise with a log; inertial alone it drifts.
            let v: f64 = if nav.live[Sensor::WaterSpeed as usize] {
                0.1
            } else {
                0.5
            };
            c.set_diagonal(&nalgebra::Vector6::new(
                v * v,
                v * v,
                0.05 * 0.05,
                RATE_NOISE_RAD_S * RATE_NOISE_RAD_S,
                RATE_NOISE_RAD_S * RATE_NOISE_RAD_S,
                RATE_NOISE_RAD_S * RATE_NOISE_RAD_S,
            ));
        }
    }
    upper_triangle(&c)
}

/// Covariance of the body-FRD velocity Rᵀ · `vel_ned` (m/s; `r` body FRD → NED), m²/s²: see
/// [`velocity_covariance`].
fn body_velocity_covariance(
    u: &Uncertainty,
    r: &Rotation3<f64>,
    vel_ned: &Vector3<f64>,
) -> Matrix3<f64> {
    let rt = r.inverse().into_inner();
    let v_b = rt * vel_ned;
    let (roll, pitch, _) = r.euler_angles();
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    // Euler-angle rates (roll, pitch, yaw) to body rates: defined at every attitude, even where
    // its inverse is not (±90° of pitch).
    #[rustfmt::skip]
    let t_inv = Matrix3::new(
        1.0, 0.0, -sp,
        0.0, cr, sr * cp,
        0.0, -sr, cr * cp,
    );
    let j_e = v_b.cross_matrix() * t_inv;
    let euler = u.pose.fixed_view::<3, 3>(3, 3).into_owned();
    rt * u.vel_ned * rt.transpose() + j_e * euler * j_e.transpose()
}

/// A raw fix as GPS_INPUT (GPS1_TYPE = 14 on ArduPilot).
fn gps_input(fix: &GpsFix, time_usec: u64) -> MavMessage {
    use GpsInputIgnoreFlags as F;
    let mut ignore = F::GPS_INPUT_IGNORE_FLAG_VDOP
        | F::GPS_INPUT_IGNORE_FLAG_VEL_VERT
        | F::GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY
        | F::GPS_INPUT_IGNORE_FLAG_HORIZONTAL_ACCURACY
        | F::GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY;
    if fix.hdop.is_none() {
        ignore |= F::GPS_INPUT_IGNORE_FLAG_HDOP;
    }
    let (vn, ve) = match (fix.sog_m_s, fix.cog_rad) {
        (Some(s), Some(c)) => (s * c.cos(), s * c.sin()),
        _ => {
            ignore |= F::GPS_INPUT_IGNORE_FLAG_VEL_HORIZ;
            (0.0, 0.0)
        }
    };
    // GPS time of the fix: ArduPilot corrects jitter only with a week number.
    let (week, week_ms) = match fix.utc_unix_s {
        Some(u) => {
            let gps_s = u - GPS_EPOCH_UNIX_S + GPS_LEAP_S;
            let week = (gps_s / 604_800.0).floor();
            (
                week as u16,
                ((gps_s - week * 604_800.0) * 1000.0).round() as u32,
            )
        }
        None => (0, 0),
    };
    MavMessage::GPS_INPUT(GPS_INPUT_DATA {
        time_usec,
        gps_id: 0,
        ignore_flags: ignore,
        time_week_ms: week_ms,
        time_week: week,
        fix_type: gps_fix_type(fix.fix),
        lat: (fix.lat_deg * 1e7).round() as i32,
        lon: (fix.lon_deg * 1e7).round() as i32,
        alt: fix.alt_m as f32,
        hdop: fix.hdop.map_or(u16::MAX as f32, |h| h as f32),
        vdop: u16::MAX as f32,
        vn: vn as f32,
        ve: ve as f32,
        vd: 0.0,
        speed_accuracy: 0.0,
        horiz_accuracy: 0.0,
        vert_accuracy: 0.0,
        satellites_visible: fix.satellites.unwrap_or(u8::MAX),
        // 0: no yaw (a GPS compass would give 36000 for north).
        yaw: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::{ComplementaryFilter, Estimator};
    use mavlink_core::{Message, MessageData};

    fn nav_at(t_s: f64, north_m: f64) -> NavState {
        let mut s = ComplementaryFilter::new(Default::default()).state();
        let origin = GeoPoint::new(36.6, -121.9, 0.0);
        s.t_s = t_s;
        s.aligned = true;
        s.origin = Some(origin);
        s.position = Some(LocalFrame::new(origin).to_geo([north_m, 0.0, 2.0]));
        s.depth_m = 2.0;
        s.vel_ne_m_s = nalgebra::Vector2::new(1.0, 0.0);
        s.last_gps_t_s = Some(t_s);
        s
    }

    fn cfg() -> FeedConfig {
        FeedConfig {
            odometry: Flavour::ArduPilot,
            odometry_hz: 10.0,
            delta_hz: 5.0,
            gps_input: true,
            surface_fix: Flavour::ArduPilot,
        }
    }

    /// Runs the feed for `seconds` at 100 Hz, the vehicle going north at 1 m/s; returns every
    /// message sent.
    fn run(feed: &mut Feed, from_s: f64, seconds: f64, jump_at_s: Option<f64>) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let mut texts = Vec::new();
        let mut t = from_s;
        while t < from_s + seconds {
            let north = t + if jump_at_s.is_some_and(|j| t >= j) {
                10.0
            } else {
                0.0
            };
            let us = (t * 1e6) as u64;
            out.extend(feed.tick(&cfg(), 7, us, us, &nav_at(t, north), &mut texts));
            t += 0.01;
        }
        out
    }

    fn count(msgs: &[MavMessage], id: u32) -> usize {
        msgs.iter().filter(|m| m.message_id() == id).count()
    }

    #[test]
    #[allow(deprecated)] // SET_GPS_GLOBAL_ORIGIN: see set_origin
    fn an_autopilot_without_origin_is_given_ours_once_and_then_fed() {
        let mut feed = Feed::default();
        let first = run(&mut feed, 0.0, 2.5, None);
        // Three requests for GPS_GLOBAL_ORIGIN, three TIMESYNC, nothing else yet.
        assert_eq!(count(&first, COMMAND_LONG_DATA::ID), 3);
        assert_eq!(count(&first, TIMESYNC_DATA::ID), 3);
        assert_eq!(count(&first, ODOMETRY_DATA::ID), 0);
        let set = run(&mut feed, 2.5, 1.0, None);
        let origins: Vec<_> = set
            .iter()
            .filter_map(|m| match m {
                MavMessage::SET_GPS_GLOBAL_ORIGIN(o) => Some(o.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(origins.len(), 1);
        assert_eq!(
            (origins[0].latitude, origins[0].longitude),
            (366_000_000, -1_219_000_000)
        );
        assert_eq!(origins[0].target_system, 7);
        // The autopilot takes it and says so: the feed starts, and never sets it again.
        let mut texts = Vec::new();
        feed.handle(
            &MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                latitude: 366_000_000,
                longitude: -1_219_000_000,
                altitude: 0,
                time_usec: 0,
            }),
            4_600_000,
            &mut texts,
        );
        let fed = run(&mut feed, 4.6, 10.0, None);
        assert_eq!(count(&fed, 48), 0, "the origin is never moved");
        let n = count(&fed, ODOMETRY_DATA::ID);
        assert!((99..=101).contains(&n), "{n} ODOMETRY in 10 s at 10 Hz");
        let o = fed
            .iter()
            .find_map(|m| match m {
                MavMessage::ODOMETRY(o) => Some(o.clone()),
                _ => None,
            })
            .unwrap();
        assert_eq!(o.frame_id, MavFrame::MAV_FRAME_LOCAL_FRD);
        assert_eq!(o.child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
        assert!(
            (o.x - 4.6).abs() < 0.05 && o.y.abs() < 0.01 && (o.z - 2.0).abs() < 1e-6,
            "{o:?}"
        );
        assert!(!o.pose_covariance[0].is_nan() && o.quality == 100);
        // Heading north, level: the body velocity is the north velocity.
        assert!((o.vx - 1.0).abs() < 1e-6 && o.vy.abs() < 1e-6);
    }

    #[test]
    fn a_known_origin_is_used_and_a_position_jump_steps_the_reset_counter() {
        let mut feed = Feed::default();
        let mut texts = Vec::new();
        // The autopilot's origin 100 m south of ours.
        let south = LocalFrame::new(GeoPoint::new(36.6, -121.9, 0.0)).to_geo([-100.0, 0.0, 0.0]);
        feed.handle(
            &MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                latitude: (south.lat_deg * 1e7).round() as i32,
                longitude: (south.lon_deg * 1e7).round() as i32,
                altitude: 0,
                time_usec: 0,
            }),
            0,
            &mut texts,
        );
        let msgs = run(&mut feed, 0.0, 10.0, Some(6.0));
        assert_eq!(
            count(&msgs, 48),
            0,
            "an autopilot with an origin is never given one"
        );
        let odo: Vec<_> = msgs
            .iter()
            .filter_map(|m| match m {
                MavMessage::ODOMETRY(o) => Some(o.clone()),
                _ => None,
            })
            .collect();
        // After the three TIMESYNC tries time out (3 s), 10 Hz.
        assert!(odo.len() >= 69, "{}", odo.len());
        // 100 m north of the autopilot's origin, plus 1 m/s since t = 0.
        let t0_s = odo[0].time_usec as f64 * 1e-6;
        assert!(
            (odo[0].x as f64 - (100.0 + t0_s)).abs() < 0.1,
            "{} at {t0_s} s",
            odo[0].x
        );
        let before = odo.iter().filter(|o| o.reset_counter == 0).count();
        let after = odo.iter().filter(|o| o.reset_counter == 1).count();
        assert_eq!(before + after, odo.len(), "one reset, for the one jump");
        assert!(before > 20 && after > 20);
        // The deltas are movements (1 m/s · 0.2 s), not the jump.
        for m in &msgs {
            if let MavMessage::VISION_POSITION_DELTA(d) = m {
                assert!((d.position_delta[0] - 0.2).abs() < 0.02, "{d:?}");
            }
        }
    }

    #[test]
    fn raw_fixes_go_out_as_gps_input_and_the_first_after_a_dive_as_a_position_estimate() {
        let mut feed = Feed::default();
        let fix = GpsFix {
            lat_deg: 36.6,
            lon_deg: -121.9,
            alt_m: 1.0,
            fix: FixType::Dgps,
            hdop: Some(0.9),
            satellites: Some(9),
            cog_rad: Some(0.0),
            sog_m_s: Some(1.5),
            // 2024-06-18 08:40:00 UTC, a Tuesday: GPS week 2319, 2 d 8 h 40 min 18 s into it.
            utc_unix_s: Some(1_718_700_000.0),
        };
        // Nothing before the clock is settled (TIMESYNC answered, or given up on).
        assert!(feed.raw_fix(&cfg(), 7, &fix, 9.0, 9_000_000).is_empty());
        feed.clock_offset_us = Some(0);
        let a = feed.raw_fix(&cfg(), 7, &fix, 10.0, 10_000_000);
        assert_eq!(a.len(), 1);
        let MavMessage::GPS_INPUT(g) = &a[0] else {
            panic!()
        };
        assert_eq!(
            (g.lat, g.lon, g.fix_type),
            (366_000_000, -1_219_000_000, GpsFixType::GPS_FIX_TYPE_DGPS)
        );
        assert_eq!(g.time_week, 2319);
        assert_eq!(g.time_week_ms, 204_018_000);
        assert!((g.vn - 1.5).abs() < 1e-6 && g.yaw == 0);
        // 1 s later: GPS_INPUT only. 40 s later (a dive): the surface fix too.
        assert_eq!(feed.raw_fix(&cfg(), 7, &fix, 11.0, 11_000_000).len(), 1);
        let b = feed.raw_fix(&cfg(), 7, &fix, 51.0, 51_000_000);
        assert_eq!(b.len(), 2);
        let MavMessage::COMMAND_INT(c) = &b[1] else {
            panic!()
        };
        assert_eq!(c.command, MavCmd::MAV_CMD_EXTERNAL_POSITION_ESTIMATE as u16);
        assert_eq!(
            (c.x, c.y, c.target_system),
            (366_000_000, -1_219_000_000, 7)
        );
        // Sent at 51 s of the unit's clock, wrapped at 250 s.
        assert!((c.param1 - 51.0).abs() < 1e-3, "{}", c.param1);
    }

    #[test]
    fn timesync_puts_the_stamps_on_the_autopilot_clock() {
        let mut feed = Feed::default();
        let mut texts = Vec::new();
        let out = feed.tick(
            &cfg(),
            7,
            1_000_000,
            1_000_000,
            &nav_at(1.0, 0.0),
            &mut texts,
        );
        let ts1 = out
            .iter()
            .find_map(|m| match m {
                MavMessage::TIMESYNC(t) => Some(t.ts1),
                _ => None,
            })
            .unwrap();
        // The autopilot is 500 s ahead and answers after a 4 ms round trip.
        let reply = TIMESYNC_DATA {
            tc1: ts1 + 500_000_000_000 + 2_000_000,
            ts1,
            target_system: 0,
            target_component: 0,
        };
        feed.handle(&MavMessage::TIMESYNC(reply), 1_004_000, &mut texts);
        assert_eq!(feed.clock_offset_us, Some(500_000_000));
        assert_eq!(feed.autopilot_time_us(2_000_000), 502_000_000);
    }

    /// An uncertainty with these pose and NED-velocity covariances, nothing else.
    fn uncertainty(pose: Matrix6<f64>, vel_ned: Matrix3<f64>) -> Uncertainty {
        Uncertainty {
            pose,
            vel_ned,
            current_ne: nalgebra::Matrix2::zeros(),
            gyro_bias: Matrix3::zeros(),
            gps_ratio: 0.0,
            heading_ratio: 0.0,
            speed_ratio: 0.0,
            depth_ratio: 0.0,
        }
    }

    /// The Kalman filter's state at rest, level, heading `yaw_deg`.
    fn kalman_at(yaw_deg: f64, u: Uncertainty) -> NavState {
        let mut s = nav_at(10.0, 0.0);
        s.estimator = FilterKind::Kalman;
        s.yaw_rad = yaw_deg.to_radians();
        s.vel_ne_m_s = nalgebra::Vector2::zeros();
        s.uncertainty = Some(u);
        s
    }

    fn rot(s: &NavState) -> Rotation3<f64> {
        Rotation3::from_euler_angles(s.roll_rad, s.pitch_rad, s.yaw_rad)
    }

    fn assert_close(got: &[f32], want: &[f64], what: &str) {
        assert_eq!(got.len(), want.len());
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (*g as f64 - w).abs() <= 1e-6 * w.abs().max(1e-3),
                "{what}[{i}] = {g}, want {w}\n{got:?}"
            );
        }
    }

    /// Feeds `nav` to a feed whose autopilot has our origin and a settled clock; the first
    /// ODOMETRY.
    fn first_odometry(flavour: Flavour, nav: &NavState) -> ODOMETRY_DATA {
        let mut feed = Feed {
            origin: Origin::Known(nav.origin.unwrap()),
            clock_offset_us: Some(0),
            ..Feed::default()
        };
        let cfg = FeedConfig {
            odometry: flavour,
            ..cfg()
        };
        feed.tick(&cfg, 7, 10_000_000, 10_000_000, nav, &mut Vec::new())
            .into_iter()
            .find_map(|m| match m {
                MavMessage::ODOMETRY(o) => Some(o),
                _ => None,
            })
            .expect("an ODOMETRY")
    }

    #[test]
    fn the_kalman_pose_covariance_goes_out_as_its_upper_triangle_in_both_flavours() {
        // 2 m north, 3 m east with 1.5 m² between them, 0.1 m in depth, 0.57°, 1.15°, 1.72°
        // in roll, pitch, yaw, roll and yaw correlated.
        let mut pose =
            Matrix6::from_diagonal(&nalgebra::Vector6::new(4.0, 9.0, 0.01, 1e-4, 4e-4, 9e-4));
        pose[(0, 1)] = 1.5;
        pose[(1, 0)] = 1.5;
        pose[(3, 5)] = 2e-5;
        pose[(5, 3)] = 2e-5;
        // Heading east: the pose is NED in both flavours, so the yaw turns nothing.
        let nav = kalman_at(90.0, uncertainty(pose, Matrix3::identity() * 0.01));
        #[rustfmt::skip]
        let want = [
            4.0, 1.5, 0.0, 0.0, 0.0, 0.0,
            9.0, 0.0, 0.0, 0.0, 0.0,
            0.01, 0.0, 0.0, 0.0,
            1e-4, 0.0, 2e-5,
            4e-4, 0.0,
            9e-4,
        ];
        for flavour in [Flavour::ArduPilot, Flavour::Px4] {
            let o = first_odometry(flavour, &nav);
            assert_close(&o.pose_covariance, &want, "pose_covariance");
            // ArduPilot's posErr = √(c0 + c6 + c11) and angErr = √(c15 + c18 + c20).
            let c = &o.pose_covariance;
            assert!(((c[0] + c[6] + c[11]).sqrt() - 3.6070).abs() < 1e-4);
            assert!(((c[15] + c[18] + c[20]).sqrt() - 0.037417).abs() < 1e-5);
        }
    }

    #[test]
    fn the_body_velocity_covariance_turns_with_the_heading() {
        // North 0.1 m/s, east 0.2 m/s, down 0.05 m/s (1σ).
        let vel = Matrix3::from_diagonal(&Vector3::new(0.01, 0.04, 0.0025));
        let u = uncertainty(Matrix6::zeros(), vel);
        // Heading north: body x is north. East: body x is east, body y south, so the north
        // and east variances swap. North-east: each axis takes half of both, and they
        // correlate by (0.04 − 0.01) / 2.
        for (yaw, xx, yy, xy) in [
            (0.0, 0.01, 0.04, 0.0),
            (90.0, 0.04, 0.01, 0.0),
            (45.0, 0.025, 0.025, 0.015),
        ] {
            let nav = kalman_at(yaw, u);
            let c = velocity_covariance(&nav, &rot(&nav));
            #[rustfmt::skip]
            let want = [
                xx, xy, 0.0, 0.0, 0.0, 0.0,
                yy, 0.0, 0.0, 0.0, 0.0,
                0.0025, 0.0, 0.0, 0.0,
                1e-4, 0.0, 0.0,
                1e-4, 0.0,
                1e-4,
            ];
            assert_close(&c, &want, &format!("velocity_covariance at {yaw}°"));
            // The message's own: the same in both flavours.
            let o = first_odometry(Flavour::Px4, &nav);
            assert_eq!(o.velocity_covariance, c);
        }
    }

    #[test]
    fn an_attitude_error_at_speed_is_a_body_velocity_error() {
        // 2 m/s north, level: a 2° yaw error is 2 · 0.0349 = 0.070 m/s sideways, a 1° pitch
        // error 0.035 m/s vertical; roll turns the velocity about itself, nothing.
        let (yaw_sd, pitch_sd, roll_sd) = (2f64.to_radians(), 1f64.to_radians(), 5f64.to_radians());
        let pose = Matrix6::from_diagonal(&nalgebra::Vector6::new(
            1.0,
            1.0,
            0.01,
            roll_sd * roll_sd,
            pitch_sd * pitch_sd,
            yaw_sd * yaw_sd,
        ));
        let vel = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.0025));
        let mut u = uncertainty(pose, vel);
        u.gyro_bias = Matrix3::from_diagonal(&Vector3::new(1e-6, 2e-6, 3e-6));
        let mut nav = kalman_at(0.0, u);
        nav.vel_ne_m_s = nalgebra::Vector2::new(2.0, 0.0);
        let c = velocity_covariance(&nav, &rot(&nav));
        let side = 0.01 + 4.0 * yaw_sd * yaw_sd; // 0.014873
        let vert = 0.0025 + 4.0 * pitch_sd * pitch_sd; // 0.0037185
        #[rustfmt::skip]
        let want = [
            0.01, 0.0, 0.0, 0.0, 0.0, 0.0,
            side, 0.0, 0.0, 0.0, 0.0,
            vert, 0.0, 0.0, 0.0,
            // The rates: one sample's 0.01 rad/s, and the bias's covariance.
            1.01e-4, 0.0, 0.0,
            1.02e-4, 0.0,
            1.03e-4,
        ];
        assert_close(&c, &want, "velocity_covariance");
        assert!((side - 0.014873).abs() < 1e-6 && (vert - 0.0037185).abs() < 1e-7);
    }

    #[test]
    fn estimator_type_is_the_filters_and_what_px4_takes() {
        let mut nav = nav_at(10.0, 0.0);
        // The complementary filter: NAIVE ("without any real covariance feedback") for both.
        for flavour in [Flavour::ArduPilot, Flavour::Px4] {
            let o = first_odometry(flavour, &nav);
            assert_eq!(o.estimator_type, MavEstimatorType::MAV_ESTIMATOR_TYPE_NAIVE);
        }
        nav.estimator = FilterKind::Kalman;
        nav.uncertainty = Some(uncertainty(Matrix6::identity(), Matrix3::identity() * 0.01));
        let ap = first_odometry(Flavour::ArduPilot, &nav);
        assert_eq!(
            ap.estimator_type,
            MavEstimatorType::MAV_ESTIMATOR_TYPE_GPS_INS
        );
        // PX4 drops GPS_INS; UNKNOWN reaches EKF2.
        let px4 = first_odometry(Flavour::Px4, &nav);
        assert_eq!(
            px4.estimator_type,
            MavEstimatorType::MAV_ESTIMATOR_TYPE_UNKNOWN
        );
        // The heuristic covariance of the complementary filter, unchanged: 2 m after a fix.
        let comp = first_odometry(Flavour::ArduPilot, &nav_at(10.0, 0.0));
        assert_eq!(comp.pose_covariance[0], 4.0);
        assert_eq!(comp.velocity_covariance[0], 0.25);
    }

    #[test]
    fn a_filter_reset_steps_the_reset_counter_once() {
        let origin = nav_at(0.0, 0.0).origin.unwrap();
        let mut feed = Feed {
            origin: Origin::Known(origin),
            clock_offset_us: Some(0),
            ..Feed::default()
        };
        let mut counters = Vec::new();
        // 1 m/s north at 10 Hz for 3 s. At 1.0 s the filter resets its heading (no position
        // moves); at 2.0 s its position, 10 m, seen as a jump too; at 2.5 s it is restarted
        // (its count back to 0): no step for that.
        for k in 0..30 {
            let t = k as f64 * 0.1;
            let mut nav = nav_at(t, t + if t >= 2.0 { 10.0 } else { 0.0 });
            nav.counters.resets = match t {
                _ if t >= 2.45 => 0,
                _ if t >= 1.95 => 2,
                _ if t >= 0.95 => 1,
                _ => 0,
            };
            let us = (t * 1e6) as u64 + 1;
            for m in feed.tick(&cfg(), 7, us, us, &nav, &mut Vec::new()) {
                if let MavMessage::ODOMETRY(o) = m {
                    counters.push((t, o.reset_counter));
                }
            }
        }
        assert_eq!(counters.len(), 30, "{counters:?}");
        let at = |t: f64| {
            counters
                .iter()
                .find(|(s, _)| (s - t).abs() < 1e-6)
                .unwrap()
                .1
        };
        assert_eq!(
            (at(0.9), at(1.0), at(1.9), at(2.0), at(2.9)),
            (0, 1, 1, 2, 2)
        );
    }

    /// The TIMESYNC request among `out`, answered by an autopilot whose clock reads
    /// `ap_clock_us` when it answers, 2 ms later.
    fn answer_timesync(feed: &mut Feed, out: &[MavMessage], ap_clock_us: i64, now_us: u64) -> bool {
        let Some(ts1) = out.iter().find_map(|m| match m {
            MavMessage::TIMESYNC(t) if t.tc1 == 0 => Some(t.ts1),
            _ => None,
        }) else {
            return false;
        };
        let reply = TIMESYNC_DATA {
            tc1: ap_clock_us * 1000,
            ts1,
            target_system: 0,
            target_component: 0,
        };
        feed.handle(&MavMessage::TIMESYNC(reply), now_us, &mut Vec::new());
        true
    }

    fn origin_msg(o: &GeoPoint) -> MavMessage {
        MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
            latitude: (o.lat_deg * 1e7).round() as i32,
            longitude: (o.lon_deg * 1e7).round() as i32,
            altitude: (o.alt_m * 1e3).round() as i32,
            time_usec: 0,
        })
    }

    #[test]
    fn the_clock_is_synced_again_every_10_s_and_follows_drift() {
        let origin = nav_at(0.0, 0.0).origin.unwrap();
        let mut feed = Feed {
            origin: Origin::Known(origin),
            ..Feed::default()
        };
        // The autopilot's clock 100 s ahead of ours and 0.5 % slow (a SITL behind real
        // time on a loaded machine, seen here: 1.4 s in 250 s).
        // At 30 s it stalls for 1.8 s, as a starved SITL does: followed, not a reboot.
        let ap = |us: u64| {
            100_000_000 + (us as f64 * 0.995) as i64 - if us > 30_000_000 { 1_800_000 } else { 0 }
        };
        let mut syncs = 0;
        for k in 0..6000 {
            let us = k * 10_000 + 1;
            let out = feed.tick(
                &cfg(),
                7,
                us,
                us,
                &nav_at(us as f64 * 1e-6, 0.0),
                &mut Vec::new(),
            );
            if answer_timesync(&mut feed, &out, ap(us + 1000), us + 2000) {
                syncs += 1;
            }
        }
        // At 0 s, then every 10 s: 6 in 60 s, the last at 50 s, when the clock was 0.25 s
        // behind ours.
        assert_eq!(syncs, 6);
        let off = feed.clock_offset_us.unwrap();
        assert!(
            (off - (100_000_000 - 250_000 - 1_800_000)).abs() < 2_000,
            "{off}"
        );
        assert_eq!(feed.reset_counter, 0, "drift and a stall are no reset");
        assert!(matches!(feed.origin, Origin::Known(_)));
    }

    #[test]
    #[allow(deprecated)] // SET_GPS_GLOBAL_ORIGIN: see set_origin
    fn an_autopilot_that_rebooted_gets_its_origin_back_and_a_reset() {
        let ours = nav_at(0.0, 0.0).origin.unwrap();
        // Its origin was another one (set by someone else before the unit came).
        let mut feed = Feed::default();
        let south = LocalFrame::new(ours).to_geo([-100.0, 0.0, 0.0]);
        feed.handle(&origin_msg(&south), 0, &mut Vec::new());
        // As the message carries it (1e-7°, mm).
        let Origin::Known(theirs) = feed.origin else {
            panic!()
        };
        let mut feed = Feed {
            origin: Origin::Known(theirs),
            clock_offset_us: Some(500_000_000),
            ..Feed::default()
        };
        let mut sent = Vec::new();
        let mut rebooted_at = None;
        for k in 0..2000 {
            let us = 5_000_000 + k * 10_000;
            let mut texts = Vec::new();
            let out = feed.tick(
                &cfg(),
                7,
                us,
                us,
                &nav_at(us as f64 * 1e-6, 0.0),
                &mut texts,
            );
            // It rebooted at 8 s: its clock restarted at 0.
            let ap_us = if us < 8_000_000 {
                us as i64 + 500_000_000
            } else {
                us as i64 - 8_000_000
            };
            answer_timesync(&mut feed, &out, ap_us, us + 1000);
            if rebooted_at.is_none() && matches!(feed.origin, Origin::Asking { .. }) {
                rebooted_at = Some(us);
            }
            sent.extend(out.into_iter().map(|m| (us, m)));
        }
        // Found at the exchange of 15 s, its clock reading 7 s where it read 505 s at 5 s;
        // the clock is the new one.
        assert_eq!(rebooted_at, Some(15_000_000));
        assert!((feed.clock_offset_us.unwrap() + 8_000_000).abs() < 2_000);
        // It had no origin (three requests unanswered): it gets back the one it had, not ours.
        let sets: Vec<_> = sent
            .iter()
            .filter_map(|(us, m)| match m {
                MavMessage::SET_GPS_GLOBAL_ORIGIN(o) => Some((*us, o.latitude)),
                _ => None,
            })
            .collect();
        assert_eq!(sets.len(), 1, "{sets:?}");
        assert_eq!(sets[0].1, (theirs.lat_deg * 1e7).round() as i32);
        feed.handle(&origin_msg(&theirs), 25_000_000, &mut Vec::new());
        assert_eq!(feed.origin, Origin::Known(theirs));
        assert_eq!(feed.reset_counter, 1);
        // No ODOMETRY from the exchange that found the reboot until the origin is seen again
        // (the loop's autopilot never answers the requests).
        assert!(!sent
            .iter()
            .any(|(us, m)| *us > 15_000_000 && matches!(m, MavMessage::ODOMETRY(_))));
    }

    #[test]
    #[allow(deprecated)] // SET_GPS_GLOBAL_ORIGIN: see set_origin
    fn a_link_restored_reads_the_origin_again_and_never_sets_it() {
        let ours = nav_at(0.0, 0.0).origin.unwrap();
        let mut feed = Feed {
            origin: Origin::Known(ours),
            clock_offset_us: Some(0),
            ..Feed::default()
        };
        feed.restart_handshake();
        assert_eq!(feed.reset_counter, 1);
        let mut sent = Vec::new();
        for k in 0..300 {
            let us = 20_000_000 + k * 10_000;
            let out = feed.tick(
                &cfg(),
                7,
                us,
                us,
                &nav_at(us as f64 * 1e-6, 0.0),
                &mut Vec::new(),
            );
            answer_timesync(&mut feed, &out, us as i64, us + 1000);
            // It still has its origin and answers the first request.
            if out.iter().any(|m| matches!(m, MavMessage::COMMAND_LONG(_))) {
                feed.handle(&origin_msg(&ours), us + 1000, &mut Vec::new());
            }
            sent.extend(out);
        }
        assert_eq!(count(&sent, 48), 0, "the origin is not set again");
        assert_eq!(count(&sent, COMMAND_LONG_DATA::ID), 1);
        let odo: Vec<_> = sent
            .iter()
            .filter_map(|m| match m {
                MavMessage::ODOMETRY(o) => Some(o.reset_counter),
                _ => None,
            })
            .collect();
        assert!(odo.len() > 20 && odo.iter().all(|&r| r == 1), "{odo:?}");
    }

    #[test]
    fn vision_position_delta_is_ardupilotmegas_own() {
        // CRC extra 106, as pymavlink's ardupilotmega gives it: the same message on the wire.
        assert_eq!(VISION_POSITION_DELTA_DATA::EXTRA_CRC, 106);
        assert_eq!(VISION_POSITION_DELTA_DATA::ID, 11011);
    }
}
