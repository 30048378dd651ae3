//! Training a tracker: PPO on a [`TrackingEnv`], with checkpoints a run resumes from and a metrics
//! file of every iteration.
//!
//! `<out>` is the checkpoint (safetensors, written atomically every `save_every` iterations and at
//! the end); `<out>.metrics.jsonl` holds one JSON object per iteration up to that checkpoint,
//! rewritten atomically with it, so a killed run loses at most the iterations since its last save
//! and its files always agree. `<out>.optim.safetensors` holds Adam's moments and the adapted learning
//! rate, tagged with the iteration they belong to. Resuming loads the policy and the counters from
//! `<out>`, the optimiser from its file when the tags agree (else fresh moments at the last logged
//! learning rate, never the initial 1e-3, whose first steps would undo the run), and goes on to the
//! budget.
//!
//! A run may start from another tracker's checkpoint (`init`), in either actor layout: the
//! environments observe in that layout from then on. A trained actor under a fresh critic (an
//! imported policy) first gets a critic warm-up ([`CriticWarmup`]): PPO updates of the critic alone,
//! the actor bit-identical, until the value loss settles; the iterations it took are recorded in
//! every later checkpoint, so a resumed run does not warm up again.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use gentrack_policy::{ActorCritic, NetConfig, PolicyError};
use gentrack_ppo::{Ppo, PpoConfig, VecEnv};
use gentrack_records::TrackerIteration;

use crate::{ActorLayout, TrackerLayout, TrackingEnv};

/// What a run is asked to do.
#[derive(Debug, Clone)]
pub struct TrainSettings {
    /// Total environment steps (robots x control steps) to reach, counting earlier stretches.
    pub budget_env_steps: usize,
    pub seed: u64,
    /// Iterations between checkpoints.
    pub save_every: usize,
    /// The networks of a fresh run (ignored with `init` and on resume); their observation
    /// widths must be `layout`'s.
    pub net: NetConfig,
    /// What a fresh run's actor observes and what its actions mean (ignored with `init` and on
    /// resume).
    pub layout: TrackerLayout,
    /// A fresh run's actor output layer is multiplied by this
    /// ([`ActorCritic::scale_actor_output`]; 1 keeps the default init).
    pub actor_output_gain: f32,
    /// PPO's settings, its rates for the SPEC's initial std.
    pub ppo: PpoConfig,
    /// Refit the rates to the policy's initial std ([`PpoConfig::fitted_to_std`]) in a run of
    /// fresh networks (not one from `init`, whose rates are its own unless
    /// `fit_init_rates_to_std`).
    pub fit_rates_to_std: bool,
    /// Refit them to the starting checkpoint's std in a run from `init` too (a small std makes
    /// the SPEC's floor of 1e-5 too large a step for the KL target).
    pub fit_init_rates_to_std: bool,
    /// The update path; `None`: the policy's device's ([`gentrack_ppo::Backend::for_device`]).
    pub backend: Option<gentrack_ppo::Backend>,
    /// A tracker checkpoint to start a fresh run from (either layout), instead of fresh networks.
    pub init: Option<PathBuf>,
    /// Train the critic alone first (see [`CriticWarmup`]).
    pub critic_warmup: Option<CriticWarmup>,
}

/// The networks of SPEC.md section 4 for the own layout: 512-256-128 ELU, initial std 1.0.
pub fn spec_net() -> NetConfig {
    ActorLayout::Lookahead.spec_net()
}

/// The gain of a fresh actor's output layer (SPEC.md names no init: the scale of
/// [`ActorCritic::scale_actor_output`]'s reference), so the first actions sit near the default
/// pose instead of +-0.3 action units away from it.
pub const ACTOR_OUTPUT_GAIN: f32 = 0.01;

/// A critic warm-up: the critic trains alone at `learning_rate` and the warm-up ends after at
/// least `min_iterations`, once the mean value loss of the last `window` iterations is within
/// `tolerance` (relative) of the `window` before, or after `max_iterations` whatever the loss
/// does. The actor then trains from the run's own learning rate (`PpoConfig::learning_rate`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CriticWarmup {
    pub min_iterations: usize,
    pub max_iterations: usize,
    pub window: usize,
    pub tolerance: f64,
    pub learning_rate: f64,
}

impl Default for CriticWarmup {
    fn default() -> Self {
        // Windows of 10: one iteration's value loss swings by a third with the starts it drew
        // (measured on the released policy's warm-up), ten average that out.
        CriticWarmup {
            min_iterations: 30,
            max_iterations: 300,
            window: 10,
            tolerance: 0.05,
            learning_rate: 1e-3,
        }
    }
}

impl CriticWarmup {
    /// Whether the warm-up is over after these value losses, one per warm-up iteration.
    pub fn settled(&self, value_losses: &[f64]) -> bool {
        let n = value_losses.len();
        if n >= self.max_iterations {
            return true;
        }
        let w = self.window.max(1);
        if n < self.min_iterations.max(2 * w) {
            return false;
        }
        let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
        let (before, last) = (
            mean(&value_losses[n - 2 * w..n - w]),
            mean(&value_losses[n - w..]),
        );
        (before - last).abs() <= self.tolerance * before.abs().max(1e-12)
    }
}

/// Provenance key of the iterations a finished critic warm-up took.
pub const WARMUP_KEY: &str = "critic_warmup_iterations";

/// User and system CPU seconds this process has used (every thread), from `/proc/self/stat`;
/// `None` where that file does not exist.
pub fn process_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which may hold spaces, inside parentheses): utime and stime
    // are the 12th and 13th, in clock ticks of USER_HZ (100 on Linux).
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |k: usize| fields.get(k)?.parse::<f64>().ok();
    Some((ticks(11)? + ticks(12)?) / 100.0)
}

/// A run in progress.
pub struct Trainer {
    pub ppo: Ppo,
    pub env: TrackingEnv,
    pub settings: TrainSettings,
    pub iterations: usize,
    pub env_steps: usize,
    pub history: Vec<TrackerIteration>,
    /// Iterations the critic warm-up took, once it is over.
    pub warmup_iterations: Option<usize>,
    out: PathBuf,
    provenance: BTreeMap<String, String>,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("out", &self.out)
            .field("iterations", &self.iterations)
            .field("env_steps", &self.env_steps)
            .finish_non_exhaustive()
    }
}

fn sibling(out: &Path, suffix: &str) -> PathBuf {
    let mut p = out.as_os_str().to_owned();
    p.push(suffix);
    PathBuf::from(p)
}

fn metrics_path(out: &Path) -> PathBuf {
    sibling(out, ".metrics.jsonl")
}

impl Trainer {
    /// Starts a run, or resumes the one whose checkpoint is at `out`. `provenance` (command,
    /// pool, revision...) is stored in every checkpoint beside the counters.
    pub fn new_or_resume(
        out: &Path,
        mut env: TrackingEnv,
        mut settings: TrainSettings,
        mut provenance: BTreeMap<String, String>,
    ) -> Result<Trainer, PolicyError> {
        let device = gentrack_policy::candle_device();
        let mut warmup_iterations = None;
        let (policy, iterations, env_steps, history) = if out.exists() {
            let (ck, layout) = crate::load_tracker(out)?;
            env.set_layout(layout);
            warmup_iterations = ck.provenance.get(WARMUP_KEY).and_then(|v| v.parse().ok());
            for key in ["init", "init_provenance"] {
                if let Some(v) = ck.provenance.get(key) {
                    provenance
                        .entry(key.to_owned())
                        .or_insert_with(|| v.clone());
                }
            }
            let count = |k: &str| -> Result<usize, PolicyError> {
                ck.provenance
                    .get(k)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| PolicyError::Checkpoint {
                        path: out.display().to_string(),
                        reason: format!("provenance `{k}` missing: cannot resume"),
                    })
            };
            let (it, steps) = (count("iterations")?, count("env_steps")?);
            let mut history: Vec<TrackerIteration> =
                gentrack_records::read_lines_if_present(&metrics_path(out))?;
            history.truncate(it);
            (ck.policy, it, steps, history)
        } else if let Some(init) = &settings.init {
            let (ck, layout) = crate::load_tracker(init)?;
            env.set_layout(layout);
            provenance.insert("init".into(), init.display().to_string());
            provenance.insert(
                "init_provenance".into(),
                serde_json::to_string(&ck.provenance).expect("provenance serialises"),
            );
            (ck.policy, 0, 0, Vec::new())
        } else {
            env.set_layout(settings.layout);
            let mut policy = ActorCritic::new(settings.net.clone(), &device, settings.seed)?;
            policy.scale_actor_output(settings.actor_output_gain)?;
            provenance.insert(
                "actor_output_gain".into(),
                settings.actor_output_gain.to_string(),
            );
            (policy, 0, 0, Vec::new())
        };
        let from_init = provenance.contains_key("init");
        if settings.fit_rates_to_std && (!from_init || settings.fit_init_rates_to_std) {
            settings.ppo = settings.ppo.clone().fitted_to_std(policy.config.init_std);
        }
        if settings.critic_warmup.is_none() && warmup_iterations.is_none() {
            warmup_iterations = Some(0);
        }
        let tag = iterations.to_string();
        let resume = (iterations > 0).then(|| crate::Resume {
            checkpoint: out,
            iterations: iterations as u64,
            tag: &tag,
            last: history.last().map(|r| &r.ppo),
        });
        let mut ppo = crate::start_ppo(
            policy,
            settings.ppo.clone(),
            settings.seed,
            settings.backend,
            resume,
        )?;
        ppo.train_actor = warmup_iterations.is_some();
        if !ppo.train_actor {
            ppo.learning_rate = settings.critic_warmup.unwrap_or_default().learning_rate;
        }
        Ok(Trainer {
            ppo,
            env,
            settings,
            iterations,
            env_steps,
            history,
            warmup_iterations,
            out: out.to_owned(),
            provenance,
        })
    }

    /// Whether the critic is still warming up (the actor held still).
    pub fn warming_up(&self) -> bool {
        self.warmup_iterations.is_none()
    }

    pub fn done(&self) -> bool {
        self.env_steps >= self.settings.budget_env_steps
    }

    /// One PPO iteration; saves when due. Returns the iteration's record.
    pub fn iterate(&mut self) -> Result<&TrackerIteration, PolicyError> {
        let warming_up = self.warming_up();
        let cpu_before = process_cpu_s();
        let stats = self.ppo.iterate(&mut self.env)?;
        let cpu_s = process_cpu_s()
            .zip(cpu_before)
            .map(|(after, before)| after - before);
        self.iterations += 1;
        self.env_steps += stats.env_steps;
        let seconds = stats.collect_s + stats.update_s;
        let env_steps_per_s = stats.env_steps as f64 / seconds.max(1e-9);
        self.history.push(TrackerIteration {
            ppo: stats,
            iteration: self.iterations,
            total_env_steps: self.env_steps,
            env_steps_per_s,
            critic_warmup: Some(warming_up),
            cpu_s,
        });
        if warming_up {
            let losses: Vec<f64> = self
                .history
                .iter()
                .filter(|r| r.critic_warmup == Some(true))
                .map(|r| r.ppo.value_loss)
                .collect();
            let rule = self.settings.critic_warmup.unwrap_or_default();
            if rule.settled(&losses) {
                self.warmup_iterations = Some(losses.len());
                self.ppo.train_actor = true;
                self.ppo.learning_rate = self.settings.ppo.learning_rate;
            }
        }
        if self
            .iterations
            .is_multiple_of(self.settings.save_every.max(1))
            || self.done()
        {
            self.save()?;
        }
        Ok(self.history.last().expect("just pushed"))
    }

    /// Writes the checkpoint and the metrics up to it, each atomically.
    pub fn save(&self) -> Result<(), PolicyError> {
        let mut provenance = self.provenance.clone();
        provenance.insert("iterations".into(), self.iterations.to_string());
        provenance.insert("env_steps".into(), self.env_steps.to_string());
        provenance.insert("seed".into(), self.settings.seed.to_string());
        provenance.insert(
            "budget_env_steps".into(),
            self.settings.budget_env_steps.to_string(),
        );
        provenance.insert(
            "ppo".into(),
            serde_json::to_string(&self.settings.ppo).expect("config serialises"),
        );
        if let Some(n) = self.warmup_iterations {
            provenance.insert(WARMUP_KEY.into(), n.to_string());
        }
        // Seconds of collection and update over every stretch (the metrics' sum).
        let wall: f64 = self.history.iter().map(TrackerIteration::seconds).sum();
        provenance.insert("train_wall_s".into(), format!("{wall:.1}"));
        crate::save_tracker(
            &self.ppo,
            self.env.layout(),
            &provenance,
            &self.out,
            &self.iterations.to_string(),
        )?;
        Ok(gentrack_records::write_lines(
            &metrics_path(&self.out),
            &self.history,
        )?)
    }

    pub fn metrics_path(&self) -> PathBuf {
        metrics_path(&self.out)
    }

    pub fn num_envs(&self) -> usize {
        self.env.num_envs()
    }
}
