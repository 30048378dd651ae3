//! The passes of a transformer on the CPU, each with its backward pass, over row-major
//! `[rows, width]` buffers (a row is a token, or a clip for a per-clip condition): linear layers
//! on faer's GEMM ([`gentrack_mlp`]'s row-split products, AVX-512 where the CPU has it), layer norm
//! with its affine (per clip, adaLN's `xhat (1 + scale) + shift`, or shared, `xhat w + b`),
//! masked multi-head attention, the sigmoid and tanh GELUs and SiLU, and the gated residual.
//! The generator's flow transformer (`gentrack-flow`) and the evaluator's motion encoder
//! (`gentrack-tmr`) are built from them.
//!
//! Every pass that a batch's size makes worth it splits its rows over the rayon threads; each
//! row is computed alone, so the split changes no number. Loops run at the CPU's widest vector
//! width through [`gentrack_mlp::widest`], their exponentials as plain arithmetic
//! ([`gentrack_mlp::exp_neg`]).

use faer::{Accum, MatMut, MatRef, Par};
use gentrack_mlp::{Wide, exp_neg, product_rows, spans, threads_for, weight_gradient, widest};

/// The GELU's sigmoid slope: `gelu(u) = u sigmoid(1.702 u)`.
const GELU_K: f32 = 1.702;

/// `1 / (1 + exp(-x))` from an exponential of a non-positive argument only (both signs as
/// plain arithmetic, so a loop over it vectorises).
#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    let e = exp_neg(-x.abs());
    let r = 1.0 / (1.0 + e);
    if x >= 0.0 { r } else { e * r }
}

/// Runs `f(first_row, rows)` on consecutive row blocks of `buf` (`width` numbers a row), one
/// block per rayon thread the work is worth.
pub fn on_rows(buf: &mut [f32], width: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
    let rows = buf.len() / width.max(1);
    let parts = spans(rows, threads_for(buf.len(), 32 * 1024));
    if parts.len() <= 1 {
        f(0, buf);
        return;
    }
    let f = &f;
    rayon::scope(|s| {
        let mut rest = buf;
        for &(start, end) in &parts {
            let (head, tail) = rest.split_at_mut((end - start) * width);
            rest = tail;
            s.spawn(move |_| f(start, head));
        }
    });
}

/// A linear layer's place in the parameter list and its sizes: `y = x w^T + b`, `w` row-major
/// `(out, inp)` as candle stores it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lin {
    pub w: usize,
    pub b: usize,
    pub out: usize,
    pub inp: usize,
}

impl Lin {
    /// `y [rows, out] = x [rows, inp] w^T + b`.
    pub fn forward(self, params: &[Vec<f32>], x: &[f32], y: &mut [f32]) {
        let rows = x.len() / self.inp;
        debug_assert_eq!(y.len(), rows * self.out);
        // candle's row-major `(out, inp)` weight is the column-major `(inp, out)` transpose.
        let wt = MatRef::from_column_major_slice(&params[self.w], self.inp, self.out);
        product_rows(
            MatMut::from_row_major_slice_mut(y, rows, self.out),
            MatRef::from_row_major_slice(x, rows, self.inp),
            wt,
        );
        let bias = &params[self.b];
        on_rows(y, self.out, |_, block| {
            widest(AddBias { rows: block, bias })
        });
    }

    /// The weight and bias gradients (replacing `dw`, `db`) of `dy` at input `x`, and, if asked,
    /// the input gradient `dx = dy w` (replacing it).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        self,
        params: &[Vec<f32>],
        x: &[f32],
        dy: &[f32],
        dw: &mut [f32],
        db: &mut [f32],
        dx: Option<&mut [f32]>,
        partial: &mut Vec<faer::Mat<f32>>,
    ) {
        let rows = x.len() / self.inp;
        // dw^T (column-major (inp, out), candle's row-major dw) = x^T dy.
        weight_gradient(
            MatMut::from_column_major_slice_mut(dw, self.inp, self.out),
            MatRef::from_row_major_slice(x, rows, self.inp),
            MatRef::from_row_major_slice(dy, rows, self.out),
            partial,
        );
        widest(ColumnSums {
            rows: dy,
            width: self.out,
            out: db,
        });
        if let Some(dx) = dx {
            product_rows(
                MatMut::from_row_major_slice_mut(dx, rows, self.inp),
                MatRef::from_row_major_slice(dy, rows, self.out),
                MatRef::from_row_major_slice(&params[self.w], self.out, self.inp),
            );
        }
    }
}

struct AddBias<'a> {
    rows: &'a mut [f32],
    bias: &'a [f32],
}

impl Wide for AddBias<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        for row in self.rows.chunks_exact_mut(self.bias.len()) {
            row.iter_mut().zip(self.bias).for_each(|(y, b)| *y += b);
        }
    }
}

/// `out[j] = sum_r rows[r, j]`, the rows added in order.
struct ColumnSums<'a> {
    rows: &'a [f32],
    width: usize,
    out: &'a mut [f32],
}

impl Wide for ColumnSums<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.out.fill(0.0);
        for row in self.rows.chunks_exact(self.width) {
            self.out.iter_mut().zip(row).for_each(|(o, x)| *o += x);
        }
    }
}

/// An element-wise activation and its derivative, as plain arithmetic (so that a loop over it
/// vectorises inside [`widest`]).
pub trait Activation: Sync {
    fn value(x: f32) -> f32;
    fn derivative(x: f32) -> f32;
}

/// `silu(x) = x sigmoid(x)`.
#[derive(Debug)]
pub struct Silu;

impl Activation for Silu {
    #[inline(always)]
    fn value(x: f32) -> f32 {
        x * sigmoid(x)
    }
    #[inline(always)]
    fn derivative(x: f32) -> f32 {
        let s = sigmoid(x);
        s * (1.0 + x * (1.0 - s))
    }
}

/// GELU in its sigmoid form, `u sigmoid(1.702 u)`.
#[derive(Debug)]
pub struct SigmoidGelu;

impl Activation for SigmoidGelu {
    #[inline(always)]
    fn value(u: f32) -> f32 {
        u * sigmoid(GELU_K * u)
    }
    #[inline(always)]
    fn derivative(u: f32) -> f32 {
        let s = sigmoid(GELU_K * u);
        s + GELU_K * u * s * (1.0 - s)
    }
}

/// `tanh(z)` from an exponential of a non-positive argument only.
#[inline(always)]
fn tanh(z: f32) -> f32 {
    let e = exp_neg(-2.0 * z.abs());
    let t = (1.0 - e) / (1.0 + e);
    if z >= 0.0 { t } else { -t }
}

/// `sqrt(2 / pi)`, the tanh GELU's slope.
const TANH_K: f32 = 0.797_884_6;
const TANH_C: f32 = 0.044_715;

/// GELU in its tanh form (candle's `gelu`), `u (1 + tanh(sqrt(2 / pi) (u + 0.044715 u^3))) / 2`.
#[derive(Debug)]
pub struct TanhGelu;

impl Activation for TanhGelu {
    #[inline(always)]
    fn value(u: f32) -> f32 {
        0.5 * u * (1.0 + tanh(TANH_K * (u + TANH_C * u * u * u)))
    }
    #[inline(always)]
    fn derivative(u: f32) -> f32 {
        let t = tanh(TANH_K * (u + TANH_C * u * u * u));
        let dt = (1.0 - t * t) * TANH_K * (1.0 + 3.0 * TANH_C * u * u);
        0.5 * (1.0 + t) + 0.5 * u * dt
    }
}

struct Map<'a, A> {
    x: &'a [f32],
    y: &'a mut [f32],
    /// `y *= f'(x)` (the backward pass) rather than `y = f(x)`.
    derivative: bool,
    _activation: std::marker::PhantomData<A>,
}

impl<A: Activation> Wide for Map<'_, A> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        if self.derivative {
            self.y
                .iter_mut()
                .zip(self.x)
                .for_each(|(g, &x)| *g *= A::derivative(x));
        } else {
            self.y
                .iter_mut()
                .zip(self.x)
                .for_each(|(y, &x)| *y = A::value(x));
        }
    }
}

fn map<A: Activation>(x: &[f32], y: &mut [f32], width: usize, derivative: bool) {
    on_rows(y, width, |row, block| {
        let x = &x[row * width..][..block.len()];
        widest(Map::<A> {
            x,
            y: block,
            derivative,
            _activation: std::marker::PhantomData,
        })
    });
}

/// `y = f(x)` element-wise over rows of `width`, split over the threads.
pub fn activate<A: Activation>(x: &[f32], y: &mut [f32], width: usize) {
    map::<A>(x, y, width, false);
}

/// `dx = dy f'(x)` in place on `dy`, the backward pass of [`activate`].
pub fn activate_backward<A: Activation>(x: &[f32], dy: &mut [f32], width: usize) {
    map::<A>(x, dy, width, true);
}

/// The affine after a layer norm: `a = xhat (1 + scale) + shift` with each clip's own `scale`
/// and `shift` (adaLN), or `a = xhat scale + shift` shared by every row (`plus_one` false and
/// `tokens` at least the rows: a plain layer norm's weight and bias).
#[derive(Debug, Clone, Copy)]
pub struct Modulation<'a> {
    /// `[clips, k d]`: each clip's affine parameters (one row when shared).
    pub m: &'a [f32],
    /// Width of a row of `m`.
    pub m_width: usize,
    /// Which `d`-wide chunk of a row of `m` is the shift, which the scale.
    pub shift: usize,
    pub scale: usize,
    /// Rows a clip (`usize::MAX`: one affine for every row).
    pub tokens: usize,
    pub d: usize,
    /// adaLN's `1 + scale` (true) or a layer norm's own `scale` (false).
    pub plus_one: bool,
    /// Variance floor: `rstd = 1 / sqrt(var + eps)`.
    pub eps: f32,
}

impl Modulation<'_> {
    /// Clip `row` belongs to.
    fn clip(&self, row: usize) -> usize {
        row / self.tokens
    }

    fn of(&self, row: usize) -> (&[f32], &[f32]) {
        let at = self.clip(row) * self.m_width;
        (
            &self.m[at + self.shift * self.d..][..self.d],
            &self.m[at + self.scale * self.d..][..self.d],
        )
    }

    /// The factor on `xhat`: `1 + scale` or `scale`.
    #[inline(always)]
    fn factor(&self, scale: f32) -> f32 {
        if self.plus_one { 1.0 + scale } else { scale }
    }
}

struct LayerNorm<'a> {
    h: &'a [f32],
    xhat: &'a mut [f32],
    rstd: &'a mut [f32],
    a: &'a mut [f32],
    first_row: usize,
    modulation: Modulation<'a>,
}

impl Wide for LayerNorm<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let d = self.modulation.d;
        let inv_d = 1.0 / d as f32;
        for (i, ((h, xhat), a)) in self
            .h
            .chunks_exact(d)
            .zip(self.xhat.chunks_exact_mut(d))
            .zip(self.a.chunks_exact_mut(d))
            .enumerate()
        {
            let mean = h.iter().sum::<f32>() * inv_d;
            xhat.iter_mut().zip(h).for_each(|(x, &h)| *x = h - mean);
            let var = xhat.iter().map(|x| x * x).sum::<f32>() * inv_d + self.modulation.eps;
            let r = 1.0 / var.sqrt();
            self.rstd[i] = r;
            let (shift, scale) = self.modulation.of(self.first_row + i);
            for (((a, x), sh), sc) in a.iter_mut().zip(xhat.iter_mut()).zip(shift).zip(scale) {
                *x *= r;
                *a = *x * self.modulation.factor(*sc) + sh;
            }
        }
    }
}

/// The parameter-free layer norm of every row of `h` (`xhat`, and `rstd = 1 / sqrt(var + eps)`
/// per row) and its modulation `a = xhat (1 + scale) + shift` with the row's clip's adaLN.
pub fn layer_norm(
    h: &[f32],
    xhat: &mut [f32],
    rstd: &mut [f32],
    a: &mut [f32],
    modulation: Modulation,
) {
    let d = modulation.d;
    let rows = h.len() / d;
    let parts = spans(rows, threads_for(h.len(), 32 * 1024));
    let run = |(start, end): (usize, usize), xhat: &mut [f32], rstd: &mut [f32], a: &mut [f32]| {
        widest(LayerNorm {
            h: &h[start * d..end * d],
            xhat,
            rstd,
            a,
            first_row: start,
            modulation,
        })
    };
    let (mut xhat, mut rstd, mut a) = (xhat, rstd, a);
    rayon::scope(|s| {
        for (k, &span) in parts.iter().enumerate() {
            let n = span.1 - span.0;
            let (x0, x1) = std::mem::take(&mut xhat).split_at_mut(n * d);
            let (r0, r1) = std::mem::take(&mut rstd).split_at_mut(n);
            let (a0, a1) = std::mem::take(&mut a).split_at_mut(n * d);
            (xhat, rstd, a) = (x1, r1, a1);
            if k + 1 == parts.len() {
                run(span, x0, r0, a0);
            } else {
                s.spawn(move |_| run(span, x0, r0, a0));
            }
        }
    });
}

struct LayerNormBackward<'a> {
    da: &'a [f32],
    xhat: &'a [f32],
    rstd: &'a [f32],
    dh: &'a mut [f32],
    scratch: &'a mut [f32],
    first_row: usize,
    modulation: Modulation<'a>,
}

impl Wide for LayerNormBackward<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let d = self.modulation.d;
        let inv_d = 1.0 / d as f32;
        let dxhat = self.scratch;
        for (i, ((da, xhat), dh)) in self
            .da
            .chunks_exact(d)
            .zip(self.xhat.chunks_exact(d))
            .zip(self.dh.chunks_exact_mut(d))
            .enumerate()
        {
            let (_, scale) = self.modulation.of(self.first_row + i);
            dxhat
                .iter_mut()
                .zip(da)
                .zip(scale)
                .for_each(|((g, a), s)| *g = a * self.modulation.factor(*s));
            let mean_g = dxhat.iter().sum::<f32>() * inv_d;
            let mean_gx = dxhat.iter().zip(xhat).map(|(g, x)| g * x).sum::<f32>() * inv_d;
            let r = self.rstd[i];
            dh.iter_mut()
                .zip(dxhat.iter())
                .zip(xhat)
                .for_each(|((o, g), x)| *o += r * (g - mean_g - x * mean_gx));
        }
    }
}

/// Adds to `dh` the gradient through the layer norm and its modulation of an upstream `da`
/// (`dxhat = da (1 + scale)`, or `da scale`; `dh += rstd (dxhat - mean(dxhat) - xhat
/// mean(dxhat xhat))`).
/// The shift and scale gradients are [`modulation_grads`]'s.
pub fn layer_norm_backward(
    da: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    dh: &mut [f32],
    modulation: Modulation,
) {
    let d = modulation.d;
    on_rows(dh, d, |start, block| {
        let n = block.len() / d;
        let mut scratch = vec![0f32; d];
        widest(LayerNormBackward {
            da: &da[start * d..][..n * d],
            xhat: &xhat[start * d..][..n * d],
            rstd: &rstd[start..start + n],
            dh: block,
            scratch: &mut scratch,
            first_row: start,
            modulation,
        })
    });
}

/// Per clip, `dm[shift] += sum_rows da` and `dm[scale] += sum_rows da xhat` over its rows
/// (`dm` shaped as the modulation's `m`).
pub fn modulation_grads(da: &[f32], xhat: &[f32], dm: &mut [f32], modulation: Modulation) {
    let Modulation {
        m_width,
        shift,
        scale,
        d,
        ..
    } = modulation;
    for (row, (g, x)) in da.chunks_exact(d).zip(xhat.chunks_exact(d)).enumerate() {
        let at = modulation.clip(row) * m_width;
        let dm = &mut dm[at..at + m_width];
        let (lo, hi) = dm.split_at_mut(scale.max(shift) * d);
        let (dshift, dscale) = if shift < scale {
            (&mut lo[shift * d..][..d], &mut hi[..d])
        } else {
            (&mut hi[..d], &mut lo[scale * d..][..d])
        };
        dshift.iter_mut().zip(g).for_each(|(o, g)| *o += g);
        dscale
            .iter_mut()
            .zip(g)
            .zip(x)
            .for_each(|((o, g), x)| *o += g * x);
    }
}

/// `h += gate y` (the gated residual), the gate the clip's `m[.., gate]`.
pub fn gated_add(
    h: &mut [f32],
    y: &[f32],
    m: &[f32],
    m_width: usize,
    gate: usize,
    tokens: usize,
    d: usize,
) {
    on_rows(h, d, |start, block| {
        for (i, (h, y)) in block
            .chunks_exact_mut(d)
            .zip(y[start * d..].chunks_exact(d))
            .enumerate()
        {
            let g = &m[((start + i) / tokens) * m_width + gate * d..][..d];
            h.iter_mut()
                .zip(y)
                .zip(g)
                .for_each(|((h, y), g)| *h += g * y);
        }
    });
}

/// The gated residual's backward: `dy = dh gate` and `dm[gate] += sum_n dh y` per clip.
#[allow(clippy::too_many_arguments)]
pub fn gated_backward(
    dh: &[f32],
    y: &[f32],
    m: &[f32],
    dm: &mut [f32],
    dy: &mut [f32],
    m_width: usize,
    gate: usize,
    tokens: usize,
    d: usize,
) {
    for (b, dm) in dm.chunks_exact_mut(m_width).enumerate() {
        let g = &m[b * m_width + gate * d..][..d];
        let dg = &mut dm[gate * d..][..d];
        let span = b * tokens * d..(b + 1) * tokens * d;
        for ((dh, y), dy) in dh[span.clone()]
            .chunks_exact(d)
            .zip(y[span.clone()].chunks_exact(d))
            .zip(dy[span].chunks_exact_mut(d))
        {
            for k in 0..d {
                dy[k] = dh[k] * g[k];
                dg[k] += dh[k] * y[k];
            }
        }
    }
}

/// The attention's shapes: clips, tokens a clip, heads, width.
#[derive(Debug, Clone, Copy)]
pub struct Heads {
    pub batch: usize,
    pub tokens: usize,
    pub heads: usize,
    pub d: usize,
}

impl Heads {
    fn dh(&self) -> usize {
        self.d / self.heads
    }

    fn scale(&self) -> f32 {
        1.0 / (self.dh() as f32).sqrt()
    }
}

/// Copies head columns `offset..offset + out.len() / rows` of every row of `rows` (`width` a row)
/// into `out`, contiguous. The products run on contiguous heads because faer 0.24.4's kernels
/// were measured writing past a destination whose rows are strided (`[n, dh]` rows `3 d` apart).
fn gather(rows: &[f32], width: usize, offset: usize, out: &mut [f32]) {
    let dh = out.len() / (rows.len() / width);
    for (o, r) in out.chunks_exact_mut(dh).zip(rows.chunks_exact(width)) {
        o.copy_from_slice(&r[offset..offset + dh]);
    }
}

/// [`gather`]'s inverse: `head` into columns `offset..` of every row of `rows`.
fn scatter(head: &[f32], rows: &mut [f32], width: usize, offset: usize) {
    let dh = head.len() / (rows.len() / width);
    for (h, r) in head.chunks_exact(dh).zip(rows.chunks_exact_mut(width)) {
        r[offset..offset + dh].copy_from_slice(h);
    }
}

/// `out = alpha a b` for contiguous row-major operands, `a` `(m, k)` or its transpose.
#[allow(clippy::too_many_arguments)]
fn product(
    out: &mut [f32],
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b_t: bool,
    m: usize,
    k: usize,
    alpha: f32,
) {
    let n = out.len() / m;
    let a = if a_t {
        MatRef::from_row_major_slice(a, k, m).transpose()
    } else {
        MatRef::from_row_major_slice(a, m, k)
    };
    let b = if b_t {
        MatRef::from_row_major_slice(b, n, k).transpose()
    } else {
        MatRef::from_row_major_slice(b, k, n)
    };
    faer::linalg::matmul::matmul(
        MatMut::from_row_major_slice_mut(out, m, n),
        Accum::Replace,
        a,
        b,
        alpha,
        Par::Seq,
    );
}

/// Runs `f(clip, a_rows, b_rows)` for every clip on the rayon threads, `a` and `b` split into
/// the clips' consecutive chunks of `a_len` and `b_len` numbers.
fn per_clip(
    batch: usize,
    a: &mut [f32],
    a_len: usize,
    b: &mut [f32],
    b_len: usize,
    f: impl Fn(usize, &mut [f32], &mut [f32]) + Sync,
) {
    let parts = spans(batch, threads_for(batch, 1));
    let f = &f;
    rayon::scope(|s| {
        let (mut a, mut b) = (a, b);
        for &(start, end) in &parts {
            let n = end - start;
            let (a0, a1) = std::mem::take(&mut a).split_at_mut(n * a_len);
            let (b0, b1) = std::mem::take(&mut b).split_at_mut(n * b_len);
            (a, b) = (a1, b1);
            s.spawn(move |_| {
                for (k, (a, b)) in a0
                    .chunks_exact_mut(a_len)
                    .zip(b0.chunks_exact_mut(b_len))
                    .enumerate()
                {
                    f(start + k, a, b);
                }
            });
        }
    });
}

/// Masked multi-head attention: from `qkv [R, 3d]` (queries, keys, values side by side, head
/// `h` at columns `h dh..`), the probabilities `probs [B, H, N, N]` (0 on keys that are not
/// `valid`) and the mixed values `o [R, d]`.
pub fn attention(shape: Heads, qkv: &[f32], valid: &[bool], probs: &mut [f32], o: &mut [f32]) {
    let Heads {
        tokens: n,
        heads,
        d,
        ..
    } = shape;
    let dh = shape.dh();
    let scale = shape.scale();
    per_clip(
        shape.batch,
        probs,
        heads * n * n,
        o,
        n * d,
        |b, probs, o| {
            let rows = &qkv[b * n * 3 * d..][..n * 3 * d];
            let keys = &valid[b * n..][..n];
            let mut heads_buf = vec![0f32; 4 * n * dh];
            let (q, rest) = heads_buf.split_at_mut(n * dh);
            let (k, rest) = rest.split_at_mut(n * dh);
            let (v, oh) = rest.split_at_mut(n * dh);
            for h in 0..heads {
                gather(rows, 3 * d, h * dh, q);
                gather(rows, 3 * d, d + h * dh, k);
                gather(rows, 3 * d, 2 * d + h * dh, v);
                let p = &mut probs[h * n * n..][..n * n];
                product(p, q, false, k, true, n, dh, scale);
                for row in p.chunks_exact_mut(n) {
                    let max = row
                        .iter()
                        .zip(keys)
                        .filter(|(_, k)| **k)
                        .map(|(s, _)| *s)
                        .fold(f32::NEG_INFINITY, f32::max);
                    let mut sum = 0.0;
                    for (s, &k) in row.iter_mut().zip(keys) {
                        *s = if k { exp_neg(*s - max) } else { 0.0 };
                        sum += *s;
                    }
                    let inv = 1.0 / sum;
                    row.iter_mut().for_each(|s| *s *= inv);
                }
                product(oh, p, false, v, false, n, n, 1.0);
                scatter(oh, o, d, h * dh);
            }
        },
    );
}

/// The attention's backward: from `do [R, d]`, `dqkv [R, 3d]` (replacing it); `scratch` holds
/// `[B, H, N, N]` numbers.
pub fn attention_backward(
    shape: Heads,
    qkv: &[f32],
    probs: &[f32],
    d_o: &[f32],
    dqkv: &mut [f32],
    scratch: &mut [f32],
) {
    let Heads {
        tokens: n,
        heads,
        d,
        ..
    } = shape;
    let dh = shape.dh();
    let scale = shape.scale();
    per_clip(
        shape.batch,
        dqkv,
        n * 3 * d,
        scratch,
        heads * n * n,
        |b, dqkv, scratch| {
            let rows = &qkv[b * n * 3 * d..][..n * 3 * d];
            let d_o = &d_o[b * n * d..][..n * d];
            let mut heads_buf = vec![0f32; 5 * n * dh];
            let (q, rest) = heads_buf.split_at_mut(n * dh);
            let (k, rest) = rest.split_at_mut(n * dh);
            let (v, rest) = rest.split_at_mut(n * dh);
            let (gout, gh) = rest.split_at_mut(n * dh);
            for h in 0..heads {
                gather(rows, 3 * d, h * dh, q);
                gather(rows, 3 * d, d + h * dh, k);
                gather(rows, 3 * d, 2 * d + h * dh, v);
                gather(d_o, d, h * dh, gout);
                let p = &probs[(b * heads + h) * n * n..][..n * n];
                let ds = &mut scratch[h * n * n..][..n * n];
                // dP = dO V^T, then dS = P (dP - rowsum(dP P)) in place.
                product(ds, gout, false, v, true, n, dh, 1.0);
                for (g, p) in ds.chunks_exact_mut(n).zip(p.chunks_exact(n)) {
                    let dot: f32 = g.iter().zip(p).map(|(g, p)| g * p).sum();
                    g.iter_mut().zip(p).for_each(|(g, p)| *g = p * (*g - dot));
                }
                // dV = P^T dO, dQ = scale dS K, dK = scale dS^T Q.
                product(gh, p, true, gout, false, n, n, 1.0);
                scatter(gh, dqkv, 3 * d, 2 * d + h * dh);
                product(gh, ds, false, k, false, n, n, scale);
                scatter(gh, dqkv, 3 * d, h * dh);
                product(gh, ds, true, q, false, n, n, scale);
                scatter(gh, dqkv, 3 * d, d + h * dh);
            }
        },
    );
}

/// Where named parameters sit in a list of them (a network's variables in its own order): a
/// layer's weight and bias by the layer's name, as `<name>.weight` (`(out, in)`) and
/// `<name>.bias`.
#[derive(Debug)]
pub struct ParamIndex<'a> {
    index: std::collections::HashMap<&'a str, usize>,
    shapes: &'a [Vec<usize>],
}

impl<'a> ParamIndex<'a> {
    pub fn new(names: &'a [String], shapes: &'a [Vec<usize>]) -> ParamIndex<'a> {
        ParamIndex {
            index: names
                .iter()
                .enumerate()
                .map(|(k, n)| (n.as_str(), k))
                .collect(),
            shapes,
        }
    }

    /// The place of `name`, or why there is none.
    pub fn find(&self, name: &str) -> Result<usize, String> {
        self.index
            .get(name)
            .copied()
            .ok_or_else(|| format!("the network has no variable `{name}`"))
    }

    pub fn contains(&self, name: &str) -> bool {
        self.index.contains_key(name)
    }

    /// The linear layer `name`.
    pub fn lin(&self, name: &str) -> Result<Lin, String> {
        let w = self.find(&format!("{name}.weight"))?;
        let [out, inp] = self.shapes[w][..] else {
            return Err(format!("`{name}.weight` is not a matrix"));
        };
        Ok(Lin {
            w,
            b: self.find(&format!("{name}.bias"))?,
            out,
            inp,
        })
    }
}

/// Two distinct entries of a parameter (or gradient) list, mutably: a layer's weight and bias.
pub fn two_mut(g: &mut [Vec<f32>], a: usize, b: usize) -> (&mut [f32], &mut [f32]) {
    assert_ne!(a, b, "two distinct entries");
    if a < b {
        let (lo, hi) = g.split_at_mut(b);
        (&mut lo[a], &mut hi[0])
    } else {
        let (lo, hi) = g.split_at_mut(a);
        (&mut hi[0], &mut lo[b])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The activations' exponential-based forms against libm's in f64, over the range the
    /// networks see (and far beyond, where they saturate).
    #[test]
    fn activations_and_their_derivatives_match_libm() {
        let xs: Vec<f32> = (-4000..=4000).map(|i| i as f32 * 0.005).collect();
        let (mut g, mut dg) = (vec![0f32; xs.len()], vec![1f32; xs.len()]);
        activate::<TanhGelu>(&xs, &mut g, xs.len());
        activate_backward::<TanhGelu>(&xs, &mut dg, xs.len());
        let (mut s, mut ds) = (vec![0f32; xs.len()], vec![1f32; xs.len()]);
        activate::<SigmoidGelu>(&xs, &mut s, xs.len());
        activate_backward::<SigmoidGelu>(&xs, &mut ds, xs.len());
        for (i, &x) in xs.iter().enumerate() {
            let x64 = f64::from(x);
            let k = (2.0 / std::f64::consts::PI).sqrt();
            let inner = k * (x64 + 0.044715 * x64.powi(3));
            let want = 0.5 * x64 * (1.0 + inner.tanh());
            let dwant = 0.5 * (1.0 + inner.tanh())
                + 0.5 * x64 * (1.0 - inner.tanh().powi(2)) * k * (1.0 + 3.0 * 0.044715 * x64 * x64);
            assert!(
                (f64::from(g[i]) - want).abs() < 1e-5 * (1.0 + want.abs()),
                "gelu_tanh({x})"
            );
            assert!(
                (f64::from(dg[i]) - dwant).abs() < 1e-5 * (1.0 + dwant.abs()),
                "gelu_tanh'({x})"
            );
            let sig = 1.0 / (1.0 + (-1.702 * x64).exp());
            let want = x64 * sig;
            let dwant = sig + 1.702 * x64 * sig * (1.0 - sig);
            assert!(
                (f64::from(s[i]) - want).abs() < 1e-5 * (1.0 + want.abs()),
                "gelu({x})"
            );
            assert!(
                (f64::from(ds[i]) - dwant).abs() < 1e-5 * (1.0 + dwant.abs()),
                "gelu'({x})"
            );
        }
    }

    /// A shared affine is one weight and bias for every row; its gradients sum over all rows.
    #[test]
    fn a_shared_layer_norm_affine_applies_to_every_row() {
        let d = 4;
        let h = [1.0f32, 2.0, 3.0, 6.0, -1.0, 0.0, 1.0, 0.0];
        let m = [0.5f32, 0.0, 0.0, -0.5, 2.0, 1.0, 1.0, 1.0];
        let affine = Modulation {
            m: &m,
            m_width: 2 * d,
            shift: 0,
            scale: 1,
            tokens: usize::MAX,
            d,
            plus_one: false,
            eps: 1e-5,
        };
        let (mut xhat, mut rstd, mut a) = (vec![0f32; 8], vec![0f32; 2], vec![0f32; 8]);
        layer_norm(&h, &mut xhat, &mut rstd, &mut a, affine);
        for r in 0..2 {
            let row = &xhat[r * d..(r + 1) * d];
            assert!(row.iter().sum::<f32>().abs() < 1e-5);
            for k in 0..d {
                assert!((a[r * d + k] - (row[k] * m[d + k] + m[k])).abs() < 1e-6);
            }
        }
        let mut dm = vec![0f32; 2 * d];
        modulation_grads(&[1.0; 8], &xhat, &mut dm, affine);
        assert_eq!(&dm[..d], &[2.0; 4], "the bias gradient sums both rows");
        for k in 0..d {
            assert!((dm[d + k] - (xhat[k] + xhat[d + k])).abs() < 1e-6);
        }
    }
}
