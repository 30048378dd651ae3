//! Errors raised while loading or checking a robot description.

use std::path::PathBuf;

/// Why a robot description could not be used. Each variant names the file, the element and the reason.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("{path}: cannot parse URDF: {reason}")]
    Parse { path: PathBuf, reason: String },
    #[error("{path}: {element}: {reason}")]
    Structure {
        path: PathBuf,
        element: String,
        reason: String,
    },
    #[error(transparent)]
    Asset(#[from] gentrack_assets::AssetError),
}
