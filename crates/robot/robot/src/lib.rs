//! The Unitree G1 humanoid (29 actuated joints, `g1_29dof_rev_1_0`) as GenTrack sees it.
//!
//! - [`constants`]: the one table of joint, motor, gain and timing numbers (SPEC.md sections 1-2).
//! - [`model`]: the kinematic tree loaded from the registry URDF with primitive collisions: 30 movable
//!   bodies in canonical depth-first order, 29 revolute joints, inertials and collision shapes, with
//!   the URDF's fixed links merged into the body that carries them.
//! - [`fk`]: forward kinematics of all 30 bodies from a root pose and 29 joint angles.
//!
//! ```no_run
//! use gentrack_robot::{Model, Kinematics};
//! let model = Model::load_g1().unwrap();
//! let fk = Kinematics::new(&model);
//! let q = gentrack_robot::constants::default_pose();
//! let poses = fk.body_poses(&nalgebra::Isometry3::translation(0.0, 0.0, 0.76), &q);
//! assert_eq!(poses.len(), gentrack_robot::constants::NUM_BODIES);
//! ```

pub mod constants;
pub mod error;
pub mod fk;
pub mod model;

pub use constants::{NUM_BODIES, NUM_JOINTS};
pub use error::RobotError;
pub use fk::Kinematics;
pub use model::{Body, Collider, Inertial, Joint, Model, Shape};
