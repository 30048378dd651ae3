//! Sim-to-sim: the external policy tracks its own dance in one of our engines.
//!
//! The run follows SPEC.md section 11: start at frame 0 with the reference joints and joint
//! velocities, the pelvis placed from the reference torso pose through FK and lowered until the
//! lowest collision point touches the floor; then at 50 Hz observe, act, hold the PD targets for one
//! control step, and advance the reference by one frame. No randomisation, no noise. The run goes to
//! the end of the clip (termination off, as the evaluation protocol says); reference and execution
//! are then exported at 30 FPS and measured by `gentrack-metrics`, the code every tracker's
//! evaluation uses (fall-only rule, MPJPE, E_g, MPJVE, RootVelErr).

use gentrack_metrics::{Trajectory, protocol};
use gentrack_robot::constants::{ANCHOR_BODY, NUM_JOINTS};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::{Engine, RobotState};
use nalgebra::{Isometry3, Translation3, Vector3};

use crate::{BakedReference, ExternalPolicy, POLICY_HZ, PolicyError, observation};

/// What one sim-to-sim run measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Sim2SimReport {
    pub engine: String,
    pub frames: usize,
    pub duration_s: f64,
    /// Time (s) at which the fall rule first tripped at 30 FPS; `None` if it never did.
    pub fell_at_s: Option<f64>,
    /// Seconds tracked before the first fall (the whole clip without one).
    pub survived_s: f64,
    /// The protocol's metrics over the 30 FPS export (see `gentrack-metrics`).
    pub mpjpe_mm: f64,
    pub e_g_mm: f64,
    pub mpjve_mps: f64,
    pub root_vel_err_mps: f64,
    pub joint_error_mean_rad: f64,
    pub pelvis_height_error_mean_m: f64,
    pub pelvis_height_error_max_m: f64,
    pub final_horizontal_drift_m: f64,
    /// Control steps per second of wall time, policy included.
    pub steps_per_s: f64,
}

/// The reference's pelvis pose at frame `t`, placed so that its torso has the baked pose.
pub fn reference_root(kin: &Kinematics, r: &BakedReference, t: usize) -> Isometry3<f64> {
    let torso_in_pelvis = kin.body_poses(&Isometry3::identity(), &r.joint_pos[t])[ANCHOR_BODY];
    Isometry3::from_parts(Translation3::from(r.torso_pos[t]), r.torso_rot[t])
        * torso_in_pelvis.inverse()
}

/// The state of frame 0 (reference joints and joint velocities, pelvis from the torso pose, at
/// rest otherwise) lowered so the lowest collision point touches the floor, and that height shift.
pub fn start_state(kin: &Kinematics, model: &Model, r: &BakedReference) -> (RobotState, f64) {
    let root0 = reference_root(kin, r, 0);
    let lowest = model.lowest_collider_z(&kin.body_poses(&root0, &r.joint_pos[0]));
    let state = RobotState {
        root_pos: root0.translation.vector - Vector3::new(0.0, 0.0, lowest),
        root_rot: root0.rotation,
        root_lin_vel: Vector3::zeros(),
        root_ang_vel: Vector3::zeros(),
        q: r.joint_pos[0],
        qd: r.joint_vel[0],
    };
    (state, -lowest)
}

/// Runs the policy for `frames` frames of its reference (all of them if `None`), calling
/// `progress` with the number of frames done after each control step.
pub fn run(
    engine: &mut dyn Engine,
    policy: &ExternalPolicy,
    model: &Model,
    frames: Option<usize>,
    progress: &mut dyn FnMut(usize),
) -> Result<Sim2SimReport, PolicyError> {
    let kin = Kinematics::new(model);
    let r = &policy.reference;
    let frames = frames.unwrap_or(r.frames()).min(r.frames());
    let (start, shift) = start_state(&kin, model, r);
    let floor_shift = Vector3::new(0.0, 0.0, shift);
    engine.reset(0, &start);

    let mut last_action = [0.0f32; NUM_JOINTS];
    let (mut jerr, mut herr_sum, mut herr_max) = (0.0, 0.0, 0.0f64);
    let mut drift = 0.0;
    let mut reference = Trajectory::new(POLICY_HZ);
    let mut execution = Trajectory::new(POLICY_HZ);
    let clock = std::time::Instant::now();
    for t in 0..frames {
        let state = engine.robot_state(0);
        let bodies = engine.body_states(0);
        let reference_root = reference_root(&kin, r, t);
        let ref_root = Isometry3::from_parts(
            Translation3::from(reference_root.translation.vector + floor_shift),
            reference_root.rotation,
        );
        reference.push_poses(&kin.body_poses(&ref_root, &r.joint_pos[t]));
        execution.push_poses(&bodies.map(|b| b.pose));
        jerr += (0..NUM_JOINTS)
            .map(|j| (state.q[j] - r.joint_pos[t][j]).abs())
            .sum::<f64>()
            / NUM_JOINTS as f64;
        let herr = (state.root_pos.z - ref_root.translation.z).abs();
        herr_sum += herr;
        herr_max = herr_max.max(herr);
        drift = (state.root_pos.xy() - ref_root.translation.vector.xy()).norm();

        let torso = bodies[ANCHOR_BODY].pose.rotation;
        let obs = observation(&state, &torso, &last_action, r, t);
        let action = policy.act(&obs, t)?;
        engine.set_targets(0, &policy.targets(&action));
        engine.step();
        last_action = action;
        progress(t + 1);
    }
    let elapsed = clock.elapsed().as_secs_f64();
    let n = frames.max(1) as f64;
    let duration_s = frames.saturating_sub(1) as f64 / POLICY_HZ;
    let case = gentrack_metrics::evaluate(
        &reference.resample(protocol::EXPORT_FPS),
        &execution.resample(protocol::EXPORT_FPS),
    )?;
    let fell_at = case
        .first_fall_frame
        .map(|f| f as f64 / protocol::EXPORT_FPS);
    Ok(Sim2SimReport {
        engine: engine.name().to_owned(),
        frames,
        duration_s,
        fell_at_s: fell_at,
        survived_s: fell_at.unwrap_or(duration_s),
        mpjpe_mm: case.mpjpe_mm(),
        e_g_mm: case.e_g_mm(),
        mpjve_mps: case.mpjve_mps(),
        root_vel_err_mps: case.root_vel_err_mps(),
        joint_error_mean_rad: jerr / n,
        pelvis_height_error_mean_m: herr_sum / n,
        pelvis_height_error_max_m: herr_max,
        final_horizontal_drift_m: drift,
        steps_per_s: n / elapsed.max(1e-9),
    })
}

/// The policy's baked reference as a clip (50 FPS, the pelvis placed from the torso pose through
/// FK), so that it can be hashed, exported and evaluated like any library clip.
pub fn reference_clip(kin: &Kinematics, r: &BakedReference) -> gentrack_motion::Clip {
    let roots: Vec<Isometry3<f64>> = (0..r.frames()).map(|t| reference_root(kin, r, t)).collect();
    gentrack_motion::Clip {
        fps: POLICY_HZ,
        root_pos: roots.iter().map(|p| p.translation.vector).collect(),
        root_rot: roots.iter().map(|p| p.rotation).collect(),
        joints: r.joint_pos.clone(),
        scene: Vec::new(),
    }
}
