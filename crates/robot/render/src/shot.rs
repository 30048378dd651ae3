//! The two pictures the project takes of the G1: robots side by side, each about its own pelvis
//! and turned alike, so postures compare at a glance (a reference beside its execution); and a
//! camera that follows one robot through the world, so its travel shows against the grid.

use gentrack_robot::Kinematics;
use gentrack_robot::constants::NUM_JOINTS;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::{Camera, Image, Mannequin, Stage, render};

/// Where the camera looks, metres above the ground: about the G1's waist.
const LOOK_HEIGHT: f64 = 0.62;
/// How far below the pelvis a following camera looks: the waist of a standing G1 (pelvis at
/// 0.79 m), lower for a crouch or a crawl, higher on a slope.
const LOOK_BELOW_PELVIS: f64 = 0.17;
/// The camera's elevation above the horizontal, radians.
const ELEVATION: f64 = 0.22;
/// The robots' turn from facing the camera: a three-quarter view shows depth and profile.
const THREE_QUARTER: f64 = -0.6;
/// Height the picture must hold, metres (the G1 is 1.32 m; arms raised reach higher).
const FRAME_HEIGHT: f64 = 1.75;

/// The heading (yaw about z) of a root pose's forward (x) axis.
pub fn heading(root: &Isometry3<f64>) -> f64 {
    let f = root.rotation * Vector3::x();
    f.y.atan2(f.x)
}

/// `root` moved over the ground so its pelvis is above `at` and its heading is `facing`
/// (radians about z); its height, roll and pitch kept.
pub fn stand_at(root: &Isometry3<f64>, at: [f64; 2], facing: f64) -> Isometry3<f64> {
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), facing - heading(root));
    Isometry3::from_parts(
        Translation3::new(at[0], at[1], root.translation.z),
        turn * root.rotation,
    )
}

/// One pose of the robot and its colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Posed {
    pub root: Isometry3<f64>,
    pub q: [f64; NUM_JOINTS],
    pub color: [f64; 3],
}

/// The distance at which a camera of aspect `aspect` holds `half_width` either side of its
/// target and [`FRAME_HEIGHT`] in height.
fn framing_distance(half_width: f64, aspect: f64) -> f64 {
    let tan = (0.5 * crate::trace::FIELD_OF_VIEW_DEG.to_radians()).tan();
    let for_height = 0.5 * FRAME_HEIGHT / tan;
    let for_width = half_width / (tan * aspect);
    for_height.max(for_width) + 0.6
}

/// `poses` side by side, `spacing` metres apart from left to right, each about its own pelvis
/// and turned to one three-quarter view, in a `width` x `height` picture.
pub fn side_by_side(
    mannequin: &Mannequin,
    kin: &Kinematics,
    poses: &[Posed],
    spacing: f64,
    width: u32,
    height: u32,
) -> Image {
    let aspect = f64::from(width) / f64::from(height.max(1));
    let n = poses.len().max(1) as f64;
    let half_width = 0.5 * spacing * (n - 1.0) + 0.45;
    let target = Point3::new(0.0, 0.0, LOOK_HEIGHT);
    // Seen from +x: the camera's right is +y.
    let camera = Camera::orbit(
        target,
        0.0,
        framing_distance(half_width, aspect),
        ELEVATION,
        width,
        height,
    );
    let right = camera.right();
    let facing = std::f64::consts::PI + THREE_QUARTER;
    let mut prims = Vec::new();
    for (k, p) in poses.iter().enumerate() {
        let offset = (k as f64 - 0.5 * (n - 1.0)) * spacing * right;
        let root = stand_at(&p.root, [offset.x, offset.y], facing);
        prims.extend(mannequin.primitives(kin, &root, &p.q, p.color));
    }
    render(&prims, &camera, &Stage::default())
}

/// A camera that follows a robot: aimed just below its pelvis `root`, from a fixed world
/// direction `azimuth`, so the grid moves as the robot travels.
pub fn following(root: &Isometry3<f64>, azimuth: f64, width: u32, height: u32) -> Camera {
    let aspect = f64::from(width) / f64::from(height.max(1));
    let t = root.translation;
    let target = Point3::new(t.x, t.y, t.z - LOOK_BELOW_PELVIS);
    Camera::orbit(
        target,
        azimuth,
        framing_distance(0.8, aspect),
        ELEVATION,
        width,
        height,
    )
}

/// The robot at one pose, seen by `camera`.
pub fn single(mannequin: &Mannequin, kin: &Kinematics, pose: &Posed, camera: &Camera) -> Image {
    let prims = mannequin.primitives(kin, &pose.root, &pose.q, pose.color);
    render(&prims, camera, &Stage::default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standing_at_a_place_keeps_height_and_tilt_and_sets_the_heading() {
        let root = Isometry3::from_parts(
            Translation3::new(3.0, -2.0, 0.7),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 1.3),
        );
        let moved = stand_at(&root, [0.5, 0.25], -0.4);
        assert_eq!(moved.translation.vector, Vector3::new(0.5, 0.25, 0.7));
        assert!((heading(&moved) + 0.4).abs() < 1e-12);
        let up = |r: &Isometry3<f64>| (r.rotation * Vector3::z()).z;
        assert!((up(&moved) - up(&root)).abs() < 1e-12, "the tilt is kept");
    }

    #[test]
    fn side_by_side_robots_appear_left_to_right_in_their_colours() {
        let model = gentrack_robot::Model::load_g1().expect("the registry G1 (deploy/setup.sh)");
        let kin = Kinematics::new(&model);
        let m = Mannequin::new(&model);
        let q = gentrack_robot::constants::default_pose();
        let root = Isometry3::translation(5.0, 5.0, 0.793);
        let blue = [0.1, 0.2, 0.9];
        let red = [0.9, 0.15, 0.1];
        let poses = [
            Posed {
                root,
                q,
                color: blue,
            },
            Posed {
                root,
                q,
                color: red,
            },
        ];
        let image = side_by_side(&m, &kin, &poses, 0.9, 160, 120);
        // Count strongly blue and strongly red pixels in each half.
        let mut counts = [[0u32; 2]; 2];
        for y in 0..image.height {
            for x in 0..image.width {
                let [r, g, b] = image.pixel(x, y).map(i32::from);
                let half = usize::from(x >= image.width / 2);
                if b > r + 100 && b > g + 80 {
                    counts[half][0] += 1;
                }
                if r > b + 100 && r > g + 100 {
                    counts[half][1] += 1;
                }
            }
        }
        assert!(counts[0][0] > 100 && counts[0][1] == 0, "left: {counts:?}");
        assert!(counts[1][1] > 100 && counts[1][0] == 0, "right: {counts:?}");
    }
}
