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
//! * [`offline`]: a scenario run through the filter as fast as the machine allows, and its CSV;
//! * [`compare`]: both filters side by side on the scenarios, a real NMEA log and BROAD;
//! * [`data`]: where those recordings are found (`--data`, `SANS_DATA`, `tests/data`);
//! * [`mavlink`]: the dialect, framing, telemetry and the component's services (pure);
//! * [`link`]: the MAVLink links (UDP, TCP, serial), and [`run`]: `sans run`, the wiring;
//! * [`param_file`]: the parameters persisted atomically ([`atomic_file`]).
//! * [`plot`]: `sans plot`, a run's CSV drawn as the paper's figures.
//! * [`tune`]: `sans tune`, the gains that minimise an error on a log (Nelder–Mead).

pub mod atomic_file;
pub mod calibrate;
pub mod compare;
pub mod config;
pub mod data;
pub mod estimator;
pub mod inputs;
pub mod link;
pub mod mavlink;
pub mod measurement;
pub mod offline;
pub mod param_file;
pub mod params;
pub mod plot;
pub mod replay;
pub mod run;
pub mod sensors;
pub mod sim;
pub mod tune;
pub mod web;
