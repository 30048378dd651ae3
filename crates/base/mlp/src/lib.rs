//! Dense ELU multilayer perceptrons on the CPU at the matrix-product rate the CPU offers: faer's
//! GEMM (which picks AVX-512 kernels at run time where the CPU has them, where candle's CPU
//! matmul stays on AVX2), the bias and the ELU fused into one pass over each product, no
//! gradient into the network's input, and every buffer allocated once per batch size and reused.
//!
//! For a batch `x` of shape `(batch, in)` (rows are samples):
//!
//! ```text
//! h_0 = x,   h_l = elu(h_{l-1} W_l^T + b_l)   (hidden layers),   y = h_{L-1} W_L^T + b_L
//! ```
//!
//! with `W_l` of shape `(out_l, in_l)` as `torch.nn.Linear` and candle store it. The backward
//! pass of a loss gradient `dy` (same shape as `y`) gives every `dW_l = dz_l^T h_{l-1}` and
//! `db_l = 1^T dz_l`, where `dz_l = dh_l * elu'(z_l)` and `elu'(z) = 1` for `z > 0`, else
//! `exp(z) = h + 1` (alpha 1), so the activations alone carry what the backward pass needs. The
//! ELU's exponential is a polynomial one within 2 ulp of libm's, so its loop vectorises.
//!
//! Products split their rows over the threads of the rayon pool (`RAYON_NUM_THREADS`), each
//! half-product running faer's sequential kernel, and the element-wise passes split their
//! columns: outputs and bias gradients do not depend on the thread count, and the weight
//! gradient sums its halves in a fixed order, so it is reproducible for a given thread count. faer's own global parallelism
//! is left as it is (its other users in this workspace run beside the actors).
//!
//! ```
//! use gentrack_mlp::{Grads, Mlp, Tape};
//! // One hidden layer of 2: y = elu(x W1^T + b1) W2^T + b2.
//! let net = Mlp::from_rows(&[
//!     (2, 1, vec![1.0, -1.0], vec![0.0, 0.0]),
//!     (1, 2, vec![1.0, 1.0], vec![0.5]),
//! ]);
//! let x = faer::Mat::from_fn(1, 1, |_, _| 2.0f32);
//! let mut tape = Tape::default();
//! let y = net.forward(x.as_ref(), &mut tape)[(0, 0)];
//! // elu(2) + elu(-2) + 0.5 = 2 + (e^-2 - 1) + 0.5
//! assert!((y - (1.5 + (-2.0f32).exp())).abs() < 1e-6);
//! let mut grads = Grads::zeros_like(&net);
//! net.backward(x.as_ref(), &mut tape, faer::Mat::from_fn(1, 1, |_, _| 1.0f32).as_ref(), &mut grads);
//! // dy/db2 = 1; dy/dW2 = [elu(2), elu(-2)].
//! assert_eq!(grads.b[1], vec![1.0]);
//! assert!((grads.w[1][(0, 1)] - ((-2.0f32).exp() - 1.0)).abs() < 1e-6);
//! ```

use faer::linalg::matmul::matmul;
use faer::reborrow::ReborrowMut;
use faer::{Accum, Mat, MatMut, MatRef, Par};

/// One linear layer: `w` of shape `(out, in)`, `b` of `out`.
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    pub w: Mat<f32>,
    pub b: Vec<f32>,
}

/// An MLP with ELU between its layers and none after the last.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    pub layers: Vec<Layer>,
}

/// The gradients of every layer, shaped as the layers.
#[derive(Debug, Clone, PartialEq)]
pub struct Grads {
    pub w: Vec<Mat<f32>>,
    pub b: Vec<Vec<f32>>,
}

impl Grads {
    pub fn zeros_like(net: &Mlp) -> Grads {
        Grads {
            w: net
                .layers
                .iter()
                .map(|l| Mat::zeros(l.w.nrows(), l.w.ncols()))
                .collect(),
            b: net.layers.iter().map(|l| vec![0.0; l.b.len()]).collect(),
        }
    }

    /// The sum of every squared entry (each column summed in f32, as candle sums a tensor, the
    /// columns in f64).
    pub fn norm2(&self) -> f64 {
        let squares = |c: &[f32]| c.iter().map(|x| x * x).sum::<f32>() as f64;
        let mut s = 0.0f64;
        for (w, b) in self.w.iter().zip(&self.b) {
            for j in 0..w.ncols() {
                s += squares(column(w.as_ref(), j));
            }
            s += squares(b);
        }
        s
    }

    /// Multiplies every entry by `k`.
    pub fn scale(&mut self, k: f32) {
        for (w, b) in self.w.iter_mut().zip(&mut self.b) {
            for j in 0..w.ncols() {
                column_mut(w, j).iter_mut().for_each(|x| *x *= k);
            }
            b.iter_mut().for_each(|x| *x *= k);
        }
    }
}

/// `exp(x) - 1` for `x <= 0` (the ELU's negative side), with the exponential as Cephes' `expf`
/// computes it (range reduction by `ln 2`, a degree-5 polynomial, the power of two from the
/// exponent bits): within 2 ulp of libm's, and plain arithmetic, so a loop over a column
/// vectorises where a libm call per element does not. Below -87 it is -1 to the last bit.
#[inline(always)]
fn exp_m1_neg(x: f32) -> f32 {
    exp_neg(x) - 1.0
}

/// `exp(x)` for `x <= 0` ([`exp_m1_neg`]'s exponential), `exp(-87)` below -87.
#[inline(always)]
pub fn exp_neg(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two so that n * C1 is exact.
    const C1: f32 = 0.693_359_4;
    const C2: f32 = -2.121_944_4e-4;
    // Round to nearest by adding and removing 1.5 * 2^23 (plain SSE2 arithmetic, where `floor`
    // would be a libm call per element on the baseline x86-64 target).
    const ROUND: f32 = 12_582_912.0;
    let x = x.max(-87.0);
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * C1 - n * C2;
    let p = ((((1.987_569_2e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 0.5;
    let e = p * r * r + r + 1.0;
    // `n` as an integer is the low bits of `shifted` (whose exponent is that of 1.5 * 2^23):
    // integer arithmetic that wraps, so it vectorises where a float-to-int cast does not.
    let n_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let scale = f32::from_bits(n_bits.wrapping_add(127) << 23);
    e * scale
}

/// A loop to run at the widest vector width the CPU has ([`widest`]). Implementations mark
/// `run` `#[inline(always)]`: only code inlined into the dispatch compiles with its features
/// (a closure would stay a call of its own, compiled for the baseline).
pub trait Wide {
    type Output;
    fn run(self) -> Self::Output;
}

/// Runs `w` compiled for x86-64-v3 (AVX2, eight lanes) where the CPU has it, through pulp's
/// run-time dispatch (faer's own), so that its plain loops vectorise at that width where the
/// build's baseline target (SSE2) keeps them four lanes wide. (pulp's AVX-512 level is an opt-in
/// feature that would also move faer's own element-wise kernels, and with them every covariance
/// and FID this workspace has shipped.) The arithmetic is the same at every width: Rust fuses no
/// multiply and add, and float sums stay in order, so results do not depend on the CPU.
#[inline(always)]
pub fn widest<W: Wide>(w: W) -> W::Output {
    struct Run<W>(W);
    impl<W: Wide> pulp::WithSimd for Run<W> {
        type Output = W::Output;
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _: S) -> W::Output {
            self.0.run()
        }
    }
    pulp::Arch::new().dispatch(Run(w))
}

/// A hidden layer's epilogue, `h = elu(z + b)` column by column, or the last layer's `y = z + b`.
struct Epilogue<'a> {
    out: MatMut<'a, f32>,
    bias: &'a [f32],
    elu: bool,
}

/// Column `j` of a column-major view, as a mutable slice.
fn view_column<'m>(m: &'m mut MatMut<'_, f32>, j: usize) -> &'m mut [f32] {
    m.rb_mut()
        .col_mut(j)
        .try_as_col_major_mut()
        .expect("an owned matrix's columns are contiguous")
        .as_slice_mut()
}

/// Runs `f` on consecutive column blocks of `m` (with each block's column span), one block per
/// rayon thread the work is worth. Each column is computed alone, so the split changes no number.
fn on_column_blocks(m: MatMut<f32>, f: impl Fn(MatMut<f32>, (usize, usize)) + Sync) {
    let parts = spans(m.ncols(), threads_for(m.nrows() * m.ncols(), 64 * 64));
    let mut rest = m;
    let mut views = Vec::with_capacity(parts.len());
    for &(start, end) in &parts {
        let (head, tail) = rest.split_at_col_mut(end - start);
        views.push((head, (start, end)));
        rest = tail;
    }
    run_blocks(views, f);
}

/// Runs `f` on consecutive row blocks of `m` (with each block's row span), as
/// [`on_column_blocks`] does on columns, at least 64 rows a block.
fn on_row_blocks(m: MatMut<f32>, f: impl Fn(MatMut<f32>, (usize, usize)) + Sync) {
    let parts = spans(m.nrows(), threads_for(m.nrows(), 64));
    let mut rest = m;
    let mut views = Vec::with_capacity(parts.len());
    for &(start, end) in &parts {
        let (head, tail) = rest.split_at_row_mut(end - start);
        views.push((head, (start, end)));
        rest = tail;
    }
    run_blocks(views, f);
}

/// `f` on each block: on this thread for one, on the rayon threads for more.
fn run_blocks<'a>(
    views: Vec<(MatMut<'a, f32>, (usize, usize))>,
    f: impl Fn(MatMut<f32>, (usize, usize)) + Sync,
) {
    if views.len() <= 1 {
        views.into_iter().for_each(|(v, span)| f(v, span));
        return;
    }
    let f = &f;
    rayon::scope(|s| {
        for (v, span) in views {
            s.spawn(move |_| f(v, span));
        }
    });
}

impl Wide for Epilogue<'_> {
    type Output = ();
    #[inline(always)]
    fn run(mut self) {
        for (j, &b) in self.bias.iter().enumerate() {
            let col = view_column(&mut self.out, j);
            if self.elu {
                col.iter_mut().for_each(|v| {
                    let z = *v + b;
                    // Both sides, then a select: the loop stays branch-free.
                    let negative = exp_m1_neg(z.min(0.0));
                    *v = if z > 0.0 { z } else { negative };
                });
            } else {
                col.iter_mut().for_each(|v| *v += b);
            }
        }
    }
}

/// `dz = dh * elu'(z)` in place, from the activations: `elu'(z) = 1` above zero, `h + 1` below.
struct EluGradient<'a> {
    dh: MatMut<'a, f32>,
    h: MatRef<'a, f32>,
}

impl Wide for EluGradient<'_> {
    type Output = ();
    #[inline(always)]
    fn run(mut self) {
        for j in 0..self.h.ncols() {
            let h = column(self.h, j);
            for (g, a) in view_column(&mut self.dh, j).iter_mut().zip(h) {
                *g *= if *a > 0.0 { 1.0 } else { *a + 1.0 };
            }
        }
    }
}

/// `dw += p` for each partial weight gradient `p`, in order.
struct AddPartials<'a> {
    dw: MatMut<'a, f32>,
    partials: &'a [Mat<f32>],
}

impl Wide for AddPartials<'_> {
    type Output = ();
    #[inline(always)]
    fn run(mut self) {
        for p in self.partials {
            for j in 0..p.ncols() {
                let col = view_column(&mut self.dw, j);
                for (o, x) in col.iter_mut().zip(column(p.as_ref(), j)) {
                    *o += *x;
                }
            }
        }
    }
}

/// A matrix's rows concatenated.
pub fn row_major(m: MatRef<f32>) -> Vec<f32> {
    let mut out = Vec::with_capacity(m.nrows() * m.ncols());
    for i in 0..m.nrows() {
        out.extend((0..m.ncols()).map(|j| m[(i, j)]));
    }
    out
}

/// Column `j` of a matrix faer stores column by column, as a slice.
pub fn column(m: MatRef<'_, f32>, j: usize) -> &[f32] {
    m.col(j)
        .try_as_col_major()
        .expect("an owned matrix's columns are contiguous")
        .as_slice()
}

/// Column `j` of an owned matrix, as a mutable slice.
pub fn column_mut(m: &mut Mat<f32>, j: usize) -> &mut [f32] {
    m.col_mut(j)
        .try_as_col_major_mut()
        .expect("an owned matrix's columns are contiguous")
        .as_slice_mut()
}

/// What a forward pass keeps for its backward pass, and the backward pass's own buffers: one set
/// per batch size, reused while the batch size stays.
#[derive(Debug, Default)]
pub struct Tape {
    /// Each layer's output: activated for hidden layers, linear for the last.
    h: Vec<Mat<f32>>,
    /// Each layer's output gradient.
    dh: Vec<Mat<f32>>,
    /// Each layer's partial weight gradients of the row blocks after the first, summed into
    /// the layer's.
    partial: Vec<Vec<Mat<f32>>>,
}

impl Tape {
    fn fit(&mut self, net: &Mlp, batch: usize) {
        let fits = self.h.len() == net.layers.len()
            && self
                .h
                .iter()
                .zip(&net.layers)
                .all(|(h, l)| (h.nrows(), h.ncols()) == (batch, l.w.nrows()));
        if fits {
            return;
        }
        let outputs = || {
            net.layers
                .iter()
                .map(|l| Mat::zeros(batch, l.w.nrows()))
                .collect()
        };
        self.h = outputs();
        self.dh = outputs();
        self.partial = net.layers.iter().map(|_| Vec::new()).collect();
    }
}

/// How many of the rayon threads `work` units are worth, at `grain` units a thread at least
/// (below it a split costs more than it saves).
pub fn threads_for(work: usize, grain: usize) -> usize {
    rayon::current_num_threads()
        .min(work.div_ceil(grain))
        .max(1)
}

/// `0..len` in `n` near-equal consecutive spans (fewer when `len` is short; one, empty, for 0).
pub fn spans(len: usize, n: usize) -> Vec<(usize, usize)> {
    let per = len.div_ceil(n.max(1)).max(1);
    (0..len.div_ceil(per).max(1))
        .map(|k| (k * per, ((k + 1) * per).min(len)))
        .collect()
}

/// `out = a b` (`Replace`), its rows computed block by block on the rayon threads.
pub fn product_rows(out: MatMut<f32>, a: MatRef<f32>, b: MatRef<f32>) {
    on_row_blocks(out, |o, (start, end)| {
        matmul(
            o,
            Accum::Replace,
            a.subrows(start, end - start),
            b,
            1.0f32,
            Par::Seq,
        )
    });
}

impl Mlp {
    /// An MLP from layers given as `(outputs, inputs, weight row-major (outputs x inputs), bias)`.
    pub fn from_rows(layers: &[(usize, usize, Vec<f32>, Vec<f32>)]) -> Mlp {
        Mlp {
            layers: layers
                .iter()
                .map(|(out, inp, w, b)| {
                    assert_eq!(w.len(), out * inp, "weight of a {out}x{inp} layer");
                    assert_eq!(b.len(), *out, "bias of a {out}x{inp} layer");
                    Layer {
                        w: Mat::from_fn(*out, *inp, |i, j| w[i * inp + j]),
                        b: b.clone(),
                    }
                })
                .collect(),
        }
    }

    /// Layer `k`'s weight, row-major `(outputs, inputs)`.
    pub fn weight_rows(&self, k: usize) -> Vec<f32> {
        row_major(self.layers[k].w.as_ref())
    }

    pub fn inputs(&self) -> usize {
        self.layers.first().map_or(0, |l| l.w.ncols())
    }

    pub fn outputs(&self) -> usize {
        self.layers.last().map_or(0, |l| l.w.nrows())
    }

    /// Multiply-accumulates of one sample's forward pass.
    pub fn macs(&self) -> usize {
        self.layers.iter().map(|l| l.w.nrows() * l.w.ncols()).sum()
    }

    /// The outputs for the rows of `x` (`(batch, inputs)`), kept in `tape` for [`Mlp::backward`].
    pub fn forward<'t>(&self, x: MatRef<f32>, tape: &'t mut Tape) -> MatRef<'t, f32> {
        assert_eq!(x.ncols(), self.inputs(), "input width");
        let batch = x.nrows();
        tape.fit(self, batch);
        let last = self.layers.len() - 1;
        for (k, layer) in self.layers.iter().enumerate() {
            let (before, after) = tape.h.split_at_mut(k);
            let input = if k == 0 { x } else { before[k - 1].as_ref() };
            let out = &mut after[0];
            product_rows(out.as_mut(), input, layer.w.transpose());
            on_column_blocks(out.as_mut(), |out, (start, end)| {
                let bias = &layer.b[start..end];
                widest(Epilogue {
                    out,
                    bias,
                    elu: k < last,
                })
            });
        }
        tape.h[last].as_ref()
    }

    /// The gradients (into `grads`, replacing them) of a loss whose gradient with respect to the
    /// last forward pass's outputs is `d_out`. `x` must be that pass's input. No gradient flows
    /// into `x`.
    pub fn backward(&self, x: MatRef<f32>, tape: &mut Tape, d_out: MatRef<f32>, grads: &mut Grads) {
        let last = self.layers.len() - 1;
        assert_eq!(
            (d_out.nrows(), d_out.ncols()),
            (tape.h[last].nrows(), tape.h[last].ncols()),
            "the output gradient's shape"
        );
        tape.dh[last].copy_from(d_out);
        for k in (0..self.layers.len()).rev() {
            if k < last {
                // dz = dh * elu'(z), elu'(z) = 1 above zero, h + 1 below.
                let h = tape.h[k].as_ref();
                on_column_blocks(tape.dh[k].as_mut(), |dh, (start, end)| {
                    widest(EluGradient {
                        dh,
                        h: h.subcols(start, end - start),
                    })
                });
            }
            let input = if k == 0 { x } else { tape.h[k - 1].as_ref() };
            let dz = tape.dh[k].as_ref();
            weight_gradient(grads.w[k].as_mut(), dz, input, &mut tape.partial[k]);
            for (j, b) in grads.b[k].iter_mut().enumerate() {
                *b = column(dz, j).iter().sum();
            }
            if k > 0 {
                let (lower, upper) = tape.dh.split_at_mut(k);
                product_rows(
                    lower[k - 1].as_mut(),
                    upper[0].as_ref(),
                    self.layers[k].w.as_ref(),
                );
            }
        }
    }
}

/// `dw = dz^T a` summed over the row blocks, each block's product on its own thread, the blocks'
/// results added in order. `dw` must store its columns contiguously; `partial` keeps the other
/// blocks' buffers between calls.
pub fn weight_gradient(
    dw: MatMut<f32>,
    dz: MatRef<f32>,
    a: MatRef<f32>,
    partial: &mut Vec<Mat<f32>>,
) {
    let parts = spans(dz.nrows(), threads_for(dz.nrows(), 64));
    let (r, c) = (dw.nrows(), dw.ncols());
    // The first block's product goes straight into `dw`, the others' into this layer's own
    // buffers (kept in the tape, so sized once).
    if partial.len() != parts.len() - 1 {
        *partial = (1..parts.len()).map(|_| Mat::zeros(r, c)).collect();
    }
    let block = |out: MatMut<f32>, (start, end): (usize, usize)| {
        matmul(
            out,
            Accum::Replace,
            dz.subrows(start, end - start).transpose(),
            a.subrows(start, end - start),
            1.0f32,
            Par::Seq,
        )
    };
    let mut dw = dw;
    rayon::scope(|s| {
        for (p, &span) in partial.iter_mut().zip(&parts[1..]) {
            s.spawn(move |_| block(p.as_mut(), span));
        }
        block(dw.rb_mut(), parts[0]);
    });
    widest(AddPartials {
        dw,
        partials: partial,
    });
}

/// What this CPU's matrix product sustains (GFLOP/s) on `(rows x inner) x (inner x cols)` on the
/// path [`Mlp`] uses (row blocks over the rayon threads), timed over about `seconds`.
pub fn gemm_gflops(rows: usize, inner: usize, cols: usize, seconds: f64) -> f64 {
    let a = Mat::<f32>::from_fn(rows, inner, |i, j| ((i * 7 + j * 3) % 11) as f32 * 0.1);
    let b = Mat::<f32>::from_fn(cols, inner, |i, j| ((i * 5 + j) % 13) as f32 * 0.1);
    let mut c = Mat::<f32>::zeros(rows, cols);
    product_rows(c.as_mut(), a.as_ref(), b.transpose());
    let clock = std::time::Instant::now();
    let mut n = 0usize;
    while n < 3 || clock.elapsed().as_secs_f64() < seconds {
        product_rows(c.as_mut(), a.as_ref(), b.transpose());
        n += 1;
    }
    2.0 * (rows * inner * cols) as f64 * n as f64 / clock.elapsed().as_secs_f64() / 1e9
}

#[cfg(test)]
mod tests;
