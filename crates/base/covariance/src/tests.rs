use super::*;

/// A fixed pseudo-random stream in [-1, 1) (xorshift64*), so the tests need no generator crate.
fn stream(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed.max(1);
    move || {
        s ^= s >> 12;
        s ^= s << 25;
        s ^= s >> 27;
        let x = s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11;
        x as f64 / (1u64 << 52) as f64 - 1.0
    }
}

fn mat(n: usize, m: usize, v: &[f64]) -> Mat<f64> {
    Mat::from_fn(n, m, |i, j| v[i * m + j])
}

fn max_abs_diff(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
    let mut d: f64 = 0.0;
    for i in 0..a.nrows() {
        for j in 0..a.ncols() {
            d = d.max((a[(i, j)] - b[(i, j)]).abs());
        }
    }
    d
}

#[test]
fn moments_are_the_sample_mean_and_the_unbiased_covariance() {
    let m = Moments::of_rows(&[[1.0, 2.0], [3.0, 6.0], [5.0, 10.0]]).unwrap();
    assert_eq!(m.mean, vec![3.0, 6.0]);
    // Deviations (-2, -4), (0, 0), (2, 4) over n - 1 = 2.
    assert!(max_abs_diff(&m.cov, &mat(2, 2, &[4.0, 8.0, 8.0, 16.0])) < 1e-12);
}

#[test]
fn bad_rows_are_refused_with_where_and_why() {
    assert_eq!(
        Moments::of_rows(&[[1.0, 2.0]]).unwrap_err(),
        CovarianceError::TooFewRows { rows: 1 }
    );
    let ragged: Vec<Vec<f64>> = vec![vec![1.0, 2.0], vec![1.0]];
    assert_eq!(
        Moments::of_rows(&ragged).unwrap_err(),
        CovarianceError::Ragged {
            row: 1,
            got: 1,
            want: 2
        }
    );
    let err = Moments::of_rows(&[[1.0, 2.0], [f64::NAN, 0.0]]).unwrap_err();
    assert!(matches!(
        err,
        CovarianceError::NotFinite {
            row: 1,
            column: 0,
            ..
        }
    ));
    assert_eq!(
        Spectrum::of(&Mat::<f64>::zeros(2, 3)).unwrap_err(),
        CovarianceError::NotSquare {
            rows: 2,
            columns: 3
        }
    );
}

#[test]
fn the_spectrum_agrees_with_nalgebras_and_rebuilds_the_matrix() {
    let n = 40;
    let mut r = stream(7);
    let raw: Vec<f64> = (0..n * n).map(|_| r()).collect();
    // Symmetric, with a spread of positive and negative eigenvalues.
    let a = Mat::from_fn(n, n, |i, j| raw[i * n + j] + raw[j * n + i]);
    let spec = Spectrum::of(&a).unwrap();
    assert!(
        spec.values.windows(2).all(|w| w[0] >= w[1]),
        "largest first"
    );

    let other = nalgebra::SymmetricEigen::new(nalgebra::DMatrix::from_fn(n, n, |i, j| a[(i, j)]));
    let mut want: Vec<f64> = other.eigenvalues.iter().copied().collect();
    want.sort_by(|x, y| y.total_cmp(x));
    for (got, want) in spec.values.iter().zip(&want) {
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
    }
    // U diag(values) U^T = A, and U is orthonormal.
    let scaled = Mat::from_fn(n, n, |i, c| spec.vectors[(i, c)] * spec.values[c]);
    assert!(max_abs_diff(&(&scaled * spec.vectors.transpose()), &a) < 1e-9);
    let eye = Mat::from_fn(n, n, |i, j| f64::from(u8::from(i == j)));
    assert!(max_abs_diff(&(spec.vectors.transpose() * &spec.vectors), &eye) < 1e-9);
}

#[test]
fn the_psd_square_root_squares_back_and_clamps_round_off() {
    let n = 12;
    let mut r = stream(3);
    let b = Mat::from_fn(n, n + 3, |_, _| r());
    let spd = &b * b.transpose();
    let root = sqrt_psd(&spd).unwrap();
    assert!(max_abs_diff(&(&root * &root), &spd) < 1e-10);
    // A tiny negative eigenvalue (round-off of a PSD product) becomes 0, not NaN.
    let nearly = mat(2, 2, &[1.0, 0.0, 0.0, -1e-15]);
    let root = sqrt_psd(&nearly).unwrap();
    assert!((root[(0, 0)] - 1.0).abs() < 1e-12 && root[(1, 1)].abs() < 1e-12);
}

fn gaussian(mean: &[f64], cov: Mat<f64>) -> Moments {
    Moments {
        mean: mean.to_vec(),
        cov,
    }
}

#[test]
fn frechet_distance_of_diagonal_gaussians_is_the_closed_form() {
    // |mu1 - mu2|^2 + sum (sqrt(a) - sqrt(b))^2 for commuting (diagonal) covariances.
    let diag = |d: [f64; 3]| Mat::from_fn(3, 3, |i, j| if i == j { d[i] } else { 0.0 });
    let a = gaussian(&[1.0, 2.0, 0.0], diag([4.0, 1.0, 0.25]));
    let b = gaussian(&[0.0, 2.0, 3.0], diag([1.0, 9.0, 0.25]));
    let want = (1.0 + 9.0) + (2.0f64 - 1.0).powi(2) + (1.0f64 - 3.0).powi(2);
    assert!((frechet_distance(&a, &b).unwrap() - want).abs() < 1e-10);
    assert!(frechet_distance(&a, &a).unwrap().abs() < 1e-10);
    let short = gaussian(&[0.0], diag([1.0, 1.0, 1.0]));
    assert!(frechet_distance(&a, &short).is_err());
}

#[test]
fn frechet_distance_of_non_commuting_covariances_is_the_closed_form() {
    // For 2x2 PSD M: tr sqrt(M) = sqrt(tr M + 2 sqrt(det M)); here M = S1^1/2 S2 S1^1/2, with
    // tr M = tr(S1 S2) and det M = det S1 det S2.
    let (s1, s2) = ([2.0, 0.5, 0.5, 1.0], [1.0, -0.3, -0.3, 3.0]);
    let det = |s: [f64; 4]| s[0] * s[3] - s[1] * s[2];
    let tr_prod = s1[0] * s2[0] + s1[1] * s2[2] + s1[2] * s2[1] + s1[3] * s2[3];
    let (a, b) = (mat(2, 2, &s1), mat(2, 2, &s2));
    assert!(
        max_abs_diff(&(&a * &b), &(&b * &a)) > 0.1,
        "they do not commute"
    );
    let tr_sqrt = (tr_prod + 2.0 * (det(s1) * det(s2)).sqrt()).sqrt();
    let want = 0.25 + 4.0 + (s1[0] + s1[3]) + (s2[0] + s2[3]) - 2.0 * tr_sqrt;
    let got = frechet_distance(&gaussian(&[0.5, -1.0], a), &gaussian(&[0.0, 1.0], b)).unwrap();
    assert!((got - want).abs() < 1e-10, "{got} vs {want}");
}

#[test]
fn principal_axes_find_the_line_the_rows_lie_on() {
    let rows: Vec<Vec<f64>> = (0..40)
        .map(|i| {
            let s = f64::from(i) * 0.1;
            vec![s, 2.0 * s, -s + 1e-4 * (f64::from(i) * 1.7).sin()]
        })
        .collect();
    let p = principal_axes(&rows, 2).unwrap();
    assert!(p.shares[0] > 0.999 && p.shares[1] < 1e-3, "{:?}", p.shares);
    // Along the line distances are kept: |row_i - row_j| = |p_i - p_j| on the first axis.
    let d_rows = (rows[30][0] - rows[10][0]) * 6f64.sqrt();
    assert!(((p.points[30][0] - p.points[10][0]).abs() - d_rows).abs() < 1e-3);
    // The projections are centred.
    assert!(p.points.iter().map(|q| q[0]).sum::<f64>().abs() < 1e-9);
    // More axes than columns: the extra coordinates and shares are 0.
    let wide = principal_axes(&rows, 5).unwrap();
    assert_eq!(wide.points[0].len(), 5);
    assert_eq!(&wide.shares[3..], &[0.0, 0.0]);
    assert!((wide.shares.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    // One row has no variance; none has no points.
    assert_eq!(
        principal_axes(&rows[..1], 2).unwrap().points,
        vec![vec![0.0; 2]]
    );
    assert!(
        principal_axes::<Vec<f64>>(&[], 2)
            .unwrap()
            .points
            .is_empty()
    );
}
