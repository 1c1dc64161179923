//! Any bytes, framed as MAVLink, into the sensor-message decoder (both RAW_IMU scalings):
//! readings or none, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sans::mavlink::frame::Framer;
use sans::inputs::mavlink::{decode, RawImuScaling};

fuzz_target!(|bytes: &[u8]| {
    let mut framer = Framer::new();
    framer.push(bytes);
    while let Some((_, msg, _)) = framer.next_message_in_complete_input() {
        let _ = decode(&msg, &RawImuScaling::default());
        let _ = decode(&msg, &RawImuScaling::ARDUPILOT);
    }
});
