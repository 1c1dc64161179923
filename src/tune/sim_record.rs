//! `sans sim SCENARIO --record FILE`: a simulated run written as a SANS-RECORD recording, so
//! that the tuner (and `sans replay`) can take a simulation as they take a real recording.
//!
//! The simulated sensors speak the documented protocols, as real ones would:
//!
//! - input 0 `imu`, `format = "line"` (the SANS line protocol): `IMU,gx,gy,gz,ax,ay,az`
//!   (rad/s, m/s², body FRD: the sensor is mounted along the body), `HDG,deg` (the compass's
//!   own reading, before the deviation table), `SPEED,m_s`, `DEPTH,m`;
//! - input 1 `gps`, `format = "nmea"`: `$GPZDA` (the date) then `$GPGGA` (quality 2, DGPS, with
//!   the fix's satellites and HDOP, latitude and longitude to 1e-9 minute).
//!
//! Every value is written shortest-exact (ryu), so a replay sees the simulated IMU, speed and
//! depth bit for bit; headings go through degrees and positions through NMEA's degrees and
//! minutes, a rounding of 1e-15 rad and under a micrometre. The recording's `param` lines are
//! the parameters the scenario runs with (its gains, its calibrated deviation table); its
//! `utc0` the scenario's UTC at t = 0. What a recording cannot hold: a start point given to the
//! filter as its origin (golf-cart-dr): the replay takes its origin from the first fix instead.
//! `--gps-outage` withholds fixes from the simulated filter only; the recording keeps them all
//! (withhold them in the replay).

use crate::inputs::InputSpec;
use crate::measurement::{Measurement, Sample};
use crate::offline::{prepare, RunError, RunRequest};
use crate::replay::record::Recorder;
use crate::replay::Event;
use std::io::Write;

/// The two inputs of a simulated recording, as `[[input]]` tables. The URLs are placeholders:
/// a replay never opens them.
pub const INPUTS_TOML: &str = r#"
[[input]]
name = "imu"
url = "serial:/dev/sim-imu:115200"
format = "line"

[[input]]
name = "gps"
url = "serial:/dev/sim-gps:4800"
format = "nmea"
"#;

/// What was recorded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recorded {
    /// Simulated seconds.
    pub duration_s: f64,
    /// `d` records written (one per input per simulation step that had a measurement).
    pub chunks: u64,
    pub gps_fixes: u64,
}

/// The simulated inputs, as a recording declares them.
pub fn inputs() -> Vec<InputSpec> {
    crate::config::Config::parse(INPUTS_TOML, "sim inputs")
        .expect("the simulated inputs are valid")
        .inputs
}

fn num(x: f64) -> String {
    ryu::Buffer::new().format(x).to_string()
}

fn nmea_sentence(body: &str) -> String {
    let sum = body.bytes().fold(0u8, |a, b| a ^ b);
    format!("${body}*{sum:02X}\r\n")
}

/// Degrees as NMEA's `dddmm.mmmmmmmmm` and its hemisphere letter.
fn nmea_angle(deg: f64, degree_digits: usize, pos: char, neg: char) -> (String, char) {
    let a = deg.abs();
    let whole = a.floor();
    let minutes = (a - whole) * 60.0;
    (
        format!(
            "{:0width$}{:012.9}",
            whole as u32,
            minutes,
            width = degree_digits
        ),
        if deg < 0.0 { neg } else { pos },
    )
}

/// ZDA and GGA of one fix (UTC from the fix, else from `utc_s`).
fn gps_lines(fix: &crate::measurement::GpsFix, utc_s: f64) -> String {
    let utc = fix.utc_unix_s.unwrap_or(utc_s);
    let secs = utc.floor();
    let frac_ms = ((utc - secs) * 1000.0).round().min(999.0) as u32;
    let dt = chrono::DateTime::from_timestamp(secs as i64, 0).unwrap_or_default();
    use chrono::{Datelike, Timelike};
    let hms = format!(
        "{:02}{:02}{:02}.{:03}",
        dt.hour(),
        dt.minute(),
        dt.second(),
        frac_ms
    );
    let (lat, ns) = nmea_angle(fix.lat_deg, 2, 'N', 'S');
    let (lon, ew) = nmea_angle(fix.lon_deg, 3, 'E', 'W');
    let quality = match fix.fix {
        crate::measurement::FixType::NoFix => 0,
        crate::measurement::FixType::Fix2d | crate::measurement::FixType::Fix3d => 1,
        _ => 2,
    };
    let mut s = nmea_sentence(&format!(
        "GPZDA,{hms},{:02},{:02},{:04},00,00",
        dt.day(),
        dt.month(),
        dt.year()
    ));
    s += &nmea_sentence(&format!(
        "GPGGA,{hms},{lat},{ns},{lon},{ew},{quality},{:02},{},{:.2},M,0.0,M,,",
        fix.satellites.unwrap_or(8),
        fix.hdop.map_or(String::new(), |h| format!("{h:.2}")),
        fix.alt_m,
    ));
    s
}

/// The line-protocol line of a measurement (none for GPS, which goes to the NMEA input).
fn line_of(m: &Measurement) -> Option<String> {
    Some(match &m.sample {
        Sample::Imu(i) => format!(
            "IMU,{},{},{},{},{},{}\n",
            num(i.gyro_rad_s.x),
            num(i.gyro_rad_s.y),
            num(i.gyro_rad_s.z),
            num(i.accel_m_s2.x),
            num(i.accel_m_s2.y),
            num(i.accel_m_s2.z)
        ),
        Sample::Compass(c) => format!("HDG,{}\n", num(c.heading_rad.to_degrees())),
        Sample::WaterSpeed(w) => format!("SPEED,{}\n", num(w.speed_m_s)),
        Sample::Depth(d) => format!("DEPTH,{}\n", num(d.depth_m)),
        Sample::Magnetometer(f) => format!(
            "MAG,{},{},{}\n",
            num(f.field_body.x),
            num(f.field_body.y),
            num(f.field_body.z)
        ),
        Sample::Gps(_) => return None,
    })
}

/// One simulation step's measurements as the two inputs' bytes: the line input's chunk (when
/// the step has a non-GPS measurement), then one NMEA chunk per fix. `utc0`: the simulation's
/// UTC at t = 0, for a fix that carries no time of its own.
pub fn events_of(buf: &[Measurement], utc0: f64) -> Vec<Event> {
    let mut events = Vec::new();
    let Some(t_s) = buf.first().map(|m| m.t_s) else {
        return events;
    };
    let lines: String = buf.iter().filter_map(line_of).collect();
    if !lines.is_empty() {
        events.push(Event::Bytes {
            t_s,
            input: 0,
            bytes: lines.into_bytes(),
            datagram: false,
        });
    }
    for m in buf {
        if let Sample::Gps(fix) = &m.sample {
            // A late fix (SIM_GPS_LAT) is written when it arrives, as a receiver's would be:
            // replay it with SANS_GPS_LAT set to the same latency to date it back.
            events.push(Event::Bytes {
                t_s,
                input: 1,
                bytes: gps_lines(fix, utc0 + m.t_s).into_bytes(),
                datagram: false,
            });
        }
    }
    events
}

/// Simulates `req` and writes its sensors' output as a recording to `out`.
pub fn record<W: Write>(req: &RunRequest, out: W) -> Result<std::io::Result<Recorded>, RunError> {
    let prepared = prepare(req)?;
    Ok(write_recording(req, prepared, out))
}

/// Writes the simulation [`prepare`]d from `req` (a bad request fails there, before anything
/// is written) as a recording to `out`.
pub fn write_recording<W: Write>(
    req: &RunRequest,
    prepared: crate::offline::Prepared,
    out: W,
) -> std::io::Result<Recorded> {
    let (params, duration_s, utc0) = (
        prepared.params.clone(),
        prepared.duration_s,
        prepared.sim.utc_at_t0_s(),
    );
    let comment = format!(
        "simulated: sans sim {} --seed {} --duration {duration_s} --record (the input urls are placeholders)",
        req.scenario, req.seed
    );
    let mut rec = Recorder::start(out, &comment, utc0, &params, &inputs())?;
    let mut source = crate::offline::SimSource::new(prepared, Some(None));
    let mut done = Recorded {
        duration_s,
        chunks: 0,
        gps_fixes: 0,
    };
    while let Some((_, buf, _)) = source.step_alone() {
        for e in events_of(buf, utc0) {
            rec.event(&e)?;
            done.chunks += 1;
            if let Event::Bytes { input: 1, .. } = e {
                done.gps_fixes += 1;
            }
        }
    }
    rec.flush()?;
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nmea_angles_and_checksums() {
        assert_eq!(
            nmea_angle(36.5, 2, 'N', 'S'),
            ("3630.000000000".into(), 'N')
        );
        assert_eq!(
            nmea_angle(-121.75, 3, 'E', 'W'),
            ("12145.000000000".into(), 'W')
        );
        // The checksum example of NMEA 0183 texts.
        assert!(
            nmea_sentence("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")
                .starts_with("$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47")
        );
    }
}
