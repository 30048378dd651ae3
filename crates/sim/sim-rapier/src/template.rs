//! The G1 as rapier bodies, colliders and joints, derived once from [`gentrack_robot::Model`] and
//! stamped into a fresh world for every robot and every reset.
//!
//! Everything that does not depend on the robot's state is precomputed here: mass properties, the
//! collision shapes in rapier's conventions, the joint frames and limits, the PD constants, the
//! armature and which joints are multibody joints. [`Template::instantiate`] then only places
//! bodies and sets coordinates and velocities.
//!
//! One deliberate offset: the rapier body of every multibody root (the pelvis, and with
//! [`JointModel::Limbs`] the hip and shoulder pitch links) has its frame at its centre of mass, not
//! at the URDF link origin. rapier integrates a multibody's free root by moving the body origin
//! with the centre-of-mass velocity, which for the pelvis (centre of mass 7.6 cm below its origin)
//! drifted the whole robot by `omega x r` whenever it turned (9.7 cm in 0.5 s at 3 rad/s,
//! measured). With the frame at the centre of mass the two velocities coincide. The offset is a pure
//! translation, so rotations and joint angles are unaffected; [`Template::frame`] undoes it on
//! readout.

use gentrack_robot::constants::{JOINTS, NUM_BODIES, NUM_JOINTS};
use gentrack_robot::{Kinematics, Model, Shape};
use nalgebra::{
    Isometry3, Matrix3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3,
};
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, GenericJoint, GenericJointBuilder, Group, InteractionGroups,
    InteractionTestMode, JointAxesMask, JointAxis, MassProperties, PhysicsWorld,
    RigidBodyActivation, RigidBodyBuilder, RigidBodyHandle, SharedShape,
};

use crate::convert::{pose_to_rapier, rot_to_rapier, vec_to_rapier};
use crate::{JointModel, RapierConfig};
use gentrack_sim::{RobotState, SimConfig};

/// Robot colliders only test against the ground, the ground only against robots: this is what
/// turns self-collision off (BeyondMimic and mjlab train with only robot-ground contacts).
const ROBOT_GROUP: Group = Group::GROUP_1;
const GROUND_GROUP: Group = Group::GROUP_2;

/// The bodies whose joints join the limb multibodies of [`JointModel::Limbs`] to the trunk's: the
/// hip pitch and shoulder pitch links. Each limb root is a 0.7-1.4 kg link carrying a whole limb,
/// so these four impulse joints join well-conditioned articulated masses.
const LIMB_ROOTS: [usize; 4] = [1, 7, 16, 23];

/// Collider `user_data` of the ground; robot colliders carry their body index.
pub(crate) const GROUND_TAG: u128 = u128::MAX;

/// One revolute joint, as the PD loop and the joint readout need it (all f64).
#[derive(Debug, Clone)]
pub(crate) struct JointData {
    pub parent: usize,
    pub child: usize,
    /// Rotation of the joint frame in the parent frame at q = 0 (the URDF origin).
    pub rest: UnitQuaternion<f64>,
    /// Joint axis in the child frame (equal to the axis in the joint frame: it is the rotation axis).
    pub axis: Unit<Vector3<f64>>,
    pub kp: f64,
    pub kd: f64,
    pub effort: f64,
    /// Middle of the joint's range: angles are read in (centre - pi, centre + pi], so a joint at
    /// or just past a limit near +-pi reads as past that limit, not wrapped round to the other.
    pub centre: f64,
}

#[derive(Debug, Clone)]
struct BodyData {
    mass_properties: MassProperties,
    /// Centre of mass in the model's body frame, for converting rapier's centre-of-mass velocity
    /// to the body-origin velocity the interface reports.
    com: Point3<f64>,
    /// Shapes in rapier's conventions, with their pose in the rapier body frame.
    colliders: Vec<(SharedShape, Isometry3<f64>)>,
}

/// What [`Template::instantiate`] hands back: the world and the handles into it.
pub(crate) struct World {
    pub world: PhysicsWorld,
    pub bodies: [RigidBodyHandle; NUM_BODIES],
    pub ground: ColliderHandle,
}

#[derive(Debug, Clone)]
pub(crate) struct Template {
    bodies: Vec<BodyData>,
    pub joints: Vec<JointData>,
    rapier_joints: Vec<GenericJoint>,
    armature: [f64; NUM_JOINTS],
    pub kinematics: Kinematics,
    /// The default pose standing with its lowest collision point on the floor.
    pub standing: RobotState,
    /// Pose of each rapier body frame in its model body frame (see the module docs).
    frames: [Isometry3<f64>; NUM_BODIES],
    /// Whether joint `j` is a multibody joint (else an impulse joint).
    in_multibody: [bool; NUM_JOINTS],
    joint_model: JointModel,
    dt: f32,
    solver_iterations: usize,
}

impl Template {
    /// Checks what every joint model needs of the model and the settings.
    pub fn check(model: &Model, sim: &SimConfig, cfg: &RapierConfig) -> Result<(), String> {
        if model.bodies.len() != NUM_BODIES || model.joints.len() != NUM_JOINTS {
            return Err(format!(
                "expected {NUM_BODIES} bodies and {NUM_JOINTS} joints, found {} and {}",
                model.bodies.len(),
                model.joints.len()
            ));
        }
        if sim.physics_dt.is_nan()
            || sim.physics_dt <= 0.0
            || sim.decimation == 0
            || sim.num_envs == 0
        {
            return Err(format!(
                "physics_dt {}, decimation {} and num_envs {} must all be positive",
                sim.physics_dt, sim.decimation, sim.num_envs
            ));
        }
        if cfg.solver_iterations == 0 {
            return Err("solver_iterations must be at least 1".into());
        }
        if cfg.tree.max_sweeps == 0 {
            return Err("tree.max_sweeps must be at least 1".into());
        }
        Ok(())
    }

    pub fn new(model: &Model, sim: &SimConfig, cfg: &RapierConfig) -> Result<Template, String> {
        Template::check(model, sim, cfg)?;
        let in_multibody: [bool; NUM_JOINTS] = std::array::from_fn(|j| match cfg.joints {
            JointModel::Multibody | JointModel::Tree => true,
            JointModel::Limbs => !LIMB_ROOTS.contains(&(j + 1)),
            JointModel::Impulse => false,
        });
        // Multibody roots: bodies in a multibody whose own joint (if any) is not.
        let frames: [Isometry3<f64>; NUM_BODIES] = std::array::from_fn(|b| {
            let own = model.bodies[b].joint;
            let is_root = match own {
                None => cfg.joints != JointModel::Impulse,
                Some(j) => {
                    !in_multibody[j]
                        && in_multibody
                            .iter()
                            .enumerate()
                            .any(|(k, m)| *m && model.joints[k].parent == b)
                }
            };
            if is_root {
                Isometry3::from_parts(
                    Translation3::from(model.bodies[b].inertial.com.coords),
                    UnitQuaternion::identity(),
                )
            } else {
                Isometry3::identity()
            }
        });
        let frame_of = |b: usize| frames[b];

        let mut joints = Vec::with_capacity(NUM_JOINTS);
        let mut rapier_joints = Vec::with_capacity(NUM_JOINTS);
        for (j, (joint, spec)) in model.joints.iter().zip(JOINTS.iter()).enumerate() {
            if joint.child != j + 1 || joint.parent >= joint.child {
                return Err(format!(
                    "joint {} must move body {} from an earlier parent",
                    joint.name,
                    j + 1
                ));
            }
            joints.push(JointData {
                parent: joint.parent,
                child: joint.child,
                rest: joint.origin.rotation,
                axis: joint.axis,
                kp: spec.motor.kp(),
                kd: spec.motor.kd(),
                effort: spec.motor.effort(),
                centre: 0.5 * (joint.lower + joint.upper),
            });
            // rapier's revolute joint turns about the x axis of its two joint frames: a frame
            // whose x is the URDF axis, fixed in the child frame and placed at the origin in the
            // parent, makes rapier's joint angle the URDF angle and its limits the URDF limits.
            let x_to_axis = UnitQuaternion::rotation_between(&Vector3::x(), &joint.axis)
                .unwrap_or_else(|| {
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
                });
            let in_child = Isometry3::from_parts(Translation3::identity(), x_to_axis);
            let frame1 = frame_of(joint.parent).inverse() * joint.origin * in_child;
            let frame2 = frame_of(joint.child).inverse() * in_child;
            rapier_joints.push(
                GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                    .local_frame1(pose_to_rapier(&frame1))
                    .local_frame2(pose_to_rapier(&frame2))
                    .limits(JointAxis::AngX, [joint.lower as f32, joint.upper as f32])
                    .contacts_enabled(false)
                    .build(),
            );
        }
        let armature = JOINTS.map(|j| j.motor.armature());

        let mut bodies = Vec::with_capacity(NUM_BODIES);
        for (b, body) in model.bodies.iter().enumerate() {
            let inertial = &body.inertial;
            let mut inertia = inertial.inertia;
            if let Some(j) = body.joint.filter(|j| !in_multibody[*j]) {
                // Without joint coordinates the rotor's reflected inertia can only live on a
                // body: on the child, about the axis, which is where it resists joint
                // acceleration (and what the PD gains were derived for).
                let a = model.joints[j].axis.into_inner();
                inertia += a * a.transpose() * armature[j];
            }
            let mass = inertial.mass.max(cfg.min_link_mass);
            let to_frame = frame_of(b).inverse();
            let mass_properties = mass_properties(
                to_frame * inertial.com,
                mass,
                &inertia,
                cfg.min_link_inertia,
            );
            let colliders = body
                .colliders
                .iter()
                .map(|c| collider_shape(&c.shape, &(to_frame * c.origin)))
                .collect();
            bodies.push(BodyData {
                mass_properties,
                com: inertial.com,
                colliders,
            });
        }

        let kinematics = Kinematics::new(model);
        let standing = standing(model);
        Ok(Template {
            bodies,
            joints,
            rapier_joints,
            armature,
            kinematics,
            standing,
            frames,
            in_multibody,
            joint_model: cfg.joints,
            dt: sim.physics_dt as f32,
            solver_iterations: cfg.solver_iterations,
        })
    }

    /// Centre of mass of body `b` in its model frame.
    pub fn com(&self, b: usize) -> Point3<f64> {
        self.bodies[b].com
    }

    pub fn joint_model(&self) -> JointModel {
        self.joint_model
    }

    /// Pose of body `b`'s rapier frame in its model frame.
    pub fn frame(&self, b: usize) -> &Isometry3<f64> {
        &self.frames[b]
    }

    /// A new world holding one robot in `state` on a flat ground.
    pub fn instantiate(&self, state: &RobotState, friction: f32) -> World {
        let mut world = PhysicsWorld::new();
        world.gravity = rapier3d::math::Vector::new(0.0, 0.0, -gentrack_sim::GRAVITY as f32);
        let params = &mut world.integration_parameters;
        params.dt = self.dt;
        // rapier's solver iterations are substeps (TGS): each one integrates positions, and with
        // multibody joints each one also rebuilds and factorises the 35x35 mass matrix.
        params.num_solver_iterations = self.solver_iterations;

        let ground = world.insert_collider(
            ColliderBuilder::new(SharedShape::halfspace(rapier3d::math::Vector::Z))
                .friction(friction)
                .collision_groups(InteractionGroups::new(
                    GROUND_GROUP,
                    ROBOT_GROUP,
                    InteractionTestMode::And,
                ))
                .user_data(GROUND_TAG),
            None,
        );

        let poses = state.body_poses(&self.kinematics);
        let (lin, ang) = self.body_velocities(state, &poses);
        let mut handles = Vec::with_capacity(NUM_BODIES);
        for (b, body) in self.bodies.iter().enumerate() {
            // rapier's linear velocity is the centre of mass's; the interface's is the origin's.
            let com_offset = poses[b].rotation * body.com.coords;
            let com_vel = lin[b] + ang[b].cross(&com_offset);
            let pose = poses[b] * self.frames[b];
            let handle = world.insert_body(
                RigidBodyBuilder::dynamic()
                    .pose(pose_to_rapier(&pose))
                    .linvel(vec_to_rapier(&com_vel))
                    .angvel(vec_to_rapier(&ang[b]))
                    .additional_mass_properties(body.mass_properties)
                    .can_sleep(false),
            );
            // The builder's `can_sleep(false)` did not keep bodies awake in practice; the
            // activation written after insertion does.
            *world.bodies[handle].activation_mut() = RigidBodyActivation::cannot_sleep();
            for (shape, origin) in &body.colliders {
                world.insert_collider(
                    ColliderBuilder::new(shape.clone())
                        .position(pose_to_rapier(origin))
                        // Mass comes from the model's inertials, not from the shapes' volumes.
                        .density(0.0)
                        .friction(friction)
                        .collision_groups(InteractionGroups::new(
                            ROBOT_GROUP,
                            GROUND_GROUP,
                            InteractionTestMode::And,
                        ))
                        .user_data(b as u128),
                    Some(handle),
                );
            }
            handles.push(handle);
        }
        let bodies: [RigidBodyHandle; NUM_BODIES] =
            handles.try_into().expect("one handle per body");
        for (j, (joint, data)) in self.joints.iter().zip(&self.rapier_joints).enumerate() {
            if !self.in_multibody[j] {
                world.insert_impulse_joint(bodies[joint.parent], bodies[joint.child], *data);
            }
        }
        if self.in_multibody.iter().any(|m| *m) {
            self.add_multibodies(&mut world, &bodies, state);
        }
        World {
            world,
            bodies,
            ground,
        }
    }

    /// Joins the bodies into multibodies and sets their joint coordinates, armature and
    /// generalized velocities from `state`: rapier starts every multibody joint at zero and
    /// keeps its own coordinates, so the placed body poses alone would be overwritten.
    fn add_multibodies(
        &self,
        world: &mut PhysicsWorld,
        bodies: &[RigidBodyHandle; NUM_BODIES],
        state: &RobotState,
    ) {
        // Parents come first in canonical order, so every insert joins a fresh child.
        let mut handles = Vec::new();
        for (j, (joint, data)) in self.joints.iter().zip(&self.rapier_joints).enumerate() {
            if self.in_multibody[j] {
                let handle = world.multibody_joints.insert(
                    bodies[joint.parent],
                    bodies[joint.child],
                    *data,
                    true,
                );
                handles.push(handle.expect("a tree of fresh bodies always joins"));
            }
        }
        let mut done = Vec::new();
        for handle in handles {
            let (mb, _) = world
                .multibody_joints
                .get_mut(handle)
                .expect("the multibody just built");
            let root = mb.root().rigid_body_handle();
            if done.contains(&root) {
                continue;
            }
            done.push(root);
            // Taking the root pose from its body also gives the root its 6 free DoFs (first).
            mb.forward_kinematics(&world.bodies, true);
            let mut displacement = vec![0.0; mb.ndofs()];
            let mut velocity = vec![0.0; mb.ndofs()];
            let mut armature = vec![0.0; mb.ndofs()];
            for link in mb.links() {
                let Some(b) = bodies.iter().position(|h| *h == link.rigid_body_handle()) else {
                    continue;
                };
                let dof = link.assembly_id();
                if link.is_root() {
                    // The root's generalized velocity is its body's: centre-of-mass linear, then
                    // angular (the builder set both).
                    let rb = &world.bodies[bodies[b]];
                    let (linvel, angvel) = (rb.linvel(), rb.angvel());
                    for k in 0..3 {
                        velocity[dof + k] = linvel[k];
                        velocity[dof + 3 + k] = angvel[k];
                    }
                } else {
                    displacement[dof] = state.q[b - 1] as f32;
                    velocity[dof] = state.qd[b - 1] as f32;
                    // rapier's multibody armature is MuJoCo's: reflected inertia on the DoF only.
                    armature[dof] = self.armature[b - 1] as f32;
                }
            }
            mb.armature_mut().copy_from_slice(&armature);
            mb.apply_displacements(&displacement);
            mb.forward_kinematics(&world.bodies, true);
            mb.update_rigid_bodies(&mut world.bodies, true);
            mb.generalized_velocity_mut().copy_from_slice(&velocity);
        }
    }

    /// World linear (origin) and angular velocity of every body, composed along the chain: a
    /// child turns with its parent plus `qd` about its axis, and its origin (on the joint axis)
    /// moves with the parent's rigid motion only.
    pub fn body_velocities(
        &self,
        state: &RobotState,
        poses: &[Isometry3<f64>; NUM_BODIES],
    ) -> ([Vector3<f64>; NUM_BODIES], [Vector3<f64>; NUM_BODIES]) {
        let mut lin = [Vector3::zeros(); NUM_BODIES];
        let mut ang = [Vector3::zeros(); NUM_BODIES];
        lin[0] = state.root_lin_vel;
        ang[0] = state.root_ang_vel;
        for (j, joint) in self.joints.iter().enumerate() {
            let (p, c) = (joint.parent, joint.child);
            let axis = poses[c].rotation * joint.axis.into_inner();
            let lever = poses[c].translation.vector - poses[p].translation.vector;
            ang[c] = ang[p] + axis * state.qd[j];
            lin[c] = lin[p] + ang[p].cross(&lever);
        }
        (lin, ang)
    }
}

/// The default pose at rest with its lowest collision point on the floor.
pub(crate) fn standing(model: &Model) -> RobotState {
    let q = gentrack_robot::constants::default_pose();
    let poses = Kinematics::new(model).body_poses(&Isometry3::identity(), &q);
    let lowest = model.lowest_collider_z(&poses);
    RobotState::at_rest(Isometry3::translation(0.0, 0.0, -lowest), q)
}

/// Mass properties with every principal moment floored: parry treats a zero moment as an
/// infinite one (its inverse is stored as 0), which would lock a link's rotation about that axis.
fn mass_properties(
    com: Point3<f64>,
    mass: f64,
    inertia: &Matrix3<f64>,
    floor: f64,
) -> MassProperties {
    let eigen = inertia.symmetric_eigen();
    let mut frame = eigen.eigenvectors;
    let mut moments = eigen.eigenvalues.map(|m| m.max(floor));
    if frame.determinant() < 0.0 {
        frame.swap_columns(1, 2);
        moments.swap_rows(1, 2);
    }
    let frame = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(frame));
    MassProperties::with_principal_inertia_frame(
        vec_to_rapier(&com.coords),
        mass as f32,
        vec_to_rapier(&moments),
        rot_to_rapier(&frame),
    )
}

/// A URDF shape in rapier's conventions, with its pose in the body frame.
pub(crate) fn collider_shape(
    shape: &Shape,
    origin: &Isometry3<f64>,
) -> (SharedShape, Isometry3<f64>) {
    // URDF cylinders and capsules run along their local z, rapier's along y: a quarter turn about
    // x takes rapier's y onto the URDF z.
    let y_to_z = Isometry3::rotation(Vector3::x() * std::f64::consts::FRAC_PI_2);
    match *shape {
        Shape::Sphere { radius } => (SharedShape::ball(radius as f32), *origin),
        Shape::Box { half_extents } => (
            SharedShape::cuboid(
                half_extents.x as f32,
                half_extents.y as f32,
                half_extents.z as f32,
            ),
            *origin,
        ),
        Shape::Cylinder { radius, length } => (
            SharedShape::cylinder(0.5 * length as f32, radius as f32),
            origin * y_to_z,
        ),
        Shape::Capsule { radius, length } => (
            SharedShape::capsule_y(0.5 * length as f32, radius as f32),
            origin * y_to_z,
        ),
    }
}
