//! NMEA 0183: [`sentence`] decodes one sentence on its own (stateless); [`assembler`] makes one
//! input's stream of sentences into measurements (the best sentence of each epoch, the date,
//! a frozen GPS). Both PURE.

pub mod assembler;
pub mod sentence;

pub use assembler::{formatter, NmeaAssembler, NmeaCounts, NmeaMounting, Outcome, FROZEN_AFTER};
