//! The persisted parameters: a TOML file in the configuration's `[params]` format, written
//! atomically (a temporary file beside it, flushed to disk, then renamed over it), so that a
//! crash, a full disk or a pulled plug leaves either the old file or the new one, never half.

use crate::config::Config;
use crate::params::Params;
use std::path::PathBuf;

/// What loading found.
#[derive(Debug)]
pub enum Loaded {
    /// The file's values, applied over the base.
    Values(Params),
    /// No file yet: the base stays.
    Missing,
    /// The file could not be used; it was moved aside (if it could be) and the base stays.
    Corrupt {
        error: String,
        moved_to: Option<PathBuf>,
    },
}

#[derive(Debug, Clone)]
pub struct ParamFile {
    pub path: PathBuf,
}

impl ParamFile {
    pub fn new(path: impl Into<PathBuf>) -> Self {
        ParamFile { path: path.into() }
    }

    /// Reads the file and applies its values over `base`.
    pub fn load(&self, base: &Params) -> Loaded {
        let text = match std::fs::read_to_string(&self.path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Loaded::Missing,
            Err(e) => {
                return Loaded::Corrupt {
                    error: format!("cannot read {}: {e}", self.path.display()),
                    moved_to: None,
                }
            }
        };
        match Config::parse(&text, &self.path.display().to_string()) {
            Ok(c) => {
                let mut p = base.clone();
                for (name, value) in &c.params {
                    p.set(name, *value)
                        .expect("Config::parse validated every value");
                }
                Loaded::Values(p)
            }
            Err(e) => {
                let aside = self
                    .path
                    .with_extension(format!("corrupt-{}", std::process::id()));
                let moved_to = std::fs::rename(&self.path, &aside).ok().map(|_| aside);
                Loaded::Corrupt {
                    error: e.to_string(),
                    moved_to,
                }
            }
        }
    }

    /// Writes every value atomically. On error the previous file is untouched.
    pub fn save(&self, params: &Params) -> std::io::Result<()> {
        let mut text = String::from(
            "# SANS parameters, saved by the unit on every accepted change.\n[params]\n",
        );
        for (d, v) in params.iter() {
            text.push_str(&format!("{} = {}\n", d.name, fmt_value(v)));
        }
        if let Some(dir) = self.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        crate::atomic_file::write(&self.path, text.as_bytes())
    }
}

/// A value as TOML: always with a decimal point or exponent, so it reads back as the same f64.
fn fmt_value(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains(['.', 'e', 'E']) || s.contains("inf") || s.contains("NaN") {
        s
    } else {
        format!("{s}.0")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::atomic_file::tmp_path;

    fn dir() -> PathBuf {
        let d = std::env::temp_dir().join(format!(
            "sans-pf-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn round_trips_exactly_and_replaces_atomically() {
        let f = ParamFile::new(dir().join("p.toml"));
        assert!(matches!(f.load(&Params::default()), Loaded::Missing));
        let mut p = Params::default();
        p.set("SANS_K4", 0.1).unwrap();
        p.set("SANS_DEV_120", -2.345678901234).unwrap();
        f.save(&p).unwrap();
        match f.load(&Params::default()) {
            Loaded::Values(q) => assert_eq!(q, p),
            other => panic!("{other:?}"),
        }
        assert!(!tmp_path(&f.path).exists());
    }

    #[test]
    fn a_corrupt_file_is_moved_aside_and_the_defaults_stay() {
        let f = ParamFile::new(dir().join("bad.toml"));
        std::fs::write(&f.path, "[params]\nSANS_K4 = \n").unwrap();
        match f.load(&Params::default()) {
            Loaded::Corrupt {
                moved_to: Some(m), ..
            } => {
                assert!(m.exists() && !f.path.exists());
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_full_disk_leaves_the_old_file_byte_for_byte() {
        // The temporary file is a symlink to /dev/full, where every write fails with ENOSPC.
        let f = ParamFile::new(dir().join("full.toml"));
        let old = b"[params]\nSANS_K1 = 0.25\n# kept\n";
        std::fs::write(&f.path, old).unwrap();
        let _ = std::fs::remove_file(tmp_path(&f.path));
        std::os::unix::fs::symlink("/dev/full", tmp_path(&f.path)).unwrap();
        let mut p = Params::default();
        p.set("SANS_K1", 0.5).unwrap();
        let e = f.save(&p).unwrap_err();
        assert_eq!(e.raw_os_error(), Some(28), "{e}"); // ENOSPC
        assert_eq!(std::fs::read(&f.path).unwrap(), old);
        assert!(std::fs::symlink_metadata(tmp_path(&f.path)).is_err());
    }

    #[test]
    fn a_directory_that_is_a_file_leaves_the_old_file_and_says_why() {
        // A parent that cannot hold the temporary file (here a regular file: ENOTDIR); a
        // read-only directory cannot be made for root, who runs these tests.
        let d = dir().join("ro");
        std::fs::create_dir_all(&d).unwrap();
        let f = ParamFile::new(d.join("p.toml"));
        std::fs::write(&f.path, b"[params]\n").unwrap();
        let blocked = ParamFile::new(f.path.join("inner.toml"));
        assert!(blocked.save(&Params::default()).is_err());
        assert_eq!(std::fs::read(&f.path).unwrap(), b"[params]\n");
    }
}
