//! Any text into the NMEA sentence decoder: an error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|line: &str| {
    let _ = sans::inputs::nmea::sentence::decode(line);
});
