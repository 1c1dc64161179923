//! The `[[input]]` table of the config: what each key means and what values it takes, read into
//! an [`InputSpec`] (name, where the bytes come from, format, the sensors it feeds, the
//! [`Mounting`]). PURE. Every refusal is an [`InputError`] naming the input and the key.

use super::mavlink::IMU_MESSAGES;
use super::mounting::Mounting;
use crate::measurement::Sensor;
use crate::port::LinkSpec;
use nalgebra::Matrix3;

/// The formats an input can speak.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// NMEA 0183 sentences (GPS, heading, speed through water).
    Nmea,
    /// The TCM2 compass's own sentence.
    Tcm2,
    /// The CSV line protocol of [`super::line`].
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

    /// The sensors a format can measure, in the order they are counted.
    fn sensors(self) -> Vec<Sensor> {
        match self {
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

/// Every key an `[[input]]` table may have.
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

impl InputSpec {
    /// Reads one `[[input]]` table; `index` names it when it has no name. The keys are checked
    /// in a fixed order (unknown keys, url, format, use, the mounting), so the first problem of
    /// a table is the one reported.
    pub fn from_toml(index: usize, t: &toml::Table) -> Result<InputSpec, InputError> {
        let name = name_of(index, t)?;
        let table = Table { input: &name, t };
        table.only_known_keys()?;
        let url_text = table.string("url")?.ok_or_else(|| {
            table.err("url is missing (serial:DEVICE:BAUD, udpin:ADDR:PORT, tcpout:HOST:PORT, tcpin:ADDR:PORT, link:N)".into())
        })?;
        let format = table.format()?;
        let url = table.source(url_text, format)?;
        let feeds = table.feeds(format)?;
        let mounting = table.mounting()?;
        Ok(InputSpec {
            name,
            url,
            format,
            feeds,
            mounting,
            table: t.clone(),
        })
    }
}

/// The `name` key, or `input<N>` (N from 1) without one.
fn name_of(index: usize, t: &toml::Table) -> Result<String, InputError> {
    match t.get("name") {
        Some(toml::Value::String(s)) if !s.is_empty() => Ok(s.clone()),
        Some(_) => Err(InputError {
            input: format!("#{}", index + 1),
            why: "name must be a non-empty string".into(),
        }),
        None => Ok(format!("input{}", index + 1)),
    }
}

/// One table being read, with the name its errors carry.
struct Table<'a> {
    input: &'a str,
    t: &'a toml::Table,
}

impl<'a> Table<'a> {
    fn err(&self, why: String) -> InputError {
        InputError {
            input: self.input.to_string(),
            why,
        }
    }

    fn only_known_keys(&self) -> Result<(), InputError> {
        match self.t.keys().find(|k| !KEYS.contains(&k.as_str())) {
            Some(k) => Err(self.err(format!("unknown key '{k}' (known: {})", KEYS.join(", ")))),
            None => Ok(()),
        }
    }

    fn string(&self, key: &str) -> Result<Option<&'a str>, InputError> {
        match self.t.get(key) {
            None => Ok(None),
            Some(toml::Value::String(s)) => Ok(Some(s.as_str())),
            Some(_) => Err(self.err(format!("{key} must be a string"))),
        }
    }

    /// A finite number (an integer is taken as one), `default` without the key.
    fn number(&self, key: &str, default: f64) -> Result<f64, InputError> {
        let v = match self.t.get(key) {
            None => return Ok(default),
            Some(toml::Value::Float(f)) => *f,
            Some(toml::Value::Integer(i)) => *i as f64,
            Some(_) => return Err(self.err(format!("{key} must be a number"))),
        };
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(format!("{key} must be finite")))
        }
    }

    /// An array of finite numbers; `key` names it in the error.
    fn numbers(&self, v: &toml::Value, key: &str) -> Result<Vec<f64>, InputError> {
        let bad = || self.err(format!("{key} must be an array of numbers"));
        v.as_array()
            .ok_or_else(bad)?
            .iter()
            .map(|x| match x {
                toml::Value::Float(f) if f.is_finite() => Ok(*f),
                toml::Value::Integer(i) => Ok(*i as f64),
                _ => Err(bad()),
            })
            .collect()
    }

    fn format(&self) -> Result<Format, InputError> {
        let name = self
            .string("format")?
            .ok_or_else(|| self.err(format!("format is missing ({})", Format::NAMES)))?;
        Format::parse(name)
            .ok_or_else(|| self.err(format!("unknown format '{name}' ({})", Format::NAMES)))
    }

    /// `link:N` (MAVLink only), or a port's URL that receives (not udpout).
    fn source(&self, url_text: &str, format: Format) -> Result<Source, InputError> {
        if let Some(n) = url_text.strip_prefix("link:") {
            let n: usize = n.parse().map_err(|_| {
                self.err(format!(
                    "'{url_text}': link:N takes the number of a --link, from 0"
                ))
            })?;
            if format != Format::Mavlink {
                return Err(self.err("link:N carries MAVLink: use format = \"mavlink\"".into()));
            }
            return Ok(Source::Link(n));
        }
        let u: LinkSpec = url_text
            .parse()
            .map_err(|e: crate::port::LinkError| self.err(e.to_string()))?;
        if matches!(u, LinkSpec::UdpOut(_)) {
            return Err(self.err(
                "udpout sends; a sensor input listens: use udpin:ADDR:PORT (NMEA over UDP is usually port 10110)".into(),
            ));
        }
        Ok(Source::Url(u))
    }

    /// `use`: the sensors fed, each one the format can give; all of them without the key.
    fn feeds(&self, format: Format) -> Result<Vec<Sensor>, InputError> {
        let possible = format.sensors();
        let Some(v) = self.t.get("use") else {
            return Ok(possible);
        };
        let list = v
            .as_array()
            .ok_or_else(|| self.err("use must be an array of sensor names".into()))?;
        let mut feeds = Vec::new();
        for x in list {
            let s = x.as_str().and_then(sensor_by_name).ok_or_else(|| {
                self.err(format!(
                    "use: '{x}' is not a sensor (imu, compass, water_speed, depth, gps)"
                ))
            })?;
            if !possible.contains(&s) {
                return Err(self.err(format!(
                    "use: a {} input gives no {}",
                    format.name(),
                    s.name()
                )));
            }
            feeds.push(s);
        }
        if feeds.is_empty() {
            return Err(self.err("use is empty: the input would feed nothing".into()));
        }
        Ok(feeds)
    }

    /// The keys of [`Mounting`], each checked.
    fn mounting(&self) -> Result<Mounting, InputError> {
        let mut m = Mounting::default();
        if let Some(v) = self.t.get("axes") {
            m.axes = parse_axes(v).map_err(|why| self.err(format!("axes: {why}")))?;
        }
        m.heading_offset_rad = self.number("heading_offset_deg", 0.0)?.to_radians();
        m.speed_scale = self.number("speed_scale", 1.0)?;
        m.depth_offset_m = self.number("depth_offset_m", 0.0)?;
        m.gyro_scale = self.number("gyro_scale", 1.0)?;
        m.accel_scale = self.number("accel_scale", 1.0)?;
        for (key, v) in [
            ("speed_scale", m.speed_scale),
            ("gyro_scale", m.gyro_scale),
            ("accel_scale", m.accel_scale),
        ] {
            if !(v > 0.0 && v <= 10.0) {
                return Err(self.err(format!("{key} {v} is not in (0, 10]")));
            }
        }
        self.mag_calibration(&mut m)?;
        let d = m.raw_imu;
        m.raw_imu.gyro_rad_s_per_count =
            self.number("raw_gyro_rad_s_per_count", d.gyro_rad_s_per_count)?;
        m.raw_imu.accel_m_s2_per_count =
            self.number("raw_accel_m_s2_per_count", d.accel_m_s2_per_count)?;
        m.raw_imu.mag_gauss_per_count =
            self.number("raw_mag_gauss_per_count", d.mag_gauss_per_count)?;
        let instance = self.number("pressure_instance", 0.0)?;
        if ![0.0, 1.0, 2.0].contains(&instance) {
            return Err(
                self.err("pressure_instance must be 0, 1 or 2 (SCALED_PRESSURE, 2, 3)".into())
            );
        }
        m.pressure_instance = instance as u8;
        m.imu_message = self.imu_message()?;
        Ok(m)
    }

    /// `hard_iron` (3 numbers) and `soft_iron` (3 rows of 3), as `sans calibrate mag` writes
    /// them.
    fn mag_calibration(&self, m: &mut Mounting) -> Result<(), InputError> {
        if let Some(v) = self.t.get("hard_iron") {
            let h = self.numbers(v, "hard_iron")?;
            m.mag.hard_iron = h
                .try_into()
                .map_err(|_| self.err("hard_iron must have 3 numbers".into()))?;
        }
        if let Some(v) = self.t.get("soft_iron") {
            let bad = || self.err("soft_iron must be 3 rows of 3 numbers".into());
            let rows = v.as_array().ok_or_else(bad)?;
            if rows.len() != 3 {
                return Err(bad());
            }
            for (i, row) in rows.iter().enumerate() {
                let r = self.numbers(row, "soft_iron")?;
                m.mag.soft_iron[i] = r.try_into().map_err(|_| bad())?;
            }
        }
        Ok(())
    }

    fn imu_message(&self) -> Result<Option<&'static str>, InputError> {
        let Some(name) = self.string("imu_message")? else {
            return Ok(None);
        };
        IMU_MESSAGES
            .iter()
            .find(|x| **x == name)
            .copied()
            .map(Some)
            .ok_or_else(|| {
                self.err(format!(
                    "imu_message '{name}' is not one of {}",
                    IMU_MESSAGES.join(", ")
                ))
            })
    }
}

fn sensor_by_name(s: &str) -> Option<Sensor> {
    Sensor::ALL.into_iter().find(|x| x.name() == s)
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

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<InputSpec, String> {
        let t: toml::Table = text.parse().expect("test TOML");
        InputSpec::from_toml(2, &t).map_err(|e| e.to_string())
    }

    #[test]
    fn a_full_table_is_read_key_by_key() {
        let s = read(
            r#"name = "imu"
            url = "serial:/dev/ttyUSB1:115200"
            format = "mavlink"
            use = ["imu", "depth"]
            axes = ["y", "x", "-z"]
            heading_offset_deg = 90
            speed_scale = 1.5
            depth_offset_m = -0.25
            gyro_scale = 1.01
            accel_scale = 0.99
            hard_iron = [1, -2, 3.5]
            soft_iron = [[1.1, 0, 0], [0, 0.9, 0], [0, 0, 1]]
            raw_gyro_rad_s_per_count = 0.001
            raw_accel_m_s2_per_count = 0.002
            raw_mag_gauss_per_count = 0.003
            pressure_instance = 1
            imu_message = "SCALED_IMU2""#,
        )
        .unwrap();
        assert_eq!(s.name, "imu");
        assert_eq!(s.url.to_string(), "serial:/dev/ttyUSB1:115200");
        assert_eq!(s.format, Format::Mavlink);
        assert_eq!(s.feeds, [Sensor::Imu, Sensor::Depth]);
        let m = &s.mounting;
        // Sensor x along body y, sensor y along body x, sensor z up: body = axes · sensor.
        assert_eq!(
            m.axes,
            Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
        );
        assert_eq!(m.heading_offset_rad, 90f64.to_radians());
        assert_eq!((m.speed_scale, m.depth_offset_m), (1.5, -0.25));
        assert_eq!((m.gyro_scale, m.accel_scale), (1.01, 0.99));
        assert_eq!(m.mag.hard_iron, [1.0, -2.0, 3.5]);
        assert_eq!(m.mag.soft_iron[0], [1.1, 0.0, 0.0]);
        assert_eq!(m.mag.soft_iron[1], [0.0, 0.9, 0.0]);
        assert_eq!(m.raw_imu.gyro_rad_s_per_count, 0.001);
        assert_eq!(m.raw_imu.accel_m_s2_per_count, 0.002);
        assert_eq!(m.raw_imu.mag_gauss_per_count, 0.003);
        assert_eq!(m.pressure_instance, 1);
        assert_eq!(m.imu_message, Some("SCALED_IMU2"));
        // The least a table needs: the defaults, every sensor of the format, a name of its own.
        let s = read("url = \"link:0\"\nformat = \"mavlink\"").unwrap();
        assert_eq!(s.name, "input3");
        assert_eq!(s.url, Source::Link(0));
        assert_eq!(s.feeds, Format::Mavlink.sensors());
        assert_eq!(s.mounting, Mounting::default());
    }

    #[test]
    fn every_refusal_names_the_input_and_the_key_and_the_first_problem_wins() {
        let nmea = "url = \"udpin:0.0.0.0:10110\"\nformat = \"nmea\"\n";
        let cases: &[(&str, &str)] = &[
            ("name = \"\"", "input '#3': name must be a non-empty string"),
            // An unknown key is reported before a missing url.
            (
                "name = \"g\"\nbaud = 4800",
                "input 'g': unknown key 'baud' (known: name, url, format, use, axes, heading_offset_deg, speed_scale, depth_offset_m, gyro_scale, accel_scale, hard_iron, soft_iron, raw_gyro_rad_s_per_count, raw_accel_m_s2_per_count, raw_mag_gauss_per_count, pressure_instance, imu_message)",
            ),
            (
                "format = \"nmea\"",
                "input 'input3': url is missing (serial:DEVICE:BAUD, udpin:ADDR:PORT, tcpout:HOST:PORT, tcpin:ADDR:PORT, link:N)",
            ),
            ("url = 5", "input 'input3': url must be a string"),
            // The url is read before the format, parsed after it.
            (
                "url = \"nonsense\"",
                "input 'input3': format is missing (nmea, tcm2, line, mavlink)",
            ),
            (
                "url = \"link:0\"\nformat = \"sirf\"",
                "input 'input3': unknown format 'sirf' (nmea, tcm2, line, mavlink)",
            ),
            (
                "url = \"link:x\"\nformat = \"mavlink\"",
                "input 'input3': 'link:x': link:N takes the number of a --link, from 0",
            ),
            (
                "url = \"link:0\"\nformat = \"nmea\"",
                "input 'input3': link:N carries MAVLink: use format = \"mavlink\"",
            ),
            (
                "url = \"udpout:1.2.3.4:5\"\nformat = \"nmea\"",
                "input 'input3': udpout sends; a sensor input listens: use udpin:ADDR:PORT (NMEA over UDP is usually port 10110)",
            ),
            (
                "url = \"serial:/dev/x\"\nformat = \"nmea\"",
                "input 'input3': link 'serial:/dev/x': expected serial:DEVICE:BAUD",
            ),
            (
                "use = [\"imu\"]",
                "input 'input3': use: a nmea input gives no imu",
            ),
            (
                "use = [\"sonar\"]",
                "input 'input3': use: '\"sonar\"' is not a sensor (imu, compass, water_speed, depth, gps)",
            ),
            ("use = []", "input 'input3': use is empty: the input would feed nothing"),
            ("use = \"gps\"", "input 'input3': use must be an array of sensor names"),
            (
                "axes = [\"x\", \"y\", \"-z\"]",
                "input 'input3': axes: the mapping is a reflection (left-handed); check the signs",
            ),
            (
                "axes = [\"x\", \"x\", \"z\"]",
                "input 'input3': axes: two sensor axes along body x",
            ),
            ("axes = [\"x\", \"w\", \"z\"]", "input 'input3': axes: 'w' is not an axis"),
            ("speed_scale = \"1\"", "input 'input3': speed_scale must be a number"),
            ("depth_offset_m = nan", "input 'input3': depth_offset_m must be finite"),
            ("gyro_scale = 0", "input 'input3': gyro_scale 0 is not in (0, 10]"),
            ("accel_scale = 11", "input 'input3': accel_scale 11 is not in (0, 10]"),
            // The scales are read before any is checked: a bad number wins over a bad range.
            (
                "speed_scale = 0\naccel_scale = true",
                "input 'input3': accel_scale must be a number",
            ),
            ("hard_iron = [1, 2]", "input 'input3': hard_iron must have 3 numbers"),
            ("hard_iron = [1, 2, nan]", "input 'input3': hard_iron must be an array of numbers"),
            (
                "soft_iron = [[1, 0, 0], [0, 1, 0]]",
                "input 'input3': soft_iron must be 3 rows of 3 numbers",
            ),
            (
                "soft_iron = [[1, 0, 0], [0, 1], [0, 0, 1]]",
                "input 'input3': soft_iron must be 3 rows of 3 numbers",
            ),
            (
                "raw_mag_gauss_per_count = inf",
                "input 'input3': raw_mag_gauss_per_count must be finite",
            ),
            (
                "pressure_instance = 3",
                "input 'input3': pressure_instance must be 0, 1 or 2 (SCALED_PRESSURE, 2, 3)",
            ),
            (
                "imu_message = \"ATTITUDE\"",
                "input 'input3': imu_message 'ATTITUDE' is not one of HIGHRES_IMU, SCALED_IMU, SCALED_IMU2, SCALED_IMU3, RAW_IMU",
            ),
        ];
        for (extra, want) in cases {
            // The url and format come first unless the case sets its own.
            let text =
                if extra.contains("url") || extra.contains("format") || extra.contains("name") {
                    extra.to_string()
                } else {
                    format!("{nmea}{extra}")
                };
            assert_eq!(read(&text).unwrap_err(), *want, "{text}");
        }
    }
}
