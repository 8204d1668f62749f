//! Output files that exist whole or not at all.
//!
//! Every file the CLI writes (summary.json, trajectory.csv, the figures, the scenario of
//! `skein init`, the bench's scratch files) goes through [`AtomicFile`]: it is written under a
//! temporary name in its own folder (`.NAME.XXXXXX.tmp`, made by `tempfile`) and renamed onto
//! NAME — one `rename`, atomic on the same file system — only when every byte is written. A
//! file under its real name is therefore always whole: a failure while writing (disk full, a
//! file-size limit, the process killed) leaves the previous file of that name, if any, as it
//! was. On failure the temporary file is removed (on drop) and the error names the real file.
//!
//! - An existing symbolic link is followed: the file it points to is replaced, as a plain
//!   `File::create` would have written through the link.
//! - A path that exists but is not a regular file (`/dev/null`, `/dev/full`, a FIFO, a
//!   terminal) is written in place: there is nothing to rename onto, and renaming over a device
//!   node would replace it.
//! - New files get the usual permissions (0666 less the umask), not `tempfile`'s 0600.
//! - The guarantee is against failures of this process. Surviving a power cut as well would
//!   take an `fsync` per file before its rename, which skein does not pay.

use anyhow::{Context, Result};
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use tempfile::NamedTempFile;

/// A file being written; it appears under its real name on [`AtomicFile::commit`] only.
/// Dropped without a commit, it leaves no trace (the temporary file is removed).
#[derive(Debug)]
pub struct AtomicFile {
    /// The name the file is written for, as given (for messages).
    path: PathBuf,
    /// Where the temporary file is renamed to: `path`, or what its symbolic link points to.
    target: PathBuf,
    inner: Inner,
    clobber: bool,
}

#[derive(Debug)]
enum Inner {
    /// A temporary file beside the target.
    Temp(NamedTempFile),
    /// The target itself (not a regular file: a device or FIFO).
    InPlace(File),
}

impl AtomicFile {
    /// Starts writing `path`, which is replaced on commit if it exists.
    pub fn create(path: &Path) -> Result<Self> {
        Self::open(path, true)
    }

    /// Starts writing `path`, which must not exist when the file is committed (the check and the
    /// rename are one step: a file that appears meanwhile is not overwritten).
    pub fn create_new(path: &Path) -> Result<Self> {
        Self::open(path, false)
    }

    fn open(path: &Path, clobber: bool) -> Result<Self> {
        let cannot = || format!("cannot create {}", path.display());
        let target = match std::fs::symlink_metadata(path) {
            // A dangling link is replaced by the file.
            Ok(m) if m.file_type().is_symlink() && clobber => {
                std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
            }
            _ => path.to_path_buf(),
        };
        let inner = match std::fs::metadata(&target) {
            Ok(m) if !m.is_file() && clobber => Inner::InPlace(File::create(&target).with_context(cannot)?),
            _ => Inner::Temp(temp_beside(&target).with_context(cannot)?),
        };
        Ok(Self { path: path.to_path_buf(), target, inner, clobber })
    }

    /// The real name of the file (as given to [`AtomicFile::create`]).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Where the bytes are going until the commit (the temporary file, or the target itself
    /// when it is written in place).
    pub fn temp_path(&self) -> &Path {
        match &self.inner {
            Inner::Temp(t) => t.path(),
            Inner::InPlace(_) => &self.target,
        }
    }

    /// Puts the complete file under its real name. Errors name the real file; on error the
    /// temporary file is removed. A file that exists already is an error of kind
    /// `AlreadyExists` for [`AtomicFile::create_new`].
    pub fn commit(mut self) -> Result<()> {
        let cannot = |path: &Path| format!("cannot write {}", path.display());
        self.flush().with_context(|| cannot(&self.path))?;
        match self.inner {
            Inner::InPlace(_) => Ok(()),
            Inner::Temp(t) => {
                let done = if self.clobber { t.persist(&self.target) } else { t.persist_noclobber(&self.target) };
                // On error `PersistError` hands the temporary file back; dropping it removes it.
                done.map(drop).map_err(|e| e.error).with_context(|| cannot(&self.path))
            }
        }
    }
}

/// A new temporary file in `target`'s folder, named after it.
fn temp_beside(target: &Path) -> io::Result<NamedTempFile> {
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = target.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let prefix = format!(".{name}.");
    let mut b = tempfile::Builder::new();
    b.prefix(&prefix).suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        b.permissions(std::fs::Permissions::from_mode(0o666)); // less the umask, as File::create
    }
    b.tempfile_in(dir)
}

impl AtomicFile {
    /// The open file. (The temporary file's own `Write` would add its temporary path to every
    /// error message; the messages name the real file instead.)
    fn file(&mut self) -> &mut File {
        match &mut self.inner {
            Inner::Temp(t) => t.as_file_mut(),
            Inner::InPlace(f) => f,
        }
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file().write(buf)
    }

    fn write_all(&mut self, buf: &[u8]) -> io::Result<()> {
        self.file().write_all(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file().flush()
    }
}

/// Writes `path` with whatever `fill` writes, whole or not at all (see [`AtomicFile`]).
/// Errors name `path`.
pub fn write_with(path: &Path, fill: impl FnOnce(&mut AtomicFile) -> io::Result<()>) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    fill(&mut f).with_context(|| format!("cannot write {}", path.display()))?;
    f.commit()
}

/// Writes `bytes` to `path`, whole or not at all (see [`AtomicFile`]). Errors name `path`.
pub fn write(path: &Path, bytes: impl AsRef<[u8]>) -> Result<()> {
    write_with(path, |f| f.write_all(bytes.as_ref()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The names in `dir`, sorted.
    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> =
            std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        v.sort();
        v
    }

    /// A writer that fails after some bytes, as a full disk does.
    fn fill_then_fail(f: &mut AtomicFile) -> io::Result<()> {
        f.write_all(&[b'x'; 100_000])?;
        Err(io::Error::other("no space left (simulated)"))
    }

    #[test]
    fn failure_partway_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("summary.json");
        let e = write_with(&path, fill_then_fail).unwrap_err();
        assert_eq!(format!("{e:#}"), format!("cannot write {}: no space left (simulated)", path.display()));
        assert!(!path.exists());
        assert!(names(dir.path()).is_empty(), "no temporary file left: {:?}", names(dir.path()));
    }

    /// The temporary file is written beside the target, and only the commit shows it.
    #[test]
    fn file_appears_whole_on_commit_only() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("trajectory.csv");
        let mut f = AtomicFile::create(&path).unwrap();
        let temp = f.temp_path().to_path_buf();
        assert_eq!(temp.parent(), Some(dir.path()));
        let temp_name = temp.file_name().unwrap().to_string_lossy().into_owned();
        assert!(temp_name.starts_with(".trajectory.csv.") && temp_name.ends_with(".tmp"), "{temp_name}");
        f.write_all(b"t_s\n1\n").unwrap();
        assert!(!path.exists(), "not under its real name before the commit");
        f.commit().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"t_s\n1\n");
        assert_eq!(names(dir.path()), ["trajectory.csv"]);
    }

    /// A failed rewrite keeps the previous file, whole; a dropped file leaves nothing.
    #[test]
    fn failed_rewrite_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fig3.svg");
        write(&path, "old").unwrap();
        assert!(write_with(&path, fill_then_fail).is_err());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old");
        write(&path, "new").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "new");
        let mut f = AtomicFile::create(&dir.path().join("other")).unwrap();
        f.write_all(b"abandoned").unwrap();
        drop(f);
        assert_eq!(names(dir.path()), ["fig3.svg"]);
    }

    #[test]
    fn create_new_does_not_overwrite() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scenario.toml");
        let f = AtomicFile::create_new(&path).unwrap();
        std::fs::write(&path, "appeared meanwhile").unwrap();
        let e = f.commit().unwrap_err();
        let io = e.downcast_ref::<io::Error>().expect("an io::Error");
        assert_eq!(io.kind(), io::ErrorKind::AlreadyExists, "{e:#}");
        assert!(format!("{e:#}").starts_with(&format!("cannot write {}", path.display())), "{e:#}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "appeared meanwhile");
        assert_eq!(names(dir.path()), ["scenario.toml"]);
    }

    /// A folder that does not exist: the error names the file, before anything is written.
    #[test]
    fn missing_folder_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("no/such/summary.json");
        let e = AtomicFile::create(&path).unwrap_err();
        assert!(format!("{e:#}").starts_with(&format!("cannot create {}: ", path.display())), "{e:#}");
    }

    /// A bare file name is written in the current folder (its parent is "").
    #[test]
    fn bare_name_uses_the_current_folder() {
        let f = AtomicFile::create(Path::new("skein-atomic-test-never-committed")).unwrap();
        let temp = f.temp_path().to_path_buf();
        assert_eq!(temp.parent(), Some(std::env::current_dir().unwrap().as_path()));
        assert!(temp.exists());
        drop(f);
        assert!(!temp.exists());
    }

    #[cfg(unix)]
    #[test]
    fn symlink_is_followed_and_permissions_are_the_usual_ones() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("real.toml");
        std::fs::write(&real, "old").unwrap();
        let link = dir.path().join("link.toml");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        write(&link, "new").unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link stays a link");
        assert_eq!(std::fs::read_to_string(&real).unwrap(), "new");
        // As File::create makes them: 0666 less the umask, which never removes the owner's bits.
        let fresh = dir.path().join("fresh.json");
        write(&fresh, "{}").unwrap();
        std::fs::File::create(dir.path().join("plain")).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&fresh), mode(&dir.path().join("plain")), "not tempfile's private 0600");
    }

    /// A device is written in place, and a write error names it (`/dev/full`: disk full).
    #[cfg(target_os = "linux")]
    #[test]
    fn device_is_written_in_place_and_errors_name_it() {
        write(Path::new("/dev/null"), "discarded").unwrap();
        let e = write(Path::new("/dev/full"), "x").unwrap_err();
        let msg = format!("{e:#}");
        assert!(msg.starts_with("cannot write /dev/full: "), "{msg}");
        let io = e.downcast_ref::<io::Error>().expect("an io::Error");
        assert_eq!(io.raw_os_error(), Some(28), "ENOSPC: {msg}");
    }
}
