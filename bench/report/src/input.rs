//! Files handed to the harness (reports, gate outputs, baselines): read
//! and parsed in one place, so that a missing, truncated or foreign file
//! is always the same clear error. It names the file and the reason and
//! exits with code 2 ([`EXIT_BAD_INPUT`]).

use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

/// Exit code of a command given a file it cannot use (as for a bad configuration).
pub const EXIT_BAD_INPUT: u8 = loop_transport::process::CONFIG;

/// A file the harness cannot use: which one, and why.
#[derive(Debug, thiserror::Error)]
#[error("{}: {reason}", path.display())]
pub struct BadInput {
    /// The file.
    pub path: PathBuf,
    /// Why it cannot be used, with what to do when there is something.
    pub reason: String,
}

impl BadInput {
    /// The error for `path`.
    pub fn new(path: &Path, reason: impl Into<String>) -> BadInput {
        BadInput {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }
}

/// Reads `path` and parses it as `what` (a JSON document of type `T`). The
/// reason of a parse error carries the JSON path of the offending value.
pub fn read_json<T: DeserializeOwned>(path: &Path, what: &str) -> Result<T, BadInput> {
    let bytes =
        std::fs::read(path).map_err(|e| BadInput::new(path, format!("cannot read it: {e}")))?;
    parse_json(path, &bytes, what)
}

/// Parses `bytes`, read from `path`, as `what`.
pub fn parse_json<T: DeserializeOwned>(
    path: &Path,
    bytes: &[u8],
    what: &str,
) -> Result<T, BadInput> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        BadInput::new(
            path,
            format!("it is not {what}: at `{}`: {}", e.path(), e.inner()),
        )
    })?;
    de.end()
        .map_err(|e| BadInput::new(path, format!("it is not {what}: {e}")))?;
    Ok(value)
}
