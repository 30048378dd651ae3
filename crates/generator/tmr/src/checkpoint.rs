//! Self-describing TMR-G1 checkpoints, in the project's safetensors convention (as the tracker's).
//!
//! The model file holds every variable (f32, by name) and the metadata
//! - `format`: [`FORMAT`];
//! - `layout`: what the inputs are (the 38-D representation at 30 FPS, the sentence encoder and its
//!   width); a loader refuses a checkpoint whose layout differs from this build's ([`layout`]);
//! - `config`: the [`TmrConfig`] (the architecture is rebuilt from it);
//! - `stats`: the [`FrameStats`] of the training motions;
//! - provenance: `command` (the training command line), `seed`, `steps`.
//!
//! The optimiser sidecar ([`optimiser_path`]) holds Adam's moments with the same `seed` and `steps`:
//! a sidecar from another save is refused rather than resumed from. The sidecar is written first
//! and the model second, each atomically, so an interrupted save leaves a pair that is refused, not
//! one that silently mixes two runs.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use gentrack_motion::rep38::FRAME_DIM;
use serde::{Deserialize, Serialize};

use crate::{FrameStats, MOTION_FPS, Result, TEXT_DIM, TEXT_ENCODER, Tmr, TmrConfig, TmrError};

/// Format tag of the model file.
pub const FORMAT: &str = "gentrack-tmr-v1";
/// Format tag of the optimiser sidecar.
pub const OPTIMISER_FORMAT: &str = "gentrack-tmr-adam-v1";

/// Where a checkpoint came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    /// The training command line.
    pub command: String,
    pub seed: u64,
    /// Optimiser steps taken when saved.
    pub steps: usize,
}

/// What the model's inputs are, as this build reads them; a checkpoint must carry the same.
pub fn layout() -> BTreeMap<String, String> {
    BTreeMap::from([
        (
            "motion".to_owned(),
            format!(
                "rep38 [dx dy z r6(col-major) q29], {FRAME_DIM} numbers a frame, {MOTION_FPS} FPS"
            ),
        ),
        ("text".to_owned(), format!("{TEXT_ENCODER}, {TEXT_DIM}-d")),
    ])
}

/// The optimiser sidecar of a model file ([`gentrack_optim::state_path`]).
pub fn optimiser_path(path: &Path) -> PathBuf {
    gentrack_optim::state_path(path)
}

fn shown(path: &Path) -> String {
    path.display().to_string()
}

fn write(
    path: &Path,
    tensors: &[(String, Tensor)],
    metadata: HashMap<String, String>,
) -> Result<()> {
    let bytes =
        safetensors::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(metadata))
            .map_err(|e| TmrError::Checkpoint {
                path: shown(path),
                field: "tensors".into(),
                reason: e.to_string(),
            })?;
    gentrack_atomic::write_bytes(path, &bytes).map_err(|source| TmrError::Io {
        path: shown(path),
        source,
    })
}

/// Reads a safetensors file: its tensors and its metadata.
fn read(
    path: &Path,
    device: &Device,
) -> Result<(HashMap<String, Tensor>, HashMap<String, String>)> {
    let bytes = std::fs::read(path).map_err(|source| TmrError::Io {
        path: shown(path),
        source,
    })?;
    let bad = |field: &str, reason: String| TmrError::Checkpoint {
        path: shown(path),
        field: field.into(),
        reason,
    };
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| bad("header", format!("not a safetensors file: {e}")))?;
    let meta = meta
        .metadata()
        .clone()
        .ok_or_else(|| bad("metadata", "none: not a GenTrack TMR checkpoint".into()))?;
    let tensors = candle_core::safetensors::load_buffer(&bytes, device)?;
    Ok((tensors, meta))
}

fn field<'m>(path: &Path, meta: &'m HashMap<String, String>, key: &str) -> Result<&'m String> {
    meta.get(key).ok_or_else(|| TmrError::Checkpoint {
        path: shown(path),
        field: key.into(),
        reason: "missing".into(),
    })
}

fn parsed<T: serde::de::DeserializeOwned>(
    path: &Path,
    meta: &HashMap<String, String>,
    key: &str,
) -> Result<T> {
    serde_json::from_str(field(path, meta, key)?).map_err(|e| TmrError::Checkpoint {
        path: shown(path),
        field: key.into(),
        reason: e.to_string(),
    })
}

fn check_format(path: &Path, meta: &HashMap<String, String>, want: &str) -> Result<()> {
    let got = field(path, meta, "format")?;
    if got != want {
        return Err(TmrError::Checkpoint {
            path: shown(path),
            field: "format".into(),
            reason: format!("`{got}`, expected `{want}`"),
        });
    }
    Ok(())
}

fn provenance_metadata(p: &Provenance, meta: &mut HashMap<String, String>) {
    meta.insert("command".into(), p.command.clone());
    meta.insert("seed".into(), p.seed.to_string());
    meta.insert("steps".into(), p.steps.to_string());
}

fn read_provenance(path: &Path, meta: &HashMap<String, String>) -> Result<Provenance> {
    Ok(Provenance {
        command: field(path, meta, "command")?.clone(),
        seed: parsed(path, meta, "seed")?,
        steps: parsed(path, meta, "steps")?,
    })
}

/// Writes the model file atomically.
pub fn save_model(tmr: &Tmr, provenance: &Provenance, path: &Path) -> Result<()> {
    let tensors: Vec<(String, Tensor)> = tmr
        .named_vars()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    let mut meta = HashMap::new();
    meta.insert("format".into(), FORMAT.into());
    meta.insert("layout".into(), to_json(&layout()));
    meta.insert("config".into(), to_json(tmr.config()));
    meta.insert("stats".into(), to_json(tmr.stats()));
    provenance_metadata(provenance, &mut meta);
    write(path, &tensors, meta)
}

/// Metadata values are plain data: serialising them cannot fail.
fn to_json<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value).expect("metadata serialises")
}

/// Reads a model file made for this build's layout; returns the model and its provenance.
pub fn load_model(path: &Path, device: &Device) -> Result<(Tmr, Provenance)> {
    let bad = |field: &str, reason: String| TmrError::Checkpoint {
        path: shown(path),
        field: field.into(),
        reason,
    };
    let (tensors, meta) = read(path, device)?;
    check_format(path, &meta, FORMAT)?;
    let got: BTreeMap<String, String> = parsed(path, &meta, "layout")?;
    let want = layout();
    for (k, w) in &want {
        match got.get(k) {
            Some(g) if g == w => {}
            Some(g) => {
                return Err(bad(
                    &format!("layout.{k}"),
                    format!("`{g}`, this build reads `{w}`: a checkpoint for other inputs"),
                ));
            }
            None => return Err(bad(&format!("layout.{k}"), "missing".into())),
        }
    }
    if let Some(k) = got.keys().find(|k| !want.contains_key(*k)) {
        return Err(bad(
            &format!("layout.{k}"),
            "unknown to this build: a checkpoint for other inputs".into(),
        ));
    }
    let config: TmrConfig = parsed(path, &meta, "config")?;
    config
        .validate()
        .map_err(|e| bad("config", e.to_string()))?;
    let stats: FrameStats = parsed(path, &meta, "stats")?;
    stats.validate().map_err(|reason| bad("stats", reason))?;
    let provenance = read_provenance(path, &meta)?;
    let tmr = Tmr::new(config, stats, 0, device)?;
    tmr.set_vars(|name, dims| {
        let t = tensors
            .get(name)
            .ok_or_else(|| bad(&format!("tensor {name}"), "missing".into()))?;
        if t.dims() != dims {
            return Err(bad(
                &format!("tensor {name}"),
                format!("shape {:?}, the config's network needs {dims:?}", t.dims()),
            ));
        }
        Ok(t.clone())
    })?;
    if let Some(name) = tensors
        .keys()
        .find(|k| !tmr.named_vars().iter().any(|(n, _)| n == *k))
    {
        return Err(bad(
            &format!("tensor {name}"),
            "not part of the config's network".into(),
        ));
    }
    Ok((tmr, provenance))
}

impl Tmr {
    /// Loads a model for encoding (the evaluator).
    pub fn load(path: &Path, device: &Device) -> Result<Tmr> {
        Ok(load_model(path, device)?.0)
    }
}

/// Writes the optimiser sidecar of `model_path` atomically: Adam's moments as
/// [`gentrack_optim::Adam::state`] names them (either update path's).
pub(crate) fn save_optimiser(
    state: &[(String, Tensor)],
    provenance: &Provenance,
    model_path: &Path,
) -> Result<()> {
    let mut meta = HashMap::new();
    meta.insert("format".into(), OPTIMISER_FORMAT.into());
    provenance_metadata(provenance, &mut meta);
    write(&optimiser_path(model_path), state, meta)
}

/// Reads the moments from the sidecar of `model_path`, which must come from the same save; with
/// the steps they were saved after and the file's name for errors.
pub(crate) fn load_optimiser(
    model: &Provenance,
    model_path: &Path,
    device: &Device,
) -> Result<(HashMap<String, Tensor>, usize, String)> {
    let path = optimiser_path(model_path);
    let (tensors, meta) = read(&path, device)?;
    check_format(&path, &meta, OPTIMISER_FORMAT)?;
    let p = read_provenance(&path, &meta)?;
    for (key, got, want) in [
        ("steps", p.steps as u64, model.steps as u64),
        ("seed", p.seed, model.seed),
    ] {
        if got != want {
            return Err(TmrError::Checkpoint {
                path: shown(&path),
                field: key.into(),
                reason: format!(
                    "{got}, but the model {} has {want}: the optimiser state is from another save",
                    shown(model_path)
                ),
            });
        }
    }
    Ok((tensors, p.steps, shown(&path)))
}
