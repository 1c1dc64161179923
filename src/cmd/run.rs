//! `sans run`: the unit as a MAVLink component; the arguments checked, then [`sans::run::run`].

use super::{bad_args, given, no_simulator_sets, parse_sets, print_out, Failure};
use crate::cli::RunArgs;
use sans::config::Config;
use sans::link::LinkSpec;
use sans::mavlink::component::{Identity, DEFAULT_PERIPHERAL_COMPID};
use sans::run::{RunOptions, StartError};
use std::path::Path;

/// What `sans run`'s arguments ask for, checked.
pub enum RunConfig {
    /// `--print-http-token`: the token, printed, and nothing run.
    PrintToken(String),
    /// The unit, run until stopped.
    Run(Box<RunOptions>),
}

impl RunConfig {
    /// Every argument checked before a socket is opened or a sensor read.
    pub fn from_args(a: RunArgs) -> Result<RunConfig, Failure> {
        let sets = parse_sets(&a.sets)?;
        if a.print_http_token {
            return http_token(a.config.as_deref()).map(RunConfig::PrintToken);
        }
        if let Some(path) = &a.config {
            no_simulation_options(&a, path, &sets)?;
        }
        let speedup = a.speedup.unwrap_or(1.0);
        if !(speedup.is_finite() && speedup > 0.0 && speedup <= 10_000.0) {
            return Err(bad_args(format!(
                "--speedup {speedup} is not a number in (0, 10000]"
            )));
        }
        if a.duration.is_some_and(|d| !(d.is_finite() && d > 0.0)) {
            return Err(bad_args(format!(
                "--duration {} is not a positive number of seconds",
                a.duration.unwrap_or(0.0)
            )));
        }
        let identity = identity(a.peripheral, a.sysid, a.compid)?;
        let links = if a.links.is_empty() {
            vec!["udpout:127.0.0.1:14550".to_string()]
        } else {
            a.links
        };
        let links = links
            .iter()
            .map(|l| l.parse::<LinkSpec>())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| bad_args(e.to_string()))?;
        Ok(RunConfig::Run(Box::new(RunOptions {
            scenario: a.sim.unwrap_or_else(|| "auv-survey".to_string()),
            seed: a.seed.unwrap_or(1),
            speedup,
            sets,
            duration_s: a.duration,
            links,
            identity,
            config: a.config,
            param_file: a.param_file.unwrap_or_else(default_param_file),
            record: a.record,
            out: a.out,
            http: match (a.http, a.no_http) {
                (_, true) => None,
                (Some(addr), false) => Some((addr, true)),
                (None, false) => Some((
                    sans::web::DEFAULT_ADDR.parse().expect("a socket address"),
                    false,
                )),
            },
        })))
    }
}

pub fn run(a: RunArgs) -> Result<(), Failure> {
    match RunConfig::from_args(a)? {
        RunConfig::PrintToken(token) => print_out(&format!("{token}\n")),
        RunConfig::Run(opts) => sans::run::run(*opts).map_err(|e| Failure {
            code: match e {
                StartError::Runtime(_) => 1,
                _ => 2,
            },
            message: e.to_string(),
        }),
    }
}

/// The web page's write token, from the `[signing]` key of `config`.
fn http_token(config: Option<&Path>) -> Result<String, Failure> {
    let Some(path) = config else {
        return Err(bad_args(
            "--print-http-token needs --config FILE, the config with the [signing] key the token is made from".into(),
        ));
    };
    let loaded = Config::load(path).map_err(|e| bad_args(e.to_string()))?;
    let Some(key) = loaded.signing_key else {
        return Err(bad_args(format!(
            "{}: no [signing] key, so web writes need no token",
            path.display()
        )));
    };
    Ok(sans::web::write_token(&key.0))
}

/// With `[[input]]` tables in the config the unit runs on those sensors: the simulation's
/// options, and `--set`s of its parameters, could not take effect and are refused.
fn no_simulation_options(a: &RunArgs, path: &Path, sets: &[(String, f64)]) -> Result<(), Failure> {
    let loaded = Config::load(path).map_err(|e| bad_args(e.to_string()))?;
    if loaded.inputs.is_empty() {
        return Ok(());
    }
    let given = given(&[
        ("--sim", a.sim.is_some()),
        ("--seed", a.seed.is_some()),
        ("--speedup", a.speedup.is_some()),
    ]);
    if !given.is_empty() {
        return Err(bad_args(format!(
            "{} {} for the built-in simulation, but {} has [[input]] tables: the unit runs on those sensors (leave {} out, or use a config without [[input]])",
            given.join(", "),
            if given.len() == 1 { "is" } else { "are" },
            path.display(),
            if given.len() == 1 { "it" } else { "them" },
        )));
    }
    no_simulator_sets(
        sets,
        &format!("a run on the [[input]] tables of {}", path.display()),
    )
}

/// The unit's MAVLink identity: standalone (system 1 unless `--sysid`, component 1), or a
/// peripheral (component 200 unless `--compid`; never 0 or 1).
fn identity(peripheral: bool, sysid: Option<u8>, compid: Option<u8>) -> Result<Identity, Failure> {
    if sysid == Some(0) {
        return Err(bad_args(
            "--sysid 0 is the broadcast id; use 1 to 255".into(),
        ));
    }
    if peripheral {
        let compid = compid.unwrap_or(DEFAULT_PERIPHERAL_COMPID);
        if compid == 0 || compid == 1 {
            return Err(bad_args(format!(
                "--compid {compid} is not for a peripheral (1 is the autopilot's, 0 broadcast)"
            )));
        }
        Ok(Identity::peripheral(sysid, compid))
    } else {
        if compid.is_some_and(|c| c != 1) {
            return Err(bad_args(
                "--compid is for --peripheral; standalone the unit is component 1".into(),
            ));
        }
        Ok(Identity {
            system_id: sysid.unwrap_or(1),
            ..Identity::standalone()
        })
    }
}

/// ~/.local/state/sans/params.toml (the XDG state directory), or ./sans-params.toml without a
/// home directory.
fn default_param_file() -> std::path::PathBuf {
    match std::env::var_os("XDG_STATE_HOME").or_else(|| {
        std::env::var_os("HOME").map(|h| {
            let mut p = std::path::PathBuf::from(h);
            p.push(".local/state");
            p.into_os_string()
        })
    }) {
        Some(base) => std::path::PathBuf::from(base).join("sans/params.toml"),
        None => std::path::PathBuf::from("sans-params.toml"),
    }
}
