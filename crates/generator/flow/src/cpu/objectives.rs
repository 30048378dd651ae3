//! The passes that training objectives differentiate, on the CPU network: a batch's
//! flow-matching errors (every objective of the loop's generator branch is a weighted sum of
//! them, or of FlowGRPO's step log-probabilities) and an SDE step's recomputed mean and
//! log-probability. Each forward pass records on a tape; the matching `*_gradient` turns the
//! objective's gradient with respect to what the pass returned into the velocity gradient that
//! [`CpuFlow::backward`] (or [`super::learner::CpuLearner::accumulate`]) takes.
//!
//! ```text
//! e_b = sum_valid (v - (eps - x0))^2 / (38 len_b)            de_b / dv = 2 (v - target) / (38 len_b)
//! smoothness: e_b += c_b sum_t (sum_j a_j r_{t+j})^2        de_b / dr_{t+j} += 2 c_b a_j (sum_j a_j r_{t+j})
//! mean = c_x x + c_v v,  c_x = 1 + sigma^2 dt / (2 s),  c_v = (1 + sigma^2 (1 - s) / (2 s)) dt
//! log p_b = -sum_valid (x' - mean)^2 / (2 std^2) - n_b (ln std + ln(2 pi) / 2)
//! guided v = v_u + w (v_c - v_u):  dv_c = w dv,  dv_u = (1 - w) dv
//! ```

use candle_core::Tensor;
use gentrack_motion::rep38;

use super::{CpuFlow, CpuTape};
use crate::generator::SdeSample;
use crate::prompt::TokenRows;
use crate::sample::{HALF_LN_2PI, sde_diffusion};
use crate::train::{Draws, FlowExample, JOINTS, SmoothnessTerm};
use crate::{FlowError, Result};

/// A flow-matching pass: each clip's mean squared velocity error and what its gradient needs.
#[derive(Debug, Clone)]
pub struct FlowMatchingPass {
    /// `e_b`, each clip's mean over its own valid elements.
    pub per_clip: Vec<f32>,
    /// Valid frames a clip.
    pub lengths: Vec<usize>,
    /// `(v - target)` on valid frames, 0 on padding, `[B, T, 38]`.
    diff: Vec<f32>,
    frames: usize,
    smoothness: Vec<SmoothnessTerm>,
}

impl FlowMatchingPass {
    /// The batch's mean over every valid element: `sum_b e_b len_b / sum_b len_b`.
    pub fn total(&self) -> f32 {
        let n: usize = self.lengths.iter().sum();
        let s: f64 = self
            .per_clip
            .iter()
            .zip(&self.lengths)
            .map(|(e, &l)| f64::from(*e) * l as f64)
            .sum();
        (s / n as f64) as f32
    }

    /// The weights that make `sum_b w_b e_b` the batch's mean ([`FlowMatchingPass::total`]).
    pub fn total_weights(&self) -> Vec<f32> {
        let n: usize = self.lengths.iter().sum();
        self.lengths.iter().map(|&l| l as f32 / n as f32).collect()
    }
}

/// An SDE step recomputed under the current weights.
#[derive(Debug, Clone)]
pub struct SdeStepPass {
    /// `[B, T, 38]`, 0 on padding.
    pub mean: Vec<f32>,
    /// Each clip's log-density of the recorded `x_next`.
    pub log_prob: Vec<f32>,
    x_next: Vec<f32>,
    mask: Vec<f32>,
    std: f64,
    c_v: f64,
    guidance: f64,
    dim: usize,
}

impl SdeStepPass {
    /// `d log p_b / d mean = (x' - mean) / std^2` on valid elements, scaled per clip by
    /// `weights[b]`, added to `dmean`.
    pub fn add_log_prob_gradient(&self, weights: &[f32], dmean: &mut [f32]) {
        let per = self.mean.len() / weights.len().max(1);
        let inv = (1.0 / (self.std * self.std)) as f32;
        for (i, g) in dmean.iter_mut().enumerate() {
            let m = self.mask[i / self.dim];
            *g += weights[i / per] * m * (self.x_next[i] - self.mean[i]) * inv;
        }
    }

    /// The recorded step's `std`.
    pub fn std(&self) -> f64 {
        self.std
    }

    /// `[B, T]` frame mask.
    pub fn mask(&self) -> &[f32] {
        &self.mask
    }
}

/// Calls `visit(at, d)` for every joint element of clip `b` (`len` valid frames of `frames`)
/// where `term`'s difference spans valid frames only: `at` indexes its first frame's element in
/// `[B, T, 38]`, `d = sum_j stencil[j] r[at + j 38]`.
pub(super) fn stencil_walk(
    r: &[f32],
    frames: usize,
    dim: usize,
    b: usize,
    len: usize,
    term: &SmoothnessTerm,
    mut visit: impl FnMut(usize, f32),
) {
    for t in 0..len.saturating_sub(term.order()) {
        for k in rep38::Q..rep38::Q + JOINTS {
            let at = (b * frames + t) * dim + k;
            let d = term
                .stencil
                .iter()
                .enumerate()
                .map(|(j, a)| a * r[at + j * dim])
                .sum::<f32>();
            visit(at, d);
        }
    }
}

fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_vec1()?)
}

impl CpuFlow {
    /// The flow-matching errors of `batch` with the draws of `seed` (the candle loss's,
    /// [`crate::flow_matching_loss`]), recorded on `tape`.
    pub fn flow_matching(
        &self,
        batch: &[FlowExample],
        seed: u64,
        tape: &mut CpuTape,
    ) -> Result<FlowMatchingPass> {
        let draws = Draws::new(&self.config, batch, seed)?;
        let dim = self.config.frame_dim;
        let mask = draws.mask();
        let proj = self.project_text(&draws.text, &draws.tokens, &draws.drop, tape)?;
        let v = self.forward(&draws.xs, &draws.times, &proj, &mask, tape)?;
        let t = draws.frames;
        let mut diff = vec![0f32; v.len()];
        let mut per_clip = vec![0f32; batch.len()];
        for (i, ((d, v), target)) in diff.iter_mut().zip(v).zip(&draws.target).enumerate() {
            let m = mask[i / dim];
            *d = (v - target) * m;
            per_clip[i / (t * dim)] += *d * *d;
        }
        for (e, &l) in per_clip.iter_mut().zip(&draws.lengths) {
            *e /= (l * dim) as f32;
        }
        let smoothness = draws.smoothness(&self.config);
        for term in &smoothness {
            for (b, e) in per_clip.iter_mut().enumerate() {
                let mut sq = 0f32;
                stencil_walk(&diff, t, dim, b, draws.lengths[b], term, |_, d| sq += d * d);
                *e += term.coefficients[b] * sq;
            }
        }
        Ok(FlowMatchingPass {
            per_clip,
            lengths: draws.lengths,
            diff,
            frames: t,
            smoothness,
        })
    }

    /// The velocity gradient of `sum_b weights[b] e_b` for the pass's tape.
    pub fn flow_matching_gradient(&self, pass: &FlowMatchingPass, weights: &[f32]) -> Vec<f32> {
        let dim = self.config.frame_dim;
        let per = pass.frames * dim;
        let mut dv: Vec<f32> = pass
            .diff
            .iter()
            .enumerate()
            .map(|(i, d)| {
                let b = i / per;
                2.0 * d * weights[b] / (pass.lengths[b] * dim) as f32
            })
            .collect();
        for term in &pass.smoothness {
            for (b, &len) in pass.lengths.iter().enumerate() {
                let scale = 2.0 * weights[b] * term.coefficients[b];
                stencil_walk(&pass.diff, pass.frames, dim, b, len, term, |at, d| {
                    for (j, a) in term.stencil.iter().enumerate() {
                        dv[at + j * dim] += scale * a * d;
                    }
                });
            }
        }
        dv
    }

    /// Step `k` of `sample` recomputed under these weights (the candle path's
    /// [`SdeSample::recompute`]): its mean and log-probabilities, recorded on `tape` (the
    /// conditional and, when guided, the unconditional branch as one batch).
    pub fn sde_step(
        &self,
        sample: &SdeSample,
        k: usize,
        tape: &mut CpuTape,
    ) -> Result<SdeStepPass> {
        let step = sample.trajectory.steps.get(k).ok_or_else(|| {
            FlowError::Input(format!(
                "step {k} of a {}-step rollout",
                sample.trajectory.steps.len()
            ))
        })?;
        if !(step.stochastic && step.dt < 0.0 && step.s > 0.0) {
            return Err(FlowError::Input(format!(
                "step {k} (s = {}) was deterministic: it has no log-probability",
                step.s
            )));
        }
        let b = sample.padding.batch();
        let dim = self.config.frame_dim;
        let x = to_vec(&step.x)?;
        let x_next = to_vec(&step.x_next)?;
        let mask = to_vec(sample.padding.mask())?;
        let text = to_vec(&sample.text.pooled)?;
        let tokens = sample.text.token_rows()?;
        let s = vec![step.s as f32; b];
        let guided = sample.guidance != 1.0;
        let v = if guided {
            let both = |a: &[f32]| [a, a].concat();
            let mut drop = vec![false; b];
            drop.resize(2 * b, true);
            let tokens = TokenRows {
                rows: both(&tokens.rows),
                valid: [&tokens.valid[..], &tokens.valid].concat(),
                len: tokens.len,
            };
            let proj = self.project_text(&both(&text), &tokens, &drop, tape)?;
            let v = self.forward(&both(&x), &both(&s), &proj, &both(&mask), tape)?;
            let (vc, vu) = v.split_at(v.len() / 2);
            let w = sample.guidance as f32;
            vc.iter()
                .zip(vu)
                .map(|(c, u)| u + w * (c - u))
                .collect::<Vec<_>>()
        } else {
            let proj = self.project_text(&text, &tokens, &[], tape)?;
            self.forward(&x, &s, &proj, &mask, tape)?.to_vec()
        };
        let sigma = sde_diffusion(sample.config.noise_level, step.s, step.dt);
        let s2 = sigma * sigma;
        let c_x = (1.0 + s2 * step.dt / (2.0 * step.s)) as f32;
        let c_v = (1.0 + s2 * (1.0 - step.s) / (2.0 * step.s)) * step.dt;
        let std = sigma * (-step.dt).sqrt();
        let t = mask.len() / b;
        let mut mean = vec![0f32; x.len()];
        let mut sq = vec![0f32; b];
        for (i, m) in mean.iter_mut().enumerate() {
            // The padding-applied velocity, as the candle path's.
            let valid = mask[i / dim];
            *m = c_x * x[i] + c_v as f32 * (v[i] * valid);
            let e = (x_next[i] - *m) * valid;
            sq[i / (t * dim)] += e * e;
        }
        let log_prob = sq
            .iter()
            .enumerate()
            .map(|(c, sq)| {
                let n = (mask[c * t..(c + 1) * t].iter().sum::<f32>() as usize * dim) as f64;
                (f64::from(*sq) * (-1.0 / (2.0 * std * std)) - n * (std.ln() + HALF_LN_2PI)) as f32
            })
            .collect();
        Ok(SdeStepPass {
            mean,
            log_prob,
            x_next,
            mask,
            std,
            c_v,
            guidance: sample.guidance,
            dim,
        })
    }

    /// The velocity gradient, for the pass's tape, of an objective whose gradient with respect
    /// to the step's mean is `dmean` (`[B, T, 38]`).
    pub fn sde_step_gradient(&self, pass: &SdeStepPass, dmean: &[f32]) -> Vec<f32> {
        let dim = self.config.frame_dim;
        let dv: Vec<f32> = dmean
            .iter()
            .enumerate()
            .map(|(i, g)| g * pass.c_v as f32 * pass.mask[i / dim])
            .collect();
        if pass.guidance == 1.0 {
            return dv;
        }
        let w = pass.guidance as f32;
        let mut out = Vec::with_capacity(2 * dv.len());
        out.extend(dv.iter().map(|g| w * g));
        out.extend(dv.iter().map(|g| (1.0 - w) * g));
        out
    }
}
