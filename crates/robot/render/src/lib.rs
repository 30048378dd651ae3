//! Pictures of the G1 a person would rather look at than stick figures: the robot as a
//! mannequin built on its URDF collision primitives (and capsules along its links, where the
//! URDF leaves a body bare), ray-traced in perspective over a ground grid with a directional
//! light and its shadow; stills as PNG and animations as APNG (an animated PNG: every browser
//! plays it, and a viewer without animation shows its first frame).
//!
//! ```no_run
//! use gentrack_render::{Camera, Image, Mannequin, Stage};
//! let model = gentrack_robot::Model::load_g1().unwrap();
//! let mannequin = Mannequin::new(&model);
//! let kin = gentrack_robot::Kinematics::new(&model);
//! let root = nalgebra::Isometry3::translation(0.0, 0.0, 0.79);
//! let q = gentrack_robot::constants::default_pose();
//! let parts = mannequin.primitives(&kin, &root, &q, [0.2, 0.4, 0.85]);
//! let camera = Camera::orbit(nalgebra::Point3::new(0.0, 0.0, 0.7), 30f64.to_radians(), 3.0, 0.4, 256, 256);
//! let image: Image = gentrack_render::render(&parts, &camera, &Stage::default());
//! image.write_png(std::path::Path::new("g1.png")).unwrap();
//! ```

mod image;
mod mannequin;
mod shot;
mod trace;

pub use image::{Image, RenderError, write_apng};
pub use mannequin::Mannequin;
pub use shot::{Posed, following, heading, side_by_side, single, stand_at};
pub use trace::{Camera, FIELD_OF_VIEW_DEG, Primitive, Solid, Stage, render};
