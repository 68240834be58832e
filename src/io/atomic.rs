//! Atomic writes: everything goes to a temporary sibling first and is renamed
//! into place, so a reader never sees a half-written file and a crash leaves
//! the previous version intact.

use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static COUNTER: AtomicU64 = AtomicU64::new(0);

fn sibling(dest: &Path, tag: &str) -> io::Result<PathBuf> {
    let parent = match dest.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    };
    let name = dest
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"))?
        .to_string_lossy()
        .into_owned();
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    Ok(parent.join(format!(".{name}.{tag}-{}-{n}", std::process::id())))
}

/// Writes `bytes` to `dest` atomically (temporary file in the same directory,
/// fsync, rename). Replaces an existing file.
pub fn write_file(dest: &Path, bytes: &[u8]) -> io::Result<()> {
    if let Some(p) = dest.parent() {
        if !p.as_os_str().is_empty() {
            std::fs::create_dir_all(p)?;
        }
    }
    let tmp = sibling(dest, "tmp")?;
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, dest)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Whether `dest` and `input` name the same file (through links and `..`);
/// a destination that does not exist yet is compared by its parent.
pub fn same_file(dest: &Path, input: &Path) -> bool {
    let canon = |p: &Path| -> Option<PathBuf> {
        std::fs::canonicalize(p).ok().or_else(|| {
            let parent = match p.parent() {
                Some(q) if !q.as_os_str().is_empty() => q,
                _ => Path::new("."),
            };
            Some(std::fs::canonicalize(parent).ok()?.join(p.file_name()?))
        })
    };
    matches!((canon(dest), canon(input)), (Some(a), Some(b)) if a == b)
}

/// Refuses a destination that is one of the command's inputs, whatever
/// `--force` says: an output never replaces what it was computed from.
pub fn refuse_inputs<'a>(
    dest: &Path,
    inputs: impl IntoIterator<Item = &'a Path>,
) -> io::Result<()> {
    for i in inputs {
        if same_file(dest, i) {
            return Err(io::Error::new(
                io::ErrorKind::AlreadyExists,
                format!(
                    "{} is an input of this command ({}); choose another output",
                    dest.display(),
                    i.display()
                ),
            ));
        }
    }
    Ok(())
}

/// A temporary directory beside its destination, removed on drop unless persisted.
#[derive(Debug)]
pub struct TempDir {
    path: PathBuf,
    keep: bool,
}

impl TempDir {
    /// Creates `.<name>.tmp-<pid>-<n>` next to `dest`.
    pub fn new_beside(dest: &Path) -> io::Result<Self> {
        if let Some(p) = dest.parent() {
            if !p.as_os_str().is_empty() {
                std::fs::create_dir_all(p)?;
            }
        }
        let path = sibling(dest, "tmp")?;
        std::fs::create_dir(&path)?;
        Ok(Self { path, keep: false })
    }
    /// The temporary directory.
    pub fn path(&self) -> &Path {
        &self.path
    }
    /// Renames the directory to `dest`. An existing `dest` is moved aside first
    /// and removed only after the rename succeeded.
    pub fn persist(mut self, dest: &Path) -> io::Result<()> {
        let old = if dest.exists() {
            let aside = sibling(dest, "old")?;
            std::fs::rename(dest, &aside)?;
            Some(aside)
        } else {
            None
        };
        if let Err(e) = std::fs::rename(&self.path, dest) {
            if let Some(a) = &old {
                let _ = std::fs::rename(a, dest);
            }
            return Err(e);
        }
        self.keep = true;
        if let Some(a) = old {
            let _ = std::fs::remove_dir_all(a);
        }
        Ok(())
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !self.keep {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_are_recognised_through_dots_and_links() {
        let d = tempfile::tempdir().expect("tmp");
        let a = d.path().join("cell.toml");
        write_file(&a, b"x").expect("write");
        let sub = d.path().join("sub");
        std::fs::create_dir(&sub).expect("mkdir");
        assert!(same_file(&sub.join("../cell.toml"), &a));
        #[cfg(unix)]
        {
            let l = d.path().join("link.toml");
            std::os::unix::fs::symlink(&a, &l).expect("symlink");
            assert!(same_file(&l, &a));
        }
        assert!(!same_file(&d.path().join("other.toml"), &a));
        let e = refuse_inputs(&sub.join("../cell.toml"), [a.as_path()]).expect_err("input");
        assert!(e.to_string().contains("is an input"), "{e}");
        assert!(refuse_inputs(&d.path().join("new.toml"), [a.as_path()]).is_ok());
    }

    #[test]
    fn write_file_replaces_and_leaves_no_temporaries() {
        let d = tempfile::tempdir().expect("tempdir");
        let p = d.path().join("a.json");
        write_file(&p, b"one").expect("write");
        write_file(&p, b"two").expect("write");
        assert_eq!(std::fs::read(&p).expect("read"), b"two");
        assert_eq!(std::fs::read_dir(d.path()).expect("ls").count(), 1);
    }

    #[test]
    fn dropped_temp_dir_is_removed_and_persist_replaces() {
        let d = tempfile::tempdir().expect("tempdir");
        let dest = d.path().join("bag");
        {
            let t = TempDir::new_beside(&dest).expect("tmp");
            std::fs::write(t.path().join("x"), b"1").expect("write");
        }
        assert_eq!(std::fs::read_dir(d.path()).expect("ls").count(), 0);
        for v in [b"1", b"2"] {
            let t = TempDir::new_beside(&dest).expect("tmp");
            std::fs::write(t.path().join("x"), v).expect("write");
            t.persist(&dest).expect("persist");
        }
        assert_eq!(std::fs::read(dest.join("x")).expect("read"), b"2");
        assert_eq!(std::fs::read_dir(d.path()).expect("ls").count(), 1);
    }
}
