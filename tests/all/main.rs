//! One integration-test binary with a module per topic (it links once).

mod broad;
mod calibrate;
mod cli;
mod common;
mod compare;
mod docs;
mod estimator;
mod faults;
mod kalman;
mod layout;
mod logcal;
mod mag;
mod paper;
mod params;
mod plot;
mod properties;
mod reference;
mod replay;
mod robustness;
mod run_modes;
mod tune;
