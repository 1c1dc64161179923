//! Any text into the TCM2 compass decoder: an error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|line: &str| {
    let _ = sans::inputs::tcm2::decode(line);
});
