//! The execution score (SPEC.md section 5, the paper's method): how far a frozen tracker's
//! execution of a reference fell short of it. The generator's reward is `R = -S_exec`.
//!
//! ```text
//! S_exec = (1 - c) + [e_j]_2 + [e_t / 0.5]_2 + 0.5 [e_d / 0.5]_2 + 2 1[fall],   [x]_2 = min(x, 2)
//! ```
//!
//! The paper names the terms without pinning every choice; these are decided here, once:
//!
//! - Both clips are the evaluation protocol's 30 FPS exports of the same rollout (the reference
//!   as placed on the floor, the execution as simulated); `n` is the shorter length (the export
//!   may miss the reference's last frame, SPEC.md section 6).
//! - `fall` is the fall-only rule's verdict (pelvis-height error above 0.25 m, `gentrack-metrics`),
//!   and `f` its first frame. The **executed span** is frames `0..f` (all `n` without a fall; at
//!   least frame 0): the error terms measure how the robot tracked while it was still tracking,
//!   since what a fallen robot does is already charged by `1 - c` and the fall term.
//! - `c`, completion: `f / n` (1 without a fall).
//! - `e_j`, maximum joint error (rad): per frame the mean over the 29 joints of the wrapped
//!   absolute angle error, then the maximum over the executed span. The per-frame mean keeps one
//!   saturated wrist from deciding the term; the maximum over frames is the paper's "maximum".
//! - `e_t`, mean root-trajectory error (m): the pelvis position error after start-XY alignment
//!   (the execution shifted in x, y so that its first pelvis position lies over the
//!   reference's; height is absolute), averaged over the executed span.
//! - `e_d`, root-displacement error (m): the horizontal distance between the pelvis's
//!   displacement over the executed span in the execution and in the reference.

use gentrack_motion::Clip;
use gentrack_robot::constants::NUM_JOINTS;
use nalgebra::Vector3;

/// The numbers of SPEC.md section 5, cited once.
pub mod weights {
    /// `[x]_2`: every error term saturates at 2.
    pub const CAP: f64 = 2.0;
    /// The root terms are measured in units of 0.5 m.
    pub const ROOT_SCALE_M: f64 = 0.5;
    /// Weight of the root-displacement term.
    pub const DISPLACEMENT: f64 = 0.5;
    /// Weight of the fall indicator.
    pub const FALL: f64 = 2.0;
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ExecScoreError {
    #[error("{what} has no frames")]
    Empty { what: &'static str },
    #[error("frame rates differ: reference {reference} FPS, execution {execution} FPS")]
    FrameRate { reference: f64, execution: f64 },
    #[error("{what}: non-finite value at frame {frame}")]
    NonFinite { what: &'static str, frame: usize },
}

/// One execution's score and its terms.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExecScore {
    /// `c`: share of the reference executed before the fall (1 without one).
    pub completion: f64,
    /// `e_j` (rad).
    pub max_joint_error_rad: f64,
    /// `e_t` (m).
    pub root_traj_error_m: f64,
    /// `e_d` (m).
    pub root_disp_error_m: f64,
    pub fell: bool,
    /// `S_exec`; lower is better, 0 is a perfect execution.
    pub s_exec: f64,
}

/// The mean over the 29 joints of the absolute angle error, wrapped into `[0, pi]`.
pub fn mean_wrapped_joint_error(a: &[f64; NUM_JOINTS], b: &[f64; NUM_JOINTS]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let d = (x - y).rem_euclid(std::f64::consts::TAU);
            d.min(std::f64::consts::TAU - d)
        })
        .sum::<f64>()
        / NUM_JOINTS as f64
}

fn check(what: &'static str, clip: &Clip) -> Result<(), ExecScoreError> {
    if clip.frames() == 0 {
        return Err(ExecScoreError::Empty { what });
    }
    for t in 0..clip.frames() {
        let finite = clip.root_pos[t].iter().all(|v| v.is_finite())
            && clip.joints[t].iter().all(|v| v.is_finite());
        if !finite {
            return Err(ExecScoreError::NonFinite { what, frame: t });
        }
    }
    Ok(())
}

impl ExecScore {
    /// Scores an execution of `reference`; `first_fall_frame` is the fall-only rule's first
    /// failing frame (`None`: it never fell).
    pub fn new(
        reference: &Clip,
        execution: &Clip,
        first_fall_frame: Option<usize>,
    ) -> Result<ExecScore, ExecScoreError> {
        check("reference", reference)?;
        check("execution", execution)?;
        if (reference.fps - execution.fps).abs() > 1e-9 {
            return Err(ExecScoreError::FrameRate {
                reference: reference.fps,
                execution: execution.fps,
            });
        }
        let n = reference.frames().min(execution.frames());
        let fall = first_fall_frame.map(|f| f.min(n));
        let completion = fall.map_or(1.0, |f| f as f64 / n as f64);
        let span = fall.unwrap_or(n).max(1);
        let max_joint_error_rad = (0..span)
            .map(|t| mean_wrapped_joint_error(&execution.joints[t], &reference.joints[t]))
            .fold(0.0, f64::max);
        let flat = |v: Vector3<f64>| Vector3::new(v.x, v.y, 0.0);
        let align = flat(reference.root_pos[0] - execution.root_pos[0]);
        let root_traj_error_m = (0..span)
            .map(|t| (execution.root_pos[t] + align - reference.root_pos[t]).norm())
            .sum::<f64>()
            / span as f64;
        let last = span - 1;
        let moved = |c: &Clip| flat(c.root_pos[last] - c.root_pos[0]);
        let root_disp_error_m = (moved(execution) - moved(reference)).norm();
        let cap = |x: f64| x.min(weights::CAP);
        let fell = fall.is_some();
        let s_exec = (1.0 - completion)
            + cap(max_joint_error_rad)
            + cap(root_traj_error_m / weights::ROOT_SCALE_M)
            + weights::DISPLACEMENT * cap(root_disp_error_m / weights::ROOT_SCALE_M)
            + if fell { weights::FALL } else { 0.0 };
        Ok(ExecScore {
            completion,
            max_joint_error_rad,
            root_traj_error_m,
            root_disp_error_m,
            fell,
            s_exec,
        })
    }

    /// The generator's reward, `-S_exec`.
    pub fn reward(&self) -> f64 {
        -self.s_exec
    }
}

#[cfg(test)]
mod tests;
