//! Input files read as what they are: the one way every tenon tool reads a file it is given.
//!
//! [`read_input`] refuses anything that is not a regular file — a folder, a device such as
//! `/dev/zero`, a FIFO, a socket — with an error that names the path and what it is, before a
//! byte is read, and refuses a file larger than the caller's bound before allocating for it. On
//! Linux the file is opened with `O_NONBLOCK`, so a FIFO put in the file's place between the
//! look and the open cannot block the open either; the opened handle is looked at again, and
//! the read is cut at the bound even if the file grows while it is read.
//!
//! Written by hand on `std::fs`: no crate reads a file with a size bound and a file-type check
//! on the opened handle, and the whole job is a few lines.

use std::fs::{File, Metadata, OpenOptions};
use std::io::{self, Read};
use std::path::Path;

/// Bound for a text configuration (TOML): a configuration is a few kilobytes.
pub const MAX_CONFIG_BYTES: u64 = 4 << 20;
/// Bound for a checkpoint: the paper's network with its target and optimizer is about 30 MB.
pub const MAX_CHECKPOINT_BYTES: u64 = 1 << 30;

/// Why an input file was not read.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// The path could not be looked at or read.
    #[error("{what} {path}")]
    Io {
        /// What the file is to the reader ("checkpoint").
        what: String,
        /// The path as given.
        path: String,
        #[source]
        /// The cause.
        source: io::Error,
    },
    /// The path is not a regular file.
    #[error("{what} {path} is {kind}, not a regular file: give the path of a file")]
    NotAFile {
        /// What the file is to the reader ("checkpoint").
        what: String,
        /// The path as given.
        path: String,
        /// What it is instead ("a device").
        kind: &'static str,
    },
    /// The file is larger than this input can be.
    #[error("{what} {path} is {len} bytes, more than the {max} bytes such a file can be")]
    TooLarge {
        /// What the file is to the reader ("checkpoint").
        what: String,
        /// The path as given.
        path: String,
        /// Its size, bytes.
        len: u64,
        /// The bound, bytes.
        max: u64,
    },
    /// A text input is not UTF-8.
    #[error("{what} {path} is not UTF-8 text (byte {at})")]
    NotText {
        /// What the file is to the reader ("checkpoint").
        what: String,
        /// The path as given.
        path: String,
        /// The first byte that is not UTF-8.
        at: usize,
    },
}

fn kind_of(m: &Metadata) -> &'static str {
    let t = m.file_type();
    if t.is_dir() {
        return "a folder";
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_socket() {
            return "a socket";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
    }
    "not a regular file"
}

/// Refuses a path that is not a regular file or is larger than `max_bytes`, without reading
/// it (the look before [`open_input`] opens it).
fn check_input(path: &Path, what: &str, max_bytes: u64) -> Result<u64, InputError> {
    let meta = std::fs::metadata(path).map_err(|source| InputError::Io {
        what: what.into(),
        path: path.display().to_string(),
        source,
    })?;
    check_meta(&meta, path, what, max_bytes)
}

fn check_meta(meta: &Metadata, path: &Path, what: &str, max: u64) -> Result<u64, InputError> {
    if !meta.is_file() {
        return Err(InputError::NotAFile {
            what: what.into(),
            path: path.display().to_string(),
            kind: kind_of(meta),
        });
    }
    if meta.len() > max {
        return Err(InputError::TooLarge {
            what: what.into(),
            path: path.display().to_string(),
            len: meta.len(),
            max,
        });
    }
    Ok(meta.len())
}

/// Opens `path` for reading after looking at it (`check_input`), and checks the opened
/// handle again.
pub fn open_input(path: &Path, what: &str, max_bytes: u64) -> Result<(File, u64), InputError> {
    check_input(path, what, max_bytes)?;
    let io_err = |source| InputError::Io {
        what: what.into(),
        path: path.display().to_string(),
        source,
    };
    let mut opts = OpenOptions::new();
    opts.read(true);
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::OpenOptionsExt;
        /// `O_NONBLOCK` on Linux (every architecture Rust supports there).
        const O_NONBLOCK: i32 = 0o4000;
        opts.custom_flags(O_NONBLOCK);
    }
    let file = opts.open(path).map_err(io_err)?;
    let meta = file.metadata().map_err(io_err)?;
    let len = check_meta(&meta, path, what, max_bytes)?;
    Ok((file, len))
}

/// The bytes of the regular file `path`, at most `max_bytes` of them; `what` names the input
/// in errors ("checkpoint", "shift file").
pub fn read_input(path: &Path, what: &str, max_bytes: u64) -> Result<Vec<u8>, InputError> {
    let (file, len) = open_input(path, what, max_bytes)?;
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|source| InputError::Io {
            what: what.into(),
            path: path.display().to_string(),
            source,
        })?;
    if bytes.len() as u64 > max_bytes {
        return Err(InputError::TooLarge {
            what: what.into(),
            path: path.display().to_string(),
            len: bytes.len() as u64,
            max: max_bytes,
        });
    }
    Ok(bytes)
}

/// The text of the regular file `path` ([`read_input`], then UTF-8).
pub fn read_input_text(path: &Path, what: &str, max_bytes: u64) -> Result<String, InputError> {
    let bytes = read_input(path, what, max_bytes)?;
    String::from_utf8(bytes).map_err(|e| InputError::NotText {
        what: what.into(),
        path: path.display().to_string(),
        at: e.utf8_error().valid_up_to(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("tenon-input-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_device_is_refused_before_it_is_read() {
        let e = read_input(Path::new("/dev/zero"), "checkpoint", MAX_CHECKPOINT_BYTES).unwrap_err();
        assert!(
            matches!(
                e,
                InputError::NotAFile {
                    kind: "a device",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("/dev/zero is a device"), "{e}");
    }

    #[test]
    fn a_folder_is_refused() {
        let d = scratch("dir");
        let e = read_input_text(&d, "config", MAX_CONFIG_BYTES).unwrap_err();
        assert!(e.to_string().contains("is a folder"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn a_fifo_is_refused_without_blocking() {
        let d = scratch("fifo");
        let p = d.join("pipe");
        let status = std::process::Command::new("mkfifo").arg(&p).status();
        if !matches!(status, Ok(s) if s.success()) {
            // No mkfifo on this system: nothing to make a FIFO with.
            assert!(!p.exists());
            return;
        }
        let e = read_input(&p, "shift file", MAX_CONFIG_BYTES).unwrap_err();
        assert!(e.to_string().contains("is a FIFO"), "{e}");
    }

    #[test]
    fn a_file_over_the_bound_is_refused_and_one_at_it_is_read() {
        let d = scratch("size");
        let p = d.join("f");
        std::fs::write(&p, vec![7u8; 100]).unwrap();
        let e = read_input(&p, "log", 99).unwrap_err();
        assert!(
            matches!(
                e,
                InputError::TooLarge {
                    len: 100,
                    max: 99,
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(read_input(&p, "log", 100).unwrap(), vec![7u8; 100]);
    }

    #[test]
    fn text_that_is_not_utf8_is_refused_with_the_byte() {
        let d = scratch("utf8");
        let p = d.join("c.toml");
        std::fs::write(&p, b"a = 1\n\xff").unwrap();
        let e = read_input_text(&p, "config", MAX_CONFIG_BYTES).unwrap_err();
        assert!(e.to_string().contains("byte 6"), "{e}");
    }

    #[test]
    fn a_missing_file_names_its_path() {
        let e = read_input(Path::new("/no/such/tenon/file"), "cell file", 10).unwrap_err();
        assert_eq!(e.to_string(), "cell file /no/such/tenon/file");
        let line = crate::error::chain(&e);
        assert!(
            line.starts_with("cell file /no/such/tenon/file: "),
            "{line}"
        );
        assert!(
            line.len() > "cell file /no/such/tenon/file: ".len(),
            "the cause: {line}"
        );
    }
}
