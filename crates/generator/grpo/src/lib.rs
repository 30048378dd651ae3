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
use gentrack_flow::cpu::{CpuFlow, CpuTape};
use gentrack_flow::{FlowExample, FlowModel, FlowTrainer, Generator, SdeSample, sample};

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

impl Advantages {
    /// The update's per-candidate weights: the advantages, whether each takes part (1) or not
    /// (0: rejected candidates have advantage 0 and no reward, and weigh nothing), and how many
    /// take part (at least 1, the means' divisor).
    fn weights(&self) -> (Vec<f32>, Vec<f32>, f32) {
        let adv = self.values.iter().map(|&a| a as f32).collect();
        let take: Vec<f32> = self
            .scored
            .iter()
            .map(|&s| f32::from(u8::from(s)))
            .collect();
        let n_take = take.iter().sum::<f32>().max(1.0);
        (adv, take, n_take)
    }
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

/// What one [`FlowGrpo::update`] did, averaged over its replays and steps (the run records'
/// type).
pub use gentrack_records::GrpoStats;

/// Adds one (replay, step) term's ratios (of the candidates with `take > 0`), policy loss and KL
/// to `stats`, each a `1 / terms` share of the means.
fn add_step(
    stats: &mut GrpoStats,
    ratio: &[f32],
    take: &[f32],
    eps: f64,
    policy: f32,
    kl: f32,
    terms: f64,
) {
    let (mut moved, mut out) = (0.0, 0.0);
    for (r, _) in ratio.iter().zip(take).filter(|(_, w)| **w > 0.0) {
        moved += (f64::from(*r) - 1.0).abs();
        out += f64::from(u8::from((f64::from(*r) - 1.0).abs() > eps));
    }
    let n = f64::from(take.iter().sum::<f32>().max(1.0));
    stats.ratio_movement += moved / n / terms;
    stats.clip_fraction += out / n / terms;
    stats.policy_loss += f64::from(policy) / terms;
    stats.kl += f64::from(kl) / terms;
}

/// The FlowGRPO updater: the frozen reference (G_0) and the settings.
#[derive(Debug)]
pub struct FlowGrpo {
    pub config: GrpoConfig,
    reference: Generator,
    /// The reference on the CPU path, made when a CPU trainer first needs it.
    reference_cpu: Option<CpuFlow>,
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
    pub fn new(config: GrpoConfig, reference: Generator) -> FlowGrpo {
        FlowGrpo {
            config,
            reference,
            reference_cpu: None,
            iterations: 0,
        }
    }

    /// The frozen reference, which also samples where the candidates come from G_0 alone
    /// (tracker-filtered SFT).
    pub fn reference(&self) -> &Generator {
        &self.reference
    }

    /// Replays one freshly sampled batch `config.replays` times, one optimiser step each.
    /// `advantages` come from [`group_advantages`] over the same candidates.
    pub fn update(
        &mut self,
        trainer: &mut FlowTrainer,
        sample: &SdeSample,
        advantages: &Advantages,
    ) -> Result<GrpoStats> {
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
        let (adv, take, n_take) = advantages.weights();
        let adv = Tensor::from_vec(adv, b, &device)?;
        let take = Tensor::from_vec(take, b, &device)?;
        let stochastic: Vec<usize> = (0..sample.trajectory.steps.len())
            .filter(|&k| sample.trajectory.steps[k].stochastic)
            .collect();
        if stochastic.is_empty() {
            return Err(GrpoError::Input(
                "the sample has no stochastic step to learn from".into(),
            ));
        }
        if trainer.cpu().is_some() {
            return self.update_cpu(trainer, sample, advantages, &stochastic);
        }
        // The reference's step means do not change: computed once for every replay.
        let reference_means: Vec<Tensor> = stochastic
            .iter()
            .map(|&k| Ok(sample.recompute(&self.reference.model, k)?.0.detach()))
            .collect::<Result<_>>()?;
        let eps = self.config.clip_range;
        let per_step = 1.0 / stochastic.len() as f64;
        let mut stats = GrpoStats {
            sde_steps: stochastic.len(),
            ..GrpoStats::default()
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
                add_step(
                    &mut stats,
                    &ratio.to_vec1()?,
                    &take.to_vec1()?,
                    eps,
                    policy.to_scalar::<f32>()?,
                    kl.to_scalar::<f32>()?,
                    terms,
                );
            }
            trainer
                .optimiser()?
                .step(&acc.expect("at least one stochastic step"))?;
            stats.replays += 1;
        }
        self.iterations += 1;
        Ok(stats)
    }

    /// The frozen reference on the CPU path (made once).
    fn reference_cpu(&mut self) -> Result<&CpuFlow> {
        if self.reference_cpu.is_none() {
            self.reference_cpu = Some(CpuFlow::from_model(&self.reference.model)?);
        }
        Ok(self.reference_cpu.as_ref().expect("made above"))
    }

    /// [`FlowGrpo::update`] on the CPU path: the same objective, its gradient with respect to
    /// each recomputed step mean written out (see [`gentrack_flow::cpu`]'s objectives), one
    /// Adam step per replay on the gradients of every step.
    ///
    /// ```text
    /// dL/dr_b = per_step take_b / n (-A_b)   where the unclipped side is the max (inside the clip
    ///           range both sides are r and candle's maximum splits a tie evenly), else 0
    /// dL/dmean = dL/dr_b r_b / n_b (x' - mean) / std^2 + per_step beta take_b / (n n_b) (mean - mean_ref) / std^2
    /// ```
    fn update_cpu(
        &mut self,
        trainer: &mut FlowTrainer,
        sample: &SdeSample,
        advantages: &Advantages,
        stochastic: &[usize],
    ) -> Result<GrpoStats> {
        let b = sample.padding.batch();
        let dim = trainer.generator().config().frame_dim;
        let counts: Vec<f32> = sample
            .padding
            .lengths()
            .iter()
            .map(|&l| (l * dim) as f32)
            .collect();
        let (adv, take, n_take) = advantages.weights();
        let reference = self.reference_cpu()?;
        let mut reference_tape = CpuTape::default();
        let reference_means: Vec<Vec<f32>> = stochastic
            .iter()
            .map(|&k| Ok(reference.sde_step(sample, k, &mut reference_tape)?.mean))
            .collect::<Result<_>>()?;
        let old: Vec<Vec<f32>> = stochastic
            .iter()
            .map(|&k| Ok(sample.trajectory.steps[k].log_prob.to_vec1::<f32>()?))
            .collect::<Result<_>>()?;
        let eps = self.config.clip_range;
        let (lo, hi) = ((1.0 - eps) as f32, (1.0 + eps) as f32);
        let per_step = 1.0 / stochastic.len() as f32;
        let beta = self.config.kl_weight as f32;
        let mut stats = GrpoStats {
            sde_steps: stochastic.len(),
            ..GrpoStats::default()
        };
        let terms = (self.config.replays * stochastic.len()) as f64;
        for _ in 0..self.config.replays {
            for (j, &k) in stochastic.iter().enumerate() {
                let std = sample.trajectory.steps[k].std;
                let cpu = trainer.cpu().expect("the CPU path");
                let (net, tape) = cpu.net_and_tape();
                let pass = net.sde_step(sample, k, tape)?;
                let ratio: Vec<f32> = (0..b)
                    .map(|c| ((pass.log_prob[c] - old[j][c]) / counts[c]).exp())
                    .collect();
                let (mut policy, mut kl) = (0f32, 0f32);
                let mut lp_weights = vec![0f32; b];
                for c in 0..b {
                    let (a, r) = (adv[c], ratio[c]);
                    let (unclipped, clipped) = (-a * r, -a * r.clamp(lo, hi));
                    policy += unclipped.max(clipped) * take[c];
                    let gate = if (lo..=hi).contains(&r) || unclipped > clipped {
                        1.0
                    } else {
                        0.0
                    };
                    lp_weights[c] = per_step * take[c] / n_take * -a * gate * r / counts[c];
                }
                policy /= n_take;
                let mut dmean = vec![0f32; pass.mean.len()];
                pass.add_log_prob_gradient(&lp_weights, &mut dmean);
                let per = pass.mean.len() / b;
                let inv = (1.0 / (std * std)) as f32;
                let mut kl_clip = vec![0f32; b];
                for (i, g) in dmean.iter_mut().enumerate() {
                    let c = i / per;
                    let m = pass.mask()[i / dim];
                    let gap = (pass.mean[i] - reference_means[j][i]) * m;
                    kl_clip[c] += gap * gap * 0.5 * inv;
                    *g += per_step * beta * take[c] / (n_take * counts[c]) * gap * inv;
                }
                for c in 0..b {
                    kl += kl_clip[c] / counts[c] * take[c];
                }
                kl /= n_take;
                let dv = net.sde_step_gradient(&pass, &dmean);
                cpu.accumulate(None, &dv)?;
                add_step(&mut stats, &ratio, &take, eps, policy, kl, terms);
            }
            trainer.apply_cpu()?;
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
        if trainer.cpu().is_some() {
            let weight = self.config.rehearsal_weight as f32;
            return Ok(f64::from(
                trainer.flow_matching_step_cpu(batch, seed, weight)?,
            ));
        }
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
