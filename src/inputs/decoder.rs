//! The decoder of one input ([`InputDecoder`]): its bytes in, as they arrived, measurements out.
//! It frames the bytes ([`super::framing`] for lines, [`crate::mavlink::frame::Framer`] for
//! MAVLink), hands each line or frame to its format's file, which decodes it and applies the
//! [`super::Mounting`], keeps what the input is declared to feed, and counts. PURE: the arrival
//! times are given.

use super::framing::LineFramer;
use super::nmea::{NmeaAssembler, Outcome};
use super::schema::{Format, InputSpec};
use super::{line, mavlink, tcm2};
use crate::mavlink::frame::Framer;
use crate::measurement::Measurement;
use crate::params::Params;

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

    /// Depth, m, positive down, of an absolute pressure, Pa, in this water under this air.
    pub(crate) fn pressure_depth_m(&self, abs_pa: f64) -> f64 {
        mavlink::depth_from_pressure_m(abs_pa, self.surface_pa, self.water_density_kg_m3)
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

/// What a line or frame was worth to the filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Worth {
    /// It gave something to use.
    Used,
    /// Well-formed, but nothing used.
    Unused,
    /// Garbage, a bad checksum, a bad field, or a sensor that says it is not to be trusted.
    Malformed,
}

impl InputStats {
    pub(crate) fn count(&mut self, w: Worth) {
        match w {
            Worth::Used => self.used += 1,
            Worth::Unused => self.unused += 1,
            Worth::Malformed => self.malformed += 1,
        }
    }
}

/// The state a format keeps between lines or frames.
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
    lines: LineFramer,
    pub stats: InputStats,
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
            lines: LineFramer::default(),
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
            mavlink::frames(
                framer,
                bytes,
                datagram,
                arrival_s,
                &mut self.spec.mounting,
                tuning,
                &mut self.stats,
                out,
            );
        } else {
            for line in self.lines.push(bytes, datagram, &mut self.stats.malformed) {
                self.line(arrival_s, &line, tuning, out);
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
            _ => false,
        };
        let cut_line = self.lines.restart();
        self.stats.malformed += u64::from(cut || cut_line);
    }

    /// One complete line of a text format, without its LF.
    fn line(&mut self, t_s: f64, bytes: &[u8], tuning: &Tuning, out: &mut Vec<Measurement>) {
        let text = match std::str::from_utf8(bytes) {
            Ok(t) => t.trim_end_matches('\r'),
            Err(_) => {
                self.stats.malformed += 1;
                return;
            }
        };
        if text.trim().is_empty() {
            return;
        }
        let m = &self.spec.mounting;
        let worth = match &mut self.parser {
            Parser::Nmea(a) => {
                a.gps_latency_s = tuning.gps_latency_s;
                match a.feed_line(t_s, text, out) {
                    Outcome::Used => Worth::Used,
                    Outcome::Unused | Outcome::Repeated => Worth::Unused,
                    Outcome::Malformed(_) => Worth::Malformed,
                }
            }
            Parser::Tcm2 => tcm2::measure(text, t_s, m, out),
            Parser::Line => line::measure(text, t_s, m, tuning, out),
            Parser::Mavlink(_) => unreachable!("MAVLink is framed, not split in lines"),
        };
        self.stats.count(worth);
    }
}
