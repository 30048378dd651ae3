//! The G1 kinematic tree, loaded from a URDF with primitive collisions (holosoma `g1_29dof.urdf`).
//!
//! The URDF has 42 links: 30 carry a degree of freedom (the floating pelvis and one per revolute
//! joint) and 12 hang on fixed joints (head, logo, IMUs, hands, foot contact points). The model keeps
//! the 30 movable bodies in the canonical depth-first order of [`crate::constants::BODY_NAMES`] and
//! merges every fixed link into the movable body that carries it: its inertial is added (parallel-axis
//! theorem) and its collision shapes and frame move onto that body. Physics and kinematics then see
//! exactly the 30 bodies the motion formats describe.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::RobotError;
use crate::constants::{BODY_NAMES, JOINTS, NUM_BODIES, NUM_JOINTS};

/// Mass properties of a body, in its own frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Inertial {
    pub mass: f64,
    /// Centre of mass in the body frame.
    pub com: Point3<f64>,
    /// Inertia tensor about the centre of mass, in the body frame's axes.
    pub inertia: Matrix3<f64>,
}

impl Inertial {
    fn zero() -> Self {
        Inertial {
            mass: 0.0,
            com: Point3::origin(),
            inertia: Matrix3::zeros(),
        }
    }

    /// `self` combined with `other` given in a frame placed at `pose` in `self`'s frame.
    fn merged(&self, other: &Inertial, pose: &Isometry3<f64>) -> Inertial {
        let mass = self.mass + other.mass;
        if mass <= 0.0 {
            return self.clone();
        }
        let other_com = pose * other.com;
        let com =
            Point3::from((self.com.coords * self.mass + other_com.coords * other.mass) / mass);
        let rot = pose.rotation.to_rotation_matrix();
        let other_inertia = rot.matrix() * other.inertia * rot.matrix().transpose();
        let shift =
            |m: f64, d: Vector3<f64>| m * (Matrix3::identity() * d.dot(&d) - d * d.transpose());
        let inertia = self.inertia
            + shift(self.mass, self.com - com)
            + other_inertia
            + shift(other.mass, other_com - com);
        Inertial { mass, com, inertia }
    }
}

/// A primitive collision shape. Cylinders and capsules run along their frame's z axis, as in URDF.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Sphere { radius: f64 },
    Cylinder { radius: f64, length: f64 },
    Capsule { radius: f64, length: f64 },
    Box { half_extents: Vector3<f64> },
}

/// A collision shape attached to a body.
#[derive(Debug, Clone, PartialEq)]
pub struct Collider {
    pub shape: Shape,
    /// Pose of the shape in the body frame.
    pub origin: Isometry3<f64>,
    /// The URDF link the shape was declared on (a fixed link merged into this body, or the body itself).
    pub link: String,
}

impl Collider {
    /// Lowest world z of the shape placed at `pose` (the shape's own frame in the world).
    pub fn lowest_z(&self, pose: &Isometry3<f64>) -> f64 {
        let centre = pose.translation.z;
        let axis_z = (pose.rotation * Vector3::z()).z.abs();
        match self.shape {
            Shape::Sphere { radius } => centre - radius,
            // A disc of radius r tilted so its axis has vertical component a reaches r * sqrt(1 - a^2) down.
            Shape::Cylinder { radius, length } => {
                centre - 0.5 * length * axis_z - radius * (1.0 - axis_z * axis_z).max(0.0).sqrt()
            }
            Shape::Capsule { radius, length } => centre - 0.5 * length * axis_z - radius,
            Shape::Box { half_extents } => {
                let r = pose.rotation.to_rotation_matrix();
                let down: f64 = (0..3)
                    .map(|i| r.matrix()[(2, i)].abs() * half_extents[i])
                    .sum();
                centre - down
            }
        }
    }
}

/// A frame rigidly attached to a body: a merged fixed link (e.g. `head_link`, `left_foot_contact_point`).
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub name: String,
    pub body: usize,
    /// Pose of the frame in the body frame.
    pub offset: Isometry3<f64>,
}

/// A movable body.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    pub name: String,
    /// Parent body; `None` for the floating pelvis.
    pub parent: Option<usize>,
    /// The joint moving this body relative to its parent (`None` for the pelvis).
    pub joint: Option<usize>,
    /// Mass properties including every merged fixed link.
    pub inertial: Inertial,
    pub colliders: Vec<Collider>,
}

/// A revolute joint.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    pub parent: usize,
    pub child: usize,
    /// Pose of the joint frame in the parent body's frame at q = 0.
    pub origin: Isometry3<f64>,
    pub axis: Unit<Vector3<f64>>,
    pub lower: f64,
    pub upper: f64,
    pub effort: f64,
    pub velocity: f64,
}

/// The robot: 30 bodies and 29 joints in canonical order.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    pub bodies: Vec<Body>,
    pub joints: Vec<Joint>,
    pub frames: Vec<Frame>,
    /// The URDF this model was loaded from.
    pub source: PathBuf,
}

/// Package and member of the registry URDF (SPEC.md section 1).
pub const G1_URDF_PACKAGE: &str = "holosoma";
pub const G1_URDF_MEMBER: &str = "holosoma/data/robots/g1/g1_29dof.urdf";

impl Model {
    /// The G1 from the registry URDF in the asset cache.
    pub fn load_g1() -> Result<Model, RobotError> {
        let cache = gentrack_assets::AssetCache::locate()?;
        Model::from_urdf(&cache.file(G1_URDF_PACKAGE, G1_URDF_MEMBER)?)
    }

    /// Loads a URDF and checks that it describes the 29-DoF G1 in canonical order.
    pub fn from_urdf(path: &Path) -> Result<Model, RobotError> {
        let robot = urdf_rs::read_file(path).map_err(|e| RobotError::Parse {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
        Model::from_robot(&robot, path)
    }

    fn from_robot(robot: &urdf_rs::Robot, path: &Path) -> Result<Model, RobotError> {
        let structure = |element: &str, reason: String| RobotError::Structure {
            path: path.to_owned(),
            element: element.to_owned(),
            reason,
        };
        let link_index = |name: &str| robot.links.iter().position(|l| l.name == name);
        let mut has_parent = vec![false; robot.links.len()];
        for joint in &robot.joints {
            let child = link_index(&joint.child.link).ok_or_else(|| {
                structure(
                    &joint.name,
                    format!("child link '{}' is not defined", joint.child.link),
                )
            })?;
            link_index(&joint.parent.link).ok_or_else(|| {
                structure(
                    &joint.name,
                    format!("parent link '{}' is not defined", joint.parent.link),
                )
            })?;
            if has_parent[child] {
                return Err(structure(
                    &joint.child.link,
                    "link has two parent joints".into(),
                ));
            }
            has_parent[child] = true;
        }
        let roots: Vec<_> = (0..robot.links.len()).filter(|&i| !has_parent[i]).collect();
        let [root] = roots[..] else {
            let names: Vec<_> = roots
                .iter()
                .map(|&i| robot.links[i].name.as_str())
                .collect();
            return Err(structure(
                "robot",
                format!("expected one root link, found {names:?}"),
            ));
        };

        let mut model = Model {
            bodies: Vec::new(),
            joints: Vec::new(),
            frames: Vec::new(),
            source: path.to_owned(),
        };
        // Depth-first in document order of the joints reproduces the canonical (MuJoCo) order.
        // Each stack entry: link index, owning body, pose of the link in the owning body's frame.
        let mut stack = vec![(
            root,
            None::<usize>,
            Isometry3::identity(),
            None::<&urdf_rs::Joint>,
        )];
        while let Some((link_i, owner, offset, via)) = stack.pop() {
            let link = &robot.links[link_i];
            let body = match via {
                Some(joint) if joint.joint_type != urdf_rs::JointType::Fixed => {
                    if joint.joint_type != urdf_rs::JointType::Revolute {
                        return Err(structure(
                            &joint.name,
                            format!("unsupported joint type {:?}", joint.joint_type),
                        ));
                    }
                    let parent = owner.expect("a jointed link has an owning ancestor");
                    let axis = Vector3::from(joint.axis.xyz.0);
                    let axis = Unit::try_new(axis, 1e-9)
                        .ok_or_else(|| structure(&joint.name, "axis has zero length".into()))?;
                    let body = model.bodies.len();
                    model.joints.push(Joint {
                        name: joint.name.clone(),
                        parent,
                        child: body,
                        origin: offset * pose(&joint.origin),
                        axis,
                        lower: joint.limit.lower,
                        upper: joint.limit.upper,
                        effort: joint.limit.effort,
                        velocity: joint.limit.velocity,
                    });
                    model.bodies.push(Body {
                        name: link.name.clone(),
                        parent: Some(parent),
                        joint: Some(model.joints.len() - 1),
                        inertial: Inertial::zero(),
                        colliders: Vec::new(),
                    });
                    body
                }
                Some(_) | None if owner.is_some() => {
                    let body = owner.unwrap();
                    model.frames.push(Frame {
                        name: link.name.clone(),
                        body,
                        offset,
                    });
                    body
                }
                _ => {
                    model.bodies.push(Body {
                        name: link.name.clone(),
                        parent: None,
                        joint: None,
                        inertial: Inertial::zero(),
                        colliders: Vec::new(),
                    });
                    0
                }
            };
            let link_offset = if model.bodies[body].name == link.name {
                Isometry3::identity()
            } else {
                offset
            };
            let inertial = Inertial {
                mass: link.inertial.mass.value,
                com: Point3::origin(),
                inertia: inertia_matrix(&link.inertial.inertia),
            };
            let inertial_pose = link_offset * pose(&link.inertial.origin);
            let merged = model.bodies[body]
                .inertial
                .merged(&inertial, &inertial_pose);
            model.bodies[body].inertial = merged;
            for collision in &link.collision {
                let shape = shape(&collision.geometry).ok_or_else(|| {
                    structure(
                        &link.name,
                        "mesh collisions are not supported; use the primitive-collision URDF"
                            .into(),
                    )
                })?;
                model.bodies[body].colliders.push(Collider {
                    shape,
                    origin: link_offset * pose(&collision.origin),
                    link: link.name.clone(),
                });
            }
            // Push children in reverse so the first-declared child is visited first.
            for joint in robot
                .joints
                .iter()
                .rev()
                .filter(|j| j.parent.link == link.name)
            {
                let child = link_index(&joint.child.link).expect("checked above");
                let child_offset = if joint.joint_type == urdf_rs::JointType::Fixed {
                    link_offset * pose(&joint.origin)
                } else {
                    link_offset
                };
                stack.push((child, Some(body), child_offset, Some(joint)));
            }
        }
        model.check_canonical(path)?;
        Ok(model)
    }

    fn check_canonical(&self, path: &Path) -> Result<(), RobotError> {
        let structure = |element: &str, reason: String| RobotError::Structure {
            path: path.to_owned(),
            element: element.to_owned(),
            reason,
        };
        if self.bodies.len() != NUM_BODIES || self.joints.len() != NUM_JOINTS {
            return Err(structure(
                "robot",
                format!(
                    "expected {NUM_BODIES} movable bodies and {NUM_JOINTS} revolute joints, found {} and {}",
                    self.bodies.len(),
                    self.joints.len()
                ),
            ));
        }
        for (i, body) in self.bodies.iter().enumerate() {
            if body.name != BODY_NAMES[i] {
                return Err(structure(
                    &body.name,
                    format!("body {i} should be '{}'", BODY_NAMES[i]),
                ));
            }
        }
        for (i, joint) in self.joints.iter().enumerate() {
            if joint.name != JOINTS[i].name {
                return Err(structure(
                    &joint.name,
                    format!("joint {i} should be '{}'", JOINTS[i].name),
                ));
            }
        }
        Ok(())
    }

    /// Total mass (kg).
    pub fn mass(&self) -> f64 {
        self.bodies.iter().map(|b| b.inertial.mass).sum()
    }

    /// A merged fixed-link frame by name.
    pub fn frame(&self, name: &str) -> Option<&Frame> {
        self.frames.iter().find(|f| f.name == name)
    }

    /// Height of the lowest point of any collision shape, given the world poses of the bodies:
    /// where the robot would touch a flat floor.
    pub fn lowest_collider_z(&self, poses: &[Isometry3<f64>]) -> f64 {
        let mut lowest = f64::INFINITY;
        for (body, pose) in self.bodies.iter().zip(poses) {
            for c in &body.colliders {
                lowest = lowest.min(c.lowest_z(&(pose * c.origin)));
            }
        }
        lowest
    }

    /// Parent body of every body (`None` for the pelvis), for drawing skeletons.
    pub fn parents(&self) -> Vec<Option<usize>> {
        self.bodies.iter().map(|b| b.parent).collect()
    }
}

fn pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.xyz.0;
    let [roll, pitch, yaw] = p.rpy.0;
    // URDF rpy is fixed-axis X, then Y, then Z: R = Rz(yaw) Ry(pitch) Rx(roll), which is what
    // nalgebra's from_euler_angles builds.
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

fn inertia_matrix(i: &urdf_rs::Inertia) -> Matrix3<f64> {
    Matrix3::new(
        i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
    )
}

fn shape(g: &urdf_rs::Geometry) -> Option<Shape> {
    Some(match g {
        urdf_rs::Geometry::Sphere { radius } => Shape::Sphere { radius: *radius },
        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Box { size } => Shape::Box {
            half_extents: Vector3::from(size.0) * 0.5,
        },
        urdf_rs::Geometry::Mesh { .. } => return None,
    })
}
