//! The SANS line protocol: a plain CSV line per reading, for IMU boards and other sensors that
//! have no standard format of their own (a microcontroller printing what it reads). Its
//! stateless decoder ([`decode`]: a line in, a reading out), then what a line input makes of a
//! reading (`measure`: a measurement, mounted). PURE.
//!
//! # The protocol
//!
//! One reading per line of printable ASCII, ended by LF or CR LF. A line is a tag and its
//! values, separated by commas:
//!
//! ```text
//! [$]TAG,value,value,...[*HH]
//! ```
//!
//! | Line                         | Reading                                                  |
//! |------------------------------|----------------------------------------------------------|
//! | `IMU,gx,gy,gz,ax,ay,az`      | angular rate, rad/s, and specific force, m/s², sensor axes |
//! | `MAG,mx,my,mz`               | magnetic field, sensor axes, any one unit (µT usual)     |
//! | `DEPTH,depth_m`              | depth below the surface, m, positive down                |
//! | `PRESS,abs_pa`               | absolute pressure, Pa                                    |
//! | `SPEED,speed_m_s`            | speed through the water, m/s                             |
//! | `HDG,heading_deg`            | magnetic heading, degrees, clockwise from magnetic north |
//!
//! - The tag is case-insensitive (`imu`, `Imu` and `IMU` are the same) and made of letters,
//!   digits and `_`. A well-formed line with a tag not in the table is not an error: it is
//!   skipped (reported as not used), so a board may print more than SANS reads.
//! - Values are decimal numbers as C's `printf("%f")` or `"%g"` writes them (`-0.012`,
//!   `9.81`, `1.2e-3`); spaces around a value are ignored. Each tag takes exactly the number of
//!   values in the table. `nan` and `inf` are refused: a sensor with no reading sends no line.
//! - IMU: the gyro is the rotation rate about each sensor axis, right-handed; the specific
//!   force is what an accelerometer reads, f = a − g: at rest with the z axis pointing down it
//!   reads (0, 0, −9.81). Sensor axes are mapped to the body's with the mounting, in the
//!   configuration, not here.
//! - A checksum is optional: `*` followed by two hex digits (either case), the XOR of every
//!   byte before the `*`, not counting a leading `$`. With a checksum, a line corrupted on the
//!   wire is refused; without, it can only be refused when it no longer parses. A leading `$`
//!   is optional and means nothing else (it lets NMEA-minded code send these lines).
//! - A line starting with `#` is a comment, and a blank line is nothing: both are skipped.
//! - Nothing here judges whether a value is plausible (the estimator does, and counts).
//!
//! Examples:
//!
//! ```text
//! IMU,0.001,-0.002,0.0005,0.12,-0.03,-9.79
//! $MAG,21.5,-3.2,43.9*6D
//! depth,12.25
//! PRESS,225814.0
//! # board v2 started
//! ```

use super::decoder::{Tuning, Worth};
use super::mounting::Mounting;
use super::text::{finite, parse_hex_checksum, worth_of_error, xor_checksum, DecodeError};
use crate::measurement::Measurement;

const NAME: &str = "SANS line";

/// What one line said, in SI units (the magnetic field in the sender's unit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LineReading {
    /// Angular rate, rad/s, and specific force, m/s², sensor axes.
    Imu {
        gyro_rad_s: [f64; 3],
        accel_m_s2: [f64; 3],
    },
    /// Magnetic field, sensor axes, in the unit the sender uses (µT usual).
    Mag { field: [f64; 3] },
    /// Depth below the surface, m, positive down.
    Depth { depth_m: f64 },
    /// Absolute pressure, Pa.
    Pressure { abs_pa: f64 },
    /// Speed through the water, m/s.
    Speed { speed_m_s: f64 },
    /// Magnetic heading, rad, clockwise from magnetic north.
    Heading { heading_mag_rad: f64 },
}

/// Decodes one line (with or without its line ending).
pub fn decode(line: &str) -> Result<LineReading, DecodeError> {
    let line = line
        .trim_end_matches(['\r', '\n'])
        .trim_matches([' ', '\t']);
    if line.is_empty() {
        return Err(DecodeError::Unused("blank line".into()));
    }
    // Binary noise (a wrong baud rate, a board resetting) is not printable ASCII throughout.
    if !line
        .bytes()
        .all(|b| b.is_ascii_graphic() || b == b' ' || b == b'\t')
    {
        return Err(DecodeError::Syntax(NAME));
    }
    if line.starts_with('#') {
        return Err(DecodeError::Unused("comment".into()));
    }
    let unframed = line.strip_prefix('$').unwrap_or(line);
    let body = match unframed.split_once('*') {
        Some((body, given)) => {
            let given = parse_hex_checksum(given.trim()).ok_or(DecodeError::Syntax(NAME))?;
            let computed = xor_checksum(body.as_bytes());
            if computed != given {
                return Err(DecodeError::Checksum { computed, given });
            }
            body
        }
        None => unframed,
    };
    let mut fields = body.split(',');
    let tag = fields.next().unwrap_or("").trim();
    if tag.is_empty() || !tag.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
        return Err(DecodeError::Syntax(NAME));
    }
    let tag = tag.to_ascii_uppercase();
    let (name, count): (&'static str, usize) = match tag.as_str() {
        "IMU" => ("IMU", 6),
        "MAG" => ("MAG", 3),
        "DEPTH" => ("DEPTH", 1),
        "PRESS" => ("PRESS", 1),
        "SPEED" => ("SPEED", 1),
        "HDG" => ("HDG", 1),
        _ => return Err(DecodeError::Unused(tag)),
    };
    let mut v = [0.0; 6];
    let mut n = 0;
    for f in fields {
        if n == count {
            return Err(DecodeError::Field(name));
        }
        v[n] = finite(f).ok_or(DecodeError::Field(name))?;
        n += 1;
    }
    if n != count {
        return Err(DecodeError::Field(name));
    }
    Ok(match name {
        "IMU" => LineReading::Imu {
            gyro_rad_s: [v[0], v[1], v[2]],
            accel_m_s2: [v[3], v[4], v[5]],
        },
        "MAG" => LineReading::Mag {
            field: [v[0], v[1], v[2]],
        },
        "DEPTH" => LineReading::Depth { depth_m: v[0] },
        "PRESS" => LineReading::Pressure { abs_pa: v[0] },
        "SPEED" => LineReading::Speed { speed_m_s: v[0] },
        _ => LineReading::Heading {
            heading_mag_rad: v[0].to_radians(),
        },
    })
}

// ---- One input's lines to measurements -------------------------------------------------------

/// One line of a line-protocol input into its measurement, mounted; a pressure becomes a depth
/// with `tuning`'s water and air.
pub(super) fn measure(
    text: &str,
    t_s: f64,
    mounting: &Mounting,
    tuning: &Tuning,
    out: &mut Vec<Measurement>,
) -> Worth {
    use LineReading as L;
    let r = match decode(text) {
        Ok(r) => r,
        Err(e) => return worth_of_error(&e),
    };
    out.push(match r {
        L::Imu {
            gyro_rad_s,
            accel_m_s2,
        } => mounting.imu(t_s, gyro_rad_s, accel_m_s2),
        L::Mag { field } => mounting.magnetometer(t_s, field),
        L::Depth { depth_m } => mounting.depth(t_s, depth_m),
        L::Pressure { abs_pa } => mounting.depth(t_s, tuning.pressure_depth_m(abs_pa)),
        L::Speed { speed_m_s } => mounting.water_speed(t_s, speed_m_s),
        L::Heading { heading_mag_rad } => mounting.compass(t_s, heading_mag_rad, None, None),
    });
    Worth::Used
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_checksum(body: &str) -> String {
        let counted = body.strip_prefix('$').unwrap_or(body);
        format!("{body}*{:02X}", xor_checksum(counted.as_bytes()))
    }

    #[test]
    fn every_tag_decodes_in_si_units() {
        assert_eq!(
            decode("IMU,0.001,-0.002,0.0005,0.12,-0.03,-9.79\r\n"),
            Ok(LineReading::Imu {
                gyro_rad_s: [0.001, -0.002, 0.0005],
                accel_m_s2: [0.12, -0.03, -9.79],
            })
        );
        assert_eq!(
            decode("MAG,21.5,-3.2,43.9"),
            Ok(LineReading::Mag {
                field: [21.5, -3.2, 43.9]
            })
        );
        assert_eq!(
            decode("DEPTH,12.25\n"),
            Ok(LineReading::Depth { depth_m: 12.25 })
        );
        assert_eq!(
            decode("PRESS,225814.0"),
            Ok(LineReading::Pressure { abs_pa: 225814.0 })
        );
        assert_eq!(
            decode("SPEED,1.5e0"),
            Ok(LineReading::Speed { speed_m_s: 1.5 })
        );
        match decode("HDG,270").unwrap() {
            LineReading::Heading { heading_mag_rad } => {
                assert!((heading_mag_rad - 1.5 * std::f64::consts::PI).abs() < 1e-12)
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn tags_are_case_insensitive_and_dollar_and_spaces_are_optional() {
        let expect = Ok(LineReading::Depth { depth_m: 3.5 });
        assert_eq!(decode("depth,3.5"), expect);
        assert_eq!(decode("Depth, 3.5 "), expect);
        assert_eq!(decode("$DEPTH,3.5"), expect);
        assert_eq!(decode("  dEpTh,3.5\r\n"), expect);
    }

    #[test]
    fn checksums_are_verified_with_or_without_dollar() {
        // XOR of "MAG,21.5,-3.2,43.9" is 0x6D, the module doc's example.
        assert_eq!(
            decode("$MAG,21.5,-3.2,43.9*6D"),
            Ok(LineReading::Mag {
                field: [21.5, -3.2, 43.9]
            })
        );
        assert_eq!(
            decode("MAG,21.5,-3.2,43.9*6d\r\n"),
            decode("MAG,21.5,-3.2,43.9")
        );
        let good = with_checksum("IMU,0,0,0,0,0,-9.81");
        assert!(decode(&good).is_ok());
        let flipped = good.replace("-9.81", "-9.91");
        assert!(matches!(
            decode(&flipped),
            Err(DecodeError::Checksum { .. })
        ));
        assert_eq!(
            decode("DEPTH,1.0*00"),
            Err(DecodeError::Checksum {
                computed: xor_checksum(b"DEPTH,1.0"),
                given: 0
            })
        );
        // A checksum cut short or not hex.
        assert_eq!(decode("DEPTH,1.0*0"), Err(DecodeError::Syntax("SANS line")));
        assert_eq!(
            decode("DEPTH,1.0*G1"),
            Err(DecodeError::Syntax("SANS line"))
        );
        assert_eq!(decode("DEPTH,1.0*"), Err(DecodeError::Syntax("SANS line")));
    }

    #[test]
    fn comments_blank_lines_and_unknown_tags_are_unused() {
        assert_eq!(
            decode("# board v2 started\n"),
            Err(DecodeError::Unused("comment".into()))
        );
        assert_eq!(
            decode("\r\n"),
            Err(DecodeError::Unused("blank line".into()))
        );
        assert_eq!(decode("   "), Err(DecodeError::Unused("blank line".into())));
        assert_eq!(decode("bat,12.1"), Err(DecodeError::Unused("BAT".into())));
        assert_eq!(
            decode(&with_checksum("$TEMP_C,4.2")),
            Err(DecodeError::Unused("TEMP_C".into()))
        );
    }

    #[test]
    fn missing_extra_empty_and_non_numbers_are_field_errors() {
        // A truncated IMU line.
        assert_eq!(
            decode("IMU,0.001,-0.002,0.0005,0.12"),
            Err(DecodeError::Field("IMU"))
        );
        assert_eq!(
            decode("IMU,0,0,0,0,0,-9.81,7"),
            Err(DecodeError::Field("IMU"))
        );
        assert_eq!(decode("MAG,1,,3"), Err(DecodeError::Field("MAG")));
        assert_eq!(decode("DEPTH"), Err(DecodeError::Field("DEPTH")));
        assert_eq!(decode("DEPTH,"), Err(DecodeError::Field("DEPTH")));
        assert_eq!(decode("PRESS,1013.2hPa"), Err(DecodeError::Field("PRESS")));
        assert_eq!(decode("SPEED,0x10"), Err(DecodeError::Field("SPEED")));
        assert_eq!(decode("HDG,1,2"), Err(DecodeError::Field("HDG")));
        // Not finite.
        for bad in ["nan", "NaN", "inf", "-inf", "infinity", "1e400"] {
            assert_eq!(
                decode(&format!("DEPTH,{bad}")),
                Err(DecodeError::Field("DEPTH")),
                "{bad}"
            );
        }
        assert_eq!(
            decode("IMU,0,0,0,NaN,0,-9.81"),
            Err(DecodeError::Field("IMU"))
        );
    }

    #[test]
    fn binary_garbage_and_broken_framing_are_syntax_errors() {
        let noise =
            String::from_utf8_lossy(&[0xFF, 0x00, 0x13, 0x88, 0x49, 0x4D, 0x55]).into_owned();
        assert_eq!(decode(&noise), Err(DecodeError::Syntax("SANS line")));
        assert_eq!(decode("IMU\u{0},1"), Err(DecodeError::Syntax("SANS line")));
        assert_eq!(decode("DEPTH,1.5°"), Err(DecodeError::Syntax("SANS line")));
        assert_eq!(decode(",1.0,2.0"), Err(DecodeError::Syntax("SANS line")));
        assert_eq!(decode("$"), Err(DecodeError::Syntax("SANS line")));
        assert_eq!(decode("DE PTH,1"), Err(DecodeError::Syntax("SANS line")));
        assert_eq!(decode("IMU;1;2;3"), Err(DecodeError::Syntax("SANS line")));
    }

    #[test]
    fn values_are_not_judged() {
        // A negative depth (above the surface) and a heading past 360° decode.
        assert_eq!(decode("DEPTH,-2"), Ok(LineReading::Depth { depth_m: -2.0 }));
        assert!(decode("HDG,720").is_ok());
    }
}
