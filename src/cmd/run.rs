//! `sans run`: the unit as a MAVLink component; the arguments checked, then [`sans::run::run`].

use super::{no_simulator_sets, parse_sets, print_out, Failure};
use crate::cli::RunArgs;
use sans::config::Config;
use sans::link::LinkSpec;
use sans::mavlink::component::{Identity, DEFAULT_PERIPHERAL_COMPID};
use sans::run::{RunOptions, StartError};

pub fn run(a: RunArgs) -> Result<(), Failure> {
    let RunArgs {
        config,
        sets,
        links,
        sim,
        seed,
        speedup,
        duration,
        standalone: _,
        peripheral,
        sysid,
        compid,
        param_file,
        record,
        out,
        http,
        no_http,
        print_http_token,
    } = a;
    let bad = |message: String| Failure { code: 2, message };
    let sets = parse_sets(&sets)?;
    if print_http_token {
        let Some(path) = config.as_deref() else {
            return Err(bad(
                "--print-http-token needs --config FILE, the config with the [signing] key the token is made from".into(),
            ));
        };
        let loaded = sans::config::Config::load(path).map_err(|e| bad(e.to_string()))?;
        let Some(key) = loaded.signing_key else {
            return Err(bad(format!(
                "{}: no [signing] key, so web writes need no token",
                path.display()
            )));
        };
        return print_out(&format!("{}\n", sans::web::write_token(&key.0)));
    }
    // With [[input]] tables the unit runs on those sensors: the simulation's options
    // could not take effect.
    if let Some(path) = &config {
        let loaded = Config::load(path).map_err(|e| bad(e.to_string()))?;
        if !loaded.inputs.is_empty() {
            let given: Vec<&str> = [
                ("--sim", sim.is_some()),
                ("--seed", seed.is_some()),
                ("--speedup", speedup.is_some()),
            ]
            .iter()
            .filter(|(_, g)| *g)
            .map(|(n, _)| *n)
            .collect();
            if !given.is_empty() {
                return Err(bad(format!(
                    "{} {} for the built-in simulation, but {} has [[input]] tables: the unit runs on those sensors (leave {} out, or use a config without [[input]])",
                    given.join(", "),
                    if given.len() == 1 { "is" } else { "are" },
                    path.display(),
                    if given.len() == 1 { "it" } else { "them" },
                )));
            }
            no_simulator_sets(
                &sets,
                &format!("a run on the [[input]] tables of {}", path.display()),
            )?;
        }
    }
    let speedup = speedup.unwrap_or(1.0);
    if !(speedup.is_finite() && speedup > 0.0 && speedup <= 10_000.0) {
        return Err(bad(format!(
            "--speedup {speedup} is not a number in (0, 10000]"
        )));
    }
    if duration.is_some_and(|d| !(d.is_finite() && d > 0.0)) {
        return Err(bad(format!(
            "--duration {} is not a positive number of seconds",
            duration.unwrap_or(0.0)
        )));
    }
    if sysid == Some(0) {
        return Err(bad("--sysid 0 is the broadcast id; use 1 to 255".into()));
    }
    let identity = if peripheral {
        let compid = compid.unwrap_or(DEFAULT_PERIPHERAL_COMPID);
        if compid == 0 || compid == 1 {
            return Err(bad(format!(
                "--compid {compid} is not for a peripheral (1 is the autopilot's, 0 broadcast)"
            )));
        }
        Identity::peripheral(sysid, compid)
    } else {
        if compid.is_some_and(|c| c != 1) {
            return Err(bad(
                "--compid is for --peripheral; standalone the unit is component 1".into(),
            ));
        }
        Identity {
            system_id: sysid.unwrap_or(1),
            ..Identity::standalone()
        }
    };
    let links = if links.is_empty() {
        vec!["udpout:127.0.0.1:14550".to_string()]
    } else {
        links
    };
    let links = links
        .iter()
        .map(|l| l.parse::<LinkSpec>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad(e.to_string()))?;
    let param_file = param_file.unwrap_or_else(default_param_file);
    let opts = RunOptions {
        scenario: sim.unwrap_or_else(|| "auv-survey".to_string()),
        seed: seed.unwrap_or(1),
        speedup,
        sets,
        duration_s: duration,
        links,
        identity,
        config,
        param_file,
        record,
        out,
        http: match (http, no_http) {
            (_, true) => None,
            (Some(addr), false) => Some((addr, true)),
            (None, false) => Some((
                sans::web::DEFAULT_ADDR.parse().expect("a socket address"),
                false,
            )),
        },
    };
    sans::run::run(opts).map_err(|e| Failure {
        code: match e {
            StartError::Runtime(_) => 1,
            _ => 2,
        },
        message: e.to_string(),
    })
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
