//! SANS: a navigation unit for small autonomous underwater vehicles.
//!
//! Data flows one way:
//!
//! ```text
//! sim (truth + sensor models) --Measurement--> estimator (pure) --NavState--> output (CSV)
//! ```
//!
//! * [`measurement`]: timestamped samples in SI units, the estimator's only input;
//! * [`estimator`]: the paper's complementary filter, pure and deterministic;
//! * [`params`]: the one parameter registry, and [`config`]: the TOML file that sets it;
//! * [`sim`]: truth trajectories, sensor error models and the named scenarios;
//! * [`offline`]: a scenario run through the filter as fast as the machine allows, and its CSV.

pub mod config;
pub mod estimator;
pub mod mavlink;
pub mod measurement;
pub mod offline;
pub mod params;
pub mod sim;
