//! Per-dimension frame statistics: the model works on `(frame - mean) / std`.
//!
//! The 38 numbers live on very different scales: `dx, dy` are per-frame displacements of a few
//! centimetres, `z` sits near 0.75 m with little spread, `r6` entries and joint angles span about a
//! radian. Standardising each dimension puts them all at unit scale, so the Gaussian noise of the
//! flow is equally informative everywhere. A dimension that never changes in the corpus (a locked
//! joint) would divide by zero: its std is floored at [`STD_FLOOR`].
//!
//! ```
//! use gentrack_flow::FrameStats;
//! use gentrack_motion::Motion38;
//! let clip = |v: f64| Motion38 { fps: 30.0, data: vec![[v; 38], [v + 2.0; 38]] };
//! let stats = FrameStats::from_motions(&[clip(0.0), clip(2.0)]);
//! assert_eq!(stats.mean[5], 2.0);
//! assert!((stats.std[5] - 2f32.sqrt()).abs() < 1e-6);
//! let frames = stats.normalize(&clip(0.0));
//! let back = stats.denormalize(&frames);
//! assert!((back.data[1][5] - 2.0).abs() < 1e-6);
//! ```

use serde::{Deserialize, Serialize};

use gentrack_motion::Motion38;
use gentrack_motion::rep38::{DX, DY, FRAME_DIM};

/// Smallest standard deviation a dimension is divided by.
pub const STD_FLOOR: f32 = 1e-3;

/// The frame rate the generator works at.
pub const FPS: f64 = 30.0;

/// One normalised frame.
pub type Frame = [f32; FRAME_DIM];

/// Mean and standard deviation of each of the 38 dimensions over a corpus's frames.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameStats {
    pub mean: [f32; FRAME_DIM],
    pub std: [f32; FRAME_DIM],
}

/// serde cannot derive for arrays longer than 32: the stats travel as two lists.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StatsJson {
    mean: Vec<f32>,
    std: Vec<f32>,
}

impl FrameStats {
    /// Zero mean, unit std: normalisation is the identity.
    pub fn identity() -> FrameStats {
        FrameStats {
            mean: [0.0; FRAME_DIM],
            std: [1.0; FRAME_DIM],
        }
    }

    /// Statistics over every frame of `motions` (accumulated in f64; population std, floored).
    /// An empty corpus gives [`FrameStats::identity`].
    pub fn from_motions(motions: &[Motion38]) -> FrameStats {
        let mut sum = [0.0f64; FRAME_DIM];
        let mut n = 0usize;
        for frame in motions.iter().flat_map(|m| &m.data) {
            for (s, v) in sum.iter_mut().zip(frame) {
                *s += v;
            }
            n += 1;
        }
        if n == 0 {
            return FrameStats::identity();
        }
        let mean = sum.map(|s| s / n as f64);
        // Two passes: the one-pass formula loses the tiny variance of z around its large mean.
        let mut sq = [0.0f64; FRAME_DIM];
        for frame in motions.iter().flat_map(|m| &m.data) {
            for k in 0..FRAME_DIM {
                sq[k] += (frame[k] - mean[k]).powi(2);
            }
        }
        FrameStats {
            mean: mean.map(|m| m as f32),
            std: sq.map(|s| ((s / n as f64).sqrt() as f32).max(STD_FLOOR)),
        }
    }

    /// A motion's frames in normalised units.
    pub fn normalize(&self, motion: &Motion38) -> Vec<Frame> {
        motion
            .data
            .iter()
            .map(|f| {
                std::array::from_fn(|k| ((f[k] - self.mean[k] as f64) / self.std[k] as f64) as f32)
            })
            .collect()
    }

    /// Normalised frames back to a 30-FPS motion. Frame 0's `dx, dy` are set to 0, as the
    /// representation defines them: a sample's first displacement is noise around 0 and would
    /// otherwise shift the whole clip.
    pub fn denormalize(&self, frames: &[Frame]) -> Motion38 {
        let mut data: Vec<[f64; FRAME_DIM]> = frames
            .iter()
            .map(|f| {
                std::array::from_fn(|k| f[k] as f64 * self.std[k] as f64 + self.mean[k] as f64)
            })
            .collect();
        if let Some(first) = data.first_mut() {
            first[DX] = 0.0;
            first[DY] = 0.0;
        }
        Motion38 { fps: FPS, data }
    }

    /// The stats as JSON (two lists of 38), exact for f32.
    pub fn to_json(&self) -> String {
        serde_json::to_string(&StatsJson {
            mean: self.mean.to_vec(),
            std: self.std.to_vec(),
        })
        .expect("stats serialise")
    }

    /// Reads [`FrameStats::to_json`]; refuses other lengths and non-positive stds.
    pub fn from_json(text: &str) -> Result<FrameStats, String> {
        let j: StatsJson = serde_json::from_str(text).map_err(|e| e.to_string())?;
        let fit = |v: Vec<f32>, what: &str| -> Result<[f32; FRAME_DIM], String> {
            let len = v.len();
            v.try_into()
                .map_err(|_| format!("`{what}` has {len} entries, a frame has {FRAME_DIM}"))
        };
        let stats = FrameStats {
            mean: fit(j.mean, "mean")?,
            std: fit(j.std, "std")?,
        };
        if let Some(k) = stats.std.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(format!("`std[{k}]` is {}, must be positive", stats.std[k]));
        }
        Ok(stats)
    }
}
