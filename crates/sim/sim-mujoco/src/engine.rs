//! [`MujocoEngine`]: a batch of G1s, one `MjData` each on one shared `MjModel`.
//!
//! Separate `MjData` make the robots independent by construction (no robot ever sees another's
//! contacts, so each stands on a floor of its own), while the model, the larger part, is shared.
//! Each physics step computes the PD torques GenTrack specifies,
//! `tau = clip(kp (q* - q) - kd qd, +-effort)`, from that step's joint state and writes them to
//! `qfrc_applied`, so the MJCF's motors (whose `ctrlrange` says 88 N m for the hip roll where
//! training used 139) never act: their controls stay zero.
//!
//! After the last physics step of a control step, the contacts of that step are summarised, and
//! kinematics and body velocities are brought up to the new state (`mj_step` leaves them one
//! integration behind), so `body_states` agrees with `robot_state` and with forward kinematics.

use std::sync::Arc;

use gentrack_robot::constants::{ANCHOR_BODY, FOOT_BODIES, NUM_BODIES, NUM_JOINTS};
use gentrack_sim::{
    BodyState, Contacts, Engine, RobotPhysics, RobotState, SimConfig, SimError, pd_torque,
};
use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::ENGINE_NAME;
use crate::scene::{self, Layout, MJCF_MEMBER, MJCF_PACKAGE};

/// A foot touches the ground when the floor pushes on it with more than this (N).
pub const FOOT_CONTACT_FORCE: f64 = 1.0;

/// The MuJoCo engine. See the crate documentation.
pub struct MujocoEngine {
    cfg: SimConfig,
    model: Arc<MjModel>,
    layout: Layout,
    envs: Vec<Env>,
}

/// One robot: its simulation state and what the last step used and produced.
struct Env {
    data: MjData<Arc<MjModel>>,
    targets: [f64; NUM_JOINTS],
    torques: [f64; NUM_JOINTS],
    contacts: Contacts,
    /// The shared model's parameters unless [`Engine::set_robot_physics`] gave this robot a model
    /// of its own.
    physics: RobotPhysics,
}

impl std::fmt::Debug for MujocoEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MujocoEngine")
            .field("cfg", &self.cfg)
            .field("nq", &self.model.ffi().nq)
            .field("nv", &self.model.ffi().nv)
            .field("nbody", &self.model.ffi().nbody)
            .finish_non_exhaustive()
    }
}

fn check_config(cfg: &SimConfig) -> Result<(), SimError> {
    let bad = |reason: String| {
        Err(SimError::Other {
            engine: ENGINE_NAME,
            reason,
        })
    };
    if !(cfg.physics_dt.is_finite() && cfg.physics_dt > 0.0) {
        return bad(format!(
            "physics_dt must be positive, got {}",
            cfg.physics_dt
        ));
    }
    if cfg.decimation == 0 {
        return bad("decimation must be at least 1".into());
    }
    if cfg.num_envs == 0 {
        return bad("num_envs must be at least 1".into());
    }
    if !(cfg.friction.is_finite() && cfg.friction >= 0.0) {
        return bad(format!(
            "friction must be non-negative, got {}",
            cfg.friction
        ));
    }
    Ok(())
}

impl MujocoEngine {
    /// Loads holosoma's `g1_29dof.xml` from the asset cache (run `deploy/setup.sh` first) onto a
    /// flat floor, with `cfg.num_envs` robots standing at the MJCF's initial pose until reset.
    pub fn new(cfg: SimConfig) -> Result<MujocoEngine, SimError> {
        let path = gentrack_assets::AssetCache::locate()
            .and_then(|cache| cache.file(MJCF_PACKAGE, MJCF_MEMBER))
            .map_err(|e| SimError::Build {
                engine: ENGINE_NAME,
                source_file: MJCF_MEMBER.to_owned(),
                reason: e.to_string(),
            })?;
        MujocoEngine::from_mjcf(&path, cfg)
    }

    /// As [`MujocoEngine::new`], from a G1 MJCF at `path` (same joint and body names).
    pub fn from_mjcf(path: &std::path::Path, cfg: SimConfig) -> Result<MujocoEngine, SimError> {
        check_config(&cfg)?;
        let model = scene::compile(path, &cfg)?;
        let layout = Layout::new(&model, path)?;
        let model = Arc::new(model);
        let mut envs = Vec::with_capacity(cfg.num_envs);
        for _ in 0..cfg.num_envs {
            let mut data = MjData::try_new(Arc::clone(&model)).map_err(|e| SimError::Other {
                engine: ENGINE_NAME,
                reason: format!("allocating simulation data: {e}"),
            })?;
            data.forward();
            let mut env = Env {
                data,
                targets: [0.0; NUM_JOINTS],
                torques: [0.0; NUM_JOINTS],
                contacts: Contacts::default(),
                physics: RobotPhysics::nominal(&cfg),
            };
            env.targets = std::array::from_fn(|j| env.data.qpos()[layout.joint_qpos[j]]);
            env.contacts = floor_contacts(&layout, &env.data);
            envs.push(env);
        }
        Ok(MujocoEngine {
            cfg,
            model,
            layout,
            envs,
        })
    }

    /// The compiled model (shared by every robot of the batch), for inspection.
    pub fn model(&self) -> &MjModel {
        &self.model
    }

    /// Total mass of the model's bodies (kg).
    pub fn total_mass(&self) -> f64 {
        self.model.body_mass().iter().sum()
    }

    fn env(&self, env: usize) -> &Env {
        self.envs.get(env).unwrap_or_else(|| self.bad_env(env))
    }

    fn env_mut(&mut self, env: usize) -> &mut Env {
        let batch = self.envs.len();
        match self.envs.get_mut(env) {
            Some(e) => e,
            None => panic!("{}", bad_env_error(env, batch)),
        }
    }

    fn bad_env(&self, env: usize) -> ! {
        panic!("{}", bad_env_error(env, self.envs.len()))
    }
}

fn bad_env_error(env: usize, batch: usize) -> SimError {
    SimError::BadEnv {
        engine: ENGINE_NAME,
        env,
        batch,
    }
}

impl Env {
    /// Computes this physics step's PD torques from the current joint state and applies them.
    fn apply_pd(&mut self, layout: &Layout) {
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        for (j, tau) in self.torques.iter_mut().enumerate() {
            let (kp, kd, effort) = layout.gains[j];
            *tau = pd_torque(
                kp,
                kd,
                effort,
                self.targets[j],
                qpos[layout.joint_qpos[j]],
                qvel[layout.joint_dof[j]],
            );
        }
        let applied = self.data.qfrc_applied_mut();
        for (j, tau) in self.torques.iter().enumerate() {
            applied[layout.joint_dof[j]] = *tau;
        }
    }

    /// Runs `steps` physics steps, then records contacts and refreshes poses and velocities.
    fn advance(&mut self, layout: &Layout, steps: usize) {
        for _ in 0..steps {
            self.apply_pd(layout);
            self.data.step();
        }
        // The contact list and solver forces still describe the last step: summarise them before
        // anything else runs. Position-dependent quantities are one step behind qpos; these three
        // stages are all body poses and velocities need (no collision or solve).
        self.contacts = floor_contacts(layout, &self.data);
        self.data.kinematics();
        self.data.com_pos();
        self.data.com_vel();
    }
}

/// Normal force of the floor on each canonical body, from the contacts of the last solve.
fn floor_contacts(layout: &Layout, data: &MjData<Arc<MjModel>>) -> Contacts {
    let mut out = Contacts::default();
    let floor = layout.floor_geom as i32;
    for (i, contact) in data.contact().iter().enumerate() {
        // Excluded contacts (in the margin gap, or between fused bodies) carry no force.
        if contact.exclude != 0 || contact.efc_address < 0 {
            continue;
        }
        let [g1, g2] = contact.geom;
        let other = if g1 == floor {
            g2
        } else if g2 == floor {
            g1
        } else {
            continue; // a self-collision of the robot
        };
        let Some(body) = usize::try_from(other)
            .ok()
            .and_then(|g| layout.geom_body.get(g).copied().flatten())
        else {
            continue;
        };
        // In the contact frame the first axis is the normal: element 0 is the normal force.
        out.body_force[body] += data.contact_force(i)[0];
    }
    out.feet = FOOT_BODIES.map(|b| out.body_force[b] > FOOT_CONTACT_FORCE);
    out
}

fn quat_wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

fn unit_quat(wxyz: &[f64]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]))
}

impl Engine for MujocoEngine {
    fn name(&self) -> &'static str {
        ENGINE_NAME
    }

    fn config(&self) -> &SimConfig {
        &self.cfg
    }

    fn reset(&mut self, env: usize, state: &RobotState) {
        let batch = self.envs.len();
        let layout = &self.layout;
        let Some(e) = self.envs.get_mut(env) else {
            panic!("{}", bad_env_error(env, batch));
        };
        // mj_resetData clears warm starts, applied forces and time, so a reset robot behaves
        // the same whatever it did before.
        e.data.reset();
        let (r, d) = (layout.root_qpos, layout.root_dof);
        let qpos = e.data.qpos_mut();
        qpos[r..r + 3].copy_from_slice(state.root_pos.as_slice());
        qpos[r + 3..r + 7].copy_from_slice(&quat_wxyz(&state.root_rot));
        for (j, &adr) in layout.joint_qpos.iter().enumerate() {
            qpos[adr] = state.q[j];
        }
        // MuJoCo's free joint takes the angular velocity in the pelvis frame, ours is the world's.
        let ang_local = state.root_rot.inverse_transform_vector(&state.root_ang_vel);
        let qvel = e.data.qvel_mut();
        qvel[d..d + 3].copy_from_slice(state.root_lin_vel.as_slice());
        qvel[d + 3..d + 6].copy_from_slice(ang_local.as_slice());
        for (j, &adr) in layout.joint_dof.iter().enumerate() {
            qvel[adr] = state.qd[j];
        }
        e.data.forward();
        e.targets = state.q;
        e.torques = [0.0; NUM_JOINTS];
        e.contacts = floor_contacts(layout, &e.data);
    }

    fn set_targets(&mut self, env: usize, q_target: &[f64; NUM_JOINTS]) {
        self.env_mut(env).targets = *q_target;
    }

    fn step(&mut self) {
        let steps = self.cfg.decimation;
        for env in &mut self.envs {
            env.advance(&self.layout, steps);
        }
    }

    fn robot_state(&self, env: usize) -> RobotState {
        let l = &self.layout;
        let data = &self.env(env).data;
        let (qpos, qvel) = (data.qpos(), data.qvel());
        let (r, d) = (l.root_qpos, l.root_dof);
        let root_rot = unit_quat(&qpos[r + 3..r + 7]);
        let ang_local = Vector3::new(qvel[d + 3], qvel[d + 4], qvel[d + 5]);
        RobotState {
            root_pos: Vector3::new(qpos[r], qpos[r + 1], qpos[r + 2]),
            root_rot,
            root_lin_vel: Vector3::new(qvel[d], qvel[d + 1], qvel[d + 2]),
            root_ang_vel: root_rot * ang_local,
            q: l.joint_qpos.map(|adr| qpos[adr]),
            qd: l.joint_dof.map(|adr| qvel[adr]),
        }
    }

    fn body_states(&self, env: usize) -> [BodyState; NUM_BODIES] {
        let data = &self.env(env).data;
        let (xpos, xquat) = (data.xpos(), data.xquat());
        self.layout.body_id.map(|id| {
            // XBODY: the body frame (BODY would be its inertial frame), world-aligned axes.
            let v = data.object_velocity(MjtObjBase::mjOBJ_XBODY, id, false);
            let p = xpos[id];
            BodyState {
                pose: Isometry3::from_parts(
                    Translation3::new(p[0], p[1], p[2]),
                    unit_quat(&xquat[id]),
                ),
                lin_vel: Vector3::new(v[3], v[4], v[5]),
                ang_vel: Vector3::new(v[0], v[1], v[2]),
            }
        })
    }

    fn contacts(&self, env: usize) -> Contacts {
        self.env(env).contacts.clone()
    }

    fn applied_torques(&self, env: usize) -> [f64; NUM_JOINTS] {
        self.env(env).torques
    }

    fn set_robot_physics(&mut self, env: usize, physics: &RobotPhysics) -> Result<(), SimError> {
        physics.check(ENGINE_NAME)?;
        let model = if *physics == RobotPhysics::nominal(&self.cfg) {
            Arc::clone(&self.model)
        } else {
            // A model of the robot's own: MuJoCo reads friction and centres of mass from the
            // model, which every other robot shares.
            let mut model = (*self.model).clone();
            let floor = self.layout.floor_geom;
            model.geom_friction_mut()[floor][0] = physics.friction;
            for pair in model.pair_friction_mut() {
                pair[0] = physics.friction;
                pair[1] = physics.friction;
            }
            let torso = self.layout.body_id[ANCHOR_BODY];
            for (k, x) in model.body_ipos_mut()[torso].iter_mut().enumerate() {
                *x = self.model.body_ipos()[torso][k] + physics.torso_com_offset[k];
            }
            Arc::new(model)
        };
        let e = self.env_mut(env);
        let mut data = MjData::try_new(model).map_err(|err| SimError::Other {
            engine: ENGINE_NAME,
            reason: format!("allocating simulation data: {err}"),
        })?;
        data.qpos_mut().copy_from_slice(e.data.qpos());
        data.qvel_mut().copy_from_slice(e.data.qvel());
        data.forward();
        e.data = data;
        e.physics = physics.clone();
        Ok(())
    }

    fn robot_physics(&self, env: usize) -> RobotPhysics {
        self.env(env).physics.clone()
    }

    fn push(&mut self, env: usize, lin: &Vector3<f64>, ang: &Vector3<f64>) {
        let (r, d) = (self.layout.root_qpos, self.layout.root_dof);
        let e = self.env_mut(env);
        let rot = unit_quat(&e.data.qpos()[r + 3..r + 7]);
        // The free joint's angular velocity is in the pelvis frame.
        let ang_local = rot.inverse_transform_vector(ang);
        let qvel = e.data.qvel_mut();
        for k in 0..3 {
            qvel[d + k] += lin[k];
            qvel[d + 3 + k] += ang_local[k];
        }
        e.data.forward();
    }
}

#[cfg(test)]
mod tests {
    use gentrack_robot::constants::{JOINTS, Motor, default_pose};
    use gentrack_sim::RobotState;
    use nalgebra::Isometry3;

    use super::*;

    /// The MJCF's hip-roll motor says +-88 N m; the spec (and training) says 139. Ours must win.
    #[test]
    fn hip_roll_gets_its_training_effort_through_qfrc_applied() {
        // One physics step: later ones would see the leg already swinging towards the target.
        let mut engine = MujocoEngine::new(SimConfig {
            decimation: 1,
            ..SimConfig::default()
        })
        .unwrap();
        let q = default_pose();
        let hip_roll = 1; // left_hip_roll_joint
        assert_eq!(JOINTS[hip_roll].motor, Motor::M7520x22);
        engine.reset(
            0,
            &RobotState::at_rest(Isometry3::translation(0.0, 0.0, 2.0), q),
        );
        let mut target = q;
        target[hip_roll] += 2.5; // kp 99.1 * 2.5 rad = 248 N m before the clip
        engine.set_targets(0, &target);
        engine.step();
        let tau = engine.applied_torques(0)[hip_roll];
        assert_eq!(tau, 139.0);
        let data = &engine.envs[0].data;
        let dof = engine.layout.joint_dof[hip_roll];
        assert_eq!(data.qfrc_applied()[dof], 139.0);
        assert!(data.qfrc_actuator().iter().all(|&f| f == 0.0));
        assert!(data.ctrl().iter().all(|&c| c == 0.0));
    }

    #[test]
    fn every_robot_body_is_mapped_and_only_the_floor_is_unmapped() {
        let engine = MujocoEngine::new(SimConfig::default()).unwrap();
        let layout = &engine.layout;
        let unmapped: Vec<usize> = (0..layout.geom_body.len())
            .filter(|&g| layout.geom_body[g].is_none())
            .collect();
        assert_eq!(unmapped, [layout.floor_geom]);
        // Feet carry the seven sole capsules each.
        for foot in FOOT_BODIES {
            let n = layout
                .geom_body
                .iter()
                .filter(|b| **b == Some(foot))
                .count();
            assert_eq!(n, 7, "{}", gentrack_robot::constants::BODY_NAMES[foot]);
        }
    }
}
