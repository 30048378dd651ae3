//! The execution score (SPEC.md section 5, the paper's method): how far a frozen tracker's
//! execution of a reference fell short of it. The generator's reward is `R = -S_exec`.
//!
//! ```text
//! S_exec = (1 - c) + [e_j]_2 + [e_t / 0.5]_2 + 0.5 [e_d / 0.5]_2 + 2 1[fall],   [x]_2 = min(x, 2)
//! ```
//!
//! The paper names the terms without pinning every choice; these are decided here, once:
//!
//! - Both clips are the evaluation protocol's complete 30 FPS exports of the same rollout (the
//!   reference as placed on the floor, the execution as simulated, termination off, so every
//!   frame runs); `n` is the shorter length (the export may miss the reference's last frame,
//!   SPEC.md section 6).
//! - `fall` is the paper's Unexpected-Fall rule (`gentrack_metrics::clips`): a collapse of the
//!   pelvis relative to the reference's that lasts, counted only where the reference is upright.
//!   It is not Succ's fall-only rule: a dip the robot recovers from is no fall here, and a
//!   reference that lies down asks for a low pelvis.
//! - `c`, completion: the executed-frame ratio, the fall's first frame over `n` (1 without one).
//! - The error terms are charged over all `n` frames, after a fall as before it: the fallen
//!   robot still is not where the reference is, so every frame spent down grows the terms
//!   towards their caps, and a fall can only cost a rollout, never spare it the error of the
//!   frames it did not track.
//! - `e_j`, maximum joint error (rad): per frame the mean over the 29 joints of the wrapped
//!   absolute angle error, then the maximum over the frames. The per-frame mean keeps one
//!   saturated wrist from deciding the term; the maximum over frames is the paper's "maximum".
//! - `e_t`, mean root-trajectory error (m): the pelvis position error after start-XY alignment
//!   (the execution shifted in x, y so that its first pelvis position lies over the
//!   reference's; height is absolute), averaged over the frames.
//! - `e_d`, root-displacement error (m): the horizontal distance between the pelvis's
//!   displacement from the first frame to the last in the execution and in the reference.

use gentrack_metrics::clips;
use gentrack_motion::Clip;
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
    /// `c`: the executed-frame ratio (1 without a fall).
    pub completion: f64,
    /// `e_j` (rad).
    pub max_joint_error_rad: f64,
    /// `e_t` (m).
    pub root_traj_error_m: f64,
    /// `e_d` (m).
    pub root_disp_error_m: f64,
    /// The unexpected fall's first frame (`None`: it never fell).
    pub fall_frame: Option<usize>,
    /// `S_exec`; lower is better, 0 is a perfect execution.
    pub s_exec: f64,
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
    /// Scores an execution of `reference`.
    pub fn new(reference: &Clip, execution: &Clip) -> Result<ExecScore, ExecScoreError> {
        check("reference", reference)?;
        check("execution", execution)?;
        if (reference.fps - execution.fps).abs() > 1e-9 {
            return Err(ExecScoreError::FrameRate {
                reference: reference.fps,
                execution: execution.fps,
            });
        }
        let n = reference.frames().min(execution.frames());
        let fall_frame = clips::unexpected_fall(reference, execution);
        let completion = clips::completion(fall_frame, n);
        let max_joint_error_rad = (0..n)
            .map(|t| clips::mean_wrapped_joint_error(&execution.joints[t], &reference.joints[t]))
            .fold(0.0, f64::max);
        let flat = |v: Vector3<f64>| Vector3::new(v.x, v.y, 0.0);
        let align = flat(reference.root_pos[0] - execution.root_pos[0]);
        let root_traj_error_m = (0..n)
            .map(|t| (execution.root_pos[t] + align - reference.root_pos[t]).norm())
            .sum::<f64>()
            / n as f64;
        let moved = |c: &Clip| flat(c.root_pos[n - 1] - c.root_pos[0]);
        let root_disp_error_m = (moved(execution) - moved(reference)).norm();
        let cap = |x: f64| x.min(weights::CAP);
        let s_exec = (1.0 - completion)
            + cap(max_joint_error_rad)
            + cap(root_traj_error_m / weights::ROOT_SCALE_M)
            + weights::DISPLACEMENT * cap(root_disp_error_m / weights::ROOT_SCALE_M)
            + if fall_frame.is_some() {
                weights::FALL
            } else {
                0.0
            };
        Ok(ExecScore {
            completion,
            max_joint_error_rad,
            root_traj_error_m,
            root_disp_error_m,
            fall_frame,
            s_exec,
        })
    }

    /// Whether the execution fell (the indicator of the score).
    pub fn fell(&self) -> bool {
        self.fall_frame.is_some()
    }

    /// The generator's reward, `-S_exec`.
    pub fn reward(&self) -> f64 {
        -self.s_exec
    }
}

#[cfg(test)]
mod tests;
