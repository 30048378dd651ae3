//! The evaluator's sizes and training constants. A checkpoint stores its config; the architecture
//! of a loaded model always comes from the file.

use serde::{Deserialize, Serialize};

use crate::{TEXT_DIM, TmrError};

/// TMR-G1 configuration. Unknown keys are refused when read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TmrConfig {
    /// Transformer width of the motion encoder. Default 256.
    pub d_model: usize,
    /// Transformer blocks. Default 4.
    pub layers: usize,
    /// Attention heads; must divide `d_model`. Default 4.
    pub heads: usize,
    /// Hidden width of each block's feed-forward layer. Default 1024.
    pub ff_dim: usize,
    /// Frames per token. Default 2.
    pub patch: usize,
    /// Longest motion read, in frames; longer ones are cropped (encoding keeps the first
    /// `max_frames`, training a random window). Default 300 (10 s at 30 FPS).
    pub max_frames: usize,
    /// Sentence-embedding width. Default 384 ([`TEXT_DIM`]).
    pub text_dim: usize,
    /// Hidden width of the text MLP. Default 512.
    pub text_hidden: usize,
    /// Width of the shared latent space. Default 256.
    pub latent_dim: usize,
    /// InfoNCE temperature. Default 0.1 (SPEC.md section 6).
    pub temperature: f64,
    /// Negatives whose text embedding is more than this cosine-similar to the positive's are left
    /// out of the InfoNCE denominator. Default 0.8 (SPEC.md section 6).
    pub text_filter_threshold: f64,
    /// Adam learning rate. Default 1e-4.
    pub learning_rate: f64,
}

impl Default for TmrConfig {
    fn default() -> Self {
        TmrConfig {
            d_model: 256,
            layers: 4,
            heads: 4,
            ff_dim: 1024,
            patch: 2,
            max_frames: 300,
            text_dim: TEXT_DIM,
            text_hidden: 512,
            latent_dim: 256,
            temperature: 0.1,
            text_filter_threshold: 0.8,
            learning_rate: 1e-4,
        }
    }
}

impl TmrConfig {
    /// Tokens of the longest motion (without the CLS token).
    pub fn max_tokens(&self) -> usize {
        self.max_frames.div_ceil(self.patch)
    }

    pub fn validate(&self) -> Result<(), TmrError> {
        let positive = [
            ("d_model", self.d_model),
            ("layers", self.layers),
            ("heads", self.heads),
            ("ff_dim", self.ff_dim),
            ("patch", self.patch),
            ("max_frames", self.max_frames),
            ("text_dim", self.text_dim),
            ("text_hidden", self.text_hidden),
            ("latent_dim", self.latent_dim),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(TmrError::Config(format!("{name} must be positive")));
        }
        if !self.d_model.is_multiple_of(self.heads) {
            return Err(TmrError::Config(format!(
                "heads ({}) must divide d_model ({})",
                self.heads, self.d_model
            )));
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(TmrError::Config(format!(
                "temperature {} must be positive",
                self.temperature
            )));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(TmrError::Config(format!(
                "learning_rate {} must be positive",
                self.learning_rate
            )));
        }
        if !(-1.0..=1.0).contains(&self.text_filter_threshold) {
            return Err(TmrError::Config(format!(
                "text_filter_threshold {} is not a cosine",
                self.text_filter_threshold
            )));
        }
        Ok(())
    }
}
