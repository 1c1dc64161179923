//! Any byte stream into a MAVLink link: framed (in chunks, as a serial port delivers them),
//! and every frame handed to the component, then its telemetry ticked. Replies and effects,
//! never a panic. The first byte sets the chunk size; the clock advances 10 ms per frame.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sans::estimator::{ComplementaryFilter, Estimator};
use sans::mavlink::component::{Component, Identity};
use sans::mavlink::frame::Framer;
use sans::params::Params;

fuzz_target!(|bytes: &[u8]| {
    let Some((&chunk, rest)) = bytes.split_first() else {
        return;
    };
    let chunk = chunk as usize + 1;
    let nav = ComplementaryFilter::new(Default::default()).state();
    // Both roles: a standalone unit and a peripheral that joins an autopilot it hears.
    for id in [Identity::standalone(), Identity::peripheral(None, 200)] {
        let mut c = Component::new(id, Params::default());
        let mut framer = Framer::new();
        let mut now_us = 0u64;
        for piece in rest.chunks(chunk) {
            framer.push(piece);
            while let Some((h, msg, _)) = framer.next_message() {
                now_us += 10_000;
                let _ = c.handle(&h, &msg, 0, now_us, &nav);
                let _ = c.tick(now_us, &nav);
            }
        }
    }
});
