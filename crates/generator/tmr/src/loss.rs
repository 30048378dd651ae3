//! The contrastive loss: symmetric InfoNCE over in-batch pairs with near-duplicate filtering.
//!
//! For `B` pairs with unit-normalised motion latents `m_i` and text latents `t_j`, logits
//! `s_ij = m_i . t_j / tau`, and a keep mask `k_ij` that is 1 on the diagonal and, off it, 1 unless
//! the two *sentence embeddings* `e_i, e_j` are more than `threshold` cosine-similar:
//!
//! ```text
//! L_m2t = -1/B sum_i log( exp(s_ii) / sum_j k_ij exp(s_ij) )
//! L_t2m = -1/B sum_j log( exp(s_jj) / sum_i k_ij exp(s_ij) )
//! L = (L_m2t + L_t2m) / 2
//! ```
//! A filtered entry is replaced by a `-1e4` logit (an exact 0 after `exp` in f32), so it neither
//! enters a denominator nor receives a gradient: two motions whose captions say the same thing are
//! not pushed apart (TMR, Petrovich et al. 2023, section 3.3; SPEC.md section 6).

use candle_core::{D, DType, Device, Tensor};

use crate::Result;

/// The logit a filtered entry gets.
pub(crate) const FILTERED_LOGIT: f64 = -1e4;

/// Cosine similarity of two vectors (0 when either is zero).
pub fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum();
    let na: f64 = a.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    if na == 0.0 || nb == 0.0 {
        0.0
    } else {
        dot / (na * nb)
    }
}

/// `keep[i][j]`: whether pair `j` stays a negative of pair `i` (always true on the diagonal).
pub fn keep_mask(text_embs: &[&[f32]], threshold: f64) -> Vec<Vec<bool>> {
    (0..text_embs.len())
        .map(|i| {
            (0..text_embs.len())
                .map(|j| i == j || cosine(text_embs[i], text_embs[j]) <= threshold)
                .collect()
        })
        .collect()
}

/// The mask as a (B, B) f32 tensor of 0/1.
pub fn keep_tensor(keep: &[Vec<bool>], device: &Device) -> Result<Tensor> {
    let b = keep.len();
    let flat: Vec<f32> = keep
        .iter()
        .flat_map(|r| r.iter().map(|k| if *k { 1.0 } else { 0.0 }))
        .collect();
    Ok(Tensor::from_vec(flat, (b, b), device)?)
}

fn unit_rows(x: &Tensor) -> Result<Tensor> {
    let norm = (x.sqr()?.sum_keepdim(D::Minus1)? + 1e-12)?.sqrt()?;
    Ok(x.broadcast_div(&norm)?)
}

/// Symmetric InfoNCE of (B, latent) motion and text latents (raw; normalised here).
pub fn info_nce(motion: &Tensor, text: &Tensor, keep: &Tensor, temperature: f64) -> Result<Tensor> {
    let logits = (unit_rows(motion)?.matmul(&unit_rows(text)?.t()?)? / temperature)?;
    info_nce_logits(&logits, keep)
}

/// Symmetric InfoNCE of a (B, B) logit matrix whose diagonal holds the positives.
pub fn info_nce_logits(logits: &Tensor, keep: &Tensor) -> Result<Tensor> {
    let b = logits.dim(0)?;
    // k * s + (1 - k) * FILTERED_LOGIT: exactly s where kept, FILTERED_LOGIT (no gradient) elsewhere.
    let filtered = (logits.mul(keep)? + keep.affine(-FILTERED_LOGIT, FILTERED_LOGIT)?)?;
    let targets = Tensor::arange(0u32, b as u32, logits.device())?;
    let m2t = candle_nn::loss::cross_entropy(&filtered, &targets)?;
    let t2m = candle_nn::loss::cross_entropy(&filtered.t()?.contiguous()?, &targets)?;
    Ok(((m2t + t2m)? * 0.5)?.to_dtype(DType::F32)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    fn unit(v: &[f32]) -> Vec<f32> {
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter().map(|x| x / n).collect()
    }

    #[test]
    fn near_duplicate_texts_are_masked_both_ways_and_the_diagonal_never() {
        let a = unit(&[1.0, 0.0, 0.0, 0.2]);
        let b = unit(&[1.0, 0.1, 0.0, 0.25]); // cos(a, b) ~ 0.995
        let c = unit(&[0.0, 1.0, 0.0, 0.0]);
        let d = unit(&[0.79, (1.0f32 - 0.79 * 0.79).sqrt(), 0.0, 0.0]); // cos(d, [1,0,0,0]) = 0.79
        let e = [1.0f32, 0.0, 0.0, 0.0];
        let f = unit(&[0.81, (1.0f32 - 0.81 * 0.81).sqrt(), 0.0, 0.0]); // cos(f, e) = 0.81
        assert!(cosine(&a, &b) > 0.99);
        let keep = keep_mask(&[&a, &b, &c, &d, &e, &f], 0.8);
        assert!(!keep[0][1] && !keep[1][0], "near-duplicates filtered");
        for (i, row) in keep.iter().enumerate() {
            assert!(row[i], "diagonal kept");
        }
        assert!(keep[0][2] && keep[2][0] && keep[1][2]);
        // 0.79 <= 0.8: still a negative.
        assert!((cosine(&d, &e) - 0.79).abs() < 1e-6 && keep[3][4] && keep[4][3]);
        // 0.81 > 0.8: filtered.
        assert!((cosine(&f, &e) - 0.81).abs() < 1e-6 && !keep[4][5] && !keep[5][4]);
    }

    #[test]
    fn a_filtered_pair_gets_no_gradient_and_leaves_the_denominator() {
        // Pairs 0 and 1 have near-identical captions; their cross logit is high (similar motions).
        let s: [[f32; 3]; 3] = [[8.0, 7.5, -1.0], [7.0, 9.0, 0.5], [-2.0, 1.0, 6.0]];
        let logits = Var::from_slice(&s.concat(), (3, 3), &Device::Cpu).unwrap();
        let mut keep = vec![vec![true; 3]; 3];
        keep[0][1] = false;
        keep[1][0] = false;
        let kt = keep_tensor(&keep, &Device::Cpu).unwrap();
        let loss = info_nce_logits(logits.as_tensor(), &kt).unwrap();
        let grads = loss.backward().unwrap();
        let g: Vec<Vec<f32>> = grads.get(logits.as_tensor()).unwrap().to_vec2().unwrap();
        assert_eq!(g[0][1], 0.0, "the masked logit gets no gradient");
        assert_eq!(g[1][0], 0.0);
        assert!(
            g[0][2] > 0.0 && g[2][1] > 0.0,
            "kept negatives are pushed down: {g:?}"
        );
        assert!(g[0][0] < 0.0, "positives are pulled up");

        // The value: the masked entry is out of both denominators, computed by hand in f64.
        let lse = |xs: &[f64]| xs.iter().map(|x| x.exp()).sum::<f64>().ln();
        let s64 = s.map(|r| r.map(f64::from));
        let kept_row =
            |i: usize| -> Vec<f64> { (0..3).filter(|&j| keep[i][j]).map(|j| s64[i][j]).collect() };
        let kept_col =
            |j: usize| -> Vec<f64> { (0..3).filter(|&i| keep[i][j]).map(|i| s64[i][j]).collect() };
        let m2t: f64 = (0..3).map(|i| lse(&kept_row(i)) - s64[i][i]).sum::<f64>() / 3.0;
        let t2m: f64 = (0..3).map(|j| lse(&kept_col(j)) - s64[j][j]).sum::<f64>() / 3.0;
        let want = 0.5 * (m2t + t2m);
        let got = loss.to_scalar::<f32>().unwrap() as f64;
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");

        // Without filtering the same batch costs more, and the pair is pushed apart.
        let all = keep_tensor(&vec![vec![true; 3]; 3], &Device::Cpu).unwrap();
        let unfiltered = info_nce_logits(logits.as_tensor(), &all).unwrap();
        assert!(unfiltered.to_scalar::<f32>().unwrap() > got as f32 + 0.1);
        let g = unfiltered.backward().unwrap();
        let g: Vec<Vec<f32>> = g.get(logits.as_tensor()).unwrap().to_vec2().unwrap();
        assert!(g[0][1] > 0.05, "the pair is pushed apart: {g:?}");
    }

    #[test]
    fn info_nce_of_latents_uses_their_cosines_over_the_temperature() {
        let m = Tensor::from_vec(vec![2.0f32, 0.0, 0.0, 3.0], (2, 2), &Device::Cpu).unwrap();
        let t = Tensor::from_vec(vec![5.0f32, 0.0, 1.0, 1.0], (2, 2), &Device::Cpu).unwrap();
        let keep = keep_tensor(&vec![vec![true; 2]; 2], &Device::Cpu).unwrap();
        let got = info_nce(&m, &t, &keep, 0.1)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap() as f64;
        // cosines: m0.t0 = 1, m0.t1 = 1/sqrt2, m1.t0 = 0, m1.t1 = 1/sqrt2.
        let c = std::f64::consts::FRAC_1_SQRT_2;
        let s = [[10.0, 10.0 * c], [0.0, 10.0 * c]];
        let lse = |a: f64, b: f64| (a.exp() + b.exp()).ln();
        let m2t = (lse(s[0][0], s[0][1]) - s[0][0] + lse(s[1][0], s[1][1]) - s[1][1]) / 2.0;
        let t2m = (lse(s[0][0], s[1][0]) - s[0][0] + lse(s[0][1], s[1][1]) - s[1][1]) / 2.0;
        assert!((got - 0.5 * (m2t + t2m)).abs() < 1e-4, "{got}");
    }
}
