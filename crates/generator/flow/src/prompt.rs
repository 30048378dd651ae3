//! What a prompt gives the network: the pooled sentence embedding always, and for a network
//! with [`FlowConfig::text_tokens`] the encoder's per-token outputs, which it reads as tokens of
//! its sequence (see [`crate::model`]).

use crate::config::FlowConfig;
use crate::{FlowError, Result};

/// Why a network that reads `config.text_tokens` tokens refuses a batch without them.
pub(crate) fn missing_tokens(config: &FlowConfig) -> FlowError {
    FlowError::Input(format!(
        "the generator reads up to {} text tokens; none were given",
        config.text_tokens
    ))
}

/// Why a pooled-only network refuses token rows.
pub(crate) fn unexpected_tokens() -> FlowError {
    FlowError::Input("token rows given to a generator that reads the pooled embedding only".into())
}

/// A prompt's embeddings: anything that has a pooled vector, and maybe token rows.
pub trait Prompt {
    /// The pooled sentence embedding, `text_dim` numbers.
    fn pooled(&self) -> &[f32];
    /// The encoder's outputs, `[L, text_dim]` row-major; empty where only the pooled one exists.
    fn tokens(&self) -> &[f32] {
        &[]
    }
}

impl Prompt for [f32] {
    fn pooled(&self) -> &[f32] {
        self
    }
}

impl Prompt for Vec<f32> {
    fn pooled(&self) -> &[f32] {
        self
    }
}

impl<P: Prompt + ?Sized> Prompt for &P {
    fn pooled(&self) -> &[f32] {
        (**self).pooled()
    }
    fn tokens(&self) -> &[f32] {
        (**self).tokens()
    }
}

/// A prompt with both embeddings, as the sentence encoder gives them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PromptEmbedding {
    pub pooled: Vec<f32>,
    /// `[L, text_dim]`, row-major.
    pub tokens: Vec<f32>,
}

/// The sentence encoder's `(pooled, tokens)` pair, as `gentrack_text::embed_cached_rows` gives it.
impl From<(Vec<f32>, Vec<f32>)> for PromptEmbedding {
    fn from((pooled, tokens): (Vec<f32>, Vec<f32>)) -> PromptEmbedding {
        PromptEmbedding { pooled, tokens }
    }
}

impl Prompt for PromptEmbedding {
    fn pooled(&self) -> &[f32] {
        &self.pooled
    }
    fn tokens(&self) -> &[f32] {
        &self.tokens
    }
}

/// A batch's token rows as the network takes them: `[B, L, text_dim]` row-major, each prompt's
/// first `L` tokens (the longest prompt's count, at most the config's `text_tokens`), zero rows
/// past a shorter prompt's end, and which rows are real.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TokenRows {
    pub rows: Vec<f32>,
    /// `[B, L]`.
    pub valid: Vec<bool>,
    /// `L`; 0 for a network that reads no tokens.
    pub len: usize,
}

impl TokenRows {
    /// The token rows of `prompts` for a network configured by `config`; empty when it reads
    /// none. Refuses a prompt without tokens (or with a ragged row) for a network that reads them.
    pub fn of<P: Prompt>(config: &FlowConfig, prompts: &[P]) -> Result<TokenRows> {
        if config.text_tokens == 0 {
            return Ok(TokenRows::default());
        }
        let k = config.text_dim;
        let mut counts = Vec::with_capacity(prompts.len());
        for (i, p) in prompts.iter().enumerate() {
            let t = p.tokens();
            if t.is_empty() || !t.len().is_multiple_of(k) {
                return Err(FlowError::Input(format!(
                    "text {i} has {} token numbers: the generator reads up to {} token rows of {k} \
                     (encode the prompt with its token outputs)",
                    t.len(),
                    config.text_tokens
                )));
            }
            counts.push((t.len() / k).min(config.text_tokens));
        }
        let len = counts.iter().copied().max().unwrap_or(0);
        let mut rows = vec![0f32; prompts.len() * len * k];
        let mut valid = vec![false; prompts.len() * len];
        for (b, (p, &c)) in prompts.iter().zip(&counts).enumerate() {
            rows[b * len * k..][..c * k].copy_from_slice(&p.tokens()[..c * k]);
            valid[b * len..][..c].fill(true);
        }
        Ok(TokenRows { rows, valid, len })
    }

    /// Clips in the batch (0 when there are no tokens).
    pub fn batch(&self) -> usize {
        self.valid.len().checked_div(self.len).unwrap_or(0)
    }
}
