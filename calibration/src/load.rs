//! Reading a TOML file into a typed value, with the file's checksum and
//! errors that name the field serde stopped at.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use sha2::{Digest, Sha256};

use crate::FileError;

/// A value read from a file, with where it came from and the SHA-256 of the
/// bytes it was read from (recorded in run logs).
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded<T> {
    pub value: T,
    pub path: PathBuf,
    pub sha256_hex: String,
}

/// The SHA-256 of `bytes` as lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Reads `path` and parses it as TOML into `T`.
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> Result<Loaded<T>, FileError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| FileError::whole_file(path, format!("cannot read the file: {e}")))?;
    let value = parse_toml(&text, path)?;
    Ok(Loaded {
        value,
        path: path.to_path_buf(),
        sha256_hex: sha256_hex(text.as_bytes()),
    })
}

/// Parses TOML `text` into `T`; `origin` names the text in errors.
pub fn parse_toml<T: DeserializeOwned>(text: &str, origin: &Path) -> Result<T, FileError> {
    let deserializer = toml::Deserializer::new(text);
    serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let path = e.path().to_string();
        let message = e.inner().message().trim().to_string();
        let field = field_path(&path, &message);
        let location = e
            .inner()
            .span()
            .map(|span| format!(" (line {})", line_of(text, span.start)))
            .unwrap_or_default();
        FileError::new(origin, field, "", format!("{message}{location}"))
    })
}

/// The dotted path of the field an error is about. serde reports a missing
/// field at the table that lacks it; the path then names the field itself.
fn field_path(path: &str, message: &str) -> String {
    let path = if path == "." { "" } else { path };
    let missing = message
        .strip_prefix("missing field `")
        .and_then(|rest| rest.split('`').next());
    match missing {
        Some(name) if path.is_empty() => name.to_string(),
        Some(name) => format!("{path}.{name}"),
        None => path.to_string(),
    }
}

/// The 1-based line of byte offset `at` in `text`.
fn line_of(text: &str, at: usize) -> usize {
    let at = at.min(text.len());
    text.as_bytes()[..at]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}
