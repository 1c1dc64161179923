//! A MAVLink telemetry log (.tlog), as QGroundControl, MAVProxy and Mission Planner write it:
//! each record is the time it was received (8 bytes, big-endian, µs since 1970) and one
//! MAVLink 1 or 2 frame. Its sensor messages (HIGHRES_IMU, SCALED_IMU*, RAW_IMU,
//! SCALED_PRESSURE*, GPS_RAW_INT) are decoded as a `mavlink` input with the default mounting
//! would be; everything else is skipped. Times count from the first GPS fix.

use super::{Event, Log, LogError};
use crate::inputs::{Format, InputDecoder, InputSpec, Mounting, Source, Tuning};
use crate::measurement::{FixType, Sample, Sensor};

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

pub fn parse(bytes: &[u8], path: &str, tuning: &Tuning) -> Result<Log, LogError> {
    let spec = InputSpec {
        name: "tlog".into(),
        url: Source::Log,
        format: Format::Mavlink,
        feeds: vec![Sensor::Imu, Sensor::Compass, Sensor::Depth, Sensor::Gps],
        mounting: Mounting::default(),
        table: toml::Table::new(),
    };
    let mut decoder = InputDecoder::new(spec);
    let mut out = Vec::new();
    let mut p = 0;
    let mut records = 0u64;
    let mut skipped_bytes = 0u64;
    let mut first_t: Option<f64> = None;
    while p + 8 < bytes.len() {
        let stamp = u64::from_be_bytes(bytes[p..p + 8].try_into().expect("8 bytes"));
        let t_s = stamp as f64 * 1e-6;
        let plausible = (946_684_800.0..4_102_444_800.0).contains(&t_s); // 2000..2100
        match frame_len(&bytes[p + 8..]).filter(|n| plausible && p + 8 + n <= bytes.len()) {
            Some(n) => {
                first_t.get_or_insert(t_s);
                // A frame on its own, as a datagram: a bad one never swallows the next record.
                decoder.feed(t_s, &bytes[p + 8..p + 8 + n], true, tuning, &mut out);
                records += 1;
                p += 8 + n;
            }
            None => {
                // Not a record here (a truncated write, garbage): resynchronise byte by byte.
                skipped_bytes += 1;
                p += 1;
            }
        }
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
            "{records} frames: {} with sensor data, {} other messages, {} malformed; {skipped_bytes} bytes between records skipped",
            s.used, s.unused, s.malformed
        ),
    })
}
