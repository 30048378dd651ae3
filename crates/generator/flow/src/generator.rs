//! The generator as it travels: configuration, frame statistics and weights in one self-describing
//! safetensors file, and sampling from text embeddings to [`Motion38`]s.
//!
//! The file's metadata says what the numbers mean, which a loader checks (`format`, `frame_layout`
//! = `dx,dy,z,r6,q29`, `fps` = 30, `text_encoder`, `config`, `stats`), and where they came from,
//! which it only reports (`training_command`, `seed`, `steps`, `git_revision`). A file made for
//! another layout or configuration is refused with an error naming the file, the field and why.
//! Writes are atomic (temporary file, then rename).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};

use gentrack_device::Backend;
use gentrack_motion::{Motion38, rep38};
use gentrack_robot::constants::JOINTS;

use crate::config::FlowConfig;
use crate::cpu::{CpuCond, CpuFlow};
use crate::model::{FlowModel, TextBatch};
use crate::prompt::Prompt;
use crate::sample::{
    self, CleanProjection, GuidanceInterval, Padding, SdeConfig, SdeTrajectory, Solver,
};
use crate::stats::{FPS, Frame, FrameStats};
use crate::{FlowError, Result};

/// Format tag of a generator file.
pub const FORMAT: &str = "gentrack-flow-v1";
/// The frame layout the weights were trained on (SPEC.md section 3).
pub const FRAME_LAYOUT: &str = "dx,dy,z,r6,q29";
/// The sentence encoder whose embeddings condition the model.
pub const TEXT_ENCODER: &str = "all-MiniLM-L6-v2 (mean-pooled, L2-normalised)";

/// Where a set of weights came from.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Provenance {
    /// The command line that trained it.
    pub command: String,
    pub seed: u64,
    /// Optimiser steps taken.
    pub steps: usize,
    pub git_revision: Option<String>,
    /// Seconds the trainer spent in those steps, summed over every stretch that resumed the run
    /// ([`crate::FlowTrainer::save`]); 0 in files written before it was recorded.
    pub train_wall_s: f64,
}

/// ODE steps of evaluation and generation, more than the FlowGRPO SDE trains with (its 10,
/// SPEC.md section 7). Chosen on the generator-validation prompts (G_0 v2, w = 2.5, Euler): 10,
/// 20 and 40 steps gave R@1 0.414, 0.411 and 0.401, FID 0.350, 0.326 and 0.317, jerk 542, 544
/// and 569 m/s^3, every motion admitted by the paper's rule; 20 keeps retrieval and smoothness
/// and gains FID, at 1.6 times the time of 10.
pub const EVALUATION_STEPS: usize = 20;

/// Options of [`Generator::sample`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleOptions {
    pub steps: usize,
    pub solver: Solver,
    /// Classifier-free guidance weight `w`; 1 skips the unconditional pass.
    pub guidance: f64,
    /// The flow times guided with `w`; the conditional velocity alone elsewhere.
    pub guidance_interval: GuidanceInterval,
    /// Whether every step clips its clean prediction into the robot's hard joint limits
    /// ([`Generator::projection`]), so that no sampled joint leaves them.
    pub hold_joint_limits: bool,
    /// Standard deviation (frames) of the Gaussian smoothing of every step's clean prediction
    /// ([`CleanProjection::with_smoothing`]); 0 for none.
    pub smoothing_frames: f64,
    pub seed: u64,
}

impl Default for SampleOptions {
    fn default() -> SampleOptions {
        SampleOptions {
            steps: EVALUATION_STEPS,
            solver: Solver::Euler,
            guidance: 1.0,
            guidance_interval: GuidanceInterval::default(),
            hold_joint_limits: false,
            smoothing_frames: 0.0,
            seed: 0,
        }
    }
}

/// An SDE sample with what FlowGRPO needs to recompute its log-probabilities.
#[derive(Debug, Clone)]
pub struct SdeSample {
    pub motions: Vec<Motion38>,
    pub trajectory: SdeTrajectory,
    pub padding: Padding,
    /// The texts sampled from.
    pub text: TextBatch,
    pub guidance: f64,
    pub config: SdeConfig,
}

impl SdeSample {
    /// Step `k`'s Gaussian mean and `[B]` log-probability of its recorded `x_next` under
    /// `model`'s current parameters, differentiable (FlowGRPO's ratio). The text is projected
    /// afresh, so this stays right after the parameters change. Deterministic steps are refused.
    pub fn recompute(&self, model: &FlowModel, k: usize) -> Result<(Tensor, Tensor)> {
        let step = self.trajectory.steps.get(k).ok_or_else(|| {
            FlowError::Input(format!(
                "step {k} of a {}-step rollout",
                self.trajectory.steps.len()
            ))
        })?;
        if !step.stochastic {
            return Err(FlowError::Input(format!(
                "step {k} (s = {}) was deterministic: it has no log-probability",
                step.s
            )));
        }
        let cond = model.prepare(&self.text, self.guidance)?;
        sample::step_log_prob(
            model,
            &cond,
            &step.x,
            &step.x_next,
            step.s,
            step.dt,
            self.config.noise_level,
            &self.padding,
        )
    }
}

/// Configuration, statistics and weights.
#[derive(Debug)]
pub struct Generator {
    pub model: FlowModel,
    pub stats: FrameStats,
    pub provenance: Provenance,
}

impl Generator {
    /// A fresh generator with weights from `seed`.
    pub fn new(
        config: FlowConfig,
        stats: FrameStats,
        device: &Device,
        seed: u64,
    ) -> Result<Generator> {
        Ok(Generator {
            model: FlowModel::new(config, device, seed)?,
            stats,
            provenance: Provenance {
                seed,
                ..Provenance::default()
            },
        })
    }

    pub fn config(&self) -> &FlowConfig {
        self.model.config()
    }

    /// This generator's network widened to read up to `tokens` text tokens: every variable it
    /// has keeps its value, the token projection and the null token are drawn from `seed`. The
    /// velocity changes (the blocks attend over the new tokens too), so it is a start for
    /// training, not a drop-in.
    pub fn with_text_tokens(self, tokens: usize, seed: u64) -> Result<Generator> {
        if tokens < self.config().text_tokens {
            return Err(FlowError::Input(format!(
                "a generator reading {} text tokens cannot be narrowed to {tokens}",
                self.config().text_tokens
            )));
        }
        let config = FlowConfig {
            text_tokens: tokens,
            ..self.config().clone()
        };
        let model = FlowModel::new(config, self.model.device(), seed)?;
        let old: HashMap<&str, &candle_core::Var> = self
            .model
            .vars()
            .iter()
            .map(|(n, v)| (n.as_str(), v))
            .collect();
        for (name, var) in model.vars() {
            if let Some(v) = old.get(name.as_str()) {
                var.set(v.as_tensor())?;
            }
        }
        Ok(Generator {
            model,
            stats: self.stats,
            provenance: self.provenance,
        })
    }

    /// Prompts as tensors on the model's device (token rows where the network reads them).
    pub fn text_batch<P: Prompt>(&self, texts: &[P]) -> Result<TextBatch> {
        TextBatch::of(self.config(), texts, self.model.device())
    }

    /// The padding of clips of `frames` frames each; refuses empty and over-long clips.
    pub fn padding(&self, frames: &[usize]) -> Result<Padding> {
        let max = self.config().max_frames;
        if let Some(&t) = frames.iter().find(|&&t| t == 0 || t > max) {
            return Err(FlowError::Input(format!(
                "a clip of {t} frames: the generator makes 1 to {max}"
            )));
        }
        Padding::new(frames, self.config().patch, self.model.device())
    }

    /// The padding, the initial noise and the per-clip streams of a sampling call.
    fn start<P: Prompt>(
        &self,
        texts: &[P],
        frames: &[usize],
        seed: u64,
    ) -> Result<(Padding, Tensor, Vec<gentrack_rng::Noise>)> {
        if texts.len() != frames.len() {
            return Err(FlowError::Input(format!(
                "{} texts for {} lengths",
                texts.len(),
                frames.len()
            )));
        }
        let padding = self.padding(frames)?;
        let mut streams = sample::streams(seed, texts.len());
        let x1 = padding.gaussian(&mut streams, self.config().frame_dim)?;
        Ok((padding, x1, streams))
    }

    /// What the ODE holds each step's clean prediction to under `options`: its smoothing and,
    /// where it holds the joint limits, the robot's hard limits normalised as frames are (the
    /// root's channels free).
    pub fn projection(&self, options: &SampleOptions) -> Result<CleanProjection> {
        let projection = CleanProjection::default().with_smoothing(options.smoothing_frames)?;
        if !options.hold_joint_limits {
            return Ok(projection);
        }
        let (mut lower, mut upper) = (
            [f64::NEG_INFINITY; rep38::FRAME_DIM],
            [f64::INFINITY; rep38::FRAME_DIM],
        );
        for (j, spec) in JOINTS.iter().enumerate() {
            lower[rep38::Q + j] = spec.lower;
            upper[rep38::Q + j] = spec.upper;
        }
        let limits = self.stats.normalize(&Motion38 {
            fps: FPS,
            data: vec![lower, upper],
        });
        projection.with_bounds(&limits[0], &limits[1], self.model.device())
    }

    /// The network on the CPU path with its condition for `text` at `guidance`.
    fn cpu_field(&self, text: &TextBatch, guidance: f64) -> Result<(CpuFlow, CpuCond)> {
        let net = CpuFlow::from_model(&self.model)?;
        let cond = cpu_cond(&net, text, guidance)?;
        Ok((net, cond))
    }

    /// Samples one motion per text (`frames[b]` frames each) with the flow ODE; the same seed
    /// gives the same bits.
    pub fn sample<P: Prompt>(
        &self,
        texts: &[P],
        frames: &[usize],
        options: &SampleOptions,
    ) -> Result<Vec<Motion38>> {
        self.sample_on(Backend::Candle, texts, frames, options)
    }

    /// [`Generator::sample`] with the network's passes on `backend` (the CPU path's numbers
    /// agree with candle's to float tolerance, not to the bit).
    pub fn sample_on<P: Prompt>(
        &self,
        backend: Backend,
        texts: &[P],
        frames: &[usize],
        options: &SampleOptions,
    ) -> Result<Vec<Motion38>> {
        let (padding, x1, _) = self.start(texts, frames, options.seed)?;
        let text = self.text_batch(texts)?;
        let (steps, solver) = (options.steps, options.solver);
        let interval = options.guidance_interval;
        interval.check()?;
        // Outside the interval the conditional velocity alone: its own condition, without the
        // unconditional pass (a full interval never uses it).
        let partial = options.guidance != 1.0 && !interval.is_full();
        let projection = self.projection(options)?;
        let x0 = match backend {
            Backend::Candle => {
                let guided = self.model.prepare(&text, options.guidance)?;
                let plain = partial
                    .then(|| self.model.prepare(&text, 1.0))
                    .transpose()?;
                let cond_at = interval.choose(&guided, plain.as_ref());
                sample::ode_by_level(
                    &self.model,
                    cond_at,
                    &x1,
                    &padding,
                    steps,
                    solver,
                    &projection,
                )?
            }
            Backend::Cpu => {
                let (net, guided) = self.cpu_field(&text, options.guidance)?;
                let plain = partial.then(|| cpu_cond(&net, &text, 1.0)).transpose()?;
                let cond_at = interval.choose(&guided, plain.as_ref());
                sample::ode_by_level(&net, cond_at, &x1, &padding, steps, solver, &projection)?
            }
        };
        self.motions(&x0, &padding)
    }

    /// Samples one motion per text with the FlowGRPO SDE, keeping every step.
    pub fn sample_sde<P: Prompt>(
        &self,
        texts: &[P],
        frames: &[usize],
        config: &SdeConfig,
        guidance: f64,
        seed: u64,
    ) -> Result<SdeSample> {
        self.sample_sde_on(Backend::Candle, texts, frames, config, guidance, seed)
    }

    /// [`Generator::sample_sde`] with the network's passes on `backend`.
    pub fn sample_sde_on<P: Prompt>(
        &self,
        backend: Backend,
        texts: &[P],
        frames: &[usize],
        config: &SdeConfig,
        guidance: f64,
        seed: u64,
    ) -> Result<SdeSample> {
        let (padding, x1, mut streams) = self.start(texts, frames, seed)?;
        let text = self.text_batch(texts)?;
        let trajectory = match backend {
            Backend::Candle => {
                let cond = self.model.prepare(&text, guidance)?;
                sample::sde(&self.model, &cond, &x1, &padding, config, &mut streams)?
            }
            Backend::Cpu => {
                let (net, cond) = self.cpu_field(&text, guidance)?;
                sample::sde(&net, &cond, &x1, &padding, config, &mut streams)?
            }
        };
        Ok(SdeSample {
            motions: self.motions(trajectory.sample(), &padding)?,
            trajectory,
            padding,
            text,
            guidance,
            config: config.clone(),
        })
    }

    /// Normalised samples `[B,T,38]` back to motions of each clip's length.
    pub fn motions(&self, x: &Tensor, padding: &Padding) -> Result<Vec<Motion38>> {
        let rows = x.to_device(&Device::Cpu)?.to_vec3::<f32>()?;
        Ok(rows
            .iter()
            .zip(padding.lengths())
            .map(|(row, &len)| {
                let frames: Vec<Frame> = row[..len]
                    .iter()
                    .map(|f| std::array::from_fn(|k| f[k]))
                    .collect();
                self.stats.denormalize(&frames)
            })
            .collect())
    }

    /// Writes the generator to `path` atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let tensors: Vec<(String, Tensor)> = self
            .model
            .vars()
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        self.save_weights(path, &tensors)
    }

    /// Writes the generator to `path` atomically with `tensors` (named as the model's
    /// variables) as its weights instead of the model's own: a trainer's averaged weights.
    pub(crate) fn save_weights(&self, path: &Path, tensors: &[(String, Tensor)]) -> Result<()> {
        let shown = path.display().to_string();
        let p = &self.provenance;
        let mut meta = HashMap::from([
            ("format".to_owned(), FORMAT.to_owned()),
            ("frame_layout".to_owned(), FRAME_LAYOUT.to_owned()),
            ("fps".to_owned(), FPS.to_string()),
            ("text_encoder".to_owned(), TEXT_ENCODER.to_owned()),
            (
                "config".to_owned(),
                serde_json::to_string(self.config()).expect("config serialises"),
            ),
            ("stats".to_owned(), self.stats.to_json()),
            ("training_command".to_owned(), p.command.clone()),
            ("seed".to_owned(), p.seed.to_string()),
            ("steps".to_owned(), p.steps.to_string()),
            ("train_wall_s".to_owned(), p.train_wall_s.to_string()),
        ]);
        if let Some(rev) = &p.git_revision {
            meta.insert("git_revision".to_owned(), rev.clone());
        }
        write_safetensors(path, tensors, meta).map_err(|reason| FlowError::Checkpoint {
            path: shown,
            reason,
        })
    }

    /// Reads a generator, with the configuration it was saved with.
    pub fn load(path: &Path, device: &Device) -> Result<Generator> {
        Self::read(path, None, device)
    }

    /// Reads a generator and refuses one whose configuration differs from `expected` in any
    /// field.
    pub fn load_expecting(
        path: &Path,
        expected: &FlowConfig,
        device: &Device,
    ) -> Result<Generator> {
        Self::read(path, Some(expected), device)
    }

    fn read(path: &Path, expected: Option<&FlowConfig>, device: &Device) -> Result<Generator> {
        let shown = path.display().to_string();
        let bad = |reason: String| FlowError::Checkpoint {
            path: shown.clone(),
            reason,
        };
        let bytes = std::fs::read(path).map_err(|source| FlowError::Io {
            path: shown.clone(),
            source,
        })?;
        let meta = read_metadata(&bytes).map_err(&bad)?;
        let field = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| bad(format!("metadata `{k}` missing: not a GenTrack generator")))
        };
        let require = |k: &str, want: &str| -> Result<()> {
            let got = field(k)?;
            if got == want {
                Ok(())
            } else {
                Err(bad(format!(
                    "metadata `{k}` is `{got}`, this build expects `{want}`"
                )))
            }
        };
        require("format", FORMAT)?;
        require("frame_layout", FRAME_LAYOUT)?;
        require("fps", &FPS.to_string())?;
        require("text_encoder", TEXT_ENCODER)?;
        let config_json = field("config")?;
        let config: FlowConfig = serde_json::from_str(&config_json)
            .map_err(|e| bad(format!("metadata `config`: {e}")))?;
        if config.frame_dim != gentrack_motion::rep38::FRAME_DIM {
            return Err(bad(format!(
                "config `frame_dim` is {}, this build's frames have {}",
                config.frame_dim,
                gentrack_motion::rep38::FRAME_DIM
            )));
        }
        config
            .check()
            .map_err(|e| bad(format!("metadata `config`: {e}")))?;
        if let Some(want) = expected {
            compare_configs(&config, want).map_err(&bad)?;
        }
        let stats = FrameStats::from_json(&field("stats")?)
            .map_err(|e| bad(format!("metadata `stats`: {e}")))?;
        let seed = field("seed")?
            .parse()
            .map_err(|e| bad(format!("metadata `seed`: {e}")))?;
        let steps = field("steps")?
            .parse()
            .map_err(|e| bad(format!("metadata `steps`: {e}")))?;
        let train_wall_s = match meta.get("train_wall_s") {
            Some(v) => v
                .parse()
                .map_err(|e| bad(format!("metadata `train_wall_s`: {e}")))?,
            None => 0.0,
        };
        let provenance = Provenance {
            command: field("training_command")?,
            seed,
            steps,
            git_revision: meta.get("git_revision").cloned(),
            train_wall_s,
        };
        let model = FlowModel::new(config, device, 0)?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, device)?;
        if let Some(extra) = tensors
            .keys()
            .find(|k| !model.vars().iter().any(|(n, _)| n == *k))
        {
            return Err(bad(format!(
                "tensor `{extra}` unknown to this network: weights of another architecture"
            )));
        }
        model.set_vars(&tensors, &bad)?;
        Ok(Generator {
            model,
            stats,
            provenance,
        })
    }
}

/// The first field in which two configurations differ, as a sentence.
fn compare_configs(got: &FlowConfig, want: &FlowConfig) -> std::result::Result<(), String> {
    let as_map = |c: &FlowConfig| match serde_json::to_value(c).expect("config serialises") {
        serde_json::Value::Object(m) => m,
        _ => unreachable!("a struct serialises to an object"),
    };
    let (g, w) = (as_map(got), as_map(want));
    for (k, wv) in &w {
        let gv = g.get(k).unwrap_or(&serde_json::Value::Null);
        if gv != wv {
            return Err(format!(
                "config `{k}` is {gv} in the checkpoint, expected {wv}: weights for another configuration"
            ));
        }
    }
    Ok(())
}

/// The metadata of a safetensors buffer.
pub(crate) fn read_metadata(bytes: &[u8]) -> std::result::Result<HashMap<String, String>, String> {
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| format!("not a safetensors file: {e}"))?;
    meta.metadata()
        .clone()
        .ok_or_else(|| "no metadata: not a GenTrack file".to_owned())
}

/// Serialises `tensors` with `meta` and writes them atomically.
pub(crate) fn write_safetensors(
    path: &Path,
    tensors: &[(String, Tensor)],
    meta: HashMap<String, String>,
) -> std::result::Result<(), String> {
    let bytes = safetensors::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(meta))
        .map_err(|e| e.to_string())?;
    gentrack_atomic::write_bytes(path, &bytes).map_err(|e| e.to_string())
}

/// The CPU path's condition for `text` at guidance `guidance`.
fn cpu_cond(net: &CpuFlow, text: &TextBatch, guidance: f64) -> Result<CpuCond> {
    net.prepare(
        &text.pooled.flatten_all()?.to_vec1()?,
        &text.token_rows()?,
        guidance,
    )
}
