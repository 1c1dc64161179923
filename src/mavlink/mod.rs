//! The MAVLink side of the unit: PURE parts only (the sockets are in `crate::link`).

/// The generated dialect: common.xml plus SANS_CURRENT and SANS_FILTER_STATUS (crate
/// `sans-dialect`, built from dialect/sans.xml).
pub use sans_dialect as dialect;

pub mod autopilot;
pub mod component;
pub mod covariance;
pub mod frame;
pub mod signing;
pub mod telemetry;
