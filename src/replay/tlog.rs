//! A MAVLink telemetry log (.tlog), as QGroundControl, MAVProxy and Mission Planner write it:
//! each record is the time it was received (8 bytes, big-endian, µs since 1970) and one
//! MAVLink 1 or 2 frame. Its sensor messages (HIGHRES_IMU, SCALED_IMU*, RAW_IMU,
//! SCALED_PRESSURE*, GPS_RAW_INT, AIRSPEED as the speed through the water) are decoded as a
//! `mavlink` input with the default mounting would be; everything else is skipped. Times count
//! from the first GPS fix.
//!
//! RAW_IMU's counts are the sender's choice: a log with an ArduPilot autopilot's HEARTBEAT in
//! it is scaled as ArduPilot fills RAW_IMU (mG, mrad/s, mgauss: [`RawImuScaling::ARDUPILOT`]),
//! so that a QGroundControl log of an ArduSub replays on its own IMU.
//!
//! One fix once: a ground station logs every component, and a navigation unit (this one
//! among them) sends on the last fix it received as its own GPS_RAW_INT, once a second, also
//! long after it (under water). A GPS_RAW_INT whose UTC time is not after the newest fix
//! taken, or (without a UTC time) with the latitude and longitude of one taken less than
//! [`RELAYED_WITHIN_S`] before, is such a repeat, and skipped: fused again, the surface fix
//! repeated through each dive pulled the replay 22 m (95th percentile) off the live run it
//! logged, against 0.4 m without.

use super::{Event, Log, LogError};
use crate::inputs::mavlink::RawImuScaling;
use crate::inputs::{Format, InputDecoder, InputSpec, Mounting, Source, Tuning};
use crate::mavlink::dialect::sans::{MavAutopilot, MavMessage, GPS_RAW_INT_DATA};
use crate::mavlink::frame::Framer;
use crate::measurement::{FixType, Sample, Sensor};

/// A fix relayed by another component arrives within this of the original, s.
const RELAYED_WITHIN_S: f64 = 1.5;
/// 2000-01-01 in µs since 1970: a GPS_RAW_INT time before it is a boot time, not UTC.
const UNIX_2000_US: u64 = 946_684_800_000_000;

/// A frame's whole length from its first bytes, or `None` if it is not a frame start.
fn frame_len(b: &[u8]) -> Option<usize> {
    match b {
        [0xFE, len, ..] => Some(8 + *len as usize),
        [0xFD, len, incompat, ..] => {
            Some(12 + *len as usize + if incompat & 0x01 != 0 { 13 } else { 0 })
        }
        _ => None,
    }
}

/// The records of a log: (receive time, s since 1970; the frame's bytes), and how many bytes
/// between them were not a record (a truncated write, garbage: skipped byte by byte).
fn records(bytes: &[u8]) -> (Vec<(f64, &[u8])>, u64) {
    let mut out = Vec::new();
    let mut p = 0;
    let mut skipped_bytes = 0u64;
    while p + 8 < bytes.len() {
        let stamp = u64::from_be_bytes(bytes[p..p + 8].try_into().expect("8 bytes"));
        let t_s = stamp as f64 * 1e-6;
        let plausible = (946_684_800.0..4_102_444_800.0).contains(&t_s); // 2000..2100
        match frame_len(&bytes[p + 8..]).filter(|n| plausible && p + 8 + n <= bytes.len()) {
            Some(n) => {
                out.push((t_s, &bytes[p + 8..p + 8 + n]));
                p += 8 + n;
            }
            None => {
                skipped_bytes += 1;
                p += 1;
            }
        }
    }
    (out, skipped_bytes)
}

/// True if an ArduPilot autopilot's HEARTBEAT is among the frames.
fn from_ardupilot(frames: &[(f64, &[u8])]) -> bool {
    frames.iter().any(|(_, frame)| {
        let mut framer = Framer::new();
        framer.push(frame);
        matches!(
            framer.next_message_in_complete_input(),
            Some((_, MavMessage::HEARTBEAT(hb), _))
                if hb.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
        )
    })
}

pub fn parse(bytes: &[u8], path: &str, tuning: &Tuning) -> Result<Log, LogError> {
    let (frames, skipped_bytes) = records(bytes);
    let mut decoder = InputDecoder::new(input_spec(&frames));
    let mut out = Vec::new();
    let records = frames.len() as u64;
    let first_t = frames.first().map(|(t, _)| *t);
    let mut relays = Relays::default();
    let mut relayed = 0u64;
    for (t_s, frame) in &frames {
        let mut framer = Framer::new();
        framer.push(frame);
        if let Some((_, MavMessage::GPS_RAW_INT(g), _)) = framer.next_message_in_complete_input() {
            if relays.is_repeat(*t_s, &g) {
                relayed += 1;
                continue;
            }
        }
        // A frame on its own, as a datagram: a bad one never swallows the next record.
        decoder.feed(*t_s, frame, true, tuning, &mut out);
    }
    if records == 0 {
        return Err(LogError::Content {
            path: path.to_string(),
            why: "not a recording, an NMEA log or a .tlog (no timestamped MAVLink frame found)"
                .into(),
        });
    }
    let first_fix_s = out
        .iter()
        .find(|m| matches!(m.sample, Sample::Gps(g) if g.fix >= FixType::Fix2d))
        .map(|m| m.t_s)
        .or(first_t)
        .expect("records > 0");
    let events = out
        .into_iter()
        .map(|mut m| {
            m.t_s -= first_fix_s;
            Event::Measurement(m)
        })
        .collect();
    let s = decoder.stats;
    Ok(Log {
        events,
        inputs: Vec::new(),
        params: Vec::new(),
        utc_at_t0_s: Some(first_fix_s),
        kind: "MAVLink telemetry log",
        summary: format!(
            "{records} frames: {} with sensor data, {} other messages, {} malformed, {relayed} GPS_RAW_INT repeating a fix taken; {skipped_bytes} bytes between records skipped",
            s.used, s.unused, s.malformed
        ),
    })
}

/// The decoder's input: every sensor a MAVLink log may carry, RAW_IMU scaled as ArduPilot's
/// when one of its autopilots is in the log.
fn input_spec(frames: &[(f64, &[u8])]) -> InputSpec {
    let mut mounting = Mounting::default();
    if from_ardupilot(frames) {
        mounting.raw_imu = RawImuScaling::ARDUPILOT;
    }
    InputSpec {
        name: "tlog".into(),
        url: Source::Log,
        format: Format::Mavlink,
        feeds: vec![
            Sensor::Imu,
            Sensor::Compass,
            Sensor::Depth,
            Sensor::WaterSpeed,
            Sensor::Gps,
        ],
        mounting,
        table: toml::Table::new(),
    }
}

/// The GPS_RAW_INTs seen, to tell a fix taken from the same fix relayed again.
#[derive(Default)]
struct Relays {
    /// (t_s, lat, lon) of the fixes of the last RELAYED_WITHIN_S.
    recent_fixes: Vec<(f64, i32, i32)>,
    newest_utc_us: u64,
}

impl Relays {
    /// Whether `g`, logged at `t_s`, repeats a fix taken: a UTC time not after the newest one,
    /// or without UTC the position of a recent fix. A new fix is noted.
    fn is_repeat(&mut self, t_s: f64, g: &GPS_RAW_INT_DATA) -> bool {
        self.recent_fixes.retain(|f| t_s - f.0 < RELAYED_WITHIN_S);
        let utc = g.time_usec >= UNIX_2000_US;
        let repeat = if utc {
            g.time_usec <= self.newest_utc_us
        } else {
            self.recent_fixes
                .iter()
                .any(|f| (f.1, f.2) == (g.lat, g.lon))
        };
        if repeat {
            return true;
        }
        if utc {
            self.newest_utc_us = g.time_usec;
        }
        self.recent_fixes.push((t_s, g.lat, g.lon));
        false
    }
}
