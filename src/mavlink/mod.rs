//! The MAVLink side of the unit.

/// The generated dialect: common.xml plus SANS_CURRENT and SANS_FILTER_STATUS.
#[allow(
    clippy::all,
    unused,
    non_camel_case_types,
    non_snake_case,
    missing_docs
)]
pub mod dialect {
    include!(concat!(env!("OUT_DIR"), "/mod.rs"));
}

pub mod component;
pub mod frame;
pub mod telemetry;
