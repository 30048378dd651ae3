//! The two encoders and the batching around them.
//!
//! Motion encoder, for a batch of `B` motions padded to `T` tokens:
//! ```text
//! frames (B, T*patch, 38) -> normalise (FrameStats) -> tokens (B, T, patch*38)
//! -> Linear -> (B, T, d) -> [CLS; tokens] + positional embedding -> (B, T+1, d)
//! -> layers x pre-LN block { h += MHA(LN(h), key-padding mask); h += FF(LN(h)) }
//! -> LN(h[:, 0]) -> Linear -> (B, latent)
//! ```
//! A token is padding when all its frames are; a token holding the last real frame and padding
//! is kept (its padded frame reads as the training mean, 0 after normalisation). Padded keys get a
//! `-1e9` attention bias, so a motion encodes the same alone or in a batch.
//!
//! Text head: `(B, 384) -> Linear -> GELU -> Linear -> (B, latent)`.
//!
//! Latents are returned raw; the training loss and R-Precision compare their directions.

use candle_core::{D, DType, Device, Module, Tensor, Var};
use candle_nn::Linear;
use gentrack_motion::rep38::{FRAME_DIM, Motion38};
use gentrack_rng::Noise;

use crate::{FrameStats, MOTION_FPS, Result, TmrConfig, TmrError};

/// Motions or texts encoded per forward pass.
pub const ENCODE_BATCH: usize = 64;
pub(crate) const LN_EPS: f64 = 1e-5;
const MASK_BIAS: f64 = -1e9;

/// Layer normalisation from differentiable primitives (candle-nn's fused kernel has no backward).
#[derive(Debug, Clone)]
struct Norm {
    weight: Tensor,
    bias: Tensor,
}

impl Norm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        let normed = centred.broadcast_div(&(var + LN_EPS)?.sqrt()?)?;
        Ok(normed
            .broadcast_mul(&self.weight)?
            .broadcast_add(&self.bias)?)
    }
}

#[derive(Debug, Clone)]
struct Block {
    ln1: Norm,
    q: Linear,
    k: Linear,
    v: Linear,
    out: Linear,
    ln2: Norm,
    ff1: Linear,
    ff2: Linear,
}

#[derive(Debug, Clone)]
struct Net {
    input: Linear,
    cls: Tensor,
    pos: Tensor,
    blocks: Vec<Block>,
    final_norm: Norm,
    motion_out: Linear,
    text1: Linear,
    text2: Linear,
}

/// Creates the named variables in a fixed order with seeded values.
struct Params<'a> {
    vars: Vec<(String, Var)>,
    noise: Noise,
    device: &'a Device,
}

impl Params<'_> {
    fn var(&mut self, name: String, dims: &[usize], values: Vec<f32>) -> Result<Tensor> {
        let var = Var::from_tensor(&Tensor::from_vec(values, dims, self.device)?)?;
        let t = var.as_tensor().clone();
        self.vars.push((name, var));
        Ok(t)
    }

    /// PyTorch's default linear initialisation: weight and bias uniform in +-1/sqrt(fan_in).
    fn linear(&mut self, name: &str, fan_in: usize, fan_out: usize) -> Result<Linear> {
        let bound = 1.0 / (fan_in as f64).sqrt();
        let mut uniform = |n: usize| -> Vec<f32> {
            (0..n)
                .map(|_| ((2.0 * self.noise.unit() - 1.0) * bound) as f32)
                .collect()
        };
        let (w, b) = (uniform(fan_in * fan_out), uniform(fan_out));
        let weight = self.var(format!("{name}.weight"), &[fan_out, fan_in], w)?;
        let bias = self.var(format!("{name}.bias"), &[fan_out], b)?;
        Ok(Linear::new(weight, Some(bias)))
    }

    fn norm(&mut self, name: &str, dim: usize) -> Result<Norm> {
        Ok(Norm {
            weight: self.var(format!("{name}.weight"), &[dim], vec![1.0; dim])?,
            bias: self.var(format!("{name}.bias"), &[dim], vec![0.0; dim])?,
        })
    }

    fn normal(&mut self, name: &str, dims: &[usize], std: f64) -> Result<Tensor> {
        let n = dims.iter().product();
        let values = (0..n).map(|_| (std * self.noise.normal()) as f32).collect();
        self.var(name.to_owned(), dims, values)
    }
}

/// TMR-G1: both encoders, their frame statistics and config.
pub struct Tmr {
    config: TmrConfig,
    stats: FrameStats,
    vars: Vec<(String, Var)>,
    net: Net,
    device: Device,
}

impl std::fmt::Debug for Tmr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tmr")
            .field("config", &self.config)
            .field("parameters", &self.parameter_count())
            .field("device", &self.device)
            .finish()
    }
}

/// A padded batch of motions: normalised tokens and which of them are real.
pub(crate) struct MotionBatch {
    /// (B, T, patch * 38)
    pub(crate) tokens: Tensor,
    /// (B, T + 1) with 1 for the CLS token and every real token, 0 for padding.
    pub(crate) keep: Tensor,
}

impl Tmr {
    /// A freshly initialised model (weights from `seed`).
    pub fn new(config: TmrConfig, stats: FrameStats, seed: u64, device: &Device) -> Result<Tmr> {
        config.validate()?;
        stats
            .validate()
            .map_err(|reason| TmrError::Config(format!("frame stats: {reason}")))?;
        let mut p = Params {
            vars: Vec::new(),
            noise: Noise::new(seed),
            device,
        };
        let c = &config;
        let input = p.linear("motion.input", c.patch * FRAME_DIM, c.d_model)?;
        let cls = p.normal("motion.cls", &[1, 1, c.d_model], 0.02)?;
        let pos = p.normal("motion.pos", &[1, c.max_tokens() + 1, c.d_model], 0.02)?;
        let mut blocks = Vec::with_capacity(c.layers);
        for l in 0..c.layers {
            let n = |s: &str| format!("motion.block{l}.{s}");
            blocks.push(Block {
                ln1: p.norm(&n("ln1"), c.d_model)?,
                q: p.linear(&n("q"), c.d_model, c.d_model)?,
                k: p.linear(&n("k"), c.d_model, c.d_model)?,
                v: p.linear(&n("v"), c.d_model, c.d_model)?,
                out: p.linear(&n("out"), c.d_model, c.d_model)?,
                ln2: p.norm(&n("ln2"), c.d_model)?,
                ff1: p.linear(&n("ff1"), c.d_model, c.ff_dim)?,
                ff2: p.linear(&n("ff2"), c.ff_dim, c.d_model)?,
            });
        }
        let final_norm = p.norm("motion.final_norm", c.d_model)?;
        let motion_out = p.linear("motion.out", c.d_model, c.latent_dim)?;
        let text1 = p.linear("text.hidden", c.text_dim, c.text_hidden)?;
        let text2 = p.linear("text.out", c.text_hidden, c.latent_dim)?;
        let mut vars = p.vars;
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(Tmr {
            net: Net {
                input,
                cls,
                pos,
                blocks,
                final_norm,
                motion_out,
                text1,
                text2,
            },
            config,
            stats,
            vars,
            device: device.clone(),
        })
    }

    pub fn config(&self) -> &TmrConfig {
        &self.config
    }

    pub fn stats(&self) -> &FrameStats {
        &self.stats
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The trainable variables by name, in name order.
    pub fn named_vars(&self) -> &[(String, Var)] {
        &self.vars
    }

    pub fn parameter_count(&self) -> usize {
        self.vars.iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// Checks one motion and returns the frames the encoder reads: all of them, or when longer the
    /// `max_frames` from `start` (clamped so the window fits).
    fn frames<'m>(
        &self,
        motion: &'m Motion38,
        index: usize,
        start: usize,
    ) -> Result<&'m [[f64; FRAME_DIM]]> {
        let bad = |reason: String| TmrError::Input {
            what: "motion",
            index,
            reason,
        };
        if (motion.fps - MOTION_FPS).abs() > 1e-9 {
            return Err(bad(format!(
                "{} FPS; the encoder reads {MOTION_FPS} FPS motions (resample the clip first)",
                motion.fps
            )));
        }
        if motion.data.is_empty() {
            return Err(bad("no frames".into()));
        }
        if let Some(t) = motion
            .data
            .iter()
            .position(|f| f.iter().any(|v| !v.is_finite()))
        {
            return Err(bad(format!("frame {t} has a non-finite value")));
        }
        let len = motion.data.len().min(self.config.max_frames);
        let start = start.min(motion.data.len() - len);
        Ok(&motion.data[start..start + len])
    }

    /// Pads and normalises motions (`starts[i]` is the first frame read of motion `i`).
    pub(crate) fn motion_batch(
        &self,
        motions: &[&Motion38],
        starts: &[usize],
        first_index: usize,
    ) -> Result<MotionBatch> {
        let patch = self.config.patch;
        let windows = motions
            .iter()
            .zip(starts)
            .enumerate()
            .map(|(i, (m, s))| self.frames(m, first_index + i, *s))
            .collect::<Result<Vec<_>>>()?;
        let tokens = windows
            .iter()
            .map(|w| w.len().div_ceil(patch))
            .max()
            .unwrap_or(0);
        let b = windows.len();
        let width = patch * FRAME_DIM;
        let mut x = vec![0f32; b * tokens * width];
        let mut keep = vec![0f32; b * (tokens + 1)];
        for (i, w) in windows.iter().enumerate() {
            for (t, f) in w.iter().enumerate() {
                let at = (i * tokens * patch + t) * FRAME_DIM;
                x[at..at + FRAME_DIM].copy_from_slice(&self.stats.normalise(f));
            }
            let real = w.len().div_ceil(patch);
            keep[i * (tokens + 1)..i * (tokens + 1) + real + 1].fill(1.0);
        }
        Ok(MotionBatch {
            tokens: Tensor::from_vec(x, (b, tokens, width), &self.device)?,
            keep: Tensor::from_vec(keep, (b, tokens + 1), &self.device)?,
        })
    }

    /// Motion latents (B, latent) of a padded batch.
    pub(crate) fn motion_forward(&self, batch: &MotionBatch) -> Result<Tensor> {
        let n = &self.net;
        let (b, t, _) = batch.tokens.dims3()?;
        let d = self.config.d_model;
        let h = n.input.forward(&batch.tokens)?;
        let cls = n.cls.broadcast_as((b, 1, d))?;
        let mut h = Tensor::cat(&[&cls, &h], 1)?.broadcast_add(&n.pos.narrow(1, 0, t + 1)?)?;
        // (B, 1, 1, T+1): 0 for real keys, MASK_BIAS for padding.
        let bias = batch
            .keep
            .affine(-MASK_BIAS, MASK_BIAS)?
            .reshape((b, 1, 1, t + 1))?;
        for block in &n.blocks {
            let a = self.attention(block, &block.ln1.forward(&h)?, &bias)?;
            h = (h + a)?;
            let f = block
                .ff2
                .forward(&block.ff1.forward(&block.ln2.forward(&h)?)?.gelu()?)?;
            h = (h + f)?;
        }
        let cls = h.narrow(1, 0, 1)?.squeeze(1)?;
        Ok(n.motion_out.forward(&n.final_norm.forward(&cls)?)?)
    }

    fn attention(&self, block: &Block, x: &Tensor, bias: &Tensor) -> Result<Tensor> {
        let (b, t, d) = x.dims3()?;
        let heads = self.config.heads;
        let dh = d / heads;
        let split = |lin: &Linear| -> Result<Tensor> {
            Ok(lin
                .forward(x)?
                .reshape((b, t, heads, dh))?
                .transpose(1, 2)?
                .contiguous()?)
        };
        let (q, k, v) = (split(&block.q)?, split(&block.k)?, split(&block.v)?);
        let scores =
            (q.matmul(&k.t()?.contiguous()?)? * (1.0 / (dh as f64).sqrt()))?.broadcast_add(bias)?;
        let weights = candle_nn::ops::softmax(&scores, D::Minus1)?;
        let out = weights
            .matmul(&v)?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((b, t, d))?;
        Ok(block.out.forward(&out)?)
    }

    /// Checks text embeddings and stacks them (B, text_dim).
    pub(crate) fn text_batch(&self, texts: &[&[f32]], first_index: usize) -> Result<Tensor> {
        let dim = self.config.text_dim;
        let mut flat = Vec::with_capacity(texts.len() * dim);
        for (i, t) in texts.iter().enumerate() {
            let bad = |reason: String| TmrError::Input {
                what: "text embedding",
                index: first_index + i,
                reason,
            };
            if t.len() != dim {
                return Err(bad(format!(
                    "{} numbers, the text head reads {dim}",
                    t.len()
                )));
            }
            if t.iter().any(|v| !v.is_finite()) {
                return Err(bad("non-finite value".into()));
            }
            flat.extend_from_slice(t);
        }
        Ok(Tensor::from_vec(flat, (texts.len(), dim), &self.device)?)
    }

    /// Text latents (B, latent) of stacked embeddings.
    pub(crate) fn text_forward(&self, texts: &Tensor) -> Result<Tensor> {
        let n = &self.net;
        Ok(n.text2.forward(&n.text1.forward(texts)?.gelu()?)?)
    }

    /// Raw motion latents, one per motion (30 FPS; the first `max_frames` frames of longer ones).
    pub fn encode_motions(&self, motions: &[Motion38]) -> Result<Vec<Vec<f32>>> {
        let mut out = Vec::with_capacity(motions.len());
        for (c, chunk) in motions.chunks(ENCODE_BATCH).enumerate() {
            let refs: Vec<&Motion38> = chunk.iter().collect();
            let batch = self.motion_batch(&refs, &vec![0; refs.len()], c * ENCODE_BATCH)?;
            out.extend(rows(&self.motion_forward(&batch)?)?);
        }
        Ok(out)
    }

    /// Raw text latents, one per sentence embedding.
    pub fn encode_texts(&self, texts: &[&[f32]]) -> Result<Vec<Vec<f32>>> {
        let mut out = Vec::with_capacity(texts.len());
        for (c, chunk) in texts.chunks(ENCODE_BATCH).enumerate() {
            let x = self.text_batch(chunk, c * ENCODE_BATCH)?;
            out.extend(rows(&self.text_forward(&x)?)?);
        }
        Ok(out)
    }

    /// Replaces every variable by the tensor of its name (used by checkpoint loading).
    pub(crate) fn set_vars(
        &self,
        mut get: impl FnMut(&str, &[usize]) -> std::result::Result<Tensor, TmrError>,
    ) -> Result<()> {
        for (name, var) in &self.vars {
            let t = get(name, var.dims())?;
            var.set(&t.to_dtype(DType::F32)?.to_device(&self.device)?)?;
        }
        Ok(())
    }
}

fn rows(t: &Tensor) -> Result<Vec<Vec<f32>>> {
    Ok(t.to_device(&Device::Cpu)?.to_dtype(DType::F32)?.to_vec2()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn tiny() -> TmrConfig {
        TmrConfig {
            d_model: 16,
            layers: 2,
            heads: 2,
            ff_dim: 32,
            max_frames: 40,
            text_hidden: 32,
            latent_dim: 8,
            ..TmrConfig::default()
        }
    }

    fn motion(frames: usize, phase: f64) -> Motion38 {
        Motion38 {
            fps: MOTION_FPS,
            data: (0..frames)
                .map(|t| std::array::from_fn(|d| (0.1 * t as f64 + phase + d as f64).sin()))
                .collect(),
        }
    }

    fn unit_stats() -> FrameStats {
        FrameStats {
            mean: vec![0.0; FRAME_DIM],
            std: vec![1.0; FRAME_DIM],
        }
    }

    #[test]
    fn a_motion_encodes_the_same_alone_and_padded_in_a_batch() {
        let tmr = Tmr::new(tiny(), unit_stats(), 3, &Device::Cpu).unwrap();
        // Odd and even lengths, one longer than max_frames (cropped to its first 40 frames).
        let motions = vec![
            motion(7, 0.0),
            motion(24, 1.0),
            motion(13, 2.0),
            motion(55, 3.0),
        ];
        let together = tmr.encode_motions(&motions).unwrap();
        for (i, m) in motions.iter().enumerate() {
            let alone = tmr.encode_motions(std::slice::from_ref(m)).unwrap();
            for (a, b) in alone[0].iter().zip(&together[i]) {
                assert!((a - b).abs() < 1e-5, "motion {i}: {a} vs {b}");
            }
        }
        let cropped = tmr.encode_motions(&[motion(40, 3.0)]).unwrap();
        assert_eq!(
            cropped[0],
            tmr.encode_motions(&[motion(55, 3.0)]).unwrap()[0]
        );
        // Different motions give different latents.
        assert!((together[0][0] - together[1][0]).abs() > 1e-6);
    }

    #[test]
    fn bad_inputs_are_refused_by_index() {
        let tmr = Tmr::new(tiny(), unit_stats(), 3, &Device::Cpu).unwrap();
        let mut m50 = motion(10, 0.0);
        m50.fps = 50.0;
        let err = tmr
            .encode_motions(&[motion(10, 0.0), m50])
            .unwrap_err()
            .to_string();
        assert!(err.contains("motion 1") && err.contains("50 FPS"), "{err}");
        let mut nan = motion(10, 0.0);
        nan.data[4][9] = f64::NAN;
        let err = tmr.encode_motions(&[nan]).unwrap_err().to_string();
        assert!(err.contains("frame 4"), "{err}");
        let short = vec![0.1f32; 100];
        let ok = vec![0.0f32; 384];
        let err = tmr.encode_texts(&[&ok, &short]).unwrap_err().to_string();
        assert!(
            err.contains("text embedding 1") && err.contains("100"),
            "{err}"
        );
    }

    #[test]
    fn the_same_seed_builds_the_same_weights() {
        let a = Tmr::new(tiny(), unit_stats(), 9, &Device::Cpu).unwrap();
        let b = Tmr::new(tiny(), unit_stats(), 9, &Device::Cpu).unwrap();
        let c = Tmr::new(tiny(), unit_stats(), 10, &Device::Cpu).unwrap();
        let m = [motion(12, 0.5)];
        assert_eq!(a.encode_motions(&m).unwrap(), b.encode_motions(&m).unwrap());
        assert_ne!(a.encode_motions(&m).unwrap(), c.encode_motions(&m).unwrap());
    }
}
