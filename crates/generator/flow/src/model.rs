//! The velocity network: a transformer encoder over patches of frames, conditioned by adaLN-Zero.
//!
//! Shapes (`B` clips, `T` frames, `N = ceil(T / patch)` tokens, `d = d_model`):
//!
//! ```text
//! x [B,T,38] * mask ──pad to N*patch──▶ [B,N,patch*38] ──linear──▶ [B,N,d] + sinusoidal position
//! s [B] ──sin/cos(1000 s, 256)──▶ MLP(SiLU) ──▶ [B,d] ┐
//! text [B,384] (or the learned null) ──linear──▶ [B,d] ┴─ + ─▶ c, SiLU(c) feeds every adaLN
//! block k:  h += g1 * Attn(LN(h) (1 + a1) + b1)     (keys of padded tokens masked out)
//!           h += g2 * MLP (LN(h) (1 + a2) + b2)     (GELU; a, b, g = linear(SiLU(c)), zero-init)
//! head:     LN(h) (1 + a) + b ──linear──▶ [B,N,patch*38] ──unpatch──▶ [B,T,38] * mask = v
//! ```
//!
//! A network with `text_tokens = L > 0` also reads the prompt's first `L` encoder outputs: each
//! projected to `d` (`[B,L,384] ──linear──▶ [B,L,d]`) and placed before the motion's tokens, so
//! every block attends over `L + N` tokens (padded text rows masked as keys, like padded frames),
//! and the head reads the motion's `N` only. A dropped text (guidance's unconditional branch)
//! becomes one learned null token. The pooled embedding still conditions every adaLN: the
//! tokens add the words, the pooled vector keeps the sentence's gist.
//!
//! Why adaLN rather than a condition token or a vector added to the tokens: the condition is one
//! vector per clip (a sentence embedding and a scalar time), so scaling and shifting every block's
//! normalised activations lets it steer each layer at a cost per clip, not per token, and the
//! zero-initialised gates (DiT's adaLN-Zero, Peebles & Xie 2023) make every block start as the
//! identity, which keeps early training stable. Layer norms carry no affine parameters of their
//! own because the modulation supplies them.
//!
//! Padding: padded frames are zeroed before patching and padded tokens are masked as attention
//! keys, so the velocity of a valid frame does not depend on what, or how much, padding follows;
//! the output is zero on padded frames.
//!
//! Every operation here has a backward pass (candle's fused layer norm and last-dimension
//! softmax do not), so one code path serves training, sampling and FlowGRPO's recomputed
//! log-probabilities, and a recomputation under unchanged weights gives the sampled numbers.
//! (The fused kernels measured no faster here: at 60 tokens of width 128 the products dominate.)
//! The head is zero-initialised as well, so a fresh model predicts `v = 0`.
//!
//! All randomness (initial weights) comes from a seed through [`Noise`].

use candle_core::{D, DType, Device, Tensor, Var};

use gentrack_rng::Noise;

use crate::config::{FlowConfig, TIME_FREQ_DIM};
use crate::prompt::{Prompt, TokenRows, missing_tokens, unexpected_tokens};
use crate::sample::VelocityField;
use crate::{FlowError, Result};

/// Variance floor of the parameter-free layer norms.
pub(crate) const LN_EPS: f64 = 1e-6;
/// What a masked attention score becomes: exp underflows to exactly 0 after the max shift.
const MASKED: f64 = -1e9;

/// `y = x w^T + b` over the last dimension, as one 2-D product whatever the leading dims.
#[derive(Debug, Clone)]
struct Linear {
    w: Tensor,
    b: Tensor,
}

impl Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let inner = *dims
            .last()
            .expect("a linear layer's input has a last dimension");
        let rows = x.elem_count() / inner.max(1);
        let y = x
            .reshape((rows, inner))?
            .matmul(&self.w.t()?)?
            .broadcast_add(&self.b)?;
        let mut out = dims;
        *out.last_mut().expect("non-empty") = self.w.dim(0)?;
        Ok(y.reshape(out)?)
    }
}

#[derive(Debug, Clone, Copy)]
enum Init {
    /// Uniform in +-sqrt(6 / (fan_in + fan_out)) (Glorot), DiT's choice for its linears.
    Xavier,
    /// N(0, std^2), DiT's choice for the time MLP.
    Normal(f64),
    Zero,
}

/// Creates the variables in a fixed order from one seeded stream.
struct Builder {
    noise: Noise,
    device: Device,
    vars: Vec<(String, Var)>,
}

impl Builder {
    fn var(&mut self, name: String, data: Vec<f32>, shape: &[usize]) -> Result<Tensor> {
        let var = Var::from_vec(data, shape, &self.device)?;
        let t = var.as_tensor().clone();
        self.vars.push((name, var));
        Ok(t)
    }

    fn linear(&mut self, name: &str, input: usize, output: usize, init: Init) -> Result<Linear> {
        let n = input * output;
        let w: Vec<f32> = match init {
            Init::Xavier => {
                let bound = (6.0 / (input + output) as f64).sqrt();
                (0..n)
                    .map(|_| self.noise.range(-bound, bound) as f32)
                    .collect()
            }
            Init::Normal(std) => (0..n).map(|_| (std * self.noise.normal()) as f32).collect(),
            Init::Zero => vec![0.0; n],
        };
        Ok(Linear {
            w: self.var(format!("{name}.weight"), w, &[output, input])?,
            b: self.var(format!("{name}.bias"), vec![0.0; output], &[output])?,
        })
    }
}

/// One pre-norm transformer block with adaLN-Zero modulation.
#[derive(Debug, Clone)]
struct Block {
    ada: Linear,
    qkv: Linear,
    out: Linear,
    fc1: Linear,
    fc2: Linear,
}

impl Block {
    fn forward(&self, h: &Tensor, c: &Tensor, bias: &Tensor, heads: usize) -> Result<Tensor> {
        let m = self.ada.forward(c)?.unsqueeze(1)?.chunk(6, 2)?;
        let a = modulate(&layer_norm(h)?, &m[0], &m[1])?;
        let h = (h + self.attention(&a, bias, heads)?.broadcast_mul(&m[2])?)?;
        let a = modulate(&layer_norm(&h)?, &m[3], &m[4])?;
        let y = self.fc2.forward(&gelu(&self.fc1.forward(&a)?)?)?;
        Ok((h + y.broadcast_mul(&m[5])?)?)
    }

    fn attention(&self, x: &Tensor, bias: &Tensor, heads: usize) -> Result<Tensor> {
        let (b, n, d) = x.dims3()?;
        let dh = d / heads;
        let qkv = self
            .qkv
            .forward(x)?
            .reshape((b, n, 3, heads, dh))?
            .permute((2, 0, 3, 1, 4))?;
        // Scaling q (B,H,N,dh) is cheaper than scaling the scores (B,H,N,N) once N > dh.
        let q = qkv.get(0)?.affine(1.0 / (dh as f64).sqrt(), 0.0)?;
        let k = qkv.get(1)?.contiguous()?;
        let v = qkv.get(2)?.contiguous()?;
        let scores = q.matmul(&k.t()?)?.broadcast_add(bias)?;
        let att = softmax_last(&scores)?;
        let o = att.matmul(&v)?.transpose(1, 2)?.reshape((b, n, d))?;
        self.out.forward(&o)
    }
}

/// Layer norm over the last dimension without affine parameters (adaLN supplies them).
fn layer_norm(x: &Tensor) -> Result<Tensor> {
    let d = x.dim(D::Minus1)? as f64;
    let mean = x.sum_keepdim(D::Minus1)?.affine(1.0 / d, 0.0)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc.sqr()?.sum_keepdim(D::Minus1)?.affine(1.0 / d, LN_EPS)?;
    Ok(xc.broadcast_div(&var.sqrt()?)?)
}

/// GELU in its sigmoid form `x sigmoid(1.702 x)` (Hendrycks & Gimpel 2016; within 0.02 of the
/// erf form), written as `silu(1.702 x) / 1.702`: candle's erf and tanh GELUs evaluate scalar
/// libm functions per element and made a single-core forward about 45% slower.
fn gelu(x: &Tensor) -> Result<Tensor> {
    const K: f64 = 1.702;
    Ok(x.affine(K, 0.0)?.silu()?.affine(1.0 / K, 0.0)?)
}

/// `x (1 + scale) + shift`, the modulation broadcast over tokens.
fn modulate(x: &Tensor, shift: &Tensor, scale: &Tensor) -> Result<Tensor> {
    Ok(x.broadcast_mul(&scale.affine(1.0, 1.0)?)?
        .broadcast_add(shift)?)
}

/// Softmax over the last dimension; the max shift is a constant for the gradient, so it is
/// detached rather than differentiated.
fn softmax_last(x: &Tensor) -> Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?.detach();
    let e = x.broadcast_sub(&max)?.exp()?;
    Ok(e.broadcast_div(&e.sum_keepdim(D::Minus1)?)?)
}

/// A batch's prompts as tensors: the pooled embeddings `[B, text_dim]` and, for a network that
/// reads tokens, the token rows `[B, L, text_dim]` with their mask `[B, L]` (1 real, 0 padding).
#[derive(Debug, Clone)]
pub struct TextBatch {
    pub pooled: Tensor,
    pub tokens: Option<(Tensor, Tensor)>,
}

impl TextBatch {
    /// Pooled embeddings only (a network without text tokens).
    pub fn pooled(pooled: Tensor) -> TextBatch {
        TextBatch {
            pooled,
            tokens: None,
        }
    }

    /// The embeddings of `prompts` for a network configured by `config`, on `device`.
    pub fn of<P: Prompt>(config: &FlowConfig, prompts: &[P], device: &Device) -> Result<TextBatch> {
        let k = config.text_dim;
        let mut flat = Vec::with_capacity(prompts.len() * k);
        for (i, p) in prompts.iter().enumerate() {
            let t = p.pooled();
            if t.len() != k {
                return Err(FlowError::Input(format!(
                    "text {i} has {} numbers, the model takes {k}",
                    t.len()
                )));
            }
            flat.extend_from_slice(t);
        }
        let pooled = Tensor::from_vec(flat, (prompts.len(), k), device)?;
        let rows = TokenRows::of(config, prompts)?;
        Ok(TextBatch {
            pooled,
            tokens: rows.tensors(k, device)?,
        })
    }

    /// Clips in the batch.
    pub fn batch(&self) -> Result<usize> {
        Ok(self.pooled.dim(0)?)
    }

    /// The token rows as the CPU path takes them (none without tokens).
    pub fn token_rows(&self) -> Result<TokenRows> {
        match &self.tokens {
            Some((rows, mask)) => TokenRows::from_tensors(rows, mask),
            None => Ok(TokenRows::default()),
        }
    }
}

impl TokenRows {
    /// The rows of `[B, L, k]` token tensors and their `[B, L]` mask.
    pub fn from_tensors(rows: &Tensor, mask: &Tensor) -> Result<TokenRows> {
        let (_, len, _) = rows.dims3()?;
        Ok(TokenRows {
            rows: rows.flatten_all()?.to_dtype(DType::F32)?.to_vec1()?,
            valid: mask
                .flatten_all()?
                .to_dtype(DType::F32)?
                .to_vec1::<f32>()?
                .iter()
                .map(|&m| m > 0.0)
                .collect(),
            len,
        })
    }

    /// `[B, L, k]` rows and their `[B, L]` mask; `None` without tokens.
    pub fn tensors(&self, k: usize, device: &Device) -> Result<Option<(Tensor, Tensor)>> {
        if self.len == 0 {
            return Ok(None);
        }
        let b = self.batch();
        let mask: Vec<f32> = self.valid.iter().map(|&v| f32::from(u8::from(v))).collect();
        Ok(Some((
            Tensor::from_slice(&self.rows, (b, self.len, k), device)?,
            Tensor::from_vec(mask, (b, self.len), device)?,
        )))
    }
}

/// A batch's text condition at the network's width: the pooled projection `[B, d]` and, for a
/// network that reads tokens, the projected token rows `[B, L, d]` with their attention bias
/// `[B, 1, 1, L]` (0 on real rows, a large negative number on padding).
#[derive(Debug, Clone)]
pub struct ProjectedText {
    pub pooled: Tensor,
    pub tokens: Option<(Tensor, Tensor)>,
}

impl ProjectedText {
    /// Two batches as one: `self`'s clips, then `other`'s.
    fn cat(&self, other: &ProjectedText) -> Result<ProjectedText> {
        let tokens = match (&self.tokens, &other.tokens) {
            (Some((a, ab)), Some((b, bb))) => {
                Some((Tensor::cat(&[a, b], 0)?, Tensor::cat(&[ab, bb], 0)?))
            }
            _ => None,
        };
        Ok(ProjectedText {
            pooled: Tensor::cat(&[&self.pooled, &other.pooled], 0)?,
            tokens,
        })
    }
}

/// The text condition of a batch, projected once for a whole sampling call.
#[derive(Debug, Clone)]
pub struct TextCond {
    /// `B` clips, or `2B` (conditional rows, then the null embedding's) when guided.
    proj: ProjectedText,
    guidance: f64,
    batch: usize,
}

impl TextCond {
    /// Clips in the batch.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The guidance weight `w` of `v = v_u + w (v_c - v_u)`.
    pub fn guidance(&self) -> f64 {
        self.guidance
    }

    /// Whether a velocity needs the unconditional pass too (`w != 1`).
    pub fn guided(&self) -> bool {
        self.guidance != 1.0
    }
}

/// The velocity network and its variables.
pub struct FlowModel {
    config: FlowConfig,
    device: Device,
    vars: Vec<(String, Var)>,
    embed: Linear,
    time1: Linear,
    time2: Linear,
    text: Linear,
    null_text: Tensor,
    blocks: Vec<Block>,
    final_ada: Linear,
    head: Linear,
    /// The token projection and the learned null token `[1, text_dim]` (`text_tokens > 0`).
    text_tokens: Option<(Linear, Tensor)>,
    /// `[max_tokens, d]`, constant.
    positions: Tensor,
    /// `[1, TIME_FREQ_DIM / 2]`, constant.
    freqs: Tensor,
}

impl std::fmt::Debug for FlowModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FlowModel")
            .field("config", &self.config)
            .field("device", &self.device)
            .field("parameters", &self.parameter_count())
            .finish_non_exhaustive()
    }
}

impl FlowModel {
    /// A fresh network with weights drawn from `seed`.
    pub fn new(config: FlowConfig, device: &Device, seed: u64) -> Result<FlowModel> {
        config
            .check()
            .map_err(|e| FlowError::Input(format!("flow config: {e}")))?;
        let d = config.d_model;
        let mut b = Builder {
            noise: Noise::new(seed),
            device: device.clone(),
            vars: Vec::new(),
        };
        let embed = b.linear("embed", config.token_dim(), d, Init::Xavier)?;
        let time1 = b.linear("time.fc1", TIME_FREQ_DIM, d, Init::Normal(0.02))?;
        let time2 = b.linear("time.fc2", d, d, Init::Normal(0.02))?;
        let text = b.linear("text", config.text_dim, d, Init::Xavier)?;
        // A random unit vector: the same scale as the sentence embeddings it stands in for.
        let mut null: Vec<f64> = (0..config.text_dim).map(|_| b.noise.normal()).collect();
        let norm = null.iter().map(|v| v * v).sum::<f64>().sqrt();
        null.iter_mut().for_each(|v| *v /= norm);
        let null_text = b.var(
            "null_text".into(),
            null.iter().map(|&v| v as f32).collect(),
            &[1, config.text_dim],
        )?;
        let ff = config.ff_mult * d;
        let mut blocks = Vec::with_capacity(config.layers);
        for k in 0..config.layers {
            let p = format!("blocks.{k}");
            blocks.push(Block {
                ada: b.linear(&format!("{p}.ada"), d, 6 * d, Init::Zero)?,
                qkv: b.linear(&format!("{p}.attn.qkv"), d, 3 * d, Init::Xavier)?,
                out: b.linear(&format!("{p}.attn.out"), d, d, Init::Xavier)?,
                fc1: b.linear(&format!("{p}.mlp.fc1"), d, ff, Init::Xavier)?,
                fc2: b.linear(&format!("{p}.mlp.fc2"), ff, d, Init::Xavier)?,
            });
        }
        let final_ada = b.linear("final.ada", d, 2 * d, Init::Zero)?;
        let head = b.linear("final.head", d, config.token_dim(), Init::Zero)?;
        // Created after every other variable, so a pooled-only network's draws are unchanged.
        let text_tokens = if config.text_tokens > 0 {
            let proj = b.linear("text_tokens", config.text_dim, d, Init::Xavier)?;
            let null: Vec<f32> = (0..config.text_dim)
                .map(|_| b.noise.normal() as f32)
                .collect();
            let null = b.var("null_tokens".into(), null, &[1, config.text_dim])?;
            Some((proj, null))
        } else {
            None
        };

        let max_tokens = config.tokens(config.max_frames);
        let mut pos = vec![0f32; max_tokens * d];
        for p in 0..max_tokens {
            for i in 0..d / 2 {
                let angle = p as f64 / 10_000f64.powf(2.0 * i as f64 / d as f64);
                pos[p * d + 2 * i] = angle.sin() as f32;
                pos[p * d + 2 * i + 1] = angle.cos() as f32;
            }
        }
        let half = TIME_FREQ_DIM / 2;
        let freqs: Vec<f32> = (0..half)
            .map(|i| (-(10_000f64.ln()) * i as f64 / half as f64).exp() as f32)
            .collect();
        Ok(FlowModel {
            positions: Tensor::from_vec(pos, (max_tokens, d), device)?,
            freqs: Tensor::from_vec(freqs, (1, half), device)?,
            config,
            device: device.clone(),
            vars: b.vars,
            embed,
            time1,
            time2,
            text,
            null_text,
            blocks,
            final_ada,
            head,
            text_tokens,
        })
    }

    pub fn config(&self) -> &FlowConfig {
        &self.config
    }

    /// Changes the training choices that leave the network's shape alone (condition dropout,
    /// flow-time sampling, the joint-smoothness weights), for a run that starts from these
    /// weights; refuses a change of shape or an invalid choice.
    pub fn set_training_choices(&mut self, change: impl FnOnce(&mut FlowConfig)) -> Result<()> {
        let mut next = self.config.clone();
        change(&mut next);
        let shape = |c: &FlowConfig| {
            [
                c.frame_dim,
                c.text_dim,
                c.d_model,
                c.layers,
                c.heads,
                c.ff_mult,
                c.patch,
                c.max_frames,
                c.text_tokens,
            ]
        };
        if shape(&next) != shape(&self.config) {
            return Err(FlowError::Input(
                "a training choice may not change the network's shape".into(),
            ));
        }
        next.check()
            .map_err(|e| FlowError::Input(format!("flow config: {e}")))?;
        self.config = next;
        Ok(())
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The trainable variables by name, in a fixed order (what an optimiser and a checkpoint see).
    pub fn vars(&self) -> &[(String, Var)] {
        &self.vars
    }

    /// Trainable numbers.
    pub fn parameter_count(&self) -> usize {
        self.vars.iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// `[B, text_dim]` texts to `[B, d]`; rows with `drop[b]` use the learned null embedding
    /// instead (classifier-free-guidance dropout in training). `drop` may be empty: keep all.
    pub fn project_text(&self, text: &Tensor, drop: &[bool]) -> Result<Tensor> {
        let (b, k) = text.dims2()?;
        if k != self.config.text_dim {
            return Err(FlowError::Input(format!(
                "text embeddings have {k} numbers, the model takes {}",
                self.config.text_dim
            )));
        }
        let text = if drop.iter().any(|&d| d) {
            let keep: Vec<f32> = (0..b)
                .map(|i| if drop.get(i) == Some(&true) { 0.0 } else { 1.0 })
                .collect();
            let keep = Tensor::from_vec(keep, (b, 1), &self.device)?;
            let null = self.null_text.broadcast_as((b, k))?;
            (text.broadcast_mul(&keep)? + null.broadcast_mul(&keep.affine(-1.0, 1.0)?)?)?
        } else {
            text.clone()
        };
        self.text.forward(&text)
    }

    /// A batch's prompts at the network's width; rows with `drop[b]` take the null embedding
    /// and the null token instead. Refuses token rows this network does not read, or their
    /// absence where it does.
    pub fn project(&self, text: &TextBatch, drop: &[bool]) -> Result<ProjectedText> {
        let pooled = self.project_text(&text.pooled, drop)?;
        let tokens = match (&self.text_tokens, &text.tokens) {
            (None, None) => None,
            (Some((proj, _)), Some((rows, valid))) => {
                let (b, l, k) = rows.dims3()?;
                if k != self.config.text_dim || valid.dims() != [b, l] || b != pooled.dim(0)? {
                    return Err(FlowError::Input(format!(
                        "token rows {:?} with mask {:?} for {} texts of {} numbers",
                        rows.dims(),
                        valid.dims(),
                        pooled.dim(0)?,
                        self.config.text_dim
                    )));
                }
                let (rows, valid) = if drop.iter().any(|&d| d) {
                    let keep: Vec<f32> = (0..b)
                        .map(|i| if drop.get(i) == Some(&true) { 0.0 } else { 1.0 })
                        .collect();
                    let keep = Tensor::from_vec(keep, (b, 1), &self.device)?;
                    let (seq, first) = self.null_sequence(l)?;
                    let mix = |x: &Tensor, null: &Tensor, keep: &Tensor| -> Result<Tensor> {
                        Ok((x.broadcast_mul(keep)?
                            + null.broadcast_mul(&keep.affine(-1.0, 1.0)?)?)?)
                    };
                    let keep3 = keep.unsqueeze(2)?;
                    (mix(rows, &seq, &keep3)?, mix(valid, &first, &keep)?)
                } else {
                    (rows.clone(), valid.clone())
                };
                let bias = valid.affine(-MASKED, MASKED)?.reshape((b, 1, 1, l))?;
                Some((proj.forward(&rows)?, bias))
            }
            (None, Some(_)) => {
                return Err(unexpected_tokens());
            }
            (Some(_), None) => {
                return Err(missing_tokens(&self.config));
            }
        };
        Ok(ProjectedText { pooled, tokens })
    }

    /// The null token followed by `len - 1` zero rows `[1, len, text_dim]`, and its mask
    /// `[1, len]` (the null token alone is real).
    fn null_sequence(&self, len: usize) -> Result<(Tensor, Tensor)> {
        let (_, null) = self
            .text_tokens
            .as_ref()
            .expect("a network that reads tokens");
        let k = self.config.text_dim;
        let mut seq = null.reshape((1, 1, k))?;
        if len > 1 {
            seq = Tensor::cat(
                &[
                    &seq,
                    &Tensor::zeros((1, len - 1, k), DType::F32, &self.device)?,
                ],
                1,
            )?;
        }
        let mut first = vec![0f32; len];
        first[0] = 1.0;
        Ok((seq, Tensor::from_vec(first, (1, len), &self.device)?))
    }

    /// The condition for sampling a batch with guidance `w` (`w = 1`: conditional only).
    pub fn prepare(&self, text: &TextBatch, guidance: f64) -> Result<TextCond> {
        let batch = text.batch()?;
        let cond = self.project(text, &[])?;
        let proj = if guidance != 1.0 {
            let pooled = self
                .text
                .forward(&self.null_text)?
                .broadcast_as((batch, self.config.d_model))?
                .contiguous()?;
            let tokens = match (&self.text_tokens, &cond.tokens) {
                (Some((proj, _)), Some((rows, _))) => {
                    let (seq, first) = self.null_sequence(rows.dim(1)?)?;
                    let (l, d) = (rows.dim(1)?, self.config.d_model);
                    let bias = first.affine(-MASKED, MASKED)?.reshape((1, 1, 1, l))?;
                    Some((
                        proj.forward(&seq)?
                            .broadcast_as((batch, l, d))?
                            .contiguous()?,
                        bias.broadcast_as((batch, 1, 1, l))?.contiguous()?,
                    ))
                }
                _ => None,
            };
            cond.cat(&ProjectedText { pooled, tokens })?
        } else {
            cond
        };
        Ok(TextCond {
            proj,
            guidance,
            batch,
        })
    }

    fn time_embedding(&self, s: &Tensor) -> Result<Tensor> {
        let args = s
            .affine(1000.0, 0.0)?
            .unsqueeze(1)?
            .broadcast_mul(&self.freqs)?;
        let emb = Tensor::cat(&[&args.cos()?, &args.sin()?], 1)?;
        self.time2.forward(&self.time1.forward(&emb)?.silu()?)
    }

    /// The conditional velocity `[B,T,38]` at normalised frames `x [B,T,38]`, flow times
    /// `s [B]`, texts and frame mask `[B,T]` (1 valid, 0 padding).
    pub fn velocity(
        &self,
        x: &Tensor,
        s: &Tensor,
        text: &TextBatch,
        mask: &Tensor,
    ) -> Result<Tensor> {
        let proj = self.project(text, &[])?;
        self.forward(x, s, &proj, mask)
    }

    /// The guided velocity `v_u + w (v_c - v_u)` under a prepared condition; both branches run
    /// as one batch of `2B`.
    pub fn guided_velocity(
        &self,
        x: &Tensor,
        s: &Tensor,
        cond: &TextCond,
        mask: &Tensor,
    ) -> Result<Tensor> {
        if !cond.guided() {
            return self.forward(x, s, &cond.proj, mask);
        }
        let b = cond.batch;
        let v = self.forward(
            &Tensor::cat(&[x, x], 0)?,
            &Tensor::cat(&[s, s], 0)?,
            &cond.proj,
            &Tensor::cat(&[mask, mask], 0)?,
        )?;
        let (vc, vu) = (v.narrow(0, 0, b)?, v.narrow(0, b, b)?);
        Ok(((vc - &vu)?.affine(cond.guidance, 0.0)? + vu)?)
    }

    /// The network on projected texts (from [`FlowModel::project`]).
    pub fn forward(
        &self,
        x: &Tensor,
        s: &Tensor,
        text: &ProjectedText,
        mask: &Tensor,
    ) -> Result<Tensor> {
        let text_proj = &text.pooled;
        let c = &self.config;
        let (b, t, f) = x.dims3()?;
        if f != c.frame_dim {
            return Err(FlowError::Input(format!(
                "frames have {f} numbers, the model takes {}",
                c.frame_dim
            )));
        }
        if t > c.max_frames {
            return Err(FlowError::Input(format!(
                "{t} frames, the model takes at most {}",
                c.max_frames
            )));
        }
        if mask.dims() != [b, t] || s.dims() != [b] || text_proj.dims() != [b, c.d_model] {
            return Err(FlowError::Input(format!(
                "shapes do not fit: x {:?}, s {:?}, text {:?}, mask {:?}",
                x.dims(),
                s.dims(),
                text_proj.dims(),
                mask.dims()
            )));
        }
        let (tp, n) = (c.padded_frames(t), c.tokens(t));
        let fmask = mask.unsqueeze(2)?;
        let mut x = x.broadcast_mul(&fmask)?;
        let mut m = mask.clone();
        if tp > t {
            x = x.pad_with_zeros(1, 0, tp - t)?;
            m = m.pad_with_zeros(1, 0, tp - t)?;
        }
        let tokens = x.reshape((b, n, c.token_dim()))?;
        let h = self
            .embed
            .forward(&tokens)?
            .broadcast_add(&self.positions.narrow(0, 0, n)?)?;
        // A token is a key iff any of its frames is valid; padding inside it is zero already.
        let bias = m
            .reshape((b, n, c.patch))?
            .max_keepdim(2)?
            .affine(-MASKED, MASKED)?
            .reshape((b, 1, 1, n))?;
        let cond = (self.time_embedding(s)? + text_proj)?.silu()?;
        let (mut h, bias, words) = match &text.tokens {
            Some((rows, row_bias)) if rows.dims3()? == (b, rows.dim(1)?, c.d_model) => {
                let words = rows.dim(1)?;
                (
                    Tensor::cat(&[rows, &h], 1)?,
                    Tensor::cat(&[row_bias, &bias], 3)?,
                    words,
                )
            }
            Some((rows, _)) => {
                return Err(FlowError::Input(format!(
                    "token rows {:?} for {b} clips of width {}",
                    rows.dims(),
                    c.d_model
                )));
            }
            None if self.text_tokens.is_some() => {
                return Err(missing_tokens(c));
            }
            None => (h, bias, 0),
        };
        for block in &self.blocks {
            h = block.forward(&h, &cond, &bias, c.heads)?;
        }
        if words > 0 {
            h = h.narrow(1, words, n)?;
        }
        let m = self.final_ada.forward(&cond)?.unsqueeze(1)?.chunk(2, 2)?;
        let h = modulate(&layer_norm(&h)?, &m[0], &m[1])?;
        let mut out = self.head.forward(&h)?.reshape((b, tp, f))?;
        if tp > t {
            out = out.narrow(1, 0, t)?;
        }
        Ok(out.broadcast_mul(&fmask)?)
    }

    /// The sinusoidal position table `[max_tokens, d]`, row-major.
    pub(crate) fn positions_rows(&self) -> Result<Vec<f32>> {
        Ok(self.positions.flatten_all()?.to_vec1()?)
    }

    /// The time embedding's frequencies `[TIME_FREQ_DIM / 2]`.
    pub(crate) fn freqs_rows(&self) -> Result<Vec<f32>> {
        Ok(self.freqs.flatten_all()?.to_vec1()?)
    }

    /// Replaces every variable's value with `tensors[name]` (same shapes); `bad` words errors.
    pub(crate) fn set_vars(
        &self,
        tensors: &std::collections::HashMap<String, Tensor>,
        bad: &dyn Fn(String) -> FlowError,
    ) -> Result<()> {
        for (name, var) in &self.vars {
            let t = tensors
                .get(name)
                .ok_or_else(|| bad(format!("tensor `{name}` missing")))?;
            if t.dims() != var.dims() {
                return Err(bad(format!(
                    "tensor `{name}` has shape {:?}, the network needs {:?}",
                    t.dims(),
                    var.dims()
                )));
            }
            var.set(&t.to_dtype(DType::F32)?.to_device(&self.device)?)?;
        }
        Ok(())
    }
}

impl VelocityField for FlowModel {
    type Cond = TextCond;

    fn velocity(&self, x: &Tensor, s: &Tensor, cond: &TextCond, mask: &Tensor) -> Result<Tensor> {
        self.guided_velocity(x, s, cond, mask)
    }
}
