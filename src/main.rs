//! `sans`: parse the command line, run, map errors to exit codes (2: bad arguments, 1: failure).

mod cli;

use clap::Parser;
use cli::{Cli, Command};
use sans::config::Config;
use sans::offline::{self, Outage, RunError, RunRequest};
use sans::params::{parse_assignment, Listing, TomlListing};
use std::io::Write;
use std::process::ExitCode;

/// An error and the exit code it maps to.
struct Failure {
    code: u8,
    message: String,
}

impl From<RunError> for Failure {
    fn from(e: RunError) -> Self {
        Failure {
            code: 2,
            message: e.to_string(),
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("sans: error: {}", f.message);
            ExitCode::from(f.code)
        }
    }
}

fn dispatch(command: Command) -> Result<(), Failure> {
    match command {
        Command::Sim {
            scenario,
            seed,
            duration,
            config,
            sets,
            gps_outages,
            out,
        } => {
            let mut req = RunRequest::new(&scenario).seed(seed);
            req.duration_s = duration;
            if let Some(path) = config {
                let c = Config::load(&path).map_err(|e| Failure {
                    code: 2,
                    message: e.to_string(),
                })?;
                req.sets.extend(c.params);
            }
            for s in &sets {
                let (name, value) = parse_assignment(s).map_err(RunError::from)?;
                req = req.set(name, value);
            }
            for o in &gps_outages {
                req.gps_outages.push(o.parse::<Outage>()?);
            }
            req.validate()?;
            // Open the output before running: an unwritable path fails before minutes of simulation.
            let mut sink: Box<dyn Write> = if out == "-" {
                Box::new(std::io::stdout().lock())
            } else {
                Box::new(std::fs::File::create(&out).map_err(|e| Failure {
                    code: 1,
                    message: format!("cannot write '{out}': {e}"),
                })?)
            };
            let result = offline::run(&req)?;
            offline::write_csv(&result.rows, std::io::BufWriter::new(&mut sink)).map_err(|e| {
                Failure {
                    code: 1,
                    message: format!("cannot write '{out}': {e}"),
                }
            })?;
            let c = &result.counters;
            eprintln!(
                "sans: {} rows, {:.0} s simulated; horizontal error RMS {:.2} m, final {:.2} m; GPS fixes fused {}, withheld {}; inputs rejected {}",
                result.rows.len(),
                result.rows.last().map_or(0.0, |r| r.t_s),
                result.horizontal_rms_m(0.0),
                result.rows.last().map_or(0.0, |r| r.horizontal_error_m()),
                result.last.gps_fixes_used,
                result.gps_withheld,
                c.total_rejected(),
            );
            Ok(())
        }
        Command::Scenarios => {
            for s in sans::sim::SCENARIOS {
                println!("{:<14} {}", s.name, s.summary);
            }
            Ok(())
        }
        Command::Params { toml } => {
            if toml {
                print!("{TomlListing}");
            } else {
                print!("{Listing}");
            }
            Ok(())
        }
    }
}
