//! The PNI (formerly Precision Navigation) TCM2 compass's standard output sentence: its
//! stateless decoder ([`decode`]: a line in, a reading out), then what a TCM2 input makes of a
//! reading (`measure`: a heading, or the raw field, mounted). PURE.
//!
//! # The format, and where it comes from
//!
//! From the *TCM2.5 & TCM2.6 User Manual* (PNI Sensor Corporation, DOC#1009269 r11), sections
//! "TCM2.5/2.6 Standard Output", "Error Codes", "Pitch and Roll" and "c? (Compass Update)". PNI's
//! TCM2.6 datasheet (2009) says the 2.6 uses the RS-232 protocol of the 2.5 and claims
//! "protocol compatibility with existing systems". The original Precision Navigation TCM2
//! manual was not found; this is the same family's sentence, as its later manual gives it.
//!
//! ```text
//! $C<compass>P<pitch>R<roll>X<Bx>Y<By>Z<Bz>T<temp>E<error code>*<checksum><cr><lf>
//! $C328.3P28.4R-12.4X55.11Y12.33Z-18.43T22.3E001*29      the manual's example (checksum ours)
//! $C328.3T22.3*2E                                         only what is enabled is sent
//! ```
//!
//! - Each field is a letter followed by a decimal number (a `-` sign when negative); a field not
//!   enabled in the compass's configuration is left out of the sentence altogether.
//! - `C`: compass heading, degrees, 0 to 359.9, "true or magnetic, depending on configuration".
//!   This decoder takes it as magnetic: SANS applies the variation itself, so the compass must
//!   be left without a declination. The compass can also be set to mils (`uc=`); this decoder
//!   assumes degrees (a heading in mils would read as an absurd number of degrees, which the
//!   estimator rejects).
//! - `P`, `R`: pitch and roll, degrees. The manual: "a positive pitch is when the front edge of
//!   the board is rotated upward and a positive roll is when the right edge of the board is
//!   rotated downward" — SANS's own conventions (nose up, right side down positive), so they
//!   are taken over with no change of sign.
//! - `X`, `Y`, `Z`: the magnetic field along the compass's own three axes, µT in the manual's
//!   example (Bx = 55.11 µT). This decoder takes them as a group: all three, or none.
//! - `T`: temperature, "°F/°C depending on configuration"; this decoder assumes °C.
//! - `E`: present only when an error condition exists, right before the checksum: three hex
//!   digits, one bit per condition ([`ERR_INCLINOMETER_RANGE`], [`ERR_MAGNETOMETER_RANGE`],
//!   ...). The manual's example shows `E001`, "Distortion flag is raised – magnetic anomaly
//!   nearby", a bit its table of bits lists as reserved; it is kept as [`ERR_DISTORTION`].
//! - Checksum: "the result of XOR'ing the ASCII bytes between the '$' and '*' characters",
//!   two hex digits, most significant first (the same as NMEA 0183).
//!
//! A sentence without `*checksum` is accepted: the compass leaves it out in some
//! configurations (the manual shows the compass-only answer in mils without one). Such a
//! sentence cannot be told from one cut short at a field boundary; a checksum, when the
//! compass is set to send one, is always verified.
//!
//! The `:` prompt the compass prints after answering a query, and a blank line, are
//! [`DecodeError::Unused`].

use super::decoder::Worth;
use super::mounting::Mounting;
use super::text::{finite, parse_hex_checksum, worth_of_error, xor_checksum, DecodeError};
use crate::measurement::Measurement;

/// Error bit: the magnetic distortion flag (the manual's example `E001`).
pub const ERR_DISTORTION: u16 = 0x001;
/// Error bit: the inclinometer is out of range; heading and tilt should be disregarded.
pub const ERR_INCLINOMETER_RANGE: u16 = 0x002;
/// Error bit: the field exceeds the magnetometer's range on one of its axes.
pub const ERR_MAGNETOMETER_RANGE: u16 = 0x004;
/// Error bit: a command was invalid or is not supported by this compass.
pub const ERR_COMMAND_INVALID: u16 = 0x010;
/// Error bit: a command's parameter was invalid or out of range.
pub const ERR_PARAMETER_INVALID: u16 = 0x040;
/// Error bit: the compass's EEPROM 2 is corrupted.
pub const ERR_EEPROM2: u16 = 0x400;
/// Error bit: the compass's EEPROM 1 is corrupted.
pub const ERR_EEPROM1: u16 = 0x800;

const NAME: &str = "TCM2";

/// What one TCM2 sentence said; a field the compass is configured not to send is `None`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Tcm2Reading {
    /// Magnetic heading, rad, clockwise from magnetic north, as the compass computed it
    /// (tilt-compensated by the compass, before any deviation correction).
    pub heading_mag_rad: Option<f64>,
    /// Pitch, rad, nose (the board's front edge) up positive.
    pub pitch_rad: Option<f64>,
    /// Roll, rad, right side down positive.
    pub roll_rad: Option<f64>,
    /// Magnetic field (X, Y, Z), µT, in the compass's own axes (map them to body axes with
    /// the mounting).
    pub field_ut: Option<[f64; 3]>,
    /// Temperature of the compass, °C.
    pub temperature_c: Option<f64>,
    /// The error code's bits (`ERR_*`), when the compass sends one.
    pub error_flags: Option<u16>,
}

/// Decodes one TCM2 standard output sentence (with or without its line ending).
pub fn decode(line: &str) -> Result<Tcm2Reading, DecodeError> {
    fields(body(line)?)
}

/// The sentence's fields (between `$` and `*`), its checksum checked when it has one; a line
/// that is empty, the prompt, not printable or not a sentence refused.
fn body(line: &str) -> Result<&str, DecodeError> {
    let line = line.trim_end_matches(['\r', '\n']).trim();
    if line.is_empty() {
        return Err(DecodeError::Unused("empty line".into()));
    }
    if line == ":" {
        return Err(DecodeError::Unused("TCM2 prompt".into()));
    }
    // Binary noise on the port (a baud-rate mismatch) is never printable ASCII throughout.
    if !line.bytes().all(|b| b.is_ascii_graphic()) {
        return Err(DecodeError::Syntax(NAME));
    }
    let Some(rest) = line.strip_prefix('$') else {
        return Err(DecodeError::Syntax(NAME));
    };
    let body = match rest.split_once('*') {
        Some((body, given)) => {
            let given = parse_hex_checksum(given).ok_or(DecodeError::Syntax(NAME))?;
            let computed = xor_checksum(body.as_bytes());
            if computed != given {
                return Err(DecodeError::Checksum { computed, given });
            }
            body
        }
        None => rest,
    };
    if body.is_empty() {
        return Err(DecodeError::Syntax(NAME));
    }
    Ok(body)
}

/// The fields of a sentence's body: each a letter and a decimal number, at most once, the
/// error code (hex) last; angles to radians, the field all three axes or none.
fn fields(body: &str) -> Result<Tcm2Reading, DecodeError> {
    let mut r = Tcm2Reading::default();
    let (mut x, mut y, mut z) = (None, None, None);
    let mut rest = body;
    while let Some(letter) = rest.chars().next() {
        rest = &rest[1..];
        if letter == 'E' {
            // The error code is hex (its digits include letters) and comes last.
            if r.error_flags.is_some() {
                return Err(DecodeError::Syntax(NAME));
            }
            let code = rest;
            rest = "";
            if code.is_empty() || code.len() > 4 || !code.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(DecodeError::Field("TCM2 E"));
            }
            r.error_flags = u16::from_str_radix(code, 16).ok();
            continue;
        }
        let end = rest
            .find(|c: char| c.is_ascii_alphabetic())
            .unwrap_or(rest.len());
        let (text, after) = rest.split_at(end);
        rest = after;
        let (slot, field): (&mut Option<f64>, &'static str) = match letter {
            'C' => (&mut r.heading_mag_rad, "TCM2 C"),
            'P' => (&mut r.pitch_rad, "TCM2 P"),
            'R' => (&mut r.roll_rad, "TCM2 R"),
            'X' => (&mut x, "TCM2 X"),
            'Y' => (&mut y, "TCM2 Y"),
            'Z' => (&mut z, "TCM2 Z"),
            'T' => (&mut r.temperature_c, "TCM2 T"),
            // A letter the TCM2 never sends, or a field after the error code: not a TCM2
            // sentence (an NMEA one from the compass in its other mode, or noise).
            _ => return Err(DecodeError::Syntax(NAME)),
        };
        if slot.is_some() {
            return Err(DecodeError::Syntax(NAME));
        }
        if !is_decimal(text) {
            return Err(DecodeError::Field(field));
        }
        *slot = Some(finite(text).ok_or(DecodeError::Field(field))?);
    }
    r.heading_mag_rad = r.heading_mag_rad.map(f64::to_radians);
    r.pitch_rad = r.pitch_rad.map(f64::to_radians);
    r.roll_rad = r.roll_rad.map(f64::to_radians);
    r.field_ut = match (x, y, z) {
        (Some(x), Some(y), Some(z)) => Some([x, y, z]),
        (None, None, None) => None,
        _ => return Err(DecodeError::Field("TCM2 X/Y/Z")),
    };
    Ok(r)
}

/// A number as the TCM2 writes it: an optional sign, digits, an optional fraction. Stricter
/// than `f64::from_str`, which would take "inf" or "1e5" (letters that start fields here).
fn is_decimal(s: &str) -> bool {
    let digits = s.strip_prefix(['-', '+']).unwrap_or(s);
    let (int, frac) = digits.split_once('.').unwrap_or((digits, ""));
    !(int.is_empty() && frac.is_empty())
        && int.bytes().all(|b| b.is_ascii_digit())
        && frac.bytes().all(|b| b.is_ascii_digit())
}

// ---- One input's TCM2 lines to measurements --------------------------------------------------

/// One line of a TCM2 input into its measurement: the compass's heading (with its pitch and
/// roll) when it sends one, else its raw field for the filter to level. A sentence whose error
/// code says the heading is not to be trusted (magnetic distortion, field out of range) is
/// malformed input, not a heading.
pub(super) fn measure(
    text: &str,
    t_s: f64,
    mounting: &Mounting,
    out: &mut Vec<Measurement>,
) -> Worth {
    match decode(text) {
        Ok(r)
            if r.error_flags
                .is_some_and(|e| e & (ERR_DISTORTION | ERR_MAGNETOMETER_RANGE) != 0) =>
        {
            Worth::Malformed
        }
        Ok(r) => {
            match (r.heading_mag_rad, r.field_ut) {
                (Some(h), _) => out.push(mounting.compass(t_s, h, r.pitch_rad, r.roll_rad)),
                // Heading output turned off: level the raw field with the filter's attitude.
                (None, Some(f)) => out.push(mounting.magnetometer(t_s, f)),
                (None, None) => {}
            }
            Worth::Used
        }
        Err(e) => worth_of_error(&e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Appends the checksum to a sentence written without one.
    fn with_checksum(body: &str) -> String {
        format!("{body}*{:02X}", xor_checksum(&body.as_bytes()[1..]))
    }

    fn close(a: Option<f64>, deg: f64) -> bool {
        a.is_some_and(|a| (a - deg.to_radians()).abs() < 1e-12)
    }

    #[test]
    fn the_manuals_full_sentence_decodes_in_si_units_and_our_signs() {
        // The manual's example, with the checksum it would carry (XOR = 0x29).
        let r = decode("$C328.3P28.4R-12.4X55.11Y12.33Z-18.43T22.3E001*29\r\n").unwrap();
        assert!(close(r.heading_mag_rad, 328.3));
        // Front edge up and right edge down are positive on the TCM2 as in SANS: no flip.
        assert!(close(r.pitch_rad, 28.4));
        assert!(close(r.roll_rad, -12.4));
        assert_eq!(r.field_ut, Some([55.11, 12.33, -18.43]));
        assert_eq!(r.temperature_c, Some(22.3));
        assert_eq!(r.error_flags, Some(ERR_DISTORTION));
    }

    #[test]
    fn the_sentence_of_the_brief_with_its_true_checksum() {
        // "$C328.3P28.4R12.4X55.11Y12.33Z-18.43T22.3": XOR of the body is 0x70, not 0x3B.
        let r = decode("$C328.3P28.4R12.4X55.11Y12.33Z-18.43T22.3*70").unwrap();
        assert!(close(r.roll_rad, 12.4));
        assert_eq!(r.error_flags, None);
        assert_eq!(
            decode("$C328.3P28.4R12.4X55.11Y12.33Z-18.43T22.3*3B"),
            Err(DecodeError::Checksum {
                computed: 0x70,
                given: 0x3B
            })
        );
    }

    #[test]
    fn fields_left_out_by_the_configuration_are_none() {
        let r = decode("$C328.3T22.3*2E").unwrap();
        assert!(close(r.heading_mag_rad, 328.3));
        assert_eq!(r.temperature_c, Some(22.3));
        assert_eq!((r.pitch_rad, r.roll_rad, r.field_ut), (None, None, None));
        // Tilt only, with a lower-case checksum, and a + sign.
        let s = with_checksum("$P-5.0R+3");
        let (body, cs) = s.split_once('*').unwrap();
        let r = decode(&format!("{body}*{}", cs.to_lowercase())).unwrap();
        assert!(close(r.pitch_rad, -5.0) && close(r.roll_rad, 3.0));
        assert_eq!(r.heading_mag_rad, None);
    }

    #[test]
    fn a_sentence_without_checksum_is_accepted() {
        let r = decode("$C4.5P-0.5R1.0\n").unwrap();
        assert!(close(r.heading_mag_rad, 4.5));
        assert!(close(r.pitch_rad, -0.5));
        assert!(close(r.roll_rad, 1.0));
    }

    #[test]
    fn error_codes_are_hex_bits() {
        let r = decode(&with_checksum("$C10.0E006")).unwrap();
        assert_eq!(
            r.error_flags,
            Some(ERR_INCLINOMETER_RANGE | ERR_MAGNETOMETER_RANGE)
        );
        let r = decode(&with_checksum("$C10.0EC00")).unwrap();
        assert_eq!(r.error_flags, Some(ERR_EEPROM1 | ERR_EEPROM2));
        assert_eq!(
            decode(&with_checksum("$C10.0E0G1")),
            Err(DecodeError::Field("TCM2 E"))
        );
        assert_eq!(
            decode(&with_checksum("$C10.0E")),
            Err(DecodeError::Field("TCM2 E"))
        );
        assert_eq!(
            decode(&with_checksum("$C10.0E12345")),
            Err(DecodeError::Field("TCM2 E"))
        );
    }

    #[test]
    fn bad_checksums_garbage_and_truncation_are_refused() {
        let good = with_checksum("$C328.3P28.4R-12.4");
        assert!(decode(&good).is_ok());
        let corrupted = good.replace("328.3", "329.3");
        assert!(matches!(
            decode(&corrupted),
            Err(DecodeError::Checksum { .. })
        ));
        // Binary noise (bytes of a wrong baud rate), a NUL, non-ASCII.
        let noise = String::from_utf8_lossy(&[0x24, 0xC3, 0x9F, 0x01, 0x7F, 0x43]).into_owned();
        assert_eq!(decode(&noise), Err(DecodeError::Syntax("TCM2")));
        assert_eq!(decode("$C32\u{0}8.3"), Err(DecodeError::Syntax("TCM2")));
        assert_eq!(decode("$C328.3°"), Err(DecodeError::Syntax("TCM2")));
        // Cut short in the checksum, or before any field.
        assert_eq!(
            decode(&good[..good.len() - 1]),
            Err(DecodeError::Syntax("TCM2"))
        );
        assert_eq!(decode("$"), Err(DecodeError::Syntax("TCM2")));
        assert_eq!(decode("$*00"), Err(DecodeError::Syntax("TCM2")));
        // Cut at the start: no '$'.
        assert_eq!(decode("328.3P28.4"), Err(DecodeError::Syntax("TCM2")));
        // The compass in its NMEA mode, or a letter the TCM2 never sends.
        assert_eq!(
            decode(&with_checksum("$HCHDM,182.3,M")),
            Err(DecodeError::Syntax("TCM2"))
        );
        assert_eq!(
            decode(&with_checksum("$C1.0Q2.0")),
            Err(DecodeError::Syntax("TCM2"))
        );
        // A field twice, a field after the error code, lower-case letters.
        assert_eq!(
            decode(&with_checksum("$C1.0C2.0")),
            Err(DecodeError::Syntax("TCM2"))
        );
        assert_eq!(
            decode(&with_checksum("$c1.0")),
            Err(DecodeError::Syntax("TCM2"))
        );
    }

    #[test]
    fn empty_or_malformed_numbers_are_field_errors() {
        assert_eq!(
            decode(&with_checksum("$C328.3PR1.0")),
            Err(DecodeError::Field("TCM2 P"))
        );
        assert_eq!(
            decode(&with_checksum("$C3.2.1")),
            Err(DecodeError::Field("TCM2 C"))
        );
        assert_eq!(
            decode(&with_checksum("$C-")),
            Err(DecodeError::Field("TCM2 C"))
        );
        assert_eq!(
            decode(&with_checksum("$T.")),
            Err(DecodeError::Field("TCM2 T"))
        );
        // NaN and infinities cannot be written: letters end the number, leaving it empty.
        assert_eq!(
            decode(&with_checksum("$Cnan")),
            Err(DecodeError::Field("TCM2 C"))
        );
        assert_eq!(
            decode(&with_checksum("$C1.0Pinf")),
            Err(DecodeError::Field("TCM2 P"))
        );
        // The magnetometer comes as a whole or not at all.
        assert_eq!(
            decode(&with_checksum("$X1.0Y2.0")),
            Err(DecodeError::Field("TCM2 X/Y/Z"))
        );
    }

    #[test]
    fn prompt_and_blank_lines_are_unused() {
        assert!(matches!(decode(":\r\n"), Err(DecodeError::Unused(_))));
        assert!(matches!(decode("\r\n"), Err(DecodeError::Unused(_))));
        assert!(matches!(decode(""), Err(DecodeError::Unused(_))));
    }

    #[test]
    fn values_are_not_judged() {
        // 4480 is a heading in mils read as degrees: decoded, the estimator rejects it.
        let r = decode(&with_checksum("$C4480")).unwrap();
        assert!(close(r.heading_mag_rad, 4480.0));
    }
}
