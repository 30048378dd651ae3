//! The one error type of this crate.
//!
//! Every variant carries the file it concerns and, where one is involved, the
//! array field, so a message from deep inside a data pipeline still says
//! which archive and which member to look at.

use std::path::PathBuf;

use crate::array::shape_repr;

#[derive(Debug, thiserror::Error)]
pub enum NpzError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The archive itself (not one array in it) is unreadable or unwritable.
    #[error("{}: not a readable npz (zip) archive: {reason}", path.display())]
    Zip { path: PathBuf, reason: String },

    /// One `.npy` member (or a standalone `.npy` file) is malformed or unsupported.
    #[error("{}: field '{field}': {reason}", path.display())]
    Npy {
        path: PathBuf,
        field: String,
        reason: String,
    },

    #[error("{}: field '{field}' is missing", path.display())]
    MissingField { path: PathBuf, field: String },

    #[error(
        "{}: field '{field}': expected shape {expected}, got {}",
        path.display(),
        shape_repr(got)
    )]
    Shape {
        path: PathBuf,
        field: String,
        /// Python tuple notation, `?` for a free dimension, e.g. `(?, 29)`.
        expected: String,
        got: Vec<usize>,
    },

    #[error("{}: field '{field}': expected {expected}, got dtype '{got}'", path.display())]
    Dtype {
        path: PathBuf,
        field: String,
        expected: String,
        /// The numpy descr found, e.g. `<U26`.
        got: String,
    },
}

impl NpzError {
    pub(crate) fn npy(path: &std::path::Path, field: &str, reason: impl Into<String>) -> Self {
        NpzError::Npy {
            path: path.to_path_buf(),
            field: field.to_owned(),
            reason: reason.into(),
        }
    }

    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        NpzError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// The file the error concerns.
    pub fn path(&self) -> &std::path::Path {
        match self {
            NpzError::Io { path, .. }
            | NpzError::Zip { path, .. }
            | NpzError::Npy { path, .. }
            | NpzError::MissingField { path, .. }
            | NpzError::Shape { path, .. }
            | NpzError::Dtype { path, .. } => path,
        }
    }
}
