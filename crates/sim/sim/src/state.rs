//! The state a simulator reports and is reset to.

use gentrack_motion::Clip;
use gentrack_robot::Kinematics;
use gentrack_robot::constants::{NUM_BODIES, NUM_JOINTS};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Root (pelvis) and joint state of one robot. Velocities are in the world frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    pub root_pos: Vector3<f64>,
    pub root_rot: UnitQuaternion<f64>,
    pub root_lin_vel: Vector3<f64>,
    pub root_ang_vel: Vector3<f64>,
    pub q: [f64; NUM_JOINTS],
    pub qd: [f64; NUM_JOINTS],
}

impl RobotState {
    /// Standing still at a pose.
    pub fn at_rest(root: Isometry3<f64>, q: [f64; NUM_JOINTS]) -> RobotState {
        RobotState {
            root_pos: root.translation.vector,
            root_rot: root.rotation,
            root_lin_vel: Vector3::zeros(),
            root_ang_vel: Vector3::zeros(),
            q,
            qd: [0.0; NUM_JOINTS],
        }
    }

    /// Frame `t` of a reference, with central finite-difference velocities (one-sided at the ends).
    pub fn from_clip(clip: &Clip, t: usize) -> RobotState {
        let n = clip.frames();
        let (a, b) = (t.saturating_sub(1), (t + 1).min(n.saturating_sub(1)));
        let span = (b - a) as f64 / clip.fps;
        let (lin, ang, qd) = if span > 0.0 {
            let dr = clip.root_rot[b] * clip.root_rot[a].inverse();
            let qd = std::array::from_fn(|j| (clip.joints[b][j] - clip.joints[a][j]) / span);
            (
                (clip.root_pos[b] - clip.root_pos[a]) / span,
                dr.scaled_axis() / span,
                qd,
            )
        } else {
            (Vector3::zeros(), Vector3::zeros(), [0.0; NUM_JOINTS])
        };
        RobotState {
            root_pos: clip.root_pos[t],
            root_rot: clip.root_rot[t],
            root_lin_vel: lin,
            root_ang_vel: ang,
            q: clip.joints[t],
            qd,
        }
    }

    pub fn root_pose(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.root_pos), self.root_rot)
    }

    /// World poses of the 30 bodies by forward kinematics.
    pub fn body_poses(&self, kin: &Kinematics) -> [Isometry3<f64>; NUM_BODIES] {
        kin.body_poses(&self.root_pose(), &self.q)
    }
}

/// World pose and velocity of a body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyState {
    pub pose: Isometry3<f64>,
    pub lin_vel: Vector3<f64>,
    pub ang_vel: Vector3<f64>,
}

impl Default for BodyState {
    fn default() -> Self {
        BodyState {
            pose: Isometry3::identity(),
            lin_vel: Vector3::zeros(),
            ang_vel: Vector3::zeros(),
        }
    }
}

/// Ground contact of one robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Contacts {
    /// Left and right foot (ankle-roll link) touch the ground.
    pub feet: [bool; 2],
    /// Normal contact force (N) on each body, summed over its contacts.
    pub body_force: [f64; NUM_BODIES],
}

impl Default for Contacts {
    fn default() -> Self {
        Contacts {
            feet: [false; 2],
            body_force: [0.0; NUM_BODIES],
        }
    }
}
