//! Errors raised while reading, converting or writing motions.

use std::path::PathBuf;

/// Why a motion could not be read or written. Each variant names the file, the field and the reason.
#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    #[error("{path}: field '{field}': {reason}")]
    Field {
        path: PathBuf,
        field: String,
        reason: String,
    },
    #[error("{path}: {reason}")]
    File { path: PathBuf, reason: String },
    #[error(transparent)]
    Npz(#[from] gentrack_npz::NpzError),
    #[error(transparent)]
    Recording(#[from] gentrack_recording::RecordingError),
    /// A 38-D frame that does not decode (e.g. a degenerate rotation).
    #[error("38-D motion, frame {frame}: {reason}")]
    Decode { frame: usize, reason: String },
}

impl MotionError {
    pub(crate) fn field(path: &std::path::Path, field: &str, reason: impl Into<String>) -> Self {
        MotionError::Field {
            path: path.to_owned(),
            field: field.to_owned(),
            reason: reason.into(),
        }
    }
}
