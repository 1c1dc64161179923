//! Files replaced whole: written beside the old one as `NAME.tmp`, flushed to the disk, renamed
//! over it, and the directory synced so that the rename survives a power cut too. A crash, a
//! full disk or a bad directory leaves the old file or the new one, never half of one; on any
//! error the temporary file is removed.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// The temporary file `path` is written as first: `NAME.tmp` beside it.
pub fn tmp_path(path: &Path) -> PathBuf {
    sibling(path, ".tmp")
}

/// The file beside `path` whose name is `path`'s with `suffix` added (`NAME.tmp`).
pub fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(suffix);
    path.with_file_name(name)
}

/// Replaces `path` with what `fill` writes (buffered); returns what `fill` returns.
pub fn write_with<T>(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> io::Result<T>,
) -> io::Result<T> {
    let tmp = tmp_path(path);
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp)?);
        let out = fill(&mut w)?;
        let f = w.into_inner().map_err(io::IntoInnerError::into_error)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Some(dir) = dir {
            // The rename itself reaches the disk only with the directory.
            File::open(dir)?.sync_all()?;
        }
        Ok(out)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Replaces `path` with `bytes`.
pub fn write(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_with(path, |w| w.write_all(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = std::env::temp_dir().join(format!("sans-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.txt");
        write(&path, b"old").unwrap();
        let r = write_with(&path, |w| {
            w.write_all(b"half")?;
            Err::<(), _>(io::Error::other("the writer failed halfway"))
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert!(!tmp_path(&path).exists());
        assert_eq!(
            write_with(&path, |w| w.write_all(b"new").map(|_| 7)).unwrap(),
            7
        );
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
