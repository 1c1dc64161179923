//! What the stateless decoders of [`super::nmea::sentence`], [`super::tcm2`] and
//! [`super::line`] share: why a line gave no reading ([`DecodeError`]), the XOR checksum and the
//! numbers the line formats write. PURE.
//!
//! No decoder judges whether a value is plausible: the estimator does, and counts.

use super::decoder::Worth;

/// Why a line or message gave no reading.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Not the format at all: binary, truncated, or framing that does not parse.
    #[error("not a {0} sentence (binary or truncated)")]
    Syntax(&'static str),
    /// The framing parses but the checksum does not match: a corrupted line.
    #[error("bad checksum (computed {computed:02X}, sentence says {given:02X})")]
    Checksum { computed: u8, given: u8 },
    /// Well-formed but nothing we use (a comment line, a message we ignore): NOT bad input.
    #[error("{0}: not used")]
    Unused(String),
    /// The sentence is of a kind we use but one of its fields is missing or not a number.
    #[error("{0}: a field is missing or not a number")]
    Field(&'static str),
}

/// XOR of the bytes, the checksum of NMEA 0183 and of the formats that copy it.
pub(super) fn xor_checksum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0, |a, b| a ^ b)
}

/// Two hex digits, most significant first, as a checksum is written after `*`.
pub(super) fn parse_hex_checksum(s: &str) -> Option<u8> {
    // from_str_radix would accept a sign ("+F"): a checksum is exactly two hex digits.
    if s.len() == 2 && s.bytes().all(|b| b.is_ascii_hexdigit()) {
        u8::from_str_radix(s, 16).ok()
    } else {
        None
    }
}

/// A finite decimal number, as the line formats write them; `None` for an empty field, NaN,
/// an infinity or anything that is not a number.
pub(super) fn finite(s: &str) -> Option<f64> {
    s.trim().parse::<f64>().ok().filter(|v| v.is_finite())
}

/// What a line that gave no reading is worth: well-formed but unused, or bad input.
pub(super) fn worth_of_error(e: &DecodeError) -> Worth {
    match e {
        DecodeError::Unused(_) => Worth::Unused,
        _ => Worth::Malformed,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checksum_helpers() {
        assert_eq!(xor_checksum(b"C328.3T22.3"), 0x2E);
        assert_eq!(parse_hex_checksum("2e"), Some(0x2E));
        assert_eq!(parse_hex_checksum("+F"), None);
        assert_eq!(parse_hex_checksum("2"), None);
        assert_eq!(parse_hex_checksum("2EE"), None);
        assert_eq!(finite(" 1.5 "), Some(1.5));
        assert_eq!(finite("1e3"), Some(1000.0));
        assert_eq!(finite("nan"), None);
        assert_eq!(finite("inf"), None);
        assert_eq!(finite(""), None);
    }

    #[test]
    fn errors_read_as_sentences() {
        assert_eq!(
            DecodeError::Checksum {
                computed: 0x0A,
                given: 0xFF
            }
            .to_string(),
            "bad checksum (computed 0A, sentence says FF)"
        );
        assert_eq!(
            DecodeError::Syntax("TCM2").to_string(),
            "not a TCM2 sentence (binary or truncated)"
        );
        assert_eq!(
            DecodeError::Unused("comment".into()).to_string(),
            "comment: not used"
        );
        assert_eq!(
            DecodeError::Field("IMU").to_string(),
            "IMU: a field is missing or not a number"
        );
    }
}
