//! The scene MuJoCo simulates: holosoma's `g1_29dof.xml` on a flat floor, and where each of
//! GenTrack's 29 joints and 30 bodies lives inside the compiled model.
//!
//! The registry MJCF is not loadable as it stands: its visual geoms name STL meshes that the wheel
//! members GenTrack unpacks do not include, and its foot contact pairs name a geom `floor` that
//! only holosoma's scene files define. [`compile`] therefore edits the parsed specification before
//! compiling it: it discards the visual-only elements (every body carries an explicit inertial, so
//! masses do not change), adds a plane named `floor` at z = 0 whose friction is the configured
//! one (it wins over the robot's geoms by priority, and the foot pairs get it too), and sets the
//! physics step. Everything physical that the file says stays as written: armature, joint
//! frictionloss and limits, collision capsules, the 4-bar ankle tendon limits.
//!
//! [`Layout`] then resolves names once (the canonical order of
//! [`gentrack_robot::constants::JOINTS`] and [`BODY_NAMES`]) into qpos/qvel addresses and body
//! ids, so stepping never looks a name up.

use std::path::Path;

use gentrack_robot::constants::{BODY_NAMES, JOINTS, NUM_BODIES, NUM_JOINTS};
use gentrack_sim::{SimConfig, SimError};
use mujoco_rs::prelude::*;

use crate::ENGINE_NAME;

/// Registry package and member of the robot description.
pub const MJCF_PACKAGE: &str = "holosoma";
pub const MJCF_MEMBER: &str = "holosoma/data/robots/g1/g1_29dof.xml";
/// Name of the floor geom: the one the MJCF's foot contact pairs refer to.
pub const FLOOR_GEOM: &str = "floor";

fn build_error(path: &Path, reason: impl Into<String>) -> SimError {
    SimError::Build {
        engine: ENGINE_NAME,
        source_file: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Parses the MJCF at `path`, puts it on a floor with `cfg`'s friction and step, and compiles it.
pub fn compile(path: &Path, cfg: &SimConfig) -> Result<MjModel, SimError> {
    let mut spec = MjSpec::from_xml(path).map_err(|e| build_error(path, e.to_string()))?;
    spec.discard_visual()
        .map_err(|e| build_error(path, format!("discarding visual elements: {e}")))?;

    spec.option_mut().timestep = cfg.physics_dt;
    // The plane is infinite for collisions; the size only matters to a viewer.
    let floor = spec
        .world_body_mut()
        .add_geom()
        .with_type(MjtGeomBase::mjGEOM_PLANE)
        .with_size([0.0, 0.0, 0.05])
        // Contact friction is the larger of the two geoms' unless one has a higher priority: the
        // robot's geoms keep MuJoCo's default 1.0, so the floor must win for `friction` to count.
        .with_priority(1);
    floor
        .set_name(FLOOR_GEOM)
        .map_err(|e| build_error(path, format!("naming the floor geom: {e}")))?;
    // Torsional and rolling friction stay at MuJoCo's defaults.
    floor.friction_mut()[0] = cfg.friction;
    // Explicit pairs (the feet) carry their own friction, which overrides both geoms'.
    for pair in spec.pair_iter_mut() {
        let friction = pair.friction_mut();
        friction[0] = cfg.friction;
        friction[1] = cfg.friction;
    }

    spec.compile()
        .map_err(|e| build_error(path, format!("compiling: {e}")))
}

/// Addresses of GenTrack's joints and bodies in one compiled model, with the PD gains.
#[derive(Debug, Clone)]
pub struct Layout {
    /// qpos address of the free joint (position, then quaternion w x y z).
    pub root_qpos: usize,
    /// qvel address of the free joint (world linear velocity, then body-frame angular velocity).
    pub root_dof: usize,
    pub joint_qpos: [usize; NUM_JOINTS],
    pub joint_dof: [usize; NUM_JOINTS],
    /// MuJoCo body id of each canonical body.
    pub body_id: [usize; NUM_BODIES],
    /// Canonical body each geom belongs to: its own body, or the nearest canonical ancestor for
    /// geoms on bodies GenTrack merges (none carry geoms in this MJCF); `None` for the world.
    pub geom_body: Vec<Option<usize>>,
    pub floor_geom: usize,
    /// `(kp, kd, effort)` per joint, from [`gentrack_robot::constants::Motor`].
    pub gains: [(f64, f64, f64); NUM_JOINTS],
}

impl Layout {
    /// Resolves every joint and body by name; `path` labels errors.
    pub fn new(model: &MjModel, path: &Path) -> Result<Layout, SimError> {
        let missing =
            |kind: &str, name: &str| build_error(path, format!("no {kind} named '{name}'"));

        let mut body_id = [0; NUM_BODIES];
        for (b, name) in BODY_NAMES.iter().enumerate() {
            body_id[b] = model
                .name_to_id(MjtObjBase::mjOBJ_BODY, name)
                .ok_or_else(|| missing("body", name))?;
        }

        let pelvis = body_id[0];
        let root_joint = model.body_jntadr()[pelvis];
        if model.body_jntnum()[pelvis] != 1
            || root_joint < 0
            || model.jnt_type()[root_joint as usize] != MjtJoint::mjJNT_FREE
        {
            return Err(build_error(
                path,
                "the pelvis does not float on one free joint",
            ));
        }
        let root_joint = root_joint as usize;

        let mut joint_qpos = [0; NUM_JOINTS];
        let mut joint_dof = [0; NUM_JOINTS];
        for (j, spec) in JOINTS.iter().enumerate() {
            let id = model
                .name_to_id(MjtObjBase::mjOBJ_JOINT, spec.name)
                .ok_or_else(|| missing("joint", spec.name))?;
            if model.jnt_type()[id] != MjtJoint::mjJNT_HINGE {
                return Err(build_error(
                    path,
                    format!("joint '{}' is not a hinge", spec.name),
                ));
            }
            // Canonical body j + 1 is the one joint j moves (gentrack_robot::constants).
            if model.jnt_bodyid()[id] as usize != body_id[j + 1] {
                return Err(build_error(
                    path,
                    format!(
                        "joint '{}' does not move '{}'",
                        spec.name,
                        BODY_NAMES[j + 1]
                    ),
                ));
            }
            joint_qpos[j] = model.jnt_qposadr()[id] as usize;
            joint_dof[j] = model.jnt_dofadr()[id] as usize;
        }

        let canonical_of = |mut body: usize| -> Option<usize> {
            // The world (id 0) is its own parent, so the walk ends there.
            while body != 0 {
                if let Some(b) = body_id.iter().position(|&id| id == body) {
                    return Some(b);
                }
                body = model.body_parentid()[body] as usize;
            }
            None
        };
        let geom_body = model
            .geom_bodyid()
            .iter()
            .map(|&b| canonical_of(b as usize))
            .collect();
        let floor_geom = model
            .name_to_id(MjtObjBase::mjOBJ_GEOM, FLOOR_GEOM)
            .ok_or_else(|| missing("geom", FLOOR_GEOM))?;

        let gains = JOINTS.map(|j| (j.motor.kp(), j.motor.kd(), j.motor.effort()));
        Ok(Layout {
            root_qpos: model.jnt_qposadr()[root_joint] as usize,
            root_dof: model.jnt_dofadr()[root_joint] as usize,
            joint_qpos,
            joint_dof,
            body_id,
            geom_body,
            floor_geom,
            gains,
        })
    }
}
