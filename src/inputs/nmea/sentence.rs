//! NMEA 0183 sentences to readings: PURE (a line in, a reading out).
//!
//! The `nmea` crate parses what it covers (GGA, RMC, GLL, GNS, VTG, ZDA, HDT, VHW, DPT) and
//! checks the framing; HDG, HDM and DBT, which it does not cover, are read here from the
//! sentence's fields. Every checksum is verified; any talker id is accepted (GP, GN, II, HC, ...).
//! Readings are in SI units, angles in radians; nothing here judges whether a value is
//! plausible (the estimator does, and counts).

use crate::inputs::text::DecodeError;
use crate::measurement::FixType;

/// The format's name in errors.
const NMEA: &str = "NMEA 0183";
use chrono::{Datelike, NaiveDate, NaiveTime, Timelike};
use nmea::sentences::{GgaData, GllData, GnsData, RmcData, VhwData, ZdaData};
use nmea::{parse_nmea_sentence, parse_str, ParseResult, SentenceType};

const KNOT_M_S: f64 = 1852.0 / 3600.0;

/// UTC time of day, s, and date, as a sentence gives them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UtcStamp {
    pub time_of_day_s: Option<f64>,
    /// (year, month, day).
    pub date: Option<(i32, u32, u32)>,
}

/// Which north a heading is from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum North {
    Magnetic,
    True,
}

/// What one sentence said.
#[derive(Debug, Clone, PartialEq)]
pub enum Reading {
    /// A position fix (GGA, RMC, GLL, GNS). `valid` is false for a fix the receiver flags void.
    Fix {
        utc: UtcStamp,
        lat_deg: f64,
        lon_deg: f64,
        alt_m: Option<f64>,
        fix: FixType,
        hdop: Option<f64>,
        satellites: Option<u8>,
        cog_rad: Option<f64>,
        sog_m_s: Option<f64>,
        /// The magnetic variation the receiver reports (RMC), rad, east positive.
        variation_rad: Option<f64>,
    },
    /// A fix the receiver itself marks invalid (RMC status V, GGA quality 0, GLL status V).
    NoFix { utc: UtcStamp },
    /// Course and speed over ground (VTG).
    CourseOverGround {
        cog_rad: Option<f64>,
        sog_m_s: Option<f64>,
    },
    /// Time and date (ZDA).
    Time(UtcStamp),
    /// A heading (HDG, HDM, HDT; VHW's heading comes with its speed). For HDG, the deviation
    /// and variation the compass reports (rad, east positive), when it fills them in.
    Heading {
        heading_rad: f64,
        north: North,
        deviation_rad: Option<f64>,
        variation_rad: Option<f64>,
    },
    /// Speed through the water (VHW), m/s, with the heading the sentence also carries.
    WaterSpeed {
        speed_m_s: f64,
        heading_mag_rad: Option<f64>,
        heading_true_rad: Option<f64>,
    },
    /// Water depth below the transducer (DPT, DBT), m, and DPT's offset (positive: to the
    /// waterline, negative: to the keel). This is a sounder's depth of water, not the vehicle's
    /// depth below the surface.
    WaterDepth {
        below_transducer_m: f64,
        offset_m: Option<f64>,
    },
}

fn stamp(time: Option<NaiveTime>, date: Option<NaiveDate>) -> UtcStamp {
    UtcStamp {
        time_of_day_s: time
            .map(|t| t.num_seconds_from_midnight() as f64 + t.nanosecond() as f64 * 1e-9),
        date: date.map(|d| (d.year(), d.month(), d.day())),
    }
}

fn deg(v: Option<f32>) -> Option<f64> {
    v.map(|d| (d as f64).to_radians())
}

fn knots(v: Option<f32>) -> Option<f64> {
    v.map(|k| k as f64 * KNOT_M_S)
}

/// A number field, `None` when empty.
fn num(field: Option<&str>) -> Result<Option<f64>, ()> {
    match field.map(str::trim) {
        None | Some("") => Ok(None),
        Some(s) => s.parse::<f64>().map(Some).map_err(|_| ()),
    }
}

/// An angle with an E/W hemisphere, rad, east positive.
fn east_west(value: Option<&str>, hemisphere: Option<&str>) -> Result<Option<f64>, ()> {
    let Some(v) = num(value)? else {
        return Ok(None);
    };
    match hemisphere.map(str::trim) {
        Some("E") | Some("") | None => Ok(Some(v.to_radians())),
        Some("W") => Ok(Some(-v.to_radians())),
        Some(_) => Err(()),
    }
}

/// Decodes one sentence (with or without its line ending).
pub fn decode(line: &str) -> Result<Reading, DecodeError> {
    let line = line.trim_end_matches(['\r', '\n']);
    if !line.is_ascii() {
        return Err(DecodeError::Syntax(NMEA));
    }
    let s = parse_nmea_sentence(line).map_err(|_| DecodeError::Syntax(NMEA))?;
    let computed = s.calc_checksum();
    if computed != s.checksum {
        return Err(DecodeError::Checksum {
            computed,
            given: s.checksum,
        });
    }
    let mut fields = s.data.split(',');
    match s.message_id {
        SentenceType::HDG => {
            let heading = num(fields.next())
                .map_err(|_| DecodeError::Field("HDG"))?
                .ok_or(DecodeError::Field("HDG"))?;
            let (d, dh, v, vh) = (fields.next(), fields.next(), fields.next(), fields.next());
            Ok(Reading::Heading {
                heading_rad: heading.to_radians(),
                north: North::Magnetic,
                deviation_rad: east_west(d, dh).map_err(|_| DecodeError::Field("HDG"))?,
                variation_rad: east_west(v, vh).map_err(|_| DecodeError::Field("HDG"))?,
            })
        }
        SentenceType::HDM => {
            let heading = num(fields.next())
                .map_err(|_| DecodeError::Field("HDM"))?
                .ok_or(DecodeError::Field("HDM"))?;
            Ok(Reading::Heading {
                heading_rad: heading.to_radians(),
                north: North::Magnetic,
                deviation_rad: None,
                variation_rad: None,
            })
        }
        SentenceType::DPT => {
            // Read here: the crate refuses the empty max-range field real sounders send.
            let depth = num(fields.next())
                .map_err(|_| DecodeError::Field("DPT"))?
                .ok_or(DecodeError::Field("DPT"))?;
            let offset_m = num(fields.next()).map_err(|_| DecodeError::Field("DPT"))?;
            Ok(Reading::WaterDepth {
                below_transducer_m: depth,
                offset_m,
            })
        }
        SentenceType::DBT => {
            // Depth in feet, f, metres, M, fathoms, F: take the metres.
            let f: Vec<&str> = fields.collect();
            let metres = num(f.get(2).copied()).map_err(|_| DecodeError::Field("DBT"))?;
            let feet = num(f.first().copied()).map_err(|_| DecodeError::Field("DBT"))?;
            let depth = metres
                .or(feet.map(|ft| ft * 0.3048))
                .ok_or(DecodeError::Field("DBT"))?;
            Ok(Reading::WaterDepth {
                below_transducer_m: depth,
                offset_m: None,
            })
        }
        _ => decode_with_crate(line, s.message_id),
    }
}

fn decode_with_crate(line: &str, id: SentenceType) -> Result<Reading, DecodeError> {
    let name = format!("{id:?}");
    let parsed = parse_str(line).map_err(|e| match e {
        nmea::Error::Unsupported(_) | nmea::Error::DisabledSentence => {
            DecodeError::Unused(name.clone())
        }
        _ => DecodeError::Field(static_name(id)),
    })?;
    Ok(match parsed {
        ParseResult::RMC(r) => rmc(r),
        ParseResult::GGA(g) => gga(g),
        ParseResult::GLL(g) => gll(g),
        ParseResult::GNS(g) => gns(g),
        ParseResult::VTG(v) => Reading::CourseOverGround {
            cog_rad: deg(v.true_course),
            sog_m_s: knots(v.speed_over_ground),
        },
        ParseResult::ZDA(z) => zda(z),
        ParseResult::HDT(h) => Reading::Heading {
            heading_rad: deg(h.heading).ok_or(DecodeError::Field("HDT"))?,
            north: North::True,
            deviation_rad: None,
            variation_rad: None,
        },
        ParseResult::VHW(v) => vhw(v)?,
        other => {
            return Err(DecodeError::Unused(
                format!("{other:?}")
                    .chars()
                    .take_while(|c| *c != '(')
                    .collect(),
            ));
        }
    })
}

/// The reading of an RMC: a fix, or none when its status says invalid or a coordinate is missing.
fn rmc(r: RmcData) -> Reading {
    let utc = stamp(r.fix_time, r.fix_date);
    match (r.status_of_fix, r.lat, r.lon) {
        (nmea::sentences::rmc::RmcStatusOfFix::Invalid, _, _) | (_, None, _) | (_, _, None) => {
            Reading::NoFix { utc }
        }
        (status, Some(lat), Some(lon)) => Reading::Fix {
            utc,
            lat_deg: lat,
            lon_deg: lon,
            alt_m: None,
            fix: if status == nmea::sentences::rmc::RmcStatusOfFix::Differential {
                FixType::Dgps
            } else {
                FixType::Fix2d
            },
            hdop: None,
            satellites: None,
            cog_rad: deg(r.true_course),
            sog_m_s: knots(r.speed_over_ground),
            variation_rad: deg(r.magnetic_variation),
        },
    }
}

/// The reading of a GGA: a fix of its quality, or none without one or a coordinate.
fn gga(g: GgaData) -> Reading {
    let utc = stamp(g.fix_time, None);
    let fix = match g.fix_type {
        Some(nmea::sentences::FixType::Gps) => FixType::Fix3d,
        Some(nmea::sentences::FixType::DGps) | Some(nmea::sentences::FixType::Pps) => FixType::Dgps,
        Some(nmea::sentences::FixType::Rtk) => FixType::RtkFixed,
        Some(nmea::sentences::FixType::FloatRtk) => FixType::RtkFloat,
        _ => FixType::NoFix,
    };
    match (fix, g.latitude, g.longitude) {
        (FixType::NoFix, _, _) | (_, None, _) | (_, _, None) => Reading::NoFix { utc },
        (fix, Some(lat), Some(lon)) => Reading::Fix {
            utc,
            lat_deg: lat,
            lon_deg: lon,
            alt_m: g.altitude.map(f64::from),
            fix,
            hdop: g.hdop.map(f64::from),
            satellites: g.fix_satellites.map(|n| n.min(255) as u8),
            cog_rad: None,
            sog_m_s: None,
            variation_rad: None,
        },
    }
}

/// The reading of a GLL: a 2D fix when valid with both coordinates.
fn gll(g: GllData) -> Reading {
    let utc = stamp(g.fix_time, None);
    match (g.valid, g.latitude, g.longitude) {
        (true, Some(lat), Some(lon)) => Reading::Fix {
            utc,
            lat_deg: lat,
            lon_deg: lon,
            alt_m: None,
            fix: FixType::Fix2d,
            hdop: None,
            satellites: None,
            cog_rad: None,
            sog_m_s: None,
            variation_rad: None,
        },
        _ => Reading::NoFix { utc },
    }
}

/// The reading of a GNS: a 3D fix when both coordinates are there.
fn gns(g: GnsData) -> Reading {
    let utc = stamp(g.fix_time, None);
    match (g.lat, g.lon) {
        (Some(lat), Some(lon)) => Reading::Fix {
            utc,
            lat_deg: lat,
            lon_deg: lon,
            alt_m: g.alt.map(f64::from),
            fix: FixType::Fix3d,
            hdop: g.hdop.map(f64::from),
            satellites: Some(g.nsattelites.min(255) as u8),
            cog_rad: None,
            sog_m_s: None,
            variation_rad: None,
        },
        _ => Reading::NoFix { utc },
    }
}

/// The reading of a ZDA: the time of day, and the date when all three fields are there.
fn zda(z: ZdaData) -> Reading {
    let date = match (z.year, z.month, z.day) {
        (Some(y), Some(m), Some(d)) => Some((y as i32, m as u32, d as u32)),
        _ => None,
    };
    Reading::Time(UtcStamp {
        time_of_day_s: stamp(z.utc_time, None).time_of_day_s,
        date,
    })
}

/// The reading of a VHW: the speed through the water, or without one the heading it carries.
fn vhw(v: VhwData) -> Result<Reading, DecodeError> {
    let speed = v
        .relative_speed_knots
        .map(|k| k * KNOT_M_S)
        .or(v.relative_speed_kmph.map(|k| k / 3.6));
    let reading = match (speed, v.heading_magnetic, v.heading_true) {
        (Some(speed_m_s), mag, true_) => Reading::WaterSpeed {
            speed_m_s,
            heading_mag_rad: mag.map(f64::to_radians),
            heading_true_rad: true_.map(f64::to_radians),
        },
        // A log wheel that is not turning yet still sends the heading.
        (None, Some(mag), _) => Reading::Heading {
            heading_rad: mag.to_radians(),
            north: North::Magnetic,
            deviation_rad: None,
            variation_rad: None,
        },
        (None, None, Some(t)) => Reading::Heading {
            heading_rad: t.to_radians(),
            north: North::True,
            deviation_rad: None,
            variation_rad: None,
        },
        (None, None, None) => return Err(DecodeError::Field("VHW")),
    };
    Ok(reading)
}

fn static_name(id: SentenceType) -> &'static str {
    match id {
        SentenceType::RMC => "RMC",
        SentenceType::GGA => "GGA",
        SentenceType::GLL => "GLL",
        SentenceType::GNS => "GNS",
        SentenceType::VTG => "VTG",
        SentenceType::ZDA => "ZDA",
        SentenceType::HDT => "HDT",
        SentenceType::VHW => "VHW",
        _ => "sentence",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Appends the checksum to a sentence written without one.
    fn with_checksum(body: &str) -> String {
        let cs = body.bytes().skip(1).fold(0u8, |a, b| a ^ b);
        format!("{body}*{cs:02X}")
    }

    /// `rel` under the repository's `tests/data` (the test's own checkout, not the binary's),
    /// or a panic that names the command that gets it: a test never skips for want of data.
    fn test_data(rel: &str) -> std::path::PathBuf {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data")
            .join(rel);
        assert!(path.is_file(), "{}", crate::data::missing(&path));
        path
    }

    #[test]
    fn rmc_from_the_sailing_log_gives_a_fix_with_course_speed_and_variation() {
        // The log's first line, as recorded.
        let r =
            decode("$IIRMC,163646,A,4630.081,N,00641.062,E,00.0,135,180614,01,E,A*0F\n").unwrap();
        match r {
            Reading::Fix {
                utc,
                lat_deg,
                lon_deg,
                cog_rad,
                sog_m_s,
                variation_rad,
                ..
            } => {
                assert_eq!(utc.time_of_day_s, Some(16.0 * 3600.0 + 36.0 * 60.0 + 46.0));
                assert_eq!(utc.date, Some((2014, 6, 18)));
                assert!((lat_deg - (46.0 + 30.081 / 60.0)).abs() < 1e-9);
                assert!((lon_deg - (6.0 + 41.062 / 60.0)).abs() < 1e-9);
                assert!((cog_rad.unwrap().to_degrees() - 135.0).abs() < 1e-4);
                assert_eq!(sog_m_s, Some(0.0));
                assert!((variation_rad.unwrap().to_degrees() - 1.0).abs() < 1e-4);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn any_talker_and_every_sentence_of_the_issue() {
        let cases = [
            "$GPGGA,123519,4807.038,N,01131.000,E,2,08,0.9,545.4,M,46.9,M,,",
            "$GNGLL,4916.45,N,12311.12,W,225444,A,A",
            "$GPVTG,054.7,T,034.4,M,005.5,N,010.2,K,A",
            "$GPZDA,201530.00,04,07,2002,00,00",
            "$HCHDG,101.1,2.0,W,3.5,E",
            "$HCHDM,238.5,M",
            "$HEHDT,274.07,T",
            "$IIVHW,,T,091,M,05.1,N,,K",
            "$SDDPT,12.3,-1.0,",
            "$SDDBT,40.4,f,12.3,M,6.7,F",
        ];
        for c in cases {
            let r = decode(&with_checksum(c)).unwrap_or_else(|e| panic!("{c}: {e}"));
            match (c, r) {
                (
                    c,
                    Reading::Fix {
                        fix,
                        hdop,
                        satellites,
                        alt_m,
                        ..
                    },
                ) if c.contains("GGA") => {
                    assert_eq!(
                        (fix, hdop, satellites),
                        (FixType::Dgps, Some(0.9f32 as f64), Some(8))
                    );
                    assert!((alt_m.unwrap() - 545.4).abs() < 1e-3);
                }
                (c, Reading::Fix { lon_deg, .. }) if c.contains("GLL") => assert!(lon_deg < -123.0),
                (_, Reading::CourseOverGround { sog_m_s, .. }) => {
                    assert!((sog_m_s.unwrap() - 5.5 * KNOT_M_S).abs() < 1e-4)
                }
                (_, Reading::Time(t)) => assert_eq!(t.date, Some((2002, 7, 4))),
                (
                    c,
                    Reading::Heading {
                        heading_rad,
                        north,
                        deviation_rad,
                        variation_rad,
                    },
                ) if c.contains("HDG") => {
                    assert_eq!(north, North::Magnetic);
                    assert!((heading_rad.to_degrees() - 101.1).abs() < 1e-9);
                    assert!(
                        (deviation_rad.unwrap().to_degrees() + 2.0).abs() < 1e-9,
                        "W is negative"
                    );
                    assert!((variation_rad.unwrap().to_degrees() - 3.5).abs() < 1e-9);
                }
                (c, Reading::Heading { north, .. }) if c.contains("HDM") => {
                    assert_eq!(north, North::Magnetic)
                }
                (
                    _,
                    Reading::Heading {
                        north, heading_rad, ..
                    },
                ) => {
                    assert_eq!(north, North::True);
                    assert!((heading_rad.to_degrees() - 274.07).abs() < 1e-3);
                }
                (
                    _,
                    Reading::WaterSpeed {
                        speed_m_s,
                        heading_mag_rad,
                        heading_true_rad,
                    },
                ) => {
                    assert!((speed_m_s - 5.1 * KNOT_M_S).abs() < 1e-9);
                    assert!(
                        (heading_mag_rad.unwrap().to_degrees() - 91.0).abs() < 1e-9
                            && heading_true_rad.is_none()
                    );
                }
                (
                    c,
                    Reading::WaterDepth {
                        below_transducer_m,
                        offset_m,
                    },
                ) => {
                    assert!((below_transducer_m - 12.3).abs() < 1e-9, "{c}");
                    if c.contains("DPT") {
                        assert_eq!(offset_m, Some(-1.0));
                    }
                }
                (c, r) => panic!("{c}: {r:?}"),
            }
        }
    }

    #[test]
    fn bad_checksums_garbage_and_void_fixes_are_told_apart() {
        let good = "$IIHDG,294,,,01,E*1C".to_string();
        assert!(matches!(
            decode(&good),
            Ok(Reading::Heading {
                deviation_rad: None,
                ..
            })
        ));
        let mut bad = good.clone();
        bad.replace_range(7..8, "1");
        assert!(matches!(decode(&bad), Err(DecodeError::Checksum { .. })));
        assert!(matches!(
            decode("\u{0}\u{1}\u{2}garbage"),
            Err(DecodeError::Syntax(NMEA))
        ));
        assert!(matches!(decode(&good[..8]), Err(DecodeError::Syntax(NMEA))));
        assert!(matches!(
            decode(&with_checksum("$IIMWV,120,R,05.2,N,A")),
            Err(DecodeError::Unused(_))
        ));
        assert!(matches!(
            decode(&with_checksum("$IIHDG,abc,,,01,E")),
            Err(DecodeError::Field("HDG"))
        ));
        let void = decode(&with_checksum("$GPRMC,123519,V,,,,,,,230394,,,N")).unwrap();
        assert!(matches!(void, Reading::NoFix { .. }), "{void:?}");
        let none = decode(&with_checksum("$GPGGA,123519,,,,,0,00,,,M,,M,,")).unwrap();
        assert!(matches!(none, Reading::NoFix { .. }), "{none:?}");
        // A heading of 720° decodes: judging it is the estimator's job, which rejects it.
        assert!(matches!(
            decode(&with_checksum("$HCHDM,720.0,M")),
            Ok(Reading::Heading { .. })
        ));
    }

    #[test]
    fn every_line_of_the_sailing_log_decodes_or_is_a_known_unused_sentence() {
        let path = test_data("nmea/irene-2014-06-18.nmea");
        let text = std::fs::read_to_string(&path).expect("the sailing log reads");
        let (mut fixes, mut headings, mut speeds, mut depths, mut unused) = (0, 0, 0, 0, 0);
        for (n, line) in text.lines().enumerate() {
            match decode(line) {
                Ok(Reading::Fix { .. }) => fixes += 1,
                Ok(Reading::Heading { .. }) => headings += 1,
                Ok(Reading::WaterSpeed { .. }) => speeds += 1,
                Ok(Reading::WaterDepth { .. }) => depths += 1,
                Ok(_) => {}
                Err(DecodeError::Unused(_)) => unused += 1,
                Err(e) => panic!("line {}: {e}: {line}", n + 1),
            }
        }
        // The log's README: 3,417 RMC and 3,417 GLL, 3,417 HDG and 3,417 VHW (heading, and
        // speed once the log wheel turns), 3,408 DPT.
        assert_eq!(fixes, 2 * 3417);
        assert_eq!(headings + speeds, 2 * 3417);
        assert!(speeds > 3000, "{speeds} VHW with a speed");
        assert_eq!(depths, 3408);
        assert!(unused > 3000, "MWV, VWR, VLW, MTW are not used: {unused}");
    }
}
