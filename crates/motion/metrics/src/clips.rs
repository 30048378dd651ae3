//! Measures taken on the 30-FPS clips themselves (joint angles, pelvis pose) rather than on the
//! tracked bodies' positions: the wrapped joint error behind E_joint and S_exec's `e_j`, and the
//! paper's auxiliary Completion / Unexpected Fall diagnostics (its metric table).
//!
//! Unexpected Fall is a persistent collapse relative to the reference. The paper pins its gates
//! (the reference's pelvis height and up-axis cosine at least 0.50; low-floor targets excluded;
//! absolute execution height never used) but not what "collapse" and "persistent" are. Decided
//! here, once:
//!
//! - A frame is **eligible** when the reference's pelvis is at least 0.50 m high and its up axis
//!   has a cosine of at least 0.50 with the world's: a robot asked to kneel, lie or roll cannot be
//!   told from one that fell, so such frames never count.
//! - An eligible frame is **collapsed** when the execution's pelvis is more than the fall-only
//!   rule's 0.25 m below the reference's: a height relative to the reference, never absolute.
//! - The **fall** is the first frame from which every frame is eligible and collapsed for
//!   [`unexpected_fall::PERSIST_S`], or up to the clip's end when less is left: a dip the robot
//!   recovers from is no fall (the fall-only rule of Succ counts it).
//! - **Completion** is the executed-frame ratio. Every frame is simulated (termination is off),
//!   so a frame counts as executed until the fall begins: the fall's frame over the frames, 1
//!   without a fall.

use gentrack_motion::Clip;
use gentrack_robot::constants::NUM_JOINTS;
use nalgebra::Vector3;

use crate::protocol;

/// The Unexpected-Fall rule's numbers: the paper's metric table (its two gates), and the
/// persistence it leaves open.
pub mod unexpected_fall {
    /// Lowest reference pelvis height (m) at which a collapse counts.
    pub const MIN_REFERENCE_PELVIS_HEIGHT_M: f64 = 0.50;
    /// Lowest cosine between the reference pelvis's up axis and the world's at which a collapse
    /// counts.
    pub const MIN_REFERENCE_UP_COSINE: f64 = 0.50;
    /// How long (s) a collapse must last to be a fall. Not in the paper: one second is longer
    /// than any stumble the trackers here recover from, and shorter than getting back up.
    pub const PERSIST_S: f64 = 1.0;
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

/// The per-frame mean wrapped joint error summed over the frames both clips have, and that
/// number of frames: a case's share of a frame-micro E_joint.
pub fn joint_error_sum_rad(reference: &Clip, execution: &Clip) -> (f64, usize) {
    let n = reference.frames().min(execution.frames());
    let sum = (0..n)
        .map(|t| mean_wrapped_joint_error(&execution.joints[t], &reference.joints[t]))
        .sum();
    (sum, n)
}

/// The first frame of an unexpected fall (see the module's docs), or `None`.
pub fn unexpected_fall(reference: &Clip, execution: &Clip) -> Option<usize> {
    let n = reference.frames().min(execution.frames());
    let window = ((unexpected_fall::PERSIST_S * reference.fps).round() as usize).max(1);
    let collapsed = |t: usize| {
        let (r, e) = (&reference.root_pos[t], &execution.root_pos[t]);
        let up = (reference.root_rot[t] * Vector3::z()).z;
        r.z >= unexpected_fall::MIN_REFERENCE_PELVIS_HEIGHT_M
            && up >= unexpected_fall::MIN_REFERENCE_UP_COSINE
            && r.z - e.z > protocol::FALL_HEIGHT_ERROR_M
    };
    // The run of collapsed frames ending at the current one.
    let mut run = 0;
    for t in 0..n {
        if collapsed(t) {
            run += 1;
            if run == window {
                return Some(t + 1 - run);
            }
        } else {
            run = 0;
        }
    }
    (run > 0).then(|| n - run)
}

/// The executed-frame ratio of `frames` frames with the unexpected fall `fall`.
pub fn completion(fall: Option<usize>, frames: usize) -> f64 {
    fall.map_or(1.0, |f| f.min(frames) as f64 / frames.max(1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    /// Standing upright at 0.78 m for `n` frames at 30 FPS.
    fn standing(n: usize) -> Clip {
        Clip {
            fps: 30.0,
            root_pos: vec![Vector3::new(0.0, 0.0, 0.78); n],
            root_rot: vec![UnitQuaternion::identity(); n],
            joints: vec![[0.0; NUM_JOINTS]; n],
            scene: Vec::new(),
        }
    }

    fn lowered(clip: &Clip, frames: std::ops::Range<usize>, by: f64) -> Clip {
        let mut c = clip.clone();
        for t in frames {
            c.root_pos[t].z -= by;
        }
        c
    }

    #[test]
    fn a_collapse_that_lasts_is_a_fall_from_its_first_frame() {
        let r = standing(90);
        let fell = lowered(&r, 40..90, 0.5);
        assert_eq!(unexpected_fall(&r, &fell), Some(40));
        assert!((completion(Some(40), 90) - 40.0 / 90.0).abs() < 1e-12);
        // Down for exactly one second in the middle, then up again: still a fall.
        assert_eq!(unexpected_fall(&r, &lowered(&r, 20..50, 0.5)), Some(20));
        // Down in the last frames and never up again before the clip ends: a fall.
        assert_eq!(unexpected_fall(&r, &lowered(&r, 80..90, 0.5)), Some(80));
        assert_eq!(unexpected_fall(&r, &r), None);
        assert_eq!(completion(None, 90), 1.0);
    }

    #[test]
    fn a_dip_the_robot_recovers_from_and_a_shallow_sag_are_no_fall() {
        let r = standing(90);
        // 0.4 s at 0.5 m low, back up: the fall-only rule fails it, this rule does not.
        assert_eq!(unexpected_fall(&r, &lowered(&r, 30..42, 0.5)), None);
        // 20 cm low throughout: within the fall-only threshold.
        assert_eq!(unexpected_fall(&r, &lowered(&r, 0..90, 0.2)), None);
        // Higher than the reference is never a collapse.
        assert_eq!(unexpected_fall(&r, &lowered(&r, 0..90, -0.5)), None);
    }

    #[test]
    fn low_or_tilted_reference_frames_never_count() {
        // The reference lies down (pelvis at 0.3 m) from frame 30: a robot low there is no fall,
        // however long it stays down, and the rule never looks at the execution's own height.
        let mut lying = standing(90);
        lying.root_pos[30..].iter_mut().for_each(|p| p.z = 0.3);
        let down = lowered(&standing(90), 30..90, 0.7);
        assert_eq!(unexpected_fall(&lying, &down), None);
        // A reference bent forward past 60 degrees from upright is excluded alike.
        let mut bent = standing(90);
        let pitch = UnitQuaternion::from_euler_angles(0.0, 1.1, 0.0);
        bent.root_rot.iter_mut().for_each(|q| *q = pitch);
        assert_eq!(unexpected_fall(&bent, &lowered(&bent, 0..90, 0.5)), None);
        // An excluded frame breaks a run: 20 frames down, the reference low for one, 20 more.
        let mut r = standing(41);
        r.root_pos[20].z = 0.4;
        assert_eq!(
            unexpected_fall(&r, &lowered(&standing(41), 0..40, 0.5)),
            None
        );
    }

    #[test]
    fn the_joint_error_wraps_and_sums_over_the_common_frames() {
        let a = [std::f64::consts::PI - 0.05; NUM_JOINTS];
        let b = [-std::f64::consts::PI + 0.05; NUM_JOINTS];
        assert!((mean_wrapped_joint_error(&a, &b) - 0.1).abs() < 1e-12);
        let r = standing(10);
        let mut e = standing(9);
        e.joints.iter_mut().for_each(|q| q[0] = 0.29);
        let (sum, n) = joint_error_sum_rad(&r, &e);
        assert_eq!(n, 9);
        assert!((sum - 9.0 * 0.01).abs() < 1e-12, "{sum}");
    }
}
