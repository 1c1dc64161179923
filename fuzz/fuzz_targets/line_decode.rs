//! Any text into the IMU line protocol decoder: an error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|line: &str| {
    let _ = sans::inputs::line::decode(line);
});
