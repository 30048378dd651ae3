//! Samplers over a velocity field: the deterministic flow ODE (Euler, Heun) and the FlowGRPO SDE
//! with per-step Gaussian log-probabilities.
//!
//! Convention (rectified flow, as flow_grpo): `s in [0, 1]`, `s = 1` is pure noise,
//! `x_s = (1 - s) x0 + s eps`, the network predicts `v = eps - x0`, and sampling integrates from
//! `s = 1` to `0` on the uniform grid `s_k = 1 - k / steps` with `dt = -1 / steps`:
//!
//! ```text
//! Euler  x' = x + v(x, s) dt
//! Heun   x~ = x + v(x, s) dt;  x' = x + (v(x, s) + v(x~, s + dt)) dt / 2   (also on the last step:
//!        the field is defined at s = 0, where it is eps - x0 with x = x0)
//! SDE    std = a sqrt(s / (1 - s))        (a = 0.7, SPEC.md section 7)
//!        mean = x (1 + std^2 dt / (2 s)) + v (1 + std^2 (1 - s) / (2 s)) dt
//!        x' = mean + std sqrt(-dt) eps
//! ```
//!
//! The SDE has the ODE's marginals: with the score `-(x + (1 - s) v) / s` of rectified flow, the
//! extra drift exactly undoes the diffusion it adds. Its two ends:
//! - `s = 1`: `std` is infinite. As flow_grpo's `sde_step_with_logprob` does, the first step's
//!   `1 - s` under the square root is replaced by `1 - s_1 = -dt` (the next level), so
//!   `std = a sqrt(1 / -dt)` there; the mean's own `(1 - s)` stays 0, as in flow_grpo.
//! - `s -> 0`: the division by `s` is by the current level, never 0. By default the last step (to
//!   `s = 0`) is the deterministic Euler step: its noise, `a |dt| / sqrt(1 + dt)` or about 0.07
//!   of a standard deviation at 10 steps, would stay in the output as frame-to-frame jitter. That
//!   step has `std = 0`, no log-probability (0) and is marked `stochastic: false`; FlowGRPO
//!   trains on the stochastic steps only.
//!
//! Log-probabilities are of `x'` under `N(mean, (std sqrt(-dt))^2)` per element, summed over the
//! valid (unpadded) elements of each clip, in normalised units.
//!
//! Randomness: clip `b` of a batch draws its initial noise and then each step's noise from its
//! own stream (`Noise::fork(seed, b)`, only for its valid frames), so a clip's sample does not
//! depend on what else is in the batch or on how much padding it gets.

use candle_core::{DType, Device, Tensor};

use gentrack_rng::Noise;

use crate::{FlowError, Result};

/// ln(2 pi) / 2, the Gaussian log-density's constant per element.
pub const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// A velocity field over normalised frames: the network, or an analytic field in tests.
pub trait VelocityField {
    /// What the field is conditioned on, prepared once per sampling call.
    type Cond;

    /// `v [B,T,D]` at `x [B,T,D]`, flow times `s [B]` and frame mask `[B,T]`.
    fn velocity(&self, x: &Tensor, s: &Tensor, cond: &Self::Cond, mask: &Tensor) -> Result<Tensor>;
}

/// The lengths of a batch of clips, padded to a common length, and the frame mask.
#[derive(Debug, Clone)]
pub struct Padding {
    lengths: Vec<usize>,
    frames: usize,
    /// `[B, frames]`, 1 on valid frames.
    mask: Tensor,
    /// `[B, frames, 1]`.
    mask3: Tensor,
}

impl Padding {
    /// Clips of `lengths` frames, padded to the longest rounded up to a multiple of `patch`
    /// (so that the network pads nothing itself).
    pub fn new(lengths: &[usize], patch: usize, device: &Device) -> Result<Padding> {
        let longest = lengths.iter().copied().max().unwrap_or(0);
        let frames = longest.div_ceil(patch.max(1)) * patch.max(1);
        let mut m = vec![0f32; lengths.len() * frames];
        for (b, &len) in lengths.iter().enumerate() {
            m[b * frames..b * frames + len].fill(1.0);
        }
        let mask = Tensor::from_vec(m, (lengths.len(), frames), device)?;
        Ok(Padding {
            lengths: lengths.to_vec(),
            frames,
            mask3: mask.unsqueeze(2)?,
            mask,
        })
    }

    pub fn lengths(&self) -> &[usize] {
        &self.lengths
    }

    /// Clips.
    pub fn batch(&self) -> usize {
        self.lengths.len()
    }

    /// Padded length.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// `[B, frames]`: 1 valid, 0 padding.
    pub fn mask(&self) -> &Tensor {
        &self.mask
    }

    /// Standard normal `[B, frames, dim]` on valid frames (clip `b` from `streams[b]`), 0 on
    /// padding.
    pub fn gaussian(&self, streams: &mut [Noise], dim: usize) -> Result<Tensor> {
        if streams.len() != self.batch() {
            return Err(FlowError::Input(format!(
                "{} noise streams for {} clips",
                streams.len(),
                self.batch()
            )));
        }
        let mut v = vec![0f32; self.batch() * self.frames * dim];
        for (b, (noise, &len)) in streams.iter_mut().zip(&self.lengths).enumerate() {
            let row = &mut v[b * self.frames * dim..][..len * dim];
            row.iter_mut().for_each(|e| *e = noise.normal() as f32);
        }
        Ok(Tensor::from_vec(
            v,
            (self.batch(), self.frames, dim),
            self.mask.device(),
        )?)
    }

    /// `x` with padded frames set to 0.
    pub fn apply(&self, x: &Tensor) -> Result<Tensor> {
        Ok(x.broadcast_mul(&self.mask3)?)
    }

    /// Valid elements per clip, as `[B]`, for `dim` numbers a frame.
    pub fn counts(&self, dim: usize) -> Result<Tensor> {
        let c: Vec<f32> = self.lengths.iter().map(|&l| (l * dim) as f32).collect();
        Ok(Tensor::from_vec(c, self.batch(), self.mask.device())?)
    }
}

/// One noise stream per clip of a batch, from one seed.
pub fn streams(seed: u64, batch: usize) -> Vec<Noise> {
    (0..batch as u64).map(|b| Noise::fork(seed, b)).collect()
}

/// The noise levels `1 = s_0 > s_1 > ... > s_steps = 0`, uniform.
pub fn schedule(steps: usize) -> Vec<f64> {
    (0..=steps).map(|k| 1.0 - k as f64 / steps as f64).collect()
}

/// ODE integrators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Solver {
    /// First order, one velocity per step.
    Euler,
    /// Second order (explicit trapezoid), two velocities per step.
    Heun,
}

impl Solver {
    /// Network passes per step.
    pub fn passes_per_step(self) -> usize {
        match self {
            Solver::Euler => 1,
            Solver::Heun => 2,
        }
    }
}

fn level(s: f64, batch: usize, device: &Device) -> Result<Tensor> {
    Ok(Tensor::full(s as f32, batch, device)?)
}

/// The flow times at which classifier-free guidance is applied: `lo < s <= hi`; elsewhere the
/// velocity is the conditional one alone. After Kynkaanniemi et al. 2024 ("Applying guidance in
/// a limited interval improves sample and distribution quality in diffusion models"): guidance at
/// the noisiest levels narrows what is sampled, and near the data it adds detail the data lacks.
/// The default, `(0, 1]`, guides every step.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GuidanceInterval {
    pub lo: f64,
    pub hi: f64,
}

impl Default for GuidanceInterval {
    fn default() -> GuidanceInterval {
        GuidanceInterval { lo: 0.0, hi: 1.0 }
    }
}

impl GuidanceInterval {
    /// Whether a velocity at flow time `s` is guided.
    pub fn contains(&self, s: f64) -> bool {
        self.lo < s && s <= self.hi
    }

    /// The condition of the velocity at each flow time: `guided` inside the interval, `plain`
    /// outside (`guided` everywhere without one).
    pub fn choose<'c, C>(self, guided: &'c C, plain: Option<&'c C>) -> impl Fn(f64) -> &'c C {
        move |s| match plain {
            Some(plain) if !self.contains(s) => plain,
            _ => guided,
        }
    }

    /// Whether every level of a sampler is guided (`(0, 1]` or wider): nothing changes.
    pub fn is_full(&self) -> bool {
        self.lo <= 0.0 && self.hi >= 1.0
    }

    /// Refuses bounds outside `[0, 1]` or an empty interval, naming them.
    pub fn check(&self) -> Result<()> {
        if (0.0..=1.0).contains(&self.lo) && (0.0..=1.0).contains(&self.hi) && self.lo < self.hi {
            Ok(())
        } else {
            Err(FlowError::Input(format!(
                "guidance interval ({}, {}]: needs 0 <= lo < hi <= 1 (flow time; 1 is noise)",
                self.lo, self.hi
            )))
        }
    }
}

impl std::str::FromStr for GuidanceInterval {
    type Err = FlowError;

    /// `LO,HI`, as the command line writes it.
    fn from_str(text: &str) -> Result<GuidanceInterval> {
        let bad = || FlowError::Input(format!("guidance interval `{text}`: expected LO,HI"));
        let (lo, hi) = text.split_once(',').ok_or_else(bad)?;
        let parse = |v: &str| v.trim().parse::<f64>().map_err(|_| bad());
        let interval = GuidanceInterval {
            lo: parse(lo)?,
            hi: parse(hi)?,
        };
        interval.check()?;
        Ok(interval)
    }
}

/// What the ODE holds each step's clean prediction to: a box per channel (the robot's hard
/// joint limits, for one) and a temporal smoothing of each clip's frames, each optional.
///
/// The ODE projects as static thresholding does (Saharia et al. 2022, "Photorealistic
/// text-to-image diffusion models with deep language understanding"): each step predicts the
/// clean motion `x0 = x - s v` and the noise `eps = x + (1 - s) v`, projects `x0` to `P(x0)` and
/// moves to the next level along the projected pair, `x' = (1 - s') P(x0) + s' eps`, which is the
/// Euler step plus `(1 - s') (P(x0) - x0)`. Where the projection changes nothing it is the Euler
/// step to the bit; the last step (`s' = 0`) lands on `P(x0)`. Guidance extrapolates past what
/// either branch predicts, which is where a sample leaves the range the data spans; the
/// network's residual error near the data is frame-to-frame wobble, which the smoothing takes out.
#[derive(Debug, Clone, Default)]
pub struct CleanProjection {
    bounds: Option<CleanBounds>,
    /// Standard deviation (frames) of the Gaussian kernel; 0 for none.
    smoothing_frames: f64,
}

#[derive(Debug, Clone)]
struct CleanBounds {
    /// `[1, 1, D]`.
    lo: Tensor,
    /// `[1, 1, D]`.
    hi: Tensor,
}

/// Kernel half-width in standard deviations: the weight beyond is below 1e-4 of the centre's.
const KERNEL_REACH: f64 = 4.3;

impl CleanProjection {
    /// Clips into the box `lo[k] <= x0[k] <= hi[k]` (infinite where a channel is free), after any
    /// smoothing; refuses `lo > hi` or NaN, naming the channel.
    pub fn with_bounds(self, lo: &[f32], hi: &[f32], device: &Device) -> Result<CleanProjection> {
        if lo.len() != hi.len() {
            return Err(FlowError::Input(format!(
                "clean bounds: {} lower and {} upper bounds",
                lo.len(),
                hi.len()
            )));
        }
        if let Some(k) = (0..lo.len()).find(|&k| lo[k].is_nan() || hi[k].is_nan() || lo[k] > hi[k])
        {
            return Err(FlowError::Input(format!(
                "clean bounds: channel {k} has lower {} above upper {}",
                lo[k], hi[k]
            )));
        }
        let row = |v: &[f32]| Tensor::from_slice(v, (1, 1, v.len()), device);
        Ok(CleanProjection {
            bounds: Some(CleanBounds {
                lo: row(lo)?,
                hi: row(hi)?,
            }),
            ..self
        })
    }

    /// Smooths every channel of each clip over its own valid frames with a Gaussian kernel of
    /// standard deviation `frames`, renormalised where it reaches past a clip's ends (so a
    /// constant stays constant to its last frame); 0 smooths nothing.
    pub fn with_smoothing(self, frames: f64) -> Result<CleanProjection> {
        if !(frames.is_finite() && frames >= 0.0) {
            return Err(FlowError::Input(format!(
                "smoothing of {frames} frames: needs a finite width of 0 or more"
            )));
        }
        Ok(CleanProjection {
            smoothing_frames: frames,
            ..self
        })
    }

    /// Whether the projection changes anything.
    pub fn is_identity(&self) -> bool {
        self.bounds.is_none() && self.smoothing_frames == 0.0
    }

    /// `x [B, T, D]` projected, clip by clip over `padding`'s valid frames (padding stays 0).
    pub fn project(&self, x: &Tensor, padding: &Padding) -> Result<Tensor> {
        let mut x = x.clone();
        if self.smoothing_frames > 0.0 {
            x = self.smooth(&x, padding)?;
        }
        if let Some(b) = &self.bounds {
            x = padding.apply(&x.broadcast_maximum(&b.lo)?.broadcast_minimum(&b.hi)?)?;
        }
        Ok(x)
    }

    fn smooth(&self, x: &Tensor, padding: &Padding) -> Result<Tensor> {
        let sigma = self.smoothing_frames;
        let reach = (KERNEL_REACH * sigma).ceil() as usize;
        let kernel: Vec<f64> = (0..=reach)
            .map(|d| (-0.5 * (d as f64 / sigma).powi(2)).exp())
            .collect();
        let (batch, frames, dim) = x.dims3()?;
        let rows = x.to_device(&Device::Cpu)?.flatten_all()?.to_vec1::<f32>()?;
        let mut out = vec![0f32; rows.len()];
        let mut acc = vec![0f64; dim];
        for (b, &len) in padding.lengths().iter().enumerate() {
            let clip = &rows[b * frames * dim..][..len * dim];
            let into = &mut out[b * frames * dim..][..len * dim];
            for t in 0..len {
                let (first, last) = (t.saturating_sub(reach), (t + reach).min(len - 1));
                acc.fill(0.0);
                let mut total = 0f64;
                for u in first..=last {
                    let w = kernel[t.abs_diff(u)];
                    total += w;
                    for (a, v) in acc.iter_mut().zip(&clip[u * dim..(u + 1) * dim]) {
                        *a += w * f64::from(*v);
                    }
                }
                for (o, a) in into[t * dim..(t + 1) * dim].iter_mut().zip(&acc) {
                    *o = (a / total) as f32;
                }
            }
        }
        Ok(Tensor::from_vec(out, (batch, frames, dim), x.device())?)
    }

    /// The step from `x` at level `s` to level `next` along the velocity `v` (Euler's), with
    /// the clean prediction projected (see the type's docs); 0 on padding, as `x` and `v` are.
    fn step(&self, x: &Tensor, v: &Tensor, s: f64, next: f64, padding: &Padding) -> Result<Tensor> {
        let euler = (x + v.affine(next - s, 0.0)?)?;
        let x0 = (x - v.affine(s, 0.0)?)?;
        let pushed = (self.project(&x0, padding)? - x0)?;
        Ok((euler + pushed.affine(1.0 - next, 0.0)?)?)
    }
}

/// Integrates the flow ODE from `x1` (noise at `s = 1`, `[B,T,D]`) to `s = 0` in `steps` steps.
pub fn ode<F: VelocityField>(
    field: &F,
    cond: &F::Cond,
    x1: &Tensor,
    padding: &Padding,
    steps: usize,
    solver: Solver,
) -> Result<Tensor> {
    ode_by_level(
        field,
        |_| cond,
        x1,
        padding,
        steps,
        solver,
        &CleanProjection::default(),
    )
}

/// [`ode`] with the condition of each velocity chosen by its flow time (a guided one inside a
/// [`GuidanceInterval`], the conditional one outside) and each step's clean prediction
/// projected ([`CleanProjection`]; Heun's step along the mean of its two velocities, its
/// predictor not).
pub fn ode_by_level<'c, F: VelocityField>(
    field: &F,
    cond_at: impl Fn(f64) -> &'c F::Cond,
    x1: &Tensor,
    padding: &Padding,
    steps: usize,
    solver: Solver,
    projection: &CleanProjection,
) -> Result<Tensor>
where
    F::Cond: 'c,
{
    if steps == 0 {
        return Err(FlowError::Input("an ODE needs at least one step".into()));
    }
    let (b, device) = (padding.batch(), x1.device());
    let grid = schedule(steps);
    let mut x = padding.apply(x1)?;
    for k in 0..steps {
        let (s, next) = (grid[k], grid[k + 1]);
        let dt = next - s;
        let v = padding.apply(&field.velocity(
            &x,
            &level(s, b, device)?,
            cond_at(s),
            padding.mask(),
        )?)?;
        // Heun's step is along the mean of its two velocities, kept as their sum times
        // `dt / 2` where nothing is clipped: the same bits as before bounds existed.
        let (v, mean_of) = match solver {
            Solver::Euler => (v, 1.0),
            Solver::Heun => {
                let guess = (&x + v.affine(dt, 0.0)?)?;
                let v2 = padding.apply(&field.velocity(
                    &guess,
                    &level(next, b, device)?,
                    cond_at(next),
                    padding.mask(),
                )?)?;
                ((v + v2)?, 0.5)
            }
        };
        x = if projection.is_identity() {
            (&x + v.affine(dt * mean_of, 0.0)?)?
        } else {
            projection.step(&x, &v.affine(mean_of, 0.0)?, s, next, padding)?
        }
        // Sampling needs no gradient: without this every step's graph stays alive through `x`
        // (50 steps of a batch of 32 ran out of 24 GiB).
        .detach();
    }
    Ok(x)
}

/// The FlowGRPO sampler's settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SdeConfig {
    /// Denoising steps; 10 (FlowGRPO trains with fewer steps than evaluation uses).
    pub steps: usize,
    /// The noise level `a` of `std = a sqrt(s / (1 - s))`; 0.7.
    pub noise_level: f64,
    /// Whether the last step (to `s = 0`) is the deterministic Euler step; true (see the module
    /// docs).
    pub deterministic_last: bool,
    /// Flow-GRPO-Fast's branch: only the steps `start..start + len` are stochastic (SDE, with a
    /// log-probability to train on), every other step the deterministic Euler step of the
    /// probability-flow ODE. `None`: every step is stochastic (but the last, with
    /// `deterministic_last`).
    pub window: Option<SdeWindow>,
}

/// The stochastic steps of a Flow-GRPO-Fast rollout (see [`SdeConfig::window`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SdeWindow {
    pub start: usize,
    pub len: usize,
}

impl SdeConfig {
    /// Whether step `k` is stochastic.
    pub fn stochastic(&self, k: usize) -> bool {
        let last = k + 1 == self.steps;
        let inside = self
            .window
            .is_none_or(|w| (w.start..w.start + w.len).contains(&k));
        inside && !(last && self.deterministic_last)
    }
}

impl Default for SdeConfig {
    fn default() -> SdeConfig {
        SdeConfig {
            steps: 10,
            noise_level: 0.7,
            deterministic_last: true,
            window: None,
        }
    }
}

/// One SDE step of a batch.
#[derive(Debug, Clone)]
pub struct SdeStep {
    /// Noise level before the step.
    pub s: f64,
    /// Negative step in `s`.
    pub dt: f64,
    /// Sample before the step `[B,T,D]`.
    pub x: Tensor,
    /// Sample after the step.
    pub x_next: Tensor,
    /// Gaussian mean of `x_next` given `x`.
    pub mean: Tensor,
    /// Standard deviation of `x_next` per element: `a sqrt(s / (1 - s)) sqrt(-dt)` (0 when the
    /// step is deterministic).
    pub std: f64,
    /// `[B]` log-density of `x_next`, summed over each clip's valid elements (0 when
    /// deterministic).
    pub log_prob: Tensor,
    /// False for a deterministic step, which has no log-probability to train on.
    pub stochastic: bool,
}

/// A whole SDE rollout.
#[derive(Debug, Clone)]
pub struct SdeTrajectory {
    pub steps: Vec<SdeStep>,
}

impl SdeTrajectory {
    /// The final sample at `s = 0`, normalised.
    pub fn sample(&self) -> &Tensor {
        &self.steps.last().expect("an SDE rollout has steps").x_next
    }
}

/// `a sqrt(s / (1 - s))`, the diffusion coefficient at level `s` before a step of `dt` (< 0),
/// with flow_grpo's rule at `s = 1`: `1 - s` there is taken at the next level, `-dt`.
pub fn sde_diffusion(noise_level: f64, s: f64, dt: f64) -> f64 {
    let one_minus = if s >= 1.0 { -dt } else { 1.0 - s };
    noise_level * (s / one_minus).sqrt()
}

/// The SDE step's Gaussian mean from `x`, its velocity `v`, the level `s`, the step `dt` and the
/// diffusion coefficient `sigma` of [`sde_diffusion`].
pub fn sde_mean(x: &Tensor, v: &Tensor, s: f64, dt: f64, sigma: f64) -> Result<Tensor> {
    let s2 = sigma * sigma;
    let cx = 1.0 + s2 * dt / (2.0 * s);
    let cv = (1.0 + s2 * (1.0 - s) / (2.0 * s)) * dt;
    Ok((x.affine(cx, 0.0)? + v.affine(cv, 0.0)?)?)
}

/// `[B]` log-density of `x_next` under `N(mean, std^2)` per element, summed over each clip's
/// valid elements.
pub fn gaussian_log_prob(
    x_next: &Tensor,
    mean: &Tensor,
    std: f64,
    padding: &Padding,
) -> Result<Tensor> {
    let dim = x_next.dim(2)?;
    let sq = padding
        .apply(&(x_next - mean)?.sqr()?)?
        .sum((1, 2))?
        .affine(-1.0 / (2.0 * std * std), 0.0)?;
    let constant = padding
        .counts(dim)?
        .affine(-(std.ln() + HALF_LN_2PI), 0.0)?;
    Ok((sq + constant)?)
}

/// Samples the FlowGRPO SDE from `x1` (noise at `s = 1`), drawing each step's noise from
/// `streams` (one per clip), and records every step.
pub fn sde<F: VelocityField>(
    field: &F,
    cond: &F::Cond,
    x1: &Tensor,
    padding: &Padding,
    config: &SdeConfig,
    streams: &mut [Noise],
) -> Result<SdeTrajectory> {
    if config.steps == 0 {
        return Err(FlowError::Input("an SDE needs at least one step".into()));
    }
    if let Some(w) = config.window
        && (w.len == 0 || w.start + w.len > config.steps)
    {
        return Err(FlowError::Input(format!(
            "an SDE window of steps {}..{} in a rollout of {}",
            w.start,
            w.start + w.len,
            config.steps
        )));
    }
    let (b, device) = (padding.batch(), x1.device());
    let dim = x1.dim(2)?;
    let grid = schedule(config.steps);
    let mut x = padding.apply(x1)?;
    let mut steps = Vec::with_capacity(config.steps);
    for k in 0..config.steps {
        let (s, dt) = (grid[k], grid[k + 1] - grid[k]);
        let v =
            padding.apply(&field.velocity(&x, &level(s, b, device)?, cond, padding.mask())?)?;
        let step = if !config.stochastic(k) {
            let x_next = (&x + v.affine(dt, 0.0)?)?.detach();
            SdeStep {
                s,
                dt,
                x,
                mean: x_next.clone(),
                x_next,
                std: 0.0,
                log_prob: Tensor::zeros(b, DType::F32, device)?,
                stochastic: false,
            }
        } else {
            let sigma = sde_diffusion(config.noise_level, s, dt);
            let std = sigma * (-dt).sqrt();
            let mean = sde_mean(&x, &v, s, dt, sigma)?;
            let eps = padding.gaussian(streams, dim)?;
            // Recorded values are constants of the later update (FlowGRPO's old log-probability);
            // the update recomputes what it differentiates with `step_log_prob`.
            let mean = mean.detach();
            let x_next = (&mean + eps.affine(std, 0.0)?)?.detach();
            let log_prob = gaussian_log_prob(&x_next, &mean, std, padding)?.detach();
            SdeStep {
                s,
                dt,
                x,
                x_next,
                mean,
                std,
                log_prob,
                stochastic: true,
            }
        };
        x = step.x_next.clone();
        steps.push(step);
    }
    Ok(SdeTrajectory { steps })
}

/// FlowGRPO's recomputation: the step's mean `[B,T,D]` and log-probability `[B]` of the recorded
/// `x_next` under the field's current parameters, differentiable with respect to them. `cond`
/// must be prepared under those parameters too (the network's text projection is one of them:
/// prepare it again after an update). The step's `std` is the one [`sde`] recorded,
/// `sde_diffusion(noise_level, s, dt) sqrt(-dt)`. Only for stochastic steps.
#[allow(clippy::too_many_arguments)]
pub fn step_log_prob<F: VelocityField>(
    field: &F,
    cond: &F::Cond,
    x: &Tensor,
    x_next: &Tensor,
    s: f64,
    dt: f64,
    noise_level: f64,
    padding: &Padding,
) -> Result<(Tensor, Tensor)> {
    if !(dt < 0.0 && s > 0.0) {
        return Err(FlowError::Input(format!(
            "an SDE step needs s > 0 and dt < 0, got s = {s}, dt = {dt}"
        )));
    }
    let v = padding.apply(&field.velocity(
        x,
        &level(s, padding.batch(), x.device())?,
        cond,
        padding.mask(),
    )?)?;
    let sigma = sde_diffusion(noise_level, s, dt);
    let mean = sde_mean(x, &v, s, dt, sigma)?;
    let log_prob = gaussian_log_prob(&x_next.detach(), &mean, sigma * (-dt).sqrt(), padding)?;
    Ok((mean, log_prob))
}

/// `[B]` closed-form KL between the step Gaussians of two models with a shared `std`:
/// `||mean - mean_ref||^2 / (2 std^2)` over each clip's valid elements.
pub fn kl_to_reference(
    mean: &Tensor,
    mean_ref: &Tensor,
    std: f64,
    padding: &Padding,
) -> Result<Tensor> {
    Ok(padding
        .apply(&(mean - mean_ref)?.sqr()?)?
        .sum((1, 2))?
        .affine(1.0 / (2.0 * std * std), 0.0)?)
}
