//! The navigation state as MAVLink messages: PURE mapping, no I/O.
//!
//! Units on the wire are MAVLink's: degrees × 1e7, millimetres, centimetres per second,
//! centidegrees; angles in ATTITUDE in radians with yaw in (−π, π].
//!
//! Where a message asks for a covariance or an accuracy, the Kalman filter's own
//! ([`Uncertainty`]) goes out; the complementary filter has none, and sends what each message
//! defines as unknown (a NaN first element of a covariance, a NaN sigma) or, where a message
//! has no such value, the heuristic it always sent.

use super::covariance::{row_major, unknown, upper_triangle};
use super::dialect::sans::*;
use crate::estimator::angles::{wrap_2pi, wrap_pi};
use crate::estimator::{FilterKind, NavState, Uncertainty};
use crate::measurement::{FixType, GpsFix, Sensor};
use mavlink_core::types::CharArray;
use nalgebra::{Matrix6, SMatrix};

/// What the mapping needs besides the state.
#[derive(Debug, Clone, Copy)]
pub struct Context<'a> {
    /// Milliseconds since the unit started (its own clock, not the measurements').
    pub time_boot_ms: u32,
    pub nav: &'a NavState,
    /// The last fix the GPS delivered, as received, with its age in seconds.
    pub last_gps: Option<(&'a GpsFix, f64)>,
    /// Frames received on the links and dropped, and sensor inputs' chunks dropped, since the
    /// start (SYS_STATUS `errors_comm`).
    pub received_dropped: u64,
}

/// The telemetry the unit streams, each at its own rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stream {
    Attitude,
    AttitudeQuaternion,
    GlobalPosition,
    LocalPosition,
    GlobalPositionCov,
    LocalPositionCov,
    Current,
    CurrentNamed,
    FilterStatus,
    EstimatorStatus,
    SysStatus,
    GpsRaw,
}

impl Stream {
    pub const ALL: [Stream; 12] = [
        Stream::Attitude,
        Stream::AttitudeQuaternion,
        Stream::GlobalPosition,
        Stream::LocalPosition,
        Stream::GlobalPositionCov,
        Stream::LocalPositionCov,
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
            Stream::GlobalPositionCov => 63,
            Stream::LocalPositionCov => 64,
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
            Stream::GlobalPosition
            | Stream::LocalPosition
            | Stream::GlobalPositionCov
            | Stream::LocalPositionCov => "SANS_SR_POS",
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

/// MAV_ESTIMATOR_TYPE of the filter that made a state: the complementary filter is, in
/// common.xml's words, "a naive estimator without any real covariance feedback"; the Kalman
/// filter is an "estimator integrating GPS and inertial sensing", with its covariance.
pub fn estimator_type(kind: FilterKind) -> MavEstimatorType {
    match kind {
        FilterKind::Complementary => MavEstimatorType::MAV_ESTIMATOR_TYPE_NAIVE,
        FilterKind::Kalman => MavEstimatorType::MAV_ESTIMATOR_TYPE_GPS_INS,
    }
}

/// The current counts as converged when both its 1σ are at most this, m/s (Kalman filter): an
/// error of 0.05 m/s is 180 m of dead-reckoning drift an hour under water.
pub const CURRENT_CONVERGED_SD_M_S: f64 = 0.05;

/// A fix is still arriving if the last one the GPS delivered is at most this old, s.
const GPS_ARRIVING_S: f64 = 3.0;

/// An innovation test ratio as ESTIMATOR_STATUS defines it, "the magnitude of the sensor
/// innovation divided by the innovation check threshold", from the filter's squared one
/// (ν² / (gate² · S)): its square root, so that 0.5 is half the gate as the message's "below
/// 0.5 under normal operation" means. 0 when not finite: QGroundControl's EKF indicator keeps
/// the running maximum of the ratios with `Math.max`, which a NaN would hold at NaN for good.
fn test_ratio(squared: f64) -> f32 {
    let r = squared.max(0.0).sqrt() as f32;
    if r.is_finite() {
        r
    } else {
        0.0
    }
}

/// Covariance of (north, east, down position, m; north, east, down ground velocity, m/s): the
/// filter's position block and its velocity block. The state carries the two blocks apart, so
/// the position–velocity cross-covariance is zero here.
fn position_velocity_ned(u: &Uncertainty) -> Matrix6<f64> {
    let mut c = Matrix6::zeros();
    c.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&u.pose.fixed_view::<3, 3>(0, 0));
    c.fixed_view_mut::<3, 3>(3, 3).copy_from(&u.vel_ned);
    c
}

/// GLOBAL_POSITION_INT_COV's covariance, 36 values row-major, of (lat, lon, alt, vx, vy, vz):
/// the message gives no unit for it, so positions are metres north and east (m², as ROS's
/// NavSatFix) and the altitude metres up, velocities m/s. Up is minus down: Σ' = J Σ Jᵀ with
/// J = diag(1, 1, −1, 1, 1, 1), which turns the sign of the altitude's cross-covariances. vz
/// keeps GLOBAL_POSITION_INT's sign (positive down).
fn global_position_covariance(u: &Uncertainty) -> [f32; 36] {
    let j = Matrix6::from_diagonal(&nalgebra::Vector6::new(1.0, 1.0, -1.0, 1.0, 1.0, 1.0));
    row_major(&(j * position_velocity_ned(u) * j.transpose()))
}

/// LOCAL_POSITION_NED_COV's covariance, the 45-value upper triangle of (x, y, z, vx, vy, vz,
/// ax, ay, az), all NED as the message is: position and velocity from the filter, the
/// acceleration rows NaN (no estimator here estimates the vehicle's acceleration; its values
/// go out NaN too). The first element is the north variance, so the whole is not "unknown".
fn local_position_covariance(u: &Uncertainty) -> [f32; 45] {
    let mut c = SMatrix::<f64, 9, 9>::from_element(f64::NAN);
    c.fixed_view_mut::<6, 6>(0, 0)
        .copy_from(&position_velocity_ned(u));
    upper_triangle(&c)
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
    match stream {
        Stream::Attitude => attitude(c),
        Stream::AttitudeQuaternion => attitude_quaternion(c),
        Stream::GlobalPosition => global_position(c),
        Stream::LocalPosition => local_position(c),
        Stream::GlobalPositionCov => global_position_cov(c),
        Stream::LocalPositionCov => local_position_cov(c),
        Stream::Current => current(c),
        Stream::CurrentNamed => current_named(c),
        Stream::FilterStatus => filter_status(c),
        Stream::EstimatorStatus => estimator_status(c),
        Stream::SysStatus => sys_status(c),
        Stream::GpsRaw => gps_raw(c),
    }
}

/// ATTITUDE: the Euler angles and body rates.
fn attitude(c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
    let t = c.time_boot_ms;
    let rates = n.rates_rad_s;
    vec![MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: t,
        roll: n.roll_rad as f32,
        pitch: n.pitch_rad as f32,
        yaw: wrap_pi(n.yaw_rad) as f32,
        rollspeed: rates.x as f32,
        pitchspeed: rates.y as f32,
        yawspeed: rates.z as f32,
    })]
}

/// ATTITUDE_QUATERNION: the same attitude as a quaternion.
fn attitude_quaternion(c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
    let t = c.time_boot_ms;
    let rates = n.rates_rad_s;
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

/// GLOBAL_POSITION_INT, once there is a position (none before the first fix).
fn global_position(c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
    let t = c.time_boot_ms;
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

/// LOCAL_POSITION_NED: the position from the origin, depth down.
fn local_position(c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
    let t = c.time_boot_ms;
    vec![MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: t,
        x: n.pos_ne_m.x as f32,
        y: n.pos_ne_m.y as f32,
        z: n.depth_m as f32,
        vx: n.vel_ne_m_s.x as f32,
        vy: n.vel_ne_m_s.y as f32,
        vz: 0.0,
    })]
}

/// GLOBAL_POSITION_INT_COV, once there is a position.
fn global_position_cov(c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
    let t = c.time_boot_ms;
    let Some(p) = n.position else {
        return Vec::new();
    };
    vec![MavMessage::GLOBAL_POSITION_INT_COV(
        GLOBAL_POSITION_INT_COV_DATA {
            time_usec: t as u64 * 1000,
            lat: (p.lat_deg * 1e7).round() as i32,
            lon: (p.lon_deg * 1e7).round() as i32,
            alt: (-n.depth_m * 1000.0).round() as i32,
            relative_alt: (-n.depth_m * 1000.0).round() as i32,
            vx: n.vel_ne_m_s.x as f32,
            vy: n.vel_ne_m_s.y as f32,
            vz: 0.0,
            covariance: n
                .uncertainty
                .as_ref()
                .map_or_else(unknown, global_position_covariance),
            estimator_type: estimator_type(n.estimator),
        },
    )]
}

/// LOCAL_POSITION_NED_COV.
fn local_position_cov(c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
    let t = c.time_boot_ms;
    vec![MavMessage::LOCAL_POSITION_NED_COV(
        LOCAL_POSITION_NED_COV_DATA {
            time_usec: t as u64 * 1000,
            x: n.pos_ne_m.x as f32,
            y: n.pos_ne_m.y as f32,
            z: n.depth_m as f32,
            vx: n.vel_ne_m_s.x as f32,
            vy: n.vel_ne_m_s.y as f32,
            vz: 0.0,
            ax: f32::NAN,
            ay: f32::NAN,
            az: f32::NAN,
            covariance: n
                .uncertainty
                .as_ref()
                .map_or_else(unknown, local_position_covariance),
            estimator_type: estimator_type(n.estimator),
        },
    )]
}

/// SANS_CURRENT: the water current estimate, its 1σ and convergence.
fn current(c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
    let t = c.time_boot_ms;
    let mut flags = SansCurrentFlags::empty();
    let (sigma_n, sigma_e, converged, quality) = match &n.uncertainty {
        // The Kalman filter's 1σ: converged at 0.05 m/s, the quality the share of that
        // figure in the larger σ (100 exactly when converged).
        Some(u) => {
            let sn = u.current_ne[(0, 0)].max(0.0).sqrt();
            let se = u.current_ne[(1, 1)].max(0.0).sqrt();
            let worst = sn.max(se);
            let q = if worst > 0.0 {
                (100.0 * (CURRENT_CONVERGED_SD_M_S / worst).min(1.0)).round() as u8
            } else {
                100
            };
            (sn as f32, se as f32, worst <= CURRENT_CONVERGED_SD_M_S, q)
        }
        // No covariance: two minutes of 1 Hz fixes, several time constants at the
        // default K4; the σ unknown.
        None => {
            let fixes = n.gps_fixes_used;
            (
                f32::NAN,
                f32::NAN,
                fixes >= 120,
                (fixes.min(120) * 100 / 120) as u8,
            )
        }
    };
    if converged {
        flags |= SansCurrentFlags::SANS_CURRENT_CONVERGED;
    }
    if !n.live[Sensor::Gps as usize] {
        flags |= SansCurrentFlags::SANS_CURRENT_HELD;
    }
    vec![MavMessage::SANS_CURRENT(SANS_CURRENT_DATA {
        time_boot_ms: t,
        current_n: n.current_ne_m_s.x as f32,
        current_e: n.current_ne_m_s.y as f32,
        current_n_sigma: sigma_n,
        current_e_sigma: sigma_e,
        quality,
        flags,
    })]
}

/// The current as two NAMED_VALUE_FLOATs (CUR_N, CUR_E) for ground stations without the dialect.
fn current_named(c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
    let t = c.time_boot_ms;
    vec![
        named("CUR_N", n.current_ne_m_s.x, t),
        named("CUR_E", n.current_ne_m_s.y, t),
    ]
}

/// SANS_FILTER_STATUS: biases, innovations, rejections and live sensors.
fn filter_status(c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
    let t = c.time_boot_ms;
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

/// ESTIMATOR_STATUS: solution flags, test ratios and accuracies.
fn estimator_status(c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
    let t = c.time_boot_ms;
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
    // The Kalman filter's test ratios; the complementary filter tests nothing and sends
    // 0 (the message has no "unknown", and a NaN would stick in QGroundControl's
    // running maximum).
    let ratios = n.uncertainty.as_ref().map_or([0.0; 4], |u| {
        [
            test_ratio(u.gps_ratio),
            test_ratio(u.depth_ratio),
            test_ratio(u.heading_ratio),
            test_ratio(u.speed_ratio),
        ]
    });
    let [gps, depth, heading, speed] = ratios;
    // A glitch: the last fix failed the gate and fixes are still arriving (a dive
    // after a rejected fix is not a glitch that lasts the dive).
    if gps > 1.0 && c.last_gps.is_some_and(|(_, age)| age <= GPS_ARRIVING_S) {
        flags |= EstimatorStatusFlags::ESTIMATOR_GPS_GLITCH;
    }
    vec![MavMessage::ESTIMATOR_STATUS(ESTIMATOR_STATUS_DATA {
        time_usec: t as u64 * 1000,
        // The water speed is the only velocity measured (the speed through the water,
        // the sideways one taken as zero), so it is both the velocity test and the
        // "true airspeed" one: an AUV's airspeed is its water speed.
        vel_ratio: speed,
        pos_horiz_ratio: gps,
        pos_vert_ratio: depth,
        mag_ratio: heading,
        hagl_ratio: 0.0,
        tas_ratio: speed,
        // The filter's 1σ, or the complementary filter's heuristic (2 m at a fix, 3 cm
        // more per second without one): NaN before the first fix, when there is no
        // horizontal position to be accurate about. QGroundControl shows a NaN as
        // "--.--" (Fact::_variantToString) and computes nothing from it.
        pos_horiz_accuracy: n.horizontal_sd_m() as f32,
        pos_vert_accuracy: n
            .uncertainty
            .as_ref()
            .map_or(0.1, |u| u.vertical_sd_m() as f32),
        flags,
    })]
}

/// SYS_STATUS: sensors present and healthy, error counts.
fn sys_status(c: &Context) -> Vec<MavMessage> {
    let n = c.nav;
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
        // MAVLink's "dropped packets on all links": frames we could not use.
        errors_comm: c.received_dropped.min(u16::MAX as u64) as u16,
        ..Default::default()
    })]
}

/// GPS_RAW_INT: the last fix as received (none before one).
fn gps_raw(c: &Context) -> Vec<MavMessage> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::geo::{GeoPoint, LocalFrame};
    use crate::estimator::{ComplementaryFilter, Estimator};
    use nalgebra::{Matrix2, Matrix3, Vector3, Vector6};

    /// A state 10 s after a fix, 100 m north of its origin, 2 m deep, going 1 m/s north.
    fn nav() -> NavState {
        let mut s = ComplementaryFilter::new(Default::default()).state();
        let origin = GeoPoint::new(36.6, -121.9, 0.0);
        s.t_s = 20.0;
        s.aligned = true;
        s.origin = Some(origin);
        s.position = Some(LocalFrame::new(origin).to_geo([100.0, 0.0, 2.0]));
        s.pos_ne_m = nalgebra::Vector2::new(100.0, 0.0);
        s.depth_m = 2.0;
        s.vel_ne_m_s = nalgebra::Vector2::new(1.0, 0.0);
        s.last_gps_t_s = Some(10.0);
        s.gps_fixes_used = 60;
        s
    }

    /// The Kalman filter's: 3 m north, 2 m east (1σ), 1 m² between them; 0.2 m in depth,
    /// 0.3 m² between north and down; velocity 0.1, 0.2, 0.05 m/s.
    fn kalman() -> NavState {
        let mut pose = Matrix6::from_diagonal(&Vector6::new(9.0, 4.0, 0.04, 1e-4, 1e-4, 1e-3));
        pose[(0, 1)] = 1.0;
        pose[(1, 0)] = 1.0;
        pose[(0, 2)] = 0.3;
        pose[(2, 0)] = 0.3;
        let mut s = nav();
        s.estimator = FilterKind::Kalman;
        s.uncertainty = Some(Uncertainty {
            pose,
            vel_ned: Matrix3::from_diagonal(&Vector3::new(0.01, 0.04, 0.0025)),
            current_ne: Matrix2::from_diagonal(&nalgebra::Vector2::new(0.04 * 0.04, 0.1 * 0.1)),
            gyro_bias: Matrix3::zeros(),
            gps_ratio: 0.25,
            heading_ratio: 0.09,
            speed_ratio: 0.16,
            depth_ratio: 0.01,
        });
        s
    }

    fn one(stream: Stream, nav: &NavState, last_gps: Option<(&GpsFix, f64)>) -> MavMessage {
        let c = Context {
            time_boot_ms: 5000,
            nav,
            last_gps,
            received_dropped: 0,
        };
        let mut m = messages(stream, &c);
        assert_eq!(m.len(), 1, "{stream:?}");
        m.remove(0)
    }

    fn assert_close(got: &[f32], want: &[f64]) {
        assert_eq!(got.len(), want.len());
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let ok = if w.is_nan() {
                g.is_nan()
            } else {
                (*g as f64 - w).abs() <= 1e-6 * w.abs().max(1e-3)
            };
            assert!(ok, "[{i}] = {g}, want {w}\n{got:?}");
        }
    }

    #[test]
    fn global_position_int_cov_carries_the_kalman_covariance_with_altitude_up() {
        let MavMessage::GLOBAL_POSITION_INT_COV(g) =
            one(Stream::GlobalPositionCov, &kalman(), None)
        else {
            panic!()
        };
        assert_eq!(
            g.estimator_type,
            MavEstimatorType::MAV_ESTIMATOR_TYPE_GPS_INS
        );
        assert_eq!(
            (g.alt, g.relative_alt, g.time_usec),
            (-2000, -2000, 5_000_000)
        );
        assert!((g.vx - 1.0).abs() < 1e-6 && g.vy == 0.0 && g.vz == 0.0);
        // Rows lat (north), lon (east), alt (up), vx, vy, vz: north–up is minus north–down.
        #[rustfmt::skip]
        let want = [
            9.0, 1.0, -0.3, 0.0, 0.0, 0.0,
            1.0, 4.0, 0.0, 0.0, 0.0, 0.0,
            -0.3, 0.0, 0.04, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.01, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.04, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0025,
        ];
        assert_close(&g.covariance, &want);
        // The complementary filter: unknown, as the message defines it.
        let MavMessage::GLOBAL_POSITION_INT_COV(g) = one(Stream::GlobalPositionCov, &nav(), None)
        else {
            panic!()
        };
        assert_eq!(g.estimator_type, MavEstimatorType::MAV_ESTIMATOR_TYPE_NAIVE);
        assert!(g.covariance[0].is_nan() && g.covariance[1..].iter().all(|v| *v == 0.0));
        // No position, no message (as GLOBAL_POSITION_INT).
        let mut none = kalman();
        none.position = None;
        let c = Context {
            time_boot_ms: 0,
            nav: &none,
            last_gps: None,
            received_dropped: 0,
        };
        assert!(messages(Stream::GlobalPositionCov, &c).is_empty());
    }

    #[test]
    fn local_position_ned_cov_is_the_upper_triangle_with_the_acceleration_unknown() {
        let MavMessage::LOCAL_POSITION_NED_COV(l) = one(Stream::LocalPositionCov, &kalman(), None)
        else {
            panic!()
        };
        assert_eq!(
            l.estimator_type,
            MavEstimatorType::MAV_ESTIMATOR_TYPE_GPS_INS
        );
        assert_eq!((l.x, l.y, l.z, l.vx), (100.0, 0.0, 2.0, 1.0));
        assert!(l.ax.is_nan() && l.ay.is_nan() && l.az.is_nan());
        let n = f64::NAN;
        #[rustfmt::skip]
        let want = [
            9.0, 1.0, 0.3, 0.0, 0.0, 0.0, n, n, n, // x: row 0 from index 0
            4.0, 0.0, 0.0, 0.0, 0.0, n, n, n,      // y: from 9
            0.04, 0.0, 0.0, 0.0, n, n, n,          // z: from 17
            0.01, 0.0, 0.0, n, n, n,               // vx: from 24
            0.04, 0.0, n, n, n,                    // vy: from 30
            0.0025, n, n, n,                       // vz: from 35
            n, n, n,                               // ax: from 39
            n, n,                                  // ay: from 42
            n,                                     // az: 44
        ];
        assert_close(&l.covariance, &want);
        let MavMessage::LOCAL_POSITION_NED_COV(l) = one(Stream::LocalPositionCov, &nav(), None)
        else {
            panic!()
        };
        assert_eq!(l.estimator_type, MavEstimatorType::MAV_ESTIMATOR_TYPE_NAIVE);
        assert!(l.covariance[0].is_nan() && l.covariance[1..].iter().all(|v| *v == 0.0));
    }

    #[test]
    fn estimator_status_has_the_kalman_ratios_and_accuracies_and_never_a_nan_ratio() {
        let fix = GpsFix {
            lat_deg: 36.6,
            lon_deg: -121.9,
            alt_m: 0.0,
            fix: FixType::Dgps,
            hdop: Some(1.0),
            satellites: Some(8),
            cog_rad: None,
            sog_m_s: None,
            utc_unix_s: None,
        };
        let MavMessage::ESTIMATOR_STATUS(e) =
            one(Stream::EstimatorStatus, &kalman(), Some((&fix, 1.0)))
        else {
            panic!()
        };
        // √ of the filter's squared ratios: 0.25 → 0.5 of the gate, and so on.
        assert_close(
            &[
                e.pos_horiz_ratio,
                e.mag_ratio,
                e.vel_ratio,
                e.tas_ratio,
                e.pos_vert_ratio,
                e.hagl_ratio,
            ],
            &[0.5, 0.3, 0.4, 0.4, 0.1, 0.0],
        );
        // The semi-major axis of [[9, 1], [1, 4]]: √(6.5 + √(6.25 + 1)) = 3.0319 m; depth 0.2 m.
        assert!((e.pos_horiz_accuracy - 3.0319).abs() < 1e-4, "{e:?}");
        assert!((e.pos_vert_accuracy - 0.2).abs() < 1e-6);
        assert!(!e.flags.contains(EstimatorStatusFlags::ESTIMATOR_GPS_GLITCH));

        // A fix 2σ·gate away (squared ratio 4): a glitch while fixes arrive, none in a dive.
        let mut glitch = kalman();
        glitch.uncertainty.as_mut().unwrap().gps_ratio = 4.0;
        let flags = |age: f64| match one(Stream::EstimatorStatus, &glitch, Some((&fix, age))) {
            MavMessage::ESTIMATOR_STATUS(e) => (e.pos_horiz_ratio, e.flags),
            _ => panic!(),
        };
        let (ratio, arriving) = flags(1.0);
        assert_eq!(ratio, 2.0);
        assert!(arriving.contains(EstimatorStatusFlags::ESTIMATOR_GPS_GLITCH));
        assert!(!flags(10.0)
            .1
            .contains(EstimatorStatusFlags::ESTIMATOR_GPS_GLITCH));

        // The complementary filter: no ratios (0, not NaN), its heuristic 2 m + 3 cm/s · 10 s.
        let MavMessage::ESTIMATOR_STATUS(e) =
            one(Stream::EstimatorStatus, &nav(), Some((&fix, 1.0)))
        else {
            panic!()
        };
        assert_eq!(
            [
                e.vel_ratio,
                e.pos_horiz_ratio,
                e.pos_vert_ratio,
                e.mag_ratio,
                e.tas_ratio
            ],
            [0.0; 5]
        );
        assert!((e.pos_horiz_accuracy - 2.3).abs() < 1e-6 && e.pos_vert_accuracy == 0.1);
        // A NaN ratio from a filter never goes out as one.
        assert_eq!(test_ratio(f64::NAN), 0.0);
        assert_eq!(test_ratio(f64::INFINITY), 0.0);
    }

    #[test]
    fn sans_current_sigma_convergence_and_quality_from_the_kalman_covariance() {
        let current = |nav: &NavState| match one(Stream::Current, nav, None) {
            MavMessage::SANS_CURRENT(c) => c,
            _ => panic!(),
        };
        // 0.04 and 0.1 m/s: not converged, quality 0.05 / 0.1 = 50 %.
        let c = current(&kalman());
        assert!((c.current_n_sigma - 0.04).abs() < 1e-6 && (c.current_e_sigma - 0.1).abs() < 1e-6);
        assert_eq!(c.quality, 50);
        assert!(!c.flags.contains(SansCurrentFlags::SANS_CURRENT_CONVERGED));
        // 0.03 and 0.05 m/s: converged, quality 100.
        let mut k = kalman();
        k.uncertainty.as_mut().unwrap().current_ne =
            Matrix2::from_diagonal(&nalgebra::Vector2::new(0.03 * 0.03, 0.05 * 0.05));
        let c = current(&k);
        assert_eq!(c.quality, 100);
        assert!(c.flags.contains(SansCurrentFlags::SANS_CURRENT_CONVERGED));
        // The complementary filter: σ unknown, 60 of 120 fixes.
        let c = current(&nav());
        assert!(c.current_n_sigma.is_nan() && c.current_e_sigma.is_nan());
        assert_eq!(c.quality, 50);
        assert!(!c.flags.contains(SansCurrentFlags::SANS_CURRENT_CONVERGED));
    }
}
