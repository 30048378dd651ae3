//! The generator: text-to-motion by conditional flow matching over 38-D G1 frames
//! (`[dx, dy, z, r6, q29]` at 30 FPS, SPEC.md section 3), with the FlowGRPO SDE of SPEC.md
//! section 7 for alignment.
//!
//! - [`FlowConfig`]: sizes (a transformer over patches of `patch` frames) and what a pass costs.
//! - [`FrameStats`]: per-dimension mean and std; the model works on normalised frames.
//! - [`FlowModel`]: the velocity network `v(x_s, s, text)`, adaLN-conditioned on the flow time and
//!   a 384-d sentence embedding, with a learned null embedding for classifier-free guidance.
//! - [`train`]: the masked flow-matching loss and [`FlowTrainer`], which saves and resumes
//!   exactly, optionally sampling from a moving average of its weights ([`WeightAverage`]).
//! - [`sample`]: Euler and Heun ODE samplers and the FlowGRPO SDE with per-step
//!   log-probabilities, generic over a [`VelocityField`].
//! - [`Generator`]: configuration, statistics and weights in one self-describing safetensors
//!   file; sampling straight to [`gentrack_motion::Motion38`].
//!
//! Convention: `s = 1` is noise, `x_s = (1 - s) x0 + s eps`, `v = eps - x0`, sampling runs from
//! `s = 1` to `0`. All randomness is seeded ([`gentrack_rng::Noise`]), so a seed fixes a sample
//! to the bit.
//!
//! ```
//! use candle_core::Device;
//! use gentrack_flow::{FlowConfig, FrameStats, Generator, SampleOptions};
//! let config = FlowConfig { d_model: 80, layers: 1, heads: 2, ff_mult: 2, ..FlowConfig::default() };
//! let generator = Generator::new(config, FrameStats::identity(), &Device::Cpu, 7).unwrap();
//! let text = vec![1.0 / 384f32.sqrt(); 384];
//! let motions = generator
//!     .sample(&[&text[..], &text[..]], &[30, 45], &SampleOptions { guidance: 2.0, ..Default::default() })
//!     .unwrap();
//! assert_eq!((motions[0].data.len(), motions[1].data.len()), (30, 45));
//! assert_eq!(motions[0].fps, 30.0);
//! ```

mod average;
mod config;
pub mod cpu;
mod generator;
mod model;
mod prompt;
pub mod sample;
mod stats;
pub mod train;

pub use average::WeightAverage;
pub use config::{FlowConfig, SmoothnessSpace, TEXT_DIM, TIME_FREQ_DIM, TimeSampling};

/// The classifier-free guidance weight `gentrack generate` and `gentrack eval generator` sample
/// with: 2.5, MDM's default (Tevet et al. 2023), fixed before measuring. Measured afterwards on the
/// suite (G_0, 10 Euler steps): w = 1 / 2.5 / 4 give R@1 0.084 / 0.160 / 0.185, FID 0.57 / 0.52 /
/// 0.49, structurally valid 75 / 75 / 69 %; stronger guidance buys retrieval with validity.
pub const DEFAULT_GUIDANCE: f64 = 2.5;

/// The Gaussian smoothing (standard deviation, frames) of each step's clean prediction that
/// `gentrack generate` and `gentrack eval generator` sample with, beside holding the joint
/// limits ([`SampleOptions`]). Chosen on the generator-validation prompts (G_0 v3, w = 2.5, 20
/// Euler steps, limits held; README, G_0 v3 section): 0, 0.5, 0.6, 0.75 and 1 frames gave jerk
/// 587, 209, 110, 48 and 21 m/s^3 (the validation motions' 100), R@1 0.820, 0.815, 0.812, 0.807
/// and 0.805, FID 0.147, 0.152, 0.155, 0.158 and 0.165. 0.6 is the narrowest width whose jerk is
/// within twice the truth's; wider ones smooth away motion the truth has.
pub const DEFAULT_SMOOTHING_FRAMES: f64 = 0.6;
pub use generator::{
    EVALUATION_STEPS, FORMAT, FRAME_LAYOUT, Generator, Provenance, SampleOptions, SdeSample,
    TEXT_ENCODER,
};
pub use model::{FlowModel, ProjectedText, TextBatch, TextCond};
pub use prompt::{Prompt, PromptEmbedding, TokenRows};
pub use sample::{
    CleanProjection, GuidanceInterval, Padding, SdeConfig, SdeStep, SdeTrajectory, SdeWindow,
    Solver, VelocityField,
};
pub use stats::{FPS, Frame, FrameStats, STD_FLOOR};
pub use train::{FlowExample, FlowLoss, FlowTrainer, flow_matching_loss};

/// What can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
pub enum FlowError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Optim(#[from] gentrack_optim::OptimError),
    /// A file that is not, or not for, this generator; `reason` names the field.
    #[error("{path}: {reason}")]
    Checkpoint { path: String, reason: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// Arguments that do not fit the model (shapes, lengths, step counts).
    #[error("{0}")]
    Input(String),
}

pub type Result<T> = std::result::Result<T, FlowError>;

#[cfg(test)]
mod tests;
