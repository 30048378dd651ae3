//! The tracker's training records: one PPO iteration, as `train tracker` and the
//! tracker-learner record it.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// What a PPO iteration measured (the collection's fields, then the update's).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PpoIteration {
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

/// One iteration of `train tracker` (`<checkpoint>.metrics.jsonl`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrackerIteration {
    #[serde(flatten)]
    pub ppo: PpoIteration,
    /// Iterations so far, this one included (from 1).
    pub iteration: usize,
    pub total_env_steps: usize,
    pub env_steps_per_s: f64,
    /// Whether the iteration trained the critic alone (the warm-up under an imported actor).
    /// Absent in runs recorded before the warm-up existed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub critic_warmup: Option<bool>,
    /// CPU seconds of the whole process (every thread) over the iteration: the cost of a recipe
    /// on a shared machine. Absent where the platform does not tell, and in older runs.
    pub cpu_s: Option<f64>,
}

impl TrackerIteration {
    /// Seconds the iteration collected and updated for.
    pub fn seconds(&self) -> f64 {
        self.ppo.collect_s + self.ppo.update_s
    }
}

/// One update of the tracker-learner (`tracker.metrics.jsonl`): the statistics of the segments
/// it merged, and the learner's counters after it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LearnerIteration {
    #[serde(flatten)]
    pub ppo: PpoIteration,
    pub iteration: u64,
    /// The version this update published.
    pub policy_version: u64,
    pub total_env_steps: u64,
    pub dropped_stale_batches: u64,
    pub lost_batches: u64,
    /// Segments (actor batches) merged into the update.
    pub segments: usize,
    /// Seconds since the learner started.
    pub wall_s: f64,
}

/// One iteration of `train distill` (`<checkpoint>.metrics.jsonl`): a DAgger round of
/// collection under the student (the teacher acting for a share `beta` of the steps) and
/// supervised updates on the aggregated labels.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DistillIteration {
    /// Iterations so far, this one included (from 1).
    pub iteration: usize,
    pub env_steps: usize,
    pub total_env_steps: usize,
    /// The chance a step executed the teacher's action instead of the student's.
    pub beta: f64,
    /// Mean squared error per action between the student's and the teacher's actions, over
    /// the iteration's updates, and on the iteration's own fresh states before any update
    /// (the student's error where it goes now).
    pub loss: f64,
    pub fresh_loss: f64,
    /// Mean task reward per environment step, and the episodes that ended in the iteration.
    pub mean_step_reward: f64,
    pub episodes: usize,
    /// Of those, the ones a termination ended (a fall), not a time-out or the reference's end.
    pub falls: usize,
    pub mean_episode_length: Option<f64>,
    /// Labelled states the updates drew from.
    pub buffer_rows: usize,
    pub collect_s: f64,
    pub update_s: f64,
    pub env_steps_per_s: f64,
    /// CPU seconds of the whole process over the iteration, as [`TrackerIteration::cpu_s`];
    /// absent in runs recorded before distillation counted them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_s: Option<f64>,
}
