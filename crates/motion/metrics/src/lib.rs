//! The tracking metrics of the paper's evaluation protocol (SPEC.md section 6), computed the same
//! way for every tracker, engine and split.
//!
//! A case is a reference and its execution as body-position trajectories of the 14 tracked bodies
//! (pelvis first), both exported at 30 FPS ([`Trajectory::resample`]). [`evaluate`] gives one
//! case's sums; [`Pooled`] adds cases frame-micro: every valid frame of every case weighs the same,
//! failures included.
//!
//! - Fall-only success: a case fails only if its largest pelvis-height error exceeds 0.25 m.
//! - MPJPE: each frame's pelvis translation subtracted from both, mean body error.
//! - E_g: global positions after start-XY alignment (the execution shifted in x, y so that its first
//!   pelvis position lies over the reference's), mean body error.
//! - MPJVE: finite-difference velocities of the pelvis-relative bodies, mean error norm.
//! - RootVelErr: finite-difference pelvis linear velocity, mean error norm.
//!
//! [`clips`] measures what the body positions cannot: the wrapped joint error (E_joint, S_exec's
//! `e_j`) and the Unexpected-Fall rule with the completion it implies.
//!
//! The resampled execution may miss the reference's last frame (a rollout stopped at the last
//! control step before the clip's end lands between 30 FPS samples): one missing endpoint is
//! tolerated, more is an error.

pub mod clips;
pub mod reference;

use gentrack_robot::constants::{NUM_BODIES, TRACKED_BODIES};
use nalgebra::{Isometry3, Point3, Vector3};

/// The numbers of SPEC.md section 6, cited once.
pub mod protocol {
    /// Pelvis height error (m) beyond which a case is a fall.
    pub const FALL_HEIGHT_ERROR_M: f64 = 0.25;
    /// Frame rate both trajectories are exported at before measuring.
    pub const EXPORT_FPS: f64 = gentrack_robot::constants::MOTION_FPS;
    /// Resampled frames the execution may miss at its end.
    pub const TOLERATED_MISSING_FRAMES: usize = 1;
}

/// Tracked bodies per frame.
pub const BODIES: usize = TRACKED_BODIES.len();

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MetricsError {
    #[error("{what}: trajectory has no frames")]
    Empty { what: &'static str },
    #[error("frame rates differ: reference {reference} FPS, execution {execution} FPS")]
    FrameRate { reference: f64, execution: f64 },
    #[error(
        "execution has {execution} frames for a reference of {reference}: at most {} missing at the end is tolerated",
        protocol::TOLERATED_MISSING_FRAMES
    )]
    Length { reference: usize, execution: usize },
    #[error("{what}: non-finite position at frame {frame}")]
    NonFinite { what: &'static str, frame: usize },
}

/// World positions of the 14 tracked bodies (canonical tracked order, pelvis first) per frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub fps: f64,
    pub frames: Vec<[Point3<f64>; BODIES]>,
}

impl Trajectory {
    pub fn new(fps: f64) -> Trajectory {
        Trajectory {
            fps,
            frames: Vec::new(),
        }
    }

    /// Appends a frame from all 30 body poses.
    pub fn push_poses(&mut self, poses: &[Isometry3<f64>; NUM_BODIES]) {
        self.frames
            .push(TRACKED_BODIES.map(|b| Point3::from(poses[b].translation.vector)));
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Duration (s) from the first frame to the last.
    pub fn duration_s(&self) -> f64 {
        self.frames.len().saturating_sub(1) as f64 / self.fps
    }

    /// The trajectory at `fps`, positions linearly interpolated, from time 0 to the last sample
    /// at or before its end.
    pub fn resample(&self, fps: f64) -> Trajectory {
        if self.frames.is_empty() || fps == self.fps {
            return Trajectory {
                fps,
                frames: self.frames.clone(),
            };
        }
        let last = self.frames.len() - 1;
        // A hair of tolerance so that 131.46 s at 50 FPS keeps its 30 FPS sample at 131.46 s.
        let samples = (self.duration_s() * fps + 1e-9).floor() as usize + 1;
        let frames = (0..samples)
            .map(|k| {
                let t = k as f64 / fps * self.fps;
                let i = (t.floor() as usize).min(last);
                let j = (i + 1).min(last);
                let a = t - i as f64;
                std::array::from_fn(|b| {
                    self.frames[i][b] + (self.frames[j][b] - self.frames[i][b]) * a
                })
            })
            .collect();
        Trajectory { fps, frames }
    }

    fn check(&self, what: &'static str) -> Result<(), MetricsError> {
        if self.frames.is_empty() {
            return Err(MetricsError::Empty { what });
        }
        match self
            .frames
            .iter()
            .position(|f| f.iter().any(|p| !p.coords.iter().all(|x| x.is_finite())))
        {
            Some(frame) => Err(MetricsError::NonFinite { what, frame }),
            None => Ok(()),
        }
    }
}

/// One case's measurements: sums over its frames, so that cases pool frame-micro.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct CaseMetrics {
    /// Frames compared (the shorter of the two trajectories).
    pub frames: usize,
    pub fell: bool,
    /// First frame whose pelvis-height error exceeds the fall threshold.
    pub first_fall_frame: Option<usize>,
    pub max_height_error_m: f64,
    /// Sum over frames of the mean body error (m), pelvis-relative.
    pub mpjpe_sum_m: f64,
    /// Sum over frames of the mean body error (m), start-XY aligned.
    pub e_g_sum_m: f64,
    /// Velocity samples (frames - 1) and the sums of their errors (m/s).
    pub velocity_frames: usize,
    pub mpjve_sum_mps: f64,
    pub root_vel_sum_mps: f64,
}

impl CaseMetrics {
    pub fn mpjpe_mm(&self) -> f64 {
        1e3 * self.mpjpe_sum_m / self.frames.max(1) as f64
    }
    pub fn e_g_mm(&self) -> f64 {
        1e3 * self.e_g_sum_m / self.frames.max(1) as f64
    }
    pub fn mpjve_mps(&self) -> f64 {
        self.mpjve_sum_mps / self.velocity_frames.max(1) as f64
    }
    pub fn root_vel_err_mps(&self) -> f64 {
        self.root_vel_sum_mps / self.velocity_frames.max(1) as f64
    }
}

/// Measures one case. Both trajectories must already be at the same frame rate (30 FPS in the
/// protocol).
pub fn evaluate(
    reference: &Trajectory,
    execution: &Trajectory,
) -> Result<CaseMetrics, MetricsError> {
    reference.check("reference")?;
    execution.check("execution")?;
    if (reference.fps - execution.fps).abs() > 1e-9 {
        return Err(MetricsError::FrameRate {
            reference: reference.fps,
            execution: execution.fps,
        });
    }
    let (nr, ne) = (reference.len(), execution.len());
    if ne > nr || nr - ne > protocol::TOLERATED_MISSING_FRAMES {
        return Err(MetricsError::Length {
            reference: nr,
            execution: ne,
        });
    }
    let n = ne;
    let shift = {
        let d = reference.frames[0][0] - execution.frames[0][0];
        Vector3::new(d.x, d.y, 0.0)
    };
    let mut m = CaseMetrics {
        frames: n,
        ..CaseMetrics::default()
    };
    let relative = |f: &[Point3<f64>; BODIES]| f.map(|p| p - f[0]);
    for t in 0..n {
        let (r, e) = (&reference.frames[t], &execution.frames[t]);
        let height = (e[0].z - r[0].z).abs();
        m.max_height_error_m = m.max_height_error_m.max(height);
        if height > protocol::FALL_HEIGHT_ERROR_M && m.first_fall_frame.is_none() {
            m.first_fall_frame = Some(t);
        }
        let (rr, er) = (relative(r), relative(e));
        m.mpjpe_sum_m += mean((0..BODIES).map(|b| (er[b] - rr[b]).norm()));
        m.e_g_sum_m += mean((0..BODIES).map(|b| (e[b] + shift - r[b]).norm()));
        if t > 0 {
            let dt = 1.0 / reference.fps;
            let (rp, ep) = (
                relative(&reference.frames[t - 1]),
                relative(&execution.frames[t - 1]),
            );
            m.mpjve_sum_mps +=
                mean((0..BODIES).map(|b| ((er[b] - ep[b]) - (rr[b] - rp[b])).norm() / dt));
            let rv = (r[0] - reference.frames[t - 1][0]) / dt;
            let ev = (e[0] - execution.frames[t - 1][0]) / dt;
            m.root_vel_sum_mps += (ev - rv).norm();
            m.velocity_frames += 1;
        }
    }
    m.fell = m.first_fall_frame.is_some();
    Ok(m)
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    sum / n.max(1) as f64
}

/// Cases pooled frame-micro (every frame of every case weighs the same, failures included).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Pooled {
    pub cases: usize,
    pub successes: usize,
    frames: usize,
    velocity_frames: usize,
    mpjpe_sum_m: f64,
    e_g_sum_m: f64,
    mpjve_sum_mps: f64,
    root_vel_sum_mps: f64,
}

/// The main table's row.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    pub cases: usize,
    pub frames: usize,
    /// Fall-only success rate (%).
    pub sr_percent: f64,
    pub mpjpe_mm: f64,
    pub e_g_mm: f64,
    pub mpjve_mps: f64,
    pub root_vel_err_mps: f64,
}

impl Pooled {
    pub fn add(&mut self, case: &CaseMetrics) {
        self.merge(&Pooled {
            cases: 1,
            successes: usize::from(!case.fell),
            frames: case.frames,
            velocity_frames: case.velocity_frames,
            mpjpe_sum_m: case.mpjpe_sum_m,
            e_g_sum_m: case.e_g_sum_m,
            mpjve_sum_mps: case.mpjve_sum_mps,
            root_vel_sum_mps: case.root_vel_sum_mps,
        });
    }

    pub fn merge(&mut self, other: &Pooled) {
        self.cases += other.cases;
        self.successes += other.successes;
        self.frames += other.frames;
        self.velocity_frames += other.velocity_frames;
        self.mpjpe_sum_m += other.mpjpe_sum_m;
        self.e_g_sum_m += other.e_g_sum_m;
        self.mpjve_sum_mps += other.mpjve_sum_mps;
        self.root_vel_sum_mps += other.root_vel_sum_mps;
    }

    pub fn summary(&self) -> Summary {
        let f = self.frames.max(1) as f64;
        let v = self.velocity_frames.max(1) as f64;
        Summary {
            cases: self.cases,
            frames: self.frames,
            sr_percent: 100.0 * self.successes as f64 / self.cases.max(1) as f64,
            mpjpe_mm: 1e3 * self.mpjpe_sum_m / f,
            e_g_mm: 1e3 * self.e_g_sum_m / f,
            mpjve_mps: self.mpjve_sum_mps / v,
            root_vel_err_mps: self.root_vel_sum_mps / v,
        }
    }
}

#[cfg(test)]
mod tests;
