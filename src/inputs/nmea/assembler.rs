//! NMEA 0183 readings to measurements: PURE.
//!
//! A receiver says the same thing several times an epoch (GGA, RMC and GLL for one fix; HDG,
//! HDM and VHW for one heading). The filter wants each fact once, so for each kind of
//! measurement only the best sentence the stream has carried recently is used (GGA or GNS over
//! RMC over GLL; HDG over HDT over HDM over VHW's heading), and a fix is taken once per UTC time.
//! What the best sentence lacks comes from the others of its epoch (the date from RMC or ZDA,
//! course and speed over ground from RMC or VTG).
//!
//! A GPS that freezes goes on sending the same fix with a time that no longer advances: those
//! repeats are not fixes. After [`FROZEN_AFTER`] of them in a row the GPS counts as frozen until
//! its time moves again.

use super::sentence::{decode, North, Reading, UtcStamp};
use crate::inputs::text::DecodeError;
use crate::measurement::{
    CompassSample, GpsFix, HeadingNorth, Measurement, Sample, WaterSpeedSample,
};

/// (year, month, day).
type Date = (i32, u32, u32);

/// Repeats of a fix's time in a row after which the GPS counts as frozen.
pub const FROZEN_AFTER: u32 = 3;
/// A better sentence not seen for this long no longer hides a lesser one (s).
const SOURCE_TIMEOUT_S: f64 = 5.0;
/// Course and speed over ground (VTG) older than this are not merged into a fix (s).
const VTG_MAX_AGE_S: f64 = 1.5;

/// How the installation changes what the instruments say.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NmeaMounting {
    /// Added to every heading, rad (a compass mounted turned from the vehicle's axis).
    pub heading_offset_rad: f64,
    /// Multiplies the speed through water (a log wheel's calibration).
    pub speed_scale: f64,
}

impl Default for NmeaMounting {
    fn default() -> Self {
        NmeaMounting {
            heading_offset_rad: 0.0,
            speed_scale: 1.0,
        }
    }
}

/// What became of a line.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// It gave measurements (possibly none: a lesser duplicate of a better sentence).
    Used,
    /// Well-formed, but nothing the filter uses (wind, water temperature, a sounder's depth).
    Unused,
    /// A fix whose time did not advance: a repeat, not a fix.
    Repeated,
    /// Not a sentence, a bad checksum, a bad field.
    Malformed(DecodeError),
}

/// Counts of what the lines were.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NmeaCounts {
    pub used: u64,
    pub unused: u64,
    pub malformed: u64,
    pub repeated_fixes: u64,
    /// Fixes the receiver itself marked invalid.
    pub no_fix: u64,
}

/// The assembler of one NMEA stream.
#[derive(Debug, Clone, Default)]
pub struct NmeaAssembler {
    pub mounting: NmeaMounting,
    /// GPS latency, s: a fix is valid this long before it arrives.
    pub gps_latency_s: f64,
    fix_source: Option<(u8, f64)>,
    heading_source: Option<(u8, f64)>,
    /// (date, time of day) of the last fix taken, and the sentence it came from.
    last_fix_utc: Option<(Option<Date>, f64)>,
    last_fix_formatter: String,
    repeats_in_row: u32,
    frozen: bool,
    date: Option<Date>,
    vtg: Option<(f64, Option<f64>, Option<f64>)>,
    pub counts: NmeaCounts,
}

/// The three-letter sentence formatter after the talker id (`$GPGGA` gives `GGA`).
pub fn formatter(line: &str) -> &str {
    line.get(3..6).unwrap_or("")
}

fn fix_priority(formatter: &str) -> u8 {
    match formatter {
        "GGA" | "GNS" => 3,
        "RMC" => 2,
        _ => 1,
    }
}

fn heading_priority(formatter: &str) -> u8 {
    match formatter {
        "HDG" => 4,
        "HDT" => 3,
        "HDM" => 2,
        _ => 1,
    }
}

/// Whether a sentence of `priority` should be used, given the best seen recently; notes it.
fn best_source(slot: &mut Option<(u8, f64)>, priority: u8, t_s: f64) -> bool {
    match *slot {
        Some((best, seen)) if best > priority && t_s - seen <= SOURCE_TIMEOUT_S => false,
        _ => {
            *slot = Some((priority, t_s));
            true
        }
    }
}

fn unix_seconds(date: (i32, u32, u32), time_of_day_s: f64) -> Option<f64> {
    let d = chrono::NaiveDate::from_ymd_opt(date.0, date.1, date.2)?;
    let midnight = d.and_hms_opt(0, 0, 0)?.and_utc().timestamp() as f64;
    Some(midnight + time_of_day_s)
}

impl NmeaAssembler {
    pub fn new(mounting: NmeaMounting) -> Self {
        NmeaAssembler {
            mounting,
            ..Default::default()
        }
    }

    /// True while the GPS repeats a fix whose time does not advance.
    pub fn gps_frozen(&self) -> bool {
        self.frozen
    }

    /// Decodes one line received at `t_s` and appends what it measured.
    pub fn feed_line(&mut self, t_s: f64, line: &str, out: &mut Vec<Measurement>) -> Outcome {
        match decode(line) {
            Ok(r) => self.feed_reading(t_s, formatter(line.trim_start()), r, out),
            Err(DecodeError::Unused(_)) => {
                self.counts.unused += 1;
                Outcome::Unused
            }
            Err(e) => {
                self.counts.malformed += 1;
                Outcome::Malformed(e)
            }
        }
    }

    /// Takes a reading already decoded from a sentence of `formatter` (e.g. "RMC").
    pub fn feed_reading(
        &mut self,
        t_s: f64,
        formatter: &str,
        reading: Reading,
        out: &mut Vec<Measurement>,
    ) -> Outcome {
        let outcome = self.take(t_s, formatter, reading, out);
        match outcome {
            Outcome::Used => self.counts.used += 1,
            Outcome::Unused => self.counts.unused += 1,
            Outcome::Repeated => self.counts.repeated_fixes += 1,
            Outcome::Malformed(_) => self.counts.malformed += 1,
        }
        outcome
    }

    fn note_date(&mut self, utc: &UtcStamp) {
        if utc.date.is_some() {
            self.date = utc.date;
        }
    }

    fn take(
        &mut self,
        t_s: f64,
        formatter: &str,
        reading: Reading,
        out: &mut Vec<Measurement>,
    ) -> Outcome {
        match reading {
            Reading::Fix {
                utc,
                lat_deg,
                lon_deg,
                alt_m,
                fix,
                hdop,
                satellites,
                cog_rad,
                sog_m_s,
                variation_rad: _,
            } => {
                // The course, speed and UTC seconds are completed in `take_fix`.
                let fix = GpsFix {
                    lat_deg,
                    lon_deg,
                    alt_m: alt_m.unwrap_or(0.0),
                    fix,
                    hdop,
                    satellites,
                    cog_rad,
                    sog_m_s,
                    utc_unix_s: None,
                };
                self.take_fix(t_s, formatter, &utc, fix, out)
            }
            Reading::NoFix { utc } => {
                self.note_date(&utc);
                self.counts.no_fix += 1;
                Outcome::Used
            }
            Reading::CourseOverGround { cog_rad, sog_m_s } => {
                self.vtg = Some((t_s, cog_rad, sog_m_s));
                Outcome::Used
            }
            Reading::Time(utc) => {
                self.note_date(&utc);
                Outcome::Used
            }
            Reading::Heading {
                heading_rad,
                north,
                deviation_rad,
                variation_rad,
            } => {
                let sample = heading_sample(
                    heading_rad,
                    north,
                    deviation_rad,
                    variation_rad,
                    self.mounting.heading_offset_rad,
                );
                self.take_heading(t_s, formatter, sample, out);
                Outcome::Used
            }
            Reading::WaterSpeed {
                speed_m_s,
                heading_mag_rad,
                heading_true_rad,
            } => {
                let heading = heading_mag_rad
                    .map(|h| (h, HeadingNorth::Compass))
                    .or(heading_true_rad.map(|h| (h, HeadingNorth::True)));
                self.take_water_speed(t_s, formatter, speed_m_s, heading, out);
                Outcome::Used
            }
            // A sounder's depth of water below the keel is not the vehicle's depth below the
            // surface, which is what the filter's depth is.
            Reading::WaterDepth { .. } => Outcome::Unused,
        }
    }

    /// A fix of sentence `formatter` at `t_s` (UTC `utc`): taken from the best source only,
    /// once per UTC time, its course and speed from a recent VTG when it has none.
    fn take_fix(
        &mut self,
        t_s: f64,
        formatter: &str,
        utc: &UtcStamp,
        mut fix: GpsFix,
        out: &mut Vec<Measurement>,
    ) -> Outcome {
        self.note_date(utc);
        if !best_source(&mut self.fix_source, fix_priority(formatter), t_s) {
            return Outcome::Used;
        }
        if let Some(seen) = self.seen_fix(utc, formatter) {
            return seen;
        }
        self.repeats_in_row = 0;
        self.frozen = false;
        let vtg = self.vtg.filter(|(t, _, _)| t_s - t <= VTG_MAX_AGE_S);
        fix.cog_rad = fix.cog_rad.or(vtg.and_then(|v| v.1));
        fix.sog_m_s = fix.sog_m_s.or(vtg.and_then(|v| v.2));
        fix.utc_unix_s = self
            .date
            .zip(utc.time_of_day_s)
            .and_then(|(d, tod)| unix_seconds(d, tod));
        out.push(Measurement {
            t_s: t_s - self.gps_latency_s,
            sample: Sample::Gps(fix),
        });
        Outcome::Used
    }

    /// The outcome of a fix whose UTC time was taken already (another sentence of it, or a
    /// repeat, frozen after FROZEN_AFTER in a row); `None` for a new time, now noted.
    fn seen_fix(&mut self, utc: &UtcStamp, formatter: &str) -> Option<Outcome> {
        let tod = utc.time_of_day_s?;
        let key = (self.date, tod);
        if self.last_fix_utc == Some(key) {
            if self.last_fix_formatter != formatter {
                // A better sentence of the fix already taken, seen for the first
                // time: the same fix, not a repeat.
                self.last_fix_formatter = formatter.to_string();
                return Some(Outcome::Used);
            }
            self.repeats_in_row += 1;
            if self.repeats_in_row >= FROZEN_AFTER {
                self.frozen = true;
            }
            return Some(Outcome::Repeated);
        }
        self.last_fix_utc = Some(key);
        self.last_fix_formatter = formatter.to_string();
        None
    }

    /// A water speed, scaled by the mounting, and the heading it carries when this sentence is
    /// the best heading source.
    fn take_water_speed(
        &mut self,
        t_s: f64,
        formatter: &str,
        speed_m_s: f64,
        heading: Option<(f64, HeadingNorth)>,
        out: &mut Vec<Measurement>,
    ) {
        let m = self.mounting;
        out.push(Measurement {
            t_s,
            sample: Sample::WaterSpeed(WaterSpeedSample {
                speed_m_s: speed_m_s * m.speed_scale,
            }),
        });
        if let Some((h, north)) = heading {
            let sample = CompassSample {
                heading_rad: h + m.heading_offset_rad,
                north,
                variation_rad: None,
                pitch_rad: None,
                roll_rad: None,
            };
            self.take_heading(t_s, formatter, sample, out);
        }
    }

    /// A heading from sentence `formatter`, taken when that sentence is the best heading source.
    fn take_heading(
        &mut self,
        t_s: f64,
        formatter: &str,
        sample: CompassSample,
        out: &mut Vec<Measurement>,
    ) {
        if best_source(&mut self.heading_source, heading_priority(formatter), t_s) {
            out.push(Measurement {
                t_s,
                sample: Sample::Compass(sample),
            });
        }
    }
}

/// A heading sentence's compass sample: a deviation filled in corrects it to magnetic, and the
/// mounting's `offset_rad` is added.
fn heading_sample(
    heading_rad: f64,
    north: North,
    deviation_rad: Option<f64>,
    variation_rad: Option<f64>,
    offset_rad: f64,
) -> CompassSample {
    let north = match (north, deviation_rad) {
        (North::True, _) => HeadingNorth::True,
        // HDG with its deviation filled in: corrected to magnetic here.
        (North::Magnetic, Some(_)) => HeadingNorth::Magnetic,
        (North::Magnetic, None) => HeadingNorth::Compass,
    };
    CompassSample {
        heading_rad: heading_rad + deviation_rad.unwrap_or(0.0) + offset_rad,
        north,
        variation_rad,
        pitch_rad: None,
        roll_rad: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_checksum(body: &str) -> String {
        let cs = body.bytes().skip(1).fold(0u8, |a, b| a ^ b);
        format!("{body}*{cs:02X}")
    }

    fn feed(a: &mut NmeaAssembler, t_s: f64, body: &str) -> (Outcome, Vec<Measurement>) {
        let mut out = Vec::new();
        let o = a.feed_line(t_s, &with_checksum(body), &mut out);
        (o, out)
    }

    #[test]
    fn one_fix_per_epoch_from_the_best_sentence_with_the_date_of_rmc() {
        let mut a = NmeaAssembler {
            gps_latency_s: 0.2,
            ..Default::default()
        };
        let rmc = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W";
        let gga = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,";
        let gll = "$GPGLL,4807.038,N,01131.000,E,123519,A,A";
        let (_, m1) = feed(&mut a, 10.0, rmc);
        assert_eq!(m1.len(), 1, "RMC alone is used until a GGA is seen");
        let (_, m2) = feed(&mut a, 10.05, gga);
        assert!(
            m2.is_empty(),
            "same UTC time: a repeat of the same fix, not a second fix"
        );
        let (_, m3) = feed(&mut a, 10.1, gll);
        assert!(m3.is_empty());
        // Next epoch: GGA is now the best, RMC and GLL only add their fields.
        let (_, m4) = feed(&mut a, 11.0, &rmc.replace("123519", "123520"));
        assert!(m4.is_empty());
        let (_, m5) = feed(&mut a, 11.05, &gga.replace("123519", "123520"));
        assert_eq!(m5.len(), 1);
        let Sample::Gps(f) = &m5[0].sample else {
            panic!()
        };
        assert!(
            (m5[0].t_s - 10.85).abs() < 1e-12,
            "arrival less the latency"
        );
        assert!((f.hdop.unwrap() - 0.9).abs() < 1e-6, "the crate reads f32");
        assert_eq!(f.satellites, Some(8));
        // 1994-03-23 12:35:20 UTC.
        assert_eq!(f.utc_unix_s, Some(764_426_120.0));
        assert_eq!(
            a.counts.repeated_fixes, 0,
            "lesser sentences are not repeats"
        );
    }

    #[test]
    fn a_frozen_gps_repeating_its_fix_is_not_trusted() {
        let mut a = NmeaAssembler::default();
        let gga = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,";
        let (_, m) = feed(&mut a, 0.0, gga);
        assert_eq!(m.len(), 1);
        for k in 1..=5 {
            let (o, m) = feed(&mut a, k as f64, gga);
            assert_eq!(o, Outcome::Repeated);
            assert!(m.is_empty());
            assert_eq!(a.gps_frozen(), k >= FROZEN_AFTER as i32);
        }
        assert_eq!(a.counts.repeated_fixes, 5);
        let (_, m) = feed(&mut a, 6.0, &gga.replace("123519", "123525"));
        assert_eq!(m.len(), 1);
        assert!(!a.gps_frozen());
    }

    #[test]
    fn hdg_wins_over_vhw_and_carries_its_deviation_and_variation() {
        let mut a = NmeaAssembler::new(NmeaMounting {
            heading_offset_rad: 0.0,
            speed_scale: 1.1,
        });
        let (_, m) = feed(&mut a, 0.0, "$IIVHW,,,294,M,05.0,N,,");
        assert_eq!(m.len(), 2, "speed and heading until an HDG is seen");
        let (_, m) = feed(&mut a, 0.1, "$HCHDG,100.0,2.0,W,3.0,E");
        let Sample::Compass(c) = m[0].sample else {
            panic!()
        };
        assert!((c.heading_rad.to_degrees() - 98.0).abs() < 1e-9);
        assert_eq!(c.north, HeadingNorth::Magnetic);
        assert!((c.variation_rad.unwrap().to_degrees() - 3.0).abs() < 1e-9);
        let (_, m) = feed(&mut a, 1.0, "$IIVHW,,,294,M,05.0,N,,");
        assert_eq!(
            m.len(),
            1,
            "the HDG is the heading now; VHW gives the speed only"
        );
        let Sample::WaterSpeed(w) = m[0].sample else {
            panic!()
        };
        assert!((w.speed_m_s - 5.0 * 1852.0 / 3600.0 * 1.1).abs() < 1e-9);
        // An HDG without its deviation is the compass's own reading.
        let (_, m) = feed(&mut a, 2.0, "$HCHDG,100.0,,,3.0,E");
        let Sample::Compass(c) = m[0].sample else {
            panic!()
        };
        assert_eq!(c.north, HeadingNorth::Compass);
        // HDT is true north.
        let mut b = NmeaAssembler::default();
        let (_, m) = feed(&mut b, 0.0, "$HEHDT,274.07,T");
        let Sample::Compass(c) = m[0].sample else {
            panic!()
        };
        assert_eq!(c.north, HeadingNorth::True);
    }

    #[test]
    fn garbage_and_sounder_depth_are_counted_not_used() {
        let mut a = NmeaAssembler::default();
        let mut out = Vec::new();
        for line in [
            "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*00",
            "\u{1}\u{2}garbage",
            "$GPGGA,1235",
        ] {
            assert!(matches!(
                a.feed_line(0.0, line, &mut out),
                Outcome::Malformed(_)
            ));
        }
        assert_eq!(
            a.feed_line(0.0, &with_checksum("$SDDPT,12.3,-1.0,"), &mut out),
            Outcome::Unused
        );
        assert_eq!(
            a.feed_line(0.0, &with_checksum("$IIMWV,178,R,05.0,N,A"), &mut out),
            Outcome::Unused
        );
        assert!(out.is_empty());
        assert_eq!(a.counts.malformed, 3);
        assert_eq!(a.counts.unused, 2);
    }
}
