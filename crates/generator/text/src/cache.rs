//! Embeddings on disk: one safetensors file holding an `(rows, DIM)` matrix, with the texts and the
//! model's hash in its metadata: a pooled cache has one row a text; a token cache
//! ([`EmbeddingCache::open_tokens`], its own file beside the pooled one, so a reader of pooled
//! embeddings never loads the tokens) has each text's encoder outputs, their counts in the
//! metadata's `token_counts`. A cache made by another model is not used (it starts empty and is
//! rewritten); a damaged one is an error naming the file. Writes are atomic.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};

use crate::{DIM, Embedding, Result, SentenceEncoder, TextError};

/// What a cache keeps of each text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rows {
    /// The pooled embedding: one row.
    Pooled,
    /// The encoder's per-token outputs: as many rows as the text has tokens.
    Tokens,
}

/// Cached embeddings of one model.
#[derive(Debug)]
pub struct EmbeddingCache {
    path: PathBuf,
    model: String,
    kind: Rows,
    texts: Vec<String>,
    /// Each text's rows, `DIM` numbers each, row-major.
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

/// The token cache beside a pooled cache file: `embeddings.safetensors` ->
/// `embeddings.tokens.safetensors`.
pub fn tokens_path(pooled: &Path) -> PathBuf {
    pooled.with_extension("tokens.safetensors")
}

/// [`embed_cached`] with each text's per-token outputs too (`[tokens, DIM]` row-major), the
/// tokens cached at [`tokens_path`] of `path`. A text either cache lacks is encoded once, for both.
pub fn embed_cached_with_tokens(path: &Path, texts: &[&str]) -> Result<Vec<(Embedding, Vec<f32>)>> {
    let encoder = SentenceEncoder::load()?;
    let mut pooled = EmbeddingCache::open(path, encoder.model_hash())?;
    let mut tokens = EmbeddingCache::open_tokens(&tokens_path(path), encoder.model_hash())?;
    let mut missing = pooled.missing(texts);
    missing.extend(tokens.missing(texts));
    missing.sort_unstable();
    missing.dedup();
    if !missing.is_empty() {
        let (mut new_pooled, mut new_tokens) = (false, false);
        for (text, (p, t)) in missing.iter().zip(encoder.encode_with_tokens(&missing)?) {
            new_pooled |= pooled.insert(text, p);
            new_tokens |= tokens.insert(text, t);
        }
        if new_pooled {
            pooled.save()?;
        }
        if new_tokens {
            tokens.save()?;
        }
    }
    Ok(texts
        .iter()
        .map(|t| {
            (
                pooled.rows[pooled.index[*t]].clone(),
                tokens.rows[tokens.index[*t]].clone(),
            )
        })
        .collect())
}

/// What a generator reading `token_rows` text tokens is given for `texts`, through the caches of
/// `path`: each pooled embedding, with its first `token_rows` token outputs (none, and the token
/// cache unread, for 0; a caption has about 20, the cache keeps them all).
pub fn embed_cached_rows(
    path: &Path,
    texts: &[&str],
    token_rows: usize,
) -> Result<Vec<(Embedding, Vec<f32>)>> {
    if token_rows == 0 {
        return Ok(embed_cached(path, texts)?
            .into_iter()
            .map(|pooled| (pooled, Vec::new()))
            .collect());
    }
    let mut both = embed_cached_with_tokens(path, texts)?;
    for (_, tokens) in &mut both {
        tokens.truncate(token_rows * crate::DIM);
        tokens.shrink_to_fit();
    }
    Ok(both)
}

impl EmbeddingCache {
    /// The cache at `path` for the model whose weights hash to `model_sha256`; empty when the
    /// file does not exist or belongs to another model.
    pub fn open(path: &Path, model_sha256: &str) -> Result<EmbeddingCache> {
        EmbeddingCache::open_kind(path, model_sha256, Rows::Pooled)
    }

    /// The token cache at `path` (each text's encoder outputs `[tokens, DIM]`, row-major).
    pub fn open_tokens(path: &Path, model_sha256: &str) -> Result<EmbeddingCache> {
        EmbeddingCache::open_kind(path, model_sha256, Rows::Tokens)
    }

    fn open_kind(path: &Path, model_sha256: &str, kind: Rows) -> Result<EmbeddingCache> {
        let mut cache = EmbeddingCache {
            path: path.to_owned(),
            model: model_sha256.to_owned(),
            kind,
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
        let counts: Vec<usize> = match kind {
            Rows::Pooled => vec![1; texts.len()],
            Rows::Tokens => serde_json::from_str(
                meta.get("token_counts")
                    .ok_or_else(|| damaged(path, "metadata `token_counts` missing"))?,
            )
            .map_err(|e| damaged(path, format!("metadata `token_counts`: {e}")))?,
        };
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
        let matrix = tensors
            .get("embeddings")
            .ok_or_else(|| damaged(path, "tensor `embeddings` missing"))?;
        let total: usize = counts.iter().sum();
        if counts.len() != texts.len() || matrix.dims() != [total, DIM] {
            return Err(damaged(
                path,
                format!(
                    "tensor `embeddings` has shape {:?} for {} texts of {total} rows of {DIM}",
                    matrix.dims(),
                    texts.len()
                ),
            ));
        }
        let flat: Vec<f32> = matrix.flatten_all()?.to_vec1()?;
        let mut at = 0;
        cache.rows = counts
            .iter()
            .map(|&c| {
                let rows = flat[at * DIM..(at + c) * DIM].to_vec();
                at += c;
                rows
            })
            .collect();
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
        let missing = self.missing(texts);
        if !missing.is_empty() {
            let encoded = match self.kind {
                Rows::Pooled => encoder.encode(&missing)?,
                Rows::Tokens => encoder.encode_tokens(&missing)?,
            };
            for (text, row) in missing.iter().zip(encoded) {
                self.insert(text, row);
            }
            self.save()?;
        }
        Ok(texts
            .iter()
            .map(|t| self.rows[self.index[*t]].clone())
            .collect())
    }

    /// The texts of `texts` not cached, each once, sorted.
    fn missing<'a>(&self, texts: &[&'a str]) -> Vec<&'a str> {
        let mut missing: Vec<&str> = texts
            .iter()
            .copied()
            .filter(|t| !self.index.contains_key(*t))
            .collect();
        missing.sort_unstable();
        missing.dedup();
        missing
    }

    /// Caches `rows` for `text` unless it is cached already; whether it was new.
    fn insert(&mut self, text: &str, rows: Embedding) -> bool {
        if self.index.contains_key(text) {
            return false;
        }
        self.index.insert(text.to_owned(), self.rows.len());
        self.texts.push(text.to_owned());
        self.rows.push(rows);
        true
    }

    /// Writes the cache (atomically).
    pub fn save(&self) -> Result<()> {
        let flat: Vec<f32> = self.rows.iter().flatten().copied().collect();
        let total = flat.len() / DIM;
        let matrix = Tensor::from_vec(flat, (total, DIM), &Device::Cpu)?;
        let mut metadata = HashMap::from([
            ("model_sha256".to_owned(), self.model.clone()),
            (
                "texts".to_owned(),
                serde_json::to_string(&self.texts).expect("strings serialise"),
            ),
        ]);
        if self.kind == Rows::Tokens {
            let counts: Vec<usize> = self.rows.iter().map(|r| r.len() / DIM).collect();
            metadata.insert(
                "token_counts".to_owned(),
                serde_json::to_string(&counts).expect("numbers serialise"),
            );
        }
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
