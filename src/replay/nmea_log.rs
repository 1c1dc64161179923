//! An NMEA 0183 log file, as chart plotters and loggers write it: one sentence a line, no
//! arrival times. Its clock is the UTC time of its best position sentence (GGA or GNS, else
//! RMC, else GLL), which starts each epoch; the sentences after it in the file are of the same
//! epoch and take its time. Times count from the first valid fix.
//!
//! An epoch whose time does not advance (a receiver repeating itself) is put half a second
//! after the one before, so the heading and speed of that epoch are still used; its fix is a
//! repeat and is not (see [`crate::inputs::nmea`]).

use super::{Event, Log, LogError};
use crate::inputs::nmea::sentence::{decode, Reading, UtcStamp};
use crate::inputs::nmea::{formatter, NmeaAssembler, NmeaMounting};
use crate::measurement::Sample;

/// The rank of a sentence as the log's clock; 0: it has no time to give.
fn clock_rank(formatter: &str) -> u8 {
    match formatter {
        "GGA" | "GNS" => 3,
        "RMC" => 2,
        "GLL" => 1,
        _ => 0,
    }
}

fn utc_of(r: &Reading) -> Option<UtcStamp> {
    match r {
        Reading::Fix { utc, .. } | Reading::NoFix { utc } => Some(*utc),
        _ => None,
    }
}

/// Reads a log; `gps_latency_s` as SANS_GPS_LAT, the instruments mounted as `mounting` says.
pub fn parse(
    bytes: &[u8],
    path: &str,
    gps_latency_s: f64,
    mounting: NmeaMounting,
) -> Result<Log, LogError> {
    let text = String::from_utf8_lossy(bytes);
    let clock_formatter = clock_formatter(&text, path)?;
    let mut assembler = NmeaAssembler::new(mounting);
    assembler.gps_latency_s = gps_latency_s;
    let mut events = Vec::new();
    let mut out = Vec::new();
    let mut clock = EpochClock::default();
    let mut first_date: Option<(i32, u32, u32)> = None;
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let f = formatter(line);
        let reading = decode(line);
        if let Ok(r) = &reading {
            if let Some(d) = date_of(r) {
                first_date.get_or_insert(d);
            }
            if f == clock_formatter {
                if let Some(tod) = utc_of(r).and_then(|u| u.time_of_day_s) {
                    clock.epoch(tod);
                }
            }
        }
        // Before the first epoch there is no time to give a sentence.
        let Some(t_s) = clock.clock_s else { continue };
        out.clear();
        match reading {
            Ok(r) => {
                assembler.feed_reading(t_s, f, r, &mut out);
            }
            Err(_) => {
                assembler.feed_line(t_s, line, &mut out);
            }
        }
        events.extend(out.drain(..).map(Event::Measurement));
    }
    let first_fix_s = from_first_fix(&mut events, path)?;
    let utc_at_t0_s = first_date.and_then(|(y, m, d)| {
        let midnight = chrono::NaiveDate::from_ymd_opt(y, m, d)?
            .and_hms_opt(0, 0, 0)?
            .and_utc()
            .timestamp() as f64;
        Some(midnight + first_fix_s)
    });
    let c = assembler.counts;
    Ok(Log {
        events,
        inputs: Vec::new(),
        params: Vec::new(),
        utc_at_t0_s,
        kind: "NMEA 0183 log",
        summary: format!(
            "{} sentences used, {} not used (other kinds), {} malformed, {} repeated fixes, {} void fixes",
            c.used, c.unused, c.malformed, c.repeated_fixes, c.no_fix
        ),
    })
}

/// The sentence that keeps the log's time: the best-ranked one that carries a time (a first
/// pass over the log).
fn clock_formatter(text: &str, path: &str) -> Result<String, LogError> {
    text.lines()
        .filter_map(|l| {
            let l = l.trim();
            let f = formatter(l);
            (clock_rank(f) > 0
                && decode(l)
                    .ok()
                    .and_then(|r| utc_of(&r)?.time_of_day_s)
                    .is_some())
            .then(|| (clock_rank(f), f.to_string()))
        })
        .max()
        .map(|(_, f)| f)
        .ok_or_else(|| LogError::Content {
            path: path.to_string(),
            why: "no GGA, GNS, RMC or GLL sentence with a time: the log has no clock".into(),
        })
}

/// The date a reading carries (a fix's, or a ZDA's).
fn date_of(r: &Reading) -> Option<(i32, u32, u32)> {
    utc_of(r).and_then(|u| u.date).or(match r {
        Reading::Time(u) => u.date,
        _ => None,
    })
}

/// The log's clock, stepped by each epoch's UTC time of day.
#[derive(Default)]
struct EpochClock {
    /// The epoch's time, s of the day of the first epoch (days added at midnight).
    clock_s: Option<f64>,
    day_offset_s: f64,
    last_tod: Option<f64>,
}

impl EpochClock {
    /// A new epoch at `tod` s of its day: a day on when the time goes back more than half a
    /// day; half a second on when it does not advance.
    fn epoch(&mut self, tod: f64) {
        if self.last_tod.is_some_and(|l| tod < l - 43_200.0) {
            self.day_offset_s += 86_400.0;
        }
        self.last_tod = Some(tod);
        let t = tod + self.day_offset_s;
        self.clock_s = Some(match self.clock_s {
            Some(c) if t <= c => c + 0.5,
            _ => t,
        });
    }
}

/// Counts the events' times from the first GPS fix; that fix's time on the log's clock, s.
fn from_first_fix(events: &mut [Event], path: &str) -> Result<f64, LogError> {
    let first_fix_s = events
        .iter()
        .find_map(|e| match e {
            Event::Measurement(m) if matches!(m.sample, Sample::Gps(_)) => Some(m.t_s),
            _ => None,
        })
        .ok_or_else(|| LogError::Content {
            path: path.to_string(),
            why: "no valid GPS fix in the log".into(),
        })?;
    for e in events.iter_mut() {
        if let Event::Measurement(m) = e {
            m.t_s -= first_fix_s;
        }
    }
    Ok(first_fix_s)
}
