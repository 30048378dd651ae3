//! Conditional flow matching: the training loss and a trainer that saves and resumes exactly.
//!
//! For a normalised clip `x0` with text `y`, draw `s` (see [`TimeSampling`]) and `eps ~ N(0, I)`,
//! form `x_s = (1 - s) x0 + s eps` and regress the network's velocity on `eps - x0`:
//!
//! ```text
//! loss = sum_{b, t < len_b, k} (v(x_s, s, y)_{btk} - (eps - x0)_{btk})^2 / (38 sum_b len_b)
//! ```
//!
//! a mean over valid frames only, so padding changes nothing. With probability `cond_dropout`, `y`
//! is replaced by the learned null embedding (the unconditional branch of guidance).
//!
//! Randomness: clip `b` of a batch draws, from its own stream `Noise::fork(seed, b)`, whether its
//! text is dropped, its `s`, the start of its window when it is longer than `max_frames`, then its
//! noise for its valid frames: its loss does not depend on the rest of the batch. The trainer's
//! seed for step `n` is a hash of its seed and `n` ([`step_seed`]), so a run resumed from step `n` draws what the
//! uninterrupted run would have, and continues identically given the saved optimiser moments.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};

use gentrack_optim::Adam;
use gentrack_policy::Noise;

use crate::config::TimeSampling;
use crate::generator::{Generator, read_metadata, write_safetensors};
use crate::model::FlowModel;
use crate::sample::Padding;
use crate::stats::Frame;
use crate::{FlowError, Result};

/// Format tag of the optimiser sidecar.
pub const OPTIMISER_FORMAT: &str = "gentrack-flow-adam-v1";

/// One training pair: normalised frames and their text embedding.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowExample {
    pub frames: Vec<Frame>,
    pub text: Vec<f32>,
}

/// The loss of a batch.
#[derive(Debug, Clone)]
pub struct FlowLoss {
    /// Scalar: the masked mean over every valid element of the batch.
    pub total: Tensor,
    /// `[B]`: each clip's mean over its own valid elements.
    pub per_clip: Tensor,
}

fn draw_time(sampling: TimeSampling, noise: &mut Noise) -> f64 {
    match sampling {
        TimeSampling::Uniform => noise.unit(),
        TimeSampling::LogitNormal { mean, std } => {
            1.0 / (1.0 + (-(mean + std * noise.normal())).exp())
        }
    }
}

/// The flow-matching loss of `batch` under `model`, with the draws of `seed` (see the module
/// docs); differentiable with respect to the model's variables.
pub fn flow_matching_loss(model: &FlowModel, batch: &[FlowExample], seed: u64) -> Result<FlowLoss> {
    let c = model.config();
    if batch.is_empty() {
        return Err(FlowError::Input("an empty training batch".into()));
    }
    let dim = c.frame_dim;
    let mut drop = Vec::with_capacity(batch.len());
    let mut times = Vec::with_capacity(batch.len());
    let mut windows = Vec::with_capacity(batch.len());
    let mut streams = Vec::with_capacity(batch.len());
    for (b, ex) in batch.iter().enumerate() {
        if ex.frames.is_empty() || ex.text.len() != c.text_dim {
            return Err(FlowError::Input(format!(
                "training clip {b}: {} frames and {} text numbers (the model takes {})",
                ex.frames.len(),
                ex.text.len(),
                c.text_dim
            )));
        }
        let mut noise = Noise::fork(seed, b as u64);
        drop.push(noise.chance(c.cond_dropout));
        times.push(draw_time(c.time_sampling, &mut noise));
        let len = ex.frames.len().min(c.max_frames);
        let start = if ex.frames.len() > len {
            noise.below(ex.frames.len() - len + 1)
        } else {
            0
        };
        windows.push(&ex.frames[start..start + len]);
        streams.push(noise);
    }
    let lengths: Vec<usize> = windows.iter().map(|w| w.len()).collect();
    let padding = Padding::new(&lengths, c.patch, model.device())?;
    let t = padding.frames();
    let mut xs = vec![0f32; batch.len() * t * dim];
    let mut target = vec![0f32; batch.len() * t * dim];
    for (b, window) in windows.iter().enumerate() {
        let s = times[b] as f32;
        for (i, frame) in window.iter().enumerate() {
            let at = (b * t + i) * dim;
            for k in 0..dim {
                let eps = streams[b].normal() as f32;
                xs[at + k] = (1.0 - s) * frame[k] + s * eps;
                target[at + k] = eps - frame[k];
            }
        }
    }
    let device = model.device();
    let xs = Tensor::from_vec(xs, (batch.len(), t, dim), device)?;
    let target = Tensor::from_vec(target, (batch.len(), t, dim), device)?;
    let s = Tensor::from_vec(
        times.iter().map(|&s| s as f32).collect::<Vec<_>>(),
        batch.len(),
        device,
    )?;
    let text: Vec<f32> = batch.iter().flat_map(|e| e.text.iter().copied()).collect();
    let text = Tensor::from_vec(text, (batch.len(), c.text_dim), device)?;
    let proj = model.project_text(&text, &drop)?;
    let v = model.forward(&xs, &s, &proj, padding.mask())?;
    let err = padding.apply(&(v - target)?.sqr()?)?;
    let per_elem: Vec<f32> = lengths.iter().map(|&l| 1.0 / (l * dim) as f32).collect();
    let per_clip = err
        .sum((1, 2))?
        .mul(&Tensor::from_vec(per_elem, batch.len(), device)?)?;
    let total = err
        .sum_all()?
        .affine(1.0 / (lengths.iter().sum::<usize>() * dim) as f64, 0.0)?;
    Ok(FlowLoss { total, per_clip })
}

/// The loss seed of step `step` of a run seeded `seed` (a splitmix64 finaliser of both).
pub fn step_seed(seed: u64, step: usize) -> u64 {
    let mut z = seed
        ^ (step as u64)
            .wrapping_add(1)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Where the optimiser moments of the generator at `path` live ([`gentrack_optim::state_path`]).
pub fn optimiser_path(path: &Path) -> PathBuf {
    gentrack_optim::state_path(path)
}

/// The generator with its optimiser, step counter and seed.
#[derive(Debug)]
pub struct FlowTrainer {
    generator: Generator,
    adam: Adam,
    seed: u64,
}

impl FlowTrainer {
    /// Starts training `generator` with Adam at `learning_rate`, drawing from `seed`.
    pub fn new(generator: Generator, learning_rate: f64, seed: u64) -> Result<FlowTrainer> {
        let adam = Adam::new(generator.model.vars().to_vec(), learning_rate)?;
        Ok(FlowTrainer {
            generator,
            adam,
            seed,
        })
    }

    pub fn generator(&self) -> &Generator {
        &self.generator
    }

    pub fn into_generator(self) -> Generator {
        self.generator
    }

    pub fn optimiser(&mut self) -> &mut Adam {
        &mut self.adam
    }

    /// Optimiser steps taken.
    pub fn steps(&self) -> usize {
        self.adam.steps()
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// One Adam step on `batch`; returns the batch's loss before the step.
    pub fn train_step(&mut self, batch: &[FlowExample]) -> Result<f32> {
        let seed = step_seed(self.seed, self.adam.steps());
        let loss = flow_matching_loss(&self.generator.model, batch, seed)?;
        let grads = loss.total.backward()?;
        self.adam.step(&grads)?;
        self.generator.provenance.steps = self.adam.steps();
        Ok(loss.total.to_scalar::<f32>()?)
    }

    /// Writes the generator to `path` and the optimiser moments beside it
    /// ([`optimiser_path`]), each atomically; the moments first, so a crash between the two
    /// leaves a pair whose step counts disagree, which [`FlowTrainer::resume`] refuses.
    pub fn save(&mut self, path: &Path, command: &str, git_revision: Option<&str>) -> Result<()> {
        let p = &mut self.generator.provenance;
        p.command = command.to_owned();
        p.seed = self.seed;
        p.steps = self.adam.steps();
        p.git_revision = git_revision.map(str::to_owned);
        let side = optimiser_path(path);
        let meta = HashMap::from([
            ("format".to_owned(), OPTIMISER_FORMAT.to_owned()),
            ("steps".to_owned(), self.adam.steps().to_string()),
            ("seed".to_owned(), self.seed.to_string()),
            (
                "learning_rate".to_owned(),
                serde_json::to_string(&self.adam.learning_rate).expect("a float serialises"),
            ),
        ]);
        write_safetensors(&side, &self.adam.state(), meta).map_err(|reason| {
            FlowError::Checkpoint {
                path: side.display().to_string(),
                reason,
            }
        })?;
        self.generator.save(path)
    }

    /// Continues a run saved by [`FlowTrainer::save`]: the same weights, moments, step count,
    /// seed and learning rate.
    pub fn resume(path: &Path, device: &Device) -> Result<FlowTrainer> {
        let generator = Generator::load(path, device)?;
        let side = optimiser_path(path);
        let shown = side.display().to_string();
        let bad = |reason: String| FlowError::Checkpoint {
            path: shown.clone(),
            reason,
        };
        let bytes = std::fs::read(&side).map_err(|source| FlowError::Io {
            path: shown.clone(),
            source,
        })?;
        let meta = read_metadata(&bytes).map_err(&bad)?;
        let field = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| bad(format!("metadata `{k}` missing")))
        };
        let format = field("format")?;
        if format != OPTIMISER_FORMAT {
            return Err(bad(format!(
                "metadata `format` is `{format}`, expected `{OPTIMISER_FORMAT}`"
            )));
        }
        let steps: usize = field("steps")?
            .parse()
            .map_err(|e| bad(format!("metadata `steps`: {e}")))?;
        if steps != generator.provenance.steps {
            return Err(bad(format!(
                "metadata `steps` is {steps}, the generator's is {}: not the same save",
                generator.provenance.steps
            )));
        }
        let seed: u64 = field("seed")?
            .parse()
            .map_err(|e| bad(format!("metadata `seed`: {e}")))?;
        let learning_rate: f64 = serde_json::from_str(&field("learning_rate")?)
            .map_err(|e| bad(format!("metadata `learning_rate`: {e}")))?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, device)?;
        let mut adam = Adam::new(generator.model.vars().to_vec(), learning_rate)?;
        adam.load_state(&tensors, steps, &shown)?;
        Ok(FlowTrainer {
            generator,
            adam,
            seed,
        })
    }
}
