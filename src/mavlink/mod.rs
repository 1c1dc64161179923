//! The MAVLink side of the unit. [`component`], [`autopilot`], [`telemetry`], [`covariance`]
//! and [`frame`] are PURE (messages and the time in, messages out; the sockets are in
//! `crate::link`). [`signing`] is not: it reads the system clock for its timestamps
//! ([`signing::now_timestamp`]) and keeps them in a file beside the parameters.

/// The generated dialect: common.xml plus SANS_CURRENT and SANS_FILTER_STATUS (crate
/// `sans-dialect`, built from dialect/sans.xml).
pub use sans_dialect as dialect;

pub mod autopilot;
pub mod component;
pub mod covariance;
pub mod frame;
pub mod signing;
pub mod telemetry;
