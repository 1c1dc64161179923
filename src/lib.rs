//! SANS: a navigation unit for small autonomous underwater vehicles.
//!
//! Data flows one way:
//!
//! ```text
//! sim (truth + sensor models) ---------------Measurement--+
//! link (sockets) --bytes--> inputs (decoders) --Measurement--+--> estimator (pure) --NavState-->
//!     rows (CSV), mavlink (telemetry to every link), web (the page)
//! ```
//!
//! * [`measurement`]: timestamped samples in SI units, the estimator's only input;
//! * [`estimator`]: the paper's complementary filter and the error-state Kalman filter, pure
//!   and deterministic;
//! * [`params`]: the one parameter registry, and [`config`]: the TOML file that sets it;
//! * [`sim`]: truth trajectories, sensor error models and the named scenarios;
//! * [`offline`]: a scenario run through the filter as fast as the machine allows, and its CSV;
//! * [`inputs`]: the `[[input]]` tables, each input's stateful decoder (framing, mounting,
//!   calibration) from bytes to measurements, and below it one stateless decoder per format
//!   (NMEA 0183, TCM2, the line protocol, MAVLink sensor messages);
//! * [`replay`]: logs read into events (a recording, NMEA, .tlog, BROAD) and the runner that puts
//!   them, or a live run's inputs, through the filter;
//! * [`compare`]: both filters side by side on the scenarios, a real NMEA log and BROAD;
//! * [`data`]: where those recordings are found (`--data`, `SANS_DATA`, `tests/data`);
//! * [`mavlink`]: the dialect, framing, telemetry and the component's services (pure), and
//!   signing (clock and file);
//! * [`port`]: the URLs of links and inputs, parsed (pure);
//! * [`link`]: the MAVLink links and sensor inputs (UDP, TCP, serial), and [`run`]: `sans run`,
//!   the real-time loop;
//! * [`web`]: the unit's web page while it runs;
//! * [`param_file`]: the parameters persisted atomically ([`atomic_file`]);
//! * [`calibrate`]: `sans calibrate`, the compass deviation table, hard and soft iron (and the
//!   magnetometer correction and tilt-compensated heading they feed), gyro biases;
//! * [`plot`]: `sans plot`, a run's CSV drawn as the paper's figures;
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
pub mod port;
pub mod replay;
pub mod run;
pub mod sim;
pub mod tune;
pub mod web;
