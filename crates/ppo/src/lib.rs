//! Proximal policy optimisation as the BeyondMimic recipe runs it (rsl_rl's PPO, SPEC.md section 4),
//! over any batch of environments ([`VecEnv`]).
//!
//! One iteration collects `steps_per_env` steps from every environment with the current policy
//! (Gaussian actions from a seeded generator, observations normalised by running statistics that
//! the same batch updates), computes GAE advantages (time-outs bootstrapped with the value, as
//! rsl_rl does), then runs `epochs` passes of `minibatches` minibatches of the clipped surrogate,
//! the clipped value loss and the entropy bonus, with global gradient-norm clipping and a learning
//! rate that adapts to keep the KL divergence near its target.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{Device, Tensor};
use gentrack_policy::{ActorCritic, Noise, PolicyError};

pub use gentrack_optim::Adam;

pub type Result<T> = std::result::Result<T, PolicyError>;

/// PPO's settings. Defaults are SPEC.md section 4 (BeyondMimic's rsl_rl configuration).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PpoConfig {
    pub learning_rate: f64,
    /// KL target of the adaptive learning rate.
    pub desired_kl: f64,
    pub clip: f64,
    pub clip_value: bool,
    pub value_loss_coef: f64,
    pub entropy_coef: f64,
    pub gamma: f64,
    pub lambda: f64,
    pub epochs: usize,
    pub minibatches: usize,
    pub max_grad_norm: f64,
    pub steps_per_env: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            learning_rate: 1e-3,
            desired_kl: 0.01,
            clip: 0.2,
            clip_value: true,
            value_loss_coef: 1.0,
            entropy_coef: 0.005,
            gamma: 0.99,
            lambda: 0.95,
            epochs: 5,
            minibatches: 4,
            max_grad_norm: 1.0,
            steps_per_env: 24,
        }
    }
}

/// What one environment step reports for every environment of the batch.
#[derive(Debug, Clone, Default)]
pub struct StepResult {
    pub reward: Vec<f32>,
    /// The episode ended by a termination condition (no bootstrap).
    pub terminated: Vec<bool>,
    /// The episode ended by its time limit (bootstrapped with the value).
    pub truncated: Vec<bool>,
    /// Per-term rewards, summed over environments, for logging.
    pub terms: BTreeMap<String, f64>,
}

/// A batch of environments that reset themselves when an episode ends.
pub trait VecEnv {
    fn num_envs(&self) -> usize;
    fn actor_obs_dim(&self) -> usize;
    fn critic_obs_dim(&self) -> usize;
    fn action_dim(&self) -> usize;
    /// Raw (unnormalised) observations of every environment, row-major.
    fn observe(&mut self, actor: &mut Vec<f32>, critic: &mut Vec<f32>);
    /// Applies `actions` (row-major) and advances every environment by one step.
    fn step(&mut self, actions: &[f32]) -> StepResult;
    /// Seconds spent in the physics engine since the last call (0 for environments without one).
    fn take_physics_seconds(&mut self) -> f64 {
        0.0
    }
}

/// One collected batch.
#[derive(Debug, Clone)]
struct Rollout {
    actor_obs: Vec<f32>,
    critic_obs: Vec<f32>,
    actions: Vec<f32>,
    log_probs: Vec<f32>,
    values: Vec<f32>,
    means: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    log_std: Vec<f32>,
}

/// What an iteration measured.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct IterationStats {
    pub env_steps: usize,
    /// Mean reward per environment step.
    pub mean_step_reward: f64,
    /// Returns and lengths of the episodes that ended in this iteration.
    pub episodes: usize,
    pub mean_episode_return: Option<f64>,
    pub mean_episode_length: Option<f64>,
    /// Per-term rewards, mean per environment step.
    pub terms: BTreeMap<String, f64>,
    pub kl: f64,
    pub learning_rate: f64,
    pub entropy: f64,
    pub value_loss: f64,
    pub surrogate_loss: f64,
    pub mean_std: f64,
    /// Seconds spent collecting (simulation and inference) and updating.
    pub collect_s: f64,
    /// Of `collect_s`: in the environments (observing, stepping, rewards, resets) and, of that,
    /// in the physics engine alone (as the environment reports it).
    pub simulate_s: f64,
    pub physics_s: f64,
    pub update_s: f64,
}

/// The learner: policy, optimiser, noise, and each environment's running episode.
pub struct Ppo {
    pub policy: ActorCritic,
    pub config: PpoConfig,
    optimizer: Adam,
    pub learning_rate: f64,
    noise: Noise,
    episode_return: Vec<f64>,
    episode_length: Vec<usize>,
}

impl std::fmt::Debug for Ppo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ppo")
            .field("config", &self.config)
            .field("learning_rate", &self.learning_rate)
            .finish_non_exhaustive()
    }
}

fn optim_error(e: gentrack_optim::OptimError) -> PolicyError {
    match e {
        gentrack_optim::OptimError::Candle(e) => PolicyError::Candle(e),
        gentrack_optim::OptimError::State { label, reason } => PolicyError::Checkpoint {
            path: label,
            reason,
        },
    }
}

impl Ppo {
    pub fn new(policy: ActorCritic, config: PpoConfig, seed: u64) -> Result<Ppo> {
        let optimizer =
            Adam::new(policy.named_vars(), config.learning_rate).map_err(optim_error)?;
        Ok(Ppo {
            learning_rate: config.learning_rate,
            policy,
            config,
            optimizer,
            noise: Noise::new(seed),
            episode_return: Vec::new(),
            episode_length: Vec::new(),
        })
    }

    fn device(&self) -> Device {
        self.policy.device().clone()
    }

    /// Writes the optimiser's moments, its step count, the adapted learning rate and `tag` (what
    /// the caller pairs the file with, e.g. an iteration count) to `path`, atomically.
    pub fn save_optimizer(&self, path: &Path, tag: &str) -> Result<()> {
        let label = path.display().to_string();
        let tensors = self.optimizer.state();
        let metadata = HashMap::from([
            ("adam_steps".to_owned(), self.optimizer.steps().to_string()),
            ("learning_rate".to_owned(), self.learning_rate.to_string()),
            ("tag".to_owned(), tag.to_owned()),
        ]);
        let bytes =
            safetensors::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(metadata))
                .map_err(|e| PolicyError::Checkpoint {
                    path: label.clone(),
                    reason: e.to_string(),
                })?;
        gentrack_atomic::write_bytes(path, &bytes).map_err(|source| PolicyError::Io {
            path: label,
            source,
        })
    }

    /// Continues from [`Ppo::save_optimizer`]'s file if its tag is `tag`; returns whether it did.
    /// A file for another tag (an older save) is left unused: the caller starts fresh moments.
    pub fn resume_optimizer(&mut self, path: &Path, tag: &str) -> Result<bool> {
        let label = path.display().to_string();
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
            Err(source) => {
                return Err(PolicyError::Io {
                    path: label,
                    source,
                });
            }
        };
        let bad = |reason: String| PolicyError::Checkpoint {
            path: label.clone(),
            reason,
        };
        let (_, meta) =
            safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        if meta.get("tag").map(String::as_str) != Some(tag) {
            return Ok(false);
        }
        let field = |k: &str| {
            meta.get(k)
                .ok_or_else(|| bad(format!("metadata `{k}` missing")))
        };
        let steps: usize = field("adam_steps")?
            .parse()
            .map_err(|e| bad(format!("adam_steps: {e}")))?;
        let lr: f64 = field("learning_rate")?
            .parse()
            .map_err(|e| bad(format!("learning_rate: {e}")))?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, &self.device())?;
        self.optimizer
            .load_state(&tensors, steps, &label)
            .map_err(optim_error)?;
        self.learning_rate = lr;
        Ok(true)
    }

    /// Collects one batch and updates the policy on it.
    pub fn iterate(&mut self, env: &mut dyn VecEnv) -> Result<IterationStats> {
        let clock = std::time::Instant::now();
        let (rollout, mut stats) = self.collect(env)?;
        stats.collect_s = clock.elapsed().as_secs_f64();
        let clock = std::time::Instant::now();
        self.update(&rollout, &mut stats)?;
        stats.update_s = clock.elapsed().as_secs_f64();
        Ok(stats)
    }

    fn collect(&mut self, env: &mut dyn VecEnv) -> Result<(Rollout, IterationStats)> {
        let n = env.num_envs();
        let (da, dc, du) = (env.actor_obs_dim(), env.critic_obs_dim(), env.action_dim());
        let steps = self.config.steps_per_env;
        if self.episode_return.len() != n {
            self.episode_return = vec![0.0; n];
            self.episode_length = vec![0; n];
        }
        let device = self.device();
        let log_std: Vec<f32> = self.policy.log_std().to_vec1()?;
        let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
        let mut r = Rollout {
            actor_obs: Vec::with_capacity(steps * n * da),
            critic_obs: Vec::with_capacity(steps * n * dc),
            actions: Vec::with_capacity(steps * n * du),
            log_probs: Vec::with_capacity(steps * n),
            values: Vec::with_capacity(steps * n),
            means: Vec::with_capacity(steps * n * du),
            advantages: vec![0.0; steps * n],
            returns: vec![0.0; steps * n],
            log_std: log_std.clone(),
        };
        let mut rewards = Vec::with_capacity(steps * n);
        let mut dones = Vec::with_capacity(steps * n);
        let mut stats = IterationStats::default();
        let (mut finished_return, mut finished_length) = (0.0, 0usize);
        let (mut raw_a, mut raw_c) = (Vec::new(), Vec::new());
        let log_norm: f32 =
            log_std.iter().sum::<f32>() + du as f32 * gentrack_policy::HALF_LN_2PI as f32;
        let mut simulate = 0.0;
        env.take_physics_seconds();
        for _ in 0..steps {
            let clock = std::time::Instant::now();
            env.observe(&mut raw_a, &mut raw_c);
            simulate += clock.elapsed().as_secs_f64();
            self.policy.actor_norm.update(&raw_a);
            self.policy.critic_norm.update(&raw_c);
            let a_obs = self.policy.actor_norm.normalize(&raw_a);
            let c_obs = self.policy.critic_norm.normalize(&raw_c);
            let mean: Vec<f32> = self
                .policy
                .mean(&Tensor::from_slice(&a_obs, (n, da), &device)?)?
                .flatten_all()?
                .to_vec1()?;
            let value: Vec<f32> = self
                .policy
                .value(&Tensor::from_slice(&c_obs, (n, dc), &device)?)?
                .to_vec1()?;
            let mut actions = Vec::with_capacity(n * du);
            for e in 0..n {
                let mut lp = -log_norm;
                for k in 0..du {
                    let z = self.noise.normal() as f32;
                    actions.push(mean[e * du + k] + std[k] * z);
                    lp -= 0.5 * z * z;
                }
                r.log_probs.push(lp);
            }
            let clock = std::time::Instant::now();
            let out = env.step(&actions);
            simulate += clock.elapsed().as_secs_f64();
            for (e, value_e) in value.iter().enumerate() {
                let mut reward = out.reward[e];
                self.episode_return[e] += reward as f64;
                self.episode_length[e] += 1;
                if out.truncated[e] && !out.terminated[e] {
                    // rsl_rl's time-out bootstrap: the episode did not end, the clock did.
                    reward += self.config.gamma as f32 * value_e;
                }
                let done = out.terminated[e] || out.truncated[e];
                if done {
                    stats.episodes += 1;
                    finished_return += self.episode_return[e];
                    finished_length += self.episode_length[e];
                    self.episode_return[e] = 0.0;
                    self.episode_length[e] = 0;
                }
                rewards.push(reward);
                dones.push(done);
                stats.mean_step_reward += out.reward[e] as f64;
            }
            for (k, v) in out.terms {
                *stats.terms.entry(k).or_insert(0.0) += v;
            }
            r.actor_obs.extend_from_slice(&a_obs);
            r.critic_obs.extend_from_slice(&c_obs);
            r.actions.extend_from_slice(&actions);
            r.means.extend_from_slice(&mean);
            r.values.extend_from_slice(&value);
        }
        // Bootstrap from the observation after the last step.
        env.observe(&mut raw_a, &mut raw_c);
        let c_obs = self.policy.critic_norm.normalize(&raw_c);
        let last: Vec<f32> = self
            .policy
            .value(&Tensor::from_slice(&c_obs, (n, dc), &device)?)?
            .to_vec1()?;
        let (gamma, lambda) = (self.config.gamma as f32, self.config.lambda as f32);
        for (e, last_e) in last.iter().enumerate() {
            let mut gae = 0.0f32;
            for t in (0..steps).rev() {
                let i = t * n + e;
                let next_value = if t + 1 < steps {
                    r.values[i + n]
                } else {
                    *last_e
                };
                let not_done = if dones[i] { 0.0 } else { 1.0 };
                let delta = rewards[i] + gamma * next_value * not_done - r.values[i];
                gae = delta + gamma * lambda * not_done * gae;
                r.advantages[i] = gae;
                r.returns[i] = gae + r.values[i];
            }
        }
        // Advantages normalised over the whole batch, as rsl_rl does.
        let m = r.advantages.iter().sum::<f32>() / r.advantages.len() as f32;
        let s = (r.advantages.iter().map(|a| (a - m).powi(2)).sum::<f32>()
            / r.advantages.len() as f32)
            .sqrt();
        r.advantages
            .iter_mut()
            .for_each(|a| *a = (*a - m) / (s + 1e-8));

        let total = (steps * n) as f64;
        stats.simulate_s = simulate;
        stats.physics_s = env.take_physics_seconds();
        stats.env_steps = steps * n;
        stats.mean_step_reward /= total;
        stats.terms.values_mut().for_each(|v| *v /= total);
        if stats.episodes > 0 {
            stats.mean_episode_return = Some(finished_return / stats.episodes as f64);
            stats.mean_episode_length = Some(finished_length as f64 / stats.episodes as f64);
        }
        Ok((r, stats))
    }

    fn update(&mut self, r: &Rollout, stats: &mut IterationStats) -> Result<()> {
        let device = self.device();
        let batch = r.values.len();
        let (da, dc) = (self.policy.config.actor_obs, self.policy.config.critic_obs);
        let du = self.policy.config.actions;
        let mb = (batch / self.config.minibatches.max(1)).max(1);
        let old_std: Vec<f32> = r.log_std.iter().map(|l| l.exp()).collect();
        let mut order: Vec<usize> = (0..batch).collect();
        let (mut kl_sum, mut value_sum, mut surr_sum, mut count) = (0.0, 0.0, 0.0, 0usize);
        for _ in 0..self.config.epochs {
            // A fresh shuffle each epoch (Fisher-Yates on the seeded generator).
            for i in (1..batch).rev() {
                let j = (self.noise.unit() * (i + 1) as f64) as usize;
                order.swap(i, j.min(i));
            }
            for chunk in order.chunks(mb) {
                let pick = |src: &[f32], w: usize| -> Vec<f32> {
                    chunk
                        .iter()
                        .flat_map(|&i| src[i * w..(i + 1) * w].iter().copied())
                        .collect()
                };
                let b = chunk.len();
                let t = |v: Vec<f32>, w: usize| Tensor::from_vec(v, (b, w), &device);
                let t1 = |v: Vec<f32>| Tensor::from_vec(v, b, &device);
                let obs = t(pick(&r.actor_obs, da), da)?;
                let cobs = t(pick(&r.critic_obs, dc), dc)?;
                let actions = t(pick(&r.actions, du), du)?;
                let old_lp = t1(pick(&r.log_probs, 1))?;
                let adv = t1(pick(&r.advantages, 1))?;
                let ret = t1(pick(&r.returns, 1))?;
                let old_v = t1(pick(&r.values, 1))?;
                let old_mean = pick(&r.means, du);

                let mean = self.policy.mean(&obs)?;
                let lp = self.policy.log_prob(&mean, &actions)?;
                let ratio = lp.sub(&old_lp)?.exp()?;
                let clip = self.config.clip;
                let s1 = ratio.mul(&adv)?;
                let s2 = ratio.clamp(1.0 - clip, 1.0 + clip)?.mul(&adv)?;
                let surrogate = s1.minimum(&s2)?.mean_all()?.neg()?;
                let v = self.policy.value(&cobs)?;
                let value_loss = if self.config.clip_value {
                    let vc = old_v.add(&v.sub(&old_v)?.clamp(-clip, clip)?)?;
                    v.sub(&ret)?
                        .sqr()?
                        .maximum(&vc.sub(&ret)?.sqr()?)?
                        .mean_all()?
                } else {
                    v.sub(&ret)?.sqr()?.mean_all()?
                };
                let entropy = self.policy.entropy()?;
                let loss = surrogate
                    .add(&value_loss.affine(self.config.value_loss_coef, 0.0)?)?
                    .sub(&entropy.affine(self.config.entropy_coef, 0.0)?)?;

                // KL between the old and the new Gaussian, for the adaptive learning rate.
                let new_mean: Vec<f32> = mean.flatten_all()?.to_vec1()?;
                let new_log_std: Vec<f32> = self.policy.log_std().to_vec1()?;
                let mut kl = 0.0f64;
                for row in 0..b {
                    for k in 0..du {
                        let (so, sn) = (old_std[k] as f64, (new_log_std[k] as f64).exp());
                        let dm = (old_mean[row * du + k] - new_mean[row * du + k]) as f64;
                        kl += (sn / so).ln() + (so * so + dm * dm) / (2.0 * sn * sn) - 0.5;
                    }
                }
                let kl = kl / b as f64;
                if kl > 2.0 * self.config.desired_kl {
                    self.learning_rate = (self.learning_rate / 1.5).max(1e-5);
                } else if kl < 0.5 * self.config.desired_kl && kl > 0.0 {
                    self.learning_rate = (self.learning_rate * 1.5).min(1e-2);
                }
                self.optimizer.learning_rate = self.learning_rate;

                let mut grads = loss.backward()?;
                let vars = self.policy.vars();
                let mut norm2 = 0.0f64;
                for var in &vars {
                    if let Some(g) = grads.get(var.as_tensor()) {
                        norm2 += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
                    }
                }
                let norm = norm2.sqrt();
                if norm > self.config.max_grad_norm {
                    let scale = self.config.max_grad_norm / (norm + 1e-6);
                    for var in &vars {
                        if let Some(g) = grads.remove(var.as_tensor()) {
                            grads.insert(var.as_tensor(), g.affine(scale, 0.0)?);
                        }
                    }
                }
                self.optimizer.step(&grads).map_err(optim_error)?;

                kl_sum += kl;
                value_sum += value_loss.to_scalar::<f32>()? as f64;
                surr_sum += surrogate.to_scalar::<f32>()? as f64;
                stats.entropy = entropy.to_scalar::<f32>()? as f64;
                count += 1;
            }
        }
        let c = count.max(1) as f64;
        stats.kl = kl_sum / c;
        stats.value_loss = value_sum / c;
        stats.surrogate_loss = surr_sum / c;
        stats.learning_rate = self.learning_rate;
        let std = self.policy.std()?;
        stats.mean_std = std.iter().map(|s| *s as f64).sum::<f64>() / std.len() as f64;
        Ok(())
    }
}

#[cfg(test)]
mod tests;
