//! The coordinator's records of a run: its rounds, its evaluations, its summary, its final
//! export.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// The coordinator's rounds of a loop run, one [`RoundRecord`] a line, in the run folder.
pub const ROUNDS: &str = "rounds.jsonl";
/// The generator-learner's rounds, one [`GeneratorRound`](crate::GeneratorRound) a line.
pub const GENERATOR_ROUNDS: &str = "generator.metrics.jsonl";
/// The tracker-learner's updates, one [`LearnerIteration`](crate::LearnerIteration) a line.
pub const TRACKER_ITERATIONS: &str = "tracker.metrics.jsonl";
/// The coordinator's [`RunSummary`].
pub const SUMMARY: &str = "summary.json";
/// The [`FinalRecord`], in the run's `final/` folder beside the files it names.
pub const FINAL_RECORD: &str = "final.json";

/// A frozen evaluation of one tracker version over a split, as the coordinator pooled its
/// jobs. Errors and distances are weighted by frames; a case succeeds when it ran and never
/// fell.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EvaluationRecord {
    pub round: u32,
    pub tracker_version: u64,
    pub split: String,
    pub cases: u32,
    /// Cases that ran without error.
    pub cases_run: usize,
    pub succeeded: u32,
    pub sr_percent: f64,
    pub mpjpe_mm: f64,
    pub e_g_mm: f64,
    pub completion: f64,
    pub s_exec_mean: f64,
    pub frames: u64,
    pub jobs_reassigned: u32,
    /// The actor that ran each case.
    pub by_actor: BTreeMap<String, u32>,
}

/// One loop round as the coordinator scheduled it (`rounds.jsonl`).
///
/// `phase_s` and `actor_busy_phase` are keyed by the round's step names (the set's
/// `ROUND_PHASES`), each present once the round passed through it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RoundRecord {
    pub round: u32,
    /// The frozen tracker that executed the round's candidates (round 0: the starting one).
    pub judge_tracker_version: u64,
    /// Which file it was (a learner version, or the imported frozen judge); absent for round 0.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub judge_kind: Option<String>,
    /// Wall seconds of each step.
    pub phase_s: BTreeMap<String, f64>,
    /// The actors' working share of each step.
    pub actor_busy_phase: BTreeMap<String, f64>,
    /// The actors' working share of the whole round.
    pub actor_busy: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub candidates_executed: Option<usize>,
    /// Candidates that ran without error, and jobs moved off a dead actor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub candidates_run: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub jobs_reassigned: Option<u32>,
    /// The tracker-learner's environment steps when the round's training ended.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tracker_env_steps: Option<u64>,
    /// The frozen validation of the exported tracker.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tracker_evaluation: Option<EvaluationRecord>,
    /// The tracker the round exported: the next round's judge.
    pub export_tracker_version: u64,
    pub wall_s: f64,
}

impl RoundRecord {
    /// Seconds of step `phase`, 0 where the round did not pass through it.
    pub fn phase(&self, phase: &str) -> f64 {
        self.phase_s.get(phase).copied().unwrap_or(0.0)
    }
}

/// What a run did: the coordinator's record (`summary.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub actors: usize,
    pub tracker_versions: u64,
    pub env_steps: u64,
    pub dropped_stale_batches: u64,
    pub lost_batches: u64,
    pub actor_restarts: BTreeMap<u32, u32>,
    pub learner_restarts: u32,
    pub bridge_restarts: u32,
    /// Actors that joined from other hosts, by id.
    pub remote_actors: BTreeSet<u32>,
    pub jobs_reassigned: u32,
    pub dead_nodes_cleaned: usize,
    /// Environment steps each actor reported collecting, and the learner received from it.
    pub collected_steps: BTreeMap<u32, u64>,
    pub received_steps: BTreeMap<u32, u64>,
    pub evaluations: Vec<EvaluationRecord>,
    /// The loop's rounds (also `rounds.jsonl`).
    pub rounds: Vec<RoundRecord>,
    pub generator_restarts: u32,
    pub wall_s: f64,
    /// Why the run stopped; none while it runs.
    pub stopped_by: Option<StopReason>,
}

/// Why a set (or a joined host's actors) stopped. Records write it as its [`name`](Self::name).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "&'static str")]
pub enum StopReason {
    /// The tracker was trained to its budget (a tracker-only set).
    Budget,
    /// The loop ran its rounds.
    Rounds,
    /// SIGINT or SIGTERM.
    Signal,
    /// The tracker-learner ended and was not (or no longer) restarted.
    LearnerExit,
    /// The generator-learner failed past its restarts.
    GeneratorLearnerExit,
    EveryActorDown,
    /// A joined host heard the set shut down.
    SetShutdown,
}

impl StopReason {
    pub const ALL: [StopReason; 7] = [
        StopReason::Budget,
        StopReason::Rounds,
        StopReason::Signal,
        StopReason::LearnerExit,
        StopReason::GeneratorLearnerExit,
        StopReason::EveryActorDown,
        StopReason::SetShutdown,
    ];

    /// The reason as the records write it.
    pub fn name(self) -> &'static str {
        match self {
            StopReason::Budget => "budget",
            StopReason::Rounds => "rounds",
            StopReason::Signal => "signal",
            StopReason::LearnerExit => "learner exit",
            StopReason::GeneratorLearnerExit => "generator-learner exit",
            StopReason::EveryActorDown => "every actor down",
            StopReason::SetShutdown => "set shutdown",
        }
    }
}

impl From<StopReason> for &'static str {
    fn from(r: StopReason) -> &'static str {
        r.name()
    }
}

impl TryFrom<String> for StopReason {
    type Error = String;

    fn try_from(name: String) -> Result<StopReason, String> {
        StopReason::ALL
            .into_iter()
            .find(|r| r.name() == name)
            .ok_or_else(|| {
                let known: Vec<&str> = StopReason::ALL.iter().map(|r| r.name()).collect();
                format!(
                    "unknown stop reason `{name}` (one of: {})",
                    known.join(", ")
                )
            })
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One file a finished loop exported to `final/`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FinalCheckpoint {
    pub version: u64,
    /// The sealed checkpoint it was copied from.
    pub from: String,
    pub sha256: String,
}

/// What a finished loop left in `final/` (`final.json`): its last tracker and generator.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FinalRecord {
    /// The set's config file.
    pub config: PathBuf,
    pub seed: Option<u64>,
    pub tracker: FinalCheckpoint,
    pub generator: FinalCheckpoint,
}
