//! Leg inverse kinematics: the six joints of one leg that put its ankle-roll link (the sole) at a
//! target position with a target orientation, by damped least squares on the model's own forward
//! kinematics, so a planted foot is planted in the same model the tracker and metrics use.

use nalgebra::{Isometry3, Matrix6, UnitQuaternion, Vector3, Vector6};

use gentrack_robot::Kinematics;
use gentrack_robot::constants::{FOOT_BODIES, JOINTS, NUM_BODIES, NUM_JOINTS};

/// Iterations per solve; a warm start from the previous frame converges in two or three.
const MAX_ITERATIONS: usize = 30;
/// Stop once the pose error is this small (m, and rad for the rotation part).
const TOLERANCE: f64 = 1e-5;
/// Damping: keeps the step bounded near the straight-knee singularity.
const DAMPING: f64 = 1e-3;
/// Largest change of one joint per iteration (rad).
const MAX_STEP_RAD: f64 = 0.2;
/// Kept clear of the hard joint limits (rad), so composed motions pass the validity check.
pub const LIMIT_MARGIN: f64 = 0.02;

/// The leg whose joints start at `6 * side` in canonical order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }

    pub fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }

    /// +1 for left, -1 for right: the sign of this side's lateral offset.
    pub fn sign(self) -> f64 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }

    pub fn word(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// Clamps a joint angle inside its hard limits by [`LIMIT_MARGIN`].
pub fn clamp_joint(j: usize, q: f64) -> f64 {
    q.clamp(
        JOINTS[j].lower + LIMIT_MARGIN,
        JOINTS[j].upper - LIMIT_MARGIN,
    )
}

/// Solves `side`'s six leg joints in `q` (warm-started from their current values) so that the
/// foot body reaches `target` with the pelvis at `root`. Returns the remaining position error (m).
pub fn solve_leg(
    kin: &Kinematics,
    root: &Isometry3<f64>,
    q: &mut [f64; NUM_JOINTS],
    side: Side,
    target: &Isometry3<f64>,
) -> f64 {
    let first = 6 * side.index();
    let foot = FOOT_BODIES[side.index()];
    let mut poses = [Isometry3::identity(); NUM_BODIES];
    let mut err_p = f64::INFINITY;
    for _ in 0..MAX_ITERATIONS {
        kin.body_poses_into(root, q, &mut poses);
        let p = poses[foot].translation.vector;
        let e_p = target.translation.vector - p;
        let e_r = (target.rotation * poses[foot].rotation.inverse()).scaled_axis();
        err_p = e_p.norm();
        if err_p < TOLERANCE && e_r.norm() < TOLERANCE {
            break;
        }
        let mut jac = Matrix6::zeros();
        for k in 0..6 {
            let body = &poses[first + k + 1];
            let axis = body.rotation * Vector3::from(JOINTS[first + k].axis.unit());
            let lever = p - body.translation.vector;
            let lin = axis.cross(&lever);
            for r in 0..3 {
                jac[(r, k)] = lin[r];
                jac[(r + 3, k)] = axis[r];
            }
        }
        let e = Vector6::new(e_p.x, e_p.y, e_p.z, e_r.x, e_r.y, e_r.z);
        let jt = jac.transpose();
        let lhs = jt * jac + Matrix6::identity() * (DAMPING * DAMPING);
        let Some(step) = lhs.cholesky().map(|c| c.solve(&(jt * e))) else {
            break;
        };
        // A bounded step cannot jump to another branch of the solution near a singularity.
        let scale = (MAX_STEP_RAD / step.amax()).min(1.0);
        for k in 0..6 {
            q[first + k] = clamp_joint(first + k, q[first + k] + scale * step[k]);
        }
    }
    kin.body_poses_into(root, q, &mut poses);
    err_p.min((target.translation.vector - poses[foot].translation.vector).norm())
}

/// A sole lying flat on the ground plane, facing `yaw`, its link origin at `(x, y, z)`.
pub fn flat_foot(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Vector3::new(x, y, z).into(),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
    )
}
