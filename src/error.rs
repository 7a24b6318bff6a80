//! Errors of the library, grouped by who is at fault (as in the `image` crate):
//! the file (decoding), our writer (encoding), the caller (parameter), the size
//! limits, a model directory (model), a feature we do not support, and the operating system (I/O).
//!
//! Every error that concerns a file names it: `Display` always starts with the
//! path, so the CLI prints one line such as
//! `bad.tif: compression JPEG is not supported`.

use std::path::{Path, PathBuf};

/// The most characters of anything read (a path, a message) that an error
/// quotes; longer text is cut to its start and end around a count of what
/// was left out (a 50 MB path in a graph made a 275 MB message).
pub const EXCERPT_CHARS: usize = 1000;

/// `text` as an error quotes it: whole up to [`EXCERPT_CHARS`], otherwise its
/// first and last parts around how many characters were left out.
pub fn excerpt(text: &str) -> std::borrow::Cow<'_, str> {
    let n = text.chars().count();
    if n <= EXCERPT_CHARS {
        return text.into();
    }
    let (head, tail) = (EXCERPT_CHARS * 2 / 3, EXCERPT_CHARS / 3);
    let start: String = text.chars().take(head).collect();
    let end: String = text.chars().skip(n - tail).collect();
    format!("{start}… ({} characters left out) …{end}", n - head - tail).into()
}

/// A path as errors show it (see [`excerpt`]).
pub fn shown(path: &Path) -> String {
    excerpt(&path.display().to_string()).into_owned()
}

/// Result alias used throughout the library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in the library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file is truncated, corrupt or inconsistent.
    #[error("{}: {}", shown(path), excerpt(reason))]
    Decode { path: PathBuf, reason: String },

    /// The file uses a feature this tool does not read or write.
    #[error("{}: {what} is not supported{}", shown(path), hint.as_deref().map(|h| format!(" ({h})")).unwrap_or_default())]
    Unsupported {
        path: PathBuf,
        what: String,
        hint: Option<String>,
    },

    /// The file claims a size beyond what this tool will allocate.
    #[error("{}: {}", shown(path), excerpt(reason))]
    Limits { path: PathBuf, reason: String },

    /// The value cannot be written in the requested format.
    #[error("{}: {}", shown(path), excerpt(reason))]
    Encode { path: PathBuf, reason: String },

    /// A model directory is missing a file or a tensor, or its files disagree
    /// with its card.
    #[error("{}: {}", shown(path), excerpt(reason))]
    Model { path: PathBuf, reason: String },

    /// A parameter given by the caller is out of range or inconsistent.
    #[error("{}", excerpt(.0))]
    Parameter(String),

    /// A value given to a node's input field is unusable there (the graph
    /// engine locates the error at `field`).
    #[error("{}", excerpt(reason))]
    Input { field: &'static str, reason: String },

    /// Not an error of the input: a sharded build's patch that another
    /// shard computes and the cache does not hold yet, so the node (and what
    /// needs it) waits for a later round or the final build.
    #[error("left to another shard (some patches are not in the cache yet)")]
    Deferred,

    /// The operating system refused a read or a write.
    #[error("{}: {source}", shown(path))]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A remote store of the cache (S3, a shared file system) could not be
    /// opened or failed a request (`what`: the request and the object).
    #[error("{}: {what}: {source}", excerpt(url))]
    Store {
        url: String,
        what: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

impl Error {
    /// Whether the cause is the file system (a file that cannot be read or
    /// written) rather than what a file or a parameter holds.
    pub fn is_io(&self) -> bool {
        matches!(self, Error::Io { .. })
    }

    pub(crate) fn input(field: &'static str, reason: impl Into<String>) -> Self {
        Error::Input {
            field,
            reason: reason.into(),
        }
    }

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn excerpts_keep_short_text_and_cut_long_text_to_its_ends() {
        assert_eq!(excerpt("short"), "short");
        let long = format!("{}{}", "a".repeat(5000), "end");
        let e = excerpt(&long);
        assert!(e.len() < EXCERPT_CHARS + 100, "{}", e.len());
        assert!(e.starts_with("aaa") && e.ends_with("end") && e.contains("characters left out"));
        // Cut on characters, not bytes.
        let wide = "é".repeat(3000);
        let left = 3000 - EXCERPT_CHARS * 2 / 3 - EXCERPT_CHARS / 3;
        assert!(excerpt(&wide).contains(&format!("({left} characters left out)")));
    }
}
