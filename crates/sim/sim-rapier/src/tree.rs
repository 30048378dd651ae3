//! [`JointModel::Tree`](crate::JointModel::Tree): the G1 as one reduced-coordinate tree
//! (`gentrack-articulated`), with rapier's geometry (parry, the collision layer rapier is built on)
//! generating the sole-ground contact manifolds, exactly the ones rapier's own pipeline would.
//!
//! A physics step is semi-implicit Euler on the 35 generalized velocities:
//! 1. mass matrix, its Cholesky factor and the bias at the current state;
//! 2. the SPEC's explicit clipped PD torques from the current joint state;
//! 3. the unconstrained velocity `v* = v + dt M^{-1} (tau - bias)`;
//! 4. rows for every contact point within [`TreeSettings::contact_margin`] of the ground and every
//!    joint that would pass a limit, solved by projected Gauss-Seidel warm-started from the last
//!    step's impulses (parry's manifolds carry them across steps by feature id);
//! 5. positions from the constrained velocity.
//!
//! Contacts and limits are hard (velocity-level, speculative when still apart, with a Baumgarte
//! push-out when penetrating). MuJoCo's are soft (solref 0.02 s), so this engine sits a few
//! millimetres higher under load; the sim2sim table shows what that changes.

use gentrack_articulated::solver::Constraints;
use gentrack_articulated::{Body, Dynamics, Tree};
use gentrack_robot::Model;
use std::sync::Arc;

use gentrack_robot::constants::{ANCHOR_BODY, JOINTS, NUM_BODIES, NUM_JOINTS};
use gentrack_sim::{BodyState, RobotPhysics, RobotState, SimConfig};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rapier3d::parry::query::{ContactManifold, DefaultQueryDispatcher, PersistentQueryDispatcher};
use rapier3d::parry::shape::{HalfSpace, SharedShape};

use crate::convert::{pose_to_rapier, vec_from_rapier};
use crate::template::collider_shape;

/// Settings of the tree solver (see [`crate::RapierConfig`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TreeSettings {
    /// Most Gauss-Seidel sweeps per physics step. Default 10: over the whole dance 5, 10, 20 and
    /// 30 sweeps track alike (MPJPE 29.2-29.6 mm, no fall, limits within 0.001 rad), 10 at
    /// 1.6-1.7x MuJoCo's rate.
    pub max_sweeps: usize,
    /// A sweep whose largest velocity change is below this ends the solve (m/s). Default 1e-5.
    pub tolerance: f64,
    /// Contact points closer to the ground than this (m) get rows, speculatively if apart.
    /// Default 0.005: a foot falls at most 2.5 mm per 5 ms step at 0.5 m/s.
    pub contact_margin: f64,
    /// Share of a penetration (or limit overshoot) removed per step. Default 0.2.
    pub baumgarte: f64,
    /// Joints closer to a limit than this plus one step at their top speed (rad) get a limit row
    /// even when their free motion stays inside. Default 0.02.
    pub limit_margin: f64,
}

impl Default for TreeSettings {
    fn default() -> Self {
        TreeSettings {
            max_sweeps: 10,
            tolerance: 1e-5,
            contact_margin: 0.005,
            baumgarte: 0.2,
            limit_margin: 0.02,
        }
    }
}

type Manifold = ContactManifold<(), [f64; 3]>;

struct TreeCollider {
    body: usize,
    shape: SharedShape,
    origin: Isometry3<f64>,
}

/// What every robot of the batch shares.
pub(crate) struct TreeModel {
    tree: Tree,
    /// The bodies `tree` was built from, to build a robot whose torso mass sits elsewhere.
    bodies: Vec<Body>,
    colliders: Vec<TreeCollider>,
    kp: [f64; NUM_JOINTS],
    kd: [f64; NUM_JOINTS],
    effort: [f64; NUM_JOINTS],
    lower: [f64; NUM_JOINTS],
    upper: [f64; NUM_JOINTS],
    top_speed: [f64; NUM_JOINTS],
    /// What every robot runs with until given its own.
    nominal: RobotPhysics,
    dt: f64,
    gravity: Vector3<f64>,
    settings: TreeSettings,
}

impl TreeModel {
    pub fn new(
        model: &Model,
        sim: &SimConfig,
        settings: &TreeSettings,
        min_mass: f64,
        min_inertia: f64,
    ) -> Result<TreeModel, String> {
        let mut bodies = Vec::with_capacity(NUM_BODIES);
        for (b, body) in model.bodies.iter().enumerate() {
            let joint = body.joint.map(|j| &model.joints[j]);
            let inertial = &body.inertial;
            // Floors keep the mass matrix positive definite for URDFs with massless links.
            let eigen = inertial.inertia.symmetric_eigen();
            let floored = eigen.eigenvalues.map(|m| m.max(min_inertia));
            let inertia = eigen.eigenvectors
                * nalgebra::Matrix3::from_diagonal(&floored)
                * eigen.eigenvectors.transpose();
            bodies.push(Body {
                parent: body.parent,
                joint_origin: joint.map_or(Isometry3::identity(), |j| j.origin),
                axis: joint.map_or(Vector3::x_axis(), |j| j.axis),
                mass: inertial.mass.max(min_mass),
                com: inertial.com,
                inertia,
                armature: body.joint.map_or(0.0, |j| JOINTS[j].motor.armature()),
            });
            if let Some(j) = joint
                && (j.child != b || j.parent >= b)
            {
                return Err(format!(
                    "joint {} must move body {b} from an earlier parent",
                    j.name
                ));
            }
        }
        let tree = Tree::new(bodies.clone())?;
        let colliders = model
            .bodies
            .iter()
            .enumerate()
            .flat_map(|(b, body)| {
                body.colliders.iter().map(move |c| {
                    let (shape, origin) = collider_shape(&c.shape, &c.origin);
                    TreeCollider {
                        body: b,
                        shape,
                        origin,
                    }
                })
            })
            .collect();
        Ok(TreeModel {
            tree,
            bodies,
            colliders,
            kp: JOINTS.map(|j| j.motor.kp()),
            kd: JOINTS.map(|j| j.motor.kd()),
            effort: JOINTS.map(|j| j.motor.effort()),
            lower: std::array::from_fn(|j| model.joints[j].lower),
            upper: std::array::from_fn(|j| model.joints[j].upper),
            top_speed: JOINTS.map(|j| j.motor.velocity()),
            nominal: RobotPhysics::nominal(sim),
            dt: sim.physics_dt,
            gravity: Vector3::new(0.0, 0.0, -gentrack_sim::GRAVITY),
            settings: settings.clone(),
        })
    }

    /// What a robot with `physics` runs on: its friction and, when its torso's centre of mass is
    /// moved, a tree of its own (the composite inertias depend on it).
    pub fn physics(&self, physics: &RobotPhysics) -> Result<TreePhysics, String> {
        let tree = if physics.torso_com_offset == Vector3::zeros() {
            None
        } else {
            let mut bodies = self.bodies.clone();
            bodies[ANCHOR_BODY].com += physics.torso_com_offset;
            Some(Arc::new(Tree::new(bodies)?))
        };
        Ok(TreePhysics {
            params: physics.clone(),
            tree,
        })
    }

    pub fn nominal_physics(&self) -> TreePhysics {
        TreePhysics {
            params: self.nominal.clone(),
            tree: None,
        }
    }

    pub fn new_env(&self, state: &RobotState, physics: TreePhysics) -> TreeEnv {
        let mut v = vec![0.0; self.tree.ndofs()];
        v[0..3].copy_from_slice(state.root_ang_vel.as_slice());
        v[3..6].copy_from_slice(state.root_lin_vel.as_slice());
        v[6..].copy_from_slice(&state.qd);
        TreeEnv {
            root: Isometry3::from_parts(state.root_pos.into(), state.root_rot),
            q: state.q,
            v,
            dynamics: Dynamics::new(&self.tree),
            constraints: Constraints::new(self.tree.ndofs()),
            manifolds: self.colliders.iter().map(|_| Manifold::new()).collect(),
            limit_warm: [0.0; NUM_JOINTS],
            targets: state.q,
            torques: [0.0; NUM_JOINTS],
            body_force: [0.0; NUM_BODIES],
            scratch: Vec::new(),
            sources: Vec::new(),
            physics,
        }
    }
}

/// One robot's physical parameters, as the tree uses them.
#[derive(Clone)]
pub(crate) struct TreePhysics {
    pub params: RobotPhysics,
    /// The robot's own tree when its mass distribution differs from the model's.
    tree: Option<Arc<Tree>>,
}

/// One robot's state and what its solver keeps between steps.
pub(crate) struct TreeEnv {
    root: Isometry3<f64>,
    q: [f64; NUM_JOINTS],
    v: Vec<f64>,
    dynamics: Dynamics,
    constraints: Constraints,
    manifolds: Vec<Manifold>,
    /// Last step's limit impulses (positive: lower limit, negative: upper), for warm starts.
    limit_warm: [f64; NUM_JOINTS],
    pub targets: [f64; NUM_JOINTS],
    pub torques: [f64; NUM_JOINTS],
    /// Ground normal force (N) on each body in the last physics step.
    pub body_force: [f64; NUM_BODIES],
    scratch: Vec<f64>,
    /// Where each constraint row group came from, kept between steps to spare an allocation.
    sources: Vec<Source>,
    pub physics: TreePhysics,
}

/// Which contact (collider, manifold point) and which limit each row group came from.
#[derive(Clone, Copy)]
enum Source {
    Contact(usize, usize),
    /// Joint, and +1 for its lower limit or -1 for its upper.
    Limit(usize, f64),
    /// A joint at its top speed.
    Speed,
}

impl TreeEnv {
    pub fn physics_step(&mut self, m: &TreeModel) {
        let tree = self.physics.tree.as_deref().unwrap_or(&m.tree);
        let friction = self.physics.params.friction;
        let dt = m.dt;
        self.dynamics
            .update(tree, &self.root, &self.q, &self.v, &m.gravity);
        let d = &mut self.dynamics;
        // Forces: PD on the joints minus the bias.
        let f = &mut self.scratch;
        f.clear();
        f.extend(d.bias.iter().map(|b| -b));
        for j in 0..NUM_JOINTS {
            let tau = gentrack_sim::pd_torque(
                m.kp[j],
                m.kd[j],
                m.effort[j],
                self.targets[j],
                self.q[j],
                self.v[6 + j],
            );
            self.torques[j] = tau;
            f[6 + j] += tau;
        }
        if let Err(reason) = d.factor() {
            // Only a corrupted state (NaN) can get here: the floors keep M positive definite.
            panic!("rapier tree engine: {reason}");
        }
        d.solve(f);
        for (vi, a) in self.v.iter_mut().zip(f.iter()) {
            *vi += dt * a;
        }

        // Constraint rows.
        let c = &mut self.constraints;
        c.clear();
        let mut sources = std::mem::take(&mut self.sources);
        sources.clear();
        let halfspace = HalfSpace::new(rapier3d::math::Vector::Z);
        for (k, col) in m.colliders.iter().enumerate() {
            let pose = d.poses[col.body] * col.origin;
            let manifold = &mut self.manifolds[k];
            // The ground is shape 1 at the world origin, so pos12 is the collider's world pose.
            // Every URDF primitive is convex against a half-space, which parry always supports.
            DefaultQueryDispatcher
                .contact_manifold_convex_convex(
                    &pose_to_rapier(&pose),
                    &halfspace,
                    &*col.shape,
                    None,
                    None,
                    m.settings.contact_margin as f32,
                    manifold,
                )
                .expect("parry supports every convex primitive against a half-space");
            for (p, point) in manifold.points.iter().enumerate() {
                let x = pose * nalgebra::Point3::from(vec_from_rapier(point.local_p2));
                let dist = point.dist as f64;
                let target = if dist >= 0.0 {
                    -dist / dt
                } else {
                    -m.settings.baumgarte * dist / dt
                };
                let path = tree.path(col.body);
                let row = c.add_contact(path, target, friction, point.data);
                for (r, dir) in [Vector3::z(), Vector3::x(), Vector3::y()]
                    .iter()
                    .enumerate()
                {
                    let w = Dynamics::point_wrench(&x.coords, dir);
                    let jac = c.jacobian_mut(row + r);
                    for (j, &dof) in jac.iter_mut().zip(path) {
                        *j = dot6(&w, &d.subspace[dof]);
                    }
                }
                sources.push(Source::Contact(k, p));
            }
        }
        for j in 0..NUM_JOINTS {
            let (q, qd) = (self.q[j], self.v[6 + j]);
            let next = q + dt * qd;
            for (sign, bound) in [(1.0, m.lower[j]), (-1.0, m.upper[j])] {
                // sign * (q - bound) >= 0 is inside the range.
                let gap = sign * (q - bound);
                // Rows for every joint that could reach a limit this step, not only for those
                // whose free motion does: the impulses solved with them (a foot landing on its
                // edge, a limit stopping the next joint up) can drive a joint into a limit it was
                // not heading for, at up to its top speed.
                if sign * (next - bound) >= 0.0
                    && gap > m.settings.limit_margin + dt * m.top_speed[j]
                {
                    continue;
                }
                let target = if gap >= 0.0 {
                    -gap / dt
                } else {
                    -m.settings.baumgarte * gap / dt
                };
                let warm = (sign * self.limit_warm[j]).max(0.0);
                // The joint's own DoF is the last of its body's path.
                let row = c.add_unilateral(tree.path(j + 1), target, warm);
                *c.jacobian_mut(row)
                    .last_mut()
                    .expect("a joint's path ends at it") = sign;
                sources.push(Source::Limit(j, sign));
            }
        }
        for j in 0..NUM_JOINTS {
            // The motors' top speed (SPEC.md section 2), held as PhysX's joint velocity limit
            // holds it in the simulator the BeyondMimic recipe trains in. Explicit integration
            // is unstable for a link spinning over ~0.5 rad per step (a wrist at 100 rad/s under
            // full effort), so this is also what keeps a flailing robot finite.
            let (qd, top) = (self.v[6 + j], m.top_speed[j]);
            if qd.abs() > top {
                let row = c.add_unilateral(tree.path(j + 1), -top, 0.0);
                *c.jacobian_mut(row)
                    .last_mut()
                    .expect("a joint's path ends at it") = -qd.signum();
                sources.push(Source::Speed);
            }
        }
        c.solve(d, &mut self.v, m.settings.max_sweeps, m.settings.tolerance);

        // Impulses back for the next warm start and the contact readout.
        self.body_force = [0.0; NUM_BODIES];
        self.limit_warm = [0.0; NUM_JOINTS];
        let mut row = 0;
        for &source in &sources {
            match source {
                Source::Contact(k, p) => {
                    let lambda = [c.impulse(row), c.impulse(row + 1), c.impulse(row + 2)];
                    self.manifolds[k].points[p].data = lambda;
                    self.body_force[m.colliders[k].body] += lambda[0] / dt;
                    row += 3;
                }
                Source::Limit(j, sign) => {
                    self.limit_warm[j] += sign * c.impulse(row);
                    row += 1;
                }
                Source::Speed => row += 1,
            }
        }

        self.sources = sources;

        // Positions from the constrained velocity.
        let w = Vector3::new(self.v[0], self.v[1], self.v[2]);
        let vo = Vector3::new(self.v[3], self.v[4], self.v[5]);
        self.root.translation.vector += dt * vo;
        self.root.rotation = UnitQuaternion::from_scaled_axis(w * dt) * self.root.rotation;
        self.root.rotation.renormalize();
        for j in 0..NUM_JOINTS {
            self.q[j] += dt * self.v[6 + j];
        }
    }

    pub fn robot_state(&self) -> RobotState {
        RobotState {
            root_pos: self.root.translation.vector,
            root_rot: self.root.rotation,
            root_lin_vel: Vector3::new(self.v[3], self.v[4], self.v[5]),
            root_ang_vel: Vector3::new(self.v[0], self.v[1], self.v[2]),
            q: self.q,
            qd: std::array::from_fn(|j| self.v[6 + j]),
        }
    }

    /// A push: the root's velocity changes, nothing else does.
    pub fn push(&mut self, lin: &Vector3<f64>, ang: &Vector3<f64>) {
        for k in 0..3 {
            self.v[k] += ang[k];
            self.v[3 + k] += lin[k];
        }
    }

    pub fn body_states(&self, m: &TreeModel) -> [BodyState; NUM_BODIES] {
        let tree = self.physics.tree.as_deref().unwrap_or(&m.tree);
        let mut d = Dynamics::new(tree);
        d.kinematics(tree, &self.root, &self.q, &self.v);
        std::array::from_fn(|b| {
            let pose = d.poses[b];
            BodyState {
                pose,
                lin_vel: d.point_velocity(b, &pose.translation.vector),
                ang_vel: Vector3::new(d.velocity[b][0], d.velocity[b][1], d.velocity[b][2]),
            }
        })
    }
}

#[inline]
fn dot6(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
