//! The objective controls of the loop's generator branch (the paper's objective ablation): the
//! same judged candidates, the same number of optimiser steps (`replays`) and the same rehearsal
//! schedule as FlowGRPO, a different loss.
//!
//! - Supervised fine-tuning on judged candidates ([`FlowGrpo::sft`]): the flow-matching loss of
//!   each candidate, weighted. Reward-weighted SFT passes the positive advantages as weights;
//!   tracker-filtered SFT passes 1 for every candidate the judge executed without a fall.
//! - Diffusion-DPO ([`FlowGrpo::dpo`]; Wallace et al. 2024, in the flow-matching form): for a
//!   preferred candidate `w` and a rejected `l` of the same prompt, drawn at the same time and
//!   noise, `softplus(beta ((e_w - e_w^ref) - (e_l - e_l^ref)))` with `e` a clip's mean squared
//!   velocity error under the trained model and `e^ref` under the frozen G_0. The errors are per
//!   element (a clip's mean, as the rest of this crate), so `beta` is larger than the image
//!   papers' per-pixel-sum value: at [`DPO_BETA`] an error gap of 1e-3 (a few updates' worth
//!   here) is a logit of 1.

use candle_core::Tensor;
use gentrack_flow::cpu::CpuTape;
use gentrack_flow::{FlowExample, FlowTrainer, flow_matching_loss, train::step_seed};

use crate::{FlowGrpo, GrpoError, Result};

/// Default `beta` of the Diffusion-DPO control (see the module docs for its scale).
pub const DPO_BETA: f64 = 1000.0;

pub use gentrack_records::{DpoStats, SftStats};

fn softplus(x: &Tensor) -> candle_core::Result<Tensor> {
    // log(1 + e^x) = max(x, 0) + log(1 + e^-|x|): no overflow for large |x|.
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

impl FlowGrpo {
    /// `replays` optimiser steps of the flow-matching loss of `examples`, example `i` weighted
    /// by `weights[i]` (> 0), the weights normalised to sum to 1; each step draws its own times
    /// and noise from `seed`. Counts as one iteration of the rehearsal schedule.
    pub fn sft(
        &mut self,
        trainer: &mut FlowTrainer,
        examples: &[FlowExample],
        weights: &[f64],
        seed: u64,
    ) -> Result<SftStats> {
        if examples.is_empty() || examples.len() != weights.len() {
            return Err(GrpoError::Input(format!(
                "{} examples and {} weights (both must be the same, non-zero number)",
                examples.len(),
                weights.len()
            )));
        }
        if let Some(w) = weights.iter().find(|w| !(w.is_finite() && **w > 0.0)) {
            return Err(GrpoError::Input(format!(
                "an SFT weight of {w}: weights are positive"
            )));
        }
        let total: f64 = weights.iter().sum();
        let w: Vec<f32> = weights.iter().map(|w| (w / total) as f32).collect();
        let device = trainer.generator().model.device().clone();
        let w = Tensor::from_vec(w, examples.len(), &device)?;
        let mut stats = SftStats {
            examples: examples.len(),
            ..SftStats::default()
        };
        if trainer.cpu().is_some() {
            let w: Vec<f32> = weights.iter().map(|w| (w / total) as f32).collect();
            for replay in 0..self.config.replays {
                let cpu = trainer.cpu().expect("the CPU path");
                let (net, tape) = cpu.net_and_tape();
                let pass = net.flow_matching(examples, step_seed(seed, replay), tape)?;
                let dv = net.flow_matching_gradient(&pass, &w);
                let loss: f32 = pass.per_clip.iter().zip(&w).map(|(e, w)| e * w).sum();
                cpu.accumulate(None, &dv)?;
                trainer.apply_cpu()?;
                stats.loss += f64::from(loss) / self.config.replays as f64;
                stats.replays += 1;
            }
            self.iterations += 1;
            return Ok(stats);
        }
        for replay in 0..self.config.replays {
            let loss = flow_matching_loss(
                &trainer.generator().model,
                examples,
                step_seed(seed, replay),
            )?;
            let loss = (loss.per_clip * &w)?.sum_all()?;
            let grads = loss.backward()?;
            trainer.optimiser()?.step(&grads)?;
            stats.loss += f64::from(loss.to_scalar::<f32>()?) / self.config.replays as f64;
            stats.replays += 1;
        }
        self.iterations += 1;
        Ok(stats)
    }

    /// `replays` optimiser steps of the Diffusion-DPO loss over `pairs` (preferred, rejected;
    /// the same prompt, the same length) against the frozen reference. Counts as one iteration
    /// of the rehearsal schedule.
    pub fn dpo(
        &mut self,
        trainer: &mut FlowTrainer,
        pairs: &[(FlowExample, FlowExample)],
        seed: u64,
    ) -> Result<DpoStats> {
        if pairs.is_empty() {
            return Err(GrpoError::Input("no preference pairs".into()));
        }
        if let Some(i) = pairs
            .iter()
            .position(|(w, l)| w.frames.len() != l.frames.len())
        {
            return Err(GrpoError::Input(format!(
                "pair {i}: {} and {} frames (a pair shares its time and noise draws, so its length)",
                pairs[i].0.frames.len(),
                pairs[i].1.frames.len()
            )));
        }
        let (winners, losers): (Vec<FlowExample>, Vec<FlowExample>) = pairs.iter().cloned().unzip();
        let beta = self.config.dpo_beta;
        let n = pairs.len() as f64;
        let mut stats = DpoStats {
            pairs: pairs.len(),
            ..DpoStats::default()
        };
        if trainer.cpu().is_some() {
            self.dpo_cpu(trainer, &winners, &losers, seed, &mut stats)?;
            self.iterations += 1;
            return Ok(stats);
        }
        for replay in 0..self.config.replays {
            // One seed for both halves: example i of each list draws the same time, noise and
            // condition dropout (`flow_matching_loss` forks its draws by position).
            let s = step_seed(seed, replay);
            let model = &trainer.generator().model;
            let e_w = flow_matching_loss(model, &winners, s)?.per_clip;
            let e_l = flow_matching_loss(model, &losers, s)?.per_clip;
            let r_w = flow_matching_loss(&self.reference.model, &winners, s)?
                .per_clip
                .detach();
            let r_l = flow_matching_loss(&self.reference.model, &losers, s)?
                .per_clip
                .detach();
            let gap = ((e_w - r_w)? - (e_l - r_l)?)?;
            let loss = softplus(&gap.affine(beta, 0.0)?)?
                .sum_all()?
                .affine(1.0 / n, 0.0)?;
            let grads = loss.backward()?;
            trainer.optimiser()?.step(&grads)?;
            let gaps: Vec<f32> = gap.to_vec1()?;
            let right = gaps.iter().filter(|g| **g < 0.0).count() as f64;
            stats.accuracy += right / n / self.config.replays as f64;
            stats.loss += f64::from(loss.to_scalar::<f32>()?) / self.config.replays as f64;
            stats.replays += 1;
        }
        self.iterations += 1;
        Ok(stats)
    }

    /// [`FlowGrpo::dpo`]'s replays on the CPU path: `dL/de_w = -dL/de_l = beta sigmoid(beta gap)
    /// / n` per pair, each half's errors on a tape of its own.
    fn dpo_cpu(
        &mut self,
        trainer: &mut FlowTrainer,
        winners: &[FlowExample],
        losers: &[FlowExample],
        seed: u64,
        stats: &mut DpoStats,
    ) -> Result<()> {
        let beta = self.config.dpo_beta;
        let n = winners.len() as f64;
        let replays = self.config.replays;
        let mut reference_tape = CpuTape::default();
        let mut loser_tape = CpuTape::default();
        for replay in 0..replays {
            let s = step_seed(seed, replay);
            let reference = self.reference_cpu()?;
            let r_w = reference
                .flow_matching(winners, s, &mut reference_tape)?
                .per_clip;
            let r_l = reference
                .flow_matching(losers, s, &mut reference_tape)?
                .per_clip;
            let cpu = trainer.cpu().expect("the CPU path");
            let (net, tape) = cpu.net_and_tape();
            let e_w = net.flow_matching(winners, s, tape)?;
            let e_l = net.flow_matching(losers, s, &mut loser_tape)?;
            let (mut loss, mut right) = (0f64, 0f64);
            let mut g_w = vec![0f32; winners.len()];
            for i in 0..winners.len() {
                let gap = f64::from((e_w.per_clip[i] - r_w[i]) - (e_l.per_clip[i] - r_l[i]));
                let x = beta * gap;
                loss += (x.max(0.0) + (-x.abs()).exp().ln_1p()) / n;
                right += f64::from(u8::from(gap < 0.0));
                g_w[i] = (beta / (1.0 + (-x).exp()) / n) as f32;
            }
            let g_l: Vec<f32> = g_w.iter().map(|g| -g).collect();
            let dv_w = net.flow_matching_gradient(&e_w, &g_w);
            let dv_l = net.flow_matching_gradient(&e_l, &g_l);
            cpu.accumulate(None, &dv_w)?;
            cpu.accumulate(Some(&mut loser_tape), &dv_l)?;
            trainer.apply_cpu()?;
            stats.accuracy += right / n / replays as f64;
            stats.loss += loss / replays as f64;
            stats.replays += 1;
        }
        Ok(())
    }
}
