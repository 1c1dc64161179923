//! Any text, line by line, into the NMEA assembler (which merges sentences into fixes and
//! headings, with state across lines): measurements or a count, never a panic. Each line is
//! received 0.1 s after the last, so the assembler's timeouts and its repeated-fix check run.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sans::inputs::nmea::{NmeaAssembler, NmeaMounting};

fuzz_target!(|text: &str| {
    let mut a = NmeaAssembler::new(NmeaMounting::default());
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        a.feed_line(k as f64 * 0.1, line, &mut out);
    }
});
