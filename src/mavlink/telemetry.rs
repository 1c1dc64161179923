//! The navigation state as MAVLink messages: PURE mapping, no I/O.
//!
//! Units on the wire are MAVLink's: degrees × 1e7, millimetres, centimetres per second,
//! centidegrees; angles in ATTITUDE in radians with yaw in (−π, π].

use super::dialect::sans::*;
use crate::estimator::angles::{wrap_2pi, wrap_pi};
use crate::estimator::NavState;
use crate::measurement::{FixType, GpsFix, Sensor};
use mavlink_core::types::CharArray;

/// What the mapping needs besides the state.
#[derive(Debug, Clone, Copy)]
pub struct Context<'a> {
    /// Milliseconds since the unit started (its own clock, not the measurements').
    pub time_boot_ms: u32,
    pub nav: &'a NavState,
    /// The last fix the GPS delivered, as received, with its age in seconds.
    pub last_gps: Option<(&'a GpsFix, f64)>,
}

/// The telemetry the unit streams, each at its own rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stream {
    Attitude,
    AttitudeQuaternion,
    GlobalPosition,
    LocalPosition,
    Current,
    CurrentNamed,
    FilterStatus,
    EstimatorStatus,
    SysStatus,
    GpsRaw,
}

impl Stream {
    pub const ALL: [Stream; 10] = [
        Stream::Attitude,
        Stream::AttitudeQuaternion,
        Stream::GlobalPosition,
        Stream::LocalPosition,
        Stream::Current,
        Stream::CurrentNamed,
        Stream::FilterStatus,
        Stream::EstimatorStatus,
        Stream::SysStatus,
        Stream::GpsRaw,
    ];

    /// The MAVLink message id of the stream (NAMED_VALUE_FLOAT for the current's mirrors).
    pub fn message_id(self) -> u32 {
        match self {
            Stream::Attitude => 30,
            Stream::AttitudeQuaternion => 31,
            Stream::GlobalPosition => 33,
            Stream::LocalPosition => 32,
            Stream::Current => 45000,
            Stream::CurrentNamed => 251,
            Stream::FilterStatus => 45001,
            Stream::EstimatorStatus => 230,
            Stream::SysStatus => 1,
            Stream::GpsRaw => 24,
        }
    }

    /// The parameter that sets the stream's rate (Hz).
    pub fn rate_param(self) -> &'static str {
        match self {
            Stream::Attitude | Stream::AttitudeQuaternion => "SANS_SR_ATT",
            Stream::GlobalPosition | Stream::LocalPosition => "SANS_SR_POS",
            Stream::Current | Stream::CurrentNamed => "SANS_SR_CUR",
            Stream::FilterStatus | Stream::EstimatorStatus | Stream::SysStatus => "SANS_SR_STAT",
            Stream::GpsRaw => "SANS_SR_GPS",
        }
    }

    pub fn from_message_id(id: u32) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| s.message_id() == id)
    }
}

fn named(name: &str, value: f64, t: u32) -> MavMessage {
    MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
        time_boot_ms: t,
        value: value as f32,
        name: CharArray::from(name),
    })
}

/// A fix's quality as MAVLink's GPS_FIX_TYPE.
pub fn gps_fix_type(f: FixType) -> GpsFixType {
    match f {
        FixType::NoFix => GpsFixType::GPS_FIX_TYPE_NO_FIX,
        FixType::Fix2d => GpsFixType::GPS_FIX_TYPE_2D_FIX,
        FixType::Fix3d => GpsFixType::GPS_FIX_TYPE_3D_FIX,
        FixType::Dgps => GpsFixType::GPS_FIX_TYPE_DGPS,
        FixType::RtkFloat => GpsFixType::GPS_FIX_TYPE_RTK_FLOAT,
        FixType::RtkFixed => GpsFixType::GPS_FIX_TYPE_RTK_FIXED,
    }
}

/// The messages of one stream (one, or two for the named-value mirrors).
pub fn messages(stream: Stream, c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
    let t = c.time_boot_ms;
    let rates = n.rates_rad_s;
    match stream {
        Stream::Attitude => vec![MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: t,
            roll: n.roll_rad as f32,
            pitch: n.pitch_rad as f32,
            yaw: wrap_pi(n.yaw_rad) as f32,
            rollspeed: rates.x as f32,
            pitchspeed: rates.y as f32,
            yawspeed: rates.z as f32,
        })],
        Stream::AttitudeQuaternion => {
            let q = nalgebra::UnitQuaternion::from_euler_angles(n.roll_rad, n.pitch_rad, n.yaw_rad);
            vec![MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: t,
                q1: q.w as f32,
                q2: q.i as f32,
                q3: q.j as f32,
                q4: q.k as f32,
                rollspeed: rates.x as f32,
                pitchspeed: rates.y as f32,
                yawspeed: rates.z as f32,
                ..Default::default()
            })]
        }
        Stream::GlobalPosition => {
            let Some(p) = n.position else {
                return Vec::new();
            };
            vec![MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: t,
                lat: (p.lat_deg * 1e7).round() as i32,
                lon: (p.lon_deg * 1e7).round() as i32,
                alt: (-n.depth_m * 1000.0).round() as i32,
                relative_alt: (-n.depth_m * 1000.0).round() as i32,
                vx: (n.vel_ne_m_s.x * 100.0).round().clamp(-32767.0, 32767.0) as i16,
                vy: (n.vel_ne_m_s.y * 100.0).round().clamp(-32767.0, 32767.0) as i16,
                vz: 0,
                hdg: ((wrap_2pi(n.yaw_rad).to_degrees() * 100.0).round() as u16) % 36000,
            })]
        }
        Stream::LocalPosition => vec![MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: t,
            x: n.pos_ne_m.x as f32,
            y: n.pos_ne_m.y as f32,
            z: n.depth_m as f32,
            vx: n.vel_ne_m_s.x as f32,
            vy: n.vel_ne_m_s.y as f32,
            vz: 0.0,
        })],
        Stream::Current => {
            let fixes = n.gps_fixes_used;
            let mut flags = SansCurrentFlags::empty();
            // Two minutes of 1 Hz fixes: several time constants at the default K4.
            if fixes >= 120 {
                flags |= SansCurrentFlags::SANS_CURRENT_CONVERGED;
            }
            if !n.live[Sensor::Gps as usize] {
                flags |= SansCurrentFlags::SANS_CURRENT_HELD;
            }
            vec![MavMessage::SANS_CURRENT(SANS_CURRENT_DATA {
                time_boot_ms: t,
                current_n: n.current_ne_m_s.x as f32,
                current_e: n.current_ne_m_s.y as f32,
                current_n_sigma: f32::NAN,
                current_e_sigma: f32::NAN,
                quality: (fixes.min(120) * 100 / 120) as u8,
                flags,
            })]
        }
        Stream::CurrentNamed => vec![
            named("CUR_N", n.current_ne_m_s.x, t),
            named("CUR_E", n.current_ne_m_s.y, t),
        ],
        Stream::FilterStatus => {
            let mut live = SansSensorFlags::empty();
            for (s, f) in [
                (Sensor::Imu, SansSensorFlags::SANS_SENSOR_IMU),
                (Sensor::Compass, SansSensorFlags::SANS_SENSOR_COMPASS),
                (Sensor::WaterSpeed, SansSensorFlags::SANS_SENSOR_WATER_SPEED),
                (Sensor::Depth, SansSensorFlags::SANS_SENSOR_DEPTH),
                (Sensor::Gps, SansSensorFlags::SANS_SENSOR_GPS),
            ] {
                if n.live[s as usize] {
                    live |= f;
                }
            }
            let rej = |s: Sensor| n.counters.of(s).rejected.min(u32::MAX as u64) as u32;
            vec![MavMessage::SANS_FILTER_STATUS(SANS_FILTER_STATUS_DATA {
                time_boot_ms: t,
                gyro_bias_x: n.gyro_bias_rad_s.x as f32,
                gyro_bias_y: n.gyro_bias_rad_s.y as f32,
                gyro_bias_z: n.gyro_bias_rad_s.z as f32,
                compass_innovation: n.compass_innovation_rad as f32,
                water_speed_innovation: n.water_speed_innovation_m_s as f32,
                gps_innovation_n: n.gps_innovation_ne_m.x as f32,
                gps_innovation_e: n.gps_innovation_ne_m.y as f32,
                time_since_gps: n.last_gps_t_s.map_or(f32::NAN, |g| (n.t_s - g) as f32),
                rejected_imu: rej(Sensor::Imu),
                rejected_compass: rej(Sensor::Compass),
                rejected_water_speed: rej(Sensor::WaterSpeed),
                rejected_depth: rej(Sensor::Depth),
                rejected_gps: rej(Sensor::Gps),
                sensors_live: live,
                estimator: n.estimator as u8,
                aligned: u8::from(n.aligned),
            })]
        }
        Stream::EstimatorStatus => {
            let mut flags = EstimatorStatusFlags::empty();
            if n.aligned {
                flags |= EstimatorStatusFlags::ESTIMATOR_ATTITUDE
                    | EstimatorStatusFlags::ESTIMATOR_VELOCITY_HORIZ
                    | EstimatorStatusFlags::ESTIMATOR_POS_HORIZ_REL
                    | EstimatorStatusFlags::ESTIMATOR_POS_VERT_ABS;
                if n.origin.is_some() {
                    flags |= EstimatorStatusFlags::ESTIMATOR_POS_HORIZ_ABS;
                }
            }
            vec![MavMessage::ESTIMATOR_STATUS(ESTIMATOR_STATUS_DATA {
                time_usec: t as u64 * 1000,
                pos_horiz_accuracy: n.horizontal_sd_m() as f32,
                pos_vert_accuracy: 0.1,
                flags,
                ..Default::default()
            })]
        }
        Stream::SysStatus => {
            let s = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL;
            let bits = [
                (Sensor::Imu, s),
                (
                    Sensor::Compass,
                    MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG,
                ),
                // No bit for a water-speed sensor: the nearest is the airspeed sensor's.
                (
                    Sensor::WaterSpeed,
                    MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE,
                ),
                (
                    Sensor::Depth,
                    MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
                ),
                (Sensor::Gps, MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS),
            ];
            let mut present = MavSysStatusSensor::MAV_SYS_STATUS_AHRS;
            let mut health = MavSysStatusSensor::empty();
            for (sensor, bit) in bits {
                present |= bit;
                if n.live[sensor as usize] {
                    health |= bit;
                }
            }
            if n.aligned {
                health |= MavSysStatusSensor::MAV_SYS_STATUS_AHRS;
            }
            // No fence here, and none breached: MAVProxy announces "fence breach" for any
            // SYS_STATUS whose fence health bit is clear, present or not (as ArduPilot sets it).
            health |= MavSysStatusSensor::MAV_SYS_STATUS_GEOFENCE;
            vec![MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                onboard_control_sensors_present: present,
                onboard_control_sensors_enabled: present,
                onboard_control_sensors_health: health,
                voltage_battery: u16::MAX,
                current_battery: -1,
                battery_remaining: -1,
                errors_count1: n.counters.total_rejected().min(u16::MAX as u64) as u16,
                ..Default::default()
            })]
        }
        Stream::GpsRaw => {
            let Some((fix, _age)) = c.last_gps else {
                return Vec::new();
            };
            let fix_type = gps_fix_type(fix.fix);
            vec![MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                time_usec: fix.utc_unix_s.map_or(0, |u| (u * 1e6) as u64),
                lat: (fix.lat_deg * 1e7).round() as i32,
                lon: (fix.lon_deg * 1e7).round() as i32,
                alt: (fix.alt_m * 1000.0).round() as i32,
                eph: fix
                    .hdop
                    .map_or(u16::MAX, |h| (h * 100.0).round().clamp(0.0, 65534.0) as u16),
                epv: u16::MAX,
                vel: fix
                    .sog_m_s
                    .map_or(u16::MAX, |v| (v * 100.0).round().clamp(0.0, 65534.0) as u16),
                cog: fix.cog_rad.map_or(u16::MAX, |c| {
                    ((wrap_2pi(c).to_degrees() * 100.0).round() as u16) % 36000
                }),
                fix_type,
                satellites_visible: fix.satellites.unwrap_or(u8::MAX),
                ..Default::default()
            })]
        }
    }
}
