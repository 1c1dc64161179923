//! Sensor messages from an autopilot or an IMU board over MAVLink: the stateless decoder
//! ([`decode`]: a message in, readings out), then what a MAVLink input makes of its frames
//! (`frames`: one IMU message chosen, the declared pressure instance, mounted). PURE.
//!
//! Units and fields are those of the pinned `dialect/common.xml`; readings come out in SI
//! units, angles in radians, vectors in the sender's sensor axes (an autopilot's body FRD:
//! x forward, y right, z down). The accelerometer fields are specific force, as MAVLink and
//! both ArduPilot and PX4 send them: level and at rest they read (0, 0, −9.81) m/s², SANS's
//! own convention.
//!
//! | Message                            | Readings                                          |
//! |------------------------------------|---------------------------------------------------|
//! | HIGHRES_IMU                        | IMU, magnetometer, pressure, each only when `fields_updated` says all its fields are new |
//! | SCALED_IMU, SCALED_IMU2, SCALED_IMU3 | IMU (mG, mrad/s), magnetometer (mgauss)         |
//! | RAW_IMU                            | IMU, magnetometer: counts × [`RawImuScaling`]     |
//! | SCALED_PRESSURE, 2, 3              | pressure (hPa), temperature (cdegC), instance 0, 1, 2 |
//! | GPS_RAW_INT                        | GPS fix                                           |
//! | AIRSPEED                           | speed through the water (a log's, m/s), unless flagged unhealthy |
//!
//! Every other message gives nothing. A reading with a value that is not finite (a NaN in a
//! float field) is left out; nothing else here judges plausibility (the estimator does).
//! Which IMU to use when an autopilot sends several (SCALED_IMU, SCALED_IMU2, ...) is the
//! caller's choice, by message: readings do not say which message they came from.

use super::decoder::{InputStats, Tuning, Worth};
use super::mounting::Mounting;
use crate::mavlink::dialect::sans::{
    AirspeedSensorFlags, GpsFixType, HighresImuUpdatedFlags, MavMessage, AIRSPEED_DATA,
    GPS_RAW_INT_DATA, HIGHRES_IMU_DATA,
};
use crate::mavlink::frame::Framer;
use crate::measurement::{FixType, GpsFix, Measurement, Sample};

/// Standard gravity, m/s², the g of MAVLink's mG (and ArduPilot's GRAVITY_MSS).
pub const G0_M_S2: f64 = 9.80665;

/// 2000-01-01T00:00:00Z, µs since 1970: a GPS_RAW_INT `time_usec` before it is time since
/// boot (MAVLink lets the sender choose; a boot time would have to run 30 years to reach it).
const UNIX_2000_US: u64 = 946_684_800_000_000;

/// The scale of RAW_IMU's counts, which MAVLink leaves to the sender (from the configuration).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawImuScaling {
    /// Angular rate per count, rad/s.
    pub gyro_rad_s_per_count: f64,
    /// Specific force per count, m/s².
    pub accel_m_s2_per_count: f64,
    /// Magnetic field per count, gauss.
    pub mag_gauss_per_count: f64,
}

impl Default for RawImuScaling {
    /// An MPU6000-class IMU at its widest ranges: ±2000 °/s and ±16 g over the ±32768 counts
    /// of its 16-bit registers, and an HMC5883L-class magnetometer at its default gain of
    /// 1090 counts per gauss.
    fn default() -> Self {
        Self {
            gyro_rad_s_per_count: 2000.0_f64.to_radians() / 32768.0,
            accel_m_s2_per_count: 16.0 * G0_M_S2 / 32768.0,
            mag_gauss_per_count: 1.0 / 1090.0,
        }
    }
}

impl RawImuScaling {
    /// ArduPilot's RAW_IMU, which is not raw: it carries the same scaled values as
    /// SCALED_IMU (mG, mrad/s, mgauss; GCS_Common.cpp's send_raw_imu).
    pub const ARDUPILOT: Self = Self {
        gyro_rad_s_per_count: 1e-3,
        accel_m_s2_per_count: 1e-3 * G0_M_S2,
        mag_gauss_per_count: 1e-3,
    };
}

/// What one message said.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MavReading {
    /// Angular rate, rad/s, and specific force, m/s², in the sender's sensor axes (an
    /// autopilot's body FRD).
    Imu {
        gyro_rad_s: [f64; 3],
        accel_m_s2: [f64; 3],
    },
    /// Magnetic field, gauss, in the sender's sensor axes.
    Mag { field_gauss: [f64; 3] },
    /// Absolute pressure, Pa, and the sensor's temperature, °C, when sent. `instance`: 0 for
    /// SCALED_PRESSURE and HIGHRES_IMU (the autopilot's primary barometer), 1 for
    /// SCALED_PRESSURE2, 2 for SCALED_PRESSURE3.
    Pressure {
        abs_pa: f64,
        temperature_c: Option<f64>,
        instance: u8,
    },
    /// A GPS fix (GPS_RAW_INT), as [`crate::measurement::GpsFix`]: degrees, metres above
    /// mean sea level, course rad clockwise from true north, speed m/s, UTC s since 1970.
    /// A fix the receiver marks as no fix is returned too, with `fix: NoFix`.
    Gps(GpsFix),
    /// Speed through the fluid the vehicle moves in, m/s, from AIRSPEED: MAVLink has no
    /// water-speed message, and a log (paddle wheel, impeller) on a MAVLink network measures
    /// for a submarine what an airspeed sensor measures for an aircraft.
    WaterSpeed { speed_m_s: f64 },
}

/// Decodes one message; RAW_IMU's counts are scaled with `scaling`.
pub fn decode(msg: &MavMessage, scaling: &RawImuScaling) -> Vec<MavReading> {
    let mut out = Vec::new();
    match msg {
        MavMessage::HIGHRES_IMU(m) => highres_imu(m, &mut out),
        MavMessage::SCALED_IMU(m) => scaled_imu(
            [m.xgyro, m.ygyro, m.zgyro],
            [m.xacc, m.yacc, m.zacc],
            [m.xmag, m.ymag, m.zmag],
            &mut out,
        ),
        MavMessage::SCALED_IMU2(m) => scaled_imu(
            [m.xgyro, m.ygyro, m.zgyro],
            [m.xacc, m.yacc, m.zacc],
            [m.xmag, m.ymag, m.zmag],
            &mut out,
        ),
        MavMessage::SCALED_IMU3(m) => scaled_imu(
            [m.xgyro, m.ygyro, m.zgyro],
            [m.xacc, m.yacc, m.zacc],
            [m.xmag, m.ymag, m.zmag],
            &mut out,
        ),
        MavMessage::RAW_IMU(m) => {
            let s = scaling;
            counts_imu(
                [m.xgyro, m.ygyro, m.zgyro],
                [m.xacc, m.yacc, m.zacc],
                [m.xmag, m.ymag, m.zmag],
                (
                    s.gyro_rad_s_per_count,
                    s.accel_m_s2_per_count,
                    s.mag_gauss_per_count,
                ),
                &mut out,
            )
        }
        MavMessage::SCALED_PRESSURE(m) => pressure(m.press_abs, m.temperature, 0, &mut out),
        MavMessage::SCALED_PRESSURE2(m) => pressure(m.press_abs, m.temperature, 1, &mut out),
        MavMessage::SCALED_PRESSURE3(m) => pressure(m.press_abs, m.temperature, 2, &mut out),
        MavMessage::GPS_RAW_INT(m) => out.push(gps(m)),
        MavMessage::AIRSPEED(m) => water_speed(m, &mut out),
        _ => {}
    }
    out
}

/// Depth below the surface, m, positive down, of an absolute pressure: hydrostatic, with
/// g = 9.80665 m/s², `surface_pa` the pressure at the surface (the atmosphere) and the water's
/// density (about 1025 kg/m³ for sea water, 1000 for fresh). Above the surface it is negative.
pub fn depth_from_pressure_m(abs_pa: f64, surface_pa: f64, water_density_kg_m3: f64) -> f64 {
    (abs_pa - surface_pa) / (water_density_kg_m3 * G0_M_S2)
}

fn all_finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn highres_imu(m: &HIGHRES_IMU_DATA, out: &mut Vec<MavReading>) {
    type F = HighresImuUpdatedFlags;
    let updated = m.fields_updated;
    // An IMU sample needs both the rates and the specific force of the same instant.
    let imu = F::HIGHRES_IMU_UPDATED_XACC
        | F::HIGHRES_IMU_UPDATED_YACC
        | F::HIGHRES_IMU_UPDATED_ZACC
        | F::HIGHRES_IMU_UPDATED_XGYRO
        | F::HIGHRES_IMU_UPDATED_YGYRO
        | F::HIGHRES_IMU_UPDATED_ZGYRO;
    let mag =
        F::HIGHRES_IMU_UPDATED_XMAG | F::HIGHRES_IMU_UPDATED_YMAG | F::HIGHRES_IMU_UPDATED_ZMAG;
    if updated.contains(imu) {
        let gyro = [m.xgyro as f64, m.ygyro as f64, m.zgyro as f64];
        let accel = [m.xacc as f64, m.yacc as f64, m.zacc as f64];
        if all_finite(&gyro) && all_finite(&accel) {
            out.push(MavReading::Imu {
                gyro_rad_s: gyro,
                accel_m_s2: accel,
            });
        }
    }
    if updated.contains(mag) {
        let field = [m.xmag as f64, m.ymag as f64, m.zmag as f64];
        if all_finite(&field) {
            out.push(MavReading::Mag { field_gauss: field });
        }
    }
    if updated.contains(F::HIGHRES_IMU_UPDATED_ABS_PRESSURE) {
        let abs_pa = m.abs_pressure as f64 * 100.0;
        // The temperature field is the barometer's when it comes with the pressure (ArduPilot
        // and PX4 both fill it from the barometer).
        let temperature_c = Some(m.temperature as f64)
            .filter(|t| t.is_finite() && updated.contains(F::HIGHRES_IMU_UPDATED_TEMPERATURE));
        if abs_pa.is_finite() {
            out.push(MavReading::Pressure {
                abs_pa,
                temperature_c,
                instance: 0,
            });
        }
    }
}

fn scaled_imu(gyro: [i16; 3], accel: [i16; 3], mag: [i16; 3], out: &mut Vec<MavReading>) {
    counts_imu(gyro, accel, mag, (1e-3, 1e-3 * G0_M_S2, 1e-3), out)
}

/// An IMU and magnetometer of integer fields, scaled by (rad/s, m/s², gauss) per count.
///
/// ArduPilot sends SCALED_IMUn whenever the accelerometer, the gyro or the compass of that
/// instance exists, with zeros for those that do not (GCS_Common.cpp's send_scaled_imu);
/// all-zero rates and specific force, or an all-zero field, are such a missing sensor (a real
/// accelerometer reads gravity, a real magnetometer the Earth's field), not a reading.
fn counts_imu(
    gyro: [i16; 3],
    accel: [i16; 3],
    mag: [i16; 3],
    (gyro_scale, accel_scale, mag_scale): (f64, f64, f64),
    out: &mut Vec<MavReading>,
) {
    if gyro != [0; 3] || accel != [0; 3] {
        out.push(MavReading::Imu {
            gyro_rad_s: gyro.map(|c| c as f64 * gyro_scale),
            accel_m_s2: accel.map(|c| c as f64 * accel_scale),
        });
    }
    if mag != [0; 3] {
        out.push(MavReading::Mag {
            field_gauss: mag.map(|c| c as f64 * mag_scale),
        });
    }
}

fn pressure(press_abs_hpa: f32, temperature_cdeg: i16, instance: u8, out: &mut Vec<MavReading>) {
    let abs_pa = press_abs_hpa as f64 * 100.0;
    if abs_pa.is_finite() {
        out.push(MavReading::Pressure {
            abs_pa,
            temperature_c: Some(temperature_cdeg as f64 / 100.0),
            instance,
        });
    }
}

/// A reading the sensor itself marks unhealthy is left out, as is one that is not finite or
/// negative (a log measures speed, not velocity).
fn water_speed(m: &AIRSPEED_DATA, out: &mut Vec<MavReading>) {
    let speed_m_s = m.airspeed as f64;
    if speed_m_s.is_finite()
        && speed_m_s >= 0.0
        && !m
            .flags
            .contains(AirspeedSensorFlags::AIRSPEED_SENSOR_UNHEALTHY)
    {
        out.push(MavReading::WaterSpeed { speed_m_s });
    }
}

fn gps(m: &GPS_RAW_INT_DATA) -> MavReading {
    let fix = match m.fix_type {
        GpsFixType::GPS_FIX_TYPE_NO_GPS | GpsFixType::GPS_FIX_TYPE_NO_FIX => FixType::NoFix,
        GpsFixType::GPS_FIX_TYPE_2D_FIX => FixType::Fix2d,
        GpsFixType::GPS_FIX_TYPE_3D_FIX => FixType::Fix3d,
        GpsFixType::GPS_FIX_TYPE_DGPS => FixType::Dgps,
        GpsFixType::GPS_FIX_TYPE_RTK_FLOAT => FixType::RtkFloat,
        GpsFixType::GPS_FIX_TYPE_RTK_FIXED => FixType::RtkFixed,
        // A base station's surveyed position and a PPP solution are 3D fixes whose accuracy
        // the message does not grade on our scale.
        GpsFixType::GPS_FIX_TYPE_STATIC | GpsFixType::GPS_FIX_TYPE_PPP => FixType::Fix3d,
    };
    MavReading::Gps(GpsFix {
        lat_deg: m.lat as f64 * 1e-7,
        lon_deg: m.lon as f64 * 1e-7,
        alt_m: m.alt as f64 * 1e-3,
        fix,
        hdop: (m.eph != u16::MAX).then(|| m.eph as f64 / 100.0),
        satellites: (m.satellites_visible != u8::MAX).then_some(m.satellites_visible),
        cog_rad: (m.cog != u16::MAX).then(|| (m.cog as f64 / 100.0).to_radians()),
        sog_m_s: (m.vel != u16::MAX).then(|| m.vel as f64 / 100.0),
        utc_unix_s: (m.time_usec >= UNIX_2000_US).then(|| m.time_usec as f64 / 1e6),
    })
}

// ---- One input's MAVLink frames to measurements ----------------------------------------------

/// The MAVLink messages that carry an IMU (and a magnetometer).
pub(super) const IMU_MESSAGES: [&str; 5] = [
    "HIGHRES_IMU",
    "SCALED_IMU",
    "SCALED_IMU2",
    "SCALED_IMU3",
    "RAW_IMU",
];

fn imu_message_name(msg: &MavMessage) -> Option<&'static str> {
    Some(match msg {
        MavMessage::HIGHRES_IMU(_) => "HIGHRES_IMU",
        MavMessage::SCALED_IMU(_) => "SCALED_IMU",
        MavMessage::SCALED_IMU2(_) => "SCALED_IMU2",
        MavMessage::SCALED_IMU3(_) => "SCALED_IMU3",
        MavMessage::RAW_IMU(_) => "RAW_IMU",
        _ => return None,
    })
}

/// Bytes of a MAVLink input, framed by the input's own `framer`, into measurements, counted in
/// `stats`. The first IMU message heard is the one used unless `mounting.imu_message` names one
/// (it is set to the first heard).
#[allow(clippy::too_many_arguments)] // the decoder's state, split so that each part is borrowed once
pub(super) fn frames(
    framer: &mut Framer,
    bytes: &[u8],
    datagram: bool,
    arrival_s: f64,
    mounting: &mut Mounting,
    tuning: &Tuning,
    stats: &mut InputStats,
    out: &mut Vec<Measurement>,
) {
    if datagram {
        // Each datagram on its own, as the MAVLink links take them: a truncated frame never
        // holds up the next datagram's.
        *framer = Framer::new();
    }
    let (skipped, bad, unknown) = (
        framer.skipped_bytes,
        framer.bad_frames,
        framer.unknown_frames,
    );
    framer.push(bytes);
    let mut messages = Vec::new();
    // A datagram is whole: a frame it cuts short is damage, and its last frame needs no next
    // byte to be told from garbage.
    let next = if datagram {
        Framer::next_message_in_complete_input
    } else {
        Framer::next_message
    };
    while let Some((_, msg, _)) = next(framer) {
        messages.push(msg);
    }
    // A run of garbage counts once, as a bad line does; each bad frame (checksum) once, and
    // each frame whose fields this dialect cannot decode once.
    stats.malformed += (framer.bad_frames - bad)
        + u64::from(framer.skipped_bytes > skipped)
        + framer.take_undecodable().len() as u64;
    // Another dialect's messages (an autopilot's own) are not damage: unused, as the known
    // messages this input does not read.
    stats.unused += framer.unknown_frames - unknown;
    for msg in messages {
        let mut readings = decode(&msg, &mounting.raw_imu);
        if let Some(kind) = imu_message_name(&msg) {
            // Two IMUs interleaved would be one IMU jittering between two biases.
            let chosen = *mounting.imu_message.get_or_insert(kind);
            if chosen != kind {
                readings.retain(|r| !matches!(r, MavReading::Imu { .. } | MavReading::Mag { .. }));
            }
        }
        stats.count(if readings.is_empty() {
            Worth::Unused
        } else {
            Worth::Used
        });
        for r in readings {
            measure(r, arrival_s, mounting, tuning, out);
        }
    }
}

/// One reading of a MAVLink input, mounted; a GPS fix is moved back by the receiver's latency,
/// and only the declared SCALED_PRESSURE instance is the depth.
fn measure(
    r: MavReading,
    t_s: f64,
    mounting: &Mounting,
    tuning: &Tuning,
    out: &mut Vec<Measurement>,
) {
    match r {
        MavReading::Imu {
            gyro_rad_s,
            accel_m_s2,
        } => out.push(mounting.imu(t_s, gyro_rad_s, accel_m_s2)),
        MavReading::Mag { field_gauss } => out.push(mounting.magnetometer(t_s, field_gauss)),
        MavReading::Pressure {
            abs_pa, instance, ..
        } => {
            if instance == mounting.pressure_instance {
                out.push(mounting.depth(t_s, tuning.pressure_depth_m(abs_pa)));
            }
        }
        MavReading::Gps(fix) => out.push(Measurement {
            t_s: t_s - tuning.gps_latency_s,
            sample: Sample::Gps(fix),
        }),
        MavReading::WaterSpeed { speed_m_s } => out.push(mounting.water_speed(t_s, speed_m_s)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mavlink::dialect::sans::*;

    const ALL_IMU_MAG_BARO: u16 = 0x1FFF;

    fn one(v: Vec<MavReading>) -> MavReading {
        assert_eq!(v.len(), 1, "{v:?}");
        v[0]
    }

    fn near(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }

    fn highres(updated: u16) -> MavMessage {
        MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
            time_usec: 12_345_678,
            xacc: 0.25,
            yacc: -0.5,
            zacc: -9.75,
            xgyro: 0.01,
            ygyro: -0.02,
            zgyro: 0.125,
            xmag: 0.21,
            ymag: -0.03,
            zmag: 0.44,
            abs_pressure: 1013.25,
            diff_pressure: 0.0,
            pressure_alt: 0.0,
            temperature: 18.5,
            fields_updated: HighresImuUpdatedFlags::from_bits_truncate(updated),
            ..Default::default()
        })
    }

    #[test]
    fn highres_imu_gives_imu_mag_and_pressure_in_si_units() {
        let r = decode(&highres(ALL_IMU_MAG_BARO), &RawImuScaling::default());
        assert_eq!(r.len(), 3, "{r:?}");
        match r[0] {
            MavReading::Imu {
                gyro_rad_s,
                accel_m_s2,
            } => {
                assert!(near(gyro_rad_s, [0.01, -0.02, 0.125], 1e-7));
                assert_eq!(accel_m_s2, [0.25, -0.5, -9.75]);
            }
            other => panic!("{other:?}"),
        }
        match r[1] {
            MavReading::Mag { field_gauss } => {
                assert!(near(field_gauss, [0.21, -0.03, 0.44], 1e-7))
            }
            other => panic!("{other:?}"),
        }
        match r[2] {
            MavReading::Pressure {
                abs_pa,
                temperature_c,
                instance,
            } => {
                // 1013.25 hPa is exact in f32.
                assert_eq!(abs_pa, 101_325.0);
                assert_eq!(temperature_c, Some(18.5));
                assert_eq!(instance, 0);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn highres_imu_returns_only_the_groups_updated() {
        let s = RawImuScaling::default();
        // Gyro and accel (bits 0-5) only.
        assert!(matches!(
            one(decode(&highres(0x003F), &s)),
            MavReading::Imu { .. }
        ));
        // Mag (bits 6-8) only.
        assert!(matches!(
            one(decode(&highres(0x01C0), &s)),
            MavReading::Mag { .. }
        ));
        // Pressure without the temperature bit: no temperature.
        assert_eq!(
            one(decode(&highres(0x0200), &s)),
            MavReading::Pressure {
                abs_pa: 101_325.0,
                temperature_c: None,
                instance: 0
            }
        );
        // Accel without gyro, two axes of the field, nothing at all: no reading.
        assert!(decode(&highres(0x0007), &s).is_empty());
        assert!(decode(&highres(0x00C0), &s).is_empty());
        assert!(decode(&highres(0), &s).is_empty());
    }

    #[test]
    fn highres_imu_with_nan_leaves_that_group_out() {
        let MavMessage::HIGHRES_IMU(mut m) = highres(ALL_IMU_MAG_BARO) else {
            unreachable!()
        };
        m.zgyro = f32::NAN;
        m.abs_pressure = f32::INFINITY;
        let r = decode(&MavMessage::HIGHRES_IMU(m), &RawImuScaling::default());
        assert!(matches!(one(r), MavReading::Mag { .. }));
    }

    #[test]
    fn scaled_imu_in_mg_mrad_s_and_mgauss() {
        let m = SCALED_IMU_DATA {
            xacc: 10,
            yacc: -20,
            zacc: -1000,
            xgyro: 5,
            ygyro: -7,
            zgyro: 1000,
            xmag: 210,
            ymag: -30,
            zmag: 440,
            ..Default::default()
        };
        let r = decode(&MavMessage::SCALED_IMU(m), &RawImuScaling::default());
        assert_eq!(r.len(), 2);
        match r[0] {
            MavReading::Imu {
                gyro_rad_s,
                accel_m_s2,
            } => {
                assert!(near(gyro_rad_s, [0.005, -0.007, 1.0], 1e-12));
                // Level and at rest: −1000 mG is −9.80665 m/s² on z.
                assert!(near(accel_m_s2, [0.0980665, -0.196133, -9.80665], 1e-12));
            }
            other => panic!("{other:?}"),
        }
        assert!(
            matches!(r[1], MavReading::Mag { field_gauss } if near(field_gauss, [0.21, -0.03, 0.44], 1e-12))
        );
        // SCALED_IMU2 and 3 read the same way.
        let m2 = SCALED_IMU2_DATA {
            zacc: -1000,
            ..Default::default()
        };
        assert!(matches!(
            one(decode(&MavMessage::SCALED_IMU2(m2), &RawImuScaling::default())),
            MavReading::Imu { accel_m_s2, .. } if (accel_m_s2[2] + G0_M_S2).abs() < 1e-12
        ));
        let m3 = SCALED_IMU3_DATA {
            xgyro: -1,
            xmag: 1,
            ..Default::default()
        };
        assert_eq!(
            decode(&MavMessage::SCALED_IMU3(m3), &RawImuScaling::default()).len(),
            2
        );
    }

    #[test]
    fn scaled_imu_of_a_missing_imu_or_compass_gives_nothing_for_it() {
        // ArduPilot: a second compass but no second IMU, zeros for the IMU.
        let m = SCALED_IMU2_DATA {
            xmag: 200,
            ymag: 10,
            zmag: 400,
            ..Default::default()
        };
        assert!(matches!(
            one(decode(
                &MavMessage::SCALED_IMU2(m),
                &RawImuScaling::default()
            )),
            MavReading::Mag { .. }
        ));
        // An IMU without compass: zeros for the field.
        let m = SCALED_IMU_DATA {
            zacc: -998,
            ..Default::default()
        };
        assert!(matches!(
            one(decode(
                &MavMessage::SCALED_IMU(m),
                &RawImuScaling::default()
            )),
            MavReading::Imu { .. }
        ));
        assert!(decode(
            &MavMessage::SCALED_IMU3(SCALED_IMU3_DATA::default()),
            &RawImuScaling::default()
        )
        .is_empty());
    }

    #[test]
    fn raw_imu_counts_are_scaled() {
        let m = RAW_IMU_DATA {
            xgyro: 16384,
            zacc: -2048,
            xmag: 1090,
            ..Default::default()
        };
        let r = decode(&MavMessage::RAW_IMU(m.clone()), &RawImuScaling::default());
        assert_eq!(r.len(), 2);
        match r[0] {
            MavReading::Imu {
                gyro_rad_s,
                accel_m_s2,
            } => {
                // Half the ±2000 °/s range, and 2048 counts = 1 g at ±16 g.
                assert!((gyro_rad_s[0] - 1000f64.to_radians()).abs() < 1e-12);
                assert!((accel_m_s2[2] + G0_M_S2).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }
        assert!(
            matches!(r[1], MavReading::Mag { field_gauss } if (field_gauss[0] - 1.0).abs() < 1e-12)
        );
        // ArduPilot's RAW_IMU is SCALED_IMU's units.
        let r = decode(&MavMessage::RAW_IMU(m), &RawImuScaling::ARDUPILOT);
        assert!(matches!(r[0], MavReading::Imu { accel_m_s2, .. }
            if (accel_m_s2[2] + 2.048 * G0_M_S2).abs() < 1e-9));
    }

    #[test]
    fn scaled_pressure_instances_in_pa_and_degrees() {
        let s = RawImuScaling::default();
        let p1 = SCALED_PRESSURE_DATA {
            press_abs: 1013.25,
            temperature: 2150,
            ..Default::default()
        };
        assert_eq!(
            one(decode(&MavMessage::SCALED_PRESSURE(p1), &s)),
            MavReading::Pressure {
                abs_pa: 101_325.0,
                temperature_c: Some(21.5),
                instance: 0
            }
        );
        // A water-pressure sensor on a second bus at 10 m of sea water: 2034.5 hPa.
        let p2 = SCALED_PRESSURE2_DATA {
            press_abs: 2034.5,
            temperature: -150,
            ..Default::default()
        };
        assert_eq!(
            one(decode(&MavMessage::SCALED_PRESSURE2(p2), &s)),
            MavReading::Pressure {
                abs_pa: 203_450.0,
                temperature_c: Some(-1.5),
                instance: 1
            }
        );
        let p3 = SCALED_PRESSURE3_DATA {
            press_abs: 1000.0,
            ..Default::default()
        };
        assert!(matches!(
            one(decode(&MavMessage::SCALED_PRESSURE3(p3), &s)),
            MavReading::Pressure { instance: 2, .. }
        ));
        let nan = SCALED_PRESSURE_DATA {
            press_abs: f32::NAN,
            ..Default::default()
        };
        assert!(decode(&MavMessage::SCALED_PRESSURE(nan), &s).is_empty());
    }

    #[test]
    fn gps_raw_int_in_degrees_metres_and_unix_time() {
        let m = GPS_RAW_INT_DATA {
            time_usec: 1_718_700_000_123_456, // 2024-06-18
            fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
            lat: 465_013_500,
            lon: 66_843_667,
            alt: 372_450,
            eph: 90,
            epv: 150,
            vel: 254,
            cog: 13_550,
            satellites_visible: 11,
            ..Default::default()
        };
        match one(decode(
            &MavMessage::GPS_RAW_INT(m),
            &RawImuScaling::default(),
        )) {
            MavReading::Gps(GpsFix {
                lat_deg,
                lon_deg,
                alt_m,
                fix,
                hdop,
                satellites,
                cog_rad,
                sog_m_s,
                utc_unix_s,
            }) => {
                assert!((lat_deg - 46.50135).abs() < 1e-12);
                assert!((lon_deg - 6.6843667).abs() < 1e-12);
                assert!((alt_m - 372.45).abs() < 1e-9);
                assert_eq!(fix, FixType::Fix3d);
                assert!((hdop.unwrap() - 0.9).abs() < 1e-12);
                assert_eq!(satellites, Some(11));
                assert!((cog_rad.unwrap() - 135.5f64.to_radians()).abs() < 1e-12);
                assert!((sog_m_s.unwrap() - 2.54).abs() < 1e-12);
                assert!((utc_unix_s.unwrap() - 1_718_700_000.123456).abs() < 1e-6);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn gps_raw_int_unknowns_and_fix_types() {
        let m = GPS_RAW_INT_DATA {
            time_usec: 93_000_000, // 93 s since boot
            fix_type: GpsFixType::GPS_FIX_TYPE_NO_FIX,
            eph: u16::MAX,
            vel: u16::MAX,
            cog: u16::MAX,
            satellites_visible: u8::MAX,
            ..Default::default()
        };
        let s = RawImuScaling::default();
        assert_eq!(
            one(decode(&MavMessage::GPS_RAW_INT(m.clone()), &s)),
            MavReading::Gps(GpsFix {
                lat_deg: 0.0,
                lon_deg: 0.0,
                alt_m: 0.0,
                fix: FixType::NoFix,
                hdop: None,
                satellites: None,
                cog_rad: None,
                sog_m_s: None,
                utc_unix_s: None,
            })
        );
        let cases = [
            (GpsFixType::GPS_FIX_TYPE_NO_GPS, FixType::NoFix),
            (GpsFixType::GPS_FIX_TYPE_NO_FIX, FixType::NoFix),
            (GpsFixType::GPS_FIX_TYPE_2D_FIX, FixType::Fix2d),
            (GpsFixType::GPS_FIX_TYPE_3D_FIX, FixType::Fix3d),
            (GpsFixType::GPS_FIX_TYPE_DGPS, FixType::Dgps),
            (GpsFixType::GPS_FIX_TYPE_RTK_FLOAT, FixType::RtkFloat),
            (GpsFixType::GPS_FIX_TYPE_RTK_FIXED, FixType::RtkFixed),
            (GpsFixType::GPS_FIX_TYPE_STATIC, FixType::Fix3d),
            (GpsFixType::GPS_FIX_TYPE_PPP, FixType::Fix3d),
        ];
        for (given, expected) in cases {
            let m = GPS_RAW_INT_DATA {
                fix_type: given,
                ..m.clone()
            };
            match one(decode(&MavMessage::GPS_RAW_INT(m), &s)) {
                MavReading::Gps(g) => assert_eq!(g.fix, expected, "{given:?}"),
                other => panic!("{other:?}"),
            }
        }
        // Just after 2000-01-01 is UNIX time; just before, time since boot.
        for (usec, utc) in [
            (946_684_800_000_000u64, Some(946_684_800.0)),
            (946_684_799_999_999, None),
        ] {
            let m = GPS_RAW_INT_DATA {
                time_usec: usec,
                ..m.clone()
            };
            match one(decode(&MavMessage::GPS_RAW_INT(m), &s)) {
                MavReading::Gps(g) => assert_eq!(g.utc_unix_s, utc),
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn other_messages_give_nothing() {
        let s = RawImuScaling::default();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        assert!(decode(&hb, &s).is_empty());
        let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
            roll: 0.1,
            ..Default::default()
        });
        assert!(decode(&att, &s).is_empty());
    }

    #[test]
    fn airspeed_is_the_speed_through_the_water_unless_unhealthy_or_not_a_speed() {
        let s = RawImuScaling::default();
        let msg = |airspeed: f32, flags| {
            MavMessage::AIRSPEED(AIRSPEED_DATA {
                id: 0,
                airspeed,
                temperature: i16::MAX,
                raw_press: f32::NAN,
                flags,
            })
        };
        let ok = AirspeedSensorFlags::empty();
        assert_eq!(
            decode(&msg(1.25, ok), &s),
            vec![MavReading::WaterSpeed { speed_m_s: 1.25 }]
        );
        assert_eq!(
            decode(&msg(1.25, AirspeedSensorFlags::AIRSPEED_SENSOR_USING), &s).len(),
            1
        );
        for bad in [f32::NAN, f32::INFINITY, -0.5] {
            assert!(decode(&msg(bad, ok), &s).is_empty(), "{bad}");
        }
        let unhealthy = AirspeedSensorFlags::AIRSPEED_SENSOR_UNHEALTHY;
        assert!(decode(&msg(1.25, unhealthy), &s).is_empty());
    }

    #[test]
    fn depth_is_hydrostatic() {
        // 10 m of sea water (1025 kg/m³) under a standard atmosphere.
        let p = 101_325.0 + 1025.0 * G0_M_S2 * 10.0;
        assert!((depth_from_pressure_m(p, 101_325.0, 1025.0) - 10.0).abs() < 1e-12);
        assert_eq!(depth_from_pressure_m(101_325.0, 101_325.0, 1000.0), 0.0);
        // Out of the water, above the surface: negative.
        assert!(depth_from_pressure_m(101_000.0, 101_325.0, 1000.0) < 0.0);
        // 1 bar over the surface in fresh water: 10.197 m.
        assert!((depth_from_pressure_m(201_325.0, 101_325.0, 1000.0) - 10.197_162).abs() < 1e-6);
    }

    #[test]
    fn default_scaling_is_the_documented_one() {
        let s = RawImuScaling::default();
        assert!((s.gyro_rad_s_per_count * 32768.0 - 2000f64.to_radians()).abs() < 1e-12);
        assert!((s.accel_m_s2_per_count * 32768.0 - 16.0 * G0_M_S2).abs() < 1e-12);
        assert!((s.mag_gauss_per_count * 1090.0 - 1.0).abs() < 1e-15);
    }
}
