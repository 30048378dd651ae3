//! Conditional flow matching: the training loss and a trainer that saves and resumes exactly.
//!
//! For a normalised clip `x0` with text `y`, draw `s` (see [`TimeSampling`]) and `eps ~ N(0, I)`,
//! form `x_s = (1 - s) x0 + s eps` and regress the network's velocity on `eps - x0`:
//!
//! ```text
//! loss = sum_{b, t < len_b, k} (v(x_s, s, y)_{btk} - (eps - x0)_{btk})^2 / (38 sum_b len_b)
//! ```
//!
//! a mean over valid frames only, so padding changes nothing. With probability `cond_dropout`, `y`
//! is replaced by the learned null embedding (the unconditional branch of guidance).
//!
//! Where the config weights them, each clip's error gains joint-smoothness terms on the clean
//! motion the velocity implies, `x0_hat = x_s - s v`, whose error against `x0` is `-s (v - target)`:
//! with `D_1 r_t = r_{t+1} - r_t` and `D_2 r_t = r_{t+2} - 2 r_{t+1} + r_t` over the joint channels
//! `Q` (29 of the 38),
//!
//! ```text
//! e_b += sum_o w_o s_b^2 sum_{t < len_b - o, k in Q} (D_o (v - target))_{tk}^2 / (29 (len_b - o))
//! ```
//!
//! (`w_1` the velocity weight, `w_2` the acceleration weight; without the `s_b^2` where the
//! config's [`crate::SmoothnessSpace`] is the velocity's), and the batch's loss stays
//! `sum_b e_b len_b / sum_b len_b`. A residual constant over a clip's frames costs these terms
//! nothing: they charge only the frame-to-frame wobble that jerk measures.
//!
//! Where the config asks for them, a clip's text condition is perturbed before the network reads
//! it ([`FlowConfig::text_noise`], [`FlowConfig::token_dropout`]), from a stream of its own
//! (`Noise::fork(seed ^ TEXT_PERTURBATION_SALT, b)`), so a run without them draws what it drew
//! before they existed.
//!
//! Randomness: clip `b` of a batch draws, from its own stream `Noise::fork(seed, b)`, whether its
//! text is dropped, its `s`, the start of its window when it is longer than `max_frames`, then its
//! noise for its valid frames: its loss does not depend on the rest of the batch. The trainer's
//! seed for step `n` is a hash of its seed and `n` ([`step_seed`]), so a run resumed from step `n` draws what the
//! uninterrupted run would have, and continues identically given the saved optimiser moments.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};

use gentrack_device::Backend;
use gentrack_motion::rep38;
use gentrack_optim::Adam;
use gentrack_rng::Noise;

use crate::average::WeightAverage;
use crate::config::{FlowConfig, SmoothnessSpace, TimeSampling};
use crate::cpu::learner::CpuLearner;
use crate::generator::{Generator, Provenance, read_metadata, write_safetensors};
use crate::model::{FlowModel, TextBatch};
use crate::prompt::TokenRows;
use crate::sample::Padding;
use crate::stats::Frame;
use crate::{FlowError, Result};

/// Format tag of the optimiser sidecar.
pub const OPTIMISER_FORMAT: &str = "gentrack-flow-adam-v1";

/// Name prefix of the raw training weights in the optimiser sidecar of a run that averages its
/// weights (its generator file holds the average, what sampling uses).
pub const RAW_WEIGHTS_PREFIX: &str = "weights.";

/// One training pair: normalised frames and their text embedding.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowExample {
    pub frames: Vec<Frame>,
    /// The pooled embedding.
    pub text: Vec<f32>,
    /// The encoder's per-token outputs `[L, text_dim]`; empty for a network without text tokens.
    pub tokens: Vec<f32>,
}

impl FlowExample {
    /// `frames` (normalised) under `prompt`'s embeddings.
    pub fn new(frames: Vec<Frame>, prompt: &impl crate::prompt::Prompt) -> FlowExample {
        FlowExample {
            frames,
            text: prompt.pooled().to_vec(),
            tokens: prompt.tokens().to_vec(),
        }
    }
}

impl crate::prompt::Prompt for FlowExample {
    fn pooled(&self) -> &[f32] {
        &self.text
    }
    fn tokens(&self) -> &[f32] {
        &self.tokens
    }
}

/// The loss of a batch.
#[derive(Debug, Clone)]
pub struct FlowLoss {
    /// Scalar: the masked mean over every valid element of the batch.
    pub total: Tensor,
    /// `[B]`: each clip's mean over its own valid elements.
    pub per_clip: Tensor,
}

fn draw_time(sampling: TimeSampling, noise: &mut Noise) -> f64 {
    match sampling {
        TimeSampling::Uniform => noise.unit(),
        TimeSampling::LogitNormal { mean, std } => {
            1.0 / (1.0 + (-(mean + std * noise.normal())).exp())
        }
    }
}

/// Salt of the streams that perturb the text condition (see the module docs).
const TEXT_PERTURBATION_SALT: u64 = 0x7_E470_015E;

/// Adds to each number of `row` a normal draw of `scale` times the row's root mean square: the
/// same relative perturbation whatever the scale of the encoder output the row holds.
fn add_relative_noise(row: &mut [f32], scale: f64, noise: &mut Noise) {
    let rms = (row.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>() / row.len() as f64).sqrt();
    for x in row {
        *x += (scale * rms * noise.normal()) as f32;
    }
}

/// [`FlowConfig::text_noise`] and [`FlowConfig::token_dropout`] on the clips whose text is kept.
fn perturb_text(
    c: &FlowConfig,
    seed: u64,
    drop: &[bool],
    text: &mut [f32],
    tokens: &mut TokenRows,
) {
    let k = c.text_dim;
    for (b, _) in drop.iter().enumerate().filter(|(_, d)| !**d) {
        let mut noise = Noise::fork(seed ^ TEXT_PERTURBATION_SALT, b as u64);
        add_relative_noise(&mut text[b * k..(b + 1) * k], c.text_noise, &mut noise);
        for l in 0..tokens.len {
            let at = b * tokens.len + l;
            if !tokens.valid[at] {
                continue;
            }
            let row = &mut tokens.rows[at * k..(at + 1) * k];
            if l > 0 && noise.chance(c.token_dropout) {
                tokens.valid[at] = false;
                row.fill(0.0);
            } else {
                add_relative_noise(row, c.text_noise, &mut noise);
            }
        }
    }
}

/// A batch's draws (see the module docs): the noised frames, the regression target, the flow
/// times, which texts are dropped, and the padding.
pub(crate) struct Draws {
    /// `[B, T, 38]`, row-major, 0 on padding.
    pub xs: Vec<f32>,
    /// `eps - x0`, `[B, T, 38]`, 0 on padding.
    pub target: Vec<f32>,
    pub times: Vec<f32>,
    pub drop: Vec<bool>,
    pub lengths: Vec<usize>,
    /// Frames after padding (a multiple of the patch).
    pub frames: usize,
    /// `[B, text_dim]`.
    pub text: Vec<f32>,
    /// The batch's token rows (none for a network without text tokens).
    pub tokens: TokenRows,
}

impl Draws {
    pub(crate) fn new(c: &FlowConfig, batch: &[FlowExample], seed: u64) -> Result<Draws> {
        if batch.is_empty() {
            return Err(FlowError::Input("an empty training batch".into()));
        }
        let dim = c.frame_dim;
        let mut drop = Vec::with_capacity(batch.len());
        let mut times = Vec::with_capacity(batch.len());
        let mut windows = Vec::with_capacity(batch.len());
        let mut streams = Vec::with_capacity(batch.len());
        for (b, ex) in batch.iter().enumerate() {
            if ex.frames.is_empty() || ex.text.len() != c.text_dim {
                return Err(FlowError::Input(format!(
                    "training clip {b}: {} frames and {} text numbers (the model takes {})",
                    ex.frames.len(),
                    ex.text.len(),
                    c.text_dim
                )));
            }
            let mut noise = Noise::fork(seed, b as u64);
            drop.push(noise.chance(c.cond_dropout));
            times.push(draw_time(c.time_sampling, &mut noise));
            let len = ex.frames.len().min(c.max_frames);
            let start = if ex.frames.len() > len {
                noise.below(ex.frames.len() - len + 1)
            } else {
                0
            };
            windows.push(&ex.frames[start..start + len]);
            streams.push(noise);
        }
        let lengths: Vec<usize> = windows.iter().map(|w| w.len()).collect();
        let t = c.padded_frames(lengths.iter().copied().max().unwrap_or(0));
        let mut xs = vec![0f32; batch.len() * t * dim];
        let mut target = vec![0f32; batch.len() * t * dim];
        for (b, window) in windows.iter().enumerate() {
            let s = times[b] as f32;
            for (i, frame) in window.iter().enumerate() {
                let at = (b * t + i) * dim;
                for k in 0..dim {
                    let eps = streams[b].normal() as f32;
                    xs[at + k] = (1.0 - s) * frame[k] + s * eps;
                    target[at + k] = eps - frame[k];
                }
            }
        }
        let mut text: Vec<f32> = batch.iter().flat_map(|e| e.text.iter().copied()).collect();
        let mut tokens = TokenRows::of(c, batch)?;
        if c.text_noise > 0.0 || c.token_dropout > 0.0 {
            perturb_text(c, seed, &drop, &mut text, &mut tokens);
        }
        Ok(Draws {
            xs,
            target,
            times: times.iter().map(|&s| s as f32).collect(),
            drop,
            lengths,
            frames: t,
            text,
            tokens,
        })
    }

    /// `[B, T]`, 1 on valid frames.
    pub(crate) fn mask(&self) -> Vec<f32> {
        let t = self.frames;
        let mut m = vec![0f32; self.lengths.len() * t];
        for (b, &len) in self.lengths.iter().enumerate() {
            m[b * t..b * t + len].fill(1.0);
        }
        m
    }

    /// The masked mean's divisor: valid elements in the batch.
    pub(crate) fn elements(&self, dim: usize) -> usize {
        self.lengths.iter().sum::<usize>() * dim
    }

    /// The joint-smoothness terms `c` weights (see the module docs), each with its stencil and
    /// its coefficient a clip, `w_o s_b^2 / (29 (len_b - o))` (`w_o / (29 (len_b - o))` on the
    /// velocity; 0 for a clip too short for it).
    pub(crate) fn smoothness(&self, c: &FlowConfig) -> Vec<SmoothnessTerm> {
        [
            (c.joint_velocity_weight, VELOCITY_STENCIL),
            (c.joint_acceleration_weight, ACCELERATION_STENCIL),
        ]
        .into_iter()
        .filter(|(w, _)| *w > 0.0)
        .map(|(w, stencil)| {
            let order = stencil.len() - 1;
            let coefficients = self
                .lengths
                .iter()
                .zip(&self.times)
                .map(|(&len, &s)| {
                    if len > order {
                        let time = match c.smoothness_space {
                            SmoothnessSpace::Motion => f64::from(s).powi(2),
                            SmoothnessSpace::Velocity => 1.0,
                        };
                        (w * time / (JOINTS * (len - order)) as f64) as f32
                    } else {
                        0.0
                    }
                })
                .collect();
            SmoothnessTerm {
                stencil,
                coefficients,
            }
        })
        .collect()
    }
}

/// The joint channels the smoothness terms cover: `q29`, after `[dx, dy, z, r6]`.
pub(crate) const JOINTS: usize = rep38::FRAME_DIM - rep38::Q;

/// `D_1 r_t = r_{t+1} - r_t`.
const VELOCITY_STENCIL: &[f32] = &[-1.0, 1.0];
/// `D_2 r_t = r_{t+2} - 2 r_{t+1} + r_t`.
const ACCELERATION_STENCIL: &[f32] = &[1.0, -2.0, 1.0];

/// One weighted joint-smoothness term of a batch: `sum_j stencil[j] r_{t+j}` over the joint
/// channels, its square summed over a clip's frames and scaled by the clip's coefficient.
#[derive(Debug, Clone)]
pub(crate) struct SmoothnessTerm {
    pub stencil: &'static [f32],
    pub coefficients: Vec<f32>,
}

impl SmoothnessTerm {
    /// Frames the difference spans beyond its first.
    pub(crate) fn order(&self) -> usize {
        self.stencil.len() - 1
    }
}

/// The flow-matching loss of `batch` under `model`, with the draws of `seed` (see the module
/// docs); differentiable with respect to the model's variables.
pub fn flow_matching_loss(model: &FlowModel, batch: &[FlowExample], seed: u64) -> Result<FlowLoss> {
    let c = model.config();
    let draws = Draws::new(c, batch, seed)?;
    let (n, t, dim) = (batch.len(), draws.frames, c.frame_dim);
    let padding = Padding::new(&draws.lengths, c.patch, model.device())?;
    let device = model.device();
    let xs = Tensor::from_slice(&draws.xs, (n, t, dim), device)?;
    let target = Tensor::from_slice(&draws.target, (n, t, dim), device)?;
    let s = Tensor::from_slice(&draws.times, n, device)?;
    let text = TextBatch {
        pooled: Tensor::from_slice(&draws.text, (n, c.text_dim), device)?,
        tokens: draws.tokens.tensors(c.text_dim, device)?,
    };
    let proj = model.project(&text, &draws.drop)?;
    let v = model.forward(&xs, &s, &proj, padding.mask())?;
    let residual = padding.apply(&(v - target)?)?;
    let err = residual.sqr()?;
    let per_elem: Vec<f32> = draws
        .lengths
        .iter()
        .map(|&l| 1.0 / (l * dim) as f32)
        .collect();
    let mut per_clip = err
        .sum((1, 2))?
        .mul(&Tensor::from_vec(per_elem, n, device)?)?;
    let mut total = err
        .sum_all()?
        .affine(1.0 / draws.elements(dim) as f64, 0.0)?;
    let joints = residual.narrow(2, rep38::Q, JOINTS)?;
    let valid: usize = draws.lengths.iter().sum();
    let share: Vec<f32> = draws
        .lengths
        .iter()
        .map(|&l| l as f32 / valid as f32)
        .collect();
    let share = Tensor::from_vec(share, n, device)?;
    for term in draws.smoothness(c) {
        let order = term.order();
        if t <= order {
            continue;
        }
        let span = t - order;
        let mut d = joints
            .narrow(1, 0, span)?
            .affine(f64::from(term.stencil[0]), 0.0)?;
        for (j, &a) in term.stencil.iter().enumerate().skip(1) {
            d = (d + joints.narrow(1, j, span)?.affine(f64::from(a), 0.0)?)?;
        }
        // A difference counts where every frame it spans is valid.
        let mut m = vec![0f32; n * span];
        for (b, &len) in draws.lengths.iter().enumerate() {
            m[b * span..b * span + len.saturating_sub(order)].fill(1.0);
        }
        let m = Tensor::from_vec(m, (n, span, 1), device)?;
        let clip = d
            .sqr()?
            .broadcast_mul(&m)?
            .sum((1, 2))?
            .mul(&Tensor::from_vec(term.coefficients, n, device)?)?;
        total = (total + clip.mul(&share)?.sum_all()?)?;
        per_clip = (per_clip + clip)?;
    }
    Ok(FlowLoss { total, per_clip })
}

/// The loss seed of step `step` of a run seeded `seed` (a splitmix64 finaliser of both).
pub fn step_seed(seed: u64, step: usize) -> u64 {
    let mut z = seed
        ^ (step as u64)
            .wrapping_add(1)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Where the optimiser moments of the generator at `path` live ([`gentrack_optim::state_path`]).
pub fn optimiser_path(path: &Path) -> PathBuf {
    gentrack_optim::state_path(path)
}

/// The optimiser and, on the CPU path, the network it updates.
#[derive(Debug)]
enum Learner {
    Candle(Adam),
    Cpu(Box<CpuLearner>),
}

/// The generator with its optimiser, step counter and seed, and the average of its weights
/// where the run keeps one.
#[derive(Debug)]
pub struct FlowTrainer {
    generator: Generator,
    learner: Learner,
    seed: u64,
    average: Option<WeightAverage>,
}

/// Adds the seconds `f` takes to the generator's recorded training time.
fn timed<T>(provenance: &mut Provenance, f: impl FnOnce() -> Result<T>) -> Result<T> {
    let clock = std::time::Instant::now();
    let out = f();
    provenance.train_wall_s += clock.elapsed().as_secs_f64();
    out
}

impl FlowTrainer {
    /// Starts training `generator` with Adam at `learning_rate`, drawing from `seed`, on
    /// candle's autograd (what FlowGRPO's objectives differentiate through).
    pub fn new(generator: Generator, learning_rate: f64, seed: u64) -> Result<FlowTrainer> {
        FlowTrainer::with_backend(generator, learning_rate, seed, Backend::Candle)
    }

    /// [`FlowTrainer::new`] with the update on `backend`: [`Backend::Cpu`] runs the
    /// flow-matching step on [`crate::cpu`]'s network (same numbers to float tolerance). The
    /// steps and their time count from 0, as the fresh moments do.
    pub fn with_backend(
        mut generator: Generator,
        learning_rate: f64,
        seed: u64,
        backend: Backend,
    ) -> Result<FlowTrainer> {
        let learner = match backend {
            Backend::Candle => {
                Learner::Candle(Adam::new(generator.model.vars().to_vec(), learning_rate)?)
            }
            Backend::Cpu => {
                Learner::Cpu(Box::new(CpuLearner::new(&generator.model, learning_rate)?))
            }
        };
        generator.provenance.train_wall_s = 0.0;
        Ok(FlowTrainer {
            generator,
            learner,
            seed,
            average: None,
        })
    }

    /// Keeps a moving average of the weights from now on ([`WeightAverage`], updated after each
    /// [`FlowTrainer::train_step`]); the saved generator then holds the average and the optimiser
    /// sidecar the raw weights training goes on from.
    pub fn average_weights(&mut self, decay: f64) -> Result<()> {
        self.average = Some(WeightAverage::new(&self.generator.model, decay)?);
        Ok(())
    }

    /// The average of the weights, where the run keeps one.
    pub fn average(&self) -> Option<&WeightAverage> {
        self.average.as_ref()
    }

    pub fn generator(&self) -> &Generator {
        &self.generator
    }

    pub fn into_generator(self) -> Generator {
        self.generator
    }

    pub fn backend(&self) -> Backend {
        match self.learner {
            Learner::Candle(_) => Backend::Candle,
            Learner::Cpu(_) => Backend::Cpu,
        }
    }

    /// The CPU path's learner (its network, tape, accumulated gradients and Adam), for
    /// objectives written against it; `None` on candle's path.
    pub fn cpu(&mut self) -> Option<&mut CpuLearner> {
        match &mut self.learner {
            Learner::Cpu(cpu) => Some(cpu),
            Learner::Candle(_) => None,
        }
    }

    /// On the CPU path, one Adam step on `weight` times the flow-matching loss of `batch` with
    /// the draws of `seed` (not the trainer's own step seed); returns the loss before the step.
    pub fn flow_matching_step_cpu(
        &mut self,
        batch: &[FlowExample],
        seed: u64,
        weight: f32,
    ) -> Result<f32> {
        let Learner::Cpu(cpu) = &mut self.learner else {
            return Err(FlowError::Input(
                "this trainer updates through candle's optimiser, not the CPU path's".into(),
            ));
        };
        let model = &self.generator.model;
        let loss = timed(&mut self.generator.provenance, || {
            cpu.flow_matching_step(batch, seed, weight, model)
        })?;
        self.generator.provenance.steps = cpu.steps();
        Ok(loss)
    }

    /// On the CPU path, one Adam step on the gradients [`CpuLearner::accumulate`]d since the
    /// last; the generator's weights follow.
    pub fn apply_cpu(&mut self) -> Result<()> {
        let Learner::Cpu(cpu) = &mut self.learner else {
            return Err(FlowError::Input(
                "this trainer updates through candle's optimiser, not the CPU path's".into(),
            ));
        };
        let model = &self.generator.model;
        timed(&mut self.generator.provenance, || cpu.apply(model))?;
        self.generator.provenance.steps = cpu.steps();
        Ok(())
    }

    /// candle's optimiser, for objectives that differentiate through candle; the CPU path has
    /// none ([`FlowTrainer::cpu`]).
    pub fn optimiser(&mut self) -> Result<&mut Adam> {
        match &mut self.learner {
            Learner::Candle(adam) => Ok(adam),
            Learner::Cpu(_) => Err(FlowError::Input(
                "this trainer updates on the CPU path, which has no candle optimiser".into(),
            )),
        }
    }

    /// Optimiser steps taken.
    pub fn steps(&self) -> usize {
        match &self.learner {
            Learner::Candle(adam) => adam.steps(),
            Learner::Cpu(cpu) => cpu.steps(),
        }
    }

    fn learning_rate(&self) -> f64 {
        match &self.learner {
            Learner::Candle(adam) => adam.learning_rate,
            Learner::Cpu(cpu) => cpu.learning_rate,
        }
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// One Adam step on `batch`; returns the batch's loss before the step.
    pub fn train_step(&mut self, batch: &[FlowExample]) -> Result<f32> {
        let seed = step_seed(self.seed, self.steps());
        let Generator {
            model, provenance, ..
        } = &mut self.generator;
        let (learner, average) = (&mut self.learner, &mut self.average);
        let loss = timed(provenance, || {
            let loss = match learner {
                Learner::Candle(adam) => {
                    let loss = flow_matching_loss(model, batch, seed)?;
                    let grads = loss.total.backward()?;
                    adam.step(&grads)?;
                    loss.total.to_scalar::<f32>()?
                }
                Learner::Cpu(cpu) => cpu.flow_matching_step(batch, seed, 1.0, model)?,
            };
            if let Some(average) = average {
                average.update(model)?;
            }
            Ok(loss)
        })?;
        self.generator.provenance.steps = self.steps();
        Ok(loss)
    }

    /// Writes the generator to `path` and the optimiser moments beside it
    /// ([`optimiser_path`]), each atomically; the moments first, so a crash between the two
    /// leaves a pair whose step counts disagree, which [`FlowTrainer::resume`] refuses. A run
    /// that averages its weights writes the average as the generator and the raw weights, the
    /// decay and the updates into the sidecar.
    pub fn save(&mut self, path: &Path, command: &str, git_revision: Option<&str>) -> Result<()> {
        let steps = self.steps();
        let learning_rate = self.learning_rate();
        let p = &mut self.generator.provenance;
        p.command = command.to_owned();
        p.seed = self.seed;
        p.steps = steps;
        p.git_revision = git_revision.map(str::to_owned);
        let side = optimiser_path(path);
        let mut meta = HashMap::from([
            ("format".to_owned(), OPTIMISER_FORMAT.to_owned()),
            ("steps".to_owned(), steps.to_string()),
            ("seed".to_owned(), self.seed.to_string()),
            (
                "learning_rate".to_owned(),
                serde_json::to_string(&learning_rate).expect("a float serialises"),
            ),
        ]);
        let mut state = match &self.learner {
            Learner::Candle(adam) => adam.state(),
            Learner::Cpu(cpu) => cpu.state(self.generator.model.device())?,
        };
        if let Some(average) = &self.average {
            meta.insert(
                "average_decay".to_owned(),
                serde_json::to_string(&average.decay).expect("a float serialises"),
            );
            meta.insert("average_updates".to_owned(), average.updates.to_string());
            state.extend(
                self.generator
                    .model
                    .vars()
                    .iter()
                    .map(|(k, v)| (format!("{RAW_WEIGHTS_PREFIX}{k}"), v.as_tensor().clone())),
            );
        }
        write_safetensors(&side, &state, meta).map_err(|reason| FlowError::Checkpoint {
            path: side.display().to_string(),
            reason,
        })?;
        match &self.average {
            Some(average) => self
                .generator
                .save_weights(path, &average.named(&self.generator.model)),
            None => self.generator.save(path),
        }
    }

    /// Continues a run saved by [`FlowTrainer::save`] on candle's path.
    pub fn resume(path: &Path, device: &Device) -> Result<FlowTrainer> {
        FlowTrainer::resume_with(path, device, Backend::Candle)
    }

    /// Continues a run saved by [`FlowTrainer::save`] (by either path): the same weights,
    /// moments, step count, seed and learning rate, updating on `backend`.
    pub fn resume_with(path: &Path, device: &Device, backend: Backend) -> Result<FlowTrainer> {
        let generator = Generator::load(path, device)?;
        let side = optimiser_path(path);
        let shown = side.display().to_string();
        let bad = |reason: String| FlowError::Checkpoint {
            path: shown.clone(),
            reason,
        };
        let bytes = std::fs::read(&side).map_err(|source| FlowError::Io {
            path: shown.clone(),
            source,
        })?;
        let meta = read_metadata(&bytes).map_err(&bad)?;
        let field = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| bad(format!("metadata `{k}` missing")))
        };
        let format = field("format")?;
        if format != OPTIMISER_FORMAT {
            return Err(bad(format!(
                "metadata `format` is `{format}`, expected `{OPTIMISER_FORMAT}`"
            )));
        }
        let steps: usize = field("steps")?
            .parse()
            .map_err(|e| bad(format!("metadata `steps`: {e}")))?;
        if steps != generator.provenance.steps {
            return Err(bad(format!(
                "metadata `steps` is {steps}, the generator's is {}: not the same save",
                generator.provenance.steps
            )));
        }
        let seed: u64 = field("seed")?
            .parse()
            .map_err(|e| bad(format!("metadata `seed`: {e}")))?;
        let learning_rate: f64 = serde_json::from_str(&field("learning_rate")?)
            .map_err(|e| bad(format!("metadata `learning_rate`: {e}")))?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, device)?;
        // A run that averages: the file is the average, the sidecar the weights to train on.
        let average = match meta.get("average_decay") {
            None => None,
            Some(decay) => {
                let decay: f64 = serde_json::from_str(decay)
                    .map_err(|e| bad(format!("metadata `average_decay`: {e}")))?;
                let updates: usize = field("average_updates")?
                    .parse()
                    .map_err(|e| bad(format!("metadata `average_updates`: {e}")))?;
                let averaged = generator
                    .model
                    .vars()
                    .iter()
                    .map(|(_, v)| v.as_tensor().copy())
                    .collect::<candle_core::Result<Vec<_>>>()?;
                let raw: HashMap<String, Tensor> = tensors
                    .iter()
                    .filter_map(|(k, t)| {
                        k.strip_prefix(RAW_WEIGHTS_PREFIX)
                            .map(|name| (name.to_owned(), t.clone()))
                    })
                    .collect();
                generator
                    .model
                    .set_vars(&raw, &|reason| bad(format!("raw weights: {reason}")))?;
                Some(
                    WeightAverage::from_parts(&generator.model, decay, updates, averaged)
                        .map_err(|e| bad(e.to_string()))?,
                )
            }
        };
        let train_wall_s = generator.provenance.train_wall_s;
        let mut trainer = FlowTrainer::with_backend(generator, learning_rate, seed, backend)?;
        trainer.generator.provenance.train_wall_s = train_wall_s;
        trainer.average = average;
        match &mut trainer.learner {
            Learner::Candle(adam) => adam.load_state(&tensors, steps, &shown)?,
            Learner::Cpu(cpu) => cpu.load_state(&tensors, steps, &shown)?,
        }
        Ok(trainer)
    }
}
