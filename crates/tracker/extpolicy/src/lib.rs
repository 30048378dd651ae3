//! Externally trained G1 tracking policies, run in pure Rust: holosoma-inference's
//! whole-body-tracking ONNX models (SPEC.md sections 10-11) through the tract ONNX runtime, and
//! the bridge between ONNX and the project's own tracker checkpoints ([`import`], [`export`]).
//!
//! The policies were trained in another simulator, so running them in ours is a sim-to-sim check
//! of our physics; their observation is a generic tracking command, so they also track any
//! reference (the evaluation's `external` controllers). The ONNX graph carries its own reference
//! (a 131 s dance at 50 Hz: joint positions and velocities, the torso pose) indexed by an input
//! `time_step`, its PD gains and its training configuration in the metadata.
//!
//! The observation is the tracking MDP's holosoma layout (154 numbers, see
//! `gentrack_tracking::layout`). Actions map to PD targets by `q* = q_default + scale a`: the PPO
//! policy with `scale = 0.25 effort / kp` (as the project's trackers), the FastSAC policy with
//! scale 1 (its outputs are radian offsets already).

use std::path::{Path, PathBuf};

use gentrack_robot::constants::{JOINTS, NUM_JOINTS, default_pose};
use gentrack_sim::RobotState;
use gentrack_tracking::{MotionCommand, holosoma_observation};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use tract_onnx::prelude::*;

pub mod bench;
pub mod export;
pub mod import;
mod onnx;
pub mod sim2sim;

/// Registry package and members of the policies.
pub const PACKAGE: &str = "holosoma-inference";
pub const DANCE_MEMBER: &str = "holosoma_inference/models/wbt/ppo_g1_29dof_dancing.onnx";
pub const FASTSAC_DANCE_MEMBER: &str =
    "holosoma_inference/models/wbt/fastsac_g1_29dof_dancing.onnx";

/// Observation length (the tracking MDP's holosoma layout).
pub const OBS_DIM: usize = gentrack_tracking::layout::HOLOSOMA_OBS;
/// Rate of the policy and of its baked-in reference (Hz).
pub const POLICY_HZ: f64 = 50.0;

/// How a policy's raw actions become PD targets: `q* = q_default + scale a`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionScale {
    /// `scale = 0.25 effort / kp` (SPEC.md section 2): holosoma's PPO policy, and ours.
    Effort,
    /// `scale = 1`: holosoma's FastSAC policy, whose outputs are radian offsets already.
    Unit,
}

impl ActionScale {
    pub fn scale(self, joint: usize) -> f64 {
        match self {
            ActionScale::Effort => JOINTS[joint].motor.action_scale(),
            ActionScale::Unit => 1.0,
        }
    }
}

/// Why the policy could not be loaded or run. Names the file and the reason.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("{path}: {reason}")]
    Load { path: PathBuf, reason: String },
    #[error("{path}: metadata '{key}': {reason}")]
    Metadata {
        path: PathBuf,
        key: String,
        reason: String,
    },
    #[error("{path}: inference failed: {reason}")]
    Run { path: PathBuf, reason: String },
    #[error(transparent)]
    Asset(#[from] gentrack_assets::AssetError),
    #[error("measuring the rollout: {0}")]
    Metrics(#[from] gentrack_metrics::MetricsError),
    /// An ONNX graph that is not the kind the importer reads, naming the node (or metadata key)
    /// and what was expected there.
    #[error("{path}: {at}: {reason}")]
    Graph {
        path: PathBuf,
        at: String,
        reason: String,
    },
    #[error("{path}: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error(transparent)]
    Policy(Box<gentrack_policy::PolicyError>),
}

impl From<gentrack_policy::PolicyError> for PolicyError {
    fn from(e: gentrack_policy::PolicyError) -> Self {
        PolicyError::Policy(Box::new(e))
    }
}

/// The reference baked into the policy, at 50 Hz.
#[derive(Debug, Clone)]
pub struct BakedReference {
    pub joint_pos: Vec<[f64; NUM_JOINTS]>,
    pub joint_vel: Vec<[f64; NUM_JOINTS]>,
    /// World pose of `torso_link`.
    pub torso_pos: Vec<Vector3<f64>>,
    pub torso_rot: Vec<UnitQuaternion<f64>>,
}

impl BakedReference {
    pub fn frames(&self) -> usize {
        self.joint_pos.len()
    }

    pub fn duration_s(&self) -> f64 {
        self.frames().saturating_sub(1) as f64 / POLICY_HZ
    }

    /// The command of frame `t` (the last frame past the end, as the graph clamps it).
    pub fn command(&self, t: usize) -> MotionCommand<'_> {
        let t = t.min(self.frames() - 1);
        MotionCommand {
            joint_pos: &self.joint_pos[t],
            joint_vel: &self.joint_vel[t],
            anchor_rot: self.torso_rot[t],
        }
    }
}

/// The loaded policy.
pub struct ExternalPolicy {
    path: PathBuf,
    plan: std::sync::Arc<TypedRunnableModel>,
    /// PD gains from the metadata (canonical order), for checking against ours.
    pub kp: [f64; NUM_JOINTS],
    pub kd: [f64; NUM_JOINTS],
    pub reference: BakedReference,
    pub action_scale: ActionScale,
}

impl std::fmt::Debug for ExternalPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ExternalPolicy")
            .field("path", &self.path)
            .field("frames", &self.reference.frames())
            .finish()
    }
}

fn metadata(model: &InferenceModel, path: &Path, key: &str) -> Result<String, PolicyError> {
    let err = |reason: &str| PolicyError::Metadata {
        path: path.to_owned(),
        key: key.to_owned(),
        reason: reason.to_owned(),
    };
    let tensor = model
        .properties
        .get(&format!("onnx.metadata_props.{key}"))
        .ok_or_else(|| err("missing"))?;
    tensor
        .try_as_plain_ram()
        .and_then(|v| v.to_scalar::<String>().cloned())
        .map_err(|e| err(&e.to_string()))
}

fn metadata_array(
    model: &InferenceModel,
    path: &Path,
    key: &str,
) -> Result<[f64; NUM_JOINTS], PolicyError> {
    let err = |reason: String| PolicyError::Metadata {
        path: path.to_owned(),
        key: key.to_owned(),
        reason,
    };
    let values: Vec<f64> =
        serde_json::from_str(&metadata(model, path, key)?).map_err(|e| err(e.to_string()))?;
    values
        .try_into()
        .map_err(|v: Vec<f64>| err(format!("{} values, expected 29", v.len())))
}

impl ExternalPolicy {
    /// The holosoma PPO dance policy from the asset cache.
    pub fn load_dance() -> Result<ExternalPolicy, PolicyError> {
        let cache = gentrack_assets::AssetCache::locate()?;
        ExternalPolicy::load(&cache.file(PACKAGE, DANCE_MEMBER)?, ActionScale::Effort)
    }

    /// The holosoma FastSAC dance policy from the asset cache.
    pub fn load_fastsac() -> Result<ExternalPolicy, PolicyError> {
        let cache = gentrack_assets::AssetCache::locate()?;
        ExternalPolicy::load(
            &cache.file(PACKAGE, FASTSAC_DANCE_MEMBER)?,
            ActionScale::Unit,
        )
    }

    /// Loads a holosoma whole-body-tracking ONNX policy (or one `gentrack tracker export` wrote
    /// in its layout) and reads out its baked reference, if it has one.
    pub fn load(path: &Path, action_scale: ActionScale) -> Result<ExternalPolicy, PolicyError> {
        let load = |e: anyhow_like::Error| PolicyError::Load {
            path: path.to_owned(),
            reason: e.to_string(),
        };
        let model = tract_onnx::onnx().model_for_path(path).map_err(load)?;
        let names: Vec<String> = serde_json::from_str(&metadata(&model, path, "dof_names")?)
            .map_err(|e| PolicyError::Metadata {
                path: path.to_owned(),
                key: "dof_names".into(),
                reason: e.to_string(),
            })?;
        let canonical: Vec<&str> = JOINTS.iter().map(|j| j.name).collect();
        if names != canonical {
            return Err(PolicyError::Metadata {
                path: path.to_owned(),
                key: "dof_names".into(),
                reason: format!("joint order {names:?} is not the canonical G1 order"),
            });
        }
        let kp = metadata_array(&model, path, "kp")?;
        let kd = metadata_array(&model, path, "kd")?;
        // An exported tracker of the own layout has no `time_step`; holosoma's have both inputs.
        let with_time = model.inputs.len() >= 2;
        let plan = model
            .with_input_fact(0, f32::fact([1, OBS_DIM]).into())
            .and_then(|m| {
                if with_time {
                    m.with_input_fact(1, f32::fact([1, 1]).into())
                } else {
                    Ok(m)
                }
            })
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(load)?;
        let mut policy = ExternalPolicy {
            path: path.to_owned(),
            plan,
            kp,
            kd,
            reference: BakedReference {
                joint_pos: vec![],
                joint_vel: vec![],
                torso_pos: vec![],
                torso_rot: vec![],
            },
            action_scale,
        };
        if policy.plan.model().outputs.len() >= 5 {
            policy.reference = policy.read_reference()?;
        }
        Ok(policy)
    }

    /// Whether the graph carries a reference of its own (`sim2sim` needs one).
    pub fn has_reference(&self) -> bool {
        self.reference.frames() > 0
    }

    /// PD targets for a raw action: `q_default + scale a`.
    pub fn targets(&self, action: &[f32; NUM_JOINTS]) -> [f64; NUM_JOINTS] {
        let default = default_pose();
        std::array::from_fn(|j| default[j] + self.action_scale.scale(j) * action[j] as f64)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn run(&self, obs: &[f32; OBS_DIM], time_step: usize) -> Result<TVec<TValue>, PolicyError> {
        let run = |e: anyhow_like::Error| PolicyError::Run {
            path: self.path.clone(),
            reason: e.to_string(),
        };
        let obs = Tensor::from_shape(&[1, OBS_DIM], obs).map_err(run)?;
        let mut inputs: TVec<TValue> = tvec![obs.into()];
        if self.plan.model().inputs.len() >= 2 {
            inputs.push(
                Tensor::from_shape(&[1, 1], &[time_step as f32])
                    .map_err(run)?
                    .into(),
            );
        }
        self.plan.run(inputs).map_err(run)
    }

    fn output(&self, outputs: &TVec<TValue>, i: usize) -> Result<Vec<f64>, PolicyError> {
        let values = outputs[i]
            .try_as_plain_ram()
            .and_then(|v| {
                v.as_slice::<f32>()
                    .map(|s| s.iter().map(|&x| x as f64).collect())
            })
            .map_err(|e| PolicyError::Run {
                path: self.path.clone(),
                reason: e.to_string(),
            })?;
        Ok(values)
    }

    /// Reads the reference tables by stepping `time_step` until the graph's index clamps (the graph
    /// clips `time_step` to its last frame, so the first repeated row marks the end).
    fn read_reference(&self) -> Result<BakedReference, PolicyError> {
        let zero = [0.0f32; OBS_DIM];
        let mut r = BakedReference {
            joint_pos: vec![],
            joint_vel: vec![],
            torso_pos: vec![],
            torso_rot: vec![],
        };
        let mut last: Option<Vec<f64>> = None;
        for t in 0.. {
            let out = self.run(&zero, t)?;
            let jp = self.output(&out, 1)?;
            let jv = self.output(&out, 2)?;
            let pos = self.output(&out, 3)?;
            let quat = self.output(&out, 4)?;
            let row: Vec<f64> = jp
                .iter()
                .chain(&jv)
                .chain(&pos)
                .chain(&quat)
                .copied()
                .collect();
            if last.as_ref() == Some(&row) {
                break;
            }
            r.joint_pos.push(jp.try_into().expect("29 joint positions"));
            r.joint_vel
                .push(jv.try_into().expect("29 joint velocities"));
            r.torso_pos.push(Vector3::new(pos[0], pos[1], pos[2]));
            // The graph stores the torso quaternion as x, y, z, w.
            r.torso_rot
                .push(UnitQuaternion::from_quaternion(Quaternion::new(
                    quat[3], quat[0], quat[1], quat[2],
                )));
            last = Some(row);
        }
        Ok(r)
    }

    /// The raw action (29, canonical order) for an observation at reference frame `time_step`.
    pub fn act(
        &self,
        obs: &[f32; OBS_DIM],
        time_step: usize,
    ) -> Result<[f32; NUM_JOINTS], PolicyError> {
        let out = self.run(obs, time_step)?;
        let a = self.output(&out, 0)?;
        Ok(std::array::from_fn(|j| a[j] as f32))
    }
}

/// Builds the 154-number observation at reference frame `t` of the baked reference, for a robot
/// whose `torso_link` has world orientation `torso_rot`.
pub fn observation(
    robot: &RobotState,
    torso_rot: &UnitQuaternion<f64>,
    last_action: &[f32; NUM_JOINTS],
    reference: &BakedReference,
    t: usize,
) -> [f32; OBS_DIM] {
    let mut obs = Vec::with_capacity(OBS_DIM);
    holosoma_observation(
        robot,
        torso_rot,
        last_action,
        &reference.command(t),
        &mut obs,
    );
    obs.try_into().expect("the holosoma layout's length")
}

/// tract's error type, named once.
mod anyhow_like {
    pub type Error = tract_onnx::prelude::TractError;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dance_policy_loads_with_our_gains_and_a_131_s_reference() {
        let p = ExternalPolicy::load_dance().unwrap();
        assert_eq!(p.reference.frames(), 6574);
        assert!(
            (p.reference.duration_s() - 131.46).abs() < 0.05,
            "{}",
            p.reference.duration_s()
        );
        for (j, spec) in JOINTS.iter().enumerate() {
            assert!(
                (p.kp[j] - spec.motor.kp()).abs() < 1e-6,
                "{} kp {} vs ours {}",
                spec.name,
                p.kp[j],
                spec.motor.kp()
            );
            assert!(
                (p.kd[j] - spec.motor.kd()).abs() < 1e-6,
                "{} kd {} vs ours {}",
                spec.name,
                p.kd[j],
                spec.motor.kd()
            );
        }
        // The torso frame sits at the waist, a few centimetres above a standing pelvis (0.76-0.79 m).
        let z = p.reference.torso_pos[0].z;
        assert!((0.78..0.9).contains(&z), "torso starts at {z} m");
        let a = p.act(&[0.0; OBS_DIM], 0).unwrap();
        assert!(a.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn observation_layout_matches_the_spec() {
        let reference = BakedReference {
            joint_pos: vec![[0.5; NUM_JOINTS]],
            joint_vel: vec![[-0.25; NUM_JOINTS]],
            torso_pos: vec![Vector3::zeros()],
            torso_rot: vec![UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3)],
        };
        let robot = RobotState {
            root_pos: Vector3::zeros(),
            root_rot: UnitQuaternion::identity(),
            root_lin_vel: Vector3::zeros(),
            root_ang_vel: Vector3::new(0.1, 0.2, 0.3),
            q: default_pose(),
            qd: [1.5; NUM_JOINTS],
        };
        let mut last = [0.0f32; NUM_JOINTS];
        last[0] = 500.0;
        let obs = observation(&robot, &UnitQuaternion::identity(), &last, &reference, 0);
        assert_eq!(obs[0], 100.0, "last action clipped");
        assert_eq!(&obs[29..32], &[0.1, 0.2, 0.3]);
        assert!(
            obs[32..61].iter().all(|&v| v == 0.0),
            "dof_pos is relative to the default pose"
        );
        assert!(obs[61..90].iter().all(|&v| v == 1.5));
        assert!(obs[90..119].iter().all(|&v| v == 0.5));
        assert!(obs[119..148].iter().all(|&v| v == -0.25));
        // Yaw 0.3: R00 = cos, R01 = -sin, R10 = sin, R11 = cos, R20 = R21 = 0.
        let (s, c) = 0.3f32.sin_cos();
        let want = [c, -s, s, c, 0.0, 0.0];
        for (a, b) in obs[148..154].iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{:?}", &obs[148..154]);
        }
    }
}
