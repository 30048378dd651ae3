//! The G1 as solids: every URDF collision primitive on its body (cylinders drawn as capsules of
//! the same radius and length, so ends read round), a capsule along every link whose joints lie
//! apart (the URDF's colliders cover the legs, arms and feet but leave hips, waist and
//! shoulders bare), and a chest, a shoulder girdle, a pelvis girdle and a head where the registry
//! ships meshes only (and this project loads none).

use gentrack_robot::constants::NUM_JOINTS;
use gentrack_robot::{Kinematics, Model, Shape};
use nalgebra::{Isometry3, Point3};

use crate::{Primitive, Solid};

/// Radius of the capsules along links, metres.
const LINK_RADIUS: f64 = 0.03;
/// Links shorter than this get no capsule (the G1's hip and wrist joints sit nearly together).
const SHORTEST_LINK: f64 = 0.03;
/// The chest: a capsule in the torso's frame from `CHEST.0` to `CHEST.1` (z, metres) of radius `CHEST.2`.
const CHEST: (f64, f64, f64) = (0.06, 0.2, 0.085);
/// Radius of the girdles between the shoulders and between the hips.
const GIRDLE_RADIUS: f64 = 0.045;
/// The head: centre height in the torso's frame and radius (the lidar sits at 0.42).
const HEAD: (f64, f64) = (0.36, 0.075);
/// Colliders thinner than this (the feet's rods) are drawn this thick, so feet read as feet.
const THINNEST: f64 = 0.016;

/// A part's place: on a body, in that body's frame.
#[derive(Debug, Clone, Copy)]
enum Part {
    Sphere {
        body: usize,
        centre: Point3<f64>,
        radius: f64,
    },
    Capsule {
        body: usize,
        a: Point3<f64>,
        b: Point3<f64>,
        radius: f64,
    },
    Cuboid {
        body: usize,
        origin: Isometry3<f64>,
        half_extents: nalgebra::Vector3<f64>,
    },
    /// A capsule between the origins of two bodies.
    Between { from: usize, to: usize, radius: f64 },
}

/// The G1's solids, resolved once from its model.
#[derive(Debug, Clone)]
pub struct Mannequin {
    parts: Vec<Part>,
}

impl Mannequin {
    pub fn new(model: &Model) -> Mannequin {
        let mut parts = Vec::new();
        for (b, body) in model.bodies.iter().enumerate() {
            for c in &body.colliders {
                let o = c.origin;
                match c.shape {
                    Shape::Sphere { radius } => parts.push(Part::Sphere {
                        body: b,
                        centre: o * Point3::origin(),
                        radius,
                    }),
                    Shape::Cylinder { radius, length } | Shape::Capsule { radius, length } => {
                        let half = 0.5 * length;
                        parts.push(Part::Capsule {
                            body: b,
                            a: o * Point3::new(0.0, 0.0, -half),
                            b: o * Point3::new(0.0, 0.0, half),
                            radius: radius.max(THINNEST),
                        })
                    }
                    Shape::Box { half_extents } => parts.push(Part::Cuboid {
                        body: b,
                        origin: o,
                        half_extents,
                    }),
                }
            }
        }
        // Links: the kinematic tree's bones, where the joints lie apart.
        let kin = Kinematics::new(model);
        let poses = kin.body_poses(&Isometry3::identity(), &[0.0; NUM_JOINTS]);
        for j in &model.joints {
            let length =
                (poses[j.child].translation.vector - poses[j.parent].translation.vector).norm();
            if length >= SHORTEST_LINK {
                parts.push(Part::Between {
                    from: j.parent,
                    to: j.child,
                    radius: LINK_RADIUS,
                });
            }
        }
        let body = |name: &str| model.bodies.iter().position(|b| b.name == name);
        if let Some(torso) = body("torso_link") {
            parts.push(Part::Capsule {
                body: torso,
                a: Point3::new(0.0, 0.0, CHEST.0),
                b: Point3::new(0.0, 0.0, CHEST.1),
                radius: CHEST.2,
            });
            parts.push(Part::Sphere {
                body: torso,
                centre: Point3::new(0.0, 0.0, HEAD.0),
                radius: HEAD.1,
            });
        }
        for (left, right) in [
            ("left_shoulder_pitch_link", "right_shoulder_pitch_link"),
            ("left_hip_pitch_link", "right_hip_pitch_link"),
        ] {
            if let (Some(from), Some(to)) = (body(left), body(right)) {
                parts.push(Part::Between {
                    from,
                    to,
                    radius: GIRDLE_RADIUS,
                });
            }
        }
        Mannequin { parts }
    }

    /// The robot's solids at root pose `root` and joint angles `q`, in `color`.
    pub fn primitives(
        &self,
        kin: &Kinematics,
        root: &Isometry3<f64>,
        q: &[f64; NUM_JOINTS],
        color: [f64; 3],
    ) -> Vec<Primitive> {
        let poses = kin.body_poses(root, q);
        let origin = |b: usize| Point3::from(poses[b].translation.vector);
        self.parts
            .iter()
            .map(|part| {
                let solid = match *part {
                    Part::Sphere {
                        body,
                        centre,
                        radius,
                    } => Solid::Sphere {
                        centre: poses[body] * centre,
                        radius,
                    },
                    Part::Capsule { body, a, b, radius } => Solid::Capsule {
                        a: poses[body] * a,
                        b: poses[body] * b,
                        radius,
                    },
                    Part::Cuboid {
                        body,
                        origin,
                        half_extents,
                    } => Solid::Cuboid {
                        pose: poses[body] * origin,
                        half_extents,
                    },
                    Part::Between { from, to, radius } => Solid::Capsule {
                        a: origin(from),
                        b: origin(to),
                        radius,
                    },
                };
                Primitive { solid, color }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_g1_mannequin_stands_on_its_feet_with_its_head_on_top() {
        let model = Model::load_g1().expect("the registry G1 (deploy/setup.sh)");
        let kin = Kinematics::new(&model);
        let m = Mannequin::new(&model);
        let q = gentrack_robot::constants::default_pose();
        // Standing at the default pose: the pelvis about 0.79 m up.
        let root = Isometry3::translation(0.0, 0.0, 0.793);
        let prims = m.primitives(&kin, &root, &q, [0.5; 3]);
        let colliders: usize = model.bodies.iter().map(|b| b.colliders.len()).sum();
        assert!(prims.len() > colliders + 10, "{} parts", prims.len());
        let (lo, hi) = prims.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
            let (a, b) = match p.solid {
                Solid::Sphere { centre, radius } => (centre.z - radius, centre.z + radius),
                Solid::Capsule { a, b, radius } => (a.z.min(b.z) - radius, a.z.max(b.z) + radius),
                Solid::Cuboid { pose, .. } => (pose.translation.z, pose.translation.z),
            };
            (lo.min(a), hi.max(b))
        });
        assert!(lo.abs() < 0.05, "the feet at the ground: lowest {lo}");
        // The G1 is 1.32 m tall.
        assert!((1.2..1.4).contains(&hi), "the head's top at {hi}");
    }
}
