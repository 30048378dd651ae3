//! FlowGRPO (liu2025flowgrpo; SPEC.md section 7) for the G1 flow generator: the update that
//! turns execution scores into generator changes.
//!
//! A round samples `K` candidates per prompt with the SDE sampler (`gentrack_flow::sample::sde`,
//! which keeps each step's sample, mean, std and log-probability); the frozen judge executes the
//! structurally valid ones and the rewards `R = -S_exec` come back. Then:
//!
//! - [`group_advantages`]: `(r - mean) / (std + 1e-4)` within each prompt's group of survivors,
//!   clipped to +-5 (a group whose rewards are all equal teaches nothing: zero advantages, and it
//!   is counted);
//! - [`FlowGrpo::update`]: each fresh group replayed for 4 updates; per stochastic denoising step
//!   the policy ratio `exp(log p_theta - log p_old)` of the recorded transition, PPO's clipped
//!   objective `max(-A ratio, -A clip(ratio, 1 - eps, 1 + eps))`, plus `beta` times the closed-form
//!   KL to the frozen G_0, `||mean_theta - mean_ref||^2 / (2 std^2)`; one optimiser step per
//!   replay with the gradients of every step accumulated;
//! - [`FlowGrpo::rehearse`]: the supervised flow-matching update on original text-motion pairs
//!   (weight 1.0, every 2 GRPO iterations; the caller's schedule, [`GrpoConfig::rehearse_now`]).
//!
//! The objective controls share the updater (its reference, its schedule, its replay count):
//! [`FlowGrpo::sft`] (reward-weighted and tracker-filtered SFT) and [`FlowGrpo::dpo`]
//! (Diffusion-DPO on each group's best and worst candidate).
//!
//! As in the public FlowGRPO code, log-probabilities and the KL enter per element (the mean over
//! a clip's valid numbers, not their sum), which keeps the ratio near 1 for any clip length; the
//! clip range `eps` is that code's 1e-4, which SPEC.md leaves open.

use candle_core::{Tensor, backprop::GradStore};
use gentrack_flow::{FlowExample, FlowModel, FlowTrainer, SdeSample, sample};

pub type Result<T> = std::result::Result<T, GrpoError>;

#[derive(Debug, thiserror::Error)]
pub enum GrpoError {
    #[error(transparent)]
    Flow(#[from] gentrack_flow::FlowError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Optim(#[from] gentrack_optim::OptimError),
    #[error("{0}")]
    Input(String),
}

/// The update's settings; the defaults are SPEC.md section 7's (clip range: see the crate docs).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GrpoConfig {
    /// Updates per freshly sampled group.
    pub replays: usize,
    /// `eps` of the clipped ratio.
    pub clip_range: f64,
    /// Advantages are clipped to `+-advantage_clip`.
    pub advantage_clip: f64,
    /// `beta`: weight of the KL to the frozen reference generator (0 turns the anchor off).
    pub kl_weight: f64,
    /// A rehearsal update every this many GRPO iterations (0 turns the anchor off).
    pub rehearse_every: usize,
    /// Weight of the rehearsal's flow-matching loss.
    pub rehearsal_weight: f64,
    /// `beta` of the Diffusion-DPO control ([`FlowGrpo::dpo`]).
    pub dpo_beta: f64,
    /// Flow-GRPO-Fast (and MixGRPO's window): the SDE, and with it the policy-ratio loss, on
    /// only this many consecutive denoising steps of each rollout, the probability-flow ODE on
    /// the others; 0: every step (FlowGRPO as published). The update's cost scales with it.
    pub sde_window: usize,
    /// The window starts at a step drawn per round from the first this many (the early steps,
    /// where the coarse motion is decided).
    pub sde_window_starts: usize,
}

impl Default for GrpoConfig {
    fn default() -> GrpoConfig {
        GrpoConfig {
            replays: 4,
            clip_range: 1e-4,
            advantage_clip: 5.0,
            kl_weight: 0.02,
            rehearse_every: 2,
            rehearsal_weight: 1.0,
            dpo_beta: DPO_BETA,
            sde_window: 0,
            sde_window_starts: 5,
        }
    }
}

impl GrpoConfig {
    /// The SDE window of a rollout of `steps` steps, its start drawn from `seed` (`None`: every
    /// step stochastic). The window stays clear of the last step, which is deterministic.
    pub fn window(&self, steps: usize, seed: u64) -> Option<gentrack_flow::SdeWindow> {
        if self.sde_window == 0 {
            return None;
        }
        let len = self.sde_window.min(steps.saturating_sub(1)).max(1);
        let latest = steps.saturating_sub(1 + len);
        let starts = self.sde_window_starts.clamp(1, latest + 1);
        let start = (gentrack_rng::Noise::new(seed).unit() * starts as f64) as usize;
        Some(gentrack_flow::SdeWindow { start, len })
    }

    /// Whether GRPO iteration `iteration` (from 1) is followed by a rehearsal update.
    pub fn rehearse_now(&self, iteration: usize) -> bool {
        self.rehearse_every > 0 && iteration > 0 && iteration.is_multiple_of(self.rehearse_every)
    }
}

/// Advantages of one sampled batch, and what the groups looked like.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Advantages {
    /// One per candidate; 0 for a rejected one.
    pub values: Vec<f64>,
    /// Whether each candidate had a reward: only those take part in the update (policy and KL).
    pub scored: Vec<bool>,
    /// Candidates with a reward.
    pub accepted: usize,
    pub groups: usize,
    /// Groups whose accepted rewards were all equal (or that had fewer than two).
    pub zero_variance_groups: usize,
    pub reward_mean: f64,
    pub reward_var: f64,
}

/// FlowGRPO's advantages: `rewards[i]` (`None`: rejected) of candidate `i` of prompt group
/// `groups[i]`, normalised within each group and clipped to `+-clip`.
pub fn group_advantages(rewards: &[Option<f64>], groups: &[usize], clip: f64) -> Advantages {
    assert_eq!(rewards.len(), groups.len(), "one group id per reward");
    let mut by_group: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for (i, g) in groups.iter().enumerate() {
        by_group.entry(*g).or_default().push(i);
    }
    let mut values = vec![0.0; rewards.len()];
    let mut zero_variance_groups = 0;
    for members in by_group.values() {
        let scored: Vec<(usize, f64)> = members
            .iter()
            .filter_map(|&i| rewards[i].map(|r| (i, r)))
            .collect();
        let n = scored.len() as f64;
        let mean = scored.iter().map(|(_, r)| r).sum::<f64>() / n.max(1.0);
        let var = scored.iter().map(|(_, r)| (r - mean).powi(2)).sum::<f64>() / n.max(1.0);
        if scored.len() < 2 || var == 0.0 {
            zero_variance_groups += 1;
            continue;
        }
        let std = var.sqrt();
        for (i, r) in scored {
            values[i] = ((r - mean) / (std + 1e-4)).clamp(-clip, clip);
        }
    }
    let all: Vec<f64> = rewards.iter().flatten().copied().collect();
    let n = all.len().max(1) as f64;
    let reward_mean = all.iter().sum::<f64>() / n;
    let reward_var = all.iter().map(|r| (r - reward_mean).powi(2)).sum::<f64>() / n;
    Advantages {
        values,
        scored: rewards.iter().map(Option::is_some).collect(),
        accepted: all.len(),
        groups: by_group.len(),
        zero_variance_groups,
        reward_mean,
        reward_var,
    }
}

/// What one [`FlowGrpo::update`] did, averaged over its replays and steps.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct UpdateStats {
    pub replays: usize,
    /// Stochastic denoising steps trained on per replay (all but the last, or the SDE window).
    pub sde_steps: usize,
    pub policy_loss: f64,
    /// Mean `|ratio - 1|` over accepted candidates and steps (policy-ratio movement).
    pub ratio_movement: f64,
    /// Share of (candidate, step) ratios outside `1 +- eps`.
    pub clip_fraction: f64,
    /// Mean per-element KL to the reference, over accepted candidates and steps.
    pub kl: f64,
}

/// The FlowGRPO updater: the frozen reference (G_0) and the settings.
#[derive(Debug)]
pub struct FlowGrpo {
    pub config: GrpoConfig,
    reference: FlowModel,
    /// GRPO iterations done (updates of fresh groups).
    pub iterations: usize,
}

fn accumulate(acc: &mut Option<GradStore>, grads: GradStore, model: &FlowModel) -> Result<()> {
    match acc {
        None => *acc = Some(grads),
        Some(store) => {
            for (_, var) in model.vars() {
                let t = var.as_tensor();
                if let Some(g) = grads.get(t) {
                    let sum = match store.get(t) {
                        Some(a) => (a + g)?,
                        None => g.clone(),
                    };
                    store.insert(t, sum);
                }
            }
        }
    }
    Ok(())
}

impl FlowGrpo {
    /// `reference` is the frozen anchor (G_0); it never changes.
    pub fn new(config: GrpoConfig, reference: FlowModel) -> FlowGrpo {
        FlowGrpo {
            config,
            reference,
            iterations: 0,
        }
    }

    /// Replays one freshly sampled batch `config.replays` times, one optimiser step each.
    /// `advantages` come from [`group_advantages`] over the same candidates.
    pub fn update(
        &mut self,
        trainer: &mut FlowTrainer,
        sample: &SdeSample,
        advantages: &Advantages,
    ) -> Result<UpdateStats> {
        let b = sample.padding.batch();
        if advantages.values.len() != b {
            return Err(GrpoError::Input(format!(
                "{} advantages for {b} candidates",
                advantages.values.len()
            )));
        }
        let device = trainer.generator().model.device().clone();
        let dim = trainer.generator().config().frame_dim;
        let counts = sample.padding.counts(dim)?;
        let adv: Vec<f32> = advantages.values.iter().map(|&a| a as f32).collect();
        let adv = Tensor::from_vec(adv, b, &device)?;
        // Rejected candidates have advantage 0 and no reward: they weigh nothing.
        let take: Vec<f32> = advantages
            .scored
            .iter()
            .map(|&s| f32::from(u8::from(s)))
            .collect();
        let n_take = take.iter().sum::<f32>().max(1.0);
        let take = Tensor::from_vec(take, b, &device)?;
        let stochastic: Vec<usize> = (0..sample.trajectory.steps.len())
            .filter(|&k| sample.trajectory.steps[k].stochastic)
            .collect();
        if stochastic.is_empty() {
            return Err(GrpoError::Input(
                "the sample has no stochastic step to learn from".into(),
            ));
        }
        // The reference's step means do not change: computed once for every replay.
        let reference_means: Vec<Tensor> = stochastic
            .iter()
            .map(|&k| Ok(sample.recompute(&self.reference, k)?.0.detach()))
            .collect::<Result<_>>()?;
        let eps = self.config.clip_range;
        let per_step = 1.0 / stochastic.len() as f64;
        let mut stats = UpdateStats {
            sde_steps: stochastic.len(),
            ..UpdateStats::default()
        };
        let terms = (self.config.replays * stochastic.len()) as f64;
        for _ in 0..self.config.replays {
            let mut acc: Option<GradStore> = None;
            for (j, &k) in stochastic.iter().enumerate() {
                let step = &sample.trajectory.steps[k];
                let model = &trainer.generator().model;
                let (mean, log_prob) = sample.recompute(model, k)?;
                let log_ratio = ((log_prob - &step.log_prob)? / &counts)?;
                let ratio = log_ratio.exp()?;
                let clipped = ratio.clamp(1.0 - eps, 1.0 + eps)?;
                let unclipped_loss = (adv.neg()? * &ratio)?;
                let clipped_loss = (adv.neg()? * &clipped)?;
                let policy = (unclipped_loss.maximum(&clipped_loss)? * &take)?
                    .sum_all()?
                    .affine(1.0 / f64::from(n_take), 0.0)?;
                let kl = (sample::kl_to_reference(
                    &mean,
                    &reference_means[j],
                    step.std,
                    &sample.padding,
                )? / &counts)?;
                let kl = (kl * &take)?
                    .sum_all()?
                    .affine(1.0 / f64::from(n_take), 0.0)?;
                let loss =
                    (&policy + kl.affine(self.config.kl_weight, 0.0)?)?.affine(per_step, 0.0)?;
                accumulate(&mut acc, loss.backward()?, model)?;
                let r: Vec<f32> = ratio.to_vec1()?;
                let w: Vec<f32> = take.to_vec1()?;
                let active = r.iter().zip(&w).filter(|(_, w)| **w > 0.0);
                let (mut moved, mut out) = (0.0, 0.0);
                for (r, _) in active {
                    moved += (f64::from(*r) - 1.0).abs();
                    out += f64::from(u8::from((f64::from(*r) - 1.0).abs() > eps));
                }
                let n = f64::from(n_take);
                stats.ratio_movement += moved / n / terms;
                stats.clip_fraction += out / n / terms;
                stats.policy_loss += f64::from(policy.to_scalar::<f32>()?) / terms;
                stats.kl += f64::from(kl.to_scalar::<f32>()?) / terms;
            }
            trainer
                .optimiser()?
                .step(&acc.expect("at least one stochastic step"))?;
            stats.replays += 1;
        }
        self.iterations += 1;
        Ok(stats)
    }

    /// The rehearsal anchor: one optimiser step of `rehearsal_weight` times the flow-matching
    /// loss on original pairs; returns the loss before the step.
    pub fn rehearse(
        &mut self,
        trainer: &mut FlowTrainer,
        batch: &[FlowExample],
        seed: u64,
    ) -> Result<f64> {
        let loss = gentrack_flow::flow_matching_loss(&trainer.generator().model, batch, seed)?;
        let grads = loss
            .total
            .affine(self.config.rehearsal_weight, 0.0)?
            .backward()?;
        trainer.optimiser()?.step(&grads)?;
        Ok(f64::from(loss.total.to_scalar::<f32>()?))
    }
}

mod objectives;
pub use objectives::{DPO_BETA, DpoStats, SftStats};

#[cfg(test)]
mod tests;
