//! `sans compare`: both filters side by side over scenarios, NMEA logs and BROAD, one table.

use super::{bad_args, print_out, read_overrides, Failure};
use crate::cli::{self, CompareArgs};
use sans::compare::{self, CompareRequest};

/// `sans compare`'s arguments checked into the comparison's request, the sources named in
/// full (every scenario, every NMEA log of the data directory, the BROAD directory).
pub fn request(a: CompareArgs) -> Result<CompareRequest, Failure> {
    let CompareArgs {
        seeds,
        scenarios,
        duration,
        data,
        nmea_log,
        broad_dir,
        no_nmea,
        no_broad,
        threads,
        config,
        sets,
    } = a;
    let o = read_overrides(&cli::Overrides {
        config,
        sets,
        gps_outages: Vec::new(),
    })?;
    if threads == Some(0) {
        return Err(bad_args("--threads must be at least 1".into()));
    }
    // --data is where the NMEA log and the BROAD trials are looked for by default.
    let nmea_from_data = !no_nmea && nmea_log.is_empty();
    let broad_from_data = !no_broad && broad_dir.is_none();
    if data.is_some() && !nmea_from_data && !broad_from_data {
        return Err(bad_args(
            "--data is where the NMEA log and the BROAD trials are found, and neither is read from it here (--nmea-log/--no-nmea and --broad-dir/--no-broad): leave --data out".into(),
        ));
    }
    let data = sans::data::data_dir(data.as_deref());
    Ok(CompareRequest {
        scenarios: if scenarios.is_empty() {
            sans::sim::SCENARIOS
                .iter()
                .map(|s| s.name.to_string())
                .collect()
        } else {
            scenarios
        },
        seeds,
        duration_s: duration,
        sets: o.sets,
        nmea_logs: match (no_nmea, nmea_log.is_empty()) {
            (true, _) => Vec::new(),
            (false, true) => compare::nmea_logs_in(&data.join(compare::NMEA_DIR)),
            (false, false) => nmea_log,
        },
        broad_dir: (!no_broad).then(|| broad_dir.unwrap_or(data.join(compare::BROAD_DIR))),
        threads: threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
    })
}

pub fn run(a: CompareArgs) -> Result<(), Failure> {
    let req = request(a)?;
    let started = std::time::Instant::now();
    let table = compare::run(&req).map_err(|e| bad_args(e.to_string()))?;
    print_out(&table.to_string())?;
    eprintln!(
        "sans: compared {} scenario(s) over seeds 1..={}{}{} in {:.1} s",
        req.scenarios.len(),
        req.seeds,
        if !req.nmea_logs.is_empty() {
            ", the NMEA logs"
        } else {
            ""
        },
        if req.broad_dir.is_some() {
            ", BROAD"
        } else {
            ""
        },
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
