//! Sample moments and symmetric spectra of dense data: what the generator's FID (TMR-G1 latents,
//! `gentrack-tmr`) and the gap diagnostic's shared PCA (`gentrack-gap`) are made of.
//!
//! The dense linear algebra is faer's (the workspace's choice for it); nalgebra stays where it
//! fits, in 3-D geometry. Everything is `f64`: covariances of a few hundred `f32` latents lose
//! digits in `f32` that the Frechet distance's difference of traces needs.
//!
//! - [`Moments::of_rows`]: mean and unbiased covariance (`n - 1`, as numpy's `cov` in the usual
//!   FID code) of at least two rows of equal width and finite numbers.
//! - [`Spectrum::of`]: the eigendecomposition of a symmetric matrix (its symmetric part, so
//!   round-off asymmetry of a product does not matter), eigenvalues in decreasing order.
//! - [`sqrt_psd`]: the square root of a positive semi-definite matrix, negative round-off
//!   eigenvalues clamped to 0.
//! - [`frechet_distance`]: `|mu1 - mu2|^2 + tr(S1 + S2 - 2 (S1^1/2 S2 S1^1/2)^1/2)`.
//! - [`principal_axes`]: rows projected on their top principal axes, with each axis's share of the
//!   variance.

use faer::{Mat, Side};

pub use faer;

pub type Result<T> = std::result::Result<T, CovarianceError>;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CovarianceError {
    #[error("{rows} rows: a covariance needs at least 2")]
    TooFewRows { rows: usize },
    #[error("row {row} has {got} numbers, row 0 has {want}")]
    Ragged { row: usize, got: usize, want: usize },
    #[error("row {row}, column {column} is not finite ({value})")]
    NotFinite {
        row: usize,
        column: usize,
        value: f64,
    },
    #[error("a {rows}x{columns} matrix is not square")]
    NotSquare { rows: usize, columns: usize },
    #[error("Gaussians of dimension {a} and {b}")]
    Dimensions { a: usize, b: usize },
    #[error("the symmetric eigensolver did not converge on a {n}x{n} matrix")]
    NoConvergence { n: usize },
}

/// Mean and unbiased covariance of a sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Moments {
    pub mean: Vec<f64>,
    pub cov: Mat<f64>,
}

impl Moments {
    /// The moments of `rows` (one sample per row).
    pub fn of_rows<R: AsRef<[f64]>>(rows: &[R]) -> Result<Moments> {
        let x = matrix(rows)?;
        if rows.len() < 2 {
            return Err(CovarianceError::TooFewRows { rows: rows.len() });
        }
        Ok(Moments::of_matrix(&x).1)
    }

    /// The centred rows of `x` (at least two) and their moments.
    fn of_matrix(x: &Mat<f64>) -> (Mat<f64>, Moments) {
        let (centred, mean) = centre(x);
        let cov = centred.transpose() * &centred * (1.0 / (x.nrows() - 1) as f64);
        (centred, Moments { mean, cov })
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }
}

/// The rows as a matrix, checked for width and finiteness.
fn matrix<R: AsRef<[f64]>>(rows: &[R]) -> Result<Mat<f64>> {
    let want = rows.first().map_or(0, |r| r.as_ref().len());
    for (row, r) in rows.iter().enumerate() {
        let r = r.as_ref();
        if r.len() != want {
            return Err(CovarianceError::Ragged {
                row,
                got: r.len(),
                want,
            });
        }
        if let Some(column) = r.iter().position(|v| !v.is_finite()) {
            return Err(CovarianceError::NotFinite {
                row,
                column,
                value: r[column],
            });
        }
    }
    Ok(Mat::from_fn(rows.len(), want, |i, j| rows[i].as_ref()[j]))
}

/// `x` minus its column means, and the means.
fn centre(x: &Mat<f64>) -> (Mat<f64>, Vec<f64>) {
    let n = x.nrows().max(1) as f64;
    let mean: Vec<f64> = (0..x.ncols())
        .map(|j| (0..x.nrows()).map(|i| x[(i, j)]).sum::<f64>() / n)
        .collect();
    (
        Mat::from_fn(x.nrows(), x.ncols(), |i, j| x[(i, j)] - mean[j]),
        mean,
    )
}

/// The eigendecomposition of a symmetric matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrum {
    /// Eigenvalues, largest first.
    pub values: Vec<f64>,
    /// Unit eigenvectors as columns, in the order of `values`.
    pub vectors: Mat<f64>,
}

impl Spectrum {
    /// The spectrum of `m`'s symmetric part `(m + m^T) / 2`.
    pub fn of(m: &Mat<f64>) -> Result<Spectrum> {
        let n = square(m)?;
        let sym = Mat::from_fn(n, n, |i, j| 0.5 * (m[(i, j)] + m[(j, i)]));
        let eig = sym
            .self_adjoint_eigen(Side::Lower)
            .map_err(|_| CovarianceError::NoConvergence { n })?;
        let s = eig.S().column_vector();
        // faer sorts them increasing; the callers want the principal ones first.
        let order: Vec<usize> = (0..n).rev().collect();
        let u = eig.U();
        Ok(Spectrum {
            values: order.iter().map(|&k| s[k]).collect(),
            vectors: Mat::from_fn(n, n, |i, c| u[(i, order[c])]),
        })
    }
}

fn square(m: &Mat<f64>) -> Result<usize> {
    if m.nrows() != m.ncols() {
        return Err(CovarianceError::NotSquare {
            rows: m.nrows(),
            columns: m.ncols(),
        });
    }
    Ok(m.nrows())
}

/// The square root of a positive semi-definite matrix (eigenvalues clamped at 0).
pub fn sqrt_psd(m: &Mat<f64>) -> Result<Mat<f64>> {
    let spec = Spectrum::of(m)?;
    let n = spec.values.len();
    let root: Vec<f64> = spec.values.iter().map(|l| l.max(0.0).sqrt()).collect();
    let scaled = Mat::from_fn(n, n, |i, c| spec.vectors[(i, c)] * root[c]);
    Ok(&scaled * spec.vectors.transpose())
}

fn trace(m: &Mat<f64>) -> f64 {
    (0..m.nrows().min(m.ncols())).map(|i| m[(i, i)]).sum()
}

/// The Frechet distance between two Gaussians (clamped at 0 against round-off).
pub fn frechet_distance(a: &Moments, b: &Moments) -> Result<f64> {
    if a.dim() != b.dim() || a.cov.nrows() != a.dim() || b.cov.nrows() != b.dim() {
        return Err(CovarianceError::Dimensions {
            a: a.dim(),
            b: b.dim(),
        });
    }
    let s1h = sqrt_psd(&a.cov)?;
    let middle = &s1h * &b.cov * &s1h;
    let tr_sqrt: f64 = Spectrum::of(&middle)?
        .values
        .iter()
        .map(|l| l.max(0.0).sqrt())
        .sum();
    let dm: f64 = a
        .mean
        .iter()
        .zip(&b.mean)
        .map(|(x, y)| (x - y).powi(2))
        .sum();
    Ok((dm + trace(&a.cov) + trace(&b.cov) - 2.0 * tr_sqrt).max(0.0))
}

/// Rows projected on their principal axes.
#[derive(Debug, Clone, PartialEq)]
pub struct Projection {
    /// One per row: its centred coordinates along the first `k` axes (0 past the data's rank).
    pub points: Vec<Vec<f64>>,
    /// Each axis's share of the total variance.
    pub shares: Vec<f64>,
}

/// `rows` (centred on their mean) projected on their top `k` principal axes. Fewer than two rows
/// have no variance: every point is 0, and so is every share.
pub fn principal_axes<R: AsRef<[f64]>>(rows: &[R], k: usize) -> Result<Projection> {
    let x = matrix(rows)?;
    if rows.len() < 2 || x.ncols() == 0 {
        return Ok(Projection {
            points: vec![vec![0.0; k]; rows.len()],
            shares: vec![0.0; k],
        });
    }
    let (centred, moments) = Moments::of_matrix(&x);
    let spec = Spectrum::of(&moments.cov)?;
    let total: f64 = spec.values.iter().map(|v| v.max(0.0)).sum();
    let axes = k.min(spec.values.len());
    let projected = &centred * &spec.vectors;
    let points = (0..rows.len())
        .map(|i| {
            (0..k)
                .map(|c| if c < axes { projected[(i, c)] } else { 0.0 })
                .collect()
        })
        .collect();
    let mut shares: Vec<f64> = spec.values[..axes]
        .iter()
        .map(|v| v.max(0.0) / total.max(f64::MIN_POSITIVE))
        .collect();
    shares.resize(k, 0.0);
    Ok(Projection { points, shares })
}

#[cfg(test)]
mod tests;
