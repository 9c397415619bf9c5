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
        let field = e.path().to_string();
        let field = if field == "." { String::new() } else { field };
        let message = e.inner().message().trim().to_string();
        let location = e
            .inner()
            .span()
            .map(|span| {
                let line = text[..span.start.min(text.len())].lines().count().max(1);
                format!(" (line {line})")
            })
            .unwrap_or_default();
        FileError::new(origin, field, "", format!("{message}{location}"))
    })
}
