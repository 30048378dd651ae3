//! A generator on a prompt suite, measured as SPEC.md section 6 says, beside the ground-truth
//! test motions and a trivial baseline (the training clip whose caption is nearest the prompt):
//! the paper's source-validation table for our data, and each generator row of its tables.
//!
//! Every source is a row: TMR-G1's semantic metrics (R-precision, MM-Dist, FID against every
//! ground-truth test motion, diversity) once it has a full R-precision batch, the reference-only
//! diagnostics (validity, foot skate, penetration, jerk, limit saturation, root speed), and,
//! with a tracker, its first `execute` motions executed in physics (Succ, E_joint, E_key).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use gentrack_corpus::{Corpus, Item, Role};
use gentrack_engines::{EngineKind, EngineSpec};
use gentrack_flow::{Generator, PromptEmbedding, SampleOptions};
use gentrack_metrics::reference::{ReferenceConfig, reference_quality};
use gentrack_motion::{Motion38, rep38};
use gentrack_robot::constants::MOTION_FPS;
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::SimConfig;
use gentrack_tmr::Tmr;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::run::RunError;
use crate::{Case, Tracker, rollout};

/// Prompts a batch of generation holds.
pub const GENERATE_BATCH: usize = 32;

/// How long a generated motion is when its prompt is no corpus caption (s): `gentrack generate`,
/// `eval generator` and the report's evaluations and figures alike.
pub const PROMPT_SECONDS: f64 = 4.0;

/// The shipped prompt suite and TMR-G1 evaluator, relative to the project's root.
pub const SUITE: &str = "assets/generator/suite.txt";
pub const TMR: &str = "assets/generator/tmr.safetensors";
/// The hand-written prompts of the fresh split, relative to the project's root.
pub const FRESH: &str = "assets/generator/fresh.toml";

/// A hand-written prompt and the test item it describes (a `[[prompt]]` of [`FRESH`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FreshPrompt {
    pub item: String,
    pub text: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FreshFile {
    prompt: Vec<FreshPrompt>,
}

/// Reads a fresh-prompt file, each prompt checked to describe a test item of `corpus`.
pub fn read_fresh(path: &Path, corpus: &Corpus) -> Result<Vec<FreshPrompt>, RunError> {
    let input = |reason: String| RunError::Input {
        path: path.to_owned(),
        reason,
    };
    let text = std::fs::read_to_string(path).map_err(|source| RunError::Io {
        path: path.to_owned(),
        source,
    })?;
    let file: FreshFile = toml::from_str(&text).map_err(|e| input(e.to_string()))?;
    if file.prompt.is_empty() {
        return Err(input("no [[prompt]] entries".into()));
    }
    for (k, p) in file.prompt.iter().enumerate() {
        match corpus.get(&p.item) {
            None => {
                return Err(input(format!(
                    "prompt[{k}].item: `{}` is not in the corpus",
                    p.item
                )));
            }
            Some(i) if i.role != Role::Test => {
                return Err(input(format!(
                    "prompt[{k}].item: `{}` is a training item; fresh prompts describe test motions",
                    p.item
                )));
            }
            Some(_) if p.text.trim().is_empty() => {
                return Err(input(format!("prompt[{k}].text: empty")));
            }
            Some(_) => {}
        }
    }
    Ok(file.prompt)
}

/// Where the prompts and their ground truth come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PromptSplit {
    /// The suite file's prompts against the corpus's test motions (the tables).
    #[default]
    Test,
    /// The corpus's generator-validation prompts against their motions
    /// ([`Corpus::generator_validation`]), the baseline drawn from what generators train on:
    /// where recipes and sampling settings are chosen.
    Validation,
    /// The generator-validation motions asked for in wording no caption uses
    /// ([`Corpus::generator_validation_reworded`]): how the generator takes words it has not
    /// read, as the suite's held-out phrasings ask, without reading the suite.
    ValidationWording,
    /// Prompts written by hand for test motions ([`FRESH`]), phrased like none of the templates:
    /// what a new user types. FID's reference and the baseline as for the test split.
    Fresh,
}

impl PromptSplit {
    pub fn name(self) -> &'static str {
        match self {
            PromptSplit::Test => "test",
            PromptSplit::Validation => "validation",
            PromptSplit::ValidationWording => "validation-wording",
            PromptSplit::Fresh => "fresh",
        }
    }
}

impl std::str::FromStr for PromptSplit {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        [
            PromptSplit::Test,
            PromptSplit::Validation,
            PromptSplit::ValidationWording,
            PromptSplit::Fresh,
        ]
        .into_iter()
        .find(|p| p.name() == s)
        .ok_or_else(|| format!("`{s}`: expected test, validation, validation-wording or fresh"))
    }
}

/// What to evaluate and how.
#[derive(Debug, Clone)]
pub struct GeneratorEvaluation {
    pub generator: PathBuf,
    pub split: PromptSplit,
    /// The test split's prompts (one a line) or the fresh split's file ([`read_fresh`]); unread
    /// for validation. Only the first `prompts` with `Some`.
    pub suite: PathBuf,
    pub prompts: Option<usize>,
    pub tmr: PathBuf,
    /// The corpus folder: ground truth, prompt lengths, the nearest-clip baseline, the caption
    /// cache.
    pub corpus: PathBuf,
    /// Length of prompts that are not test captions (s).
    pub seconds: f64,
    /// The ODE sampler (each batch of [`GENERATE_BATCH`] prompts offsets its seed by its first
    /// prompt, so a prompt's motion does not depend on the batch size).
    pub sample: SampleOptions,
    /// Each generated motion settled on the ground after sampling
    /// ([`gentrack_motion::contact::settle_on_ground`]).
    pub settle_on_ground: bool,
    /// Motions per row the tracker executes (0: none), the first of the suite.
    pub execute: usize,
    pub tracker: PathBuf,
    pub engine: EngineKind,
    /// Progress bars on stderr.
    pub progress: bool,
}

/// A row's motions executed by the frozen tracker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Execution {
    pub tracker: PathBuf,
    pub cases: usize,
    /// Executions that never fell by the fall-only rule (%).
    pub succ_percent: f64,
    /// The wrapped joint error over the 29 joints (rad), every 30 FPS frame of every case
    /// weighing the same.
    pub e_joint_rad: f64,
    /// Key-body error (m), frame-weighted over the cases.
    pub e_key_m: f64,
    /// Executions with an unexpected fall (%, a diagnostic; reports from before it have none).
    #[serde(default)]
    pub unexpected_fall_percent: Option<f64>,
}

/// One source of motions and what was measured on them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SourceRow {
    pub row: String,
    pub motions: usize,
    /// The semantic metrics, once the row has a full R-precision batch.
    pub r_precision_top1: Option<f64>,
    pub r_precision_top2: Option<f64>,
    pub r_precision_top3: Option<f64>,
    pub mm_dist: Option<f64>,
    pub fid: Option<f64>,
    pub diversity: Option<f64>,
    /// Share passing every structural and plausibility check (`gentrack_motion::validity`).
    pub valid_frac: f64,
    /// Share the paper's admission rule lets in (well formed, no scene geometry needed; amplitude
    /// and speed ungated); reports from before it have none.
    #[serde(default)]
    pub admitted_frac: Option<f64>,
    /// Motions failing each check (`Reason::kind`; a motion once a kind, however many joints or
    /// frames offend): which checks the invalid share fails. Reports from before it have none.
    #[serde(default)]
    pub failing: BTreeMap<String, usize>,
    pub foot_skate_mps: f64,
    pub penetration_mm: f64,
    pub jerk_mps3: f64,
    pub limit_saturation_frac: f64,
    pub root_speed_mps: f64,
    pub execution: Option<Execution>,
}

/// The evaluation of one generator (`report.json` of `gentrack eval generator --out`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeneratorReport {
    pub generator: PathBuf,
    pub tmr: PathBuf,
    /// Reports from before validation existed are of the test split.
    #[serde(default)]
    pub split: PromptSplit,
    /// The prompts' file (test, fresh) or the corpus folder (validation).
    pub suite: PathBuf,
    pub prompts: usize,
    pub steps: usize,
    pub solver: gentrack_flow::Solver,
    pub guidance: f64,
    /// Reports from before it guided every step.
    #[serde(default)]
    pub guidance_interval: gentrack_flow::GuidanceInterval,
    /// Whether sampling clipped each step into the joint limits (reports from before it could
    /// did not).
    #[serde(default)]
    pub hold_joint_limits: bool,
    /// The Gaussian smoothing's standard deviation (frames) of each step's clean prediction; 0
    /// (and in reports from before it existed) none.
    #[serde(default)]
    pub smoothing_frames: f64,
    /// Whether each sampled motion was settled on the ground (reports from before it could were
    /// not).
    #[serde(default)]
    pub settle_on_ground: bool,
    pub seed: u64,
    pub engine: String,
    pub generate_ms_per_motion: f64,
    pub rows: Vec<SourceRow>,
}

/// What `generator` reads for `texts`, through the caches of the corpus at `corpus`: each
/// pooled embedding and, for a network that reads text tokens, the encoder's token outputs.
pub fn prompt_input(
    corpus: &Path,
    generator: &Generator,
    texts: &[&str],
) -> Result<Vec<PromptEmbedding>, RunError> {
    Ok(gentrack_text::embed_cached_rows(
        &corpus.join(gentrack_corpus::EMBEDDINGS),
        texts,
        generator.config().text_tokens,
    )?
    .into_iter()
    .map(PromptEmbedding::from)
    .collect())
}

/// Reads a suite: one prompt a line, blank lines skipped.
pub fn read_suite(path: &Path) -> Result<Vec<String>, RunError> {
    let text = std::fs::read_to_string(path).map_err(|source| RunError::Io {
        path: path.to_owned(),
        source,
    })?;
    let prompts: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(str::to_owned)
        .collect();
    if prompts.is_empty() {
        return Err(RunError::Input {
            path: path.to_owned(),
            reason: "no prompts (one a line)".into(),
        });
    }
    Ok(prompts)
}

fn cosine(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

/// A generator's row label: its file stem.
fn generator_label(path: &Path) -> String {
    path.file_stem()
        .map_or("generator".into(), |s| s.to_string_lossy().into_owned())
}

/// A source's motions, by prompt index.
struct Source {
    label: String,
    motions: Vec<(usize, Motion38)>,
}

fn load_error(path: &Path) -> impl FnOnce(gentrack_flow::FlowError) -> RunError + '_ {
    move |e| RunError::Load {
        path: path.to_owned(),
        source: Box::new(e),
    }
}

/// Each prompt's ground truth: the first of `items` that has it as a caption.
fn truth_by_caption<'c>(items: &[&'c Item], prompts: &[String]) -> Vec<Option<&'c Item>> {
    let index = gentrack_corpus::first_item_by_caption(items.iter().copied());
    prompts
        .iter()
        .map(|p| index.get(p.as_str()).copied())
        .collect()
}

/// Measures the generator of `e`.
pub fn evaluate_generator(e: &GeneratorEvaluation) -> Result<GeneratorReport, RunError> {
    let corpus = Corpus::load(&e.corpus).map_err(|source| RunError::Input {
        path: e.corpus.clone(),
        reason: format!("{source} (build it with `gentrack corpus build`)"),
    })?;
    // The prompts, the ground truth of each (if it has one), FID's reference motions and the items
    // the nearest-clip baseline retrieves from.
    let test_items: Vec<&Item> = corpus.items_of(Role::Test).collect();
    let (source_path, mut prompts, mut truth_of, reference_items, baseline_items) = match e.split {
        PromptSplit::Test => {
            let prompts = read_suite(&e.suite)?;
            let truth = truth_by_caption(&test_items, &prompts);
            let train = corpus.items_of(Role::Train).collect();
            (e.suite.clone(), prompts, truth, test_items, train)
        }
        PromptSplit::Validation => {
            let items: Vec<&Item> = corpus.generator_validation().collect();
            let prompts = corpus.generator_validation_prompts();
            let truth = truth_by_caption(&items, &prompts);
            (
                e.corpus.clone(),
                prompts,
                truth,
                items,
                corpus.generator_training(),
            )
        }
        PromptSplit::ValidationWording => {
            let (prompts, truth) = corpus
                .generator_validation_reworded()
                .into_iter()
                .map(|(text, item)| (text, Some(item)))
                .unzip();
            (
                e.corpus.clone(),
                prompts,
                truth,
                corpus.generator_validation().collect(),
                corpus.generator_training(),
            )
        }
        PromptSplit::Fresh => {
            let fresh = read_fresh(&e.suite, &corpus)?;
            let truth = fresh.iter().map(|p| corpus.get(&p.item)).collect();
            let prompts = fresh.into_iter().map(|p| p.text).collect();
            let train = corpus.items_of(Role::Train).collect();
            (e.suite.clone(), prompts, truth, test_items, train)
        }
    };
    if prompts.is_empty() {
        return Err(RunError::Input {
            path: source_path,
            reason: format!("no {} prompts", e.split.name()),
        });
    }
    if let Some(n) = e.prompts {
        if n == 0 {
            return Err(RunError::Input {
                path: source_path,
                reason: "asked for 0 prompts (at least 1)".into(),
            });
        }
        prompts.truncate(n);
        truth_of.truncate(n);
    }
    let device = gentrack_policy::candle_device();
    let generator = Generator::load(&e.generator, &device).map_err(load_error(&e.generator))?;
    let tmr = Tmr::load(&e.tmr, &device).map_err(|source| RunError::Load {
        path: e.tmr.clone(),
        source: Box::new(source),
    })?;
    let max_frames = generator.config().max_frames;
    let embed = |texts: &[&str]| -> Result<Vec<Vec<f32>>, RunError> {
        Ok(gentrack_text::embed_cached(
            &e.corpus.join(gentrack_corpus::EMBEDDINGS),
            texts,
        )?)
    };
    let bar = |len: usize, what: &str| {
        if e.progress {
            ProgressBar::new(len as u64).with_style(
                ProgressStyle::with_template(&format!("{what} {{bar:30}} {{pos}}/{{len}} {{eta}}"))
                    .expect("valid template"),
            )
        } else {
            ProgressBar::hidden()
        }
    };

    // A prompt with ground truth has that item's length.
    let fallback = (e.seconds * MOTION_FPS).round() as usize + 1;
    let lengths: Vec<usize> = truth_of
        .iter()
        .map(|t| t.map_or(fallback, |i| i.frames).min(max_frames))
        .collect();
    let refs: Vec<&str> = prompts.iter().map(String::as_str).collect();
    // Retrieval and the metrics use the pooled embedding.
    let prompt_input = prompt_input(&e.corpus, &generator, &refs)?;
    let prompt_emb: Vec<&[f32]> = prompt_input.iter().map(|p| p.pooled.as_slice()).collect();

    let model = Model::load_g1()?;
    let kin = Kinematics::new(&model);
    let b = bar(prompts.len(), "generating");
    let clock = std::time::Instant::now();
    let mut generated = Vec::with_capacity(prompts.len());
    for start in (0..prompts.len()).step_by(GENERATE_BATCH) {
        let end = (start + GENERATE_BATCH).min(prompts.len());
        let opts = SampleOptions {
            seed: e.sample.seed.wrapping_add(start as u64),
            ..e.sample
        };
        let out = generator.sample(&prompt_input[start..end], &lengths[start..end], &opts)?;
        generated.extend(out.into_iter().enumerate().map(|(k, m)| (start + k, m)));
        b.set_position(end as u64);
    }
    b.finish_and_clear();
    if e.settle_on_ground {
        for (_, m) in &mut generated {
            *m = gentrack_motion::contact::settle_on_ground(m, &model, &kin)?;
        }
    }
    let generate_ms = clock.elapsed().as_secs_f64() * 1e3 / prompts.len() as f64;

    // The nearest training clip by caption embedding: retrieval, not generation.
    let train = baseline_items;
    let train_texts: Vec<&str> = train
        .iter()
        .flat_map(|i| i.captions.iter().map(String::as_str))
        .collect();
    let owner: Vec<usize> = train
        .iter()
        .enumerate()
        .flat_map(|(k, i)| std::iter::repeat_n(k, i.captions.len()))
        .collect();
    let train_emb = embed(&train_texts)?;
    if train_emb.is_empty() {
        return Err(RunError::Input {
            path: e.corpus.clone(),
            reason: "no training captions (the nearest-clip baseline needs them)".into(),
        });
    }
    let truncated = |item: &Item| {
        let mut m = corpus.motion(item);
        m.data.truncate(max_frames);
        m
    };
    let nearest: Vec<(usize, Motion38)> = prompt_emb
        .iter()
        .enumerate()
        .map(|(p, q)| {
            let best = (0..train_emb.len())
                .max_by(|&a, &b| cosine(q, &train_emb[a]).total_cmp(&cosine(q, &train_emb[b])))
                .expect("checked: training captions");
            (p, truncated(train[owner[best]]))
        })
        .collect();
    let truth: Vec<(usize, Motion38)> = truth_of
        .iter()
        .enumerate()
        .filter_map(|(p, t)| t.map(|i| (p, truncated(i))))
        .collect();
    let name = generator_label(&e.generator);
    let mut sources = Vec::new();
    if !truth.is_empty() {
        sources.push(Source {
            label: format!(
                "ground truth ({} motions)",
                match e.split {
                    PromptSplit::Validation | PromptSplit::ValidationWording => "validation",
                    PromptSplit::Test | PromptSplit::Fresh => "test",
                }
            ),
            motions: truth,
        });
    }
    sources.push(Source {
        label: name,
        motions: generated,
    });
    sources.push(Source {
        label: "nearest training clip by text".into(),
        motions: nearest,
    });

    // FID's reference: every ground-truth motion of the split.
    let test_motions: Vec<Motion38> = reference_items.iter().map(|i| truncated(i)).collect();
    let reference_latents = tmr.encode_motions(&test_motions)?;
    let text_latents = tmr.encode_texts(&prompt_emb)?;

    let mut tracker = if e.execute > 0 {
        Some(Tracker::load(&e.tracker, &model)?)
    } else {
        None
    };
    let mut engine = EngineSpec::new(e.engine, SimConfig::default()).build(&model)?;

    let mut rows = Vec::new();
    for source in &sources {
        let motions: Vec<Motion38> = source.motions.iter().map(|(_, m)| m.clone()).collect();
        let latents = tmr.encode_motions(&motions)?;
        let texts: Vec<Vec<f32>> = source
            .motions
            .iter()
            .map(|(p, _)| text_latents[*p].clone())
            .collect();
        let semantic = if latents.len() >= gentrack_tmr::metrics::R_PRECISION_BATCH {
            Some(gentrack_tmr::metrics::semantic_metrics(
                &latents,
                &texts,
                &reference_latents,
                e.sample.seed,
            )?)
        } else {
            None
        };
        let (mut valid, mut admitted) = (0usize, 0usize);
        let mut failing = BTreeMap::<String, usize>::new();
        let mut quality = Vec::with_capacity(motions.len());
        for m in &motions {
            let problems = gentrack_motion::validity::check_motion38(
                m,
                &kin,
                &gentrack_motion::ValidityConfig::default(),
            );
            valid += usize::from(problems.is_empty());
            admitted += usize::from(gentrack_motion::validity::admits(&problems));
            let kinds: BTreeSet<&str> = problems.iter().map(|r| r.kind()).collect();
            for kind in kinds {
                *failing.entry(kind.to_owned()).or_default() += 1;
            }
            let clip = rep38::decode(m)?;
            quality.push(reference_quality(
                &clip,
                &model,
                &ReferenceConfig::default(),
            )?);
        }
        let execution = match tracker.as_mut() {
            None => None,
            Some(t) => {
                let n = e.execute.min(motions.len());
                let b = bar(n, &format!("executing {}", source.label));
                let (mut succ, mut falls, mut frames, mut e_key_sum, mut e_joint_sum) =
                    (0usize, 0usize, 0usize, 0.0, 0.0);
                for (k, (p, m)) in source.motions.iter().take(n).enumerate() {
                    let case = Case {
                        split: source.label.clone(),
                        id: format!("prompt {p}"),
                        clip: rep38::decode(m)?,
                    };
                    let r = rollout(engine.as_mut(), &model, &kin, t, &case)?;
                    succ += usize::from(!r.metrics.fell);
                    falls += usize::from(r.unexpected_fall.is_some());
                    frames += r.metrics.frames;
                    e_key_sum += r.metrics.e_g_sum_m;
                    e_joint_sum += r.joint_error_sum_rad;
                    b.set_position(k as u64 + 1);
                }
                b.finish_and_clear();
                Some(Execution {
                    tracker: e.tracker.clone(),
                    cases: n,
                    succ_percent: 100.0 * succ as f64 / n.max(1) as f64,
                    e_joint_rad: e_joint_sum / frames.max(1) as f64,
                    e_key_m: e_key_sum / frames.max(1) as f64,
                    unexpected_fall_percent: Some(100.0 * falls as f64 / n.max(1) as f64),
                })
            }
        };
        rows.push(SourceRow {
            row: source.label.clone(),
            motions: motions.len(),
            r_precision_top1: semantic.map(|s| s.r_precision.top1),
            r_precision_top2: semantic.map(|s| s.r_precision.top2),
            r_precision_top3: semantic.map(|s| s.r_precision.top3),
            mm_dist: semantic.map(|s| s.mm_dist),
            fid: semantic.map(|s| s.fid),
            diversity: semantic.map(|s| s.diversity),
            valid_frac: valid as f64 / motions.len().max(1) as f64,
            admitted_frac: Some(admitted as f64 / motions.len().max(1) as f64),
            failing,
            foot_skate_mps: mean(quality.iter().map(|q| q.foot_skate_mps)),
            penetration_mm: mean(quality.iter().map(|q| q.penetration_mm)),
            jerk_mps3: mean(quality.iter().map(|q| q.jerk_mps3)),
            limit_saturation_frac: mean(quality.iter().map(|q| q.limit_saturation_frac)),
            root_speed_mps: mean(quality.iter().map(|q| q.root_speed_mps)),
            execution,
        });
    }
    Ok(GeneratorReport {
        generator: e.generator.clone(),
        tmr: e.tmr.clone(),
        split: e.split,
        suite: source_path,
        prompts: prompts.len(),
        steps: e.sample.steps,
        solver: e.sample.solver,
        guidance: e.sample.guidance,
        guidance_interval: e.sample.guidance_interval,
        hold_joint_limits: e.sample.hold_joint_limits,
        smoothing_frames: e.sample.smoothing_frames,
        settle_on_ground: e.settle_on_ground,
        seed: e.sample.seed,
        engine: e.engine.name().to_owned(),
        generate_ms_per_motion: generate_ms,
        rows,
    })
}

/// A table cell: `x` with `digits` decimals, or `-`.
fn cell(x: Option<f64>, digits: usize) -> String {
    x.filter(|x| x.is_finite())
        .map_or("-".into(), |x| format!("{x:.digits$}"))
}

impl GeneratorReport {
    /// Writes `report.json` and `report.md` into `out`, each atomically.
    pub fn write(&self, out: &Path) -> Result<(), RunError> {
        crate::run::write_json_and_markdown(out, self, &self.markdown())
    }

    /// The row of the generator itself.
    pub fn generator_row(&self) -> Option<&SourceRow> {
        let name = generator_label(&self.generator);
        self.rows.iter().find(|r| r.row == name)
    }

    /// The two tables as Markdown: semantic metrics and execution, then the reference-only
    /// diagnostics.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "{} on {}{} ({} prompts; {} {} steps, w = {}{}{}{}{}; TMR-G1 {})\n\n\
             | source | motions | R@1 | R@2 | R@3 | MM-Dist | FID | Diversity | Succ (%) | E_joint (rad) | E_key (m) |\n\
             |---|---|---|---|---|---|---|---|---|---|---|\n",
            self.generator.display(),
            self.suite.display(),
            match self.split {
                PromptSplit::Test => "",
                PromptSplit::Validation => "'s generator-validation prompts",
                PromptSplit::ValidationWording =>
                    "'s generator-validation prompts, reworded in synonyms no caption uses",
                PromptSplit::Fresh => " (hand-written prompts of test motions)",
            },
            self.prompts,
            match self.solver {
                gentrack_flow::Solver::Euler => "euler",
                gentrack_flow::Solver::Heun => "heun",
            },
            self.steps,
            self.guidance,
            if self.guidance_interval.is_full() {
                String::new()
            } else {
                format!(
                    " on flow times ({}, {}]",
                    self.guidance_interval.lo, self.guidance_interval.hi
                )
            },
            if self.hold_joint_limits {
                ", held in the joint limits"
            } else {
                ""
            },
            if self.smoothing_frames > 0.0 {
                format!(", smoothed over {} frames", self.smoothing_frames)
            } else {
                String::new()
            },
            if self.settle_on_ground {
                ", settled on the ground"
            } else {
                ""
            },
            self.tmr.display(),
        );
        for r in &self.rows {
            let x = r.execution.as_ref();
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                r.row,
                r.motions,
                cell(r.r_precision_top1, 3),
                cell(r.r_precision_top2, 3),
                cell(r.r_precision_top3, 3),
                cell(r.mm_dist, 3),
                cell(r.fid, 4),
                cell(r.diversity, 3),
                cell(x.map(|x| x.succ_percent), 1),
                cell(x.map(|x| x.e_joint_rad), 3),
                cell(x.map(|x| x.e_key_m), 3),
            ));
        }
        s.push_str(
            "\nReference-only diagnostics (no physics)\n\n\
             | source | valid (%) | admitted (%) | foot skate (m/s) | penetration (mm) | jerk (m/s^3) | limit saturation (%) | root speed (m/s) |\n\
             |---|---|---|---|---|---|---|---|\n",
        );
        for r in &self.rows {
            s.push_str(&format!(
                "| {} | {:.1} | {} | {} | {} | {} | {:.2} | {} |\n",
                r.row,
                100.0 * r.valid_frac,
                cell(r.admitted_frac.map(|f| 100.0 * f), 1),
                cell(Some(r.foot_skate_mps), 3),
                cell(Some(r.penetration_mm), 1),
                cell(Some(r.jerk_mps3), 1),
                100.0 * r.limit_saturation_frac,
                cell(Some(r.root_speed_mps), 2),
            ));
        }
        let failing: Vec<String> = self
            .rows
            .iter()
            .filter(|r| !r.failing.is_empty())
            .map(|r| {
                let kinds: Vec<String> = r
                    .failing
                    .iter()
                    .map(|(kind, n)| {
                        format!(
                            "{kind} {:.1} %",
                            100.0 * *n as f64 / r.motions.max(1) as f64
                        )
                    })
                    .collect();
                format!("- {}: {}\n", r.row, kinds.join(", "))
            })
            .collect();
        if !failing.is_empty() {
            s.push_str("\nMotions failing each check (a motion may fail several)\n\n");
            s.extend(failing);
        }
        s.push_str(&format!(
            "\nGeneration: {:.1} ms per motion (batches of {GENERATE_BATCH}).\n",
            self.generate_ms_per_motion
        ));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_g0_report_reads_back_and_renders() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../assets/generator/g0.eval/report.json");
        let report: GeneratorReport = gentrack_records::read_json(&path).unwrap();
        assert_eq!(report.prompts, 1024);
        let g0 = report.generator_row().expect("G_0's own row");
        assert_eq!(g0.row, "g0");
        let x = g0.execution.as_ref().expect("executed by the judge");
        assert_eq!(x.cases, 256);
        assert!((0.0..=100.0).contains(&x.succ_percent));
        let md = report.markdown();
        assert!(md.contains("| g0 | 1024 |"), "{md}");
        assert!(md.contains("Reference-only diagnostics"));
        assert!(g0.failing.is_empty(), "written before the breakdown");
        assert!(!md.contains("failing each check"), "{md}");
        let mut broken = report.clone();
        let row = broken.rows.iter_mut().find(|r| r.row == "g0").unwrap();
        row.failing = BTreeMap::from([("joint_jump".into(), 128), ("joint_limit".into(), 1)]);
        let md = broken.markdown();
        assert!(
            md.contains("- g0: joint_jump 12.5 %, joint_limit 0.1 %"),
            "{md}"
        );
    }

    #[test]
    fn fresh_prompts_must_describe_test_items_and_are_refused_naming_the_field() {
        let item = |id: &str, role: Role| Item {
            id: id.into(),
            origin: gentrack_corpus::Origin::Registry {
                clip: "c".into(),
                start_s: 0.0,
                end_s: 1.0,
            },
            role,
            composition: "wave".into(),
            actions: vec!["wave".into()],
            captions: vec!["A person waves.".into()],
            written: "hand".into(),
            offset: 0,
            frames: 1,
        };
        let corpus = Corpus {
            config: gentrack_corpus::CorpusConfig::default(),
            items: vec![item("held", Role::Test), item("seen", Role::Train)],
            frames: vec![[0.0; gentrack_motion::rep38::FRAME_DIM]],
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fresh.toml");
        let read = |text: &str| {
            std::fs::write(&path, text).unwrap();
            read_fresh(&path, &corpus)
        };
        let ok = read("[[prompt]]\nitem = \"held\"\ntext = \"say hi with one hand\"\n").unwrap();
        assert_eq!(ok[0].text, "say hi with one hand");
        for (text, want) in [
            (
                "[[prompt]]\nitem = \"seen\"\ntext = \"hi\"\n",
                "prompt[0].item: `seen` is a training item",
            ),
            (
                "[[prompt]]\nitem = \"none\"\ntext = \"hi\"\n",
                "prompt[0].item: `none` is not in the corpus",
            ),
            (
                "[[prompt]]\nitem = \"held\"\ntext = \" \"\n",
                "prompt[0].text: empty",
            ),
            (
                "[[prompt]]\nitem = \"held\"\ntext = \"hi\"\nlength = 3\n",
                "unknown field",
            ),
            ("prompt = []\n", "no [[prompt]]"),
        ] {
            let e = read(text).unwrap_err().to_string();
            assert!(e.contains("fresh.toml") && e.contains(want), "{e}");
        }
    }

    #[test]
    fn the_shipped_fresh_prompts_are_distinct_and_phrased_unlike_the_templates() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../")
            .join(FRESH);
        let file: FreshFile = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(file.prompt.len(), 64);
        let items: std::collections::BTreeSet<&str> =
            file.prompt.iter().map(|p| p.item.as_str()).collect();
        assert_eq!(items.len(), 64, "one prompt per test motion");
        // None opens as a template's caption does (a subject of theirs and a capital).
        for p in &file.prompt {
            for subject in [
                "A person ",
                "The robot ",
                "Someone ",
                "A humanoid robot ",
                "The humanoid ",
            ] {
                assert!(!p.text.starts_with(subject), "{}", p.text);
            }
        }
    }

    #[test]
    fn a_suite_without_prompts_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("suite.txt");
        std::fs::write(&path, "\n  \n").unwrap();
        let e = read_suite(&path).unwrap_err().to_string();
        assert!(e.contains("suite.txt") && e.contains("no prompts"), "{e}");
        std::fs::write(&path, "a person waves\n\nwalks forward \n").unwrap();
        assert_eq!(
            read_suite(&path).unwrap(),
            ["a person waves", "walks forward"]
        );
    }
}
