//! Checkpoints exchanged between processes: immutable versioned files in a run's checkpoint
//! folder, each written atomically (temporary file, fsync, rename) with a `.sha256` sidecar written
//! after it, and announced with the same digest. A loader recomputes the digest of the bytes it
//! read and refuses a file that differs from the announcement, so a torn, truncated or tampered
//! file is never loaded; a file without its sidecar was never finished and is not a candidate for
//! resuming.

use std::path::{Path, PathBuf};

use gentrack_proto::{Checkpoint, CheckpointKind, Label, PROTOCOL_VERSION};
use sha2::{Digest, Sha256};

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}; refusing to load it")]
    Corrupt { path: PathBuf, reason: String },
    #[error(transparent)]
    Proto(#[from] gentrack_proto::ProtoError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_owned(),
        source,
    }
}

pub fn sha256(bytes: &[u8]) -> [u8; 32] {
    Sha256::digest(bytes).into()
}

pub fn hex(digest: &[u8; 32]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

fn announcement(
    kind: CheckpointKind,
    version: u64,
    path: &Path,
    bytes: usize,
    sha256: [u8; 32],
) -> Result<Checkpoint, CheckpointError> {
    Ok(Checkpoint {
        protocol: PROTOCOL_VERSION,
        kind: kind.code(),
        version,
        bytes: bytes as u64,
        sha256,
        pad: 0,
        path: Label::new("checkpoint path", &path.to_string_lossy())?,
    })
}

/// A run's checkpoint folder.
#[derive(Debug, Clone)]
pub struct CheckpointStore {
    pub dir: PathBuf,
}

impl CheckpointStore {
    pub fn new(dir: &Path) -> Result<CheckpointStore, CheckpointError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        Ok(CheckpointStore {
            dir: dir.to_owned(),
        })
    }

    /// Where version `version` of a kind lives.
    pub fn path(&self, kind: CheckpointKind, version: u64) -> PathBuf {
        self.dir
            .join(format!("{}-v{version:06}.safetensors", kind.name()))
    }

    fn sidecar(path: &Path) -> PathBuf {
        let mut p = path.as_os_str().to_owned();
        p.push(".sha256");
        PathBuf::from(p)
    }

    /// Seals a checkpoint file that `write` has put at [`CheckpointStore::path`] (atomically):
    /// digests it, writes the sidecar, and returns the announcement.
    pub fn seal(&self, kind: CheckpointKind, version: u64) -> Result<Checkpoint, CheckpointError> {
        let path = self.path(kind, version);
        let bytes = std::fs::read(&path).map_err(io(&path))?;
        let digest = sha256(&bytes);
        let side = Self::sidecar(&path);
        gentrack_atomic::write_bytes(&side, format!("{}\n", hex(&digest)).as_bytes())
            .map_err(io(&side))?;
        announcement(kind, version, &path, bytes.len(), digest)
    }

    /// The announcement of a sealed version, from its sidecar (how an actor finds a frozen judge
    /// it was not running); refused when the file no longer matches.
    pub fn sealed(
        &self,
        kind: CheckpointKind,
        version: u64,
    ) -> Result<Checkpoint, CheckpointError> {
        Ok(self.sealed_bytes(kind, version)?.0)
    }

    /// A sealed version's announcement and its bytes, read once and checked against the seal:
    /// what a reader of the file wants instead of [`sealed`](Self::sealed) and then
    /// [`verified_bytes`], which read it twice.
    pub fn sealed_bytes(
        &self,
        kind: CheckpointKind,
        version: u64,
    ) -> Result<(Checkpoint, Vec<u8>), CheckpointError> {
        let path = self.path(kind, version);
        let side = Self::sidecar(&path);
        let recorded = std::fs::read_to_string(&side).map_err(io(&side))?;
        let bytes = std::fs::read(&path).map_err(io(&path))?;
        let digest = sha256(&bytes);
        if recorded.trim() != hex(&digest) {
            return Err(CheckpointError::Corrupt {
                path,
                reason: format!(
                    "SHA-256 {}, its seal says {}",
                    hex(&digest),
                    recorded.trim()
                ),
            });
        }
        Ok((
            announcement(kind, version, &path, bytes.len(), digest)?,
            bytes,
        ))
    }

    /// Removes a version's file and its seal (a missing one is no error: it is gone either way).
    pub fn remove(&self, kind: CheckpointKind, version: u64) {
        let path = self.path(kind, version);
        let _ = std::fs::remove_file(Self::sidecar(&path));
        let _ = std::fs::remove_file(path);
    }

    /// The versions of a kind with a file here (sealed or not), oldest first.
    pub fn versions(&self, kind: CheckpointKind) -> Result<Vec<u64>, CheckpointError> {
        let prefix = format!("{}-v", kind.name());
        let mut versions: Vec<u64> = std::fs::read_dir(&self.dir)
            .map_err(io(&self.dir))?
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                name.strip_prefix(&prefix)?
                    .strip_suffix(".safetensors")?
                    .parse()
                    .ok()
            })
            .collect();
        versions.sort_unstable();
        Ok(versions)
    }

    /// The newest sealed checkpoint of a kind whose file still matches its sidecar: where a
    /// restarted learner resumes.
    pub fn latest(&self, kind: CheckpointKind) -> Result<Option<Checkpoint>, CheckpointError> {
        for version in self.versions(kind)?.into_iter().rev() {
            if let Ok(sealed) = self.sealed(kind, version) {
                return Ok(Some(sealed));
            }
        }
        Ok(None)
    }
}

/// Reads an announced checkpoint's file and checks it against the announcement: the bytes a
/// loader may trust.
pub fn verified_bytes(announcement: &Checkpoint) -> Result<Vec<u8>, CheckpointError> {
    let path = PathBuf::from(announcement.path.as_str());
    let bytes = std::fs::read(&path).map_err(io(&path))?;
    if bytes.len() as u64 != announcement.bytes {
        return Err(CheckpointError::Corrupt {
            path,
            reason: format!(
                "{} bytes, the announcement says {}",
                bytes.len(),
                announcement.bytes
            ),
        });
    }
    let digest = sha256(&bytes);
    if digest != announcement.sha256 {
        return Err(CheckpointError::Corrupt {
            path,
            reason: format!(
                "SHA-256 {}, the announcement says {}",
                hex(&digest),
                hex(&announcement.sha256)
            ),
        });
    }
    Ok(bytes)
}
