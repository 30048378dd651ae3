//! The set's one config file (TOML), read by every process of the set: unknown keys, impossible
//! values and missing files are refused before anything starts, naming the key.
//!
//! ```toml
//! [set]
//! name = "tracker"            # shared-memory prefix of every service (gentrack/<name>/...)
//! run_dir = "runs/tracker"    # checkpoints, metrics, evaluations, one log per process
//!
//! [actors]
//! count = 0                   # rollout actors; 0 = one per core
//! robots = 16                 # simulated G1s per actor
//! engine = "rapier"           # or "mujoco" (a build with --features mujoco)
//! pin = false                 # pin actor k to core k mod cores
//!
//! [tracker]
//! pool = "base"               # training split (assets/splits)
//! budget_env_steps = 200000   # the run stops once the learner has trained on this many
//! batch_env_steps = 3072      # transitions per PPO update
//! max_policy_lag = 1          # batches from an older policy are dropped, and counted
//! seed = 0
//! init = "assets/tracker/t0.safetensors"   # optional: start from a checkpoint (either layout)
//! init_std = 0.3
//! learning_rate = 1e-3        # PPO's initial learning rate
//! rates_fitted_to_std = false # refit the rate and its bounds to the starting tracker's std
//! recipe = "spec"             # PPO's: "spec" (5 epochs x 4 minibatches) or "cpu" (3 x 2)
//! epochs = 5                  # optional: the recipe's passes over each batch, overridden
//! minibatches = 4             # optional: its minibatches per pass, overridden
//! hidden = [512, 256, 128]    # a fresh tracker's hidden widths
//! update = "cpu"              # or "candle"; absent: cpu on a CPU, candle on CUDA
//! on_learner_exit = "resume"  # or "stop": what the coordinator does when the learner dies
//!
//! [evaluation]
//! every_versions = 10         # a frozen evaluation each this many tracker versions (0: only at the end)
//! split = "registry-heldout"
//!
//! [bridge]                    # optional: actors on other hosts join (`gentrack join`)
//! listen = "tcp/0.0.0.0:7447" # the hub bridge's zenoh endpoint
//! ```
//!
//! An experiment config may start with `extends = "loop.toml"`: that config, with this one's keys
//! over it, except the budgets every row of a table shares ([`MATCHED_BUDGETS`]), which it must
//! keep.

use std::path::{Path, PathBuf};

use serde::Deserialize;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Parse { path: PathBuf, reason: String },
    #[error("{path}: `{key}`: {reason}")]
    Key {
        path: PathBuf,
        key: String,
        reason: String,
    },
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct SetSection {
    pub name: String,
    pub run_dir: PathBuf,
    /// The clip library (default: `GENTRACK_LIBRARY`, else `data/library`).
    #[serde(default)]
    pub library: Option<PathBuf>,
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ActorSection {
    #[serde(default)]
    pub count: usize,
    #[serde(default = "default_robots")]
    pub robots: usize,
    #[serde(default = "default_engine")]
    pub engine: String,
    #[serde(default)]
    pub pin: bool,
    /// Restarts of one actor the coordinator allows before it stops the set.
    #[serde(default = "default_restarts")]
    pub max_restarts: usize,
}

fn default_robots() -> usize {
    16
}
fn default_engine() -> String {
    "rapier".into()
}
fn default_restarts() -> usize {
    3
}

/// What the coordinator does when the tracker-learner dies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum OnLearnerExit {
    /// Start it again: it resumes from the last sealed checkpoint.
    Resume,
    /// Stop the whole set cleanly.
    Stop,
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerSection {
    #[serde(default = "default_pool")]
    pub pool: String,
    pub budget_env_steps: usize,
    #[serde(default = "default_batch")]
    pub batch_env_steps: usize,
    #[serde(default = "default_lag")]
    pub max_policy_lag: u64,
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub init: Option<PathBuf>,
    #[serde(default = "default_init_std")]
    pub init_std: f64,
    /// PPO's initial learning rate (adapted to the KL target from there; SPEC.md section 4:
    /// 1e-3). A trained tracker post-trains from a smaller one, whose first steps keep its KL
    /// near the target instead of undoing it.
    #[serde(default = "default_tracker_lr")]
    pub learning_rate: f64,
    /// Refit the rate, its adaptive bounds and the log-std's rate to the starting tracker's
    /// action std ([`gentrack_ppo::PpoConfig::fitted_to_std`]): at a std of 0.1 the SPEC's
    /// floor of 1e-5 moves a trained policy by several KL targets an iteration and undoes it
    /// (measured on T_0 v2, assets/tracker/README.md); fitted, the floor is 1e-6.
    #[serde(default)]
    pub rates_fitted_to_std: bool,
    /// PPO's recipe (`spec`: SPEC.md section 4's 5 epochs x 4 minibatches; `cpu`: 3 x 2, the
    /// cheaper one measured to learn as fast per CPU-second).
    #[serde(default)]
    pub recipe: gentrack_ppo::Recipe,
    /// The recipe's passes over each batch and minibatches per pass, overridden.
    #[serde(default)]
    pub epochs: Option<usize>,
    #[serde(default)]
    pub minibatches: Option<usize>,
    /// Hidden widths of a fresh actor and critic (SPEC.md section 4: 512, 256, 128); a tracker
    /// from `init` or a resumed run keeps its own.
    #[serde(default = "default_hidden")]
    pub hidden: Vec<usize>,
    /// Where the learner's update and the actors' inference run: `cpu` (faer, hand-written
    /// gradients) or `candle` (autograd, the path of the tables measured before the CPU path
    /// existed); absent, the CPU path on a CPU and candle on CUDA.
    #[serde(default)]
    pub update: Option<gentrack_ppo::Backend>,
    #[serde(default = "default_on_exit")]
    pub on_learner_exit: OnLearnerExit,
}

fn default_pool() -> String {
    "base".into()
}
fn default_batch() -> usize {
    3072
}
fn default_lag() -> u64 {
    1
}
fn default_init_std() -> f64 {
    0.3
}
fn default_tracker_lr() -> f64 {
    gentrack_ppo::PpoConfig::default().learning_rate
}
fn default_hidden() -> Vec<usize> {
    gentrack_tracking::train::spec_net().hidden
}

impl TrackerSection {
    /// PPO's settings for this section: its recipe's, with its rate, and its epochs and
    /// minibatches where given.
    pub fn ppo_config(&self) -> gentrack_ppo::PpoConfig {
        let recipe = self.recipe.config();
        gentrack_ppo::PpoConfig {
            learning_rate: self.learning_rate,
            epochs: self.epochs.unwrap_or(recipe.epochs),
            minibatches: self.minibatches.unwrap_or(recipe.minibatches),
            ..recipe
        }
    }

    /// PPO's settings for a tracker whose initial action std is `init_std`: [`Self::ppo_config`],
    /// its rates refitted to that std where `rates_fitted_to_std` says so.
    pub fn ppo_config_for(&self, init_std: f64) -> gentrack_ppo::PpoConfig {
        let config = self.ppo_config();
        if self.rates_fitted_to_std {
            config.fitted_to_std(init_std)
        } else {
            config
        }
    }

    /// The networks of a fresh tracker: SPEC.md section 4's, with this section's widths and
    /// initial std.
    pub fn net(&self) -> gentrack_policy::NetConfig {
        gentrack_policy::NetConfig {
            hidden: self.hidden.clone(),
            init_std: self.init_std,
            ..gentrack_tracking::train::spec_net()
        }
    }
}

fn default_on_exit() -> OnLearnerExit {
    OnLearnerExit::Resume
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationSection {
    #[serde(default = "default_every")]
    pub every_versions: u64,
    #[serde(default = "default_split")]
    pub split: String,
}

impl EvaluationSection {
    /// The split the frozen evaluations run: a committed split by name, or a manifest by path
    /// (a name ending in `.toml`, such as the corpus's `tracker-validation.toml`).
    pub fn load(
        &self,
        committed: &gentrack_splits::SplitSet,
    ) -> Result<gentrack_splits::Split, gentrack_splits::SplitError> {
        if self.split.ends_with(".toml") {
            gentrack_splits::Split::load(Path::new(&self.split))
        } else {
            committed.get(&self.split).cloned()
        }
    }
}

fn default_every() -> u64 {
    10
}
fn default_split() -> String {
    "registry-heldout".into()
}

impl Default for EvaluationSection {
    fn default() -> Self {
        EvaluationSection {
            every_versions: default_every(),
            split: default_split(),
        }
    }
}

/// Which networks the loop updates (the update-direction ablation; SPEC.md section 8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Updates {
    None,
    Tracker,
    Generator,
    Both,
}

impl Updates {
    pub fn tracker(self) -> bool {
        matches!(self, Updates::Tracker | Updates::Both)
    }
    pub fn generator(self) -> bool {
        matches!(self, Updates::Generator | Updates::Both)
    }
}

/// The generator's reward (the feedback ablation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Reward {
    /// `-S_exec` (SPEC.md section 5): GenTrack.
    Exec,
    /// 1 for an execution that did not fall, else 0.
    Success,
    /// No execution reward: every advantage is zero, only the anchors act.
    None,
}

/// Which tracker executes a round's candidates (the judge ablations).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Judge {
    /// The tracker exported by the previous round, frozen for the round (GenTrack; SPEC.md
    /// section 8): round 1's is T_0.
    Lagged,
    /// The current trainee: the round trains the tracker first, then its fresh export judges the
    /// same round's candidates.
    Current,
    /// One frozen tracker from outside the run for every round (`judge_tracker`): FlowGRPO
    /// against a frozen strong tracker.
    Frozen,
}

/// What the generator learns from the judged candidates (the objective ablation). Every
/// objective gets the same samples, the same optimiser steps a round (`grpo.replays`) and the
/// same rehearsal anchor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// FlowGRPO (SPEC.md section 7): GenTrack.
    FlowGrpo,
    /// Reward-weighted SFT: flow matching on the positive-advantage candidates, weighted by
    /// their advantage.
    RwSft,
    /// Diffusion-DPO on each group's best and worst candidate, against G_0.
    Dpo,
    /// Tracker-filtered SFT: flow matching on the candidates the judge executed without a fall.
    FilteredSft,
}

impl Objective {
    pub fn name(self) -> &'static str {
        match self {
            Objective::FlowGrpo => "flow-grpo",
            Objective::RwSft => "rw-sft",
            Objective::Dpo => "dpo",
            Objective::FilteredSft => "filtered-sft",
        }
    }
}

/// Which references the tracker trains on in the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrackerReferences {
    /// Equal base and generated transitions (SPEC.md section 8).
    BaseAndGenerated,
    /// The base pool alone: reference-only continuation.
    Base,
}

/// How the generated pool the tracker trains on is made (the replay controls).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoolSource {
    /// Online: each round's valid candidates join the pool after that round's execution
    /// (SPEC.md section 8), so the tracker meets them as the loop makes them.
    Online,
    /// A fixed replay bank: the frozen generator's valid candidates of every round (each
    /// round's prompts and seed, so the very motions the online pool would gather), all in the
    /// pool from round 1's tracker update on: the paper's static replay from a frozen generator.
    Bank,
}

/// The co-training loop (SPEC.md section 8): with this section the set runs rounds of sampling,
/// frozen execution, generator update and tracker update instead of tracker training alone.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct LoopSection {
    pub rounds: u32,
    /// Training prompts a round samples (`K` candidates each).
    pub prompts_per_round: usize,
    pub candidates: usize,
    /// Length of every candidate (s).
    #[serde(default = "default_seconds")]
    pub seconds: f64,
    /// Classifier-free guidance of the SDE sampler.
    #[serde(default = "default_guidance")]
    pub guidance: f64,
    /// G_0: where the generator starts, and the KL anchor.
    pub generator: PathBuf,
    /// The corpus: training prompts and the rehearsal pairs.
    pub corpus: PathBuf,
    /// Tracker environment steps trained per round (when the tracker updates).
    pub tracker_env_steps_per_round: usize,
    /// Held-out prompts executed at every round boundary (frozen validation of the generator).
    #[serde(default = "default_validation")]
    pub validation_prompts: usize,
    #[serde(default = "default_rehearsal_batch")]
    pub rehearsal_batch: usize,
    #[serde(default = "default_generator_lr")]
    pub learning_rate: f64,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_updates")]
    pub updates: Updates,
    #[serde(default = "default_reward")]
    pub reward: Reward,
    #[serde(default = "default_judge")]
    pub judge: Judge,
    /// The frozen judge's file (a tracker checkpoint) with `judge = "frozen"`.
    #[serde(default)]
    pub judge_tracker: Option<PathBuf>,
    /// The fixed executor of the generator's validation samples: one frozen tracker from
    /// outside the run, imported once, for every round of every arm (the paper scores every
    /// generator with one independent frozen tracker that judges none of them). Absent: each
    /// round's judge executes them too.
    #[serde(default)]
    pub validation_tracker: Option<PathBuf>,
    #[serde(default = "default_objective")]
    pub objective: Objective,
    #[serde(default = "default_tracker_references")]
    pub tracker_references: TrackerReferences,
    #[serde(default = "default_generated_pool")]
    pub generated_pool: PoolSource,
    #[serde(default)]
    pub grpo: gentrack_grpo::GrpoConfig,
    /// Where the generator-learner's updates (FlowGRPO, its controls, the rehearsal) run: `cpu`
    /// (the flow transformer's hand-written passes on faer's GEMM) or `candle` (its autograd,
    /// the path every loop table before the CPU learner was measured on); absent: cpu on a CPU,
    /// candle on CUDA.
    #[serde(default)]
    pub update: Option<gentrack_policy::Backend>,
}

fn default_seconds() -> f64 {
    4.0
}
fn default_guidance() -> f64 {
    gentrack_flow::DEFAULT_GUIDANCE
}
fn default_validation() -> usize {
    8
}
fn default_rehearsal_batch() -> usize {
    16
}
fn default_generator_lr() -> f64 {
    1e-5
}
fn default_updates() -> Updates {
    Updates::Both
}
fn default_reward() -> Reward {
    Reward::Exec
}
fn default_judge() -> Judge {
    Judge::Lagged
}
fn default_objective() -> Objective {
    Objective::FlowGrpo
}
fn default_tracker_references() -> TrackerReferences {
    TrackerReferences::BaseAndGenerated
}
fn default_generated_pool() -> PoolSource {
    PoolSource::Online
}

/// Actors on other hosts: the coordinator starts a hub bridge listening here (see
/// `gentrack-bridge`), and `gentrack join` on another host connects to it.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeSection {
    pub listen: String,
}

/// The keys an experiment config may not change from the config it `extends`: the budgets every
/// row of a table shares (generator samples, candidate length, tracker transitions, robots).
pub const MATCHED_BUDGETS: [&str; 8] = [
    "loop.rounds",
    "loop.prompts_per_round",
    "loop.candidates",
    "loop.seconds",
    "loop.tracker_env_steps_per_round",
    "tracker.budget_env_steps",
    "tracker.batch_env_steps",
    "actors.robots",
];

fn lookup<'a>(table: &'a toml::Table, key: &str) -> Option<&'a toml::Value> {
    let mut parts = key.split('.');
    let mut v = table.get(parts.next()?)?;
    for p in parts {
        v = v.as_table()?.get(p)?;
    }
    Some(v)
}

fn overlay(base: &mut toml::Table, top: toml::Table) {
    for (k, v) in top {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => overlay(b, t),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// A config file as one table: with `extends = "<file>"` (relative to this file's folder), the
/// named config under this one's keys, which may not change [`MATCHED_BUDGETS`].
fn merged(path: &Path, depth: usize) -> Result<toml::Table, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_owned(),
        source,
    })?;
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Parse {
        path: path.to_owned(),
        // toml names the unknown or mistyped key and its line.
        reason: e.to_string(),
    })?;
    let key_error = |key: &str, reason: String| ConfigError::Key {
        path: path.to_owned(),
        key: key.into(),
        reason,
    };
    let Some(base) = table.remove("extends") else {
        return Ok(table);
    };
    let base = base
        .as_str()
        .ok_or_else(|| key_error("extends", "must be a file name".into()))?;
    if depth >= 4 {
        return Err(key_error("extends", "more than 4 configs deep".into()));
    }
    let base_path = path.parent().unwrap_or(Path::new(".")).join(base);
    let mut under = merged(&base_path, depth + 1)?;
    for key in MATCHED_BUDGETS {
        if let Some(v) = lookup(&table, key)
            && lookup(&under, key) != Some(v)
        {
            return Err(key_error(
                key,
                format!(
                    "{v} where {} has {}: an experiment keeps the budgets of the config it extends",
                    base_path.display(),
                    lookup(&under, key).map_or("nothing".into(), |b| b.to_string())
                ),
            ));
        }
    }
    overlay(&mut under, table);
    Ok(under)
}

/// A whole config, checked.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct SetConfig {
    pub set: SetSection,
    pub actors: ActorSection,
    pub tracker: TrackerSection,
    #[serde(default)]
    pub evaluation: EvaluationSection,
    #[serde(default)]
    pub bridge: Option<BridgeSection>,
    #[serde(default, rename = "loop")]
    pub cotrain: Option<LoopSection>,
    /// The file it was read from; relative paths in it are relative to the working directory.
    #[serde(skip)]
    pub path: PathBuf,
}

impl SetConfig {
    /// The config as a file says it (every section, `extends` resolved): what a run folder
    /// keeps, and what a derived config that may not extend its base writes out.
    pub fn to_toml(&self) -> Result<String, ConfigError> {
        toml::to_string(self).map_err(|e| ConfigError::Parse {
            path: self.path.clone(),
            reason: format!("does not serialise: {e}"),
        })
    }

    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<SetConfig, ConfigError> {
        let config = Self::read(path)?;
        config.check()?;
        Ok(config)
    }

    /// Reads a config a run folder keeps (`config.toml`) without checking its files, which may
    /// have moved since the run: for reading a finished run's settings, never for starting one.
    pub fn read_recorded(path: &Path) -> Result<SetConfig, ConfigError> {
        Self::read(path)
    }

    /// Parses `path`, with the config it `extends` under it.
    fn read(path: &Path) -> Result<SetConfig, ConfigError> {
        let table = merged(path, 0)?;
        let mut config: SetConfig =
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| ConfigError::Parse {
                    path: path.to_owned(),
                    reason: e.to_string(),
                })?;
        config.path = path.to_owned();
        Ok(config)
    }

    /// Refuses `split` (named by `key`) where it names corpus motions and the set has no loop,
    /// whose corpus they are read from.
    fn corpus_readable(
        &self,
        key: &str,
        split: &gentrack_splits::Split,
    ) -> Result<(), ConfigError> {
        if split.corpus.is_empty() || self.cotrain.is_some() {
            return Ok(());
        }
        Err(self.key(
            key,
            format!(
                "`{}` names corpus motions, which a set reads from its loop's corpus (this one has no [loop])",
                split.name
            ),
        ))
    }

    fn key(&self, key: &str, reason: impl Into<String>) -> ConfigError {
        ConfigError::Key {
            path: self.path.clone(),
            key: key.into(),
            reason: reason.into(),
        }
    }

    /// Refuses impossible values and missing files, naming the key.
    pub fn check(&self) -> Result<(), ConfigError> {
        gentrack_proto::SetName::new(&self.set.name)
            .map_err(|e| self.key("set.name", e.to_string()))?;
        if self.set.run_dir.as_os_str().is_empty() {
            return Err(self.key("set.run_dir", "must not be empty"));
        }
        if let Some(lib) = &self.set.library
            && !lib.is_dir()
        {
            return Err(self.key("set.library", format!("{} is not a folder", lib.display())));
        }
        if self.actors.count > gentrack_proto::MAX_ACTORS {
            return Err(self.key(
                "actors.count",
                format!("at most {} actors", gentrack_proto::MAX_ACTORS),
            ));
        }
        if self.actors.robots == 0 || self.actors.robots > 4096 {
            return Err(self.key("actors.robots", "must be 1-4096"));
        }
        if !["rapier", "mujoco"].contains(&self.actors.engine.as_str()) {
            return Err(self.key(
                "actors.engine",
                format!("`{}`: rapier or mujoco", self.actors.engine),
            ));
        }
        let t = &self.tracker;
        if t.budget_env_steps == 0 {
            return Err(self.key("tracker.budget_env_steps", "must be positive"));
        }
        if t.batch_env_steps == 0 {
            return Err(self.key("tracker.batch_env_steps", "must be positive"));
        }
        let segment = self.actors.robots * gentrack_ppo::PpoConfig::default().steps_per_env;
        if t.batch_env_steps < segment {
            return Err(self.key(
                "tracker.batch_env_steps",
                format!(
                    "{} is less than one actor's batch ({} robots x {} steps = {segment})",
                    t.batch_env_steps,
                    self.actors.robots,
                    gentrack_ppo::PpoConfig::default().steps_per_env
                ),
            ));
        }
        if !(t.init_std.is_finite() && t.init_std > 0.0) {
            return Err(self.key("tracker.init_std", "must be a positive number"));
        }
        if !(t.learning_rate.is_finite() && t.learning_rate > 0.0) {
            return Err(self.key("tracker.learning_rate", "must be a positive number"));
        }
        let ppo = t.ppo_config();
        if ppo.epochs == 0 {
            return Err(self.key("tracker.epochs", "must be at least 1"));
        }
        if ppo.minibatches == 0 || ppo.minibatches > t.batch_env_steps {
            return Err(self.key(
                "tracker.minibatches",
                format!("must be between 1 and the batch ({})", t.batch_env_steps),
            ));
        }
        if t.hidden.is_empty() || t.hidden.contains(&0) {
            return Err(self.key(
                "tracker.hidden",
                "must list at least one positive layer width",
            ));
        }
        if let Some(init) = &t.init {
            if !init.is_file() {
                return Err(self.key("tracker.init", format!("{} does not exist", init.display())));
            }
            gentrack_tracking::load_tracker(init)
                .map_err(|e| self.key("tracker.init", e.to_string()))?;
        }
        let splits = gentrack_splits::SplitSet::committed()
            .map_err(|e| self.key("tracker.pool", e.to_string()))?;
        let pool = splits
            .training_pool(&t.pool)
            .map_err(|e| self.key("tracker.pool", e.to_string()))?;
        self.corpus_readable("tracker.pool", pool)?;
        let eval = self
            .evaluation
            .load(&splits)
            .map_err(|e| self.key("evaluation.split", e.to_string()))?;
        let trained: std::collections::HashSet<&str> = pool.reference_ids().collect();
        if let Some(id) = eval.reference_ids().find(|id| trained.contains(id)) {
            return Err(self.key(
                "evaluation.split",
                format!(
                    "`{}` holds {id}, which tracker.pool `{}` trains on",
                    eval.name, pool.name
                ),
            ));
        }
        if !self.evaluation.split.ends_with(".toml") && eval.role != gentrack_splits::Role::Test {
            return Err(self.key(
                "evaluation.split",
                format!(
                    "`{}` is a training split: frozen validation uses references no pool trains on \
                     (a test split, or a validation manifest such as data/corpus/tracker-validation.toml)",
                    eval.name
                ),
            ));
        }
        if !eval.externals.is_empty() {
            return Err(self.key(
                "evaluation.split",
                format!(
                    "`{}` names an external reference (jobs carry library clips and corpus motions)",
                    eval.name
                ),
            ));
        }
        self.corpus_readable("evaluation.split", &eval)?;
        if eval.clips.is_empty() && eval.corpus.is_empty() {
            return Err(self.key(
                "evaluation.split",
                format!("`{}` names no references", eval.name),
            ));
        }
        if let Some(l) = &self.cotrain {
            self.check_loop(l)?;
        }
        if let Some(bridge) = &self.bridge {
            gentrack_proto::check_endpoint(&bridge.listen)
                .map_err(|e| self.key("bridge.listen", e.to_string()))?;
        }
        Ok(())
    }

    fn check_loop(&self, l: &LoopSection) -> Result<(), ConfigError> {
        let positive = [
            ("loop.rounds", l.rounds as usize),
            ("loop.prompts_per_round", l.prompts_per_round),
            ("loop.candidates", l.candidates),
            ("loop.rehearsal_batch", l.rehearsal_batch),
        ];
        for (key, v) in positive {
            if v == 0 {
                return Err(self.key(key, "must be positive"));
            }
        }
        if l.candidates < 2 {
            return Err(self.key(
                "loop.candidates",
                "a group needs at least 2 candidates to compare",
            ));
        }
        let frames = (l.seconds * gentrack_flow::FPS).round();
        if !(l.seconds.is_finite() && frames >= 8.0) {
            return Err(self.key("loop.seconds", "must be at least 8 frames long"));
        }
        if !(l.guidance.is_finite() && l.guidance >= 1.0) {
            return Err(self.key("loop.guidance", "must be at least 1 (1: no guidance)"));
        }
        if !(l.learning_rate.is_finite() && l.learning_rate > 0.0) {
            return Err(self.key("loop.learning_rate", "must be a positive number"));
        }
        if l.updates.tracker() && l.tracker_env_steps_per_round < self.tracker.batch_env_steps {
            return Err(self.key(
                "loop.tracker_env_steps_per_round",
                format!(
                    "{} is less than one update ({} = tracker.batch_env_steps)",
                    l.tracker_env_steps_per_round, self.tracker.batch_env_steps
                ),
            ));
        }
        let trained = if l.updates.tracker() {
            l.rounds as usize * l.tracker_env_steps_per_round
        } else {
            self.tracker.batch_env_steps
        };
        if l.updates.tracker() && self.tracker.budget_env_steps != trained {
            return Err(self.key(
                "tracker.budget_env_steps",
                format!(
                    "{} where the loop trains {} rounds x {} = {trained} (budgets are matched: set it to {trained})",
                    self.tracker.budget_env_steps, l.rounds, l.tracker_env_steps_per_round
                ),
            ));
        }
        if let Some(p) = &l.validation_tracker
            && !p.is_file()
        {
            return Err(self.key(
                "loop.validation_tracker",
                format!(
                    "{} does not exist (`gentrack tracker import --out {}` writes the released policy)",
                    p.display(),
                    p.display()
                ),
            ));
        }
        match (l.judge, &l.judge_tracker) {
            (Judge::Frozen, None) => {
                return Err(self.key(
                    "loop.judge_tracker",
                    "judge = \"frozen\" needs the frozen tracker's file",
                ));
            }
            (Judge::Frozen, Some(p)) if !p.is_file() => {
                return Err(self.key(
                    "loop.judge_tracker",
                    format!(
                        "{} does not exist (a run's final tracker is <run_dir>/final/tracker.safetensors)",
                        p.display()
                    ),
                ));
            }
            (Judge::Lagged | Judge::Current, Some(_)) => {
                return Err(self.key(
                    "loop.judge_tracker",
                    "only a judge = \"frozen\" loop takes a judge file",
                ));
            }
            _ => {}
        }
        if l.generated_pool == PoolSource::Bank && l.updates.generator() {
            return Err(self.key(
                "loop.generated_pool",
                "a replay bank is sampled once from a frozen generator, but this loop updates the generator (set updates = \"tracker\")",
            ));
        }
        if l.judge == Judge::Current && !l.updates.tracker() {
            return Err(self.key(
                "loop.judge",
                "\"current\" judges by the trainee, but this loop does not train the tracker",
            ));
        }
        if !l.generator.is_file() {
            return Err(self.key(
                "loop.generator",
                format!(
                    "{} does not exist (a run's final generator is <run_dir>/final/generator.safetensors)",
                    l.generator.display()
                ),
            ));
        }
        if !l.corpus.join("index.json").is_file() {
            return Err(self.key(
                "loop.corpus",
                format!(
                    "{} holds no corpus (build it with `gentrack corpus build`)",
                    l.corpus.display()
                ),
            ));
        }
        let g = &l.grpo;
        if !(g.dpo_beta.is_finite() && g.dpo_beta > 0.0) {
            return Err(self.key("loop.grpo.dpo_beta", "must be a positive number"));
        }
        if g.replays == 0 {
            return Err(self.key("loop.grpo.replays", "must be positive"));
        }
        if !(g.clip_range > 0.0 && g.clip_range < 1.0) {
            return Err(self.key("loop.grpo.clip_range", "must be in (0, 1)"));
        }
        let steps = gentrack_flow::SdeConfig::default().steps;
        if g.sde_window >= steps {
            return Err(self.key(
                "loop.grpo.sde_window",
                format!(
                    "{} steps of a {steps}-step rollout whose last step is deterministic (0: all)",
                    g.sde_window
                ),
            ));
        }
        if g.sde_window_starts == 0 {
            return Err(self.key("loop.grpo.sde_window_starts", "must be at least 1"));
        }
        if !(g.kl_weight >= 0.0 && g.rehearsal_weight >= 0.0 && g.advantage_clip > 0.0) {
            return Err(self.key(
                "loop.grpo",
                "kl_weight and rehearsal_weight must be >= 0, advantage_clip > 0",
            ));
        }
        Ok(())
    }

    /// Frames of every loop candidate.
    pub fn loop_frames(&self) -> Option<usize> {
        self.cotrain
            .as_ref()
            .map(|l| (l.seconds * gentrack_flow::FPS).round() as usize)
    }

    /// Actors to run: the configured count, or one per core.
    pub fn actor_count(&self) -> usize {
        if self.actors.count > 0 {
            self.actors.count
        } else {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        }
    }

    pub fn set_name(&self) -> gentrack_proto::SetName {
        gentrack_proto::SetName::new(&self.set.name).expect("checked at load")
    }

    pub fn checkpoint_dir(&self) -> PathBuf {
        self.set.run_dir.join(crate::run_dir::CHECKPOINTS)
    }

    /// The clip library: the config's, else the library's default (`GENTRACK_LIBRARY`, else
    /// `data/library`).
    pub fn library_dir(&self) -> Result<PathBuf, ConfigError> {
        gentrack_library::Library::root_or_default(self.set.library.as_deref())
            .map_err(|e| self.key("set.library", e.to_string()))
    }
}
