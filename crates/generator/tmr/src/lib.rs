//! TMR-G1: the text-motion retrieval evaluator of the paper's generator tables (SPEC.md section 6),
//! in the style of TMR (Petrovich et al. 2023), and the semantic metrics computed with it.
//!
//! - [`model`]: [`Tmr`], a motion encoder (a transformer over normalised 38-D frames, two frames a
//!   token, a learned CLS token read out) and a text head (an MLP on the 384-d sentence embedding)
//!   into one latent space; [`Tmr::encode_motions`] and [`Tmr::encode_texts`] give raw latents.
//! - [`stats`]: [`FrameStats`], the per-dimension mean and standard deviation of the training frames,
//!   which normalise every frame and travel in the checkpoint.
//! - [`loss`]: symmetric InfoNCE on cosine similarities at temperature 0.1, with negatives whose texts
//!   are more than 0.8 cosine-similar to the positive's text removed from the denominator.
//! - [`train`]: [`TmrTrainer`], one Adam step per batch, exact resume from a checkpoint and its
//!   optimiser sidecar.
//! - [`checkpoint`]: self-describing safetensors files; weights made for another representation,
//!   text encoder or network are refused with the file, the field and the reason.
//! - [`metrics`]: R-Precision (batches of 32), MM-Dist and Diversity in raw latents, FID in
//!   unit-normalised latents.
//!
//! Text arrives as L2-normalised all-MiniLM-L6-v2 sentence embeddings (`gentrack-text`); this crate
//! takes them as `&[f32]` and never tokenises.
//!
//! ```
//! use gentrack_tmr::metrics::{mm_dist, r_precision};
//! // Perfectly aligned latents: every motion sits on its own text.
//! let latents: Vec<Vec<f32>> = (0..64)
//!     .map(|i| (0..8).map(|d| ((i * 7 + d * 3) % 11) as f32 - 5.0 + (i as f32) * 0.01).collect())
//!     .collect();
//! assert_eq!(mm_dist(&latents, &latents).unwrap(), 0.0);
//! let r = r_precision(&latents, &latents, 32, 0).unwrap();
//! assert_eq!((r.top1, r.top3, r.batches), (1.0, 1.0, 2));
//! ```

pub mod checkpoint;
pub mod config;
mod cpu;
pub mod loss;
pub mod metrics;
pub mod model;
pub mod stats;
pub mod train;

pub use config::TmrConfig;
pub use metrics::{RPrecision, SemanticMetrics};
pub use model::Tmr;
pub use stats::FrameStats;
pub use train::TmrTrainer;

/// The sentence encoder whose embeddings the text head reads (`gentrack-text`).
pub const TEXT_ENCODER: &str = "sentence-transformers/all-MiniLM-L6-v2, mean-pooled, L2-normalised";
/// Its embedding width.
pub const TEXT_DIM: usize = 384;
/// Frame rate of the 38-D motions the encoder reads (SPEC.md section 3).
pub const MOTION_FPS: f64 = 30.0;

#[derive(Debug, thiserror::Error)]
pub enum TmrError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Optim(#[from] gentrack_optim::OptimError),
    /// An input that cannot be encoded or measured; `what` names the argument.
    #[error("{what} {index}: {reason}")]
    Input {
        what: &'static str,
        index: usize,
        reason: String,
    },
    #[error("invalid TMR config: {0}")]
    Config(String),
    /// A checkpoint that cannot be used; `field` names the metadata entry or tensor at fault.
    #[error("{path}: {field}: {reason}")]
    Checkpoint {
        path: String,
        field: String,
        reason: String,
    },
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// A metric asked of too few or inconsistent latents.
    #[error("{metric}: {reason}")]
    Metric {
        metric: &'static str,
        reason: String,
    },
}

pub type Result<T> = std::result::Result<T, TmrError>;
