//! The reference-execution gap diagnostic (the paper's gap figure): what physics changes when a
//! tracker executes a reference.
//!
//! Each executed reference is cut into paired windows ([`WINDOW_S`] long, every [`STRIDE_S`]),
//! the reference's and the execution's over the same frames, up to the execution's first fall
//! (after it the two are no longer the same motion). Then:
//!
//! - a **shared PCA**: both sides' windows in one basis (the top two principal axes of all of
//!   them together), so a gap shows as two clouds apart; a window's vector is its pelvis height
//!   and 29 joint angles at [`PCA_SAMPLES`] evenly spaced frames;
//! - **densities** of five per-window statistics, reference against execution:
//!   jerk (m/s^3) and foot skating (m/s) as `gentrack_metrics::reference` defines them (the
//!   pelvis-relative tracked bodies' third difference; the horizontal speed of a foot in
//!   contact), root height (the mean pelvis height, m), foot clearance (how high the feet lift:
//!   each ankle-roll origin's highest point in the window above its flat-foot height
//!   [`FLAT_FOOT_HEIGHT_M`], the mean of the two feet, m) and peak root speed (the largest planar
//!   pelvis speed between consecutive frames, m/s).

use gentrack_metrics::reference::{ReferenceConfig, reference_quality};
use gentrack_motion::Clip;
use gentrack_robot::constants::{FOOT_BODIES, NUM_JOINTS};
use gentrack_robot::{Kinematics, Model};
use nalgebra::{Isometry3, Translation3};

/// Length of a window (s).
pub const WINDOW_S: f64 = 1.0;
/// Start-to-start distance of consecutive windows (s).
pub const STRIDE_S: f64 = 0.5;
/// Frames of a window that enter its PCA vector.
pub const PCA_SAMPLES: usize = 5;
/// Height of the ankle-roll link origin over the ground with the sole flat (m; see
/// `gentrack_metrics::reference`).
pub const FLAT_FOOT_HEIGHT_M: f64 = 0.035;
/// Bins of each density.
pub const BINS: usize = 24;

#[derive(Debug, thiserror::Error)]
pub enum GapError {
    #[error("pair {pair}: {reason}")]
    Pair { pair: usize, reason: String },
    #[error("no window: every pair's executed span is shorter than {WINDOW_S} s")]
    NoWindow,
    #[error("the PCA of the windows: {0}")]
    Pca(#[from] gentrack_covariance::CovarianceError),
}

/// A reference and its execution, frame for frame at one rate.
#[derive(Debug, Clone)]
pub struct Pair {
    pub reference: Clip,
    pub execution: Clip,
    /// Frames executed: before an unexpected fall (`gentrack_metrics::clips`), all of them
    /// without one.
    pub executed_frames: usize,
}

/// The five statistics of one window.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct WindowStats {
    pub jerk_mps3: f64,
    pub foot_skate_mps: f64,
    pub root_height_m: f64,
    pub foot_clearance_m: f64,
    pub peak_root_speed_mps: f64,
}

/// A statistic: its name, its unit and how to read it from a window's.
pub type Statistic = (&'static str, &'static str, fn(&WindowStats) -> f64);

/// The statistics, in the order the figure shows them.
pub const STATISTICS: [Statistic; 5] = [
    ("jerk", "m/s^3", |s| s.jerk_mps3),
    ("foot skating", "m/s", |s| s.foot_skate_mps),
    ("root height", "m", |s| s.root_height_m),
    ("foot clearance", "m", |s| s.foot_clearance_m),
    ("peak root speed", "m/s", |s| s.peak_root_speed_mps),
];

/// One statistic, reference against execution.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StatisticGap {
    pub name: String,
    pub unit: String,
    pub reference_mean: f64,
    pub execution_mean: f64,
    /// `(bin centre, density)`, both sides over one range.
    pub reference_density: Vec<(f64, f64)>,
    pub execution_density: Vec<(f64, f64)>,
}

/// The diagnostic over a set of pairs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GapReport {
    pub pairs: usize,
    pub windows: usize,
    /// Share of the windows' variance along the two principal axes.
    pub explained_variance: [f64; 2],
    pub reference_pca: Vec<[f64; 2]>,
    pub execution_pca: Vec<[f64; 2]>,
    /// Mean distance between a reference window and its execution in the PCA plane, over the
    /// mean distance of the reference windows from their centroid.
    pub relative_pca_gap: f64,
    pub statistics: Vec<StatisticGap>,
}

/// The statistics of `clip` (a window).
pub fn window_stats(clip: &Clip, model: &Model, kin: &Kinematics) -> Result<WindowStats, String> {
    let q =
        reference_quality(clip, model, &ReferenceConfig::default()).map_err(|e| e.to_string())?;
    let n = clip.frames();
    let root_height_m = clip.root_pos.iter().map(|p| p.z).sum::<f64>() / n as f64;
    let mut highest = [f64::NEG_INFINITY; 2];
    for t in 0..n {
        let root = Isometry3::from_parts(Translation3::from(clip.root_pos[t]), clip.root_rot[t]);
        let bodies = kin.body_positions(&root, &clip.joints[t]);
        for (k, b) in FOOT_BODIES.iter().enumerate() {
            highest[k] = highest[k].max(bodies[*b].z);
        }
    }
    let foot_clearance_m = 0.5 * (highest[0] + highest[1]) - FLAT_FOOT_HEIGHT_M;
    let peak_root_speed_mps = clip
        .root_pos
        .windows(2)
        .map(|w| (w[1] - w[0]).xy().norm() * clip.fps)
        .fold(0.0, f64::max);
    Ok(WindowStats {
        jerk_mps3: q.jerk_mps3,
        foot_skate_mps: q.foot_skate_mps,
        root_height_m,
        foot_clearance_m,
        peak_root_speed_mps,
    })
}

/// A window's PCA vector: pelvis height and joint angles at [`PCA_SAMPLES`] spaced frames.
fn pca_vector(clip: &Clip) -> Vec<f64> {
    let n = clip.frames();
    let mut v = Vec::with_capacity(PCA_SAMPLES * (NUM_JOINTS + 1));
    for k in 0..PCA_SAMPLES {
        let t = k * (n - 1) / (PCA_SAMPLES - 1).max(1);
        v.push(clip.root_pos[t].z);
        v.extend_from_slice(&clip.joints[t]);
    }
    v
}

/// Projections of `rows` onto their top two principal axes, and each axis's share of the
/// variance.
pub fn pca2(rows: &[Vec<f64>]) -> Result<(Vec<[f64; 2]>, [f64; 2]), GapError> {
    let p = gentrack_covariance::principal_axes(rows, 2)?;
    let points = p.points.iter().map(|q| [q[0], q[1]]).collect();
    Ok((points, [p.shares[0], p.shares[1]]))
}

/// A normalised histogram of `values` over `[lo, hi]`: `(bin centre, density)`, integrating to
/// 1 over the range (values outside it fall in the end bins).
pub fn density(values: &[f64], lo: f64, hi: f64, bins: usize) -> Vec<(f64, f64)> {
    let width = ((hi - lo) / bins as f64).max(f64::MIN_POSITIVE);
    let mut counts = vec![0usize; bins];
    for v in values.iter().filter(|v| v.is_finite()) {
        let k = (((v - lo) / width).floor().max(0.0) as usize).min(bins - 1);
        counts[k] += 1;
    }
    let n = counts.iter().sum::<usize>().max(1) as f64;
    counts
        .iter()
        .enumerate()
        .map(|(k, c)| (lo + (k as f64 + 0.5) * width, *c as f64 / (n * width)))
        .collect()
}

/// The diagnostic over `pairs`.
pub fn gap(pairs: &[Pair], model: &Model) -> Result<GapReport, GapError> {
    let kin = Kinematics::new(model);
    let (mut ref_stats, mut exec_stats) = (Vec::new(), Vec::new());
    let (mut ref_rows, mut exec_rows) = (Vec::new(), Vec::new());
    for (i, p) in pairs.iter().enumerate() {
        let bad = |reason: String| GapError::Pair { pair: i, reason };
        if (p.reference.fps - p.execution.fps).abs() > 1e-9 {
            return Err(bad(format!(
                "reference at {} fps, execution at {} fps",
                p.reference.fps, p.execution.fps
            )));
        }
        let frames = p
            .executed_frames
            .min(p.reference.frames())
            .min(p.execution.frames());
        let window = (WINDOW_S * p.reference.fps).round() as usize;
        let stride = ((STRIDE_S * p.reference.fps).round() as usize).max(1);
        let mut start = 0;
        while start + window <= frames {
            let (r, e) = (
                p.reference.window(start, start + window),
                p.execution.window(start, start + window),
            );
            ref_stats.push(window_stats(&r, model, &kin).map_err(bad)?);
            exec_stats.push(window_stats(&e, model, &kin).map_err(bad)?);
            ref_rows.push(pca_vector(&r));
            exec_rows.push(pca_vector(&e));
            start += stride;
        }
    }
    let windows = ref_rows.len();
    if windows == 0 {
        return Err(GapError::NoWindow);
    }
    let all: Vec<Vec<f64>> = ref_rows.into_iter().chain(exec_rows).collect();
    let (points, explained_variance) = pca2(&all)?;
    let (reference_pca, execution_pca) = (points[..windows].to_vec(), points[windows..].to_vec());
    let dist = |a: &[f64; 2], b: &[f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let centre = [
        reference_pca.iter().map(|p| p[0]).sum::<f64>() / windows as f64,
        reference_pca.iter().map(|p| p[1]).sum::<f64>() / windows as f64,
    ];
    let spread = reference_pca.iter().map(|p| dist(p, &centre)).sum::<f64>() / windows as f64;
    let paired = reference_pca
        .iter()
        .zip(&execution_pca)
        .map(|(a, b)| dist(a, b))
        .sum::<f64>()
        / windows as f64;
    let statistics = STATISTICS
        .iter()
        .map(|(name, unit, read)| {
            let r: Vec<f64> = ref_stats.iter().map(read).collect();
            let e: Vec<f64> = exec_stats.iter().map(read).collect();
            let (lo, hi) = r
                .iter()
                .chain(&e)
                .filter(|v| v.is_finite())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                    (a.min(*v), b.max(*v))
                });
            let hi = if hi > lo { hi } else { lo + 1e-9 };
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            StatisticGap {
                name: (*name).into(),
                unit: (*unit).into(),
                reference_mean: mean(&r),
                execution_mean: mean(&e),
                reference_density: density(&r, lo, hi, BINS),
                execution_density: density(&e, lo, hi, BINS),
            }
        })
        .collect();
    Ok(GapReport {
        pairs: pairs.len(),
        windows,
        explained_variance,
        reference_pca,
        execution_pca,
        relative_pca_gap: paired / spread.max(f64::MIN_POSITIVE),
        statistics,
    })
}

#[cfg(test)]
mod tests;
