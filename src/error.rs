//! Errors of the library, grouped by who is at fault (as in the `image` crate):
//! the file (decoding), our writer (encoding), the caller (parameter), the size
//! limits, a model directory (model), a feature we do not support, and the operating system (I/O).
//!
//! Every error that concerns a file names it: `Display` always starts with the
//! path, so the CLI prints one line such as
//! `bad.tif: compression JPEG is not supported`.

use std::path::{Path, PathBuf};

/// Result alias used throughout the library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in the library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file is truncated, corrupt or inconsistent.
    #[error("{}: {reason}", path.display())]
    Decode { path: PathBuf, reason: String },

    /// The file uses a feature this tool does not read or write.
    #[error("{}: {what} is not supported{}", path.display(), hint.as_deref().map(|h| format!(" ({h})")).unwrap_or_default())]
    Unsupported {
        path: PathBuf,
        what: String,
        hint: Option<String>,
    },

    /// The file claims a size beyond what this tool will allocate.
    #[error("{}: {reason}", path.display())]
    Limits { path: PathBuf, reason: String },

    /// The value cannot be written in the requested format.
    #[error("{}: {reason}", path.display())]
    Encode { path: PathBuf, reason: String },

    /// A model directory is missing a file or a tensor, or its files disagree
    /// with its card.
    #[error("{}: {reason}", path.display())]
    Model { path: PathBuf, reason: String },

    /// A parameter given by the caller is out of range or inconsistent.
    #[error("{0}")]
    Parameter(String),

    /// The operating system refused a read or a write.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl Error {
    pub(crate) fn decode(path: &Path, reason: impl Into<String>) -> Self {
        Error::Decode {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    pub(crate) fn unsupported(path: &Path, what: impl Into<String>) -> Self {
        Error::Unsupported {
            path: path.to_path_buf(),
            what: what.into(),
            hint: None,
        }
    }

    pub(crate) fn unsupported_with_hint(
        path: &Path,
        what: impl Into<String>,
        hint: impl Into<String>,
    ) -> Self {
        Error::Unsupported {
            path: path.to_path_buf(),
            what: what.into(),
            hint: Some(hint.into()),
        }
    }

    pub(crate) fn limits(path: &Path, reason: impl Into<String>) -> Self {
        Error::Limits {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    pub(crate) fn encode(path: &Path, reason: impl Into<String>) -> Self {
        Error::Encode {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    pub(crate) fn model(path: &Path, reason: impl Into<String>) -> Self {
        Error::Model {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn parameter(reason: impl Into<String>) -> Self {
        Error::Parameter(reason.into())
    }
}
