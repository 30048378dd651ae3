//! The semantic metrics of the generator tables (SPEC.md section 6), as pure functions of latents.
//!
//! - R-Precision top-k: the pairs are shuffled (seeded) and cut into batches of 32; each motion is
//!   ranked against the 32 texts of its batch (its own and 31 others) by cosine similarity, the
//!   training similarity of TMR, and counts as a hit when its own text is among the k most similar
//!   (a tie with the own text counts for the own text). A final partial batch is dropped, so at least
//!   32 pairs are needed.
//! - MM-Dist: mean Euclidean distance between each motion latent and its text latent, raw latents.
//! - Diversity: mean Euclidean distance between the two motions of 300 random pairs (seeded, drawn
//!   with replacement, never a motion with itself), raw latents.
//! - FID: the Frechet distance between Gaussians fitted to two sets of latents after each latent is
//!   scaled to unit length: `|mu1 - mu2|^2 + tr(S1 + S2 - 2 (S1^1/2 S2 S1^1/2)^1/2)`, the matrix square
//!   roots by symmetric eigendecomposition (negative round-off eigenvalues clamped to 0). Covariances
//!   are unbiased (`n - 1`), as numpy's `cov` in the usual FID code (`gentrack-covariance`).

use gentrack_covariance::{Moments, frechet_distance};
use gentrack_rng::Noise;
use serde::Serialize;

use crate::loss::cosine;
use crate::{Result, TmrError};

/// Pairs per R-Precision batch: one true caption among 31 others.
pub const R_PRECISION_BATCH: usize = 32;
/// Random pairs the diversity averages over.
pub const DIVERSITY_PAIRS: usize = 300;

/// R-Precision at 1, 2 and 3.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RPrecision {
    pub top1: f64,
    pub top2: f64,
    pub top3: f64,
    /// Full batches measured.
    pub batches: usize,
}

/// One generator row's semantic metrics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SemanticMetrics {
    pub r_precision: RPrecision,
    pub mm_dist: f64,
    pub fid: f64,
    pub diversity: f64,
}

fn check_pairs(metric: &'static str, a: &[Vec<f32>], b: &[Vec<f32>]) -> Result<()> {
    let bad = |reason: String| TmrError::Metric { metric, reason };
    if a.len() != b.len() {
        return Err(bad(format!("{} motions but {} texts", a.len(), b.len())));
    }
    check_widths(metric, a)?;
    check_widths(metric, b)?;
    if let (Some(x), Some(y)) = (a.first(), b.first())
        && x.len() != y.len()
    {
        return Err(bad(format!(
            "latents of {} and {} numbers",
            x.len(),
            y.len()
        )));
    }
    Ok(())
}

fn check_widths(metric: &'static str, a: &[Vec<f32>]) -> Result<()> {
    let Some(first) = a.first() else {
        return Ok(());
    };
    if let Some(i) = a.iter().position(|v| v.len() != first.len()) {
        return Err(TmrError::Metric {
            metric,
            reason: format!(
                "latent {i} has {} numbers, latent 0 {}",
                a[i].len(),
                first.len()
            ),
        });
    }
    if let Some(i) = a.iter().position(|v| v.iter().any(|x| !x.is_finite())) {
        return Err(TmrError::Metric {
            metric,
            reason: format!("latent {i} is not finite"),
        });
    }
    Ok(())
}

/// A seeded Fisher-Yates permutation of `0..n`.
fn permutation(n: usize, noise: &mut Noise) -> Vec<usize> {
    let mut p: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = ((noise.unit() * (i + 1) as f64) as usize).min(i);
        p.swap(i, j);
    }
    p
}

/// R-Precision of paired latents (`text[i]` describes `motion[i]`) in shuffled batches of `batch`
/// ([`R_PRECISION_BATCH`] in the protocol).
pub fn r_precision(
    motion: &[Vec<f32>],
    text: &[Vec<f32>],
    batch: usize,
    seed: u64,
) -> Result<RPrecision> {
    check_pairs("R-Precision", motion, text)?;
    if batch < 3 || motion.len() < batch {
        return Err(TmrError::Metric {
            metric: "R-Precision",
            reason: format!(
                "{} pairs in batches of {batch}: needs batches of at least 3 and one full batch",
                motion.len()
            ),
        });
    }
    let order = permutation(motion.len(), &mut Noise::new(seed));
    let mut hits = [0usize; 3];
    let batches = motion.len() / batch;
    for group in order.chunks_exact(batch) {
        for &i in group {
            let own = cosine(&motion[i], &text[i]);
            let rank = group
                .iter()
                .filter(|&&j| j != i && cosine(&motion[i], &text[j]) > own)
                .count();
            for (k, h) in hits.iter_mut().enumerate() {
                *h += usize::from(rank <= k);
            }
        }
    }
    let n = (batches * batch) as f64;
    Ok(RPrecision {
        top1: hits[0] as f64 / n,
        top2: hits[1] as f64 / n,
        top3: hits[2] as f64 / n,
        batches,
    })
}

fn distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Mean Euclidean distance between paired raw latents.
pub fn mm_dist(motion: &[Vec<f32>], text: &[Vec<f32>]) -> Result<f64> {
    check_pairs("MM-Dist", motion, text)?;
    if motion.is_empty() {
        return Err(TmrError::Metric {
            metric: "MM-Dist",
            reason: "no pairs".into(),
        });
    }
    Ok(motion
        .iter()
        .zip(text)
        .map(|(m, t)| distance(m, t))
        .sum::<f64>()
        / motion.len() as f64)
}

/// Mean Euclidean distance over `pairs` random pairs of distinct raw latents
/// ([`DIVERSITY_PAIRS`] in the protocol).
pub fn diversity(latents: &[Vec<f32>], pairs: usize, seed: u64) -> Result<f64> {
    check_widths("Diversity", latents)?;
    let n = latents.len();
    if n < 2 || pairs == 0 {
        return Err(TmrError::Metric {
            metric: "Diversity",
            reason: format!("{n} latents and {pairs} pairs: needs 2 latents and a pair"),
        });
    }
    let mut noise = Noise::new(seed);
    let mut sum = 0.0;
    for _ in 0..pairs {
        let i = ((noise.unit() * n as f64) as usize).min(n - 1);
        // A second index among the other n - 1.
        let mut j = ((noise.unit() * (n - 1) as f64) as usize).min(n - 2);
        if j >= i {
            j += 1;
        }
        sum += distance(&latents[i], &latents[j]);
    }
    Ok(sum / pairs as f64)
}

/// The latents' moments (check_widths has named a bad latent by then; what is left is too few).
fn moments(samples: &[Vec<f32>]) -> Result<Moments> {
    check_widths("FID", samples)?;
    let rows: Vec<Vec<f64>> = samples
        .iter()
        .map(|v| v.iter().map(|x| f64::from(*x)).collect())
        .collect();
    Moments::of_rows(&rows).map_err(fid_error)
}

fn fid_error(e: gentrack_covariance::CovarianceError) -> TmrError {
    TmrError::Metric {
        metric: "FID",
        reason: e.to_string(),
    }
}

fn unit(v: &[f32]) -> Vec<f32> {
    let n = v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    if n == 0.0 {
        v.to_vec()
    } else {
        v.iter().map(|x| (*x as f64 / n) as f32).collect()
    }
}

/// FID between two sets of latents, each latent first scaled to unit length.
pub fn fid(a: &[Vec<f32>], b: &[Vec<f32>]) -> Result<f64> {
    if let (Some(x), Some(y)) = (a.first(), b.first())
        && x.len() != y.len()
    {
        return Err(TmrError::Metric {
            metric: "FID",
            reason: format!("latents of {} and {} numbers", x.len(), y.len()),
        });
    }
    let norm = |s: &[Vec<f32>]| s.iter().map(|v| unit(v)).collect::<Vec<_>>();
    frechet_distance(&moments(&norm(a))?, &moments(&norm(b))?).map_err(fid_error)
}

/// All four metrics of generated motions: R-Precision, MM-Dist and Diversity from the generated
/// motions' latents and their prompts' text latents, FID against the latents of reference motions.
pub fn semantic_metrics(
    generated: &[Vec<f32>],
    prompts: &[Vec<f32>],
    reference: &[Vec<f32>],
    seed: u64,
) -> Result<SemanticMetrics> {
    Ok(SemanticMetrics {
        r_precision: r_precision(generated, prompts, R_PRECISION_BATCH, seed)?,
        mm_dist: mm_dist(generated, prompts)?,
        fid: fid(generated, reference)?,
        diversity: diversity(generated, DIVERSITY_PAIRS, seed)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gaussian_samples(n: usize, dim: usize, seed: u64) -> Vec<Vec<f32>> {
        let mut noise = Noise::new(seed);
        (0..n)
            .map(|_| (0..dim).map(|_| noise.normal() as f32).collect())
            .collect()
    }

    #[test]
    fn identical_sets_have_zero_fid() {
        let a = gaussian_samples(500, 16, 1);
        let f = fid(&a, &a).unwrap();
        assert!(f.abs() < 1e-6, "{f}");
        // Scale does not matter after unit normalisation.
        let scaled: Vec<Vec<f32>> = a
            .iter()
            .map(|v| v.iter().map(|x| 7.0 * x).collect())
            .collect();
        assert!(fid(&a, &scaled).unwrap() < 1e-6);
        // A different distribution does.
        let shifted: Vec<Vec<f32>> = a
            .iter()
            .map(|v| {
                v.iter()
                    .enumerate()
                    .map(|(d, x)| x + if d == 0 { 2.0 } else { 0.0 })
                    .collect()
            })
            .collect();
        assert!(fid(&a, &shifted).unwrap() > 0.1);
    }

    #[test]
    fn fitted_gaussians_recover_their_parameters() {
        // x = mu + L z: covariance L L^T.
        let l = [[1.0, 0.0], [0.6, 0.8]];
        let mu = [3.0, -1.0];
        let z = gaussian_samples(20_000, 2, 5);
        let x: Vec<Vec<f32>> = z
            .iter()
            .map(|z| {
                (0..2)
                    .map(|i| (mu[i] + l[i][0] * z[0] as f64 + l[i][1] * z[1] as f64) as f32)
                    .collect()
            })
            .collect();
        let g = moments(&x).unwrap();
        let truth = Moments {
            mean: mu.to_vec(),
            cov: gentrack_covariance::faer::Mat::from_fn(2, 2, |i, j| {
                [[1.0, 0.6], [0.6, 1.0]][i][j]
            }),
        };
        for i in 0..2 {
            assert!((g.mean[i] - truth.mean[i]).abs() < 0.03, "{:?}", g.mean);
            for j in 0..2 {
                assert!(
                    (g.cov[(i, j)] - truth.cov[(i, j)]).abs() < 0.04,
                    "{:?}",
                    g.cov
                );
            }
        }
        assert!(frechet_distance(&g, &truth).unwrap() < 0.01);
    }

    #[test]
    fn aligned_latents_retrieve_perfectly_and_random_ones_at_chance() {
        let m = gaussian_samples(32 * 200 + 5, 16, 2);
        let r = r_precision(&m, &m, R_PRECISION_BATCH, 7).unwrap();
        assert_eq!((r.top1, r.top2, r.top3, r.batches), (1.0, 1.0, 1.0, 200));
        assert_eq!(mm_dist(&m, &m).unwrap(), 0.0);

        let t = gaussian_samples(32 * 200, 16, 3);
        let r = r_precision(&m[..32 * 200], &t, R_PRECISION_BATCH, 7).unwrap();
        for (got, k) in [(r.top1, 1.0), (r.top2, 2.0), (r.top3, 3.0)] {
            assert!((got - k / 32.0).abs() < 0.012, "top{k}: {got}");
        }
        // The shuffle is seeded: same seed, same answer.
        assert_eq!(
            r,
            r_precision(&m[..32 * 200], &t, R_PRECISION_BATCH, 7).unwrap()
        );
        assert!(r_precision(&m[..31], &t[..31], R_PRECISION_BATCH, 0).is_err());
    }

    #[test]
    fn mm_dist_and_diversity_are_euclidean_in_raw_latents() {
        let m = vec![vec![0.0f32, 0.0], vec![3.0, 4.0]];
        let t = vec![vec![3.0f32, 4.0], vec![3.0, 4.0]];
        assert_eq!(mm_dist(&m, &t).unwrap(), 2.5);
        // Two latents: every pair is those two, distance 5.
        assert!((diversity(&m, DIVERSITY_PAIRS, 1).unwrap() - 5.0).abs() < 1e-12);
        // Standard normal latents in 64-d: E|x - y| ~ sqrt(2 * 64).
        let g = gaussian_samples(1000, 64, 4);
        let d = diversity(&g, DIVERSITY_PAIRS, 1).unwrap();
        assert!((d - (128.0f64).sqrt()).abs() < 0.4, "{d}");
        assert!(diversity(&g[..1], DIVERSITY_PAIRS, 1).is_err());
    }

    #[test]
    fn semantic_metrics_bundle_the_four() {
        let m = gaussian_samples(64, 8, 8);
        let s = semantic_metrics(&m, &m, &m, 0).unwrap();
        assert_eq!(s.r_precision.top1, 1.0);
        assert_eq!(s.mm_dist, 0.0);
        assert!(s.fid < 1e-6 && s.diversity > 1.0);
    }
}
