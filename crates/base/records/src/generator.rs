//! The generator-learner's record of a loop round, and what each objective's update did.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// What one FlowGRPO update did, averaged over its replays and steps.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GrpoStats {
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

/// What one supervised fine-tuning update (reward-weighted or filtered) did.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SftStats {
    pub replays: usize,
    pub examples: usize,
    /// Weighted flow-matching loss, mean over the replays (before each step).
    pub loss: f64,
}

/// What one Diffusion-DPO update did.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DpoStats {
    pub replays: usize,
    pub pairs: usize,
    /// The DPO loss, mean over the replays (before each step).
    pub loss: f64,
    /// Share of pairs whose implicit reward already prefers the winner (`e_w - e_w^ref <
    /// e_l - e_l^ref`), mean over the replays.
    pub accuracy: f64,
}

/// The round's held-out validation samples, as the judge executed them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GeneratorValidation {
    pub prompts: usize,
    /// Samples that passed the validity filter and ran.
    pub valid: usize,
    pub succ_percent: f64,
    pub s_exec_mean: f64,
    /// Frame-micro over the samples' 30 FPS frames, as the generator tables' E_joint.
    pub e_joint_rad: f64,
    pub e_g_mm: f64,
}

/// One loop round of the generator-learner (`generator.metrics.jsonl`): the candidates, their
/// rewards and groups, the update and its timing.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GeneratorRound {
    pub round: u32,
    /// The tracker version that executed the candidates (none when nothing ran).
    pub judge_tracker_version: Option<u64>,
    pub candidates: usize,
    pub accepted: usize,
    pub rejected: usize,
    /// Rejected candidates by the kind of structural check (the paper's admission rule) that
    /// rejected them.
    pub rejected_reasons: BTreeMap<String, usize>,
    /// Admitted candidates that fail a plausibility check (joint limits, pelvis height,
    /// speeds): what a stricter rule than the paper's would have rejected; by kind below.
    #[serde(default)]
    pub flagged: usize,
    #[serde(default)]
    pub flagged_reasons: BTreeMap<String, usize>,
    /// Candidates with a reward.
    pub scored: usize,
    pub reward_mean: f64,
    pub reward_var: f64,
    /// Share of prompt groups whose rewards were all equal (no advantage).
    pub zero_variance_group_share: f64,
    /// Seconds the learner spent sampling the round's candidates.
    pub sampling_s: f64,
    /// Over the accepted candidates that ran.
    pub s_exec_mean: f64,
    pub succ_percent: f64,
    /// Executions with an unexpected fall (the score's indicator), %.
    #[serde(default)]
    pub unexpected_fall_percent: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub validation: Option<GeneratorValidation>,
    /// The objective that updated the generator, and on which path; absent when the loop does
    /// not update it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub objective: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub update: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grpo: Option<GrpoStats>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sft: Option<SftStats>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dpo: Option<DpoStats>,
    /// Why the objective made no step this round (no candidate qualified, no pair apart).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub update_skipped: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rehearsal_loss: Option<f64>,
    /// Seconds of the update (objective, rehearsal, metrics), before the generator is saved.
    pub update_s: f64,
    /// Motions in the generated pool after the round.
    pub pool_size: usize,
}
