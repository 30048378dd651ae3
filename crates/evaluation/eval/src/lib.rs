//! The tracker evaluation of the paper (SPEC.md section 6): every reference of a split rolled out
//! from frame 0 to its end with termination off, no observation noise, no reset perturbation and no
//! randomisation; reference and execution exported at 30 FPS and measured by `gentrack-metrics`,
//! pooled frame-micro per split and over all splits.
//!
//! A [`Controller`] is whatever turns the robot's state into PD targets: a tracker checkpoint of
//! either actor layout ([`Tracker`]: trained here, or imported), an external ONNX policy run by
//! tract on any reference ([`External`]: holosoma's, its command built from the case's
//! reference), or the plain PD baseline ([`HoldReference`]) that holds the reference joint
//! angles. Every controller is run by the same [`rollout`] and measured by the same code.
//!
//! Placement: the robot starts in the reference's frame-0 state (pose, finite-difference
//! velocities) moved vertically so that its lowest collision point touches the floor, and the
//! whole reference moves with it, so a clip recorded a few millimetres into or above the floor is
//! compared on the floor it is executed on.
//!
//! Above the rollouts: [`run`] evaluates a chosen controller over chosen splits (what
//! `gentrack eval tracker` runs), [`generator`] a generator on a prompt suite (`gentrack eval
//! generator`), and [`final_eval`] a finished loop run's tracker and generator and the baselines
//! under one protocol, cached beside what they measure (the report's paper tables).

pub mod cases;
pub mod final_eval;
pub mod generator;
pub mod run;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use gentrack_extpolicy::ExternalPolicy;
use gentrack_metrics::{CaseMetrics, Pooled, Summary, Trajectory, clips, protocol};
use gentrack_motion::Clip;
use gentrack_robot::constants::{ANCHOR_BODY, NUM_BODIES, NUM_JOINTS};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::{BodyState, Engine, RobotState};
use gentrack_tracking::{MotionCommand, TrackerLayout, holosoma_observation};
use nalgebra::Vector3;

pub use cases::{Case, load_cases};

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Split(#[from] gentrack_splits::SplitError),
    #[error(transparent)]
    Library(#[from] gentrack_library::LibraryError),
    #[error(transparent)]
    Policy(#[from] gentrack_extpolicy::PolicyError),
    #[error(transparent)]
    Motion(#[from] gentrack_motion::MotionError),
    #[error(transparent)]
    Corpus(#[from] Box<gentrack_corpus::CorpusError>),
    #[error("case `{case}`: {source}")]
    Metrics {
        case: String,
        source: gentrack_metrics::MetricsError,
    },
    #[error("{0}")]
    Controller(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Turns the robot's state into PD targets, one control step at a time.
pub trait Controller {
    fn name(&self) -> String;
    /// Whether this controller can run `case` (every controller here runs any reference; a
    /// controller bound to one clip would say no to the others, which are then skipped).
    fn accepts(&self, _case: &Case) -> bool {
        true
    }
    /// Called before a case's first step with the reference as it is run: at the control rate,
    /// placed on the floor with the robot.
    fn begin(&mut self, case: &Case, reference: &Clip) -> Result<(), EvalError>;
    /// PD targets for control step `t` of the case.
    fn act(
        &mut self,
        t: usize,
        robot: &RobotState,
        bodies: &[BodyState; NUM_BODIES],
    ) -> Result<[f64; NUM_JOINTS], EvalError>;
}

/// The plain PD baseline: targets are the reference joint angles of the current frame.
#[derive(Debug, Default)]
pub struct HoldReference {
    joints: Vec<[f64; NUM_JOINTS]>,
}

impl Controller for HoldReference {
    fn name(&self) -> String {
        "PD holding the reference joints".into()
    }
    fn begin(&mut self, _case: &Case, reference: &Clip) -> Result<(), EvalError> {
        self.joints = reference.joints.clone();
        Ok(())
    }
    fn act(
        &mut self,
        t: usize,
        _robot: &RobotState,
        _bodies: &[BodyState; NUM_BODIES],
    ) -> Result<[f64; NUM_JOINTS], EvalError> {
        Ok(self.joints[t.min(self.joints.len() - 1)])
    }
}

/// What a controller that follows the reference keeps of a case: the reference at the control
/// rate with its FK poses and velocities, and the last action it observes.
struct Following {
    kin: Kinematics,
    reference: Option<gentrack_tracking::Reference>,
    last: [f32; NUM_JOINTS],
}

impl Following {
    fn new(model: &Model) -> Following {
        Following {
            kin: Kinematics::new(model),
            reference: None,
            last: [0.0; NUM_JOINTS],
        }
    }

    fn begin(&mut self, case: &Case, reference: &Clip) {
        self.reference = Some(gentrack_tracking::Reference::new(
            &case.id,
            reference,
            reference.fps,
            &self.kin,
        ));
        self.last = [0.0; NUM_JOINTS];
    }

    fn reference(&self) -> &gentrack_tracking::Reference {
        self.reference.as_ref().expect("begin runs first")
    }
}

/// An external ONNX policy in holosoma's layout (the paper's external-tracker rows) on any
/// reference: each step's command is the case's reference frame (joint positions, their finite
/// differences, the torso orientation by FK), as the policy's own graph would give it for its
/// baked clip (SPEC.md section 11).
pub struct External<'a> {
    policy: &'a ExternalPolicy,
    label: String,
    follow: Following,
    obs: Vec<f32>,
}

impl std::fmt::Debug for External<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("External")
            .field("label", &self.label)
            .finish_non_exhaustive()
    }
}

impl<'a> External<'a> {
    pub fn new(policy: &'a ExternalPolicy, label: &str, model: &Model) -> External<'a> {
        External {
            policy,
            label: label.to_owned(),
            follow: Following::new(model),
            obs: Vec::with_capacity(gentrack_extpolicy::OBS_DIM),
        }
    }
}

impl Controller for External<'_> {
    fn name(&self) -> String {
        self.label.clone()
    }
    fn begin(&mut self, case: &Case, reference: &Clip) -> Result<(), EvalError> {
        self.follow.begin(case, reference);
        Ok(())
    }
    fn act(
        &mut self,
        t: usize,
        robot: &RobotState,
        bodies: &[BodyState; NUM_BODIES],
    ) -> Result<[f64; NUM_JOINTS], EvalError> {
        let r = self.follow.reference();
        let f = t.min(r.frames() - 1);
        let command = MotionCommand {
            joint_pos: &r.clip.joints[f],
            joint_vel: &r.qd[f],
            anchor_rot: r.pose(f, ANCHOR_BODY).rotation,
        };
        self.obs.clear();
        holosoma_observation(
            robot,
            &bodies[ANCHOR_BODY].pose.rotation,
            &self.follow.last,
            &command,
            &mut self.obs,
        );
        let obs: &[f32; gentrack_extpolicy::OBS_DIM] =
            self.obs.as_slice().try_into().expect("the holosoma layout");
        let action = self.policy.act(obs, f)?;
        self.follow.last = action;
        Ok(self.policy.targets(&action))
    }
}

/// A trained tracker (`gentrack-policy` checkpoint for the `gentrack-tracking` layout), acting on
/// its means: no exploration noise in evaluation.
pub struct Tracker {
    pub policy: gentrack_policy::ActorCritic,
    pub layout: TrackerLayout,
    pub label: String,
    follow: Following,
    actor: Vec<f32>,
    critic: Vec<f32>,
}

impl std::fmt::Debug for Tracker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tracker")
            .field("label", &self.label)
            .finish_non_exhaustive()
    }
}

impl Tracker {
    pub fn new(
        policy: gentrack_policy::ActorCritic,
        layout: TrackerLayout,
        label: &str,
        model: &Model,
    ) -> Tracker {
        Tracker {
            policy,
            layout,
            label: label.to_owned(),
            follow: Following::new(model),
            actor: Vec::new(),
            critic: Vec::new(),
        }
    }

    /// Loads a checkpoint of any layout, refusing one made for another observation or action
    /// layout.
    pub fn load(path: &Path, model: &Model) -> Result<Tracker, EvalError> {
        let (ck, layout) = gentrack_tracking::load_tracker(path)
            .map_err(|e| EvalError::Controller(e.to_string()))?;
        Ok(Tracker::new(
            ck.policy,
            layout,
            &format!("tracker {}", path.display()),
            model,
        ))
    }
}

impl Controller for Tracker {
    fn name(&self) -> String {
        self.label.clone()
    }
    fn begin(&mut self, case: &Case, reference: &Clip) -> Result<(), EvalError> {
        self.follow.begin(case, reference);
        Ok(())
    }
    fn act(
        &mut self,
        t: usize,
        robot: &RobotState,
        bodies: &[BodyState; NUM_BODIES],
    ) -> Result<[f64; NUM_JOINTS], EvalError> {
        self.actor.clear();
        self.critic.clear();
        gentrack_tracking::observe(
            self.layout.actor,
            self.follow.reference(),
            t,
            &self.follow.last,
            robot,
            bodies,
            &mut self.actor,
            &mut self.critic,
        );
        let a = self
            .policy
            .act_mean(&self.actor)
            .map_err(|e| EvalError::Controller(e.to_string()))?;
        for (l, x) in self.follow.last.iter_mut().zip(&a) {
            *l = x.clamp(
                -gentrack_tracking::ACTION_CLIP,
                gentrack_tracking::ACTION_CLIP,
            );
        }
        Ok(self
            .layout
            .action
            .targets(self.follow.reference().next_joints(t), &a))
    }
}

/// One case's outcome.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CaseResult {
    pub split: String,
    pub id: String,
    pub metrics: CaseMetrics,
    /// The first frame of the Unexpected-Fall rule's persistent collapse (`gentrack_metrics::clips`;
    /// a diagnostic, not in the main table, whose success is the fall-only rule's).
    pub unexpected_fall: Option<usize>,
    /// The executed-frame ratio: frames before the unexpected fall over all (a diagnostic).
    pub completion: f64,
    /// The per-frame mean wrapped error over the 29 joints, summed over the 30 FPS frames (rad;
    /// over `metrics.frames` frames, so that cases pool frame-micro into E_joint).
    pub joint_error_sum_rad: f64,
    #[serde(skip)]
    pub reference: Clip,
    #[serde(skip)]
    pub execution: Clip,
}

/// Rolls `controller` out on `case` in robot 0 of `engine`.
pub fn rollout(
    engine: &mut dyn Engine,
    model: &Model,
    kin: &Kinematics,
    controller: &mut dyn Controller,
    case: &Case,
) -> Result<CaseResult, EvalError> {
    let control_hz = 1.0 / engine.config().control_dt();
    let clip = case.clip.resample(control_hz);
    // Onto the floor, reference and robot together (see the crate docs).
    let start = RobotState::from_clip(&clip, 0);
    let lowest = model.lowest_collider_z(&start.body_poses(kin));
    let lift = Vector3::new(0.0, 0.0, -lowest);
    let mut reference = clip.clone();
    reference.root_pos.iter_mut().for_each(|p| *p += lift);
    engine.reset(0, &RobotState::from_clip(&reference, 0));
    controller.begin(case, &reference)?;

    let frames = reference.frames();
    let mut exec = Clip {
        fps: control_hz,
        root_pos: Vec::with_capacity(frames),
        root_rot: Vec::with_capacity(frames),
        joints: Vec::with_capacity(frames),
        scene: Vec::new(),
    };
    let (mut ref_traj, mut exec_traj) = (Trajectory::new(control_hz), Trajectory::new(control_hz));
    for (t, ref_poses) in reference.body_poses(kin).iter().enumerate() {
        let robot = engine.robot_state(0);
        let bodies = engine.body_states(0);
        ref_traj.push_poses(ref_poses);
        exec_traj.push_poses(&bodies.map(|b| b.pose));
        exec.root_pos.push(robot.root_pos);
        exec.root_rot.push(robot.root_rot);
        exec.joints.push(robot.q);
        if t + 1 < frames {
            let targets = controller.act(t, &robot, &bodies)?;
            engine.set_targets(0, &targets);
            engine.step();
        }
    }
    let metrics = gentrack_metrics::evaluate(
        &ref_traj.resample(protocol::EXPORT_FPS),
        &exec_traj.resample(protocol::EXPORT_FPS),
    )
    .map_err(|source| EvalError::Metrics {
        case: case.id.clone(),
        source,
    })?;
    let reference = reference.resample(protocol::EXPORT_FPS);
    let execution = exec.resample(protocol::EXPORT_FPS);
    let unexpected_fall = clips::unexpected_fall(&reference, &execution);
    let (joint_error_sum_rad, _) = clips::joint_error_sum_rad(&reference, &execution);
    Ok(CaseResult {
        split: case.split.clone(),
        id: case.id.clone(),
        completion: clips::completion(unexpected_fall, metrics.frames),
        unexpected_fall,
        metrics,
        joint_error_sum_rad,
        reference,
        execution,
    })
}

impl CaseResult {
    /// The case's mean wrapped joint error (rad).
    pub fn joint_error_rad(&self) -> f64 {
        self.joint_error_sum_rad / self.metrics.frames.max(1) as f64
    }
}

/// Every case a controller accepts, pooled per split and over all.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    pub controller: String,
    pub engine: String,
    pub cases: Vec<CaseResult>,
    pub splits: BTreeMap<String, Summary>,
    pub all: Summary,
    /// Cases the controller cannot run.
    pub skipped: Vec<String>,
}

/// Runs `controller` on every case it accepts; `progress` is called after each case.
pub fn evaluate(
    engine: &mut dyn Engine,
    model: &Model,
    controller: &mut dyn Controller,
    cases: &[Case],
    progress: &mut dyn FnMut(&CaseResult),
) -> Result<Report, EvalError> {
    let kin = Kinematics::new(model);
    let mut results = Vec::new();
    let mut skipped = Vec::new();
    let mut per_split: BTreeMap<String, Pooled> = BTreeMap::new();
    let mut all = Pooled::default();
    for case in cases {
        if !controller.accepts(case) {
            skipped.push(format!("{}/{}", case.split, case.id));
            continue;
        }
        let r = rollout(engine, model, &kin, controller, case)?;
        per_split
            .entry(r.split.clone())
            .or_default()
            .add(&r.metrics);
        all.add(&r.metrics);
        progress(&r);
        results.push(r);
    }
    Ok(Report {
        controller: controller.name(),
        engine: engine.name().to_owned(),
        cases: results,
        splits: per_split
            .into_iter()
            .map(|(k, p)| (k, p.summary()))
            .collect(),
        all: all.summary(),
        skipped,
    })
}

impl Report {
    /// The main table in Markdown: one row per split and the pooled row.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "{} ({})\n\n| split | cases | frames | SR (%) | MPJPE (mm) | E_g (mm) | MPJVE (m/s) | RootVelErr (m/s) |\n|---|---|---|---|---|---|---|---|\n",
            self.controller, self.engine
        );
        let row = |name: &str, x: &Summary| {
            format!(
                "| {name} | {} | {} | {:.1} | {:.1} | {:.1} | {:.3} | {:.3} |\n",
                x.cases,
                x.frames,
                x.sr_percent,
                x.mpjpe_mm,
                x.e_g_mm,
                x.mpjve_mps,
                x.root_vel_err_mps
            )
        };
        for (name, x) in &self.splits {
            s += &row(name, x);
        }
        s += &row("all (frame-micro)", &self.all);
        s
    }

    /// One MCAP per case with the reference and the execution as two tracks, under
    /// `dir/<split>/<case id with / as __>.mcap`.
    pub fn write_recordings(&self, dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
        use gentrack_motion::formats::{Rgba, write_mcap_tracks};
        let mut written = Vec::new();
        for c in &self.cases {
            let folder = dir.join(&c.split);
            std::fs::create_dir_all(&folder).map_err(|source| EvalError::Io {
                path: folder.clone(),
                source,
            })?;
            let path = folder.join(format!("{}.mcap", c.id.replace('/', "__")));
            let metadata = BTreeMap::from([
                ("controller".to_owned(), self.controller.clone()),
                ("engine".to_owned(), self.engine.clone()),
                ("case".to_owned(), c.id.clone()),
            ]);
            write_mcap_tracks(
                &[
                    (&c.reference, "reference", Rgba(0.2, 0.6, 1.0, 0.6)),
                    (&c.execution, "execution", Rgba(1.0, 0.5, 0.1, 1.0)),
                ],
                &path,
                &metadata,
            )?;
            written.push(path);
        }
        Ok(written)
    }
}

#[cfg(test)]
mod tests;
