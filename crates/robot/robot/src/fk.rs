//! Forward kinematics: world poses of the 30 bodies from a root pose and 29 joint angles.
//!
//! For body `b` moved by joint `j` with parent `p`:
//! `T_world_b = T_world_p * T_origin_j * Rot(axis_j, q_j)`, and `T_world_pelvis` is the root pose.
//! Bodies are stored parents-first, so one forward pass fills every pose.

use nalgebra::{Isometry3, Point3, Unit, UnitQuaternion, Vector3};

use crate::Model;
use crate::constants::{NUM_BODIES, NUM_JOINTS};

/// Precomputed joint data for fast forward kinematics.
#[derive(Debug, Clone)]
pub struct Kinematics {
    joints: Vec<FkJoint>,
    frames: Vec<(String, usize, Isometry3<f64>)>,
}

#[derive(Debug, Clone)]
struct FkJoint {
    parent: usize,
    child: usize,
    origin: Isometry3<f64>,
    axis: Unit<Vector3<f64>>,
}

impl Kinematics {
    pub fn new(model: &Model) -> Kinematics {
        let joints = model
            .joints
            .iter()
            .map(|j| FkJoint {
                parent: j.parent,
                child: j.child,
                origin: j.origin,
                axis: j.axis,
            })
            .collect();
        let frames = model
            .frames
            .iter()
            .map(|f| (f.name.clone(), f.body, f.offset))
            .collect();
        Kinematics { joints, frames }
    }

    /// World poses of the 30 bodies into `out` (no allocation).
    pub fn body_poses_into(
        &self,
        root: &Isometry3<f64>,
        q: &[f64; NUM_JOINTS],
        out: &mut [Isometry3<f64>; NUM_BODIES],
    ) {
        out[0] = *root;
        for (i, joint) in self.joints.iter().enumerate() {
            let rotation = UnitQuaternion::from_axis_angle(&joint.axis, q[i]);
            out[joint.child] = out[joint.parent] * joint.origin * rotation;
        }
    }

    /// World poses of the 30 bodies.
    pub fn body_poses(
        &self,
        root: &Isometry3<f64>,
        q: &[f64; NUM_JOINTS],
    ) -> [Isometry3<f64>; NUM_BODIES] {
        let mut out = [Isometry3::identity(); NUM_BODIES];
        self.body_poses_into(root, q, &mut out);
        out
    }

    /// World pose of a merged fixed-link frame (e.g. `left_foot_contact_point`), given body poses.
    pub fn frame_pose(
        &self,
        name: &str,
        bodies: &[Isometry3<f64>; NUM_BODIES],
    ) -> Option<Isometry3<f64>> {
        self.frames
            .iter()
            .find(|(n, _, _)| n == name)
            .map(|(_, body, offset)| bodies[*body] * offset)
    }

    /// World positions of the 30 body origins.
    pub fn body_positions(
        &self,
        root: &Isometry3<f64>,
        q: &[f64; NUM_JOINTS],
    ) -> [Point3<f64>; NUM_BODIES] {
        self.body_poses(root, q)
            .map(|p| Point3::from(p.translation.vector))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hand-built two-joint chain whose answer is known without the URDF.
    #[test]
    fn chain_composes_origin_then_rotation() {
        let kin = Kinematics {
            joints: vec![
                FkJoint {
                    parent: 0,
                    child: 1,
                    origin: Isometry3::translation(0.0, 0.0, -1.0),
                    axis: Vector3::y_axis(),
                },
                FkJoint {
                    parent: 1,
                    child: 2,
                    origin: Isometry3::translation(0.0, 0.0, -1.0),
                    axis: Vector3::y_axis(),
                },
            ],
            frames: vec![],
        };
        let mut q = [0.0; NUM_JOINTS];
        q[0] = std::f64::consts::FRAC_PI_2;
        let poses = kin.body_poses(&Isometry3::translation(0.0, 0.0, 3.0), &q);
        // Rotating +90 deg about y turns the second link's -z offset into -x.
        let p2 = poses[2].translation.vector;
        assert!((p2 - Vector3::new(-1.0, 0.0, 2.0)).norm() < 1e-12, "{p2}");
    }
}
