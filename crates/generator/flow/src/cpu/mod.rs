//! The velocity network on the CPU at the rate of faer's GEMM: the same network as
//! [`FlowModel`] (its variables, names and order, read from and written back to it), with every
//! pass written out (layer norm and its modulation, masked attention, the sigmoid GELU, the time
//! MLP and the text projection) and the backward pass written by hand: no autograd graph, no
//! per-operation allocation (the tape's buffers keep their capacity from batch to batch), no
//! gradient into the frames, and the products on faer's kernels, which pick AVX-512 at run time
//! where candle's CPU matmul stays on AVX2.
//!
//! Activations are row-major `[rows, width]`: a row is a token (`R = B (L + N)` of them: each
//! clip's `L` text rows, none in a pooled-only network, then its `N` motion tokens) or a clip (the
//! condition, `B` rows), so every per-token pass reads contiguous numbers. The embedding and the
//! head see the motion rows only, gathered into `[B N, d]`. A linear layer's
//! weight is candle's row-major `(out, in)` buffer, which is the column-major `(in, out)`
//! transpose faer multiplies by; gradients and Adam's moments live in that same order, so a
//! checkpoint and an optimiser state move between the two paths unchanged.
//!
//! The backward pass, for a gated residual `h' = h + g y(LN(h)(1 + a) + b)` per block (the
//! module docs of [`crate::model`] give the network):
//!
//! ```text
//! dy = dh' g,   dg = sum_tokens dh' y,   da = sum_tokens dA xhat,   db = sum_tokens dA
//! dh = dh' + rstd (dxhat - mean(dxhat) - xhat mean(dxhat xhat)),   dxhat = dA (1 + a)
//! attention per head: dP = dO V^T, dS = P (dP - rowsum(dP P)), dQ = dS K / sqrt(dh),
//!                     dK = dS^T Q / sqrt(dh), dV = P^T dO
//! ```
//!
//! It computes what candle computes, in another summation order: results agree to float
//! tolerance, not bit for bit (the tests hold the velocity and every gradient to candle's).

pub(crate) mod learner;
mod objectives;
#[cfg(test)]
mod tests;

use std::sync::Mutex;

use candle_core::{DType, Tensor};

use crate::config::{FlowConfig, TIME_FREQ_DIM};
use crate::model::FlowModel;
use crate::prompt::{TokenRows, missing_tokens, unexpected_tokens};
use crate::{FlowError, Result};
use gentrack_transformer::{self as kernels, Heads, Lin, Modulation, ParamIndex, two_mut as two};
pub use learner::CpuLearner;
pub use objectives::{FlowMatchingPass, SdeStepPass};

/// Variance floor of the parameter-free layer norms: the candle model's.
const LN_EPS: f32 = crate::model::LN_EPS as f32;

/// adaLN's affine, `xhat (1 + scale) + shift`, the clip's chunks `shift` and `scale` of `m`.
fn ada(
    m: &[f32],
    m_width: usize,
    shift: usize,
    scale: usize,
    tokens: usize,
    d: usize,
) -> Modulation<'_> {
    Modulation {
        m,
        m_width,
        shift,
        scale,
        tokens,
        d,
        plus_one: true,
        eps: LN_EPS,
    }
}

/// One block's linear layers.
#[derive(Debug, Clone, Copy)]
struct BlockLayout {
    ada: Lin,
    qkv: Lin,
    out: Lin,
    fc1: Lin,
    fc2: Lin,
}

/// Where each layer's parameters sit in the (candle-ordered) parameter list.
#[derive(Debug, Clone)]
struct Layout {
    embed: Lin,
    time1: Lin,
    time2: Lin,
    text: Lin,
    null_text: usize,
    blocks: Vec<BlockLayout>,
    final_ada: Lin,
    head: Lin,
    /// The token projection and the null token, in a network that reads text tokens.
    text_tokens: Option<(Lin, usize)>,
}

impl Layout {
    fn new(names: &[String], shapes: &[Vec<usize>]) -> Result<Layout> {
        let index = ParamIndex::new(names, shapes);
        let find = |name: &str| index.find(name).map_err(FlowError::Input);
        let lin = |name: &str| index.lin(name).map_err(FlowError::Input);
        let mut blocks = Vec::new();
        while index.contains(&format!("blocks.{}.ada.weight", blocks.len())) {
            let p = format!("blocks.{}", blocks.len());
            blocks.push(BlockLayout {
                ada: lin(&format!("{p}.ada"))?,
                qkv: lin(&format!("{p}.attn.qkv"))?,
                out: lin(&format!("{p}.attn.out"))?,
                fc1: lin(&format!("{p}.mlp.fc1"))?,
                fc2: lin(&format!("{p}.mlp.fc2"))?,
            });
        }
        Ok(Layout {
            embed: lin("embed")?,
            time1: lin("time.fc1")?,
            time2: lin("time.fc2")?,
            text: lin("text")?,
            null_text: find("null_text")?,
            blocks,
            final_ada: lin("final.ada")?,
            head: lin("final.head")?,
            text_tokens: if index.contains("text_tokens.weight") {
                Some((lin("text_tokens")?, find("null_tokens")?))
            } else {
                None
            },
        })
    }
}

/// What one block's forward pass keeps for its backward pass.
#[derive(Debug, Default)]
struct BlockTape {
    m: Vec<f32>,
    xhat1: Vec<f32>,
    rstd1: Vec<f32>,
    a1: Vec<f32>,
    qkv: Vec<f32>,
    probs: Vec<f32>,
    o: Vec<f32>,
    att: Vec<f32>,
    xhat2: Vec<f32>,
    rstd2: Vec<f32>,
    a2: Vec<f32>,
    u: Vec<f32>,
    g: Vec<f32>,
    y: Vec<f32>,
}

/// `buf` as `len` zeros, keeping its capacity.
fn fit(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    buf.clear();
    buf.resize(len, 0.0);
    buf
}

/// The forward pass's record and the backward pass's buffers: one set, reused while shapes
/// stay, grown when they do not.
#[derive(Debug, Default)]
pub struct CpuTape {
    batch: usize,
    frames: usize,
    tokens: usize,
    /// Text rows before each clip's motion tokens.
    words_len: usize,
    mask: Vec<f32>,
    valid: Vec<bool>,
    x0: Vec<f32>,
    emb: Vec<f32>,
    t1: Vec<f32>,
    t1s: Vec<f32>,
    /// The texts the projection saw (nulls mixed in), when the pass projected them.
    text: Option<(Vec<f32>, Vec<bool>)>,
    /// The token rows the projection saw `[B, L, text_dim]` (null tokens mixed in) and `L`.
    words: Option<(Vec<f32>, usize)>,
    /// The motion tokens' embeddings `[B N, d]` before they join the sequence; their hidden
    /// states after the blocks; the head's and the embedding's gradients in that layout.
    e: Vec<f32>,
    hm: Vec<f32>,
    dhm: Vec<f32>,
    dwords: Vec<f32>,
    cpre: Vec<f32>,
    cond: Vec<f32>,
    h: Vec<f32>,
    blocks: Vec<BlockTape>,
    mf: Vec<f32>,
    xhatf: Vec<f32>,
    rstdf: Vec<f32>,
    af: Vec<f32>,
    out: Vec<f32>,
    v: Vec<f32>,
    // Backward buffers.
    dh: Vec<f32>,
    da: Vec<f32>,
    dwide: Vec<f32>,
    dqkv: Vec<f32>,
    dcond: Vec<f32>,
    dm: Vec<f32>,
    dsmall: Vec<f32>,
    partial: Vec<Vec<faer::Mat<f32>>>,
}

/// A batch's text condition at the network's width on the CPU: the pooled projections `[B, d]`
/// and, for a network that reads tokens, the projected token rows `[B, L, d]` with which of them
/// are real (`[B, L]`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CpuText {
    pub pooled: Vec<f32>,
    pub tokens: Vec<f32>,
    pub valid: Vec<bool>,
    pub len: usize,
}

impl CpuText {
    /// `other`'s clips after these (the same `L`).
    pub fn extend(&mut self, other: &CpuText) {
        debug_assert_eq!(self.len, other.len);
        self.pooled.extend_from_slice(&other.pooled);
        self.tokens.extend_from_slice(&other.tokens);
        self.valid.extend_from_slice(&other.valid);
    }

    /// Clips `first..first + count` of a network of width `d`.
    pub fn clips(&self, first: usize, count: usize, d: usize) -> CpuText {
        let l = self.len;
        CpuText {
            pooled: self.pooled[first * d..][..count * d].to_vec(),
            tokens: self.tokens[first * l * d..][..count * l * d].to_vec(),
            valid: self.valid[first * l..][..count * l].to_vec(),
            len: l,
        }
    }
}

/// Gradients of every variable, in the network's order and candle's layout; `null_text` has
/// one only when some text of the batch was dropped for it (candle's graph has it then only);
/// the null token likewise.
#[derive(Debug, Clone)]
pub struct CpuGrads {
    pub params: Vec<Vec<f32>>,
    pub null_text: bool,
}

/// The velocity network's weights on the CPU (see the module docs).
#[derive(Debug)]
pub struct CpuFlow {
    config: FlowConfig,
    names: Vec<String>,
    shapes: Vec<Vec<usize>>,
    params: Vec<Vec<f32>>,
    layout: Layout,
    positions: Vec<f32>,
    freqs: Vec<f32>,
    /// Sampling's buffers (a velocity call takes `&self`).
    sampling: Mutex<CpuTape>,
}

impl CpuFlow {
    /// The network with `model`'s current weights.
    pub fn from_model(model: &FlowModel) -> Result<CpuFlow> {
        let vars = model.vars();
        let names: Vec<String> = vars.iter().map(|(n, _)| n.clone()).collect();
        let shapes: Vec<Vec<usize>> = vars.iter().map(|(_, v)| v.dims().to_vec()).collect();
        let params = vars
            .iter()
            .map(|(_, v)| {
                Ok(v.as_tensor()
                    .flatten_all()?
                    .to_dtype(DType::F32)?
                    .to_vec1()?)
            })
            .collect::<Result<Vec<_>>>()?;
        let layout = Layout::new(&names, &shapes)?;
        let config = model.config().clone();
        let d = config.d_model;
        let max_tokens = config.tokens(config.max_frames);
        let positions = model.positions_rows()?;
        debug_assert_eq!(positions.len(), max_tokens * d);
        let freqs = model.freqs_rows()?;
        Ok(CpuFlow {
            config,
            names,
            shapes,
            params,
            layout,
            positions,
            freqs,
            sampling: Mutex::new(CpuTape::default()),
        })
    }

    pub fn config(&self) -> &FlowConfig {
        &self.config
    }

    /// The variables' names, in the network's order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn shapes(&self) -> &[Vec<usize>] {
        &self.shapes
    }

    /// Every variable's values, row-major, in the network's order.
    pub fn params(&self) -> &[Vec<f32>] {
        &self.params
    }

    pub fn params_mut(&mut self) -> &mut [Vec<f32>] {
        &mut self.params
    }

    /// Writes these weights into `model`'s variables (same network).
    pub fn write_to(&self, model: &FlowModel) -> Result<()> {
        for ((name, var), (p, shape)) in model
            .vars()
            .iter()
            .zip(self.params.iter().zip(&self.shapes))
        {
            if var.dims() != &shape[..] {
                return Err(FlowError::Input(format!(
                    "variable `{name}` has shape {:?}, these weights {shape:?}",
                    var.dims()
                )));
            }
            var.set(&Tensor::from_slice(p, &shape[..], var.device())?)?;
        }
        Ok(())
    }

    /// Zeroed gradients shaped as the variables.
    pub fn zero_grads(&self) -> CpuGrads {
        CpuGrads {
            params: self.params.iter().map(|p| vec![0.0; p.len()]).collect(),
            null_text: false,
        }
    }

    fn check_text(&self, text: &[f32]) -> Result<usize> {
        let k = self.config.text_dim;
        if text.is_empty() || !text.len().is_multiple_of(k) {
            return Err(FlowError::Input(format!(
                "text embeddings of {} numbers: not rows of {k}",
                text.len()
            )));
        }
        Ok(text.len() / k)
    }

    /// Rows of `[B, text_dim]` texts and, for a network that reads them, their token rows (the
    /// null embedding and the null token where `drop[b]`) projected to the network's width, kept
    /// in `tape` for the backward pass.
    pub fn project_text(
        &self,
        text: &[f32],
        tokens: &TokenRows,
        drop: &[bool],
        tape: &mut CpuTape,
    ) -> Result<CpuText> {
        let pooled = self.project_pooled(text, drop, tape)?;
        let b = pooled.len() / self.config.d_model;
        let Some((lin, null)) = self.layout.text_tokens else {
            if tokens.len > 0 {
                return Err(unexpected_tokens());
            }
            tape.words = None;
            return Ok(CpuText {
                pooled,
                ..CpuText::default()
            });
        };
        let (k, l) = (self.config.text_dim, tokens.len);
        if l == 0 {
            return Err(missing_tokens(&self.config));
        }
        if tokens.batch() != b || tokens.rows.len() != b * l * k {
            return Err(FlowError::Input(format!(
                "{} token numbers in rows of {l} for {b} texts of {k} numbers",
                tokens.rows.len()
            )));
        }
        let mut rows = tokens.rows.clone();
        let mut valid = tokens.valid.clone();
        for (c, _) in drop.iter().enumerate().filter(|(c, d)| **d && *c < b) {
            let clip = &mut rows[c * l * k..][..l * k];
            clip.fill(0.0);
            clip[..k].copy_from_slice(&self.params[null]);
            valid[c * l..][..l].fill(false);
            valid[c * l] = true;
        }
        let mut proj = vec![0f32; b * l * self.config.d_model];
        lin.forward(&self.params, &rows, &mut proj);
        tape.words = Some((rows, l));
        Ok(CpuText {
            pooled,
            tokens: proj,
            valid,
            len: l,
        })
    }

    /// The pooled half of [`CpuFlow::project_text`].
    fn project_pooled(&self, text: &[f32], drop: &[bool], tape: &mut CpuTape) -> Result<Vec<f32>> {
        let b = self.check_text(text)?;
        let k = self.config.text_dim;
        let null = &self.params[self.layout.null_text];
        let mut mixed = text.to_vec();
        for (row, _) in mixed
            .chunks_exact_mut(k)
            .zip(drop.iter().chain(std::iter::repeat(&false)))
            .filter(|(_, d)| **d)
        {
            row.copy_from_slice(null);
        }
        let mut proj = vec![0f32; b * self.config.d_model];
        self.layout.text.forward(&self.params, &mixed, &mut proj);
        let mut drops = drop.to_vec();
        drops.resize(b, false);
        tape.text = Some((mixed, drops));
        Ok(proj)
    }

    /// The unconditional branch's condition for one clip at `len` token rows: the null
    /// embedding's projection and, where the network reads tokens, the null token's then zeros.
    pub fn null_projection(&self, len: usize) -> CpuText {
        let d = self.config.d_model;
        let mut pooled = vec![0f32; d];
        self.layout.text.forward(
            &self.params,
            &self.params[self.layout.null_text],
            &mut pooled,
        );
        let Some((lin, null)) = self.layout.text_tokens.filter(|_| len > 0) else {
            return CpuText {
                pooled,
                ..CpuText::default()
            };
        };
        let mut tokens = vec![0f32; len * d];
        lin.forward(&self.params, &self.params[null], &mut tokens[..d]);
        let mut valid = vec![false; len];
        valid[0] = true;
        CpuText {
            pooled,
            tokens,
            valid,
            len,
        }
    }

    /// The velocity `[B, T, 38]` (row-major) at frames `x [B, T, 38]`, flow times `s [B]`,
    /// projected texts and frame mask `[B, T]`, recorded in `tape`. A tape that
    /// [`CpuFlow::project_text`] filled for this batch carries the projection's backward too.
    pub fn forward<'t>(
        &self,
        x: &[f32],
        s: &[f32],
        text: &CpuText,
        mask: &[f32],
        tape: &'t mut CpuTape,
    ) -> Result<&'t [f32]> {
        let text_proj = &text.pooled[..];
        let c = &self.config;
        let (d, f, batch) = (c.d_model, c.frame_dim, s.len());
        if batch == 0 || !mask.len().is_multiple_of(batch) {
            return Err(FlowError::Input(format!(
                "{} mask numbers for {batch} clips",
                mask.len()
            )));
        }
        let t = mask.len() / batch;
        if x.len() != batch * t * f || text_proj.len() != batch * d {
            return Err(FlowError::Input(format!(
                "shapes do not fit: {} frame numbers, {} text numbers for {batch} clips of {t} frames",
                x.len(),
                text_proj.len()
            )));
        }
        if t > c.max_frames {
            return Err(FlowError::Input(format!(
                "{t} frames, the model takes at most {}",
                c.max_frames
            )));
        }
        let words = text.len;
        if self.layout.text_tokens.is_some() != (words > 0)
            || text.valid.len() != batch * words
            || text.tokens.len() != batch * words * d
        {
            return Err(FlowError::Input(format!(
                "{} token rows of {} numbers for {batch} clips, a generator that reads {} text tokens",
                text.valid.len(),
                text.tokens.len(),
                c.text_tokens
            )));
        }
        let (tp, n) = (c.padded_frames(t), c.tokens(t));
        // Each clip's sequence: its text's `words` rows, then its motion's `n` tokens.
        let seq = words + n;
        let rows = batch * seq;
        let motion_rows = batch * n;
        let td = c.token_dim();
        let ff = c.ff_mult * d;
        if let Some((text, _)) = &tape.text
            && text.len() != batch * c.text_dim
        {
            tape.text = None;
        }
        if let Some((rows, l)) = &tape.words
            && (*l != words || rows.len() != batch * words * c.text_dim)
        {
            tape.words = None;
        }
        (tape.batch, tape.frames, tape.tokens, tape.words_len) = (batch, t, n, words);
        tape.mask.clear();
        tape.mask.extend_from_slice(mask);
        // Tokens: each clip's masked frames, zero-padded to whole tokens, are its rows already.
        let x0 = fit(&mut tape.x0, motion_rows * td);
        for b in 0..batch {
            for i in 0..t {
                let m = mask[b * t + i];
                let src = &x[(b * t + i) * f..][..f];
                x0[(b * tp + i) * f..][..f]
                    .iter_mut()
                    .zip(src)
                    .for_each(|(o, v)| *o = v * m);
            }
        }
        tape.valid.clear();
        tape.valid.extend((0..rows).map(|r| {
            let (b, k) = (r / seq, r % seq);
            match k.checked_sub(words) {
                None => text.valid[b * words + k],
                Some(k) => (k * c.patch..((k + 1) * c.patch).min(t)).any(|i| mask[b * t + i] > 0.0),
            }
        }));
        let l = &self.layout;
        let p = &self.params;
        l.embed
            .forward(p, &tape.x0, fit(&mut tape.e, motion_rows * d));
        let h = fit(&mut tape.h, rows * d);
        for (row, hr) in h.chunks_exact_mut(d).enumerate() {
            let (b, k) = (row / seq, row % seq);
            match k.checked_sub(words) {
                None => hr.copy_from_slice(&text.tokens[(b * words + k) * d..][..d]),
                Some(k) => {
                    let pos = &self.positions[k * d..][..d];
                    let e = &tape.e[(b * n + k) * d..][..d];
                    hr.iter_mut()
                        .zip(pos.iter().zip(e))
                        .for_each(|(h, (p, e))| *h = e + p);
                }
            }
        }

        // The condition: SiLU(time MLP(sin/cos(1000 s)) + text).
        let half = TIME_FREQ_DIM / 2;
        let emb = fit(&mut tape.emb, batch * TIME_FREQ_DIM);
        for (b, e) in emb.chunks_exact_mut(TIME_FREQ_DIM).enumerate() {
            let s1000 = s[b] * 1000.0;
            for (i, &fr) in self.freqs.iter().enumerate() {
                let arg = s1000 * fr;
                e[i] = arg.cos();
                e[half + i] = arg.sin();
            }
        }
        l.time1.forward(p, &tape.emb, fit(&mut tape.t1, batch * d));
        kernels::activate::<kernels::Silu>(&tape.t1, fit(&mut tape.t1s, batch * d), d);
        let cpre = fit(&mut tape.cpre, batch * d);
        l.time2.forward(p, &tape.t1s, cpre);
        cpre.iter_mut().zip(text_proj).for_each(|(c, t)| *c += t);
        kernels::activate::<kernels::Silu>(&tape.cpre, fit(&mut tape.cond, batch * d), d);

        let heads = Heads {
            batch,
            tokens: seq,
            heads: c.heads,
            d,
        };
        tape.blocks.resize_with(l.blocks.len(), BlockTape::default);
        for (bl, bt) in l.blocks.iter().zip(tape.blocks.iter_mut()) {
            let mw = 6 * d;
            bl.ada.forward(p, &tape.cond, fit(&mut bt.m, batch * mw));
            let modulation = |shift, scale| ada(&bt.m, mw, shift, scale, seq, d);
            kernels::layer_norm(
                &tape.h,
                fit(&mut bt.xhat1, rows * d),
                fit(&mut bt.rstd1, rows),
                fit(&mut bt.a1, rows * d),
                modulation(0, 1),
            );
            bl.qkv.forward(p, &bt.a1, fit(&mut bt.qkv, rows * 3 * d));
            kernels::attention(
                heads,
                &bt.qkv,
                &tape.valid,
                fit(&mut bt.probs, batch * c.heads * seq * seq),
                fit(&mut bt.o, rows * d),
            );
            bl.out.forward(p, &bt.o, fit(&mut bt.att, rows * d));
            kernels::gated_add(&mut tape.h, &bt.att, &bt.m, mw, 2, seq, d);
            kernels::layer_norm(
                &tape.h,
                fit(&mut bt.xhat2, rows * d),
                fit(&mut bt.rstd2, rows),
                fit(&mut bt.a2, rows * d),
                modulation(3, 4),
            );
            bl.fc1.forward(p, &bt.a2, fit(&mut bt.u, rows * ff));
            kernels::activate::<kernels::SigmoidGelu>(&bt.u, fit(&mut bt.g, rows * ff), ff);
            bl.fc2.forward(p, &bt.g, fit(&mut bt.y, rows * d));
            kernels::gated_add(&mut tape.h, &bt.y, &bt.m, mw, 5, seq, d);
        }
        // The head reads the motion's tokens only.
        let hm = fit(&mut tape.hm, motion_rows * d);
        for (b, clip) in hm.chunks_exact_mut(n * d).enumerate() {
            clip.copy_from_slice(&tape.h[(b * seq + words) * d..][..n * d]);
        }
        l.final_ada
            .forward(p, &tape.cond, fit(&mut tape.mf, batch * 2 * d));
        kernels::layer_norm(
            &tape.hm,
            fit(&mut tape.xhatf, motion_rows * d),
            fit(&mut tape.rstdf, motion_rows),
            fit(&mut tape.af, motion_rows * d),
            ada(&tape.mf, 2 * d, 0, 1, n, d),
        );
        l.head
            .forward(p, &tape.af, fit(&mut tape.out, motion_rows * td));
        let v = fit(&mut tape.v, batch * t * f);
        for b in 0..batch {
            for i in 0..t {
                let m = mask[b * t + i];
                v[(b * t + i) * f..][..f]
                    .iter_mut()
                    .zip(&tape.out[(b * tp + i) * f..][..f])
                    .for_each(|(o, y)| *o = y * m);
            }
        }
        Ok(&tape.v)
    }

    /// The gradients (replacing `grads`) of a loss whose gradient with respect to the last
    /// [`CpuFlow::forward`] on `tape` is `dv [B, T, 38]`. The text projection's (and the null
    /// embedding's) come only when that pass's texts were projected on the same tape.
    pub fn backward(&self, tape: &mut CpuTape, dv: &[f32], grads: &mut CpuGrads) -> Result<()> {
        let c = &self.config;
        let (batch, t, n, words) = (tape.batch, tape.frames, tape.tokens, tape.words_len);
        let (d, f) = (c.d_model, c.frame_dim);
        if dv.len() != batch * t * f || tape.v.len() != dv.len() {
            return Err(FlowError::Input(format!(
                "a velocity gradient of {} numbers for a pass of {} clips of {t} frames",
                dv.len(),
                batch
            )));
        }
        let seq = words + n;
        let (tp, rows, td, ff) = (
            c.padded_frames(t),
            batch * seq,
            c.token_dim(),
            c.ff_mult * d,
        );
        let motion_rows = batch * n;
        let l = &self.layout;
        let p = &self.params;
        let g = &mut grads.params;
        tape.partial.resize_with(p.len(), Vec::new);
        let partial = &mut tape.partial;

        // The head: dout on valid frames only.
        let dout = fit(&mut tape.dwide, rows * td.max(ff).max(3 * d));
        let dout = &mut dout[..motion_rows * td];
        for b in 0..batch {
            for i in 0..t {
                let m = tape.mask[b * t + i];
                dout[(b * tp + i) * f..][..f]
                    .iter_mut()
                    .zip(&dv[(b * t + i) * f..][..f])
                    .for_each(|(o, g)| *o = g * m);
            }
        }
        let da = fit(&mut tape.da, motion_rows * d);
        let (gw, gb) = two(g, l.head.w, l.head.b);
        l.head
            .backward(p, &tape.af, dout, gw, gb, Some(da), &mut partial[l.head.w]);
        let dhm = fit(&mut tape.dhm, motion_rows * d);
        let fm = ada(&tape.mf, 2 * d, 0, 1, n, d);
        kernels::layer_norm_backward(&tape.da, &tape.xhatf, &tape.rstdf, dhm, fm);
        // The text rows feed the head nothing: their gradient starts at zero.
        let dh = fit(&mut tape.dh, rows * d);
        for (b, clip) in tape.dhm.chunks_exact(n * d).enumerate() {
            dh[(b * seq + words) * d..][..n * d].copy_from_slice(clip);
        }
        let dm = fit(&mut tape.dm, batch * 6 * d);
        let dmf = &mut dm[..batch * 2 * d];
        kernels::modulation_grads(&tape.da, &tape.xhatf, dmf, fm);
        let dcond = fit(&mut tape.dcond, batch * d);
        fit(&mut tape.dsmall, batch * d.max(c.text_dim));
        let (gw, gb) = two(g, l.final_ada.w, l.final_ada.b);
        l.final_ada.backward(
            p,
            &tape.cond,
            dmf,
            gw,
            gb,
            Some(dcond),
            &mut partial[l.final_ada.w],
        );

        let heads = Heads {
            batch,
            tokens: seq,
            heads: c.heads,
            d,
        };
        let mw = 6 * d;
        for (bl, bt) in l.blocks.iter().zip(tape.blocks.iter()).rev() {
            let dm = fit(&mut tape.dm, batch * mw);
            let modulation = |shift, scale| ada(&bt.m, mw, shift, scale, seq, d);
            // h' = h_mid + g5 y.
            let dy = fit(&mut tape.da, rows * d);
            kernels::gated_backward(&tape.dh, &bt.y, &bt.m, dm, dy, mw, 5, seq, d);
            let dgelu = &mut tape.dwide[..rows * ff];
            let (gw, gb) = two(g, bl.fc2.w, bl.fc2.b);
            bl.fc2.backward(
                p,
                &bt.g,
                &tape.da,
                gw,
                gb,
                Some(dgelu),
                &mut partial[bl.fc2.w],
            );
            kernels::activate_backward::<kernels::SigmoidGelu>(&bt.u, dgelu, ff);
            let da2 = fit(&mut tape.da, rows * d);
            let (gw, gb) = two(g, bl.fc1.w, bl.fc1.b);
            bl.fc1
                .backward(p, &bt.a2, dgelu, gw, gb, Some(da2), &mut partial[bl.fc1.w]);
            kernels::modulation_grads(&tape.da, &bt.xhat2, dm, modulation(3, 4));
            kernels::layer_norm_backward(
                &tape.da,
                &bt.xhat2,
                &bt.rstd2,
                &mut tape.dh,
                modulation(3, 4),
            );
            // h_mid = h + g2 att.
            let datt = fit(&mut tape.da, rows * d);
            kernels::gated_backward(&tape.dh, &bt.att, &bt.m, dm, datt, mw, 2, seq, d);
            let d_o = &mut tape.dwide[..rows * d];
            let (gw, gb) = two(g, bl.out.w, bl.out.b);
            bl.out.backward(
                p,
                &bt.o,
                &tape.da,
                gw,
                gb,
                Some(d_o),
                &mut partial[bl.out.w],
            );
            let dqkv = fit(&mut tape.dqkv, rows * 3 * d);
            let scratch = fit(&mut tape.da, (batch * c.heads * seq * seq).max(rows * d));
            kernels::attention_backward(
                heads,
                &bt.qkv,
                &bt.probs,
                &tape.dwide[..rows * d],
                dqkv,
                &mut scratch[..batch * c.heads * seq * seq],
            );
            let da1 = fit(&mut tape.da, rows * d);
            let (gw, gb) = two(g, bl.qkv.w, bl.qkv.b);
            bl.qkv.backward(
                p,
                &bt.a1,
                &tape.dqkv,
                gw,
                gb,
                Some(da1),
                &mut partial[bl.qkv.w],
            );
            kernels::modulation_grads(&tape.da, &bt.xhat1, dm, modulation(0, 1));
            kernels::layer_norm_backward(
                &tape.da,
                &bt.xhat1,
                &bt.rstd1,
                &mut tape.dh,
                modulation(0, 1),
            );
            let (gw, gb) = two(g, bl.ada.w, bl.ada.b);
            let dc = &mut tape.dsmall[..batch * d];
            bl.ada.backward(
                p,
                &tape.cond,
                &tape.dm,
                gw,
                gb,
                Some(dc),
                &mut partial[bl.ada.w],
            );
            tape.dcond
                .iter_mut()
                .zip(dc.iter())
                .for_each(|(a, b)| *a += b);
        }

        // The condition: cond = silu(time2(silu(time1(emb))) + text_proj).
        kernels::activate_backward::<kernels::Silu>(&tape.cpre, &mut tape.dcond, d);
        let dt1 = &mut tape.dsmall[..batch * d];
        let (gw, gb) = two(g, l.time2.w, l.time2.b);
        l.time2.backward(
            p,
            &tape.t1s,
            &tape.dcond,
            gw,
            gb,
            Some(dt1),
            &mut partial[l.time2.w],
        );
        kernels::activate_backward::<kernels::Silu>(&tape.t1, dt1, d);
        let (gw, gb) = two(g, l.time1.w, l.time1.b);
        l.time1
            .backward(p, &tape.emb, dt1, gw, gb, None, &mut partial[l.time1.w]);
        grads.null_text = false;
        if let Some((text, drops)) = &tape.text {
            let any = drops.iter().any(|&x| x);
            let dtext = &mut tape.dsmall[..batch * c.text_dim];
            let (gw, gb) = two(g, l.text.w, l.text.b);
            l.text.backward(
                p,
                text,
                &tape.dcond,
                gw,
                gb,
                any.then_some(&mut *dtext),
                &mut partial[l.text.w],
            );
            let dnull = &mut g[l.null_text];
            dnull.fill(0.0);
            if any {
                for (row, _) in dtext
                    .chunks_exact(c.text_dim)
                    .zip(drops)
                    .filter(|(_, d)| **d)
                {
                    dnull.iter_mut().zip(row).for_each(|(o, x)| *o += x);
                }
                grads.null_text = true;
            }
        }
        if let (Some((lin, null)), Some((rows_in, _))) = (l.text_tokens, &tape.words) {
            let dwords = fit(&mut tape.dwords, batch * words * d);
            for (b, clip) in dwords.chunks_exact_mut(words * d).enumerate() {
                clip.copy_from_slice(&tape.dh[b * seq * d..][..words * d]);
            }
            let drops = tape.text.as_ref().map(|(_, d)| &d[..]).unwrap_or(&[]);
            let any = drops.iter().any(|&x| x);
            let mut dx = vec![0f32; if any { batch * words * c.text_dim } else { 0 }];
            let (gw, gb) = two(g, lin.w, lin.b);
            lin.backward(
                p,
                rows_in,
                &tape.dwords,
                gw,
                gb,
                any.then_some(&mut dx[..]),
                &mut partial[lin.w],
            );
            let dnull = &mut g[null];
            dnull.fill(0.0);
            for (b, _) in drops.iter().enumerate().filter(|(_, d)| **d) {
                let row = &dx[b * words * c.text_dim..][..c.text_dim];
                dnull.iter_mut().zip(row).for_each(|(o, x)| *o += x);
            }
        }
        let dhm = fit(&mut tape.dhm, motion_rows * d);
        for (b, clip) in dhm.chunks_exact_mut(n * d).enumerate() {
            clip.copy_from_slice(&tape.dh[(b * seq + words) * d..][..n * d]);
        }
        let (gw, gb) = two(g, l.embed.w, l.embed.b);
        l.embed.backward(
            p,
            &tape.x0,
            &tape.dhm,
            gw,
            gb,
            None,
            &mut partial[l.embed.w],
        );
        Ok(())
    }

    /// The velocity under guidance `w` (`v_u + w (v_c - v_u)`, both branches as one batch of
    /// `2B`) for sampling, with `proj` the conditional projections `[B, d]`.
    pub fn guided_velocity(
        &self,
        x: &[f32],
        s: &[f32],
        proj: &CpuText,
        mask: &[f32],
        guidance: f64,
    ) -> Result<Vec<f32>> {
        let mut tape = self.sampling.lock().unwrap_or_else(|e| e.into_inner());
        (tape.text, tape.words) = (None, None);
        if guidance == 1.0 {
            return Ok(self.forward(x, s, proj, mask, &mut tape)?.to_vec());
        }
        let b = s.len();
        let null = self.null_projection(proj.len);
        let mut proj2 = proj.clone();
        for _ in 0..b {
            proj2.extend(&null);
        }
        let both = |a: &[f32]| [a, a].concat();
        let v = self.forward(&both(x), &both(s), &proj2, &both(mask), &mut tape)?;
        let (vc, vu) = v.split_at(v.len() / 2);
        let w = guidance as f32;
        Ok(vc.iter().zip(vu).map(|(c, u)| u + w * (c - u)).collect())
    }
}

/// The condition of a sampling call on the CPU network: the projected texts and the guidance.
#[derive(Debug, Clone)]
pub struct CpuCond {
    proj: CpuText,
    guidance: f64,
}

impl CpuFlow {
    /// The condition for sampling `texts` (`[B, text_dim]`, with their token rows where the
    /// network reads them) with guidance `w`.
    pub fn prepare(&self, texts: &[f32], tokens: &TokenRows, guidance: f64) -> Result<CpuCond> {
        Ok(CpuCond {
            proj: self.project_text(texts, tokens, &[], &mut CpuTape::default())?,
            guidance,
        })
    }
}

fn values(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_dtype(DType::F32)?.to_vec1()?)
}

impl crate::sample::VelocityField for CpuFlow {
    type Cond = CpuCond;

    fn velocity(&self, x: &Tensor, s: &Tensor, cond: &CpuCond, mask: &Tensor) -> Result<Tensor> {
        let v = self.guided_velocity(
            &values(x)?,
            &values(s)?,
            &cond.proj,
            &values(mask)?,
            cond.guidance,
        )?;
        Ok(Tensor::from_vec(v, x.dims(), x.device())?)
    }
}
