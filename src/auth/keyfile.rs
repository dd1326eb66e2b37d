//! Command key files: a TOML key ring (`current`, optional `previous`, 32 hex digits each)
//! readable by its owner only, and the generator of new ones (`benthic keygen`).

use super::{CommandKey, KeyId, KeyRing};
use crate::fsio::{self, FsError, Replace};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

/// A key file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    #[error(transparent)]
    Fs(#[from] FsError),
    #[error(
        "key file {path} has mode {mode:04o}: readable or writable by group or others; \
         allowed: owner only (chmod 600 {path}, or systemd LoadCredential=)"
    )]
    Exposed { path: PathBuf, mode: u32 },
    #[error("key file {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("key file {path}: {field} = {reason}; allowed: 32 hex digits (an AES-128 key)")]
    BadKey {
        path: PathBuf,
        field: &'static str,
        reason: String,
    },
    #[error("key file {path}: `previous` is the same key as `current`")]
    SameKeys { path: PathBuf },
    #[error("cannot read random bytes for a new key: {0}")]
    Random(std::io::Error),
}

/// Key files are a few lines; anything larger is not one.
const KEY_FILE_BYTES: u64 = 4096;

#[derive(serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
struct RingToml {
    current: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    previous: Option<String>,
}

fn parse_hex(path: &Path, field: &'static str, s: &str) -> Result<[u8; 16], KeyFileError> {
    let bad = |reason: String| KeyFileError::BadKey {
        path: path.to_path_buf(),
        field,
        reason,
    };
    let s = s.trim();
    if s.len() != 32 {
        return Err(bad(format!("{} characters", s.len())));
    }
    let mut out = [0u8; 16];
    for (i, b) in out.iter_mut().enumerate() {
        let pair = s
            .get(2 * i..2 * i + 2)
            .ok_or_else(|| bad("not ASCII".into()))?;
        *b = u8::from_str_radix(pair, 16)
            .map_err(|_| bad(format!("{pair:?} at digit {} is not hex", 2 * i + 1)))?;
    }
    Ok(out)
}

fn hex(bytes: &[u8; 16]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Parses key-file text (`path` names it in errors).
pub fn parse_key_ring(text: &str, path: &Path) -> Result<KeyRing, KeyFileError> {
    let t: RingToml = toml::from_str(text).map_err(|e| KeyFileError::Parse {
        path: path.to_path_buf(),
        message: e.message().to_string(),
    })?;
    let current = parse_hex(path, "current", &t.current)?;
    let previous = t
        .previous
        .as_deref()
        .map(|p| parse_hex(path, "previous", p))
        .transpose()?;
    if previous == Some(current) {
        return Err(KeyFileError::SameKeys {
            path: path.to_path_buf(),
        });
    }
    Ok(KeyRing {
        current: CommandKey::from_bytes(current),
        previous: previous.map(CommandKey::from_bytes),
    })
}

/// Reads a key file: a regular file whose mode gives group and others nothing.
pub fn load_key_ring(path: &Path) -> Result<KeyRing, KeyFileError> {
    let meta = std::fs::metadata(path).map_err(|error| FsError::Read {
        what: "key file",
        path: path.to_path_buf(),
        error,
    })?;
    let mode = meta.permissions().mode() & 0o7777;
    if meta.is_file() && mode & 0o077 != 0 {
        return Err(KeyFileError::Exposed {
            path: path.to_path_buf(),
            mode,
        });
    }
    let text = fsio::read_text(path, "key file", KEY_FILE_BYTES)?;
    parse_key_ring(&text, path)
}

fn random_key() -> Result<[u8; 16], KeyFileError> {
    use std::io::Read;
    let mut k = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut k))
        .map_err(KeyFileError::Random)?;
    Ok(k)
}

/// Writes a new key file (mode 0600, atomically) and returns the new key's id. With
/// `rollover` the existing file's current key becomes `previous` (the receiver accepts both
/// until the first command under the new one); otherwise an existing file is refused unless
/// `replace` allows it.
pub fn generate_key_file(
    path: &Path,
    rollover: bool,
    replace: Replace,
) -> Result<(KeyId, Option<KeyId>), KeyFileError> {
    let previous = if rollover {
        let text = fsio::read_text(path, "key file", KEY_FILE_BYTES)?;
        let t: RingToml = toml::from_str(&text).map_err(|e| KeyFileError::Parse {
            path: path.to_path_buf(),
            message: e.message().to_string(),
        })?;
        Some(parse_hex(path, "current", &t.current)?)
    } else {
        None
    };
    let current = random_key()?;
    let ring = RingToml {
        current: hex(&current),
        previous: previous.as_ref().map(hex),
    };
    let text = format!(
        "# benthic surface-command key ring (AES-128; docs/security.md). Owner-only (0600).\n{}",
        toml::to_string(&ring).map_err(|e| KeyFileError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?
    );
    let replace = if rollover { Replace::Allowed } else { replace };
    fsio::write_atomic(path, text.as_bytes(), replace)?;
    // The temporary file is created 0600; stated again in case a umask or copy changed it.
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).map_err(|error| {
        FsError::Write {
            path: path.to_path_buf(),
            error,
        }
    })?;
    Ok((
        CommandKey::from_bytes(current).id(),
        previous.map(|p| CommandKey::from_bytes(p).id()),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: &str = "2b7e151628aed2a6abf7158809cf4f3c";

    #[test]
    fn a_ring_parses_and_bad_keys_name_the_field() {
        let p = Path::new("k.toml");
        let r = parse_key_ring(&format!("current = \"{K}\"\n"), p).expect("parses");
        assert!(r.previous.is_none());
        let e = parse_key_ring("current = \"abc\"\n", p).expect_err("short");
        assert_eq!(
            e.to_string(),
            "key file k.toml: current = 3 characters; allowed: 32 hex digits (an AES-128 key)"
        );
        let e = parse_key_ring(&format!("current = \"{K}\"\nprevious = \"{K}\"\n"), p)
            .expect_err("same");
        assert!(matches!(e, KeyFileError::SameKeys { .. }), "{e}");
        let e = parse_key_ring(&format!("current = \"{K}\"\nnext = \"{K}\"\n"), p)
            .expect_err("unknown");
        assert!(e.to_string().contains("unknown field `next`"), "{e}");
        let bad = K.replace("2b", "zz");
        let e = parse_key_ring(&format!("current = \"{bad}\"\n"), p).expect_err("hex");
        assert!(
            e.to_string().contains("\"zz\" at digit 1 is not hex"),
            "{e}"
        );
    }

    #[test]
    fn generated_files_are_owner_only_and_world_readable_ones_are_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("command.key");
        let (id, prev) = generate_key_file(&p, false, Replace::Never).expect("writes");
        assert!(prev.is_none());
        let mode = std::fs::metadata(&p).expect("meta").permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        assert_eq!(load_key_ring(&p).expect("loads").current.id(), id);
        // refused without force, rolled over with --rollover
        let e = generate_key_file(&p, false, Replace::Never).expect_err("exists");
        assert!(e.to_string().contains("already exists"), "{e}");
        let (id2, prev2) = generate_key_file(&p, true, Replace::Never).expect("rollover");
        assert_eq!(prev2, Some(id));
        assert_ne!(id2, id);
        let ring = load_key_ring(&p).expect("loads");
        assert_eq!(ring.current.id(), id2);
        assert_eq!(ring.previous.as_ref().map(CommandKey::id), Some(id));
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).expect("chmod");
        let e = load_key_ring(&p).expect_err("exposed");
        assert!(
            matches!(e, KeyFileError::Exposed { mode: 0o644, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("mode 0644"), "{e}");
        let e = load_key_ring(dir.path()).expect_err("a directory");
        assert!(e.to_string().contains("not a regular file"), "{e}");
    }
}
