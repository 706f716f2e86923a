//! The one error type of the crate: every variant names the file (or frame) it is about.

use std::path::PathBuf;

/// Why an evaluation, a ground-truth export or a reader failed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused to read or write a file.
    #[error("{path}: {source}")]
    Io {
        /// File or folder concerned.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A required file is absent.
    #[error("{path}: file not found{hint}")]
    NotFound {
        /// The missing file.
        path: PathBuf,
        /// Extra advice (starts with "; " when present).
        hint: String,
    },
    /// A file exists but its content is not what the format requires.
    #[error("{path}: {message}")]
    Format {
        /// The offending file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// Inputs that are fine one by one but do not fit together (counts, shapes, options).
    #[error("{0}")]
    Mismatch(String),
    /// A value that makes the evaluation meaningless (NaN, empty frame, bad option).
    #[error("{0}")]
    Invalid(String),
}

/// Result alias of the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// A [`Error::Format`] for `path`.
    pub fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Format { path: path.into(), message: message.into() }
    }

    /// Maps an I/O error on `path`, turning "not found" into [`Error::NotFound`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        let path = path.into();
        if source.kind() == std::io::ErrorKind::NotFound {
            Error::NotFound { path, hint: String::new() }
        } else {
            Error::Io { path, source }
        }
    }
}
