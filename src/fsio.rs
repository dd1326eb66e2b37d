//! Reading input files and writing outputs without surprises: only regular files are read (a
//! FIFO, a device or a directory is an error, not a hang or an endless read), every read has a
//! size cap, and every output is written to an exclusively created temporary file in its
//! target directory (unpredictable name, no symlink followed) and renamed into place, never
//! replacing an existing file unless asked to.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Caps on what one input file may be, by kind (docs/reliability.md, "Input limits").
pub mod limit {
    /// Configuration, scenario, route, calibration and DBC text files.
    pub const CONFIG_BYTES: u64 = 16 << 20;
    /// Terrain grids (an ESRI ASCII grid of 5e7 cells at ~6 bytes a cell).
    pub const TERRAIN_BYTES: u64 = 512 << 20;
    /// Chassis-test logs (a 10-hour CSV log at 100 Hz is ~0.3 GB).
    pub const LOG_BYTES: u64 = 1 << 30;
    /// One recording part (MCAP or candump), read whole.
    pub const RECORDING_BYTES: u64 = 4 << 30;
}

/// Errors reading an input file or writing an output.
#[derive(Debug, Error)]
pub enum FsError {
    #[error("cannot read {what} {path}: {error}")]
    Read {
        what: &'static str,
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{what} {path} is {kind}, not a regular file")]
    NotRegular {
        what: &'static str,
        path: PathBuf,
        kind: &'static str,
    },
    #[error("{what} {path} is {bytes} bytes; the limit is {limit} bytes")]
    TooLarge {
        what: &'static str,
        path: PathBuf,
        bytes: u64,
        limit: u64,
    },
    #[error("{what} {path} is not UTF-8 text (invalid byte at offset {offset})")]
    NotUtf8 {
        what: &'static str,
        path: PathBuf,
        offset: usize,
    },
    #[error("{path} already exists (use --force to replace it)")]
    Exists { path: PathBuf },
    #[error("cannot write {path}: {error}")]
    Write {
        path: PathBuf,
        error: std::io::Error,
    },
}

fn kind_of(t: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a file"
    }
}

fn read_error<'p>(
    path: &'p Path,
    what: &'static str,
) -> impl Fn(std::io::Error) -> FsError + Copy + 'p {
    move |error| FsError::Read {
        what,
        path: path.to_path_buf(),
        error,
    }
}

/// Opens `path` for reading if it is a regular file (symlinks followed), with its metadata.
fn open_regular(
    path: &Path,
    what: &'static str,
) -> Result<(std::fs::File, std::fs::Metadata), FsError> {
    let read_err = read_error(path, what);
    let not_regular = |meta: &std::fs::Metadata| FsError::NotRegular {
        what,
        path: path.to_path_buf(),
        kind: kind_of(meta.file_type()),
    };
    // Checked before opening: opening a FIFO for reading blocks until a writer appears.
    let meta = std::fs::metadata(path).map_err(read_err)?;
    if !meta.is_file() {
        return Err(not_regular(&meta));
    }
    let file = std::fs::File::open(path).map_err(read_err)?;
    // Re-checked on the open file: the path may have been swapped in between.
    let meta = file.metadata().map_err(read_err)?;
    if !meta.is_file() {
        return Err(not_regular(&meta));
    }
    Ok((file, meta))
}

/// Reads `path` whole: a regular file (symlinks followed) of at most `limit` bytes.
pub fn read_bytes(path: &Path, what: &'static str, limit: u64) -> Result<Vec<u8>, FsError> {
    let (file, meta) = open_regular(path, what)?;
    let too_large = |bytes| FsError::TooLarge {
        what,
        path: path.to_path_buf(),
        bytes,
        limit,
    };
    if meta.len() > limit {
        return Err(too_large(meta.len()));
    }
    let mut buf = Vec::with_capacity(usize::try_from(meta.len()).unwrap_or(0));
    // A file growing while it is read stops at the cap, plus one byte to notice.
    file.take(limit.saturating_add(1))
        .read_to_end(&mut buf)
        .map_err(read_error(path, what))?;
    if buf.len() as u64 > limit {
        return Err(too_large(buf.len() as u64));
    }
    Ok(buf)
}

/// The first `n` bytes (or fewer) of a regular file: enough to tell its format.
pub fn read_head(path: &Path, what: &'static str, n: u64) -> Result<Vec<u8>, FsError> {
    let (file, _) = open_regular(path, what)?;
    let mut buf = Vec::new();
    file.take(n)
        .read_to_end(&mut buf)
        .map_err(read_error(path, what))?;
    Ok(buf)
}

/// [`read_bytes`] as UTF-8 text.
pub fn read_text(path: &Path, what: &'static str, limit: u64) -> Result<String, FsError> {
    let bytes = read_bytes(path, what, limit)?;
    String::from_utf8(bytes).map_err(|e| FsError::NotUtf8 {
        what,
        path: path.to_path_buf(),
        offset: e.utf8_error().valid_up_to(),
    })
}

/// Whether an output may replace an existing file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Replace {
    /// Refuse when the target exists ([`FsError::Exists`]).
    Never,
    /// Replace it atomically (`--force`, or a file the tool owns such as a calibration it
    /// re-fits into the same place on purpose).
    Allowed,
}

impl Replace {
    /// The policy of a `--force` flag.
    pub fn from_force(force: bool) -> Self {
        if force { Self::Allowed } else { Self::Never }
    }
}

fn dir_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Writes `bytes` to `path` atomically: a temporary file created exclusively in the same
/// directory (created if needed), synced, then renamed into place. On any failure — a full
/// disk included — nothing is left behind and an existing `path` is untouched.
pub fn write_atomic(path: &Path, bytes: &[u8], replace: Replace) -> Result<(), FsError> {
    let err = |error| FsError::Write {
        path: path.to_path_buf(),
        error,
    };
    let dir = dir_of(path);
    std::fs::create_dir_all(&dir).map_err(err)?;
    if replace == Replace::Never && std::fs::symlink_metadata(path).is_ok() {
        return Err(FsError::Exists {
            path: path.to_path_buf(),
        });
    }
    let mut tmp = tempfile::Builder::new()
        .prefix(".benthic-")
        .suffix(".tmp")
        .tempfile_in(&dir)
        .map_err(err)?;
    tmp.write_all(bytes).map_err(err)?;
    tmp.as_file().sync_all().map_err(err)?;
    match replace {
        Replace::Allowed => tmp.persist(path).map(drop).map_err(|e| err(e.error)),
        Replace::Never => tmp.persist_noclobber(path).map(drop).map_err(|e| {
            if e.error.kind() == std::io::ErrorKind::AlreadyExists {
                FsError::Exists {
                    path: path.to_path_buf(),
                }
            } else {
                err(e.error)
            }
        }),
    }
}

/// Writes several outputs (e.g. the files of an `--out` directory): with [`Replace::Never`]
/// every target is checked first, so an existing file refuses the whole set before anything
/// is written; each file is then written by [`write_atomic`].
pub fn write_all_atomic(files: &[(PathBuf, Vec<u8>)], replace: Replace) -> Result<(), FsError> {
    if replace == Replace::Never
        && let Some((p, _)) = files
            .iter()
            .find(|(p, _)| std::fs::symlink_metadata(p).is_ok())
    {
        return Err(FsError::Exists { path: p.clone() });
    }
    for (p, bytes) in files {
        write_atomic(p, bytes, replace)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fifo_a_directory_and_a_device_are_refused_without_blocking() {
        let dir = tempfile::tempdir().expect("tempdir");
        let fifo = dir.path().join("log.fifo");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .is_ok_and(|s| s.success());
        if made {
            let e = read_bytes(&fifo, "log", 100).err().map(|e| e.to_string());
            assert_eq!(
                e.as_deref(),
                Some(format!("log {} is a FIFO, not a regular file", fifo.display()).as_str())
            );
        }
        let e = read_bytes(dir.path(), "log", 100)
            .err()
            .map(|e| e.to_string());
        assert!(e.is_some_and(|m| m.ends_with("is a directory, not a regular file")));
        let e = read_bytes(Path::new("/dev/zero"), "log", 100)
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("log /dev/zero is a character device, not a regular file")
        );
    }

    #[test]
    fn a_file_over_its_cap_is_refused_with_both_sizes() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("big.csv");
        std::fs::write(&p, vec![b'x'; 101]).expect("write");
        match read_bytes(&p, "log", 100) {
            Err(FsError::TooLarge { bytes, limit, .. }) => assert_eq!((bytes, limit), (101, 100)),
            other => panic!("expected TooLarge, got {other:?}"),
        }
        assert_eq!(read_bytes(&p, "log", 101).map(|b| b.len()).ok(), Some(101));
    }

    #[test]
    fn not_utf8_names_the_offset() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("t.toml");
        std::fs::write(&p, b"ab\xffc").expect("write");
        match read_text(&p, "config", 100) {
            Err(FsError::NotUtf8 { offset, .. }) => assert_eq!(offset, 2),
            other => panic!("expected NotUtf8, got {other:?}"),
        }
    }

    #[test]
    fn an_existing_output_is_kept_unless_replacing_is_allowed() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("out.csv");
        write_atomic(&p, b"first", Replace::Never).expect("first write");
        let e = write_atomic(&p, b"second", Replace::Never).err();
        assert!(matches!(e, Some(FsError::Exists { .. })), "{e:?}");
        assert_eq!(std::fs::read(&p).ok().as_deref(), Some(&b"first"[..]));
        write_atomic(&p, b"second", Replace::Allowed).expect("replace");
        assert_eq!(std::fs::read(&p).ok().as_deref(), Some(&b"second"[..]));
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .expect("list")
            .filter_map(|e| e.ok().map(|e| e.file_name()))
            .collect();
        assert_eq!(names.len(), 1, "temporary files left behind: {names:?}");
    }

    #[test]
    fn a_symlink_planted_in_the_directory_is_neither_followed_nor_replaced_silently() {
        let dir = tempfile::tempdir().expect("tempdir");
        let victim = dir.path().join("victim");
        std::fs::write(&victim, b"precious").expect("write");
        let out = dir.path().join("cal.toml");
        std::os::unix::fs::symlink(&victim, &out).expect("symlink");
        let e = write_atomic(&out, b"new", Replace::Never).err();
        assert!(matches!(e, Some(FsError::Exists { .. })), "{e:?}");
        write_atomic(&out, b"new", Replace::Allowed).expect("replace the link");
        assert_eq!(
            std::fs::read(&victim).ok().as_deref(),
            Some(&b"precious"[..])
        );
        assert_eq!(std::fs::read(&out).ok().as_deref(), Some(&b"new"[..]));
    }

    #[test]
    fn a_failed_write_leaves_nothing_behind() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("file");
        std::fs::write(&file, b"x").expect("write");
        let e = write_atomic(&file.join("out"), b"x", Replace::Never).err();
        assert!(matches!(e, Some(FsError::Write { .. })), "{e:?}");
        assert_eq!(std::fs::read(&file).ok().as_deref(), Some(&b"x"[..]));
    }
}
