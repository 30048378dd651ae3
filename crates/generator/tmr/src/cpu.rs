//! TMR-G1's training on the CPU at the rate of faer's GEMM: both encoders and the contrastive
//! loss written out over [`gentrack_transformer`]'s passes, with the backward pass by hand (no
//! autograd graph, no gradient into the frames or the sentence embeddings), the same variables,
//! names and layout as [`Tmr`]'s (read from it, written back after every step), and Adam's
//! moments in candle's order, so that a checkpoint and its optimiser state move between the two
//! paths unchanged.
//!
//! A block's `q`, `k` and `v` run as one product over their weights stacked (`[3d, d]`, the three
//! row-major buffers one after another), and their gradient is split back. The loss, for unit
//! rows `m_i = x_i / |x_i|`, `t_j = y_j / |y_j|` and filtered logits `F = keep ? m t^T / tau : -1e4`:
//!
//! ```text
//! L = (CE_rows(F) + CE_cols(F)) / 2,   dF_ij = (softmax_j(F_i.)_j + softmax_i(F_.j)_i - 2 delta_ij) / 2B
//! dS = dF keep / tau,   dm = dS t,   dt = dS^T m,   dx = (dm - m (m . dm)) / |x|
//! ```

use candle_core::{DType, Tensor};
use gentrack_optim::FlatMoments;
use gentrack_transformer::{self as pass, Heads, Lin, Modulation, ParamIndex, two_mut as two};

use crate::model::MotionBatch;
use crate::{Result, Tmr, TmrError};

/// The layer norms' variance floor: the candle model's.
const LN_EPS: f32 = crate::model::LN_EPS as f32;
/// The logit a filtered pair gets: the candle loss's.
const FILTERED_LOGIT: f32 = crate::loss::FILTERED_LOGIT as f32;

/// A layer norm's weight and bias.
#[derive(Debug, Clone, Copy)]
struct Norm {
    w: usize,
    b: usize,
}

#[derive(Debug, Clone, Copy)]
struct Block {
    ln1: Norm,
    q: Lin,
    k: Lin,
    v: Lin,
    out: Lin,
    ln2: Norm,
    ff1: Lin,
    ff2: Lin,
}

#[derive(Debug, Clone)]
struct Layout {
    input: Lin,
    cls: usize,
    pos: usize,
    blocks: Vec<Block>,
    final_norm: Norm,
    motion_out: Lin,
    text1: Lin,
    text2: Lin,
}

/// One block's forward record.
#[derive(Debug, Default)]
struct BlockTape {
    /// Each norm's `[bias; weight]` (the shared affine's row), and the stacked `qkv` weight and
    /// bias as the parameters of [`fused_qkv`].
    ln1: Vec<f32>,
    ln2: Vec<f32>,
    qkv_params: [Vec<f32>; 2],
    xhat1: Vec<f32>,
    rstd1: Vec<f32>,
    a1: Vec<f32>,
    qkv: Vec<f32>,
    probs: Vec<f32>,
    o: Vec<f32>,
    xhat2: Vec<f32>,
    rstd2: Vec<f32>,
    a2: Vec<f32>,
    u: Vec<f32>,
    g: Vec<f32>,
}

/// The motion encoder's and the text head's forward record.
#[derive(Debug, Default)]
struct Tape {
    batch: usize,
    tokens: usize,
    x: Vec<f32>,
    valid: Vec<bool>,
    h: Vec<f32>,
    blocks: Vec<BlockTape>,
    lnf: Vec<f32>,
    cls: Vec<f32>,
    xhatf: Vec<f32>,
    rstdf: Vec<f32>,
    af: Vec<f32>,
    latent: Vec<f32>,
    text: Vec<f32>,
    t1: Vec<f32>,
    t1g: Vec<f32>,
    text_latent: Vec<f32>,
}

fn values(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_dtype(DType::F32)?.to_vec1()?)
}

/// A shared layer-norm affine over rows of `d`: `[bias; weight]` as one row.
fn affine(m: &[f32], d: usize) -> Modulation<'_> {
    Modulation {
        m,
        m_width: 2 * d,
        shift: 0,
        scale: 1,
        tokens: usize::MAX,
        d,
        plus_one: false,
        eps: LN_EPS,
    }
}

/// A block's `q`, `k` and `v` as one layer over their stacked parameters (`[w; b]`).
fn fused_qkv(d: usize) -> Lin {
    Lin {
        w: 0,
        b: 1,
        out: 3 * d,
        inp: d,
    }
}

/// Unit rows of `x` (`[rows, k]`) and each row's norm, `sqrt(|x|^2 + 1e-12)` as candle's.
fn unit_rows(x: &[f32], k: usize) -> (Vec<f32>, Vec<f32>) {
    let mut out = x.to_vec();
    let norms = out
        .chunks_exact_mut(k)
        .map(|r| {
            let n = (r.iter().map(|v| v * v).sum::<f32>() + 1e-12).sqrt();
            r.iter_mut().for_each(|v| *v /= n);
            n
        })
        .collect();
    (out, norms)
}

/// `dx = (dy - y (y . dy)) / n` per row, the backward pass of [`unit_rows`].
fn unit_rows_backward(y: &[f32], norms: &[f32], dy: &[f32], k: usize) -> Vec<f32> {
    let mut dx = vec![0f32; y.len()];
    for (((o, y), g), n) in dx
        .chunks_exact_mut(k)
        .zip(y.chunks_exact(k))
        .zip(dy.chunks_exact(k))
        .zip(norms)
    {
        let dot: f32 = y.iter().zip(g).map(|(a, b)| a * b).sum();
        for i in 0..k {
            o[i] = (g[i] - y[i] * dot) / n;
        }
    }
    dx
}

/// TMR-G1's variables, buffers, accumulated gradients and Adam moments on the CPU.
#[derive(Debug)]
pub(crate) struct CpuTmr {
    heads: usize,
    d: usize,
    params: Vec<Vec<f32>>,
    grads: Vec<Vec<f32>>,
    layout: Layout,
    tape: Tape,
    partial: Vec<Vec<faer::Mat<f32>>>,
    pub moments: FlatMoments,
    pub learning_rate: f64,
}

impl CpuTmr {
    /// The network with `tmr`'s weights and fresh moments.
    pub fn new(tmr: &Tmr, learning_rate: f64) -> Result<CpuTmr> {
        let vars = tmr.named_vars();
        let names: Vec<String> = vars.iter().map(|(n, _)| n.clone()).collect();
        let shapes: Vec<Vec<usize>> = vars.iter().map(|(_, v)| v.dims().to_vec()).collect();
        let params = vars
            .iter()
            .map(|(_, v)| values(v.as_tensor()))
            .collect::<Result<Vec<_>>>()?;
        let index = ParamIndex::new(&names, &shapes);
        let find = |name: &str| index.find(name).map_err(TmrError::Config);
        let lin = |name: &str| index.lin(name).map_err(TmrError::Config);
        let norm = |p: &str| -> Result<Norm> {
            Ok(Norm {
                w: find(&format!("{p}.weight"))?,
                b: find(&format!("{p}.bias"))?,
            })
        };
        let c = tmr.config();
        let blocks = (0..c.layers)
            .map(|l| {
                let n = |s: &str| format!("motion.block{l}.{s}");
                Ok(Block {
                    ln1: norm(&n("ln1"))?,
                    q: lin(&n("q"))?,
                    k: lin(&n("k"))?,
                    v: lin(&n("v"))?,
                    out: lin(&n("out"))?,
                    ln2: norm(&n("ln2"))?,
                    ff1: lin(&n("ff1"))?,
                    ff2: lin(&n("ff2"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let layout = Layout {
            input: lin("motion.input")?,
            cls: find("motion.cls")?,
            pos: find("motion.pos")?,
            blocks,
            final_norm: norm("motion.final_norm")?,
            motion_out: lin("motion.out")?,
            text1: lin("text.hidden")?,
            text2: lin("text.out")?,
        };
        let zeros = |p: &[Vec<f32>]| p.iter().map(|x| vec![0f32; x.len()]).collect::<Vec<_>>();
        Ok(CpuTmr {
            heads: c.heads,
            d: c.d_model,
            grads: zeros(&params),
            partial: names.iter().map(|_| Vec::new()).collect(),
            moments: FlatMoments::new(names, shapes),
            params,
            layout,
            tape: Tape::default(),
            learning_rate,
        })
    }

    /// Motion latents `[B, latent]` of a padded batch, recorded for the backward pass.
    fn motion_forward(&mut self, batch: &MotionBatch) -> Result<()> {
        let (b, t, width) = batch.tokens.dims3()?;
        let (d, l, p) = (self.d, &self.layout, &self.params);
        let tape = &mut self.tape;
        let n = t + 1;
        let rows = b * n;
        (tape.batch, tape.tokens) = (b, n);
        tape.x = values(&batch.tokens)?;
        debug_assert_eq!(width, l.input.inp);
        tape.valid = values(&batch.keep)?.iter().map(|k| *k > 0.0).collect();
        let mut emb = vec![0f32; b * t * d];
        l.input.forward(p, &tape.x, &mut emb);
        tape.h.clear();
        tape.h.resize(rows * d, 0.0);
        let (cls, pos) = (&p[l.cls], &p[l.pos]);
        for (r, h) in tape.h.chunks_exact_mut(d).enumerate() {
            let (c, k) = (r / n, r % n);
            let src = if k == 0 {
                &cls[..]
            } else {
                &emb[(c * t + k - 1) * d..][..d]
            };
            let pos = &pos[k * d..][..d];
            h.iter_mut()
                .zip(src.iter().zip(pos))
                .for_each(|(h, (s, q))| *h = s + q);
        }
        let heads = Heads {
            batch: b,
            tokens: n,
            heads: self.heads,
            d,
        };
        tape.blocks.resize_with(l.blocks.len(), BlockTape::default);
        for (bl, bt) in l.blocks.iter().zip(tape.blocks.iter_mut()) {
            let ff = bl.ff1.out;
            bt.ln1 = [&p[bl.ln1.b][..], &p[bl.ln1.w][..]].concat();
            bt.ln2 = [&p[bl.ln2.b][..], &p[bl.ln2.w][..]].concat();
            bt.qkv_params = [
                [&p[bl.q.w][..], &p[bl.k.w][..], &p[bl.v.w][..]].concat(),
                [&p[bl.q.b][..], &p[bl.k.b][..], &p[bl.v.b][..]].concat(),
            ];
            let fit = |v: &mut Vec<f32>, len: usize| {
                v.clear();
                v.resize(len, 0.0);
            };
            fit(&mut bt.xhat1, rows * d);
            fit(&mut bt.rstd1, rows);
            fit(&mut bt.a1, rows * d);
            pass::layer_norm(
                &tape.h,
                &mut bt.xhat1,
                &mut bt.rstd1,
                &mut bt.a1,
                affine(&bt.ln1, d),
            );
            fit(&mut bt.qkv, rows * 3 * d);
            fused_qkv(d).forward(&bt.qkv_params, &bt.a1, &mut bt.qkv);
            fit(&mut bt.probs, b * self.heads * n * n);
            fit(&mut bt.o, rows * d);
            pass::attention(heads, &bt.qkv, &tape.valid, &mut bt.probs, &mut bt.o);
            let mut att = vec![0f32; rows * d];
            bl.out.forward(p, &bt.o, &mut att);
            tape.h.iter_mut().zip(&att).for_each(|(h, a)| *h += a);
            fit(&mut bt.xhat2, rows * d);
            fit(&mut bt.rstd2, rows);
            fit(&mut bt.a2, rows * d);
            pass::layer_norm(
                &tape.h,
                &mut bt.xhat2,
                &mut bt.rstd2,
                &mut bt.a2,
                affine(&bt.ln2, d),
            );
            fit(&mut bt.u, rows * ff);
            bl.ff1.forward(p, &bt.a2, &mut bt.u);
            fit(&mut bt.g, rows * ff);
            pass::activate::<pass::TanhGelu>(&bt.u, &mut bt.g, ff);
            bl.ff2.forward(p, &bt.g, &mut att);
            tape.h.iter_mut().zip(&att).for_each(|(h, a)| *h += a);
        }
        tape.cls = tape
            .h
            .chunks_exact(d)
            .step_by(n)
            .flatten()
            .copied()
            .collect();
        tape.lnf = [&p[l.final_norm.b][..], &p[l.final_norm.w][..]].concat();
        tape.xhatf = vec![0f32; b * d];
        tape.rstdf = vec![0f32; b];
        tape.af = vec![0f32; b * d];
        pass::layer_norm(
            &tape.cls,
            &mut tape.xhatf,
            &mut tape.rstdf,
            &mut tape.af,
            affine(&tape.lnf, d),
        );
        tape.latent = vec![0f32; b * l.motion_out.out];
        l.motion_out.forward(p, &tape.af, &mut tape.latent);
        Ok(())
    }

    fn text_forward(&mut self, texts: &Tensor) -> Result<()> {
        let (l, p, tape) = (&self.layout, &self.params, &mut self.tape);
        tape.text = values(texts)?;
        let b = tape.text.len() / l.text1.inp;
        tape.t1 = vec![0f32; b * l.text1.out];
        l.text1.forward(p, &tape.text, &mut tape.t1);
        tape.t1g = vec![0f32; tape.t1.len()];
        pass::activate::<pass::TanhGelu>(&tape.t1, &mut tape.t1g, l.text1.out);
        tape.text_latent = vec![0f32; b * l.text2.out];
        l.text2.forward(p, &tape.t1g, &mut tape.text_latent);
        Ok(())
    }

    /// The latents of a batch as the candle model encodes it: motion `[B, latent]`, text `[B, latent]`.
    #[cfg(test)]
    pub fn encode(&mut self, batch: &MotionBatch, texts: &Tensor) -> Result<(Vec<f32>, Vec<f32>)> {
        self.motion_forward(batch)?;
        self.text_forward(texts)?;
        Ok((self.tape.latent.clone(), self.tape.text_latent.clone()))
    }

    /// The symmetric InfoNCE loss of the batch and its gradients (replacing [`CpuTmr::grads`'s]).
    pub fn loss_and_grads(
        &mut self,
        batch: &MotionBatch,
        texts: &Tensor,
        keep: &[Vec<bool>],
        temperature: f64,
    ) -> Result<f32> {
        self.motion_forward(batch)?;
        self.text_forward(texts)?;
        let b = keep.len();
        let k = self.layout.motion_out.out;
        let (mu, mn) = unit_rows(&self.tape.latent, k);
        let (tu, tn) = unit_rows(&self.tape.text_latent, k);
        let inv_tau = (1.0 / temperature) as f32;
        let mut f = vec![0f32; b * b];
        for i in 0..b {
            for j in 0..b {
                let s: f32 = mu[i * k..(i + 1) * k]
                    .iter()
                    .zip(&tu[j * k..(j + 1) * k])
                    .map(|(a, c)| a * c)
                    .sum();
                f[i * b + j] = if keep[i][j] {
                    s * inv_tau
                } else {
                    FILTERED_LOGIT
                };
            }
        }
        // Row and column softmaxes (max-shifted) and the two cross-entropies.
        let mut d_f = vec![0f32; b * b];
        let (mut m2t, mut t2m) = (0f64, 0f64);
        let scale = 0.5 / b as f32;
        for i in 0..b {
            let row: Vec<f32> = (0..b).map(|j| f[i * b + j]).collect();
            let col: Vec<f32> = (0..b).map(|j| f[j * b + i]).collect();
            for (vals, is_row) in [(row, true), (col, false)] {
                let max = vals.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let e: Vec<f32> = vals.iter().map(|v| (v - max).exp()).collect();
                let sum: f32 = e.iter().sum();
                let lse = f64::from(max) + f64::from(sum).ln();
                let ce = lse - f64::from(vals[i]);
                if is_row {
                    m2t += ce;
                } else {
                    t2m += ce;
                }
                for (j, ej) in e.iter().enumerate() {
                    let g = scale * (ej / sum - f32::from(u8::from(i == j)));
                    let at = if is_row { i * b + j } else { j * b + i };
                    d_f[at] += g;
                }
            }
        }
        let loss = (0.5 * (m2t + t2m) / b as f64) as f32;
        // dS = dF keep / tau; dm = dS t, dt = dS^T m.
        let mut dmu = vec![0f32; b * k];
        let mut dtu = vec![0f32; b * k];
        for i in 0..b {
            for j in 0..b {
                if !keep[i][j] {
                    continue;
                }
                let g = d_f[i * b + j] * inv_tau;
                for c in 0..k {
                    dmu[i * k + c] += g * tu[j * k + c];
                    dtu[j * k + c] += g * mu[i * k + c];
                }
            }
        }
        let d_latent = unit_rows_backward(&mu, &mn, &dmu, k);
        let d_text = unit_rows_backward(&tu, &tn, &dtu, k);
        self.text_backward(&d_text);
        self.motion_backward(&d_latent);
        Ok(loss)
    }

    fn text_backward(&mut self, d_latent: &[f32]) {
        let (l, p, tape) = (&self.layout, &self.params, &self.tape);
        let g = &mut self.grads;
        let mut dg = vec![0f32; tape.t1.len()];
        let (w, b) = two(g, l.text2.w, l.text2.b);
        l.text2.backward(
            p,
            &tape.t1g,
            d_latent,
            w,
            b,
            Some(&mut dg),
            &mut self.partial[l.text2.w],
        );
        pass::activate_backward::<pass::TanhGelu>(&tape.t1, &mut dg, l.text1.out);
        let (w, b) = two(g, l.text1.w, l.text1.b);
        l.text1
            .backward(p, &tape.text, &dg, w, b, None, &mut self.partial[l.text1.w]);
    }

    fn motion_backward(&mut self, d_latent: &[f32]) {
        let (l, p, tape) = (&self.layout, &self.params, &self.tape);
        let g = &mut self.grads;
        let partial = &mut self.partial;
        let (d, b, n) = (self.d, tape.batch, tape.tokens);
        let rows = b * n;
        let mut daf = vec![0f32; b * d];
        let (w, bias) = two(g, l.motion_out.w, l.motion_out.b);
        l.motion_out.backward(
            p,
            &tape.af,
            d_latent,
            w,
            bias,
            Some(&mut daf),
            &mut partial[l.motion_out.w],
        );
        let mut dcls = vec![0f32; b * d];
        pass::layer_norm_backward(
            &daf,
            &tape.xhatf,
            &tape.rstdf,
            &mut dcls,
            affine(&tape.lnf, d),
        );
        norm_grads(g, l.final_norm, &daf, &tape.xhatf, d);
        let mut dh = vec![0f32; rows * d];
        for (c, row) in dcls.chunks_exact(d).enumerate() {
            dh[c * n * d..][..d].copy_from_slice(row);
        }
        let heads = Heads {
            batch: b,
            tokens: n,
            heads: self.heads,
            d,
        };
        let mut da = vec![0f32; rows * d];
        for (bl, bt) in l.blocks.iter().zip(&tape.blocks).rev() {
            let ff = bl.ff1.out;
            // h' = h_mid + ff2(gelu(ff1(LN2(h_mid)))).
            let mut dgelu = vec![0f32; rows * ff];
            let (w, bias) = two(g, bl.ff2.w, bl.ff2.b);
            bl.ff2.backward(
                p,
                &bt.g,
                &dh,
                w,
                bias,
                Some(&mut dgelu),
                &mut partial[bl.ff2.w],
            );
            pass::activate_backward::<pass::TanhGelu>(&bt.u, &mut dgelu, ff);
            let (w, bias) = two(g, bl.ff1.w, bl.ff1.b);
            bl.ff1.backward(
                p,
                &bt.a2,
                &dgelu,
                w,
                bias,
                Some(&mut da),
                &mut partial[bl.ff1.w],
            );
            pass::layer_norm_backward(&da, &bt.xhat2, &bt.rstd2, &mut dh, affine(&bt.ln2, d));
            norm_grads(g, bl.ln2, &da, &bt.xhat2, d);
            // h_mid = h + out(attention(qkv(LN1(h)))).
            let mut d_o = vec![0f32; rows * d];
            let (w, bias) = two(g, bl.out.w, bl.out.b);
            bl.out.backward(
                p,
                &bt.o,
                &dh,
                w,
                bias,
                Some(&mut d_o),
                &mut partial[bl.out.w],
            );
            let mut dqkv = vec![0f32; rows * 3 * d];
            let mut scratch = vec![0f32; bt.probs.len()];
            pass::attention_backward(heads, &bt.qkv, &bt.probs, &d_o, &mut dqkv, &mut scratch);
            let (mut dw, mut db) = (vec![0f32; 3 * d * d], vec![0f32; 3 * d]);
            fused_qkv(d).backward(
                &bt.qkv_params,
                &bt.a1,
                &dqkv,
                &mut dw,
                &mut db,
                Some(&mut da),
                &mut partial[bl.q.w],
            );
            for (k, lin) in [bl.q, bl.k, bl.v].iter().enumerate() {
                g[lin.w].copy_from_slice(&dw[k * d * d..(k + 1) * d * d]);
                g[lin.b].copy_from_slice(&db[k * d..(k + 1) * d]);
            }
            pass::layer_norm_backward(&da, &bt.xhat1, &bt.rstd1, &mut dh, affine(&bt.ln1, d));
            norm_grads(g, bl.ln1, &da, &bt.xhat1, d);
        }
        // h = [cls; input(x)] + pos.
        let t = n - 1;
        let (gc, gp) = two(g, l.cls, l.pos);
        gc.fill(0.0);
        gp.fill(0.0);
        let mut demb = vec![0f32; b * t * d];
        for (r, row) in dh.chunks_exact(d).enumerate() {
            let (c, k) = (r / n, r % n);
            gp[k * d..][..d]
                .iter_mut()
                .zip(row)
                .for_each(|(o, x)| *o += x);
            if k == 0 {
                gc.iter_mut().zip(row).for_each(|(o, x)| *o += x);
            } else {
                demb[(c * t + k - 1) * d..][..d].copy_from_slice(row);
            }
        }
        let (w, bias) = two(g, l.input.w, l.input.b);
        l.input
            .backward(p, &tape.x, &demb, w, bias, None, &mut partial[l.input.w]);
    }

    /// One Adam step on the gradients of the last [`CpuTmr::loss_and_grads`]; writes the new
    /// weights into `tmr`.
    pub fn apply(&mut self, tmr: &Tmr) -> Result<()> {
        self.moments
            .step(self.learning_rate, &mut self.params, &self.grads, |_| false);
        for ((name, var), (p, shape)) in tmr
            .named_vars()
            .iter()
            .zip(self.params.iter().zip(self.moments.shapes()))
        {
            debug_assert_eq!(var.dims(), &shape[..], "`{name}`");
            var.set(&Tensor::from_slice(p, &shape[..], var.device())?)?;
        }
        Ok(())
    }

    /// The gradients of the last [`CpuTmr::loss_and_grads`], in the variables' order.
    #[cfg(test)]
    pub fn grads(&self) -> &[Vec<f32>] {
        &self.grads
    }
}

/// A shared layer norm's weight and bias gradients (replacing them) from its upstream `da` (the
/// gradient does not read the affine's values, only its shape).
fn norm_grads(g: &mut [Vec<f32>], norm: Norm, da: &[f32], xhat: &[f32], d: usize) {
    let mut dm = vec![0f32; 2 * d];
    pass::modulation_grads(da, xhat, &mut dm, affine(&[], d));
    g[norm.b].copy_from_slice(&dm[..d]);
    g[norm.w].copy_from_slice(&dm[d..]);
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};
    use gentrack_device::Backend;
    use gentrack_motion::rep38::{FRAME_DIM, Motion38};
    use gentrack_rng::Noise;

    use super::CpuTmr;
    use crate::loss::{info_nce, keep_mask, keep_tensor};
    use crate::{FrameStats, MOTION_FPS, TEXT_DIM, Tmr, TmrConfig, TmrTrainer};

    fn config() -> TmrConfig {
        TmrConfig {
            d_model: 32,
            layers: 2,
            heads: 4,
            ff_dim: 48,
            max_frames: 40,
            text_hidden: 40,
            latent_dim: 16,
            learning_rate: 1e-3,
            ..TmrConfig::default()
        }
    }

    fn stats() -> FrameStats {
        FrameStats {
            mean: vec![0.1; FRAME_DIM],
            std: vec![0.9; FRAME_DIM],
        }
    }

    /// Motions of 9, 30, 17 and 50 frames (the last cut to its window, the first padding inside
    /// its last token) and texts, two of whose captions are near-duplicates (filtered).
    fn batch(seed: u64) -> (Vec<Motion38>, Vec<Vec<f32>>) {
        let mut noise = Noise::new(seed);
        let motions = [9usize, 30, 17, 50]
            .iter()
            .map(|&n| Motion38 {
                fps: MOTION_FPS,
                data: (0..n)
                    .map(|_| std::array::from_fn(|_| noise.normal()))
                    .collect(),
            })
            .collect();
        let mut texts: Vec<Vec<f32>> = (0..4)
            .map(|_| (0..TEXT_DIM).map(|_| noise.normal() as f32).collect())
            .collect();
        texts[3] = texts[1].iter().map(|x| x * 1.01 + 0.001).collect();
        (motions, texts)
    }

    /// A model whose every variable is random (no layer norm at its identity).
    fn random_tmr(seed: u64) -> Tmr {
        let tmr = Tmr::new(config(), stats(), seed, &Device::Cpu).unwrap();
        let mut noise = Noise::new(seed + 1);
        for (_, var) in tmr.named_vars() {
            let v: Vec<f32> = (0..var.elem_count())
                .map(|_| (0.2 * noise.normal()) as f32)
                .collect();
            var.set(&Tensor::from_vec(v, var.dims(), var.device()).unwrap())
                .unwrap();
        }
        tmr
    }

    fn assert_close(name: &str, cpu: &[f32], candle: &[f32], tol: f32) {
        assert_eq!(cpu.len(), candle.len(), "{name}");
        let scale = candle.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-6);
        let worst = cpu
            .iter()
            .zip(candle)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(
            worst <= tol * scale,
            "{name}: worst {worst} against {scale}"
        );
    }

    fn flat(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    #[test]
    fn latents_loss_and_every_gradient_are_the_candle_models() {
        let tmr = random_tmr(3);
        let (motions, texts) = batch(4);
        let refs: Vec<&Motion38> = motions.iter().collect();
        let text_refs: Vec<&[f32]> = texts.iter().map(Vec::as_slice).collect();
        let mb = tmr.motion_batch(&refs, &[0, 0, 0, 5], 0).unwrap();
        let tb = tmr.text_batch(&text_refs, 0).unwrap();
        let keep = keep_mask(&text_refs, tmr.config().text_filter_threshold);
        assert!(!keep[1][3], "the near-duplicate captions are filtered");
        let m = tmr.motion_forward(&mb).unwrap();
        let t = tmr.text_forward(&tb).unwrap();
        let loss = info_nce(&m, &t, &keep_tensor(&keep, &Device::Cpu).unwrap(), 0.1).unwrap();
        let grads = loss.backward().unwrap();

        let mut cpu = CpuTmr::new(&tmr, 1e-3).unwrap();
        let (cm, ct) = cpu.encode(&mb, &tb).unwrap();
        assert_close("motion latents", &cm, &flat(&m), 1e-4);
        assert_close("text latents", &ct, &flat(&t), 1e-4);
        let got = cpu.loss_and_grads(&mb, &tb, &keep, 0.1).unwrap();
        let want = loss.to_scalar::<f32>().unwrap();
        assert!(
            (got - want).abs() < 1e-4 * want.abs(),
            "loss {got} against {want}"
        );
        for ((name, var), g) in tmr.named_vars().iter().zip(cpu.grads()) {
            let want = flat(grads.get(var.as_tensor()).unwrap());
            if name.ends_with(".k.bias") {
                // The softmax cancels a shift shared by every key: both paths' gradient is 0
                // but for rounding.
                assert!(g.iter().chain(&want).all(|x| x.abs() < 1e-6), "{name}");
                continue;
            }
            assert_close(name, g, &want, 2e-4);
        }
    }

    fn trainer(backend: Backend) -> TmrTrainer {
        TmrTrainer::from_model(random_tmr(9), 7, backend).unwrap()
    }

    fn weights(t: &TmrTrainer) -> Vec<(String, Vec<f32>)> {
        t.model()
            .named_vars()
            .iter()
            .map(|(n, v)| (n.clone(), flat(v.as_tensor())))
            .collect()
    }

    fn assert_same_weights(a: &TmrTrainer, b: &TmrTrainer) {
        for ((name, x), (_, y)) in weights(a).iter().zip(weights(b)) {
            // The keys' bias shifts every score of a query alike (the softmax cancels it): its
            // true gradient is 0 and Adam turns rounding noise into steps of either sign.
            if name.ends_with(".k.bias") {
                continue;
            }
            let worst = x
                .iter()
                .zip(&y)
                .map(|(p, q)| (p - q).abs())
                .fold(0f32, f32::max);
            assert!(worst < 2e-4, "`{name}` differs by {worst}");
        }
    }

    #[test]
    fn cpu_training_steps_and_resumes_are_the_candle_trainers() {
        let (motions, texts) = batch(5);
        let text_refs: Vec<&[f32]> = texts.iter().map(Vec::as_slice).collect();
        let (mut cpu, mut candle) = (trainer(Backend::Cpu), trainer(Backend::Candle));
        assert_eq!(cpu.backend(), Backend::Cpu);
        let before = weights(&cpu);
        for step in 0..3 {
            let (a, b) = (
                cpu.train_step(&motions, &text_refs).unwrap(),
                candle.train_step(&motions, &text_refs).unwrap(),
            );
            assert!(
                (a - b).abs() < 1e-4 * b.abs(),
                "step {step}: {a} against {b}"
            );
        }
        assert_ne!(weights(&cpu), before);
        assert_same_weights(&cpu, &candle);
        // Saved on the CPU path, resumed on candle's, and back.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tmr.safetensors");
        cpu.save(&path, "test").unwrap();
        let mut resumed = TmrTrainer::resume_with(&path, &Device::Cpu, Backend::Candle).unwrap();
        assert_eq!((resumed.steps(), resumed.seed()), (3, 7));
        resumed.train_step(&motions, &text_refs).unwrap();
        candle.train_step(&motions, &text_refs).unwrap();
        assert_same_weights(&resumed, &candle);
        resumed.save(&path, "test").unwrap();
        let mut again = TmrTrainer::resume_with(&path, &Device::Cpu, Backend::Cpu).unwrap();
        again.train_step(&motions, &text_refs).unwrap();
        candle.train_step(&motions, &text_refs).unwrap();
        assert_eq!(again.steps(), 5);
        assert_same_weights(&again, &candle);
    }
}
