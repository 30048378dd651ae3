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

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use gentrack_policy::{ActorCritic, Checkpoint, NetConfig, PolicyError};
use gentrack_ppo::{Ppo, PpoConfig, VecEnv};
use serde_json::{Value, json};

use crate::{TrackingEnv, layout};

/// What a run is asked to do.
#[derive(Debug, Clone)]
pub struct TrainSettings {
    /// Total environment steps (robots x control steps) to reach, counting earlier stretches.
    pub budget_env_steps: usize,
    pub seed: u64,
    /// Iterations between checkpoints.
    pub save_every: usize,
    pub net: NetConfig,
    pub ppo: PpoConfig,
}

/// The networks of SPEC.md section 4: 512-256-128 ELU, initial std 1.0.
pub fn spec_net() -> NetConfig {
    NetConfig {
        actor_obs: crate::ACTOR_OBS,
        critic_obs: crate::CRITIC_OBS,
        actions: gentrack_robot::constants::NUM_JOINTS,
        hidden: vec![512, 256, 128],
        init_std: 1.0,
    }
}

/// A run in progress.
pub struct Trainer {
    pub ppo: Ppo,
    pub env: TrackingEnv,
    pub settings: TrainSettings,
    pub iterations: usize,
    pub env_steps: usize,
    pub history: Vec<Value>,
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

fn optimizer_path(out: &Path) -> PathBuf {
    gentrack_optim::state_path(out)
}

impl Trainer {
    /// Starts a run, or resumes the one whose checkpoint is at `out`. `provenance` (command,
    /// pool, revision...) is stored in every checkpoint beside the counters.
    pub fn new_or_resume(
        out: &Path,
        env: TrackingEnv,
        settings: TrainSettings,
        provenance: BTreeMap<String, String>,
    ) -> Result<Trainer, PolicyError> {
        let device = gentrack_policy::candle_device();
        let (policy, iterations, env_steps, history) = if out.exists() {
            let ck = Checkpoint::load(out, &layout(), &device)?;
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
            let history = match std::fs::read_to_string(metrics_path(out)) {
                Ok(text) => text
                    .lines()
                    .filter_map(|l| serde_json::from_str::<Value>(l).ok())
                    .take(it)
                    .collect(),
                Err(_) => Vec::new(),
            };
            (ck.policy, it, steps, history)
        } else {
            (
                ActorCritic::new(settings.net.clone(), &device, settings.seed)?,
                0,
                0,
                Vec::new(),
            )
        };
        // A resumed stretch draws a fresh, still reproducible, noise stream.
        let seed = settings.seed.wrapping_add(iterations as u64 * 0x9E37);
        let mut ppo = Ppo::new(policy, settings.ppo.clone(), seed)?;
        let resumed = iterations > 0
            && ppo.resume_optimizer(&optimizer_path(out), &iterations.to_string())?;
        if iterations > 0
            && !resumed
            && let Some(lr) = history.last().and_then(|r| r["learning_rate"].as_f64())
        {
            ppo.learning_rate = lr;
        }
        Ok(Trainer {
            ppo,
            env,
            settings,
            iterations,
            env_steps,
            history,
            out: out.to_owned(),
            provenance,
        })
    }

    pub fn done(&self) -> bool {
        self.env_steps >= self.settings.budget_env_steps
    }

    /// One PPO iteration; saves when due. Returns the iteration's record.
    pub fn iterate(&mut self) -> Result<&Value, PolicyError> {
        let stats = self.ppo.iterate(&mut self.env)?;
        self.iterations += 1;
        self.env_steps += stats.env_steps;
        let seconds = stats.collect_s + stats.update_s;
        let mut record = serde_json::to_value(&stats).expect("stats serialise");
        record["iteration"] = json!(self.iterations);
        record["total_env_steps"] = json!(self.env_steps);
        record["env_steps_per_s"] = json!(stats.env_steps as f64 / seconds.max(1e-9));
        self.history.push(record);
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
        gentrack_policy::save_policy(&self.ppo.policy, &layout(), &provenance, &self.out)?;
        self.ppo
            .save_optimizer(&optimizer_path(&self.out), &self.iterations.to_string())?;
        let lines: String = self
            .history
            .iter()
            .map(|v| serde_json::to_string(v).expect("record serialises") + "\n")
            .collect();
        let path = metrics_path(&self.out);
        gentrack_atomic::write_bytes(&path, lines.as_bytes()).map_err(|source| PolicyError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    pub fn metrics_path(&self) -> PathBuf {
        metrics_path(&self.out)
    }

    pub fn num_envs(&self) -> usize {
        self.env.num_envs()
    }
}
