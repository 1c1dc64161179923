//! Real sensor inputs, in one place: what each one is (the config's `[[input]]` tables), and the
//! decoder that turns its bytes into measurements. PURE: the bytes come from [`crate::link`]'s
//! tasks (serial, UDP, TCP) stamped on arrival, or from a recording or a log being replayed.
//!
//! ```text
//! device --bytes+arrival--> InputDecoder --lines--> nmea | tcm2 | line --reading--> Mounting
//!                                        --frames-> mavlink ------------reading-->  --Measurement--> estimator
//! ```
//!
//! - [`schema`]: the `[[input]]` table's keys read into an [`InputSpec`] ([`Format`], [`Source`],
//!   the sensors it feeds, the [`Mounting`]);
//! - [`decoder`]: [`InputDecoder`], one input's bytes to measurements, and its [`InputStats`];
//! - [`framing`]: lines out of a byte stream for the text formats;
//! - [`mounting`]: sensor axes to body axes, scale factors, offsets and the magnetometer's
//!   calibration, applied to every format's readings;
//! - one file per format, each its stateless decoder (a sentence or message in, a reading out)
//!   and then the input's use of it: [`nmea`] (its [`nmea::sentence`] decoder and the
//!   [`nmea::assembler`] that picks one fix and one heading per epoch), [`tcm2`], [`mod@line`] (the
//!   SANS line protocol), [`mavlink`] (sensor messages from an autopilot or an IMU board);
//! - [`text`]: what the text decoders share (their error, the XOR checksum, numbers).
//!
//! No decoder judges whether a value is plausible: the estimator does, and counts.

pub mod decoder;
pub mod framing;
pub mod line;
pub mod mavlink;
pub mod mounting;
pub mod nmea;
pub mod schema;
pub mod tcm2;
pub mod text;

pub use decoder::{InputDecoder, InputStats, Tuning};
pub use mounting::Mounting;
pub use schema::{Format, InputError, InputSpec, Source};
