//! Any text as a BROAD trial's CSV: a trial or an error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    let _ = sans::replay::broad::parse(text, "fuzz");
});
