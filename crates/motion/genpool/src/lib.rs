//! The generated pool of the loop (SPEC.md section 8, step 3): every structurally valid
//! generation of every round so far, which the tracker trains on beside the base pool.
//!
//! The pool is cumulative and versioned by round: after round `r` the generator-learner writes
//! `pool-v<r>.safetensors` into the run's checkpoint folder (the same sealed, announced files as
//! checkpoints, so actors on this host and, through the bridge, on others load it the same way),
//! and a readable manifest beside it. A file holds one `[frames, 36]` tensor per motion
//! (`motion.<n>`: root position, root quaternion w x y z, 29 joint angles per frame, as execution
//! jobs carry them) and, in its metadata, the manifest: each entry's id, prompt, round,
//! candidate number, frame rate and frames.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use gentrack_motion::Clip;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Numbers per frame of a stored motion.
pub const FRAME: usize = 3 + 4 + 29;
/// The metadata format tag.
pub const FORMAT: &str = "gentrack-genpool-v1";

#[derive(Debug, thiserror::Error)]
pub enum PoolError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Format { path: PathBuf, reason: String },
}

/// The prefix of the held-out validation samples' ids.
pub const VALIDATION: &str = "val";

/// Which generated motion of a run a case is. Its [`label`](SampleKey::label) is the motion's id
/// in the pool's manifest and the case id of its execution job; the generator-learner keys the
/// judge's results by the parsed key, not by the text.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SampleKey {
    /// A training candidate: candidate `candidate` of the round's prompt `prompt`
    /// (`r<round>-p<prompt>-k<candidate>`).
    Candidate {
        round: u32,
        prompt: u32,
        candidate: u32,
    },
    /// The round's frozen sample of held-out prompt `prompt` (`val-r<round>-<prompt>`).
    Validation { round: u32, prompt: u32 },
}

impl SampleKey {
    pub fn round(self) -> u32 {
        match self {
            SampleKey::Candidate { round, .. } | SampleKey::Validation { round, .. } => round,
        }
    }

    /// The id as manifests and jobs carry it.
    pub fn label(self) -> String {
        match self {
            SampleKey::Candidate {
                round,
                prompt,
                candidate,
            } => format!("r{round}-p{prompt}-k{candidate}"),
            SampleKey::Validation { round, prompt } => format!("{VALIDATION}-r{round}-{prompt}"),
        }
    }

    /// The key of a [`label`](SampleKey::label); `None` for any other text.
    pub fn parse(label: &str) -> Option<SampleKey> {
        // Exactly the digits `label` writes: no sign, no leading zeros.
        let number = |s: &str| s.parse::<u32>().ok().filter(|n| n.to_string() == s);
        if let Some(rest) = label
            .strip_prefix(VALIDATION)
            .and_then(|r| r.strip_prefix("-r"))
        {
            let (round, prompt) = rest.split_once('-')?;
            return Some(SampleKey::Validation {
                round: number(round)?,
                prompt: number(prompt)?,
            });
        }
        let (round, rest) = label.strip_prefix('r')?.split_once("-p")?;
        let (prompt, candidate) = rest.split_once("-k")?;
        Some(SampleKey::Candidate {
            round: number(round)?,
            prompt: number(prompt)?,
            candidate: number(candidate)?,
        })
    }
}

impl std::fmt::Display for SampleKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.label())
    }
}

/// What the manifest says of one generated motion.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoolEntry {
    /// The motion's [`SampleKey`] label: unique in a run.
    pub id: String,
    pub prompt: String,
    pub round: u32,
    pub candidate: u32,
    pub fps: f64,
    pub frames: usize,
    /// The execution score its judge gave it (it joins the pool whatever the score).
    pub s_exec: Option<f64>,
}

/// The pool: entries and their motions, in the order they joined.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GeneratedPool {
    pub entries: Vec<PoolEntry>,
    pub motions: Vec<Clip>,
}

/// A clip as rows of [`FRAME`] numbers (also the payload of an execution job).
pub fn rows(clip: &Clip) -> Vec<f32> {
    let mut out = Vec::with_capacity(clip.frames() * FRAME);
    for t in 0..clip.frames() {
        let (p, q) = (clip.root_pos[t], clip.root_rot[t].quaternion());
        out.extend([p.x, p.y, p.z, q.w, q.i, q.j, q.k].map(|v| v as f32));
        out.extend(clip.joints[t].iter().map(|&v| v as f32));
    }
    out
}

/// Rows of [`FRAME`] numbers back as a clip at `fps`.
pub fn clip_of(values: &[f32], fps: f64) -> Clip {
    let f = |row: &[f32], i: usize| f64::from(row[i]);
    let mut clip = Clip {
        fps,
        root_pos: Vec::new(),
        root_rot: Vec::new(),
        joints: Vec::new(),
        scene: Vec::new(),
    };
    for row in values.chunks(FRAME) {
        clip.root_pos
            .push(Vector3::new(f(row, 0), f(row, 1), f(row, 2)));
        clip.root_rot
            .push(UnitQuaternion::from_quaternion(Quaternion::new(
                f(row, 3),
                f(row, 4),
                f(row, 5),
                f(row, 6),
            )));
        clip.joints.push(std::array::from_fn(|j| f(row, 7 + j)));
    }
    clip
}

impl GeneratedPool {
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Adds one motion; its id must be new.
    pub fn push(&mut self, entry: PoolEntry, motion: Clip) -> Result<(), String> {
        if self.entries.iter().any(|e| e.id == entry.id) {
            return Err(format!("`{}` is in the pool already", entry.id));
        }
        if motion.frames() != entry.frames {
            return Err(format!(
                "`{}`: {} frames, the entry says {}",
                entry.id,
                motion.frames(),
                entry.frames
            ));
        }
        self.entries.push(entry);
        self.motions.push(motion);
        Ok(())
    }

    /// The entry with id `id`, to record what became known of it later (its score).
    pub fn entry_mut(&mut self, id: &str) -> Option<&mut PoolEntry> {
        self.entries.iter_mut().find(|e| e.id == id)
    }

    /// Writes the pool to `path` atomically, and its manifest as JSON beside it
    /// (`<path>.json`, for people).
    pub fn save(&self, path: &Path) -> Result<(), PoolError> {
        let out = self.to_bytes().map_err(|reason| PoolError::Format {
            path: path.to_owned(),
            reason,
        })?;
        let io = |source| PoolError::Io {
            path: path.to_owned(),
            source,
        };
        gentrack_atomic::write_bytes(path, &out).map_err(io)?;
        let mut side = path.as_os_str().to_owned();
        side.push(".json");
        let text = serde_json::to_string_pretty(&self.entries).expect("entries serialise");
        gentrack_atomic::write_bytes(Path::new(&side), text.as_bytes()).map_err(io)
    }

    /// The file [`GeneratedPool::save`] writes, as bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, String> {
        let data: Vec<(String, Vec<f32>, usize)> = self
            .motions
            .iter()
            .enumerate()
            .map(|(n, m)| (format!("motion.{n}"), rows(m), m.frames()))
            .collect();
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = data
            .into_iter()
            .map(|(name, values, frames)| {
                let b = values.iter().flat_map(|v| v.to_le_bytes()).collect();
                (name, b, vec![frames, FRAME])
            })
            .collect();
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
            .iter()
            .map(|(name, b, shape)| {
                let view =
                    safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), b)
                        .expect("shape and bytes agree");
                (name.clone(), view)
            })
            .collect();
        let manifest = serde_json::to_string(&self.entries).expect("entries serialise");
        let meta = HashMap::from([
            ("format".to_owned(), FORMAT.to_owned()),
            ("manifest".to_owned(), manifest),
        ]);
        safetensors::serialize(views, Some(meta)).map_err(|e| e.to_string())
    }

    /// Reads a pool written by [`GeneratedPool::save`].
    pub fn load(path: &Path) -> Result<GeneratedPool, PoolError> {
        let bytes = std::fs::read(path).map_err(|source| PoolError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_bytes(&bytes).map_err(|reason| PoolError::Format {
            path: path.to_owned(),
            reason,
        })
    }

    /// A pool from a file's bytes (already checked against its seal).
    pub fn from_bytes(bytes: &[u8]) -> Result<GeneratedPool, String> {
        let (_, header) =
            safetensors::SafeTensors::read_metadata(bytes).map_err(|e| e.to_string())?;
        let meta = header.metadata().clone().unwrap_or_default();
        match meta.get("format").map(String::as_str) {
            Some(FORMAT) => {}
            other => return Err(format!("`format` is {other:?}, not `{FORMAT}`")),
        }
        let manifest = meta.get("manifest").ok_or("no `manifest`")?;
        let entries: Vec<PoolEntry> =
            serde_json::from_str(manifest).map_err(|e| format!("`manifest`: {e}"))?;
        let tensors = safetensors::SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
        let mut motions = Vec::with_capacity(entries.len());
        for (n, entry) in entries.iter().enumerate() {
            let name = format!("motion.{n}");
            let t = tensors
                .tensor(&name)
                .map_err(|e| format!("`{name}` ({}): {e}", entry.id))?;
            if t.dtype() != safetensors::Dtype::F32 || t.shape() != [entry.frames, FRAME] {
                return Err(format!(
                    "`{name}` ({}): {:?} {:?}, the manifest says F32 [{}, {FRAME}]",
                    entry.id,
                    t.dtype(),
                    t.shape(),
                    entry.frames
                ));
            }
            let values: Vec<f32> = t
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect();
            motions.push(clip_of(&values, entry.fps));
        }
        if tensors.len() != entries.len() {
            return Err(format!(
                "{} motions for {} manifest entries",
                tensors.len(),
                entries.len()
            ));
        }
        Ok(GeneratedPool { entries, motions })
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn sample_keys_read_back_from_their_labels_and_nothing_else() {
        use super::SampleKey;
        let keys = [
            SampleKey::Candidate {
                round: 12,
                prompt: 0,
                candidate: 3,
            },
            SampleKey::Validation {
                round: 1,
                prompt: 10,
            },
        ];
        assert_eq!(keys[0].label(), "r12-p0-k3");
        assert_eq!(keys[1].label(), "val-r1-10");
        for k in keys {
            assert_eq!(SampleKey::parse(&k.label()), Some(k));
        }
        for other in [
            "",
            "r1-p2",
            "r1-p2-k",
            "r01-p2-k3",
            "r1-p-2-k3",
            "r1-p2-k3-x",
            "val-r1",
            "val-r1-+2",
            "registry-000123",
        ] {
            assert_eq!(SampleKey::parse(other), None, "{other}");
        }
    }

    use super::*;

    fn clip(frames: usize, x: f64) -> Clip {
        Clip {
            fps: 30.0,
            root_pos: (0..frames)
                .map(|t| Vector3::new(x + 0.01 * t as f64, 0.0, 0.75))
                .collect(),
            root_rot: vec![UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5); frames],
            joints: (0..frames).map(|t| [0.01 * t as f64; 29]).collect(),
            scene: Vec::new(),
        }
    }

    fn entry(id: &str, frames: usize) -> PoolEntry {
        PoolEntry {
            id: id.into(),
            prompt: "a person walks".into(),
            round: 1,
            candidate: 0,
            fps: 30.0,
            frames,
            s_exec: Some(2.5),
        }
    }

    #[test]
    fn a_pool_round_trips_with_its_manifest() {
        let mut pool = GeneratedPool::default();
        pool.push(entry("r1-p0-k0", 12), clip(12, 0.0)).unwrap();
        pool.push(entry("r1-p0-k1", 7), clip(7, 1.0)).unwrap();
        assert!(pool.push(entry("r1-p0-k1", 7), clip(7, 1.0)).is_err());
        assert!(pool.push(entry("r1-p0-k2", 8), clip(7, 1.0)).is_err());
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pool-v000001.safetensors");
        pool.save(&path).unwrap();
        let back = GeneratedPool::load(&path).unwrap();
        assert_eq!(back.entries, pool.entries);
        for (a, b) in back.motions.iter().zip(&pool.motions) {
            assert_eq!(a.frames(), b.frames());
            for t in 0..a.frames() {
                assert!((a.root_pos[t] - b.root_pos[t]).norm() < 1e-6);
                assert!(a.root_rot[t].angle_to(&b.root_rot[t]) < 1e-6);
                assert!((a.joints[t][5] - b.joints[t][5]).abs() < 1e-6);
            }
        }
        let manifest = std::fs::read_to_string(dir.path().join("pool-v000001.safetensors.json"));
        assert!(manifest.unwrap().contains("r1-p0-k1"));
    }

    #[test]
    fn a_file_that_is_not_a_pool_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("junk.safetensors");
        std::fs::write(&path, b"not a pool").unwrap();
        let err = GeneratedPool::load(&path).unwrap_err().to_string();
        assert!(err.contains("junk.safetensors"), "{err}");
    }
}
