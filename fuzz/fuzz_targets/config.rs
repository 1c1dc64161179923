//! Any text as the TOML configuration file: a configuration or an error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    let _ = sans::config::Config::parse(text, "fuzz");
});
