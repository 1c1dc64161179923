//! `sans plot`: the figures of a run's CSV.

use super::{print_out, Failure};
use crate::cli::PlotArgs;

pub fn run(a: PlotArgs) -> Result<(), Failure> {
    plot(&a.csv, &a.out)
}

/// `sans plot`: the figures of a run's CSV; the files written on standard output, one a line,
/// and a note on standard error for each figure skipped.
fn plot(csv: &std::path::Path, out: &std::path::Path) -> Result<(), Failure> {
    use sans::plot::PlotError;
    let outcome = sans::plot::plot(csv, out).map_err(|e| Failure {
        // Bad input is the user's to fix (2); an output that cannot be written is a failure (1).
        code: match e {
            PlotError::OutDir { .. } | PlotError::Write { .. } => 1,
            _ => 2,
        },
        message: e.to_string(),
    })?;
    for (name, why) in &outcome.skipped {
        eprintln!("sans: {name} skipped: {why}");
    }
    let list: String = outcome
        .written
        .iter()
        .map(|p| format!("{}\n", p.display()))
        .collect();
    print_out(&list)?;
    eprintln!(
        "sans: {} figures ({} files) in {}",
        outcome.written.len() / 2,
        outcome.written.len(),
        out.display()
    );
    Ok(())
}
