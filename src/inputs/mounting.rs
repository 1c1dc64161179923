//! How a sensor is installed and calibrated ([`Mounting`], from an `[[input]]` table's keys),
//! and its application to a reading: sensor axes to body FRD, scale factors, the magnetometer's
//! hard and soft iron, offsets of heading and depth. PURE.
//!
//! Every format's readings become measurements here, so that a key means the same for every
//! format that gives what it acts on.

use super::mavlink::RawImuScaling;
use super::nmea::NmeaMounting;
use crate::calibrate::mag_correction::MagCalibration;
use crate::measurement::{
    CompassSample, DepthSample, HeadingNorth, ImuSample, MagnetometerSample, Measurement, Sample,
    WaterSpeedSample,
};
use nalgebra::{Matrix3, Vector3};

/// How a sensor is installed and calibrated.
#[derive(Debug, Clone, PartialEq)]
pub struct Mounting {
    /// Body FRD = `axes` · sensor axes (a signed permutation: each sensor axis lies along one
    /// body axis).
    pub axes: Matrix3<f64>,
    /// Added to every heading, rad.
    pub heading_offset_rad: f64,
    /// Multiplies the speed through water.
    pub speed_scale: f64,
    /// Added to every depth, m (the sensor above (−) or below (+) the vehicle's reference).
    pub depth_offset_m: f64,
    /// Multiply the gyro and accelerometer readings (a scale-factor calibration).
    pub gyro_scale: f64,
    pub accel_scale: f64,
    /// Hard and soft iron, in sensor axes, applied before `axes`.
    pub mag: MagCalibration,
    /// RAW_IMU counts to SI.
    pub raw_imu: RawImuScaling,
    /// The MAVLink message whose IMU and magnetometer are used (an autopilot sends several:
    /// RAW_IMU, SCALED_IMU2, SCALED_IMU3 for its IMUs); `None`: the first one heard.
    pub imu_message: Option<&'static str>,
    /// Which SCALED_PRESSURE is the depth sensor (0, 1 or 2: SCALED_PRESSURE, 2, 3; ArduSub's
    /// external depth sensor is SCALED_PRESSURE2, i.e. 1).
    pub pressure_instance: u8,
}

impl Default for Mounting {
    fn default() -> Self {
        Mounting {
            axes: Matrix3::identity(),
            heading_offset_rad: 0.0,
            speed_scale: 1.0,
            depth_offset_m: 0.0,
            gyro_scale: 1.0,
            accel_scale: 1.0,
            mag: MagCalibration::default(),
            raw_imu: RawImuScaling::default(),
            imu_message: None,
            pressure_instance: 0,
        }
    }
}

impl Mounting {
    /// What of the mounting applies to NMEA instruments.
    pub fn nmea(&self) -> NmeaMounting {
        NmeaMounting {
            heading_offset_rad: self.heading_offset_rad,
            speed_scale: self.speed_scale,
        }
    }

    /// A vector in sensor axes, in body FRD.
    fn to_body(&self, v: [f64; 3]) -> Vector3<f64> {
        self.axes * Vector3::from(v)
    }

    /// Angular rate (rad/s) and specific force (m/s²) in sensor axes, scaled, in body axes.
    pub(crate) fn imu(&self, t_s: f64, gyro: [f64; 3], accel: [f64; 3]) -> Measurement {
        Measurement {
            t_s,
            sample: Sample::Imu(ImuSample {
                gyro_rad_s: self.to_body(gyro) * self.gyro_scale,
                accel_m_s2: self.to_body(accel) * self.accel_scale,
            }),
        }
    }

    /// A raw field in sensor axes (any unit): corrected for hard and soft iron, then in body
    /// axes.
    pub(crate) fn magnetometer(&self, t_s: f64, field: [f64; 3]) -> Measurement {
        Measurement {
            t_s,
            sample: Sample::Magnetometer(MagnetometerSample {
                field_body: self.to_body(self.mag.apply(field)),
            }),
        }
    }

    /// The sensor's depth, m, positive down: the vehicle's reference's.
    pub(crate) fn depth(&self, t_s: f64, depth_m: f64) -> Measurement {
        Measurement {
            t_s,
            sample: Sample::Depth(DepthSample {
                depth_m: depth_m + self.depth_offset_m,
            }),
        }
    }

    /// A compass's magnetic heading (rad, clockwise from magnetic north) with the offset
    /// added, and its own pitch and roll when it gives them.
    pub(crate) fn compass(
        &self,
        t_s: f64,
        heading_rad: f64,
        pitch: Option<f64>,
        roll: Option<f64>,
    ) -> Measurement {
        Measurement {
            t_s,
            sample: Sample::Compass(CompassSample {
                heading_rad: heading_rad + self.heading_offset_rad,
                north: HeadingNorth::Compass,
                variation_rad: None,
                pitch_rad: pitch,
                roll_rad: roll,
            }),
        }
    }

    /// Speed through the water, m/s, scaled.
    pub(crate) fn water_speed(&self, t_s: f64, speed_m_s: f64) -> Measurement {
        Measurement {
            t_s,
            sample: Sample::WaterSpeed(WaterSpeedSample {
                speed_m_s: speed_m_s * self.speed_scale,
            }),
        }
    }
}
