//! `sans`: parse the command line, run, map errors to exit codes (2: bad arguments, 1: failure).
//! Every error is one line `sans: error: …` on standard error; `--help` and `--version` print
//! and exit 0.

mod cli;
mod cmd;

use clap::Parser;
use cli::{Cli, Command};
use cmd::Failure;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                // What was asked for, wrapped to the terminal; a closed pipe is no failure.
                let _ = e.print();
                return ExitCode::SUCCESS;
            }
            let args: Vec<String> = std::env::args_os()
                .map(|a| a.to_string_lossy().into_owned())
                .collect();
            eprintln!("sans: error: {}", cli::error_line(&e, &args));
            return ExitCode::from(2);
        }
    };
    match dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("sans: error: {}", f.message);
            ExitCode::from(f.code)
        }
    }
}

/// Each command to its module.
fn dispatch(command: Command) -> Result<(), Failure> {
    match command {
        Command::Sim(a) => cmd::sim::run(a),
        Command::Run(a) => cmd::run::run(a),
        Command::Replay(a) => cmd::replay::run(a),
        Command::Compare(a) => cmd::compare::run(a),
        Command::Calibrate { what } => cmd::calibrate::run(what),
        Command::Plot(a) => cmd::plot::run(a),
        Command::Tune(a) => cmd::tune::run(a),
        Command::Scenarios => cmd::params::scenarios(),
        Command::Params(a) => cmd::params::run(a),
    }
}
