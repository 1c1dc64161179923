//! Sensor decoders: one per device format, PURE (bytes in, readings out). The tasks that read
//! ports and the mapping of readings to measurements come with the real-sensor inputs.

pub mod nmea;
