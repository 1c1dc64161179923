//! Where the recorded data is: the NMEA logs and the BROAD trials that `sans compare` reads by
//! default (the tests and benches find them the same way, under the repository's own
//! `tests/data`).
//!
//! The directory is resolved when the command runs, never compiled in, so that an installed
//! binary or a copy of the repository moved elsewhere reads the data the user points it at:
//!
//! 1. the `--data DIR` flag, when given;
//! 2. else the environment variable [`DATA_ENV`] (`SANS_DATA`), when set and not empty;
//! 3. else [`DEFAULT_DATA_DIR`] (`tests/data`), relative to the current directory: the
//!    repository's own folder when run from its root.
//!
//! It holds `nmea/` (committed) and `broad/` (got by [`FETCH_COMMAND`]).

use std::ffi::OsString;
use std::path::{Path, PathBuf};

/// The environment variable naming the data directory when `--data` is not given.
pub const DATA_ENV: &str = "SANS_DATA";
/// The data directory when neither `--data` nor [`DATA_ENV`] says otherwise, relative to the
/// current directory.
pub const DEFAULT_DATA_DIR: &str = "tests/data";
/// The repository's command that puts the BROAD trials into `tests/data/broad` and checks the
/// committed NMEA logs.
pub const FETCH_COMMAND: &str = "tools/fetch-data.sh";

/// The data directory: `flag` (`--data`), else `$SANS_DATA`, else `tests/data`.
pub fn data_dir(flag: Option<&Path>) -> PathBuf {
    resolve(flag, std::env::var_os(DATA_ENV))
}

/// [`data_dir`] with the environment variable's value passed in (tests set no process-wide
/// variable, which would race with the other tests' threads).
fn resolve(flag: Option<&Path>, env: Option<OsString>) -> PathBuf {
    if let Some(dir) = flag {
        return dir.to_path_buf();
    }
    match env {
        Some(dir) if !dir.is_empty() => PathBuf::from(dir),
        _ => PathBuf::from(DEFAULT_DATA_DIR),
    }
}

/// What to say when a data file is not there: its path and the command that gets it.
pub fn missing(path: &Path) -> String {
    format!(
        "{} is missing: run {FETCH_COMMAND} in the repository (or {FETCH_COMMAND} --from DIR, \
         DIR holding broad/ and nmea/ as tests/data does)",
        path.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flag_wins_then_the_environment_then_tests_data() {
        let env = Some(OsString::from("/from/env"));
        assert_eq!(
            resolve(Some(Path::new("/from/flag")), env.clone()),
            Path::new("/from/flag")
        );
        assert_eq!(resolve(None, env), Path::new("/from/env"));
        assert_eq!(resolve(None, None), Path::new("tests/data"));
        // An empty variable (`SANS_DATA= sans compare`) is no directory: the default.
        assert_eq!(
            resolve(None, Some(OsString::new())),
            Path::new("tests/data")
        );
    }

    #[test]
    fn the_missing_message_names_the_file_and_the_command() {
        let m = missing(Path::new("tests/data/broad/01.csv"));
        assert!(m.starts_with("tests/data/broad/01.csv is missing: run tools/fetch-data.sh"));
        assert!(m.contains("--from DIR"), "{m}");
    }
}
