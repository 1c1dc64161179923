//! The command line (clap definitions only).

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "sans",
    version,
    about = "SANS: a navigation unit for small autonomous underwater vehicles"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a scenario offline through the filter, as fast as the machine allows, to a CSV.
    Sim {
        /// A scenario name (see `sans scenarios`).
        scenario: String,
        /// Seed of every random error; the same seed gives the same output, bit for bit.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Simulated seconds (default: the scenario's own length).
        #[arg(long, allow_negative_numbers = true)]
        duration: Option<f64>,
        /// A TOML configuration file whose [params] are applied before --set (see configs/).
        #[arg(long)]
        config: Option<std::path::PathBuf>,
        /// Set a parameter, NAME=VALUE (repeatable; see `sans params`).
        #[arg(long = "set", value_name = "NAME=VALUE")]
        sets: Vec<String>,
        /// Withhold GPS from the filter in this window of simulated time, START_S:END_S
        /// (repeatable).
        #[arg(long = "gps-outage", value_name = "START_S:END_S")]
        gps_outages: Vec<String>,
        /// The output CSV ("-" for standard output).
        #[arg(long)]
        out: String,
    },
    /// List the scenarios, one line each.
    Scenarios,
    /// List every parameter with its default, range, unit and description.
    Params {
        /// Print a configuration file of every default instead (as configs/default.toml).
        #[arg(long)]
        toml: bool,
    },
}
