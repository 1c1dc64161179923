//! `sans sim`: a scenario offline through the filter, to a CSV and/or a recording.

use super::{bad_args, open_out, read_overrides, written, Failure};
use crate::cli::SimArgs;
use sans::offline::{self, RunRequest};
use std::io::Write;
use std::path::PathBuf;

/// `sans sim`'s arguments, checked: the run and where its outputs go.
pub struct SimConfig {
    pub req: RunRequest,
    /// The output CSV, "-" for standard output; `None`: only the recording.
    pub out: Option<String>,
    /// The recording of the simulated sensors.
    pub record: Option<PathBuf>,
}

impl SimConfig {
    /// Every argument checked, the scenario and the parameters included, before anything runs.
    pub fn from_args(a: SimArgs) -> Result<SimConfig, Failure> {
        let SimArgs {
            scenario,
            seed,
            duration,
            overrides,
            out,
            record,
        } = a;
        let mut req = RunRequest::new(&scenario).seed(seed);
        if let Some(d) = duration {
            if !(d.is_finite() && d > 0.0 && d <= 30.0 * 86_400.0) {
                return Err(bad_args(format!(
                    "--duration {d} is not a positive number of seconds (at most 30 days)"
                )));
            }
        }
        req.duration_s = duration;
        let o = read_overrides(&overrides)?;
        req.sets = o.sets;
        req.gps_outages = o.outages;
        req.validate()?;
        let length_s = match duration {
            Some(d) => d,
            None => sans::sim::find_scenario(&scenario)
                .map_or(f64::INFINITY, |s| s.build().default_duration_s),
        };
        // An outage that cannot withhold anything is refused, not run in silence.
        if let Some(g) = req.gps_outages.iter().find(|g| g.start_s >= length_s) {
            return Err(bad_args(format!(
                "--gps-outage {}:{} starts at or after the run's end ({length_s:.1} s simulated): it would withhold nothing",
                g.start_s, g.end_s
            )));
        }
        if out.is_none() && !req.gps_outages.is_empty() {
            return Err(bad_args(
                "--gps-outage withholds GPS from the filter, which runs only for --out; the recording of --record holds every fix".into(),
            ));
        }
        Ok(SimConfig { req, out, record })
    }
}

pub fn run(a: SimArgs) -> Result<(), Failure> {
    let c = SimConfig::from_args(a)?;
    // Open the outputs before running: an unwritable path fails before minutes of simulation.
    let sink = c.out.as_deref().map(open_out).transpose()?;
    if let Some(path) = &c.record {
        record_simulation(&c.req, path)?;
    }
    match (sink, c.out) {
        (Some(sink), Some(out)) => write_rows(&c.req, &out, sink),
        _ => Ok(()),
    }
}

/// The filter's rows to `sink` (`out` names it), then the run's figures on standard error.
fn write_rows(req: &RunRequest, out: &str, sink: Box<dyn Write>) -> Result<(), Failure> {
    // Rows are written as they come, not kept: a day's simulation at 10 Hz is 864 000.
    let mut csv = match offline::CsvRows::new(std::io::BufWriter::new(sink), false) {
        Ok(c) => c,
        // A reader that closed standard output (`| head`) has all it wanted: a quiet stop.
        Err(e) => return written(Err(e), out).map(|_| ()),
    };
    let mut failed = None;
    let (mut n, mut sum_sq_m2, mut last_row) = (0u64, 0.0, None);
    let result = offline::run_each(req, |row| {
        if let Err(e) = csv.write(std::slice::from_ref(&row)) {
            failed = Some(e);
            return false;
        }
        let err_m = row.horizontal_error_m();
        n += 1;
        sum_sq_m2 += err_m * err_m;
        last_row = Some((row.t_s, err_m));
        true
    })?;
    if !written(failed.map_or_else(|| csv.flush(), Err), out)? {
        return Ok(());
    }
    let c = &result.counters;
    let (last_t_s, last_err_m) = last_row.unwrap_or((0.0, 0.0));
    eprintln!(
        "sans: {} rows, {:.0} s simulated; horizontal error RMS {:.2} m, final {:.2} m; GPS fixes fused {}, withheld {}; inputs rejected {}",
        n,
        last_t_s,
        (sum_sq_m2 / n.max(1) as f64).sqrt(),
        last_err_m,
        result.last.gps_fixes_used,
        result.gps_withheld,
        c.total_rejected(),
    );
    Ok(())
}

/// `sans sim --record FILE`: the simulated sensors as a recording, written beside the file and
/// renamed over it when complete.
fn record_simulation(req: &RunRequest, path: &std::path::Path) -> Result<(), Failure> {
    let cannot = |e: std::io::Error| Failure {
        code: 1,
        message: format!("cannot write '{}': {e}", path.display()),
    };
    use sans::tune::sim_record;
    let prepared = sans::offline::prepare(req)?;
    let done =
        sans::atomic_file::write_with(path, |w| sim_record::write_recording(req, prepared, w));
    match done {
        Ok(d) => {
            eprintln!(
                "sans: recorded {:.0} s of {} (seed {}) to {}: {} chunks, {} GPS fixes",
                d.duration_s,
                req.scenario,
                req.seed,
                path.display(),
                d.chunks,
                d.gps_fixes
            );
            Ok(())
        }
        Err(e) => Err(cannot(e)),
    }
}
