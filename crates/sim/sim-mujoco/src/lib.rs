//! GenTrack's reference physics engine: [`gentrack_sim::Engine`] on MuJoCo 3.17, through
//! `mujoco-rs`. It simulates holosoma's `g1_29dof.xml` (the MJCF twin of the URDF that
//! `gentrack-robot` loads) on a flat floor, with the PD control, effort limits and armature of
//! SPEC.md section 2, so that the pure-Rust engine and trained policies can be checked against
//! the simulator the external policies were validated in (SPEC.md section 11).
//!
//! **Without the `mujoco` feature this crate is an empty library**: the workspace then builds and
//! tests without libmujoco. With it (`cargo test --features gentrack-sim-mujoco/mujoco`, after
//! `deploy/setup.sh`), mujoco-rs links against the registry's `libmujoco.so.3.17.0`:
//! `.cargo/config.toml` points `MUJOCO_DYNAMIC_LINK_DIR` at the unpacked wheel's folder, where
//! set-up makes the `libmujoco.so` link the linker looks for, and `build.rs` adds an rpath to
//! that folder so the test binaries find the library at run time.
//!
//! - [`scene`]: the MJCF made loadable (no meshes, a floor) and the name-to-address layout.
//! - [`engine`]: [`MujocoEngine`], a batch of robots, one `MjData` each on a shared `MjModel`.
//!
//! ```no_run
//! # #[cfg(feature = "mujoco")] {
//! use gentrack_sim::{Engine, RobotState, SimConfig};
//! use gentrack_sim_mujoco::MujocoEngine;
//! let mut engine = MujocoEngine::new(SimConfig::default()).unwrap();
//! let q = gentrack_robot::constants::default_pose();
//! let state = RobotState::at_rest(nalgebra::Isometry3::translation(0.0, 0.0, 0.8), q);
//! engine.reset(0, &state);
//! engine.set_targets(0, &q);
//! engine.step(); // 4 physics steps of 5 ms
//! assert!(engine.robot_state(0).root_pos.z < 0.8);
//! # }
//! ```

/// The engine's name in reports and errors.
pub const ENGINE_NAME: &str = "mujoco";

#[cfg(feature = "mujoco")]
pub mod engine;
#[cfg(feature = "mujoco")]
pub mod scene;

#[cfg(feature = "mujoco")]
pub use engine::MujocoEngine;
/// The bindings this engine is built on, for callers that inspect [`MujocoEngine::model`].
#[cfg(feature = "mujoco")]
pub use mujoco_rs;
