//! Any bytes as a recording (`sans run --record`): a log or an error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let _ = sans::replay::record::parse(bytes, "fuzz");
});
