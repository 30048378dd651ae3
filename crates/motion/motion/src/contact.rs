//! Ground contact of a generated motion made consistent with its legs: the pelvis lifted out of the
//! ground and moved so that a foot standing on the ground stays where it stands.
//!
//! A generator predicts the pelvis displacement (`dx, dy`) and the legs as separate numbers, so its
//! feet can slide while they carry the weight, which no recorded motion does. Moving the whole
//! robot by a planar offset moves every body by that offset (forward kinematics is equivariant under
//! translation), so the pelvis path that keeps the standing feet still follows from one pass of
//! forward kinematics: at each frame, the feet in contact at that frame and the one before move by
//! some planar displacement, and the pelvis is moved back by their mean from that frame on. Frames
//! with no foot in contact keep the displacement the motion has (flight, swinging both legs).
//!
//! Contact is read as [`gentrack_robot::constants::FOOT_BODIES`]'s origin below
//! [`CONTACT_HEIGHT_M`], the definition the reference diagnostics measure skating by.

use gentrack_robot::constants::FOOT_BODIES;
use gentrack_robot::{Kinematics, Model};
use nalgebra::{Isometry3, Vector2, Vector3};

use crate::MotionError;
use crate::rep38::{self, DX, DY, Motion38, Z};

/// Height (m) of the ankle-roll link origin below which a foot is in contact: a flat foot on the
/// ground holds it at 0.035 (the sole cylinders reach 35 mm below it).
pub const CONTACT_HEIGHT_M: f64 = 0.04;

/// Depth (m) below the ground of the lowest collider of a frame's body poses; 0 when none sinks.
pub fn penetration_depth_m(model: &Model, poses: &[Isometry3<f64>]) -> f64 {
    (-model.lowest_collider_z(poses)).max(0.0)
}

/// The planar slide (m) from one frame to the next of each foot in contact at both, from the feet's
/// positions ([`FOOT_BODIES`] order) at the two frames: what skating measures and what settling
/// undoes.
pub fn standing_slides<'a>(
    before: &'a [Vector3<f64>; 2],
    now: &'a [Vector3<f64>; 2],
    contact_height_m: f64,
) -> impl Iterator<Item = Vector2<f64>> + 'a {
    before
        .iter()
        .zip(now)
        .filter(move |(b, n)| b.z < contact_height_m && n.z < contact_height_m)
        .map(|(b, n)| n.xy() - b.xy())
}

/// The motion with its pelvis raised wherever a collider sinks below the ground (by the depth of
/// the lowest one) and its planar displacement corrected so that feet in contact at two
/// consecutive frames do not slide. Joints and orientation are untouched, so the pelvis-relative
/// motion (what the legs and arms do) is the generator's own.
pub fn settle_on_ground(
    motion: &Motion38,
    model: &Model,
    kin: &Kinematics,
) -> Result<Motion38, MotionError> {
    let clip = rep38::decode(motion)?;
    let mut settled = motion.clone();
    let mut feet = Vec::with_capacity(clip.frames());
    for (t, frame) in settled.data.iter_mut().enumerate() {
        let poses = kin.body_poses(&clip.root_pose(t), &clip.joints[t]);
        let depth = penetration_depth_m(model, &poses);
        frame[Z] += depth;
        feet.push(FOOT_BODIES.map(|b| poses[b].translation.vector + Vector3::z() * depth));
    }
    // The decoded clip is in the canonical frame, where `dx, dy` are the pelvis's own planar
    // displacements, so a correction of the feet's path is one of `dx, dy` directly.
    for t in 1..feet.len() {
        let (mut slide, mut standing) = (Vector2::zeros(), 0usize);
        for s in standing_slides(&feet[t - 1], &feet[t], CONTACT_HEIGHT_M) {
            slide += s;
            standing += 1;
        }
        if standing > 0 {
            slide /= standing as f64;
            settled.data[t][DX] -= slide.x;
            settled.data[t][DY] -= slide.y;
        }
    }
    Ok(settled)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Clip;
    use gentrack_robot::constants::NUM_JOINTS;
    use nalgebra::{UnitQuaternion, Vector3};

    fn model() -> &'static Model {
        crate::g1_model().expect("the G1 model (run deploy/setup.sh)")
    }

    /// Feet positions of every frame by forward kinematics.
    fn feet(m: &Motion38) -> Vec<[Vector3<f64>; 2]> {
        let kin = Kinematics::new(model());
        let clip = rep38::decode(m).unwrap();
        (0..clip.frames())
            .map(|t| {
                let poses = kin.body_poses(&clip.root_pose(t), &clip.joints[t]);
                FOOT_BODIES.map(|b| poses[b].translation.vector)
            })
            .collect()
    }

    /// The default pose standing with its soles on the ground, gliding forward at `speed` m/s
    /// (feet sliding with it) for 30 frames at 30 FPS.
    fn gliding(speed: f64, sink_m: f64) -> Motion38 {
        let model = model();
        let kin = Kinematics::new(model);
        let q = [0.0; NUM_JOINTS];
        let probe = kin.body_poses(
            &nalgebra::Isometry3::from_parts(
                Vector3::new(0.0, 0.0, 1.0).into(),
                UnitQuaternion::identity(),
            ),
            &q,
        );
        let stand = 1.0 - model.lowest_collider_z(&probe) - sink_m;
        let n = 30;
        let clip = Clip {
            fps: 30.0,
            root_pos: (0..n)
                .map(|t| Vector3::new(speed * t as f64 / 30.0, 0.0, stand))
                .collect(),
            root_rot: vec![UnitQuaternion::identity(); n],
            joints: vec![q; n],
            scene: vec![],
        };
        rep38::encode(&clip).0
    }

    #[test]
    fn standing_feet_stop_sliding_and_the_robot_comes_out_of_the_ground() {
        let model = model();
        let kin = Kinematics::new(model);
        let m = gliding(0.5, 0.01);
        let before = feet(&m);
        assert!(
            before.iter().all(|f| f[0].z < CONTACT_HEIGHT_M),
            "{:?}",
            before[0]
        );
        assert!((before[29][0].x - before[0][0].x - 0.5 * 29.0 / 30.0).abs() < 1e-9);

        let settled = settle_on_ground(&m, model, &kin).unwrap();
        let after = feet(&settled);
        for f in &after {
            for (foot, first) in f.iter().zip(&after[0]) {
                assert!((foot.xy() - first.xy()).norm() < 1e-9, "{foot:?} {first:?}");
            }
        }
        let clip = rep38::decode(&settled).unwrap();
        for t in 0..clip.frames() {
            let poses = kin.body_poses(&clip.root_pose(t), &clip.joints[t]);
            assert!(model.lowest_collider_z(&poses).abs() < 1e-9);
        }
        // Joints and orientation are the motion's own.
        for (a, b) in settled.data.iter().zip(&m.data) {
            assert_eq!(a[rep38::R6..], b[rep38::R6..]);
        }
    }

    #[test]
    fn a_motion_in_the_air_keeps_its_path() {
        let model = model();
        let kin = Kinematics::new(model);
        let m = gliding(0.5, -0.2);
        let settled = settle_on_ground(&m, model, &kin).unwrap();
        assert_eq!(settled, m);
    }
}
