//! The generator's sizes and training knobs, and what a forward pass costs.
//!
//! A clip of `T` frames becomes `N = ceil(T / patch)` tokens of `patch * 38` numbers; the
//! transformer's cost per sample and pass is, in multiply-accumulates (matrix products only; norms,
//! softmax and activations are a few per cent more):
//!
//! ```text
//! embed   N * patch*38 * d                      head   N * d * patch*38 + d * 2d
//! block   N * (4 d^2 + 2 ff d^2) + 2 N^2 d + d * 6d     (qkv + out, MLP, scores + mixing, adaLN)
//! cond    256 * d + d^2 (time MLP; the text projection, text_dim * d, is paid once per sample call)
//! ```
//!
//! ```
//! let c = gentrack_flow::FlowConfig::default();
//! assert_eq!((c.d_model, c.layers, c.patch, c.max_frames), (128, 4, 2, 300));
//! // A 4-second motion (120 frames, 60 tokens) costs about 52 M MACs a pass.
//! let macs = c.macs_per_forward(120);
//! assert!((45_000_000..60_000_000).contains(&macs), "{macs}");
//! ```

use serde::{Deserialize, Serialize};

use gentrack_motion::rep38::FRAME_DIM;

/// Width of the sinusoidal embedding of the flow time before its MLP.
pub const TIME_FREQ_DIM: usize = 256;

/// Width of the sentence embedding (all-MiniLM-L6-v2).
pub const TEXT_DIM: usize = 384;

/// How the flow time `s` of each training clip is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum TimeSampling {
    /// `s ~ U(0, 1)`.
    Uniform,
    /// `s = sigmoid(mean + std * n)`, `n ~ N(0, 1)` (Esser et al. 2024, SD3): more weight on the
    /// middle of the path, little on the ends.
    LogitNormal { mean: f64, std: f64 },
}

/// Where the joint-smoothness terms measure the error (see [`crate::train`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SmoothnessSpace {
    /// On the clean motion the velocity implies, `x0_hat = x_s - s v`: the error is
    /// `s (v - target)`, so the terms weigh a clip by `s^2` and vanish near the data.
    #[default]
    Motion,
    /// On the velocity's error itself, alike at every flow time: the last steps of a sampler,
    /// near the data, are where a motion's frame-to-frame noise must be removed.
    Velocity,
}

impl std::str::FromStr for SmoothnessSpace {
    type Err = String;
    /// Its serde name, as configs and flags give it.
    fn from_str(s: &str) -> Result<SmoothnessSpace, String> {
        serde_json::from_value(serde_json::Value::String(s.to_owned()))
            .map_err(|_| format!("`{s}`: motion or velocity"))
    }
}

impl std::str::FromStr for TimeSampling {
    type Err = String;
    /// `uniform`, or `logit-normal:MEAN,STD`, as a flag gives it.
    fn from_str(s: &str) -> Result<TimeSampling, String> {
        let expected =
            || format!("`{s}`: uniform or logit-normal:MEAN,STD (e.g. logit-normal:0,1)");
        if s == "uniform" {
            return Ok(TimeSampling::Uniform);
        }
        let (mean, std) = s
            .strip_prefix("logit-normal:")
            .and_then(|rest| rest.split_once(','))
            .ok_or_else(expected)?;
        let number = |v: &str| v.trim().parse::<f64>().map_err(|_| expected());
        Ok(TimeSampling::LogitNormal {
            mean: number(mean)?,
            std: number(std)?,
        })
    }
}

impl std::fmt::Display for TimeSampling {
    /// As [`TimeSampling::from_str`] reads it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TimeSampling::Uniform => write!(f, "uniform"),
            TimeSampling::LogitNormal { mean, std } => write!(f, "logit-normal:{mean},{std}"),
        }
    }
}

/// The network's sizes and the training choices that travel with its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FlowConfig {
    /// Numbers per frame; 38 (`[dx, dy, z, r6, q29]`, SPEC.md section 3).
    pub frame_dim: usize,
    /// Width of the text condition; 384 (all-MiniLM-L6-v2).
    pub text_dim: usize,
    /// Token width; 128. At least `patch * frame_dim`: a token carries its frames' noise.
    pub d_model: usize,
    /// Transformer blocks; 4.
    pub layers: usize,
    /// Attention heads (must divide `d_model`); 4.
    pub heads: usize,
    /// MLP hidden width as a multiple of `d_model`; 4.
    pub ff_mult: usize,
    /// Frames per token; 2. Clips are zero-padded to a multiple of it.
    pub patch: usize,
    /// Longest clip in frames (positional table, training crops); 300 = 10 s at 30 FPS.
    pub max_frames: usize,
    /// Probability that a training clip's text is replaced by the learned null embedding, which
    /// trains the unconditional branch of classifier-free guidance; 0.1.
    pub cond_dropout: f64,
    /// Flow-time distribution in training; uniform (see [`TimeSampling`]). Uniform because the
    /// samplers (10 steps in FlowGRPO) visit `s` near 1 and near 0 as often as the middle, and the
    /// first steps from pure noise decide the coarse motion: logit-normal would starve them.
    pub time_sampling: TimeSampling,
    /// Weight of the joint-velocity term of the training loss (see [`crate::train`]): the
    /// squared first difference over frames of the clean motion the velocity implies,
    /// `x0_hat = x_s - s v`, against the clip's, on the 29 joint channels; 0 (G_0's and G_0 v2's
    /// recipe). Jerk is a third difference of the joints' positions, so the high frequencies of
    /// `x0_hat`'s error are what it measures.
    pub joint_velocity_weight: f64,
    /// Weight of the joint-acceleration term: the same with second differences; 0.
    pub joint_acceleration_weight: f64,
    /// Where both terms measure the error; on the clean motion.
    pub smoothness_space: SmoothnessSpace,
    /// Most of the sentence encoder's per-token outputs a prompt contributes as tokens of the
    /// sequence, beside the pooled embedding's adaLN condition; 0 (G_0's and G_0 v2's network:
    /// the pooled embedding only). A pooled vector averages "left" and "right", "fast" and "slow"
    /// into one direction; tokens let every block's attention read the words it needs.
    pub text_tokens: usize,
    /// Gaussian noise added to a training clip's text condition, its pooled embedding and each
    /// token row, with a standard deviation of this many times the row's own root mean square;
    /// 0 (every generator before 12-25). A prompt in words the generator never read lands near,
    /// not on, the embeddings it trained on; noise teaches it the neighbourhood.
    pub text_noise: f64,
    /// Probability that a training clip's token row (any but the first) is hidden from the
    /// network, as padding is; 0. A word it cannot read must be made up for by the others.
    pub token_dropout: f64,
}

impl Default for FlowConfig {
    fn default() -> FlowConfig {
        FlowConfig {
            frame_dim: FRAME_DIM,
            text_dim: TEXT_DIM,
            d_model: 128,
            layers: 4,
            heads: 4,
            ff_mult: 4,
            patch: 2,
            max_frames: 300,
            cond_dropout: 0.1,
            time_sampling: TimeSampling::Uniform,
            joint_velocity_weight: 0.0,
            joint_acceleration_weight: 0.0,
            smoothness_space: SmoothnessSpace::Motion,
            text_tokens: 0,
            text_noise: 0.0,
            token_dropout: 0.0,
        }
    }
}

impl FlowConfig {
    /// Tokens for a clip of `frames` frames.
    pub fn tokens(&self, frames: usize) -> usize {
        frames.div_ceil(self.patch)
    }

    /// Frames after padding to whole tokens.
    pub fn padded_frames(&self, frames: usize) -> usize {
        self.tokens(frames) * self.patch
    }

    /// Numbers one token embeds.
    pub fn token_dim(&self) -> usize {
        self.patch * self.frame_dim
    }

    /// Why these sizes cannot build a network, if they cannot.
    pub fn check(&self) -> Result<(), String> {
        let positive = [
            ("frame_dim", self.frame_dim),
            ("text_dim", self.text_dim),
            ("d_model", self.d_model),
            ("layers", self.layers),
            ("heads", self.heads),
            ("ff_mult", self.ff_mult),
            ("patch", self.patch),
            ("max_frames", self.max_frames),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(format!("`{name}` must be positive"));
        }
        if !self.d_model.is_multiple_of(self.heads) {
            return Err(format!(
                "`heads` ({}) must divide `d_model` ({})",
                self.heads, self.d_model
            ));
        }
        if self.d_model < self.token_dim() {
            // Each token must carry its patch's noise through to the velocity (v = eps - x0): a
            // narrower width cannot represent the identity on it, and the loss stalls.
            return Err(format!(
                "`d_model` ({}) must be at least `patch * frame_dim` ({})",
                self.d_model,
                self.token_dim()
            ));
        }
        if !self.d_model.is_multiple_of(2) {
            return Err("`d_model` must be even (sinusoidal positions)".into());
        }
        if !(0.0..1.0).contains(&self.cond_dropout) {
            return Err(format!(
                "`cond_dropout` must lie in [0, 1), got {}",
                self.cond_dropout
            ));
        }
        if !(0.0..1.0).contains(&self.token_dropout) {
            return Err(format!(
                "`token_dropout` must lie in [0, 1), got {}",
                self.token_dropout
            ));
        }
        for (name, w) in [
            ("text_noise", self.text_noise),
            ("joint_velocity_weight", self.joint_velocity_weight),
            ("joint_acceleration_weight", self.joint_acceleration_weight),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return Err(format!("`{name}` must be finite and at least 0, got {w}"));
            }
        }
        if (self.joint_velocity_weight > 0.0 || self.joint_acceleration_weight > 0.0)
            && self.frame_dim != FRAME_DIM
        {
            return Err(format!(
                "the joint-smoothness weights need {FRAME_DIM}-number frames, not {}",
                self.frame_dim
            ));
        }
        if let TimeSampling::LogitNormal { std, .. } = self.time_sampling
            && (std.is_nan() || std <= 0.0)
        {
            return Err("`time_sampling.std` must be positive".into());
        }
        Ok(())
    }

    /// Multiply-accumulates of one network pass over one clip of `frames` frames (see the module
    /// docs), excluding the text projection, which a sample call computes once.
    pub fn macs_per_forward(&self, frames: usize) -> u64 {
        let n = self.tokens(frames) as u64;
        // The blocks see the text's tokens beside the motion's (at most `text_tokens` of them).
        let seq = n + self.text_tokens as u64;
        let d = self.d_model as u64;
        let ff = self.ff_mult as u64 * d;
        let tok = self.token_dim() as u64;
        let embed = n * tok * d;
        let block = seq * (4 * d * d + 2 * d * ff) + 2 * seq * seq * d + d * 6 * d;
        let head = n * d * tok + d * 2 * d;
        let cond = TIME_FREQ_DIM as u64 * d + d * d;
        embed + self.layers as u64 * block + head + cond
    }

    /// [`FlowConfig::macs_per_forward`] divided by the frames: the bench's roofline unit.
    pub fn macs_per_frame(&self, frames: usize) -> f64 {
        self.macs_per_forward(frames) as f64 / frames.max(1) as f64
    }

    /// Multiply-accumulates of sampling one clip: `passes_per_step` network passes per step (1 for
    /// Euler, 2 for Heun), doubled when guidance needs the unconditional branch, plus the text
    /// projections (pooled and tokens) once.
    pub fn macs_per_sample(
        &self,
        frames: usize,
        steps: usize,
        passes_per_step: usize,
        guided: bool,
    ) -> u64 {
        let branches = if guided { 2 } else { 1 };
        let text = ((1 + self.text_tokens) * self.text_dim * self.d_model) as u64;
        (steps * passes_per_step * branches) as u64 * self.macs_per_forward(frames) + text
    }
}
