//! Proximal policy optimisation as the BeyondMimic recipe runs it (rsl_rl's PPO, SPEC.md section 4),
//! over any batch of environments ([`VecEnv`]).
//!
//! One iteration ([`Ppo::iterate`]) collects `steps_per_env` steps from every environment with the
//! current policy (Gaussian actions from a seeded generator, observations normalised by running
//! statistics that the same batch updates), computes GAE advantages (time-outs bootstrapped with
//! the value, as rsl_rl does), then runs `epochs` passes of `minibatches` minibatches of the
//! clipped surrogate, the clipped value loss and the entropy bonus, with global gradient-norm
//! clipping and a learning rate that adapts to keep the KL divergence near its target.
//!
//! The iteration is two halves that a distributed actor/learner set can run apart:
//! [`Ppo::collect_segment`] (an actor, with a frozen snapshot of the learner's policy and
//! normalisers, keeping the raw observations) yields a [`Segment`]; the learner folds each
//! segment's raw observations into its normalisers ([`Ppo::update_normalizers`]) and updates on
//! several segments at once ([`Ppo::update_on`]), which may come from a policy one version older:
//! each row's KL is taken against the standard deviation of the policy that collected it, and
//! advantages are normalised over the merged batch. `iterate` is exactly
//! `collect_segment(env, false, false)` followed by `update_on` that one segment: same random
//! draws, same floats.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{Device, Tensor};

pub use gentrack_policy::Backend;
use gentrack_policy::{ActorCritic, Noise, PolicyError};

pub use gentrack_optim::Adam;

mod cpu;

pub use cpu::{dense_of, mlp_of};

pub type Result<T> = std::result::Result<T, PolicyError>;

/// PPO's settings. Defaults are SPEC.md section 4 (BeyondMimic's rsl_rl configuration).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PpoConfig {
    /// The adaptive learning rate's starting value.
    pub learning_rate: f64,
    /// The bounds the adaptive rate stays within (rsl_rl's 1e-5 and 1e-2).
    pub learning_rate_bounds: (f64, f64),
    /// The log-std's Adam rate as a multiple of the adapted rate (rsl_rl: 1, one rate for all).
    pub log_std_rate_scale: f64,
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
            learning_rate_bounds: (1e-5, 1e-2),
            log_std_rate_scale: 1.0,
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

/// The initial action std the SPEC's rates are set for (SPEC.md section 4).
pub const SPEC_INIT_STD: f64 = 1.0;

impl PpoConfig {
    /// These rates refitted to a policy starting at action std `init_std` instead of
    /// [`SPEC_INIT_STD`]. A step `d` of the means costs a KL of `d^2 / (2 sigma^2)` per action,
    /// so the rate (and the bounds the adaptive rule keeps it in) scale with `sigma`: a step then
    /// costs the KL it costs at the SPEC's std, and the schedule can go as low as the target
    /// needs. The log-std's KL (`~ (d log sigma)^2`) does not depend on `sigma`: its rate
    /// keeps the SPEC's (scale `1 / sigma`), instead of shrinking with the means' until the std
    /// cannot move (T_0: std 0.300 -> 0.297 in 733 iterations, at a rate of 1e-5).
    pub fn fitted_to_std(self, init_std: f64) -> PpoConfig {
        let k = init_std / SPEC_INIT_STD;
        PpoConfig {
            learning_rate: self.learning_rate * k,
            learning_rate_bounds: (
                self.learning_rate_bounds.0 * k,
                self.learning_rate_bounds.1 * k,
            ),
            log_std_rate_scale: self.log_std_rate_scale / k,
            ..self
        }
    }
}

/// The CPU recipe's passes over each batch and minibatches per pass: measured, not SPEC.md's (see
/// [`Recipe::Cpu`]).
pub const CPU_RECIPE_EPOCHS: usize = 3;
pub const CPU_RECIPE_MINIBATCHES: usize = 2;

/// A named PPO recipe.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Recipe {
    /// SPEC.md section 4: 5 epochs of 4 minibatches.
    #[default]
    Spec,
    /// 3 epochs of 2 minibatches: 2.4x fewer update FLOPs in larger products. On the base pool
    /// at equal CPU time it learned at least as fast as SPEC's (README, "Recipes at equal CPU
    /// time"), so a CPU-bound run spends its time better with it.
    Cpu,
}

impl Recipe {
    /// The name configs and flags give it (its serde name).
    pub fn name(self) -> &'static str {
        match self {
            Recipe::Spec => "spec",
            Recipe::Cpu => "cpu",
        }
    }

    pub fn config(self) -> PpoConfig {
        match self {
            Recipe::Spec => PpoConfig::default(),
            Recipe::Cpu => PpoConfig {
                epochs: CPU_RECIPE_EPOCHS,
                minibatches: CPU_RECIPE_MINIBATCHES,
                ..PpoConfig::default()
            },
        }
    }
}

impl std::str::FromStr for Recipe {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Recipe, String> {
        [Recipe::Spec, Recipe::Cpu]
            .into_iter()
            .find(|r| r.name() == s)
            .ok_or_else(|| format!("`{s}`: spec or cpu"))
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

/// One collected rollout segment: `steps` steps of `robots` environments, as the policy that
/// collected it saw them.
///
/// It is the unit a distributed actor hands its learner, so it carries everything the update
/// needs without the collecting policy: observations already normalised by the collector's
/// statistics (the ratio and the KL compare against what the collector computed from exactly these
/// inputs), the collector's `log_std` (the learner's may have moved on by a version), and raw GAE
/// advantages (they are normalised over the learner's merged batch, not per actor, as rsl_rl
/// normalises over its whole batch). Per-row arrays are row-major with rows ordered
/// `t * robots + e`.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Environments (one robot each) stepped side by side.
    pub robots: usize,
    /// Steps collected from every environment.
    pub steps: usize,
    /// Observations normalised as the collecting policy saw them, `actor_obs` wide per row.
    pub actor_obs: Vec<f32>,
    /// Critic observations normalised as the collecting policy saw them.
    pub critic_obs: Vec<f32>,
    /// Unnormalised actor observations, for [`Ppo::update_normalizers`]; empty unless collected
    /// with `keep_raw` (the single-process path has already folded them in and needs no copy).
    pub raw_actor_obs: Vec<f32>,
    /// Unnormalised critic observations; empty unless collected with `keep_raw`.
    pub raw_critic_obs: Vec<f32>,
    /// Sampled actions, `actions` wide per row.
    pub actions: Vec<f32>,
    /// The collecting policy's action means.
    pub means: Vec<f32>,
    /// Log-densities of the actions under the collecting policy.
    pub log_probs: Vec<f32>,
    /// The collecting critic's values.
    pub values: Vec<f32>,
    /// Raw GAE advantages (not normalised: that is over the merged batch, in [`Ppo::update_on`]).
    pub advantages: Vec<f32>,
    /// Value targets: raw advantage plus value.
    pub returns: Vec<f32>,
    /// The collecting policy's log standard deviation, one per action dimension.
    pub log_std: Vec<f32>,
    /// What the collection measured (steps, episodes, rewards, seconds); the update's fields are
    /// zero.
    pub stats: PpoIteration,
}

/// The noise seed of a run resumed after `iterations` iterations: a fresh stream for the new
/// stretch, still reproducible from the run's seed.
pub fn resumed_seed(seed: u64, iterations: u64) -> u64 {
    seed.wrapping_add(iterations * 0x9E37)
}

/// What an iteration measured: the run records' type, which every iteration fills.
pub use gentrack_records::PpoIteration;

/// The update path and its optimiser: the CPU path's own networks and Adam, or candle's Adam over
/// the policy's variables.
enum Learner {
    Cpu(Box<cpu::CpuLearner>),
    Candle(Adam),
}

/// The learner: policy, optimiser, noise, and each environment's running episode.
pub struct Ppo {
    pub policy: ActorCritic,
    pub config: PpoConfig,
    /// Whether updates move the actor (its layers, log-std and observation normaliser). Off, an
    /// update trains the critic alone at the configured learning rate (the KL is zero, so it does
    /// not adapt) and the actor stays bit-identical: the warm-up of a fresh critic under a
    /// trained actor, whose first updates would otherwise follow a random value function.
    pub train_actor: bool,
    /// Where updates run, with their optimiser state.
    learner: Learner,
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
    /// PPO on the path [`Backend::for_device`] picks for the policy's device.
    pub fn new(policy: ActorCritic, config: PpoConfig, seed: u64) -> Result<Ppo> {
        Ppo::with_backend(policy, config, seed, None)
    }

    /// PPO on `backend` (the CPU path needs a policy on the CPU), or where `None` on the path
    /// [`Backend::for_device`] picks.
    pub fn with_backend(
        policy: ActorCritic,
        config: PpoConfig,
        seed: u64,
        backend: Option<Backend>,
    ) -> Result<Ppo> {
        let backend = backend.unwrap_or_else(|| Backend::for_device(policy.device()));
        let learner = match backend {
            Backend::Cpu if policy.device().is_cpu() => {
                Learner::Cpu(Box::new(cpu::CpuLearner::new(&policy)?))
            }
            Backend::Cpu => {
                return Err(refused(
                    "Ppo::with_backend",
                    "the CPU path needs a policy on the CPU".to_owned(),
                ));
            }
            Backend::Candle => Learner::Candle(
                Adam::new(policy.named_vars(), config.learning_rate).map_err(optim_error)?,
            ),
        };
        Ok(Ppo {
            learning_rate: config.learning_rate,
            policy,
            config,
            train_actor: true,
            learner,
            noise: Noise::new(seed),
            episode_return: Vec::new(),
            episode_length: Vec::new(),
        })
    }

    fn device(&self) -> Device {
        self.policy.device().clone()
    }

    pub fn backend(&self) -> Backend {
        match self.learner {
            Learner::Cpu(_) => Backend::Cpu,
            Learner::Candle(_) => Backend::Candle,
        }
    }

    /// Adam's step count, on either path.
    pub fn optimizer_steps(&self) -> usize {
        match &self.learner {
            Learner::Cpu(cpu) => cpu.steps,
            Learner::Candle(adam) => adam.steps(),
        }
    }

    /// Adam's moments as candle's `Adam::state` names and shapes them, on either path.
    pub fn optimizer_state(&self) -> Result<Vec<(String, Tensor)>> {
        match &self.learner {
            Learner::Cpu(cpu) => cpu.state(&self.policy),
            Learner::Candle(adam) => Ok(adam.state()),
        }
    }

    /// Replaces the policy's weights and normalisers by `policy`'s (an actor loading a newer
    /// version), keeping the episodes' bookkeeping and, while the networks' shapes stay, Adam's
    /// moments (fresh ones for other networks).
    pub fn set_policy(&mut self, policy: ActorCritic) -> Result<()> {
        match &mut self.learner {
            Learner::Cpu(cpu) => cpu.load_weights(&policy)?,
            Learner::Candle(adam) => {
                // candle's Adam holds the old policy's variables: a new one over the new
                // variables, with the old moments where they fit.
                let moments: HashMap<String, Tensor> = adam.state().into_iter().collect();
                let fresh = || Adam::new(policy.named_vars(), self.learning_rate);
                let mut next = fresh().map_err(optim_error)?;
                if next
                    .load_state(&moments, adam.steps(), "Ppo::set_policy")
                    .is_err()
                {
                    next = fresh().map_err(optim_error)?;
                }
                *adam = next;
            }
        }
        self.policy = policy;
        Ok(())
    }

    /// Writes the optimiser's moments, its step count, the adapted learning rate and `tag` (what
    /// the caller pairs the file with, e.g. an iteration count) to `path`, atomically.
    pub fn save_optimizer(&self, path: &Path, tag: &str) -> Result<()> {
        let label = path.display().to_string();
        let (tensors, steps) = (self.optimizer_state()?, self.optimizer_steps());
        let metadata = HashMap::from([
            ("adam_steps".to_owned(), steps.to_string()),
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

    /// Resumes a run's optimisation: the optimiser state saved under `tag`
    /// ([`Ppo::resume_optimizer`]), else the adapted learning rate of the run's last recorded
    /// iteration (`last`), so a stale or missing state costs the moments, not the schedule.
    /// Returns whether the state was resumed.
    pub fn resume(&mut self, path: &Path, tag: &str, last: Option<&PpoIteration>) -> Result<bool> {
        let resumed = self.resume_optimizer(path, tag)?;
        if !resumed && let Some(last) = last {
            self.learning_rate = last.learning_rate;
        }
        Ok(resumed)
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
        match &mut self.learner {
            Learner::Cpu(cpu) => cpu.load_state(&tensors, steps, &label)?,
            Learner::Candle(adam) => adam
                .load_state(&tensors, steps, &label)
                .map_err(optim_error)?,
        }
        self.learning_rate = lr;
        Ok(true)
    }

    /// Collects one batch and updates the policy on it: [`Ppo::collect_segment`] with the running
    /// normalisers following the batch, then [`Ppo::update_on`] that one segment. The two halves
    /// draw from the generator in the same order and compute the same floats as one fused pass
    /// would, so splitting them (for actors and a learner) changes nothing here.
    pub fn iterate(&mut self, env: &mut dyn VecEnv) -> Result<PpoIteration> {
        let segment = self.collect_segment(env, false, false)?;
        self.update_on(std::slice::from_ref(&segment))
    }

    /// Collects `steps_per_env` steps from every environment of `env` with the current policy.
    ///
    /// With `frozen_normalizers` the running observation statistics are left as they are: an
    /// actor's policy is a snapshot of the learner's, and the learner folds the actor's raw
    /// observations in itself ([`Ppo::update_normalizers`]) so that every actor's statistics stay
    /// the learner's rather than drifting apart. Without it they are updated before each step is
    /// normalised, as the single-process path (rsl_rl) does. With `keep_raw` the unnormalised
    /// observations are stored in the segment for that learner-side update.
    pub fn collect_segment(
        &mut self,
        env: &mut dyn VecEnv,
        frozen_normalizers: bool,
        keep_raw: bool,
    ) -> Result<Segment> {
        let clock = std::time::Instant::now();
        let n = env.num_envs();
        let (da, dc, du) = (env.actor_obs_dim(), env.critic_obs_dim(), env.action_dim());
        let net = &self.policy.config;
        if (da, dc, du) != (net.actor_obs, net.critic_obs, net.actions) {
            return Err(refused(
                "Ppo::collect_segment",
                format!(
                    "the environment's widths (actor {da}, critic {dc}, actions {du}) are not the \
                     policy's (actor {}, critic {}, actions {})",
                    net.actor_obs, net.critic_obs, net.actions
                ),
            ));
        }
        let steps = self.config.steps_per_env;
        if self.episode_return.len() != n {
            self.episode_return = vec![0.0; n];
            self.episode_length = vec![0; n];
        }
        let device = self.device();
        let log_std: Vec<f32> = self.policy.log_std().to_vec1()?;
        let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
        let raw_rows = if keep_raw { steps * n } else { 0 };
        let mut r = Segment {
            robots: n,
            steps,
            actor_obs: Vec::with_capacity(steps * n * da),
            critic_obs: Vec::with_capacity(steps * n * dc),
            raw_actor_obs: Vec::with_capacity(raw_rows * da),
            raw_critic_obs: Vec::with_capacity(raw_rows * dc),
            actions: Vec::with_capacity(steps * n * du),
            means: Vec::with_capacity(steps * n * du),
            log_probs: Vec::with_capacity(steps * n),
            values: Vec::with_capacity(steps * n),
            advantages: vec![0.0; steps * n],
            returns: vec![0.0; steps * n],
            log_std: log_std.clone(),
            stats: PpoIteration::default(),
        };
        let mut rewards = Vec::with_capacity(steps * n);
        let mut dones = Vec::with_capacity(steps * n);
        let mut stats = PpoIteration::default();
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
            if !frozen_normalizers {
                if self.train_actor {
                    self.policy.actor_norm.update(&raw_a);
                }
                self.policy.critic_norm.update(&raw_c);
            }
            if keep_raw {
                r.raw_actor_obs.extend_from_slice(&raw_a);
                r.raw_critic_obs.extend_from_slice(&raw_c);
            }
            let a_obs = self.policy.actor_norm.normalize(&raw_a);
            let c_obs = self.policy.critic_norm.normalize(&raw_c);
            let (mean, value) = match &mut self.learner {
                Learner::Cpu(cpu) => cpu.infer(&a_obs, &c_obs),
                Learner::Candle(_) => (
                    self.policy
                        .mean(&Tensor::from_slice(&a_obs, (n, da), &device)?)?
                        .flatten_all()?
                        .to_vec1()?,
                    self.policy
                        .value(&Tensor::from_slice(&c_obs, (n, dc), &device)?)?
                        .to_vec1()?,
                ),
            };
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
        let last: Vec<f32> = match &mut self.learner {
            Learner::Cpu(cpu) => cpu.values(&c_obs),
            Learner::Candle(_) => self
                .policy
                .value(&Tensor::from_slice(&c_obs, (n, dc), &device)?)?
                .to_vec1()?,
        };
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
        stats.collect_s = clock.elapsed().as_secs_f64();
        r.stats = stats;
        Ok(r)
    }

    /// Folds a segment's raw observations into the running normalisers, one step (all of its
    /// environments) at a time in the segment's time order: the very updates the single-process
    /// path makes while collecting, so a learner that feeds every actor's segment here keeps the
    /// statistics it would have had collecting those observations itself. The segment must have
    /// been collected with `keep_raw`.
    pub fn update_normalizers(&mut self, segment: &Segment) -> Result<()> {
        const WHO: &str = "Ppo::update_normalizers";
        let rows = segment.robots * segment.steps;
        let (da, dc) = (self.policy.config.actor_obs, self.policy.config.critic_obs);
        if rows > 0 && segment.raw_actor_obs.is_empty() && segment.raw_critic_obs.is_empty() {
            return Err(refused(
                WHO,
                "the segment has no raw observations: collect it with `keep_raw`".to_owned(),
            ));
        }
        check_len(WHO, "raw_actor_obs", segment.raw_actor_obs.len(), rows, da)?;
        check_len(
            WHO,
            "raw_critic_obs",
            segment.raw_critic_obs.len(),
            rows,
            dc,
        )?;
        let (wa, wc) = (segment.robots * da, segment.robots * dc);
        for t in 0..segment.steps {
            if self.train_actor {
                self.policy
                    .actor_norm
                    .update(&segment.raw_actor_obs[t * wa..(t + 1) * wa]);
            }
            self.policy
                .critic_norm
                .update(&segment.raw_critic_obs[t * wc..(t + 1) * wc]);
        }
        Ok(())
    }

    /// Runs the PPO update on `segments` merged into one batch (concatenated in the given order)
    /// and returns the update's numbers with the merged collection's.
    ///
    /// Advantages are normalised over the merged batch, as rsl_rl normalises over its whole batch.
    /// The segments may come from different policy versions (an actor a version behind), so the KL
    /// that adapts the learning rate compares each row against the `log_std` of the policy that
    /// collected it. The collection numbers are merged: steps and episodes summed, episode means
    /// weighted by episodes, per-step means by steps, seconds summed (actor-seconds, not wall
    /// time). Refuses an empty slice and segments whose widths are not the policy's.
    pub fn update_on(&mut self, segments: &[Segment]) -> Result<PpoIteration> {
        let clock = std::time::Instant::now();
        const WHO: &str = "Ppo::update_on";
        if segments.is_empty() {
            return Err(refused(WHO, "no segments to update on".to_owned()));
        }
        let net = &self.policy.config;
        let (da, dc, du) = (net.actor_obs, net.critic_obs, net.actions);
        for (i, s) in segments.iter().enumerate() {
            let who = format!("{WHO}: segment {i}");
            let rows = s.robots * s.steps;
            check_len(&who, "actor_obs", s.actor_obs.len(), rows, da)?;
            check_len(&who, "critic_obs", s.critic_obs.len(), rows, dc)?;
            if !s.raw_actor_obs.is_empty() || !s.raw_critic_obs.is_empty() {
                check_len(&who, "raw_actor_obs", s.raw_actor_obs.len(), rows, da)?;
                check_len(&who, "raw_critic_obs", s.raw_critic_obs.len(), rows, dc)?;
            }
            check_len(&who, "actions", s.actions.len(), rows, du)?;
            check_len(&who, "means", s.means.len(), rows, du)?;
            check_len(&who, "log_std", s.log_std.len(), 1, du)?;
            for (name, v) in [
                ("log_probs", &s.log_probs),
                ("values", &s.values),
                ("advantages", &s.advantages),
                ("returns", &s.returns),
            ] {
                check_len(&who, name, v.len(), rows, 1)?;
            }
        }
        let mut stats = merge_stats(segments);
        self.update(segments, &mut stats)?;
        stats.update_s = clock.elapsed().as_secs_f64();
        Ok(stats)
    }

    /// The PPO update proper on the (validated) segments as one batch.
    fn update(&mut self, segments: &[Segment], stats: &mut PpoIteration) -> Result<()> {
        // Row `i` of the merged batch is row `rows[i].1` of segment `rows[i].0`: the segments are
        // concatenated by index rather than copied.
        let rows: Vec<(usize, usize)> = segments
            .iter()
            .enumerate()
            .flat_map(|(s, seg)| (0..seg.values.len()).map(move |j| (s, j)))
            .collect();
        let batch = rows.len();
        // Advantages normalised over the whole merged batch, as rsl_rl does.
        let mut advantages: Vec<f32> = segments
            .iter()
            .flat_map(|s| s.advantages.iter().copied())
            .collect();
        let m = advantages.iter().sum::<f32>() / advantages.len() as f32;
        let s = (advantages.iter().map(|a| (a - m).powi(2)).sum::<f32>() / advantages.len() as f32)
            .sqrt();
        advantages
            .iter_mut()
            .for_each(|a| *a = (*a - m) / (s + 1e-8));
        let mut split: Vec<&[f32]> = Vec::with_capacity(segments.len());
        let mut rest = advantages.as_slice();
        for seg in segments {
            let (head, tail) = rest.split_at(seg.values.len());
            split.push(head);
            rest = tail;
        }
        let field = |f: fn(&Segment) -> &Vec<f32>| -> Vec<&[f32]> {
            segments.iter().map(|s| f(s).as_slice()).collect()
        };
        let actor_obs = field(|s| &s.actor_obs);
        let critic_obs = field(|s| &s.critic_obs);
        let actions_src = field(|s| &s.actions);
        let log_probs = field(|s| &s.log_probs);
        let returns = field(|s| &s.returns);
        let values = field(|s| &s.values);
        let means = field(|s| &s.means);
        // Each segment's collecting standard deviations, the old Gaussian of its rows' KL.
        let old_stds: Vec<Vec<f32>> = segments
            .iter()
            .map(|s| s.log_std.iter().map(|l| l.exp()).collect())
            .collect();
        let old_std_src: Vec<&[f32]> = old_stds.iter().map(Vec::as_slice).collect();

        let (da, dc) = (self.policy.config.actor_obs, self.policy.config.critic_obs);
        let du = self.policy.config.actions;
        let mb = (batch / self.config.minibatches.max(1)).max(1);
        let mut order: Vec<usize> = (0..batch).collect();
        let (mut kl_sum, mut value_sum, mut surr_sum, mut count) = (0.0, 0.0, 0.0, 0usize);
        for _ in 0..self.config.epochs {
            // A fresh shuffle each epoch (Fisher-Yates on the seeded generator).
            for i in (1..batch).rev() {
                let j = (self.noise.unit() * (i + 1) as f64) as usize;
                order.swap(i, j.min(i));
            }
            for chunk in order.chunks(mb) {
                let pick = |src: &[&[f32]], w: usize| -> Vec<f32> {
                    chunk
                        .iter()
                        .flat_map(|&i| {
                            let (s, j) = rows[i];
                            src[s][j * w..(j + 1) * w].iter().copied()
                        })
                        .collect()
                };
                let obs = (pick(&actor_obs, da), pick(&critic_obs, dc));
                let actions = pick(&actions_src, du);
                let old_lp = pick(&log_probs, 1);
                let adv = pick(&split, 1);
                let ret = pick(&returns, 1);
                let old_v = pick(&values, 1);
                let old_mean = pick(&means, du);
                // The old standard deviations expanded per row: rows of one minibatch may come
                // from different policy versions.
                let old_std: Vec<f32> = chunk
                    .iter()
                    .flat_map(|&i| old_std_src[rows[i].0].iter().copied())
                    .collect();
                let minibatch = cpu::Minibatch {
                    actions: &actions,
                    old_log_probs: &old_lp,
                    advantages: &adv,
                    returns: &ret,
                    old_values: &old_v,
                };
                // The forward pass of the actor, then the KL between the old and the new
                // Gaussian for the adaptive learning rate, then the gradient step at that rate.
                let step = match &mut self.learner {
                    Learner::Cpu(cpu) => {
                        let new_mean = cpu.means(&obs.0);
                        let kl = mean_kl(&old_mean, &old_std, &new_mean, cpu.log_std(), du);
                        let lr = adapt(&mut self.learning_rate, kl, &self.config, self.train_actor);
                        let s = cpu.step(
                            &minibatch,
                            (&obs.0, &obs.1),
                            &new_mean,
                            &self.config,
                            lr,
                            self.train_actor,
                        )?;
                        (kl, s)
                    }
                    Learner::Candle(adam) => {
                        let obs = (obs.0.as_slice(), obs.1.as_slice());
                        let old = (old_mean.as_slice(), old_std.as_slice());
                        let rate = (&mut self.learning_rate, self.train_actor);
                        candle_step(&self.policy, adam, &self.config, rate, &minibatch, obs, old)?
                    }
                };
                kl_sum += step.0;
                value_sum += step.1.value_loss;
                surr_sum += step.1.surrogate;
                stats.entropy = step.1.entropy;
                count += 1;
            }
        }
        if let Learner::Cpu(cpu) = &self.learner {
            cpu.store_weights(&mut self.policy)?;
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

/// One minibatch's update through candle's autograd (the path for CUDA, and the reference the
/// CPU path is held to): the forward pass, the KL for the adaptive `rate` (held while the actor
/// does not train), the loss, its gradient clipped to the global norm, an Adam step.
fn candle_step(
    policy: &ActorCritic,
    adam: &mut Adam,
    config: &PpoConfig,
    (rate, train_actor): (&mut f64, bool),
    mb: &cpu::Minibatch,
    (obs, cobs): (&[f32], &[f32]),
    (old_mean, old_std): (&[f32], &[f32]),
) -> Result<(f64, cpu::StepStats)> {
    let net = &policy.config;
    let device = policy.device();
    let (b, da, dc, du) = (mb.rows(), net.actor_obs, net.critic_obs, net.actions);
    let t = |v: &[f32], w: usize| Tensor::from_slice(v, (b, w), device);
    let t1 = |v: &[f32]| Tensor::from_slice(v, b, device);
    let obs = t(obs, da)?;
    let cobs = t(cobs, dc)?;
    let actions = t(mb.actions, du)?;
    let old_lp = t1(mb.old_log_probs)?;
    let adv = t1(mb.advantages)?;
    let ret = t1(mb.returns)?;
    let old_v = t1(mb.old_values)?;

    let mean = policy.mean(&obs)?;
    let new_mean: Vec<f32> = mean.flatten_all()?.to_vec1()?;
    let new_log_std: Vec<f32> = policy.log_std().to_vec1()?;
    let kl = mean_kl(old_mean, old_std, &new_mean, &new_log_std, du);
    adam.learning_rate = adapt(rate, kl, config, train_actor);
    adam.set_rate_scale("log_std", config.log_std_rate_scale);

    let lp = policy.log_prob(&mean, &actions)?;
    let ratio = lp.sub(&old_lp)?.exp()?;
    let clip = config.clip;
    let s1 = ratio.mul(&adv)?;
    let s2 = ratio.clamp(1.0 - clip, 1.0 + clip)?.mul(&adv)?;
    let surrogate = s1.minimum(&s2)?.mean_all()?.neg()?;
    let v = policy.value(&cobs)?;
    let value_loss = if config.clip_value {
        let vc = old_v.add(&v.sub(&old_v)?.clamp(-clip, clip)?)?;
        v.sub(&ret)?
            .sqr()?
            .maximum(&vc.sub(&ret)?.sqr()?)?
            .mean_all()?
    } else {
        v.sub(&ret)?.sqr()?.mean_all()?
    };
    let entropy = policy.entropy()?;
    let value_term = value_loss.affine(config.value_loss_coef, 0.0)?;
    let loss = if train_actor {
        surrogate
            .add(&value_term)?
            .sub(&entropy.affine(config.entropy_coef, 0.0)?)?
    } else {
        value_term
    };
    let mut grads = loss.backward()?;
    if !train_actor {
        for var in policy.actor_vars() {
            grads.remove(var.as_tensor());
        }
    }
    let vars = policy.vars();
    let mut norm2 = 0.0f64;
    for var in &vars {
        if let Some(g) = grads.get(var.as_tensor()) {
            norm2 += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
        }
    }
    let norm = norm2.sqrt();
    if norm > config.max_grad_norm {
        let scale = config.max_grad_norm / (norm + 1e-6);
        for var in &vars {
            if let Some(g) = grads.remove(var.as_tensor()) {
                grads.insert(var.as_tensor(), g.affine(scale, 0.0)?);
            }
        }
    }
    adam.step(&grads).map_err(optim_error)?;
    Ok((
        kl,
        cpu::StepStats {
            value_loss: value_loss.to_scalar::<f32>()? as f64,
            surrogate: surrogate.to_scalar::<f32>()? as f64,
            entropy: entropy.to_scalar::<f32>()? as f64,
        },
    ))
}

/// The mean over rows of KL(old || new) between diagonal Gaussians: each row's old means and
/// standard deviations (its collecting policy's) against the new means and log-std.
fn mean_kl(
    old_mean: &[f32],
    old_std: &[f32],
    new_mean: &[f32],
    new_log_std: &[f32],
    du: usize,
) -> f64 {
    let rows = old_mean.len() / du.max(1);
    let mut kl = 0.0f64;
    for row in 0..rows {
        for k in 0..du {
            let so = old_std[row * du + k] as f64;
            let sn = (new_log_std[k] as f64).exp();
            let dm = (old_mean[row * du + k] - new_mean[row * du + k]) as f64;
            kl += (sn / so).ln() + (so * so + dm * dm) / (2.0 * sn * sn) - 0.5;
        }
    }
    kl / rows.max(1) as f64
}

/// rsl_rl's adaptive schedule: the rate falls by 1.5 above twice the KL target and rises by 1.5
/// below half of it, within the config's bounds; it holds while the actor does not train (its
/// KL is zero by construction). Returns the rate for this step.
fn adapt(rate: &mut f64, kl: f64, config: &PpoConfig, train_actor: bool) -> f64 {
    let (lo, hi) = config.learning_rate_bounds;
    if !train_actor {
        // The actor does not move: nothing for the schedule to follow.
    } else if kl > 2.0 * config.desired_kl {
        *rate = (*rate / 1.5).max(lo);
    } else if kl < 0.5 * config.desired_kl && kl > 0.0 {
        *rate = (*rate * 1.5).min(hi);
    }
    *rate
}

/// A refusal of bad input. [`PolicyError`] (the workspace's error, owned by the policy crate) has
/// no variant for it; its labelled-reason variant carries the refusing call's name in place of
/// a file's, which reads as `Ppo::update_on: segment 1: ...`.
fn refused(who: &str, reason: String) -> PolicyError {
    PolicyError::Checkpoint {
        path: who.to_owned(),
        reason,
    }
}

/// Refuses `name` unless it holds `rows` rows of `width` values.
fn check_len(who: &str, name: &str, len: usize, rows: usize, width: usize) -> Result<()> {
    if len == rows * width {
        return Ok(());
    }
    Err(refused(
        who,
        format!(
            "`{name}` holds {len} values, not {rows} rows of {width} (the policy's width): \
             collected for another network?"
        ),
    ))
}

/// The collection numbers of several segments as one batch's: steps and episodes summed, episode
/// means weighted by episodes, per-step means (reward, terms) weighted by steps, seconds summed.
/// The update's fields start at zero. One segment's are taken as they are, so that
/// [`Ppo::iterate`] reports exactly what it did before collection and update were split (a mean
/// multiplied back by its weight and divided again need not round to itself).
fn merge_stats(segments: &[Segment]) -> PpoIteration {
    let collection = |s: &PpoIteration| PpoIteration {
        env_steps: s.env_steps,
        mean_step_reward: s.mean_step_reward,
        episodes: s.episodes,
        mean_episode_return: s.mean_episode_return,
        mean_episode_length: s.mean_episode_length,
        terms: s.terms.clone(),
        collect_s: s.collect_s,
        simulate_s: s.simulate_s,
        physics_s: s.physics_s,
        ..PpoIteration::default()
    };
    if let [one] = segments {
        return collection(&one.stats);
    }
    let mut out = PpoIteration::default();
    let (mut reward, mut ep_return, mut ep_length) = (0.0, 0.0, 0.0);
    let mut terms: BTreeMap<String, f64> = BTreeMap::new();
    for s in segments.iter().map(|s| &s.stats) {
        let (steps, episodes) = (s.env_steps as f64, s.episodes as f64);
        out.env_steps += s.env_steps;
        out.episodes += s.episodes;
        reward += s.mean_step_reward * steps;
        for (k, v) in &s.terms {
            *terms.entry(k.clone()).or_insert(0.0) += v * steps;
        }
        if s.episodes > 0 {
            ep_return += s.mean_episode_return.unwrap_or(0.0) * episodes;
            ep_length += s.mean_episode_length.unwrap_or(0.0) * episodes;
        }
        out.collect_s += s.collect_s;
        out.simulate_s += s.simulate_s;
        out.physics_s += s.physics_s;
    }
    let steps = out.env_steps as f64;
    if out.env_steps > 0 {
        out.mean_step_reward = reward / steps;
        out.terms = terms.into_iter().map(|(k, v)| (k, v / steps)).collect();
    } else {
        out.terms = terms.into_keys().map(|k| (k, 0.0)).collect();
    }
    if out.episodes > 0 {
        let episodes = out.episodes as f64;
        out.mean_episode_return = Some(ep_return / episodes);
        out.mean_episode_length = Some(ep_length / episodes);
    }
    out
}

#[cfg(test)]
mod tests;
