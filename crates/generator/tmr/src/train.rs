//! Contrastive training: one Adam step per batch of (motion, sentence embedding) pairs.
//!
//! The caller draws the batches. Motions longer than `max_frames` are read through a random window
//! whose start comes from a [`Noise`] seeded by (seed, step), so a resumed run draws the same windows
//! as an uninterrupted one; with the optimiser sidecar ([`crate::checkpoint`]) it continues bit for
//! bit.

use std::path::Path;

use candle_core::Device;
use gentrack_device::Backend;
use gentrack_motion::rep38::Motion38;
use gentrack_optim::Adam;
use gentrack_rng::Noise;

use crate::checkpoint::{self, Provenance};
use crate::cpu::CpuTmr;
use crate::loss::{info_nce, keep_mask, keep_tensor};
use crate::model::MotionBatch;
use crate::{FrameStats, Result, Tmr, TmrConfig, TmrError};

/// The optimiser and, on the CPU path, the network it updates.
#[derive(Debug)]
enum Learner {
    Candle(Adam),
    Cpu(Box<CpuTmr>),
}

/// A model with its optimiser and the provenance its checkpoints carry.
#[derive(Debug)]
pub struct TmrTrainer {
    tmr: Tmr,
    learner: Learner,
    seed: u64,
}

impl TmrTrainer {
    /// A fresh model (weights from `seed`) with Adam at the config's learning rate, on candle's
    /// autograd.
    pub fn new(config: TmrConfig, stats: FrameStats, seed: u64, device: &Device) -> Result<Self> {
        TmrTrainer::with_backend(config, stats, seed, device, Backend::Candle)
    }

    /// [`TmrTrainer::new`] with the update on `backend` ([`Backend::Cpu`]: [`crate::cpu`]'s
    /// hand-written passes, the same numbers to float tolerance).
    pub fn with_backend(
        config: TmrConfig,
        stats: FrameStats,
        seed: u64,
        device: &Device,
        backend: Backend,
    ) -> Result<Self> {
        TmrTrainer::from_model(Tmr::new(config, stats, seed, device)?, seed, backend)
    }

    /// Training `tmr` as it is, drawing from `seed`, with fresh moments.
    pub(crate) fn from_model(tmr: Tmr, seed: u64, backend: Backend) -> Result<Self> {
        let learner = Self::learner(&tmr, backend)?;
        Ok(TmrTrainer { tmr, learner, seed })
    }

    fn learner(tmr: &Tmr, backend: Backend) -> Result<Learner> {
        let rate = tmr.config().learning_rate;
        Ok(match backend {
            Backend::Candle => Learner::Candle(Adam::new(tmr.named_vars().to_vec(), rate)?),
            Backend::Cpu => Learner::Cpu(Box::new(CpuTmr::new(tmr, rate)?)),
        })
    }

    pub fn model(&self) -> &Tmr {
        &self.tmr
    }

    pub fn backend(&self) -> Backend {
        match self.learner {
            Learner::Candle(_) => Backend::Candle,
            Learner::Cpu(_) => Backend::Cpu,
        }
    }

    /// Optimiser steps taken.
    pub fn steps(&self) -> usize {
        match &self.learner {
            Learner::Candle(adam) => adam.steps(),
            Learner::Cpu(cpu) => cpu.moments.steps,
        }
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The loss of a batch without a step (candle's forward pass on either path).
    pub fn loss(&self, motions: &[Motion38], text_embs: &[&[f32]]) -> Result<f32> {
        let (batch, texts, keep) = self.prepare(motions, text_embs)?;
        let m = self.tmr.motion_forward(&batch)?;
        let t = self.tmr.text_forward(&texts)?;
        let keep = keep_tensor(&keep, self.tmr.device())?;
        Ok(info_nce(&m, &t, &keep, self.tmr.config().temperature)?.to_scalar::<f32>()?)
    }

    /// A batch's padded motions (each read through its window of this step), texts and keep
    /// mask.
    fn prepare(
        &self,
        motions: &[Motion38],
        text_embs: &[&[f32]],
    ) -> Result<(MotionBatch, candle_core::Tensor, Vec<Vec<bool>>)> {
        if motions.len() != text_embs.len() || motions.len() < 2 {
            return Err(TmrError::Input {
                what: "batch",
                index: 0,
                reason: format!(
                    "{} motions and {} texts; a contrastive batch needs as many of each, at least 2",
                    motions.len(),
                    text_embs.len()
                ),
            });
        }
        let c = self.tmr.config();
        let mut noise =
            Noise::new(self.seed ^ (self.steps() as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03));
        let starts: Vec<usize> = motions
            .iter()
            .map(|m| {
                let spare = m.data.len().saturating_sub(c.max_frames);
                ((noise.unit() * (spare + 1) as f64) as usize).min(spare)
            })
            .collect();
        let refs: Vec<&Motion38> = motions.iter().collect();
        let batch = self.tmr.motion_batch(&refs, &starts, 0)?;
        let texts = self.tmr.text_batch(text_embs, 0)?;
        Ok((batch, texts, keep_mask(text_embs, c.text_filter_threshold)))
    }

    /// One Adam step on a batch of pairs (`text_embs[i]` describes `motions[i]`); returns the loss
    /// before the step.
    pub fn train_step(&mut self, motions: &[Motion38], text_embs: &[&[f32]]) -> Result<f32> {
        let (batch, texts, keep) = self.prepare(motions, text_embs)?;
        let temperature = self.tmr.config().temperature;
        match &mut self.learner {
            Learner::Candle(adam) => {
                let m = self.tmr.motion_forward(&batch)?;
                let t = self.tmr.text_forward(&texts)?;
                let keep = keep_tensor(&keep, self.tmr.device())?;
                let loss = info_nce(&m, &t, &keep, temperature)?;
                adam.step(&loss.backward()?)?;
                Ok(loss.to_scalar::<f32>()?)
            }
            Learner::Cpu(cpu) => {
                let loss = cpu.loss_and_grads(&batch, &texts, &keep, temperature)?;
                cpu.apply(&self.tmr)?;
                Ok(loss)
            }
        }
    }

    /// Writes the model to `path` and the optimiser to [`checkpoint::optimiser_path`], atomically
    /// each; `command` is the training command line recorded as provenance.
    pub fn save(&self, path: &Path, command: &str) -> Result<()> {
        let provenance = Provenance {
            command: command.to_owned(),
            seed: self.seed,
            steps: self.steps(),
        };
        let state = match &self.learner {
            Learner::Candle(adam) => adam.state(),
            Learner::Cpu(cpu) => cpu.moments.state(self.tmr.device())?,
        };
        checkpoint::save_optimiser(&state, &provenance, path)?;
        checkpoint::save_model(&self.tmr, &provenance, path)
    }

    /// Continues a run from a checkpoint and its optimiser sidecar, exactly, on candle's path.
    pub fn resume(path: &Path, device: &Device) -> Result<TmrTrainer> {
        TmrTrainer::resume_with(path, device, Backend::Candle)
    }

    /// Continues a run saved by either path, updating on `backend`.
    pub fn resume_with(path: &Path, device: &Device, backend: Backend) -> Result<TmrTrainer> {
        let (tmr, provenance) = checkpoint::load_model(path, device)?;
        let (tensors, steps, label) = checkpoint::load_optimiser(&provenance, path, device)?;
        let mut learner = Self::learner(&tmr, backend)?;
        match &mut learner {
            Learner::Candle(adam) => adam.load_state(&tensors, steps, &label)?,
            Learner::Cpu(cpu) => cpu.moments.load_state(&tensors, steps, &label)?,
        }
        Ok(TmrTrainer {
            tmr,
            learner,
            seed: provenance.seed,
        })
    }
}
