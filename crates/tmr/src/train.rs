//! Contrastive training: one Adam step per batch of (motion, sentence embedding) pairs.
//!
//! The caller draws the batches. Motions longer than `max_frames` are read through a random window
//! whose start comes from a [`Noise`] seeded by (seed, step), so a resumed run draws the same windows
//! as an uninterrupted one; with the optimiser sidecar ([`crate::checkpoint`]) it continues bit for
//! bit.

use std::path::Path;

use candle_core::Device;
use gentrack_motion::rep38::Motion38;
use gentrack_optim::Adam;
use gentrack_policy::Noise;

use crate::checkpoint::{self, Provenance};
use crate::loss::{info_nce, keep_mask, keep_tensor};
use crate::{FrameStats, Result, Tmr, TmrConfig, TmrError};

/// A model with its optimiser and the provenance its checkpoints carry.
#[derive(Debug)]
pub struct TmrTrainer {
    tmr: Tmr,
    adam: Adam,
    seed: u64,
}

impl TmrTrainer {
    /// A fresh model (weights from `seed`) with Adam at the config's learning rate.
    pub fn new(config: TmrConfig, stats: FrameStats, seed: u64, device: &Device) -> Result<Self> {
        let tmr = Tmr::new(config, stats, seed, device)?;
        let adam = Adam::new(tmr.named_vars().to_vec(), tmr.config().learning_rate)?;
        Ok(TmrTrainer { tmr, adam, seed })
    }

    pub fn model(&self) -> &Tmr {
        &self.tmr
    }

    /// Optimiser steps taken.
    pub fn steps(&self) -> usize {
        self.adam.steps()
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The loss of a batch without a step.
    pub fn loss(&self, motions: &[Motion38], text_embs: &[&[f32]]) -> Result<f32> {
        Ok(self.batch_loss(motions, text_embs)?.to_scalar::<f32>()?)
    }

    fn batch_loss(
        &self,
        motions: &[Motion38],
        text_embs: &[&[f32]],
    ) -> Result<candle_core::Tensor> {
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
        let mut noise = Noise::new(
            self.seed ^ (self.adam.steps() as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03),
        );
        let starts: Vec<usize> = motions
            .iter()
            .map(|m| {
                let spare = m.data.len().saturating_sub(c.max_frames);
                ((noise.unit() * (spare + 1) as f64) as usize).min(spare)
            })
            .collect();
        let refs: Vec<&Motion38> = motions.iter().collect();
        let batch = self.tmr.motion_batch(&refs, &starts, 0)?;
        let m = self.tmr.motion_forward(&batch)?;
        let t = self.tmr.text_forward(&self.tmr.text_batch(text_embs, 0)?)?;
        let keep = keep_tensor(
            &keep_mask(text_embs, c.text_filter_threshold),
            self.tmr.device(),
        )?;
        info_nce(&m, &t, &keep, c.temperature)
    }

    /// One Adam step on a batch of pairs (`text_embs[i]` describes `motions[i]`); returns the loss
    /// before the step.
    pub fn train_step(&mut self, motions: &[Motion38], text_embs: &[&[f32]]) -> Result<f32> {
        let loss = self.batch_loss(motions, text_embs)?;
        let grads = loss.backward()?;
        self.adam.step(&grads)?;
        Ok(loss.to_scalar::<f32>()?)
    }

    /// Writes the model to `path` and the optimiser to [`checkpoint::optimiser_path`], atomically
    /// each; `command` is the training command line recorded as provenance.
    pub fn save(&self, path: &Path, command: &str) -> Result<()> {
        let provenance = Provenance {
            command: command.to_owned(),
            seed: self.seed,
            steps: self.steps(),
        };
        checkpoint::save_optimiser(&self.adam, &provenance, path)?;
        checkpoint::save_model(&self.tmr, &provenance, path)
    }

    /// Continues a run from a checkpoint and its optimiser sidecar, exactly.
    pub fn resume(path: &Path, device: &Device) -> Result<TmrTrainer> {
        let (tmr, provenance) = checkpoint::load_model(path, device)?;
        let mut adam = Adam::new(tmr.named_vars().to_vec(), tmr.config().learning_rate)?;
        checkpoint::load_optimiser(&mut adam, &provenance, path, device)?;
        Ok(TmrTrainer {
            tmr,
            adam,
            seed: provenance.seed,
        })
    }
}
