//! Errors raised while writing or reading a recording.
//!
//! Every variant carries a path, so a message printed by `gentrack` says which file failed and
//! why without the caller adding context: [`RecordingError::Io`] names the file the operation
//! touched (the `.tmp` sibling while a recording is being written), every other variant the
//! recording's own path.

use std::path::PathBuf;

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// A filesystem operation (create, flush, sync, rename, open, read) failed.
    #[error("{path}: cannot {action}: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        source: std::io::Error,
    },
    /// The mcap writer refused a record or could not write it.
    #[error("{path}: cannot write MCAP: {source}")]
    Write {
        path: PathBuf,
        source: mcap::McapError,
    },
    /// The file is not a readable MCAP file (bad magic, truncated, corrupt chunk, ...).
    #[error("{path}: not a readable MCAP file: {source}")]
    Read {
        path: PathBuf,
        source: mcap::McapError,
    },
    /// A track name or skeleton given to `add_track` cannot be recorded.
    #[error("{path}: track {track:?}: {reason}")]
    InvalidTrack {
        path: PathBuf,
        track: String,
        reason: String,
    },
    /// A `TrackId` that this writer did not hand out.
    #[error("{path}: unknown track id {id}")]
    UnknownTrack { path: PathBuf, id: usize },
    /// A frame passed to `write_frame` is inconsistent with its track or not representable.
    #[error("{path}: track {track:?}, frame at t = {time_s} s: {reason}")]
    InvalidFrame {
        path: PathBuf,
        track: String,
        time_s: f64,
        reason: String,
    },
    /// The requested track has no tf channel in the file.
    #[error("{path}: no channel {topic:?} in this recording")]
    MissingChannel { path: PathBuf, topic: String },
    /// A message could be read but its payload is not what its channel promises.
    #[error("{path}: message {index} on {topic:?}: {reason}")]
    Decode {
        path: PathBuf,
        topic: String,
        index: usize,
        reason: String,
    },
}
