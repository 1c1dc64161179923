//! The recording `sans run --record FILE` writes, and its reader. Text, one record a line, so
//! that it can be read, cut and diffed with the usual tools:
//!
//! ```text
//! SANS-RECORD 1                        the magic line
//! # ...                                comments (the start time, the command)
//! utc0 1765740000.123                  UTC at t = 0 of the run's clock, s since 1970
//! param SANS_K1 0.1                    every parameter the run started with
//! input 0 {name = "gps", ...}          each input's [[input]] table, as inline TOML
//! d 12.345678 0 2447504747412c...      bytes input 0 received at t = 12.345678 s (hex)
//! u 12.4 1 ...                         the same for one UDP datagram
//! d 15.0 0                            no bytes: input 0's stream began again (a reconnect)
//! p 30.1 SANS_K4 0.05                  a parameter set while running
//! c 41.0 calibrate                     a calibration at rest was started
//! c 50.0 restart                       the filter was restarted
//! ```
//!
//! Times are seconds of the run's monotonic clock since it started, written shortest-exact
//! (ryu), so a replay sees the very same f64 values and gives the same output bit for bit.

use super::{Event, Log, LogError};
use crate::inputs::InputSpec;
use std::io::Write;

pub const MAGIC: &str = "SANS-RECORD 1";

fn hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        s.push(DIGITS[(b >> 4) as usize] as char);
        s.push(DIGITS[(b & 15) as usize] as char);
    }
    s
}

fn unhex(s: &str) -> Option<Vec<u8>> {
    if s.len() % 2 != 0 {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

fn num(x: f64) -> String {
    ryu::Buffer::new().format(x).to_string()
}

/// Writes a recording as the run goes. Every write is flushed by the caller's buffer policy;
/// an error stops the recording, never the run.
pub struct Recorder<W: Write> {
    out: W,
}

impl<W: Write> Recorder<W> {
    pub fn start(
        mut out: W,
        comment: &str,
        utc_at_t0_s: f64,
        params: &crate::params::Params,
        inputs: &[InputSpec],
    ) -> std::io::Result<Self> {
        writeln!(out, "{MAGIC}")?;
        for line in comment.lines() {
            writeln!(out, "# {line}")?;
        }
        writeln!(out, "utc0 {}", num(utc_at_t0_s))?;
        for (def, value) in params.iter() {
            writeln!(out, "param {} {}", def.name, num(value))?;
        }
        for (i, spec) in inputs.iter().enumerate() {
            let inline = toml::Value::Table(spec.table.clone()).to_string();
            writeln!(out, "input {i} {}", inline.replace('\n', " "))?;
        }
        Ok(Recorder { out })
    }

    pub fn event(&mut self, e: &Event) -> std::io::Result<()> {
        match e {
            Event::Bytes {
                t_s,
                input,
                bytes,
                datagram,
            } => writeln!(
                self.out,
                "{} {} {input} {}",
                if *datagram { "u" } else { "d" },
                num(*t_s),
                hex(bytes)
            ),
            Event::Param { t_s, name, value } => {
                writeln!(self.out, "p {} {name} {}", num(*t_s), num(*value))
            }
            Event::Calibrate { t_s } => writeln!(self.out, "c {} calibrate", num(*t_s)),
            Event::Restart { t_s } => writeln!(self.out, "c {} restart", num(*t_s)),
            // Measurements come from bytes; a recording holds the bytes.
            Event::Measurement(_) | Event::Decoded(_) => Ok(()),
        }
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

pub fn parse(bytes: &[u8], path: &str) -> Result<Log, LogError> {
    let text = std::str::from_utf8(bytes).map_err(|e| LogError::Content {
        path: path.to_string(),
        why: format!("not text: {e}"),
    })?;
    let mut log = Log {
        events: Vec::new(),
        inputs: Vec::new(),
        params: Vec::new(),
        utc_at_t0_s: None,
        kind: "recording",
        summary: String::new(),
    };
    for (n, line) in text.lines().enumerate().skip(1) {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        record_line(line, &mut log).map_err(|why| LogError::Line {
            path: path.to_string(),
            line: n + 1,
            why,
        })?;
    }
    log.summary = format!(
        "{} events from {} input(s)",
        log.events.len(),
        log.inputs.len()
    );
    Ok(log)
}

/// One line of a recording into `log`, or why it cannot be read.
fn record_line(line: &str, log: &mut Log) -> Result<(), String> {
    let (kind, rest) = line.split_once(' ').ok_or("no fields")?;
    match kind {
        "utc0" => log.utc_at_t0_s = Some(record_time(rest)?),
        "param" => {
            let (name, v) = rest.split_once(' ').ok_or("param NAME VALUE")?;
            let v: f64 = v.parse().map_err(|_| "the value is not a number")?;
            log.params.push((name.to_string(), v));
        }
        "input" => {
            let spec = record_input(rest, log.inputs.len())?;
            log.inputs.push(spec);
        }
        "d" | "u" => {
            let mut f = rest.splitn(3, ' ');
            let t_s = record_time(f.next().unwrap_or(""))?;
            let input: usize = f
                .next()
                .and_then(|s| s.parse().ok())
                .filter(|i| *i < log.inputs.len())
                .ok_or("the input index names no declared input")?;
            let bytes = unhex(f.next().unwrap_or("")).ok_or("bad hex bytes")?;
            log.events.push(Event::Bytes {
                t_s,
                input,
                bytes,
                datagram: kind == "u",
            });
        }
        "p" => {
            let mut f = rest.splitn(3, ' ');
            let t_s = record_time(f.next().unwrap_or(""))?;
            let name = f.next().ok_or("p TIME NAME VALUE")?.to_string();
            let value: f64 = f
                .next()
                .and_then(|v| v.parse().ok())
                .ok_or("the value is not a number")?;
            log.events.push(Event::Param { t_s, name, value });
        }
        "c" => {
            let (t, what) = rest.split_once(' ').ok_or("c TIME WHAT")?;
            let t_s = record_time(t)?;
            log.events.push(match what {
                "calibrate" => Event::Calibrate { t_s },
                "restart" => Event::Restart { t_s },
                _ => return Err("unknown command (calibrate, restart)".into()),
            });
        }
        _ => return Err(format!("unknown record '{kind}'")),
    }
    Ok(())
}

/// A record's time, s: a finite number.
fn record_time(s: &str) -> Result<f64, String> {
    s.parse::<f64>()
        .ok()
        .filter(|t| t.is_finite())
        .ok_or_else(|| "the time is not a number".into())
}

/// An `input INDEX TABLE` line: the input's spec, which must be number `expected`.
fn record_input(rest: &str, expected: usize) -> Result<InputSpec, String> {
    let (i, table) = rest.split_once(' ').ok_or("input INDEX TABLE")?;
    let i: usize = i.parse().map_err(|_| "the input index is not a number")?;
    let value: toml::Value = toml::from_str(&format!("t = {table}"))
        .map_err(|e| format!("the input table is not TOML: {}", e.message()))?;
    let t = value
        .get("t")
        .and_then(|t| t.as_table())
        .ok_or("the input is not a table")?;
    if i != expected {
        return Err("inputs must be numbered 0, 1, 2, ... in order".into());
    }
    InputSpec::from_toml(i, t).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_round_trips_every_byte() {
        let all: Vec<u8> = (0..=255).collect();
        assert_eq!(unhex(&hex(&all)).unwrap(), all);
        assert_eq!(unhex("abc"), None);
        assert_eq!(unhex("zz"), None);
    }
}
