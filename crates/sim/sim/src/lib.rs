//! The physics interface: what the tracker, the evaluator and the actors ask of a simulator, without
//! knowing which engine answers.
//!
//! An [`Engine`] owns a batch of G1s (each isolated from the others: no contacts between robots),
//! each on its own flat ground. Per control step (50 Hz) a caller sets every robot's PD targets, calls
//! [`Engine::step`], which runs [`constants::DECIMATION`] physics steps of [`constants::PHYSICS_DT`]
//! applying `tau = clip(kp (q* - q) - kd qd, +-effort)` each step with armature modelled, and reads
//! back root, joints, the 30 bodies and the foot contacts. [`RobotState::from_clip`] turns a reference
//! frame into a state to reset to (pose and finite-difference velocities).
//!
//! Engines: `gentrack-sim-rapier` (pure Rust, the default) and `gentrack-sim-mujoco` (the reference,
//! behind a feature). [`conformance`] holds test bodies written once and run against each.

pub mod conformance;
pub mod state;

pub use state::{BodyState, Contacts, RobotState};

use gentrack_robot::constants::{NUM_BODIES, NUM_JOINTS};
use nalgebra::Vector3;

/// Standard gravity (m/s^2), downwards along z: MuJoCo's default, which the reference engine reads
/// from the MJCF and the rapier engine is given.
pub const GRAVITY: f64 = 9.81;

/// Errors an engine reports. Each names what failed and why.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{engine}: cannot build the model from {source_file}: {reason}")]
    Build {
        engine: &'static str,
        source_file: String,
        reason: String,
    },
    #[error("{engine}: environment {env} out of range (batch of {batch})")]
    BadEnv {
        engine: &'static str,
        env: usize,
        batch: usize,
    },
    #[error("{engine}: {reason}")]
    Other {
        engine: &'static str,
        reason: String,
    },
}

/// Settings shared by every engine. Defaults are SPEC.md section 2.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Physics step (s). Default [`gentrack_robot::constants::PHYSICS_DT`] (0.005).
    pub physics_dt: f64,
    /// Physics steps per control step. Default [`gentrack_robot::constants::DECIMATION`] (4).
    pub decimation: usize,
    /// Ground friction coefficient. Default 1.0.
    pub friction: f64,
    /// Number of robots. Default 1.
    pub num_envs: usize,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            physics_dt: gentrack_robot::constants::PHYSICS_DT,
            decimation: gentrack_robot::constants::DECIMATION,
            friction: 1.0,
            num_envs: 1,
        }
    }
}

impl SimConfig {
    /// Control period (s): 0.02 by default.
    pub fn control_dt(&self) -> f64 {
        self.physics_dt * self.decimation as f64
    }
}

/// The physical parameters of one robot that domain randomisation varies (SPEC.md section 4).
/// They belong to the robot, not to its state: they persist across [`Engine::reset`].
#[derive(Debug, Clone, PartialEq)]
pub struct RobotPhysics {
    /// Coulomb friction coefficient between this robot and its ground.
    pub friction: f64,
    /// Shift of the torso link's centre of mass, in the torso frame (m).
    pub torso_com_offset: Vector3<f64>,
}

impl RobotPhysics {
    /// The parameters every robot of an engine built from `cfg` starts with.
    pub fn nominal(cfg: &SimConfig) -> RobotPhysics {
        RobotPhysics {
            friction: cfg.friction,
            torso_com_offset: Vector3::zeros(),
        }
    }

    /// Refuses parameters no engine can simulate, naming the field.
    pub fn check(&self, engine: &'static str) -> Result<(), SimError> {
        let bad = |reason: String| Err(SimError::Other { engine, reason });
        if !(self.friction.is_finite() && self.friction >= 0.0) {
            return bad(format!(
                "robot physics: friction must be non-negative, got {}",
                self.friction
            ));
        }
        // A torso is about 0.3 m tall: a larger shift is a unit error, not a randomisation.
        if !self
            .torso_com_offset
            .iter()
            .all(|x| x.is_finite() && x.abs() <= 0.2)
        {
            return bad(format!(
                "robot physics: torso_com_offset must be within 0.2 m on each axis, got {:?}",
                self.torso_com_offset.as_slice()
            ));
        }
        Ok(())
    }
}

/// A batch of simulated G1s.
pub trait Engine: Send {
    /// Engine name for reports (`"rapier"`, `"mujoco"`).
    fn name(&self) -> &'static str;
    fn config(&self) -> &SimConfig;
    fn num_envs(&self) -> usize {
        self.config().num_envs
    }
    /// Places robot `env` in `state` (pose and velocities), clearing contacts and PD history.
    fn reset(&mut self, env: usize, state: &RobotState);
    /// PD position targets (rad, canonical order) held over the next control step.
    fn set_targets(&mut self, env: usize, q_target: &[f64; NUM_JOINTS]);
    /// Advances every robot by one control step.
    fn step(&mut self);
    /// Root and joint state of robot `env`.
    fn robot_state(&self, env: usize) -> RobotState;
    /// World pose and velocity of the 30 bodies of robot `env`.
    fn body_states(&self, env: usize) -> [BodyState; NUM_BODIES];
    /// Ground contact of robot `env` after the last step.
    fn contacts(&self, env: usize) -> Contacts;
    /// Torques (N m) the actuators applied in the last physics step.
    fn applied_torques(&self, env: usize) -> [f64; NUM_JOINTS];
    /// Gives robot `env` new physical parameters, kept until the next call (resets keep them).
    /// The robot's state is unchanged.
    fn set_robot_physics(&mut self, env: usize, physics: &RobotPhysics) -> Result<(), SimError>;
    /// The physical parameters robot `env` runs with.
    fn robot_physics(&self, env: usize) -> RobotPhysics;
    /// A push: adds `lin` (m/s) and `ang` (rad/s), both in the world frame, to the root's velocity
    /// (pelvis origin), leaving joints, contacts and solver history as they are, as Isaac Lab's
    /// `push_by_setting_velocity` does.
    fn push(&mut self, env: usize, lin: &Vector3<f64>, ang: &Vector3<f64>);
}

/// PD torque of one joint with the effort clip (SPEC.md section 2).
#[inline]
pub fn pd_torque(kp: f64, kd: f64, effort: f64, q_target: f64, q: f64, qd: f64) -> f64 {
    (kp * (q_target - q) - kd * qd).clamp(-effort, effort)
}
