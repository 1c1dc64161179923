//! The persisted parameters: the values set through MAVLink, kept in a TOML file in the
//! configuration's `[params]` format, and nothing else.
//!
//! The parameters a unit runs with are layered, each layer over the one before
//! (docs/configuration.md, "Where a value comes from"):
//!
//! 1. the registry's defaults (`sans params`);
//! 2. the scenario's values, with the built-in simulation;
//! 3. the `[params]` table of `--config`;
//! 4. this file: only what was set through MAVLink (PARAM_SET), so that a value nobody set keeps
//!    following the layers below, as an autopilot stores a parameter only when it is set.
//!
//! The file is written atomically (a temporary file beside it, flushed to disk, renamed over
//! it), and only when a set value changes it; an existing file's comments and layout are kept
//! (`toml_edit`), so a file written by `sans tune --write-params` stays readable. A file that
//! cannot be read is moved aside under a name that says when, never over an earlier one, before
//! anything is written.

use crate::config::Config;
use std::path::{Path, PathBuf};

/// The values set through MAVLink, in the order they were first set (or the file holds them).
pub type Saved = Vec<(String, f64)>;

/// What loading found.
#[derive(Debug)]
pub enum Loaded {
    /// The values the file holds, each one validated against the registry.
    Values(Saved),
    /// No file yet.
    Missing,
    /// The file could not be used. It was moved aside to `moved_to` (its bytes untouched), or,
    /// when that failed, left where it is with the reason.
    Corrupt {
        error: String,
        moved_to: Result<PathBuf, String>,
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

    /// Reads the file. An unreadable one (not UTF-8, not TOML, an unknown name, a value out of
    /// range) is moved aside at once, so that no later save can overwrite it.
    pub fn load(&self) -> Loaded {
        let bytes = match std::fs::read(&self.path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Loaded::Missing,
            Err(e) => {
                // Unreadable as a file (a directory, no permission): nothing to move aside.
                return Loaded::Corrupt {
                    error: format!("cannot read {}: {e}", self.path.display()),
                    moved_to: Err("not a readable file".into()),
                };
            }
        };
        let parsed = String::from_utf8(bytes)
            .map_err(|e| format!("{}: not UTF-8 text ({e})", self.path.display()))
            .and_then(|text| {
                Config::parse(&text, &self.path.display().to_string()).map_err(|e| e.to_string())
            });
        match parsed {
            Ok(c) => Loaded::Values(c.params),
            Err(error) => Loaded::Corrupt {
                error,
                moved_to: self.move_aside(std::time::SystemTime::now()),
            },
        }
    }

    /// Moves the file to `NAME.corrupt-YYYYMMDDTHHMMSSZ` (UTC of `now`), with `-2`, `-3`, ...
    /// after it when that name is taken: an earlier corrupt file is never replaced.
    fn move_aside(&self, now: std::time::SystemTime) -> Result<PathBuf, String> {
        let stamp = utc_stamp(now);
        for n in 1..1000 {
            let suffix = match n {
                1 => format!(".corrupt-{stamp}"),
                n => format!(".corrupt-{stamp}-{n}"),
            };
            let aside = crate::atomic_file::sibling(&self.path, &suffix);
            // A hard link fails if the name exists (a rename would replace it), then the old
            // name goes: the bytes never move and are never copied.
            match std::fs::hard_link(&self.path, &aside) {
                Ok(()) => {
                    return std::fs::remove_file(&self.path)
                        .map(|()| aside)
                        .map_err(|e| format!("cannot remove {}: {e}", self.path.display()));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(_) if !aside.exists() => {
                    // A file system without hard links: rename to the free name.
                    return std::fs::rename(&self.path, &aside)
                        .map(|()| aside)
                        .map_err(|e| format!("cannot move it aside: {e}"));
                }
                Err(e) => return Err(format!("cannot move it aside: {e}")),
            }
        }
        Err("every corrupt-file name for this second is taken".into())
    }

    /// Writes `saved` atomically: the file's other contents (comments, layout, other tables)
    /// as they were, each saved value set in `[params]`, every other `[params]` entry removed.
    /// On error the previous file is untouched.
    pub fn save(&self, saved: &Saved) -> std::io::Result<()> {
        let mut doc = match std::fs::read_to_string(&self.path) {
            Ok(text) => text
                .parse::<toml_edit::DocumentMut>()
                .unwrap_or_else(|_| fresh_document()),
            Err(_) => fresh_document(),
        };
        if !doc.contains_table("params") {
            doc.insert("params", toml_edit::table());
        }
        let table = doc["params"]
            .as_table_mut()
            .expect("[params] was made a table above");
        let keep: Vec<String> = table
            .iter()
            .map(|(k, _)| k.to_string())
            .filter(|k| saved.iter().any(|(n, _)| n == k))
            .collect();
        table.retain(|k, _| keep.iter().any(|n| n == k));
        for (name, value) in saved {
            match table.get_mut(name).and_then(|i| i.as_value_mut()) {
                // In place, so a comment after the value stays with it.
                Some(v) => {
                    let decor = v.decor().clone();
                    *v = toml_edit::Value::from(*value);
                    *v.decor_mut() = decor;
                }
                None => {
                    table.insert(name, toml_edit::value(*value));
                }
            }
        }
        if let Some(dir) = self.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        crate::atomic_file::write(&self.path, doc.to_string().as_bytes())
    }
}

fn fresh_document() -> toml_edit::DocumentMut {
    let mut doc = toml_edit::DocumentMut::new();
    doc.decor_mut().set_prefix(
        "# SANS parameters set through MAVLink, saved by the unit when one is set. Every other\n\
         # parameter comes from --config, the scenario or the defaults (docs/configuration.md).\n",
    );
    doc
}

/// `20261217T201500Z`: UTC, to the second.
fn utc_stamp(t: std::time::SystemTime) -> String {
    use chrono::{Datelike, Timelike};
    let secs = t
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64);
    let d = chrono::DateTime::from_timestamp(secs, 0).unwrap_or_default();
    format!(
        "{:04}{:02}{:02}T{:02}{:02}{:02}Z",
        d.year(),
        d.month(),
        d.day(),
        d.hour(),
        d.minute(),
        d.second()
    )
}

/// The saved values that override a lower layer, as `NAME = saved (below: base)`; the rest
/// as `NAME = saved`. For the start-up line.
pub fn describe(saved: &Saved, base: &crate::params::Params) -> Vec<String> {
    saved
        .iter()
        .map(|(name, v)| {
            let below = base.get(name);
            if below.to_bits() == v.to_bits() {
                format!("{name} = {v}")
            } else {
                format!("{name} = {v} (over {below})")
            }
        })
        .collect()
}

/// `path` shown by its file name alone (STATUSTEXT has 50 bytes).
pub fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::atomic_file::tmp_path;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sans-pf-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn saved(v: &[(&str, f64)]) -> Saved {
        v.iter().map(|(n, x)| (n.to_string(), *x)).collect()
    }

    #[test]
    fn only_what_was_set_is_written_and_read_back_exactly() {
        let f = ParamFile::new(dir("rt").join("p.toml"));
        assert!(matches!(f.load(), Loaded::Missing));
        let s = saved(&[("SANS_K4", 0.1), ("SANS_DEV_120", -2.345678901234)]);
        f.save(&s).unwrap();
        match f.load() {
            Loaded::Values(mut v) => {
                v.sort_by(|a, b| a.0.cmp(&b.0));
                assert_eq!(v, [s[1].clone(), s[0].clone()]);
            }
            other => panic!("{other:?}"),
        }
        let text = std::fs::read_to_string(&f.path).unwrap();
        assert_eq!(text.matches(" = ").count(), 2, "{text}");
        assert!(!tmp_path(&f.path).exists());
    }

    #[test]
    fn comments_and_other_entries_order_survive_a_save() {
        let f = ParamFile::new(dir("keep").join("tuned.toml"));
        let old = "# written by sans tune\n[params]\n# the gains\nSANS_K1 = 0.2 # fitted\nSANS_K2 = 0.5\n";
        std::fs::write(&f.path, old).unwrap();
        f.save(&saved(&[
            ("SANS_K1", 0.25),
            ("SANS_K2", 0.5),
            ("SANS_K3", 0.01),
        ]))
        .unwrap();
        let text = std::fs::read_to_string(&f.path).unwrap();
        assert_eq!(
            text,
            "# written by sans tune\n[params]\n# the gains\nSANS_K1 = 0.25 # fitted\nSANS_K2 = 0.5\nSANS_K3 = 0.01\n"
        );
        // Removing a value (a reset) keeps the rest.
        f.save(&saved(&[("SANS_K2", 0.5)])).unwrap();
        assert_eq!(
            std::fs::read_to_string(&f.path).unwrap(),
            "# written by sans tune\n[params]\nSANS_K2 = 0.5\n"
        );
    }

    #[test]
    fn a_corrupt_file_is_moved_aside_byte_for_byte_never_over_an_earlier_one() {
        let d = dir("bad");
        let f = ParamFile::new(d.join("params.toml"));
        let t = std::time::UNIX_EPOCH + std::time::Duration::from_secs(1_797_538_500);
        let mut kept = Vec::new();
        for garbage in [
            &b"[params]\nSANS_K4 = \n"[..],
            b"\xff\xfe garbage \x00",
            b"[params]\nSANS_NOPE = 1.0\n",
        ] {
            std::fs::write(&f.path, garbage).unwrap();
            let aside = f.move_aside(t).unwrap();
            assert!(!f.path.exists());
            assert_eq!(std::fs::read(&aside).unwrap(), garbage);
            kept.push(aside);
        }
        let names: Vec<String> = kept.iter().map(|p| file_name(p)).collect();
        assert_eq!(
            names,
            [
                "params.toml.corrupt-20261217T201500Z",
                "params.toml.corrupt-20261217T201500Z-2",
                "params.toml.corrupt-20261217T201500Z-3"
            ]
        );
        // Through load: not UTF-8, not TOML, an unknown name: each is moved aside.
        for garbage in [
            &b"\xff\xfe"[..],
            b"[params\n",
            b"[params]\nSANS_NOPE = 1.0\n",
        ] {
            std::fs::write(&f.path, garbage).unwrap();
            match f.load() {
                Loaded::Corrupt {
                    moved_to: Ok(m), ..
                } => assert_eq!(std::fs::read(&m).unwrap(), garbage),
                other => panic!("{other:?}"),
            }
            assert!(!f.path.exists());
        }
    }

    #[test]
    fn a_full_disk_leaves_the_old_file_byte_for_byte() {
        // The temporary file is a symlink to /dev/full, where every write fails with ENOSPC.
        let f = ParamFile::new(dir("full").join("full.toml"));
        let old = b"[params]\nSANS_K1 = 0.25\n# kept\n";
        std::fs::write(&f.path, old).unwrap();
        std::os::unix::fs::symlink("/dev/full", tmp_path(&f.path)).unwrap();
        let e = f.save(&saved(&[("SANS_K1", 0.5)])).unwrap_err();
        assert_eq!(e.raw_os_error(), Some(28), "{e}"); // ENOSPC
        assert_eq!(std::fs::read(&f.path).unwrap(), old);
        assert!(std::fs::symlink_metadata(tmp_path(&f.path)).is_err());
    }

    #[test]
    fn a_directory_that_is_a_file_leaves_the_old_file_and_says_why() {
        // A parent that cannot hold the temporary file (here a regular file: ENOTDIR); a
        // read-only directory cannot be made for root, who runs these tests.
        let d = dir("ro");
        let f = ParamFile::new(d.join("p.toml"));
        std::fs::write(&f.path, b"[params]\n").unwrap();
        let blocked = ParamFile::new(f.path.join("inner.toml"));
        assert!(blocked.save(&Saved::new()).is_err());
        assert_eq!(std::fs::read(&f.path).unwrap(), b"[params]\n");
    }
}
