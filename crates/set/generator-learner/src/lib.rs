//! The generator-learner: the generator branch of the loop (SPEC.md sections 7 and 8).
//!
//! As soon as the round before is updated (at the start: as soon as it runs), it samples round
//! `r`'s candidates: `K` for each of `P` training prompts with the FlowGRPO SDE (keeping every
//! step: samples, means, stds, log-probabilities; the seed is a function of the run's seed and
//! the round, so a restarted learner draws the same candidates), drops only the structurally
//! invalid ones (`gentrack_motion::validity`, reasons counted), adds one deterministic ODE sample
//! for each of a few held-out prompts (frozen validation of the generator), and seals the
//! survivors as the round's candidates file. The coordinator turns them into execution jobs for
//! the judge and seals their results (S_exec and its terms) as the round's scores file. From the
//! scores, the learner first seals the grown generated pool (every valid training candidate of
//! every round so far), which lets the tracker train while it updates: group advantages, the
//! FlowGRPO update (4 replays, KL to G_0) and, every `rehearse_every` rounds, the rehearsal
//! update on the corpus's pairs; then it seals the generator of the round and samples the next.
//! The static replay controls (`generated_pool = "bank"`, a frozen generator) put every round's
//! candidates into the pool at round 1 instead, so the tracker replays one fixed bank. With a
//! current judge (`judge = "current"`) the pool is sealed as soon as the candidates are, before
//! any score: the tracker trains on them first, and its fresh export judges them.
//! One line per round goes to `generator.metrics.jsonl`.
//!
//! The objective ablation swaps FlowGRPO for reward-weighted SFT (the positive-advantage
//! candidates), tracker-filtered SFT (the candidates the judge executed without a fall) or
//! Diffusion-DPO (each group's best and worst), with the same prompts, optimiser steps and
//! rehearsal (`[loop] objective`). Tracker-filtered SFT draws its candidates from G_0 in every
//! round, not from the trainee: the paper's one bank sampled from G_0, here drawn and
//! fine-tuned on a round's share at a time, each candidate once.
//!
//! Resuming: the newest sealed generator in the run says which round was finished last; the
//! generator resumes from it with its optimiser moments, the pool from the same round's file.
//! A learner restarted inside a round samples the round again (the same candidates: it checks
//! them against the sealed file) and updates from the sealed scores.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use gentrack_flow::{
    FlowExample, FlowTrainer, Frame, Generator, PromptEmbedding, SampleOptions, SdeConfig,
};
use gentrack_genpool::{GeneratedPool, PoolEntry, SampleKey};
use gentrack_grpo::{FlowGrpo, group_advantages};
use gentrack_motion::validity::{Gate, Reason, ValidityConfig, admits, check_motion38};
use gentrack_motion::{Clip, rep38};
use gentrack_proto::{
    CheckpointKind, ExecResult, GeneratorStatus, Heartbeat, PROTOCOL_VERSION, Role,
};
use gentrack_records::{GeneratorRound, GeneratorValidation};
use gentrack_rng::Noise;
use gentrack_robot::{Kinematics, Model};
use gentrack_transport::{CheckpointStore, Ports};

use gentrack_node::config::{Judge, LoopSection, Objective, Reward};
use gentrack_node::node_loop::NodeLoop;
use gentrack_node::run_dir::{RoundBoundary, roll_back};
use gentrack_node::{NodeError, SetConfig};

pub use gentrack_genpool::VALIDATION;

fn flow(e: gentrack_flow::FlowError) -> NodeError {
    NodeError::Job(format!("generator: {e}"))
}

fn grpo(e: gentrack_grpo::GrpoError) -> NodeError {
    NodeError::Job(format!("FlowGRPO: {e}"))
}

/// What the monitor shows of a finished round.
fn generator_status(r: &GeneratorRound) -> GeneratorStatus {
    let loss = r
        .grpo
        .as_ref()
        .map(|g| g.policy_loss)
        .or(r.sft.as_ref().map(|s| s.loss))
        .or(r.dpo.as_ref().map(|d| d.loss))
        .unwrap_or(0.0);
    GeneratorStatus {
        protocol: PROTOCOL_VERSION,
        round: gentrack_proto::Round(r.round),
        candidates: r.candidates as u32,
        accepted: r.accepted as u32,
        reward_mean: r.reward_mean,
        s_exec_mean: r.s_exec_mean,
        succ_percent: r.succ_percent,
        kl: r.grpo.as_ref().map_or(0.0, |g| g.kl),
        loss,
        rehearsal_loss: r.rehearsal_loss.unwrap_or(0.0),
        pool_size: r.pool_size as u32,
        pad: 0,
    }
}

/// Diffusion-DPO's pairs: in each group, the candidate with the highest reward and the one with
/// the lowest, where they differ.
fn best_and_worst(rewards: &[Option<f64>], groups: &[usize]) -> Vec<(usize, usize)> {
    let mut by_group: BTreeMap<usize, Vec<(usize, f64)>> = BTreeMap::new();
    for (b, (r, g)) in rewards.iter().zip(groups).enumerate() {
        if let Some(r) = r {
            by_group.entry(*g).or_default().push((b, *r));
        }
    }
    by_group
        .values()
        .filter_map(|members| {
            let best = members.iter().max_by(|a, b| a.1.total_cmp(&b.1))?;
            let worst = members.iter().min_by(|a, b| a.1.total_cmp(&b.1))?;
            (best.1 > worst.1).then_some((best.0, worst.0))
        })
        .collect()
}

/// A round's sampled candidates, kept until its update.
struct RoundWork {
    round: u32,
    sample: gentrack_flow::SdeSample,
    /// Per SDE row: which candidate it is and whether it passed the structural check.
    ids: Vec<SampleKey>,
    valid: Vec<bool>,
    prompts: Vec<usize>,
    /// Per SDE row: its pool entry and motion, for a structurally valid one.
    clips: Vec<Option<(PoolEntry, Clip)>>,
    /// Candidates refused by the paper's admission rule, by the kind of check that refused them.
    rejected: BTreeMap<String, usize>,
    /// Admitted candidates by the kind of plausibility check they fail, and how many fail one.
    flagged: BTreeMap<String, usize>,
    flagged_candidates: usize,
    /// The validation samples that passed the structural check.
    validation: Vec<SampleKey>,
    results: HashMap<SampleKey, ExecResult>,
    sampling_s: f64,
}

/// The generator-learner process's state.
pub struct GeneratorLearner {
    config: SetConfig,
    lp: LoopSection,
    ports: Ports,
    store: CheckpointStore,
    trainer: FlowTrainer,
    grpo: FlowGrpo,
    kin: Kinematics,
    validity: ValidityConfig,
    /// Training prompts (every caption of every training item) and their embeddings (with the
    /// encoder's token outputs for a generator that reads them).
    prompts: Vec<String>,
    prompt_text: Vec<PromptEmbedding>,
    validation: Vec<String>,
    validation_text: Vec<PromptEmbedding>,
    /// Rehearsal pairs: normalised frames and the item's caption rows in `prompt_text`.
    rehearsal: Vec<(Vec<Frame>, Vec<usize>)>,
    pool: GeneratedPool,
    /// The newest sealed file of each kind this learner writes, as announced.
    announced: BTreeMap<gentrack_proto::KindCode, gentrack_proto::Checkpoint>,
    /// The last round whose update finished.
    pub round_done: u32,
    history: Vec<GeneratorRound>,
    started: Instant,
}

impl std::fmt::Debug for GeneratorLearner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GeneratorLearner")
            .field("round_done", &self.round_done)
            .finish_non_exhaustive()
    }
}

/// The generator-learner's one-line-a-round record of a run.
pub fn metrics_path(config: &SetConfig) -> PathBuf {
    config.set.run_dir.join(gentrack_records::GENERATOR_ROUNDS)
}

impl GeneratorLearner {
    /// The first incarnation of a set (started, or started again) resumes at the last round
    /// boundary: what a round that did not finish sealed (its candidates, generator, pool) is
    /// removed, so the round is sampled again from the same generator and seed.
    pub fn new(config: &SetConfig, incarnation: u32) -> Result<GeneratorLearner, NodeError> {
        let lp = config
            .cotrain
            .clone()
            .ok_or_else(|| NodeError::Supervision("the config has no [loop] section".into()))?;
        let store = CheckpointStore::new(&config.checkpoint_dir())?;
        if incarnation == 0 {
            let boundary = RoundBoundary::read(config)?;
            let keep = Some(u64::from(boundary.map_or(0, |b| b.round)));
            for kind in [
                CheckpointKind::Candidates,
                CheckpointKind::Scores,
                CheckpointKind::Generator,
                CheckpointKind::Pool,
            ] {
                let dropped = roll_back(&store, kind, keep)?;
                if !dropped.is_empty() {
                    eprintln!(
                        "generator-learner: resuming at the round boundary {boundary:?}: removed {} versions {dropped:?}",
                        kind.name()
                    );
                }
            }
        }
        let device = gentrack_policy::candle_device();
        let reference = Generator::load(&lp.generator, &device).map_err(flow)?;
        let resumed = store.latest(CheckpointKind::Generator)?;
        let backend = lp
            .update
            .unwrap_or_else(|| gentrack_policy::Backend::for_device(&device));
        let (trainer, round_done) = match &resumed {
            Some(c) => (
                FlowTrainer::resume_with(std::path::Path::new(c.path.as_str()), &device, backend)
                    .map_err(flow)?,
                c.version as u32,
            ),
            None => (
                FlowTrainer::with_backend(
                    Generator::load(&lp.generator, &device).map_err(flow)?,
                    lp.learning_rate,
                    lp.seed,
                    backend,
                )
                .map_err(flow)?,
                0,
            ),
        };
        // The pool of the last finished round: a round's pool is sealed before its generator,
        // so a newer one may be there too, and is grown again from the same scores.
        let pool = if round_done == 0 {
            GeneratedPool::default()
        } else {
            let (p, bytes) = store.sealed_bytes(CheckpointKind::Pool, u64::from(round_done))?;
            GeneratedPool::from_bytes(&bytes)
                .map_err(|e| NodeError::Job(format!("{}: {e}", p.path.as_str())))?
        };
        let corpus = gentrack_corpus::Corpus::load(&lp.corpus)
            .map_err(|e| NodeError::Job(format!("{}: {e}", lp.corpus.display())))?;
        // The generator's validation items stay out of its prompts and rehearsal as out of G_0's.
        let train = corpus.generator_training();
        if train.is_empty() {
            return Err(NodeError::Job(format!(
                "{}: the corpus has no training items",
                lp.corpus.display()
            )));
        }
        let mut prompts = Vec::new();
        let mut rehearsal = Vec::new();
        let max_frames = trainer.generator().config().max_frames;
        for item in &train {
            let rows: Vec<usize> = (prompts.len()..prompts.len() + item.captions.len()).collect();
            prompts.extend(item.captions.iter().cloned());
            let mut m = corpus.motion(item);
            m.data.truncate(max_frames);
            rehearsal.push((trainer.generator().stats.normalize(&m), rows));
        }
        let validation: Vec<String> = corpus
            .suite(lp.seed)
            .into_iter()
            .take(lp.validation_prompts)
            .collect();
        let cache = lp.corpus.join(gentrack_corpus::EMBEDDINGS);
        let all: Vec<&str> = prompts
            .iter()
            .chain(&validation)
            .map(String::as_str)
            .collect();
        let mut text: Vec<PromptEmbedding> = gentrack_text::embed_cached_rows(
            &cache,
            &all,
            trainer.generator().config().text_tokens,
        )
        .map_err(|e| NodeError::Job(format!("embedding prompts: {e}")))?
        .into_iter()
        .map(PromptEmbedding::from)
        .collect();
        let validation_text = text.split_off(prompts.len());
        let mut grpo = FlowGrpo::new(lp.grpo.clone(), reference);
        grpo.iterations = round_done as usize;
        let mut history: Vec<GeneratorRound> =
            gentrack_records::read_lines_if_present(&metrics_path(config))?;
        history.retain(|r| r.round <= round_done);
        let model = Model::load_g1()?;
        let mut announced = BTreeMap::new();
        for kind in [CheckpointKind::Pool, CheckpointKind::Generator] {
            if let Some(c) = store.latest(kind)?
                && c.version as u32 == round_done
            {
                announced.insert(kind.code(), c);
            }
        }
        Ok(GeneratorLearner {
            config: config.clone(),
            lp,
            ports: Ports::new(&config.set_name(), Role::GeneratorLearner, 0)?,
            store,
            trainer,
            grpo,
            kin: Kinematics::new(&model),
            validity: ValidityConfig::default(),
            prompts,
            prompt_text: text,
            validation,
            validation_text,
            rehearsal,
            pool,
            announced,
            round_done,
            history,
            started: Instant::now(),
        })
    }

    /// The `P` prompt rows of round `round`: distinct, drawn from the run's seed and the round.
    fn round_prompts(&self, round: u32) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.prompts.len()).collect();
        Noise::fork(self.lp.seed ^ 0x9A4D, u64::from(round)).shuffle(&mut order);
        order.truncate(self.lp.prompts_per_round.min(order.len()));
        order
    }

    /// The motion's clip when the paper's admission rule lets it in, with the kinds of the
    /// plausibility checks it fails (what a stricter rule would have rejected it for); else the
    /// kinds of the structural checks it fails.
    fn decode(
        &self,
        motion: &gentrack_motion::Motion38,
    ) -> Result<(Clip, Vec<&'static str>), Vec<&'static str>> {
        let reasons = check_motion38(motion, &self.kin, &self.validity);
        let kinds = |gate: Gate| {
            reasons
                .iter()
                .filter(|r| r.gate() == gate)
                .map(Reason::kind)
                .collect::<Vec<_>>()
        };
        if !admits(&reasons) {
            return Err(kinds(Gate::Structural));
        }
        let clip = rep38::decode(motion).map_err(|_| {
            vec![
                Reason::NonFinite {
                    first_frame: 0,
                    frames: motion.data.len(),
                }
                .kind(),
            ]
        })?;
        Ok((clip, kinds(Gate::Plausibility)))
    }

    /// Draws round `round`'s training candidates with the SDE (the seed and prompts are the
    /// round's, so the same generator draws the same candidates) and checks each one.
    fn draw(&self, round: u32) -> Result<RoundWork, NodeError> {
        let clock = Instant::now();
        let frames = self.config.loop_frames().expect("a loop config");
        let chosen = self.round_prompts(round);
        let k = self.lp.candidates;
        let rows: Vec<usize> = chosen
            .iter()
            .flat_map(|&p| std::iter::repeat_n(p, k))
            .collect();
        let texts: Vec<&PromptEmbedding> = rows.iter().map(|&p| &self.prompt_text[p]).collect();
        let seed = gentrack_flow::train::step_seed(self.lp.seed ^ 0x5DE, round as usize);
        let steps = SdeConfig::default().steps;
        let sde = SdeConfig {
            window: self.lp.grpo.window(steps, seed ^ 0x3D0),
            ..SdeConfig::default()
        };
        // On the update's own path: a CPU update then recomputes the very numbers it sampled.
        // Tracker-filtered SFT's bank is sampled from G_0 alone, the frozen reference.
        let sampler = if self.lp.objective == Objective::FilteredSft {
            self.grpo.reference()
        } else {
            self.trainer.generator()
        };
        let sample = sampler
            .sample_sde_on(
                self.trainer.backend(),
                &texts,
                &vec![frames; rows.len()],
                &sde,
                self.lp.guidance,
                seed,
            )
            .map_err(flow)?;
        let (mut ids, mut valid, mut clips) = (Vec::new(), Vec::new(), Vec::new());
        let mut rejected: BTreeMap<String, usize> = BTreeMap::new();
        let (mut flagged, mut flagged_candidates) = (BTreeMap::new(), 0);
        for (b, motion) in sample.motions.iter().enumerate() {
            let (p, c) = (b / k, b % k);
            let key = SampleKey::Candidate {
                round,
                prompt: p as u32,
                candidate: c as u32,
            };
            match self.decode(motion) {
                Ok((clip, implausible)) => {
                    flagged_candidates += usize::from(!implausible.is_empty());
                    for r in implausible {
                        *flagged.entry(r.to_owned()).or_insert(0) += 1;
                    }
                    let entry = PoolEntry {
                        id: key.label(),
                        prompt: self.prompts[rows[b]].clone(),
                        round,
                        candidate: c as u32,
                        fps: clip.fps,
                        frames: clip.frames(),
                        s_exec: None,
                    };
                    valid.push(true);
                    clips.push(Some((entry, clip)));
                }
                Err(reasons) => {
                    for r in reasons {
                        *rejected.entry(r.to_owned()).or_insert(0) += 1;
                    }
                    valid.push(false);
                    clips.push(None);
                }
            }
            ids.push(key);
        }
        Ok(RoundWork {
            round,
            sample,
            ids,
            valid,
            prompts: rows,
            clips,
            rejected,
            flagged,
            flagged_candidates,
            validation: Vec::new(),
            results: HashMap::new(),
            sampling_s: clock.elapsed().as_secs_f64(),
        })
    }

    /// Samples round `round`'s candidates and writes them (`candidates-v<round>`) with the
    /// frozen validation samples; a file that an earlier process of this run sealed must be what
    /// this one drew.
    fn sample(&mut self, round: u32) -> Result<RoundWork, NodeError> {
        let mut work = self.draw(round)?;
        let clock = Instant::now();
        let frames = self.config.loop_frames().expect("a loop config");
        let g = self.trainer.generator();
        let mut candidates = GeneratedPool::default();
        for (entry, clip) in work.clips.iter().flatten() {
            candidates
                .push(entry.clone(), clip.clone())
                .map_err(NodeError::Job)?;
        }
        // Frozen validation: one deterministic sample per held-out prompt, the same seed each
        // round, so rounds differ only by the generator.
        if !self.validation.is_empty() {
            let texts = &self.validation_text;
            let options = SampleOptions {
                guidance: self.lp.guidance,
                seed: self.lp.seed ^ 0x7A1,
                ..SampleOptions::default()
            };
            let motions = g
                .sample_on(
                    self.trainer.backend(),
                    texts,
                    &vec![frames; texts.len()],
                    &options,
                )
                .map_err(flow)?;
            for (j, m) in motions.iter().enumerate() {
                let key = SampleKey::Validation {
                    round,
                    prompt: j as u32,
                };
                if let Ok((clip, _)) = self.decode(m) {
                    candidates
                        .push(
                            PoolEntry {
                                id: key.label(),
                                prompt: self.validation[j].clone(),
                                round,
                                candidate: 0,
                                fps: clip.fps,
                                frames: clip.frames(),
                                s_exec: None,
                            },
                            clip,
                        )
                        .map_err(NodeError::Job)?;
                    work.validation.push(key);
                }
            }
        }
        let path = self
            .store
            .path(CheckpointKind::Candidates, u64::from(round));
        let sealed = self
            .store
            .sealed_bytes(CheckpointKind::Candidates, u64::from(round))
            .ok();
        match sealed {
            // What the file holds (f32 rows) against what was drawn, read back the same way.
            Some((_, sealed)) => {
                let read = |bytes: &[u8]| {
                    GeneratedPool::from_bytes(bytes)
                        .map_err(|e| NodeError::Job(format!("{}: {e}", path.display())))
                };
                let drawn = candidates.to_bytes().map_err(NodeError::Job)?;
                if read(&drawn)? != read(&sealed)? {
                    return Err(NodeError::Job(format!(
                        "{}: round {round} sampled again differs from the sealed candidates (the generator did not repeat itself); remove the round's files to sample it afresh",
                        path.display()
                    )));
                }
            }
            None => candidates
                .save(&path)
                .map_err(|e| NodeError::Job(e.to_string()))?,
        }
        // The draw's time and the validation samples' and the file's.
        work.sampling_s += clock.elapsed().as_secs_f64();
        Ok(work)
    }

    fn reward(&self, r: &ExecResult) -> f64 {
        match self.lp.reward {
            Reward::Exec => -r.s_exec,
            Reward::Success => f64::from(u8::from(r.fell == 0)),
            Reward::None => 0.0,
        }
    }

    /// Reads the round's sealed scores, once the coordinator has announced them.
    fn scores(&self, round: u32) -> Result<Option<HashMap<SampleKey, ExecResult>>, NodeError> {
        let Ok((sealed, bytes)) = self
            .store
            .sealed_bytes(CheckpointKind::Scores, u64::from(round))
        else {
            return Ok(None);
        };
        let path = std::path::Path::new(sealed.path.as_str());
        gentrack_node::scores::from_bytes(&bytes, path)?
            .into_iter()
            .map(|r| match SampleKey::parse(r.case.as_str()) {
                Some(key) if key.round() == round => Ok((key, r)),
                _ => Err(NodeError::Job(format!(
                    "{}: case `{}` is no sample of round {round}",
                    path.display(),
                    r.case.as_str()
                ))),
            })
            .collect::<Result<_, _>>()
            .map(Some)
    }

    /// Every structurally valid training candidate of the round joins the pool, whatever its
    /// score; the grown pool is sealed as the round's (the tracker trains on it while the
    /// generator updates; with a current judge, before the judge runs, so no score is there). A replay bank (`generated_pool = "bank"`) is filled at round 1 with
    /// every round's candidates of the frozen generator; a later round's candidates are the
    /// bank's already, and only their scores are recorded.
    fn grow_pool(&mut self, work: &mut RoundWork) -> Result<gentrack_proto::Checkpoint, NodeError> {
        let mut rounds = vec![(work.ids.clone(), std::mem::take(&mut work.clips))];
        let bank = self.lp.generated_pool == gentrack_node::config::PoolSource::Bank;
        if bank && work.round == 1 {
            for r in 2..=self.lp.rounds {
                let w = self.draw(r)?;
                rounds.push((w.ids, w.clips));
            }
        }
        for (keys, clips) in rounds {
            for (b, (key, kept)) in keys.into_iter().zip(clips).enumerate() {
                let Some((mut entry, clip)) = kept else {
                    continue;
                };
                let s_exec = work
                    .results
                    .get(&key)
                    .filter(|r| r.status == 0)
                    .map(|r| r.s_exec);
                if let Some(banked) = self.pool.entry_mut(&entry.id).filter(|_| bank) {
                    banked.s_exec = s_exec;
                    continue;
                }
                entry.s_exec = s_exec;
                self.pool.push(entry, clip).map_err(|e| {
                    NodeError::Job(format!("prompt {}: {e}", b / self.lp.candidates))
                })?;
            }
        }
        let v = u64::from(work.round);
        self.pool
            .save(&self.store.path(CheckpointKind::Pool, v))
            .map_err(|e| NodeError::Job(e.to_string()))?;
        Ok(self.store.seal(CheckpointKind::Pool, v)?)
    }

    /// The round's update: FlowGRPO (or the objective's control), the rehearsal when due, the
    /// metrics, the sealed generator.
    fn update(&mut self, work: RoundWork) -> Result<gentrack_proto::Checkpoint, NodeError> {
        let clock = Instant::now();
        // A training candidate's result names the judge (the validation samples' may name the
        // loop's fixed executor).
        let judge = work
            .ids
            .iter()
            .find_map(|id| work.results.get(id))
            .map(|r| r.tracker_version);
        let rewards: Vec<Option<f64>> = (0..work.ids.len())
            .map(|b| {
                let r = work.results.get(&work.ids[b])?;
                (work.valid[b] && r.status == 0).then(|| self.reward(r))
            })
            .collect();
        let groups: Vec<usize> = (0..work.ids.len())
            .map(|b| b / self.lp.candidates)
            .collect();
        let adv = group_advantages(&rewards, &groups, self.lp.grpo.advantage_clip);
        let mut record = GeneratorRound {
            round: work.round,
            judge_tracker_version: judge.map(|v| v.0),
            candidates: work.ids.len(),
            accepted: work.valid.iter().filter(|v| **v).count(),
            rejected: work.valid.iter().filter(|v| !**v).count(),
            rejected_reasons: work.rejected.clone(),
            flagged: work.flagged_candidates,
            flagged_reasons: work.flagged.clone(),
            scored: adv.accepted,
            reward_mean: adv.reward_mean,
            reward_var: adv.reward_var,
            zero_variance_group_share: adv.zero_variance_groups as f64 / adv.groups.max(1) as f64,
            sampling_s: work.sampling_s,
            ..GeneratorRound::default()
        };
        let scored: Vec<&ExecResult> = work
            .ids
            .iter()
            .zip(&work.valid)
            .filter(|(_, v)| **v)
            .filter_map(|(id, _)| work.results.get(id))
            .filter(|r| r.status == 0)
            .collect();
        let n = scored.len().max(1) as f64;
        record.s_exec_mean = scored.iter().map(|r| r.s_exec).sum::<f64>() / n;
        record.succ_percent = 100.0 * scored.iter().filter(|r| r.fell == 0).count() as f64 / n;
        record.unexpected_fall_percent =
            100.0 * scored.iter().filter(|r| r.unexpected_fall != 0).count() as f64 / n;
        let val: Vec<&ExecResult> = work
            .validation
            .iter()
            .filter_map(|id| work.results.get(id))
            .filter(|r| r.status == 0)
            .collect();
        if !val.is_empty() {
            let n = val.len() as f64;
            record.validation = Some(GeneratorValidation {
                prompts: self.validation.len(),
                valid: work.validation.len(),
                succ_percent: 100.0 * val.iter().filter(|r| r.fell == 0).count() as f64 / n,
                s_exec_mean: val.iter().map(|r| r.s_exec).sum::<f64>() / n,
                e_joint_rad: val
                    .iter()
                    .map(|r| r.joint_error_rad * f64::from(r.frames))
                    .sum::<f64>()
                    / val
                        .iter()
                        .map(|r| f64::from(r.frames))
                        .sum::<f64>()
                        .max(1.0),
                e_g_mm: val.iter().map(|r| r.e_g_mm).sum::<f64>() / n,
            });
        }
        if self.lp.updates.generator() {
            record.objective = Some(self.lp.objective.name().to_owned());
            record.update = Some(self.trainer.backend().name().to_owned());
            let seed = gentrack_flow::train::step_seed(self.lp.seed ^ 0x0B5, work.round as usize);
            let example = |b: usize| {
                FlowExample::new(
                    self.trainer
                        .generator()
                        .stats
                        .normalize(&work.sample.motions[b]),
                    &self.prompt_text[work.prompts[b]],
                )
            };
            let succeeded = |b: usize| {
                work.valid[b]
                    && work
                        .results
                        .get(&work.ids[b])
                        .is_some_and(|r| r.status == 0 && r.fell == 0)
            };
            match self.lp.objective {
                Objective::FlowGrpo => {
                    let stats = self
                        .grpo
                        .update(&mut self.trainer, &work.sample, &adv)
                        .map_err(grpo)?;
                    record.grpo = Some(stats);
                }
                Objective::RwSft | Objective::FilteredSft => {
                    let chosen: Vec<(usize, f64)> = (0..work.ids.len())
                        .filter_map(|b| match self.lp.objective {
                            Objective::RwSft => (adv.values[b] > 0.0).then(|| (b, adv.values[b])),
                            _ => succeeded(b).then_some((b, 1.0)),
                        })
                        .collect();
                    if chosen.is_empty() {
                        record.update_skipped = Some("no candidate qualified".into());
                    } else {
                        let examples: Vec<FlowExample> =
                            chosen.iter().map(|(b, _)| example(*b)).collect();
                        let weights: Vec<f64> = chosen.iter().map(|(_, w)| *w).collect();
                        let stats = self
                            .grpo
                            .sft(&mut self.trainer, &examples, &weights, seed)
                            .map_err(grpo)?;
                        record.sft = Some(stats);
                    }
                }
                Objective::Dpo => {
                    let pairs: Vec<(FlowExample, FlowExample)> = best_and_worst(&rewards, &groups)
                        .into_iter()
                        .map(|(w, l)| (example(w), example(l)))
                        .collect();
                    if pairs.is_empty() {
                        record.update_skipped = Some("no group had two rewards apart".into());
                    } else {
                        let stats = self
                            .grpo
                            .dpo(&mut self.trainer, &pairs, seed)
                            .map_err(grpo)?;
                        record.dpo = Some(stats);
                    }
                }
            }
            if self.lp.grpo.rehearse_now(work.round as usize) {
                let mut noise = Noise::fork(self.lp.seed ^ 0x4E4, u64::from(work.round));
                let batch: Vec<FlowExample> = (0..self.lp.rehearsal_batch)
                    .map(|_| {
                        let (frames, rows) = &self.rehearsal[noise.below(self.rehearsal.len())];
                        let text = &self.prompt_text[rows[noise.below(rows.len())]];
                        FlowExample::new(frames.clone(), text)
                    })
                    .collect();
                let seed =
                    gentrack_flow::train::step_seed(self.lp.seed ^ 0x4E5, work.round as usize);
                let loss = self
                    .grpo
                    .rehearse(&mut self.trainer, &batch, seed)
                    .map_err(grpo)?;
                record.rehearsal_loss = Some(loss);
            }
        }
        record.update_s = clock.elapsed().as_secs_f64();
        record.pool_size = self.pool.len();
        let v = u64::from(work.round);
        // The metrics first, then the generator (whose seal marks the round done).
        self.history.push(record);
        gentrack_records::write_lines(&metrics_path(&self.config), &self.history)?;
        let command = format!("gentrack launch --config {}", self.config.path.display());
        self.trainer
            .save(
                &self.store.path(CheckpointKind::Generator, v),
                &command,
                None,
            )
            .map_err(flow)?;
        let sealed = self.store.seal(CheckpointKind::Generator, v)?;
        self.round_done = work.round;
        Ok(sealed)
    }

    /// Runs until `stop` is set or the coordinator announces shutdown.
    pub fn run(&mut self, stop: &Arc<AtomicBool>) -> Result<(), NodeError> {
        let events = self.ports.event_subscriber()?;
        let checkpoints = self.ports.checkpoint_publisher()?;
        // The coordinator announces each round's sealed scores (again with every heartbeat,
        // so a restarted learner hears of scores sealed while it was down).
        let announcements = self.ports.checkpoint_subscriber()?;
        let heartbeats = self.ports.heartbeat_publisher()?;
        let status = self.ports.generator_status_publisher()?;
        let send = |e: &dyn std::fmt::Debug| NodeError::Job(format!("generator-learner: {e:?}"));
        // Sealed files are announced at once (the coordinator waits on them) and again with
        // every heartbeat, so a node that (re)starts later catches up.
        let announce =
            |announced: &mut BTreeMap<gentrack_proto::KindCode, gentrack_proto::Checkpoint>,
             c: gentrack_proto::Checkpoint|
             -> Result<(), NodeError> {
                announced.insert(c.kind, c);
                checkpoints.send_copy(c).map_err(|e| send(&e))?;
                Ok(())
            };
        let mut work: Option<RoundWork> = None;
        // A round's files are sealed as they are made: a relaunch resumes at the boundary.
        let mut node = NodeLoop::new("generator-learner", &self.ports.set, stop);
        while node.begin(&events)?.is_some() {
            let clock = Instant::now();
            let mut worked = false;
            // The next round is sampled as soon as the generator that draws it exists.
            if work.is_none() && self.round_done < self.lp.rounds {
                let mut w = self.sample(self.round_done + 1)?;
                let sealed = self
                    .store
                    .seal(CheckpointKind::Candidates, u64::from(w.round))?;
                announce(&mut self.announced, sealed)?;
                // A current judge is trained on the pool the round's candidates joined.
                if self.lp.judge == Judge::Current {
                    let pool = self.grow_pool(&mut w)?;
                    announce(&mut self.announced, pool)?;
                }
                work = Some(w);
                worked = true;
            }
            let scored = gentrack_transport::drain(&announcements)?
                .into_iter()
                .any(|c| {
                    c.checkpoint_kind() == Some(CheckpointKind::Scores)
                        && work
                            .as_ref()
                            .is_some_and(|w| c.version == u64::from(w.round))
                });
            let due = match &work {
                Some(w) if scored => self.scores(w.round)?,
                _ => None,
            };
            if let Some(results) = due {
                let mut w = work.take().expect("checked");
                w.results = results;
                if self.lp.judge != Judge::Current {
                    let pool = self.grow_pool(&mut w)?;
                    announce(&mut self.announced, pool)?;
                }
                let generator = self.update(w)?;
                announce(&mut self.announced, generator)?;
                worked = true;
            }
            if worked {
                node.worked(clock);
            }
            if node.beat_due() {
                for c in self.announced.values() {
                    checkpoints.send_copy(*c).map_err(|e| send(&e))?;
                }
                let busy = node.beat();
                heartbeats
                    .send_copy(Heartbeat {
                        protocol: PROTOCOL_VERSION,
                        role: Role::GeneratorLearner.code(),
                        id: 0,
                        pid: std::process::id(),
                        uptime_ms: self.started.elapsed().as_millis() as u64,
                        policy_version: u64::from(self.round_done),
                        busy: busy.share,
                        busy_s: busy.total_s,
                        ..Default::default()
                    })
                    .map_err(|e| send(&e))?;
                if let Some(r) = self.history.last() {
                    status
                        .send_copy(generator_status(r))
                        .map_err(|e| send(&e))?;
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(())
    }
}
