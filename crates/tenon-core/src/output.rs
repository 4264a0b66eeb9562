//! Output files that never clobber: the one way every tenon tool writes a result file.
//!
//! [`OutputFile::create`] resolves where the bytes will land before anything is written: a
//! symlink is followed to its target (the link stays a link), and anything that is not a
//! regular file — a folder, a device node, a FIFO, a socket — is refused, so `--out /dev/sda`
//! or `--out some-dir` is an error up front and never replaced by a regular file. The bytes go
//! to a temporary file beside the target (same folder, so the rename is atomic on one file
//! system), which [`OutputFile::commit`] flushes, syncs and renames over the target, then syncs
//! the folder. An output that is dropped without a commit — an error, a Ctrl-C — removes its
//! temporary file, so no `.partial` is left behind and the old target is untouched.
//!
//! Written by hand on `std::fs` because the crates that do atomic writes (tempfile's
//! `persist`, atomicwrites) do not follow a symlink to its target nor refuse special files,
//! which is the point here; the whole job is forty lines.

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// Symlinks followed at most (as the kernel's ELOOP limit).
const MAX_LINKS: usize = 40;

/// Where a write to `path` lands: `path` itself, or the end of its chain of symlinks.
/// Refuses a target that exists and is not a regular file.
pub fn resolve_target(path: &Path) -> io::Result<PathBuf> {
    let mut p = path.to_path_buf();
    for _ in 0..MAX_LINKS {
        match std::fs::symlink_metadata(&p) {
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(p),
            Err(e) => return Err(e),
            Ok(m) if m.file_type().is_symlink() => {
                let link = std::fs::read_link(&p)?;
                p = match p.parent() {
                    Some(dir) if link.is_relative() => dir.join(link),
                    _ => link,
                };
            }
            Ok(m) if m.file_type().is_file() => return Ok(p),
            Ok(m) => {
                let what = if m.is_dir() {
                    "a folder"
                } else {
                    "not a regular file (a device, FIFO or socket)"
                };
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!("{} is {what}: refusing to replace it", p.display()),
                ));
            }
        }
    }
    Err(io::Error::new(
        io::ErrorKind::InvalidInput,
        format!("{}: more than {MAX_LINKS} symlinks", path.display()),
    ))
}

/// A file being written: a temporary beside its target until [`commit`](Self::commit).
#[derive(Debug)]
pub struct OutputFile {
    target: PathBuf,
    tmp: PathBuf,
    file: Option<BufWriter<File>>,
}

impl OutputFile {
    /// Checks the target (see [`resolve_target`]) and opens a fresh temporary file beside it.
    pub fn create(path: &Path) -> io::Result<Self> {
        let target = resolve_target(path)?;
        let name = target
            .file_name()
            .ok_or_else(|| {
                io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!("{} names no file", path.display()),
                )
            })?
            .to_string_lossy()
            .into_owned();
        // One temporary name per target: a process killed mid-write (SIGKILL cannot be
        // cleaned up after) leaves at most this one file, which the next write replaces.
        // Whatever stands there is removed, not followed, before a fresh file is made.
        let tmp = target.with_file_name(format!(".{name}.tmp"));
        match std::fs::remove_file(&tmp) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => {
                return Err(io::Error::new(
                    e.kind(),
                    format!("clearing {}: {e}", tmp.display()),
                ));
            }
            _ => {}
        }
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|e| io::Error::new(e.kind(), format!("creating {}: {e}", tmp.display())))?;
        Ok(Self {
            target,
            tmp,
            file: Some(BufWriter::new(file)),
        })
    }

    /// Writes `bytes` to `path` through a temporary file and a rename.
    pub fn write_all(path: &Path, bytes: &[u8]) -> io::Result<()> {
        let mut out = Self::create(path)?;
        out.write_all(bytes)?;
        out.commit()
    }

    /// Where the bytes will land (the symlink's target if `path` was one).
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Flushes and syncs the temporary file, renames it over the target and syncs the folder.
    pub fn commit(mut self) -> io::Result<()> {
        let Some(w) = self.file.take() else {
            return Ok(());
        };
        let file = w.into_inner().map_err(io::IntoInnerError::into_error)?;
        file.sync_all()?;
        drop(file);
        // The target may have been replaced by something else since create: check again.
        resolve_target(&self.target)?;
        std::fs::rename(&self.tmp, &self.target)?;
        if let Some(dir) = self.target.parent() {
            let dir = if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            };
            // A folder cannot be opened for syncing on every platform; the rename stands.
            if let Ok(d) = File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    }
}

impl Write for OutputFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match &mut self.file {
            Some(f) => f.write(buf),
            None => Err(io::Error::other("output already committed")),
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        match &mut self.file {
            Some(f) => f.flush(),
            None => Ok(()),
        }
    }
}

impl Drop for OutputFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("tenon-output-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn entries(d: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_symlink_is_followed_and_stays_a_link() {
        let d = dir("link");
        std::fs::write(d.join("real.csv"), b"old").unwrap();
        std::os::unix::fs::symlink("real.csv", d.join("link.csv")).unwrap();
        OutputFile::write_all(&d.join("link.csv"), b"new").unwrap();
        assert!(
            std::fs::symlink_metadata(d.join("link.csv"))
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert_eq!(std::fs::read(d.join("real.csv")).unwrap(), b"new");
        assert_eq!(entries(&d), ["link.csv", "real.csv"]);
    }

    #[test]
    fn devices_fifos_and_folders_are_refused_and_left_alone() {
        let d = dir("special");
        std::fs::create_dir(d.join("sub")).unwrap();
        for p in [Path::new("/dev/null"), &d.join("sub")] {
            let e = OutputFile::create(p).unwrap_err();
            assert_eq!(e.kind(), io::ErrorKind::InvalidInput, "{e}");
        }
        let dev = std::fs::metadata("/dev/null").unwrap();
        assert!(!dev.is_file());
        assert!(d.join("sub").is_dir());
        assert_eq!(entries(&d), ["sub"]);
    }

    #[test]
    fn an_uncommitted_output_leaves_no_temporary_and_the_old_file_intact() {
        let d = dir("drop");
        std::fs::write(d.join("out.csv"), b"old").unwrap();
        {
            let mut o = OutputFile::create(&d.join("out.csv")).unwrap();
            o.write_all(b"half a trace").unwrap();
        }
        assert_eq!(entries(&d), ["out.csv"]);
        assert_eq!(std::fs::read(d.join("out.csv")).unwrap(), b"old");
    }
}
