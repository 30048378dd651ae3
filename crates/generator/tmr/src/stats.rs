//! Per-dimension frame statistics: `x_norm = (x - mean) / std` for each of the 38 numbers, with the
//! mean and standard deviation taken over every frame of the training motions. They are part of the
//! model: a checkpoint carries them, and encoding uses the checkpoint's, never the evaluated set's.

use gentrack_motion::rep38::{FRAME_DIM, Motion38};
use serde::{Deserialize, Serialize};

use crate::TmrError;

/// Standard deviations are floored here, so that a dimension constant in training (the first
/// frame's `dx`, a joint that never moved) does not blow up at evaluation.
pub const MIN_STD: f64 = 1e-3;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameStats {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

impl FrameStats {
    /// The statistics of every frame of `motions` (population standard deviation, floored at
    /// [`MIN_STD`]).
    pub fn from_motions(motions: &[Motion38]) -> Result<FrameStats, TmrError> {
        let frames: usize = motions.iter().map(|m| m.data.len()).sum();
        if frames == 0 {
            return Err(TmrError::Input {
                what: "motions",
                index: 0,
                reason: "no frames to take statistics from".into(),
            });
        }
        let mut mean = vec![0.0; FRAME_DIM];
        for (i, m) in motions.iter().enumerate() {
            for f in &m.data {
                if f.iter().any(|v| !v.is_finite()) {
                    return Err(TmrError::Input {
                        what: "motion",
                        index: i,
                        reason: "non-finite value".into(),
                    });
                }
                for (s, v) in mean.iter_mut().zip(f) {
                    *s += v;
                }
            }
        }
        mean.iter_mut().for_each(|s| *s /= frames as f64);
        let mut var = vec![0.0; FRAME_DIM];
        for f in motions.iter().flat_map(|m| &m.data) {
            for d in 0..FRAME_DIM {
                var[d] += (f[d] - mean[d]).powi(2);
            }
        }
        let std = var
            .iter()
            .map(|v| (v / frames as f64).sqrt().max(MIN_STD))
            .collect();
        Ok(FrameStats { mean, std })
    }

    /// Checks the widths (38) and that every std is positive and finite.
    pub fn validate(&self) -> Result<(), String> {
        if self.mean.len() != FRAME_DIM || self.std.len() != FRAME_DIM {
            return Err(format!(
                "{} means and {} stds, the 38-D frame needs {FRAME_DIM} of each",
                self.mean.len(),
                self.std.len()
            ));
        }
        if self.mean.iter().any(|m| !m.is_finite())
            || self.std.iter().any(|s| !(s.is_finite() && *s > 0.0))
        {
            return Err("a mean is not finite or a std is not positive".into());
        }
        Ok(())
    }

    /// One normalised frame.
    pub fn normalise(&self, frame: &[f64; FRAME_DIM]) -> [f32; FRAME_DIM] {
        std::array::from_fn(|d| ((frame[d] - self.mean[d]) / self.std[d]) as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalised_training_frames_have_zero_mean_and_unit_std() {
        let motions: Vec<Motion38> = (0..3)
            .map(|k| Motion38 {
                fps: 30.0,
                data: (0..20)
                    .map(|t| {
                        std::array::from_fn(|d| (d * k) as f64 + (t as f64 * 0.3).sin() * d as f64)
                    })
                    .collect(),
            })
            .collect();
        let stats = FrameStats::from_motions(&motions).unwrap();
        stats.validate().unwrap();
        let normalised: Vec<[f32; FRAME_DIM]> = motions
            .iter()
            .flat_map(|m| m.data.iter().map(|f| stats.normalise(f)))
            .collect();
        let n = normalised.len() as f64;
        // Dimension 0 is constant (0): floored std, zero mean.
        assert_eq!(stats.std[0], MIN_STD);
        for d in 1..FRAME_DIM {
            let mean: f64 = normalised.iter().map(|f| f[d] as f64).sum::<f64>() / n;
            let var: f64 = normalised
                .iter()
                .map(|f| (f[d] as f64 - mean).powi(2))
                .sum::<f64>()
                / n;
            assert!(
                mean.abs() < 1e-5 && (var - 1.0).abs() < 1e-4,
                "dim {d}: {mean} {var}"
            );
        }
    }
}
