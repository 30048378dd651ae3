//! Agreement between forward kinematics and the body poses a motion file recorded.
//!
//! The registry's npz files store, beside root pose and joint angles, the world pose of every body
//! for every frame (`body_pos_w`, `body_quat_w` wxyz), computed by the simulator that produced them.
//! Running our kinematics on the file's root pose and joints and comparing is a test of the robot
//! model against independent data, and of the importer's joint order.

use std::path::{Path, PathBuf};

use gentrack_npz::Npz;
use gentrack_robot::Kinematics;
use gentrack_robot::constants::{BODY_NAMES, NUM_BODIES};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::Format;
use super::npz::{body_columns, read_npz};
use crate::MotionError;

/// How well FK reproduces a file's recorded body poses, over every frame and shared body.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FkAgreement {
    pub file: PathBuf,
    pub format: Format,
    pub frames: usize,
    /// Bodies of the model that the file also records.
    pub bodies_compared: usize,
    pub worst_position_m: f64,
    pub mean_position_m: f64,
    pub worst_rotation_rad: f64,
    /// The body where the worst position error occurred.
    pub worst_body: String,
    /// Worst position error (m) of each compared body, in model body order.
    pub per_body_worst_m: Vec<(String, f64)>,
}

/// Compares FK of the file's root pose and joints with its recorded `body_pos_w`/`body_quat_w`.
pub fn fk_agreement(
    path: &Path,
    format: Format,
    kin: &Kinematics,
) -> Result<FkAgreement, MotionError> {
    let npz = Npz::read(path)?;
    let (clip, format) = read_npz(&npz, format)?;
    let (shape, pos) = npz.f64_array("body_pos_w", &[Some(clip.frames()), None, Some(3)])?;
    let (_, quat) = npz.f64_array(
        "body_quat_w",
        &[Some(clip.frames()), Some(shape[1]), Some(4)],
    )?;
    let nb = shape[1];
    // Named bodies (holosoma) match by name and may include extra links; unnamed files store exactly
    // the 30 bodies in the format's order.
    let pairs: Vec<(usize, usize)> = if npz.contains("body_names") {
        let names = npz.strings("body_names")?;
        BODY_NAMES
            .iter()
            .enumerate()
            .filter_map(|(ours, n)| {
                names
                    .iter()
                    .position(|m| m == n)
                    .map(|theirs| (ours, theirs))
            })
            .collect()
    } else if nb == NUM_BODIES {
        body_columns(format)
            .iter()
            .enumerate()
            .map(|(ours, &theirs)| (ours, theirs))
            .collect()
    } else {
        return Err(MotionError::field(
            path,
            "body_pos_w",
            format!("{nb} unnamed bodies; expected the G1's 30"),
        ));
    };
    let (mut worst, mut sum, mut worst_rot, mut worst_body) = (0.0_f64, 0.0, 0.0_f64, 0);
    let mut per_body = vec![0.0_f64; pairs.len()];
    for t in 0..clip.frames() {
        let poses = kin.body_poses(&clip.root_pose(t), &clip.joints[t]);
        for (k, &(ours, theirs)) in pairs.iter().enumerate() {
            let o = (t * nb + theirs) * 3;
            let err = (poses[ours].translation.vector
                - Vector3::new(pos[o], pos[o + 1], pos[o + 2]))
            .norm();
            sum += err;
            per_body[k] = per_body[k].max(err);
            if err > worst {
                (worst, worst_body) = (err, ours);
            }
            let q = (t * nb + theirs) * 4;
            let recorded = UnitQuaternion::from_quaternion(Quaternion::new(
                quat[q],
                quat[q + 1],
                quat[q + 2],
                quat[q + 3],
            ));
            worst_rot = worst_rot.max(poses[ours].rotation.angle_to(&recorded));
        }
    }
    Ok(FkAgreement {
        file: path.to_owned(),
        format,
        frames: clip.frames(),
        bodies_compared: pairs.len(),
        worst_position_m: worst,
        mean_position_m: sum / (clip.frames() * pairs.len()).max(1) as f64,
        worst_rotation_rad: worst_rot,
        worst_body: BODY_NAMES[worst_body].to_owned(),
        per_body_worst_m: pairs
            .iter()
            .zip(per_body)
            .map(|(&(ours, _), e)| (BODY_NAMES[ours].to_owned(), e))
            .collect(),
    })
}
