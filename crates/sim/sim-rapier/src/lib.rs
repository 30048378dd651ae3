//! GenTrack's default physics engine: a batch of Unitree G1s on rapier3d (pure Rust), behind
//! [`gentrack_sim::Engine`].
//!
//! Each robot is isolated: its own ground and, in the rapier-world joint models, its own rapier
//! world, so robots cannot touch each other and one robot's trajectory does not depend, to the
//! bit, on how many others share the engine. Within a robot, colliders only test against the
//! ground: self-collision is off, as in BeyondMimic and mjlab, where only robot-ground contacts
//! matter.
//!
//! Joint models ([`JointModel`]):
//! - **[`JointModel::Tree`], the default**: the 29 joints as one reduced-coordinate tree stepped by
//!   `gentrack-articulated`, on the contact manifolds that parry (rapier's geometry layer) makes
//!   for the URDF's primitive colliders against the ground. Measured over the holosoma dance it
//!   tracks like MuJoCo (MPJPE 29.3 vs 29.1 mm, no fall in 131 s), holds the limits (under 0.001
//!   rad where MuJoCo's soft limits give 0.015) and runs 1.6-1.7x MuJoCo's physics rate. See
//!   [`tree`].
//! - [`JointModel::Multibody`]: one rapier multibody, rapier's own pipeline end to end. Faithful
//!   (the whole dance, MPJPE 29.7 mm) but rapier rebuilds its dense mass matrix from per-link
//!   `J^T M J` products every substep: 0.06x MuJoCo.
//! - [`JointModel::Limbs`] (five multibodies joined at hips and shoulders): about 2.5x the
//!   multibody's speed, less accurate.
//! - [`JointModel::Impulse`]: impulse joints between free bodies. The fastest rapier path but it
//!   fails on this robot: its light links between heavy ones (ankle pitch 0.074 kg between a 1.9
//!   kg shank and a 0.6 kg foot, waist roll 0.086 kg under a 7.8 kg torso, the wrist roll link)
//!   stall rapier's Gauss-Seidel solver, so with the PD reaction on the parent the explicit PD
//!   diverges (the dance falls in 0.3 s), and with the reaction moved up the chain the ankle,
//!   waist and wrist roll limits stop acting, even at 32 iterations.
//!
//! In the multibody models the armature (reflected rotor inertia) sits on each joint's degree of
//! freedom exactly as MuJoCo's `armature` does; the tree adds it to the mass matrix's diagonal,
//! which is the same thing.
//!
//! Actuation is the SPEC's explicit clipped PD, [`gentrack_sim::pd_torque`], recomputed before every
//! physics step from the joint state; in the tree it is the joint's generalized force, in the
//! rapier worlds equal and opposite torques about the joint axis on child and parent (rapier maps
//! them to exactly that joint torque). A rapier joint motor is an implicit spring whose force
//! limit clips an impulse per substep, so it could not reproduce that torque.
//!
//! rapier3d computes in f32 (its f64 build is a separate crate); the tree computes in f64, and
//! everything at the interface is f64, converted once per crossing (see `convert`).
//!
//! ```no_run
//! use gentrack_sim::{Engine, SimConfig};
//! let model = gentrack_robot::Model::load_g1().unwrap();
//! let mut engine = gentrack_sim_rapier::RapierEngine::new(&model, SimConfig::default()).unwrap();
//! let q = gentrack_robot::constants::default_pose();
//! engine.set_targets(0, &q);
//! engine.step();
//! println!("pelvis at {}", engine.robot_state(0).root_pos);
//! ```

mod convert;
mod template;
pub mod tree;

pub use tree::TreeSettings;

use gentrack_robot::Model;
use gentrack_robot::constants::{FOOT_BODIES, NUM_BODIES, NUM_JOINTS};
use gentrack_sim::{BodyState, Contacts, Engine, RobotPhysics, RobotState, SimConfig, SimError};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rapier3d::prelude::{ColliderHandle, PhysicsWorld, RigidBodyHandle};

use crate::convert::{pose_from_rapier, rot_from_rapier, vec_from_rapier, vec_to_rapier};
use crate::template::{GROUND_TAG, Template};

const ENGINE: &str = "rapier";

/// A foot is on the ground when the ground pushes it with more than this (N).
const FOOT_CONTACT_FORCE: f64 = 1.0;

/// How the 29 joints are simulated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointModel {
    /// One reduced-coordinate tree stepped by `gentrack-articulated` (world-frame composite
    /// inertias, Cholesky, projected Gauss-Seidel for contacts and limits) on contact manifolds
    /// from parry, rapier's geometry layer. Holds the limits like the multibody at a fraction of
    /// its cost (see [`tree`]).
    Tree,
    /// One reduced-coordinate multibody rooted at the pelvis, with per-DoF armature.
    Multibody,
    /// Five multibodies (trunk with waist, two legs, two arms) joined by impulse joints at the
    /// hips and shoulders, armature on the DoFs and, for those four joints, on the child link.
    /// rapier rebuilds a dense mass matrix per multibody per substep, so five small ones cost
    /// less than one 35-DoF one: about 2.5x faster, but at 2 iterations a second of tracking
    /// deviates by 0.3 rad from the converged multibody and the hip pitch limits give 0.35 rad
    /// under full effort.
    Limbs,
    /// Impulse (constraint) joints between free bodies, armature added as inertia about the axis
    /// on each child link. Faster, but does not hold this robot's limits (see the crate docs).
    Impulse,
}

/// rapier-specific settings. The defaults are what was measured to track like a converged
/// simulation and hold the joint limits; the crate's ignored benchmark prints the alternatives.
#[derive(Debug, Clone, PartialEq)]
pub struct RapierConfig {
    /// Default [`JointModel::Tree`].
    pub joints: JointModel,
    /// Solver iterations per physics step. In rapier these are substeps: each integrates
    /// positions and, for a multibody, rebuilds its mass matrix, so cost is about linear in them.
    /// Default 2: against 8 iterations, a second of tracking sinusoids deviates by 0.03 rad at 2
    /// and 0.45 rad at 1; with targets 0.5 rad past every limit at full effort the worst overshoot
    /// is 0.23 rad at 1, 0.06 at 2 and 0.02 at 4 (0.002 while tracking inside the limits).
    pub solver_iterations: usize,
    /// Floor on a link's mass (kg). Default 0.01: a massless link (some URDFs have them) makes
    /// the solver's effective masses singular. The registry G1's lightest link is 0.074 kg.
    pub min_link_mass: f64,
    /// Floor on each principal moment of inertia (kg m^2). Default 1e-6, that of 0.01 kg at 1 cm:
    /// parry stores a zero moment's inverse as zero, which would make a link rigid about it.
    pub min_link_inertia: f64,
    /// Threads that step the batch's robots, each on its own share of the worlds. Default 1:
    /// callers usually run engines in parallel already. Results do not depend on it.
    pub threads: usize,
    /// Solver settings of [`JointModel::Tree`].
    pub tree: TreeSettings,
}

impl Default for RapierConfig {
    fn default() -> Self {
        RapierConfig {
            joints: JointModel::Tree,
            solver_iterations: 2,
            min_link_mass: 0.01,
            min_link_inertia: 1e-6,
            threads: 1,
            tree: TreeSettings::default(),
        }
    }
}

/// One robot: its world and what the PD loop keeps between steps.
struct Env {
    world: PhysicsWorld,
    bodies: [RigidBodyHandle; NUM_BODIES],
    ground: ColliderHandle,
    targets: [f64; NUM_JOINTS],
    torques: [f64; NUM_JOINTS],
    physics: RobotPhysics,
}

/// The robots of a batch, in the joint model's representation.
enum Batch {
    /// rapier worlds ([`JointModel::Multibody`], [`JointModel::Limbs`], [`JointModel::Impulse`]).
    Worlds {
        template: Box<Template>,
        envs: Vec<Env>,
    },
    /// Reduced-coordinate trees ([`JointModel::Tree`]).
    Trees {
        model: Box<tree::TreeModel>,
        envs: Vec<tree::TreeEnv>,
    },
}

/// A batch of G1s in rapier3d. See the crate documentation for the model.
pub struct RapierEngine {
    config: SimConfig,
    rapier: RapierConfig,
    batch: Batch,
}

impl std::fmt::Debug for RapierEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RapierEngine")
            .field("config", &self.config)
            .field("rapier", &self.rapier)
            .finish_non_exhaustive()
    }
}

impl RapierEngine {
    /// `cfg.num_envs` G1s built from `model` with the default [`RapierConfig`], each standing in
    /// the default pose until reset.
    pub fn new(model: &Model, cfg: SimConfig) -> Result<RapierEngine, SimError> {
        RapierEngine::with_config(model, cfg, RapierConfig::default())
    }

    /// As [`RapierEngine::new`], with rapier-specific settings.
    pub fn with_config(
        model: &Model,
        cfg: SimConfig,
        rapier: RapierConfig,
    ) -> Result<RapierEngine, SimError> {
        let build_error = |reason| SimError::Build {
            engine: ENGINE,
            source_file: model.source.display().to_string(),
            reason,
        };
        let batch = if rapier.joints == JointModel::Tree {
            Template::check(model, &cfg, &rapier).map_err(build_error)?;
            let tree = tree::TreeModel::new(
                model,
                &cfg,
                &rapier.tree,
                rapier.min_link_mass,
                rapier.min_link_inertia,
            )
            .map_err(build_error)?;
            let standing = template::standing(model);
            let envs = (0..cfg.num_envs)
                .map(|_| tree.new_env(&standing, tree.nominal_physics()))
                .collect();
            Batch::Trees {
                model: Box::new(tree),
                envs,
            }
        } else {
            let template = Template::new(model, &cfg, &rapier).map_err(build_error)?;
            let envs = (0..cfg.num_envs)
                .map(|_| new_env(&template, &template.standing, RobotPhysics::nominal(&cfg)))
                .collect();
            Batch::Worlds {
                template: Box::new(template),
                envs,
            }
        };
        Ok(RapierEngine {
            config: cfg,
            rapier,
            batch,
        })
    }

    /// The rapier-specific settings this engine was built with.
    pub fn rapier_config(&self) -> &RapierConfig {
        &self.rapier
    }

    fn check_env(&self, env: usize) {
        if env >= self.config.num_envs {
            panic!(
                "{}",
                SimError::BadEnv {
                    engine: ENGINE,
                    env,
                    batch: self.config.num_envs,
                }
            );
        }
    }
}

/// Runs `f` on every robot, spread over up to `threads` threads.
fn for_each_parallel<E: Send>(envs: &mut [E], threads: usize, f: impl Fn(&mut E) + Sync) {
    let threads = threads.clamp(1, envs.len().max(1));
    if threads == 1 {
        envs.iter_mut().for_each(f);
        return;
    }
    let share = envs.len().div_ceil(threads);
    let f = &f;
    std::thread::scope(|scope| {
        for chunk in envs.chunks_mut(share) {
            scope.spawn(move || chunk.iter_mut().for_each(f));
        }
    });
}

fn new_env(template: &Template, state: &RobotState, physics: RobotPhysics) -> Env {
    let built = template.instantiate(state, physics.friction as f32);
    Env {
        world: built.world,
        bodies: built.bodies,
        ground: built.ground,
        targets: state.q,
        torques: [0.0; NUM_JOINTS],
        physics,
    }
}

impl Env {
    fn rotations(&self) -> [UnitQuaternion<f64>; NUM_BODIES] {
        self.bodies
            .map(|h| rot_from_rapier(*self.world.bodies[h].rotation()))
    }

    /// World pose of body `b`'s model frame.
    fn pose(&self, template: &Template, b: usize) -> Isometry3<f64> {
        pose_from_rapier(self.world.bodies[self.bodies[b]].position()) * template.frame(b).inverse()
    }

    /// Joint angles and velocities read off the bodies: the twist of the child relative to the
    /// parent's joint frame about the axis, and the relative angular velocity along the axis.
    fn joints(
        &self,
        template: &Template,
        rot: &[UnitQuaternion<f64>; NUM_BODIES],
    ) -> ([f64; NUM_JOINTS], [f64; NUM_JOINTS]) {
        let ang = self
            .bodies
            .map(|h| vec_from_rapier(self.world.bodies[h].angvel()));
        let mut q = [0.0; NUM_JOINTS];
        let mut qd = [0.0; NUM_JOINTS];
        for (j, joint) in template.joints.iter().enumerate() {
            let rel = joint.rest.inverse() * rot[joint.parent].inverse() * rot[joint.child];
            let twist = rel.quaternion().imag().dot(&joint.axis);
            q[j] = joint.centre + wrap_angle(2.0 * twist.atan2(rel.quaternion().w) - joint.centre);
            let axis = rot[joint.child] * joint.axis.into_inner();
            qd[j] = (ang[joint.child] - ang[joint.parent]).dot(&axis);
        }
        (q, qd)
    }

    /// One physics step: PD torques from the current state, then rapier.
    fn physics_step(&mut self, template: &Template) {
        let rot = self.rotations();
        let (q, qd) = self.joints(template, &rot);
        let mut body_torque = [Vector3::<f64>::zeros(); NUM_BODIES];
        for (j, joint) in template.joints.iter().enumerate() {
            let tau = gentrack_sim::pd_torque(
                joint.kp,
                joint.kd,
                joint.effort,
                self.targets[j],
                q[j],
                qd[j],
            );
            self.torques[j] = tau;
            let about = rot[joint.child] * joint.axis.into_inner() * tau;
            body_torque[joint.child] += about;
            match template.joint_model() {
                JointModel::Multibody | JointModel::Limbs | JointModel::Tree => {
                    body_torque[joint.parent] -= about
                }
                JointModel::Impulse => {
                    pass_reaction_up(template, &rot, joint.parent, -about, &mut body_torque)
                }
            }
        }
        for (h, torque) in self.bodies.iter().zip(&body_torque) {
            let body = &mut self.world.bodies[*h];
            // rapier keeps user torques across steps: replace, don't accumulate.
            body.reset_torques(false);
            body.add_torque(vec_to_rapier(torque), false);
        }
        self.world.step();
    }

    /// World velocity of body `b`'s origin, and its angular velocity.
    fn origin_velocity(&self, template: &Template, b: usize) -> (Vector3<f64>, Vector3<f64>) {
        let body = &self.world.bodies[self.bodies[b]];
        let ang = vec_from_rapier(body.angvel());
        let com_vel = vec_from_rapier(body.linvel());
        let com_offset = rot_from_rapier(*body.rotation()) * template.com(b).coords;
        (com_vel - ang.cross(&com_offset), ang)
    }
}

/// Puts a PD reaction torque on the parent only along the parent's own joint axis and passes the
/// rest to the grandparent, up to the pelvis. A couple perpendicular to a hinge axis is carried
/// whole by the hinge, so this gives every joint the same generalized torque as leaving it all on
/// the parent; it keeps the impulse solver from spinning a light parent (a 0.074 kg ankle pitch
/// link under a 50 N m ankle roll torque) about an axis it barely resists.
fn pass_reaction_up(
    template: &Template,
    rot: &[UnitQuaternion<f64>; NUM_BODIES],
    parent: usize,
    mut reaction: Vector3<f64>,
    body_torque: &mut [Vector3<f64>; NUM_BODIES],
) {
    let mut b = parent;
    while b != 0 {
        let joint = &template.joints[b - 1];
        let axis = rot[b] * joint.axis.into_inner();
        let kept = axis * reaction.dot(&axis);
        body_torque[b] += kept;
        reaction -= kept;
        b = joint.parent;
    }
    body_torque[0] += reaction;
}

/// An angle in (-pi, pi].
fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

impl Env {
    fn robot_state(&self, template: &Template) -> RobotState {
        let root = self.pose(template, 0);
        let (lin, ang) = self.origin_velocity(template, 0);
        let (q, qd) = self.joints(template, &self.rotations());
        RobotState {
            root_pos: root.translation.vector,
            root_rot: root.rotation,
            root_lin_vel: lin,
            root_ang_vel: ang,
            q,
            qd,
        }
    }

    fn body_states(&self, template: &Template) -> [BodyState; NUM_BODIES] {
        std::array::from_fn(|b| {
            let (lin_vel, ang_vel) = self.origin_velocity(template, b);
            BodyState {
                pose: self.pose(template, b),
                lin_vel,
                ang_vel,
            }
        })
    }

    /// Ground normal force on each body over the last physics step.
    fn body_forces(&self) -> [f64; NUM_BODIES] {
        let mut body_force = [0.0; NUM_BODIES];
        // Impulses are what the solver applied over the whole last physics step (all substeps);
        // the ground's normal is +z, so the normal impulses are the vertical support.
        let inv_dt = 1.0 / self.world.integration_parameters.dt as f64;
        for pair in self.world.narrow_phase.contact_pairs_with(self.ground) {
            let other = if pair.collider1 == self.ground {
                pair.collider2
            } else {
                pair.collider1
            };
            let tag = self.world.colliders[other].user_data;
            if tag == GROUND_TAG {
                continue;
            }
            let impulse: f64 = pair
                .solver_manifolds()
                .iter()
                .flat_map(|m| &m.points)
                .map(|p| p.data.impulse as f64)
                .sum();
            body_force[tag as usize] += impulse * inv_dt;
        }
        body_force
    }
}

impl Engine for RapierEngine {
    fn name(&self) -> &'static str {
        ENGINE
    }

    fn config(&self) -> &SimConfig {
        &self.config
    }

    fn reset(&mut self, env: usize, state: &RobotState) {
        self.check_env(env);
        // A fresh robot rather than teleporting the old one: contact manifolds, warm starts and
        // the broad phase then carry nothing over, so a reset state always evolves the same way
        // whatever ran before.
        match &mut self.batch {
            Batch::Worlds { template, envs } => {
                let physics = envs[env].physics.clone();
                envs[env] = new_env(template, state, physics)
            }
            Batch::Trees { model, envs } => {
                let physics = envs[env].physics.clone();
                envs[env] = model.new_env(state, physics)
            }
        }
    }

    fn set_targets(&mut self, env: usize, q_target: &[f64; NUM_JOINTS]) {
        self.check_env(env);
        match &mut self.batch {
            Batch::Worlds { envs, .. } => envs[env].targets = *q_target,
            Batch::Trees { envs, .. } => envs[env].targets = *q_target,
        }
    }

    fn step(&mut self) {
        let decimation = self.config.decimation;
        let threads = self.rapier.threads;
        match &mut self.batch {
            Batch::Worlds { template, envs } => {
                let template = &*template;
                for_each_parallel(envs, threads, |env| {
                    for _ in 0..decimation {
                        env.physics_step(template);
                    }
                })
            }
            Batch::Trees { model, envs } => {
                let model = &*model;
                for_each_parallel(envs, threads, |env| {
                    for _ in 0..decimation {
                        env.physics_step(model);
                    }
                })
            }
        }
    }

    fn robot_state(&self, env: usize) -> RobotState {
        self.check_env(env);
        match &self.batch {
            Batch::Worlds { template, envs } => envs[env].robot_state(template),
            Batch::Trees { envs, .. } => envs[env].robot_state(),
        }
    }

    fn body_states(&self, env: usize) -> [BodyState; NUM_BODIES] {
        self.check_env(env);
        match &self.batch {
            Batch::Worlds { template, envs } => envs[env].body_states(template),
            Batch::Trees { model, envs } => envs[env].body_states(model),
        }
    }

    fn contacts(&self, env: usize) -> Contacts {
        self.check_env(env);
        let body_force = match &self.batch {
            Batch::Worlds { envs, .. } => envs[env].body_forces(),
            Batch::Trees { envs, .. } => envs[env].body_force,
        };
        Contacts {
            feet: FOOT_BODIES.map(|b| body_force[b] > FOOT_CONTACT_FORCE),
            body_force,
        }
    }

    fn applied_torques(&self, env: usize) -> [f64; NUM_JOINTS] {
        self.check_env(env);
        match &self.batch {
            Batch::Worlds { envs, .. } => envs[env].torques,
            Batch::Trees { envs, .. } => envs[env].torques,
        }
    }

    fn set_robot_physics(&mut self, env: usize, physics: &RobotPhysics) -> Result<(), SimError> {
        self.check_env(env);
        physics.check(ENGINE)?;
        match &mut self.batch {
            Batch::Worlds { template, envs } => {
                // The rapier worlds convert between origin and centre-of-mass velocities with the
                // model's centres of mass; only the tree (the default) moves one per robot.
                if physics.torso_com_offset != Vector3::zeros() {
                    return Err(SimError::Other {
                        engine: ENGINE,
                        reason: format!(
                            "robot physics: torso_com_offset needs the tree joint model, not {:?}",
                            template.joint_model()
                        ),
                    });
                }
                let state = envs[env].robot_state(template);
                let targets = envs[env].targets;
                envs[env] = new_env(template, &state, physics.clone());
                envs[env].targets = targets;
            }
            Batch::Trees { model, envs } => {
                envs[env].physics = model.physics(physics).map_err(|reason| SimError::Other {
                    engine: ENGINE,
                    reason: format!("robot physics: {reason}"),
                })?;
            }
        }
        Ok(())
    }

    fn robot_physics(&self, env: usize) -> RobotPhysics {
        self.check_env(env);
        match &self.batch {
            Batch::Worlds { envs, .. } => envs[env].physics.clone(),
            Batch::Trees { envs, .. } => envs[env].physics.params.clone(),
        }
    }

    fn push(&mut self, env: usize, lin: &Vector3<f64>, ang: &Vector3<f64>) {
        self.check_env(env);
        match &mut self.batch {
            Batch::Worlds { template, envs } => {
                // A multibody's root velocity is a generalized coordinate rapier derives the
                // links' from: rebuild the robot at its pushed state (contacts restart).
                let mut state = envs[env].robot_state(template);
                state.root_lin_vel += lin;
                state.root_ang_vel += ang;
                let (targets, physics) = (envs[env].targets, envs[env].physics.clone());
                envs[env] = new_env(template, &state, physics);
                envs[env].targets = targets;
            }
            Batch::Trees { envs, .. } => envs[env].push(lin, ang),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn worlds(engine: &RapierEngine) -> (&Template, &[Env]) {
        match &engine.batch {
            Batch::Worlds { template, envs } => (&**template, envs),
            Batch::Trees { .. } => panic!("a rapier-world engine"),
        }
    }
    use gentrack_robot::constants::JOINTS;

    fn model() -> Model {
        Model::load_g1().expect("G1 model (run deploy/setup.sh)")
    }

    /// With impulse joints rapier holds the model's mass properties plus each joint's armature
    /// about its axis on the child.
    #[test]
    fn impulse_bodies_carry_the_model_mass_properties_plus_armature() {
        let model = model();
        let cfg = RapierConfig {
            joints: JointModel::Impulse,
            ..RapierConfig::default()
        };
        let mut engine = RapierEngine::with_config(&model, SimConfig::default(), cfg).unwrap();
        // rapier combines collider and additional mass properties on the first step.
        engine.step();
        let env = &worlds(&engine).1[0];
        for (b, body) in model.bodies.iter().enumerate() {
            let mp = &env.world.bodies[env.bodies[b]]
                .mass_properties()
                .local_mprops;
            assert!(
                (mp.mass() as f64 - body.inertial.mass).abs() < 1e-5,
                "body {b} mass"
            );
            let com = vec_from_rapier(mp.local_com);
            assert!(
                (com - body.inertial.com.coords).norm() < 1e-6,
                "body {b} com {com}"
            );
            let m = mp.reconstruct_inertia_matrix();
            let got = nalgebra::Matrix3::from_fn(|r, c| m.col(c)[r] as f64);
            let mut want = body.inertial.inertia;
            if let Some(j) = body.joint {
                let a = model.joints[j].axis.into_inner();
                want += a * a.transpose() * JOINTS[j].motor.armature();
            }
            assert!(
                (got - want).norm() < 1e-6 * (1.0 + want.norm()),
                "body {b} inertia {got} vs {want}"
            );
        }
    }

    /// The multibody carries each joint's armature on its own DoF and not on the bodies.
    #[test]
    fn multibody_carries_armature_per_dof() {
        let model = model();
        let cfg = RapierConfig {
            joints: JointModel::Multibody,
            ..RapierConfig::default()
        };
        let engine = RapierEngine::with_config(&model, SimConfig::default(), cfg).unwrap();
        let env = &worlds(&engine).1[0];
        let link = env
            .world
            .multibody_joints
            .rigid_body_link(env.bodies[1])
            .expect("body 1 is a multibody link");
        let mb = &env.world.multibody_joints[link.multibody];
        assert_eq!(mb.ndofs(), 6 + NUM_JOINTS);
        for (j, spec) in JOINTS.iter().enumerate() {
            let handle = env.bodies[j + 1];
            let link = mb
                .links()
                .find(|l| l.rigid_body_handle() == handle)
                .expect("every body is a link");
            let armature = mb.armature()[link.assembly_id()] as f64;
            assert!((armature - spec.motor.armature()).abs() < 1e-9, "joint {j}");
        }
    }

    /// Bodies stay awake through a long quiet stance (sleeping bodies would stop the PD).
    #[test]
    fn bodies_never_sleep() {
        let model = model();
        let cfg = RapierConfig {
            joints: JointModel::Multibody,
            ..RapierConfig::default()
        };
        let mut engine = RapierEngine::with_config(&model, SimConfig::default(), cfg).unwrap();
        let state = worlds(&engine).0.standing.clone();
        engine.reset(0, &state);
        engine.set_targets(0, &state.q);
        for _ in 0..60 {
            engine.step();
        }
        let env = &worlds(&engine).1[0];
        for (b, h) in env.bodies.iter().enumerate() {
            assert!(!env.world.bodies[*h].is_sleeping(), "body {b} fell asleep");
        }
    }

    #[test]
    fn angles_wrap_into_the_half_open_range() {
        use std::f64::consts::PI;
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.5) - 0.5).abs() < 1e-12);
        assert!((wrap_angle(-0.5 - 2.0 * PI) + 0.5).abs() < 1e-12);
    }
}
