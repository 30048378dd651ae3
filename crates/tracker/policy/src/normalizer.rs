//! Empirical observation normalisation: running mean and variance over every observation seen
//! in training (parallel Welford updates per batch), frozen at evaluation.

/// Running statistics of an observation vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalizer {
    pub count: f64,
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
}

/// Added to the standard deviation, as rsl_rl's `EmpiricalNormalization` does: an observation that
/// barely varies (a standing reference's velocities) is not blown up to unit scale, where a change
/// of a few thousandths would move the policy as much as a real feature.
pub const STD_EPS: f64 = 1e-2;

impl Normalizer {
    pub fn new(dim: usize) -> Normalizer {
        Normalizer {
            count: 0.0,
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Folds a batch of raw observations (row-major, `dim` per row) into the statistics.
    pub fn update(&mut self, batch: &[f32]) {
        let d = self.dim();
        let n = batch.len() / d;
        if n == 0 {
            return;
        }
        for k in 0..d {
            let (mut m, mut s) = (0.0f64, 0.0f64);
            for r in 0..n {
                m += batch[r * d + k] as f64;
            }
            m /= n as f64;
            for r in 0..n {
                let x = batch[r * d + k] as f64 - m;
                s += x * x;
            }
            let var_b = s / n as f64;
            let total = self.count + n as f64;
            let delta = m - self.mean[k];
            let m2 = self.var[k] * self.count
                + var_b * n as f64
                + delta * delta * self.count * n as f64 / total;
            self.mean[k] += delta * n as f64 / total;
            self.var[k] = m2 / total;
        }
        self.count += n as f64;
    }

    /// `(x - mean) / (std + eps)` (rsl_rl's form, unclipped).
    pub fn normalize(&self, raw: &[f32]) -> Vec<f32> {
        let d = self.dim();
        raw.iter()
            .enumerate()
            .map(|(i, x)| {
                let k = i % d;
                ((*x as f64 - self.mean[k]) / (self.var[k].sqrt() + STD_EPS)) as f32
            })
            .collect()
    }
}
