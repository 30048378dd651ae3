//! Embeddings on disk: one safetensors file holding an `(n, DIM)` matrix, with the texts and the
//! model's hash in its metadata. A cache made by another model is not used (it starts empty and is
//! rewritten); a damaged one is an error naming the file. Writes are atomic.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};

use crate::{DIM, Embedding, Result, SentenceEncoder, TextError};

/// Cached embeddings of one model.
#[derive(Debug)]
pub struct EmbeddingCache {
    path: PathBuf,
    model: String,
    texts: Vec<String>,
    rows: Vec<Embedding>,
    index: HashMap<String, usize>,
}

fn damaged(path: &Path, reason: impl std::fmt::Display) -> TextError {
    TextError::Model {
        path: path.display().to_string(),
        reason: format!("embedding cache: {reason}"),
    }
}

/// Embeds `texts` with the registry encoder through the cache file at `path` (created if
/// missing, saved after): what every corpus consumer calls, so a corpus is encoded once.
pub fn embed_cached(path: &Path, texts: &[&str]) -> Result<Vec<Embedding>> {
    let encoder = SentenceEncoder::load()?;
    let mut cache = EmbeddingCache::open(path, encoder.model_hash())?;
    let out = cache.embed(&encoder, texts)?;
    cache.save()?;
    Ok(out)
}

impl EmbeddingCache {
    /// The cache at `path` for the model whose weights hash to `model_sha256`; empty when the
    /// file does not exist or belongs to another model.
    pub fn open(path: &Path, model_sha256: &str) -> Result<EmbeddingCache> {
        let mut cache = EmbeddingCache {
            path: path.to_owned(),
            model: model_sha256.to_owned(),
            texts: Vec::new(),
            rows: Vec::new(),
            index: HashMap::new(),
        };
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(cache),
            Err(source) => {
                return Err(TextError::Io {
                    path: path.display().to_string(),
                    source,
                });
            }
        };
        let (_, header) =
            safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| damaged(path, e))?;
        let meta = header.metadata().clone().unwrap_or_default();
        if meta.get("model_sha256").map(String::as_str) != Some(model_sha256) {
            return Ok(cache);
        }
        let texts: Vec<String> = serde_json::from_str(
            meta.get("texts")
                .ok_or_else(|| damaged(path, "metadata `texts` missing"))?,
        )
        .map_err(|e| damaged(path, format!("metadata `texts`: {e}")))?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
        let matrix = tensors
            .get("embeddings")
            .ok_or_else(|| damaged(path, "tensor `embeddings` missing"))?;
        if matrix.dims() != [texts.len(), DIM] {
            return Err(damaged(
                path,
                format!(
                    "tensor `embeddings` has shape {:?} for {} texts of {DIM}",
                    matrix.dims(),
                    texts.len()
                ),
            ));
        }
        cache.rows = matrix.to_vec2()?;
        for (i, t) in texts.iter().enumerate() {
            cache.index.insert(t.clone(), i);
        }
        cache.texts = texts;
        Ok(cache)
    }

    pub fn len(&self) -> usize {
        self.texts.len()
    }

    pub fn is_empty(&self) -> bool {
        self.texts.is_empty()
    }

    pub fn get(&self, text: &str) -> Option<&Embedding> {
        self.index.get(text).map(|&i| &self.rows[i])
    }

    /// Embeddings of `texts`, encoding (once each) only those not cached, then saving.
    pub fn embed(&mut self, encoder: &SentenceEncoder, texts: &[&str]) -> Result<Vec<Embedding>> {
        if encoder.model_hash() != self.model {
            return Err(damaged(
                &self.path,
                format!(
                    "opened for model {}, asked to encode with {}",
                    self.model,
                    encoder.model_hash()
                ),
            ));
        }
        let mut missing: Vec<&str> = texts
            .iter()
            .copied()
            .filter(|t| !self.index.contains_key(*t))
            .collect();
        missing.sort_unstable();
        missing.dedup();
        if !missing.is_empty() {
            for (text, row) in missing.iter().zip(encoder.encode(&missing)?) {
                self.index.insert((*text).to_owned(), self.rows.len());
                self.texts.push((*text).to_owned());
                self.rows.push(row);
            }
            self.save()?;
        }
        Ok(texts
            .iter()
            .map(|t| self.rows[self.index[*t]].clone())
            .collect())
    }

    /// Writes the cache (atomically).
    pub fn save(&self) -> Result<()> {
        let flat: Vec<f32> = self.rows.iter().flatten().copied().collect();
        let matrix = Tensor::from_vec(flat, (self.rows.len(), DIM), &Device::Cpu)?;
        let metadata = HashMap::from([
            ("model_sha256".to_owned(), self.model.clone()),
            (
                "texts".to_owned(),
                serde_json::to_string(&self.texts).expect("strings serialise"),
            ),
        ]);
        let bytes = safetensors::serialize([("embeddings", &matrix)], Some(metadata))
            .map_err(|e| damaged(&self.path, e))?;
        if let Some(dir) = self.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| TextError::Io {
                path: dir.display().to_string(),
                source,
            })?;
        }
        gentrack_atomic::write_bytes(&self.path, &bytes).map_err(|source| TextError::Io {
            path: self.path.display().to_string(),
            source,
        })
    }
}
