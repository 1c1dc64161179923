//! Real sensor inputs: what each one is (declared in the config's `[[input]]` tables), and the
//! decoder that turns its bytes into measurements. PURE: the bytes come from [`crate::link`]'s
//! tasks (serial, UDP, TCP) stamped on arrival, or from a recording or a log being replayed.
//!
//! ```text
//! device --bytes+arrival--> InputDecoder (lines or frames -> format decoder -> mounting,
//!                           calibration, latency) --Measurement--> estimator
//! ```

pub mod decode;
pub mod line;
pub mod mavlink;
pub mod nmea;
pub mod tcm2;

use crate::link::LinkSpec;
use crate::mavlink::dialect::sans::MavMessage;
use crate::mavlink::frame::Framer;
use crate::measurement::{
    CompassSample, DepthSample, HeadingNorth, ImuSample, MagnetometerSample, Measurement, Sample,
    Sensor, WaterSpeedSample,
};
use crate::params::Params;
use crate::calibrate::mag_correction::MagCalibration;
use decode::DecodeError;
use mavlink::{MavReading, RawImuScaling};
use nalgebra::{Matrix3, Vector3};
use nmea::{NmeaAssembler, NmeaMounting, Outcome};

/// The formats an input can speak.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// NMEA 0183 sentences (GPS, heading, speed through water).
    Nmea,
    /// The TCM2 compass's own sentence.
    Tcm2,
    /// The CSV line protocol of [`line`].
    Line,
    /// MAVLink sensor messages from an autopilot or an IMU board.
    Mavlink,
}

impl Format {
    pub const NAMES: &'static str = "nmea, tcm2, line, mavlink";
    fn parse(s: &str) -> Option<Format> {
        Some(match s {
            "nmea" => Format::Nmea,
            "tcm2" => Format::Tcm2,
            "line" => Format::Line,
            "mavlink" => Format::Mavlink,
            _ => return None,
        })
    }
    pub fn name(self) -> &'static str {
        match self {
            Format::Nmea => "nmea",
            Format::Tcm2 => "tcm2",
            Format::Line => "line",
            Format::Mavlink => "mavlink",
        }
    }
}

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

/// Where an input's bytes come from.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// A port of its own, as the URLs of `--link` give it.
    Url(LinkSpec),
    /// The MAVLink messages of the unit's `--link` number N (from 0): an autopilot's sensors on
    /// the link that also carries its navigation.
    Link(usize),
    /// A log being replayed.
    Log,
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Source::Url(u) => write!(f, "{u}"),
            Source::Link(n) => write!(f, "link:{n}"),
            Source::Log => write!(f, "log"),
        }
    }
}

/// One declared input.
#[derive(Debug, Clone, PartialEq)]
pub struct InputSpec {
    pub name: String,
    pub url: Source,
    pub format: Format,
    /// The sensors whose measurements from this input feed the filter (a multiplexer's GPS can
    /// be left out when a better one is fitted). The first is where undecodable input is counted.
    pub feeds: Vec<Sensor>,
    pub mounting: Mounting,
    /// The table as the config wrote it, for recordings (replayed through [`Self::from_toml`]).
    pub table: toml::Table,
}

/// Why an `[[input]]` table was refused; the message names the input and the key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("input '{input}': {why}")]
pub struct InputError {
    pub input: String,
    pub why: String,
}

fn sensor_by_name(s: &str) -> Option<Sensor> {
    Sensor::ALL.into_iter().find(|x| x.name() == s)
}

/// The sensors a format can measure, in the order they are counted.
fn sensors_of(format: Format) -> Vec<Sensor> {
    match format {
        Format::Nmea => vec![Sensor::Gps, Sensor::Compass, Sensor::WaterSpeed],
        Format::Tcm2 => vec![Sensor::Compass],
        Format::Line => vec![
            Sensor::Imu,
            Sensor::Compass,
            Sensor::Depth,
            Sensor::WaterSpeed,
        ],
        Format::Mavlink => vec![
            Sensor::Imu,
            Sensor::Compass,
            Sensor::Depth,
            Sensor::WaterSpeed,
            Sensor::Gps,
        ],
    }
}

impl InputSpec {
    /// Reads one `[[input]]` table; `index` names it when it has no name.
    pub fn from_toml(index: usize, t: &toml::Table) -> Result<InputSpec, InputError> {
        let name = match t.get("name") {
            Some(toml::Value::String(s)) if !s.is_empty() => s.clone(),
            Some(_) => {
                return Err(InputError {
                    input: format!("#{}", index + 1),
                    why: "name must be a non-empty string".into(),
                })
            }
            None => format!("input{}", index + 1),
        };
        let err = |why: String| InputError {
            input: name.clone(),
            why,
        };
        let string = |key: &str| -> Result<Option<&str>, InputError> {
            match t.get(key) {
                None => Ok(None),
                Some(toml::Value::String(s)) => Ok(Some(s.as_str())),
                Some(_) => Err(err(format!("{key} must be a string"))),
            }
        };
        let number = |key: &str, default: f64| -> Result<f64, InputError> {
            let v = match t.get(key) {
                None => return Ok(default),
                Some(toml::Value::Float(f)) => *f,
                Some(toml::Value::Integer(i)) => *i as f64,
                Some(_) => return Err(err(format!("{key} must be a number"))),
            };
            if v.is_finite() {
                Ok(v)
            } else {
                Err(err(format!("{key} must be finite")))
            }
        };
        let numbers = |v: &toml::Value, key: &str| -> Result<Vec<f64>, InputError> {
            let bad = || err(format!("{key} must be an array of numbers"));
            v.as_array()
                .ok_or_else(bad)?
                .iter()
                .map(|x| match x {
                    toml::Value::Float(f) if f.is_finite() => Ok(*f),
                    toml::Value::Integer(i) => Ok(*i as f64),
                    _ => Err(bad()),
                })
                .collect()
        };
        const KEYS: &[&str] = &[
            "name",
            "url",
            "format",
            "use",
            "axes",
            "heading_offset_deg",
            "speed_scale",
            "depth_offset_m",
            "gyro_scale",
            "accel_scale",
            "hard_iron",
            "soft_iron",
            "raw_gyro_rad_s_per_count",
            "raw_accel_m_s2_per_count",
            "raw_mag_gauss_per_count",
            "pressure_instance",
            "imu_message",
        ];
        if let Some(k) = t.keys().find(|k| !KEYS.contains(&k.as_str())) {
            return Err(err(format!(
                "unknown key '{k}' (known: {})",
                KEYS.join(", ")
            )));
        }
        let url_text = string("url")?.ok_or_else(|| {
            err("url is missing (serial:DEVICE:BAUD, udpin:ADDR:PORT, tcpout:HOST:PORT, tcpin:ADDR:PORT, link:N)".into())
        })?;
        let format_name = string("format")?
            .ok_or_else(|| err(format!("format is missing ({})", Format::NAMES)))?;
        let format = Format::parse(format_name).ok_or_else(|| {
            err(format!(
                "unknown format '{format_name}' ({})",
                Format::NAMES
            ))
        })?;
        let url = match url_text.strip_prefix("link:") {
            Some(n) => {
                let n: usize = n.parse().map_err(|_| {
                    err(format!(
                        "'{url_text}': link:N takes the number of a --link, from 0"
                    ))
                })?;
                if format != Format::Mavlink {
                    return Err(err(
                        "link:N carries MAVLink: use format = \"mavlink\"".into()
                    ));
                }
                Source::Link(n)
            }
            None => {
                let u: LinkSpec = url_text
                    .parse()
                    .map_err(|e: crate::link::LinkError| err(e.to_string()))?;
                if matches!(u, LinkSpec::UdpOut(_)) {
                    return Err(err(
                        "udpout sends; a sensor input listens: use udpin:ADDR:PORT (NMEA over UDP is usually port 10110)".into(),
                    ));
                }
                Source::Url(u)
            }
        };
        let possible = sensors_of(format);
        let feeds = match t.get("use") {
            None => possible.clone(),
            Some(v) => {
                let list = v
                    .as_array()
                    .ok_or_else(|| err("use must be an array of sensor names".into()))?;
                let mut feeds = Vec::new();
                for x in list {
                    let s = x.as_str().and_then(sensor_by_name).ok_or_else(|| {
                        err(format!(
                            "use: '{x}' is not a sensor (imu, compass, water_speed, depth, gps)"
                        ))
                    })?;
                    if !possible.contains(&s) {
                        return Err(err(format!(
                            "use: a {} input gives no {}",
                            format.name(),
                            s.name()
                        )));
                    }
                    feeds.push(s);
                }
                if feeds.is_empty() {
                    return Err(err("use is empty: the input would feed nothing".into()));
                }
                feeds
            }
        };
        let mut m = Mounting::default();
        if let Some(v) = t.get("axes") {
            m.axes = parse_axes(v).map_err(|why| err(format!("axes: {why}")))?;
        }
        m.heading_offset_rad = number("heading_offset_deg", 0.0)?.to_radians();
        m.speed_scale = number("speed_scale", 1.0)?;
        m.depth_offset_m = number("depth_offset_m", 0.0)?;
        m.gyro_scale = number("gyro_scale", 1.0)?;
        m.accel_scale = number("accel_scale", 1.0)?;
        for (key, v) in [("speed_scale", m.speed_scale), ("gyro_scale", m.gyro_scale)] {
            if !(v > 0.0 && v <= 10.0) {
                return Err(err(format!("{key} {v} is not in (0, 10]")));
            }
        }
        if !(m.accel_scale > 0.0 && m.accel_scale <= 10.0) {
            return Err(err(format!(
                "accel_scale {} is not in (0, 10]",
                m.accel_scale
            )));
        }
        if let Some(v) = t.get("hard_iron") {
            let h = numbers(v, "hard_iron")?;
            m.mag.hard_iron = h
                .try_into()
                .map_err(|_| err("hard_iron must have 3 numbers".into()))?;
        }
        if let Some(v) = t.get("soft_iron") {
            let bad = || err("soft_iron must be 3 rows of 3 numbers".into());
            let rows = v.as_array().ok_or_else(bad)?;
            if rows.len() != 3 {
                return Err(bad());
            }
            for (i, row) in rows.iter().enumerate() {
                let r = numbers(row, "soft_iron")?;
                m.mag.soft_iron[i] = r.try_into().map_err(|_| bad())?;
            }
        }
        let d = RawImuScaling::default();
        m.raw_imu = RawImuScaling {
            gyro_rad_s_per_count: number("raw_gyro_rad_s_per_count", d.gyro_rad_s_per_count)?,
            accel_m_s2_per_count: number("raw_accel_m_s2_per_count", d.accel_m_s2_per_count)?,
            mag_gauss_per_count: number("raw_mag_gauss_per_count", d.mag_gauss_per_count)?,
        };
        let instance = number("pressure_instance", 0.0)?;
        if ![0.0, 1.0, 2.0].contains(&instance) {
            return Err(err(
                "pressure_instance must be 0, 1 or 2 (SCALED_PRESSURE, 2, 3)".into(),
            ));
        }
        m.pressure_instance = instance as u8;
        if let Some(name) = string("imu_message")? {
            m.imu_message = Some(
                IMU_MESSAGES
                    .iter()
                    .find(|x| **x == name)
                    .copied()
                    .ok_or_else(|| {
                        err(format!(
                            "imu_message '{name}' is not one of {}",
                            IMU_MESSAGES.join(", ")
                        ))
                    })?,
            );
        }
        Ok(InputSpec {
            name,
            url,
            format,
            feeds,
            mounting: m,
            table: t.clone(),
        })
    }
}

/// The MAVLink messages that carry an IMU (and a magnetometer).
const IMU_MESSAGES: [&str; 5] = [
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

/// `["x", "-y", "-z"]`: the body axis along which each sensor axis (x, y, z) lies.
fn parse_axes(v: &toml::Value) -> Result<Matrix3<f64>, String> {
    let list = v
        .as_array()
        .filter(|a| a.len() == 3)
        .ok_or("expected three of \"x\", \"-x\", \"y\", \"-y\", \"z\", \"-z\"")?;
    let mut m: Matrix3<f64> = Matrix3::zeros();
    for (sensor_axis, a) in list.iter().enumerate() {
        let s = a.as_str().ok_or("each axis must be a string")?;
        let (sign, axis) = match s.strip_prefix('-') {
            Some(rest) => (-1.0, rest),
            None => (1.0, s.strip_prefix('+').unwrap_or(s)),
        };
        let body_axis = match axis {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return Err(format!("'{s}' is not an axis")),
        };
        if m.row(body_axis).iter().any(|x| *x != 0.0) {
            return Err(format!("two sensor axes along body {axis}"));
        }
        m[(body_axis, sensor_axis)] = sign;
    }
    if (m.determinant() - 1.0).abs() > 1e-9 {
        // A mirror image cannot be a mounting; it is almost always a sign typed wrong.
        return Err("the mapping is a reflection (left-handed); check the signs".into());
    }
    Ok(m)
}

/// Parameters the decoders need, from the registry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tuning {
    pub gps_latency_s: f64,
    pub water_density_kg_m3: f64,
    pub surface_pa: f64,
}

impl Tuning {
    pub fn from_params(p: &Params) -> Self {
        Tuning {
            gps_latency_s: p.get("SANS_GPS_LAT"),
            water_density_kg_m3: p.get("SANS_RHO"),
            surface_pa: p.get("SANS_P_SURF"),
        }
    }
}

/// What an input has delivered.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InputStats {
    pub bytes: u64,
    /// Lines or frames that gave something to use.
    pub used: u64,
    /// Well-formed, but nothing used (other sentences, comments).
    pub unused: u64,
    /// Garbage, bad checksums, truncated lines, bad fields.
    pub malformed: u64,
}

/// The longest line a text format may send; past it the bytes are garbage (a baud mismatch).
const MAX_LINE: usize = 512;

enum Parser {
    Nmea(Box<NmeaAssembler>),
    Tcm2,
    Line,
    Mavlink(Box<Framer>),
}

/// The decoder of one input: its bytes in, measurements out.
pub struct InputDecoder {
    pub spec: InputSpec,
    parser: Parser,
    partial: Vec<u8>,
    /// Inside a line that grew past [`MAX_LINE`]: skip to its end.
    overlong: bool,
    pub stats: InputStats,
}

impl Mounting {
    /// What of the mounting applies to NMEA instruments.
    pub fn nmea(&self) -> NmeaMounting {
        NmeaMounting {
            heading_offset_rad: self.heading_offset_rad,
            speed_scale: self.speed_scale,
        }
    }
}

impl InputDecoder {
    pub fn new(spec: InputSpec) -> Self {
        let parser = match spec.format {
            Format::Nmea => Parser::Nmea(Box::new(NmeaAssembler::new(spec.mounting.nmea()))),
            Format::Tcm2 => Parser::Tcm2,
            Format::Line => Parser::Line,
            Format::Mavlink => Parser::Mavlink(Box::new(Framer::new())),
        };
        InputDecoder {
            spec,
            parser,
            partial: Vec::new(),
            overlong: false,
            stats: InputStats::default(),
        }
    }

    /// True while this input's GPS repeats a fix whose time does not advance.
    pub fn gps_frozen(&self) -> bool {
        matches!(&self.parser, Parser::Nmea(a) if a.gps_frozen())
    }

    /// Takes bytes received at `arrival_s` and appends the measurements they complete. A
    /// datagram ends its last line; no bytes, not a datagram, is a new stream (see
    /// [`crate::link::Chunk`]): what the old one left unfinished is dropped, counted malformed.
    pub fn feed(
        &mut self,
        arrival_s: f64,
        bytes: &[u8],
        datagram: bool,
        tuning: &Tuning,
        out: &mut Vec<Measurement>,
    ) {
        self.stats.bytes += bytes.len() as u64;
        if bytes.is_empty() && !datagram {
            return self.stream_restarted();
        }
        let first = out.len();
        if let Parser::Mavlink(framer) = &mut self.parser {
            if datagram {
                // Each datagram on its own, as the MAVLink links take them: a truncated frame
                // never holds up the next datagram's.
                **framer = Framer::new();
            }
            let (skipped, bad) = (framer.skipped_bytes, framer.bad_frames);
            framer.push(bytes);
            let mut frames = Vec::new();
            while let Some((_, msg, _)) = framer.next_message() {
                frames.push(msg);
            }
            // A run of garbage counts once, as a bad line does; each bad frame (checksum) once,
            // and each frame whose fields this dialect cannot decode once.
            self.stats.malformed += (framer.bad_frames - bad)
                + u64::from(framer.skipped_bytes > skipped)
                + framer.take_undecodable().len() as u64;
            for msg in frames {
                let mut readings = mavlink::decode(&msg, &self.spec.mounting.raw_imu);
                if let Some(kind) = imu_message_name(&msg) {
                    // Two IMUs interleaved would be one IMU jittering between two biases.
                    let chosen = *self.spec.mounting.imu_message.get_or_insert(kind);
                    if chosen != kind {
                        readings.retain(|r| {
                            !matches!(r, MavReading::Imu { .. } | MavReading::Mag { .. })
                        });
                    }
                }
                if readings.is_empty() {
                    self.stats.unused += 1;
                } else {
                    self.stats.used += 1;
                }
                for r in readings {
                    self.mavlink_reading(arrival_s, r, tuning, out);
                }
            }
        } else {
            let mut start = 0;
            for (i, b) in bytes.iter().enumerate() {
                if *b == b'\n' {
                    self.line(arrival_s, &bytes[start..i], tuning, out);
                    start = i + 1;
                }
            }
            self.append_partial(&bytes[start..]);
            // A datagram ends its line, an overlong one too: the next datagram starts afresh.
            if datagram && (!self.partial.is_empty() || self.overlong) {
                self.line(arrival_s, &[], tuning, out);
            }
        }
        // What the user said this input does not feed is dropped here, not counted as bad.
        let mut k = 0;
        out.retain(|m| {
            k += 1;
            k <= first || self.spec.feeds.contains(&m.sample.sensor())
        });
    }

    /// A line or frame cut off by its device going away is dropped, not glued to the first
    /// one of the new stream.
    fn stream_restarted(&mut self) {
        let cut = match &mut self.parser {
            Parser::Mavlink(framer) => {
                let cut = framer.buffered() > 0;
                **framer = Framer::new();
                cut
            }
            _ => !self.partial.is_empty(),
        };
        self.partial.clear();
        self.overlong = false;
        self.stats.malformed += u64::from(cut);
    }

    fn append_partial(&mut self, bytes: &[u8]) {
        if self.overlong {
            return;
        }
        self.partial.extend_from_slice(bytes);
        if self.partial.len() > MAX_LINE {
            self.partial.clear();
            self.overlong = true;
            self.stats.malformed += 1;
        }
    }

    /// A line ends: `tail` completes what was held.
    fn line(&mut self, t_s: f64, tail: &[u8], tuning: &Tuning, out: &mut Vec<Measurement>) {
        if std::mem::take(&mut self.overlong) {
            self.partial.clear();
            return;
        }
        self.append_partial(tail);
        if self.overlong {
            self.overlong = false;
            return;
        }
        let bytes = std::mem::take(&mut self.partial);
        let text = match std::str::from_utf8(&bytes) {
            Ok(t) => t.trim_end_matches('\r'),
            Err(_) => {
                self.stats.malformed += 1;
                return;
            }
        };
        if text.trim().is_empty() {
            return;
        }
        let used = match &mut self.parser {
            Parser::Nmea(a) => {
                a.gps_latency_s = tuning.gps_latency_s;
                match a.feed_line(t_s, text, out) {
                    Outcome::Used => Ok(true),
                    Outcome::Unused | Outcome::Repeated => Ok(false),
                    Outcome::Malformed(_) => Err(()),
                }
            }
            Parser::Tcm2 => match tcm2::decode(text) {
                // The compass itself says its heading is not to be trusted.
                Ok(r)
                    if r.error_flags.is_some_and(|e| {
                        e & (tcm2::ERR_DISTORTION | tcm2::ERR_MAGNETOMETER_RANGE) != 0
                    }) =>
                {
                    Err(())
                }
                Ok(r) => {
                    self.tcm2_reading(t_s, r, out);
                    Ok(true)
                }
                Err(e) => unused_or_bad(&e),
            },
            Parser::Line => match line::decode(text) {
                Ok(r) => {
                    self.line_reading(t_s, r, tuning, out);
                    Ok(true)
                }
                Err(e) => unused_or_bad(&e),
            },
            Parser::Mavlink(_) => unreachable!("MAVLink is framed, not split in lines"),
        };
        match used {
            Ok(true) => self.stats.used += 1,
            Ok(false) => self.stats.unused += 1,
            Err(()) => self.stats.malformed += 1,
        }
    }

    fn to_body(&self, v: [f64; 3]) -> Vector3<f64> {
        self.spec.mounting.axes * Vector3::from(v)
    }

    fn imu(&self, t_s: f64, gyro: [f64; 3], accel: [f64; 3]) -> Measurement {
        let m = &self.spec.mounting;
        Measurement {
            t_s,
            sample: Sample::Imu(ImuSample {
                gyro_rad_s: self.to_body(gyro) * m.gyro_scale,
                accel_m_s2: self.to_body(accel) * m.accel_scale,
            }),
        }
    }

    fn magnetometer(&self, t_s: f64, field: [f64; 3]) -> Measurement {
        Measurement {
            t_s,
            sample: Sample::Magnetometer(MagnetometerSample {
                field_body: self.to_body(self.spec.mounting.mag.apply(field)),
            }),
        }
    }

    fn depth(&self, t_s: f64, depth_m: f64) -> Measurement {
        Measurement {
            t_s,
            sample: Sample::Depth(DepthSample {
                depth_m: depth_m + self.spec.mounting.depth_offset_m,
            }),
        }
    }

    fn compass(
        &self,
        t_s: f64,
        heading_rad: f64,
        pitch: Option<f64>,
        roll: Option<f64>,
    ) -> Measurement {
        Measurement {
            t_s,
            sample: Sample::Compass(CompassSample {
                heading_rad: heading_rad + self.spec.mounting.heading_offset_rad,
                north: HeadingNorth::Compass,
                variation_rad: None,
                pitch_rad: pitch,
                roll_rad: roll,
            }),
        }
    }

    fn tcm2_reading(&self, t_s: f64, r: tcm2::Tcm2Reading, out: &mut Vec<Measurement>) {
        match (r.heading_mag_rad, r.field_ut) {
            (Some(h), _) => out.push(self.compass(t_s, h, r.pitch_rad, r.roll_rad)),
            // Heading output turned off: level the raw field with the filter's attitude.
            (None, Some(f)) => out.push(self.magnetometer(t_s, f)),
            (None, None) => {}
        }
    }

    fn line_reading(
        &self,
        t_s: f64,
        r: line::LineReading,
        tuning: &Tuning,
        out: &mut Vec<Measurement>,
    ) {
        use line::LineReading as L;
        out.push(match r {
            L::Imu {
                gyro_rad_s,
                accel_m_s2,
            } => self.imu(t_s, gyro_rad_s, accel_m_s2),
            L::Mag { field } => self.magnetometer(t_s, field),
            L::Depth { depth_m } => self.depth(t_s, depth_m),
            L::Pressure { abs_pa } => self.depth(t_s, pressure_depth(abs_pa, tuning)),
            L::Speed { speed_m_s } => Measurement {
                t_s,
                sample: Sample::WaterSpeed(WaterSpeedSample {
                    speed_m_s: speed_m_s * self.spec.mounting.speed_scale,
                }),
            },
            L::Heading { heading_mag_rad } => self.compass(t_s, heading_mag_rad, None, None),
        });
    }

    fn mavlink_reading(
        &self,
        t_s: f64,
        r: MavReading,
        tuning: &Tuning,
        out: &mut Vec<Measurement>,
    ) {
        match r {
            MavReading::Imu {
                gyro_rad_s,
                accel_m_s2,
            } => out.push(self.imu(t_s, gyro_rad_s, accel_m_s2)),
            MavReading::Mag { field_gauss } => out.push(self.magnetometer(t_s, field_gauss)),
            MavReading::Pressure {
                abs_pa, instance, ..
            } => {
                if instance == self.spec.mounting.pressure_instance {
                    out.push(self.depth(t_s, pressure_depth(abs_pa, tuning)));
                }
            }
            MavReading::Gps(fix) => out.push(Measurement {
                t_s: t_s - tuning.gps_latency_s,
                sample: Sample::Gps(fix),
            }),
            MavReading::WaterSpeed { speed_m_s } => out.push(Measurement {
                t_s,
                sample: Sample::WaterSpeed(WaterSpeedSample {
                    speed_m_s: speed_m_s * self.spec.mounting.speed_scale,
                }),
            }),
        }
    }
}

fn pressure_depth(abs_pa: f64, t: &Tuning) -> f64 {
    mavlink::depth_from_pressure_m(abs_pa, t.surface_pa, t.water_density_kg_m3)
}

/// `Ok(false)` for input that is well-formed but unused, `Err` for bad input.
fn unused_or_bad(e: &DecodeError) -> Result<bool, ()> {
    match e {
        DecodeError::Unused(_) => Ok(false),
        _ => Err(()),
    }
}
