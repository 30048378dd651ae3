//! The tracking MDP's actor observations: the project's own (four future reference frames, 361
//! numbers), the same with the pelvis's linear velocity (364, BeyondMimic's actor where the robot
//! estimates its state), and holosoma-inference's whole-body-tracking observation (the current
//! frame's command, 154 numbers), so that a tracker trained elsewhere in that layout runs, trains
//! and is judged here like one of ours. The critic observes the same privileged 490 numbers in
//! all (the own actor observation, the 14 tracked bodies in the anchor frame, the pelvis's linear
//! velocity).
//!
//! What an action means is the layout's other half ([`ActionMode`], [`TrackerLayout`]): a PD
//! target offset from the default pose, `default + 0.25 effort / kp * a` (SPEC.md section 2,
//! every checkpoint that names no action target), or from the reference's next joint positions,
//! `q_ref(t + 1) + 0.25 effort / kp * a` (residual to the reference: zero actions hold the
//! reference's joints, so a fresh policy starts by replaying the motion open-loop).
//!
//! Checkpoints from before the critic saw the pelvis's velocity (a 487-number critic) still load:
//! [`load_tracker`] widens their critic's first layer by zero columns, which leaves every value
//! it computes as it was.
//!
//! holosoma's observation, terms in alphabetical order, all scales 1, no history (SPEC.md
//! section 11):
//! ```text
//! actions (29)          last raw action, clipped to +-100
//! base_ang_vel (3)      pelvis angular velocity in the pelvis frame
//! dof_pos (29)          q - q_default
//! dof_vel (29)          qd
//! motion_command (58)   reference joint positions, then reference joint velocities, at frame t
//! motion_ref_ori_b (6)  first two columns of R(q_torso^-1 q_ref_torso), row-major
//!                       [R00, R01, R10, R11, R20, R21]
//! ```

use gentrack_policy::{Layout, NetConfig};
use gentrack_robot::constants::{
    ANCHOR_BODY, BODY_NAMES, JOINTS, NUM_JOINTS, TRACKED_BODIES, default_pose,
};
use gentrack_sim::RobotState;
use nalgebra::UnitQuaternion;

use crate::{ACTION_CLIP, CRITIC_OBS, task};

/// The own actor observation's length.
pub const LOOKAHEAD_OBS: usize =
    task::COMMAND_STEPS.len() * (2 * NUM_JOINTS + 9) + 6 + 3 * NUM_JOINTS;
/// The own actor observation with the pelvis's linear velocity.
pub const LOOKAHEAD_LIN_VEL_OBS: usize = LOOKAHEAD_OBS + 3;
/// holosoma's actor observation's length.
pub const HOLOSOMA_OBS: usize = 3 * NUM_JOINTS + 3 + 2 * NUM_JOINTS + 6;

/// What the actor observes.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum ActorLayout {
    /// For future steps 1, 2, 4, 8: reference joint positions and velocities, the reference
    /// anchor's position in the robot anchor's yaw frame and orientation as a 6-D rotation; then
    /// pelvis angular velocity, projected gravity, joints minus default, joint velocities, last
    /// action (the crate docs).
    #[default]
    Lookahead,
    /// [`ActorLayout::Lookahead`], then the pelvis's linear velocity in the pelvis frame.
    LookaheadLinVel,
    /// holosoma-inference's whole-body-tracking observation (the module docs).
    Holosoma,
}

impl ActorLayout {
    pub const ALL: [ActorLayout; 3] = [
        ActorLayout::Lookahead,
        ActorLayout::LookaheadLinVel,
        ActorLayout::Holosoma,
    ];

    pub fn actor_obs(self) -> usize {
        match self {
            ActorLayout::Lookahead => LOOKAHEAD_OBS,
            ActorLayout::LookaheadLinVel => LOOKAHEAD_LIN_VEL_OBS,
            ActorLayout::Holosoma => HOLOSOMA_OBS,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ActorLayout::Lookahead => "lookahead",
            ActorLayout::LookaheadLinVel => "lookahead-lin-vel",
            ActorLayout::Holosoma => "holosoma",
        }
    }

    /// The layout a name ([`ActorLayout::name`]) stands for.
    pub fn named(name: &str) -> Option<ActorLayout> {
        ActorLayout::ALL.into_iter().find(|l| l.name() == name)
    }

    /// The networks of SPEC.md section 4 for this layout: 512-256-128 ELU, initial std 1.0.
    pub fn spec_net(self) -> NetConfig {
        NetConfig {
            actor_obs: self.actor_obs(),
            critic_obs: CRITIC_OBS,
            actions: NUM_JOINTS,
            hidden: vec![512, 256, 128],
            init_std: gentrack_ppo::SPEC_INIT_STD,
        }
    }

    /// The actor observation's terms and their sizes, in order.
    pub fn terms(self) -> Vec<(String, usize)> {
        match self {
            ActorLayout::Lookahead | ActorLayout::LookaheadLinVel => {
                let mut terms: Vec<(String, usize)> = Vec::new();
                for k in task::COMMAND_STEPS {
                    for (name, n) in [
                        ("joint_pos", NUM_JOINTS),
                        ("joint_vel", NUM_JOINTS),
                        ("anchor_pos_yaw", 3),
                        ("anchor_rot6", 6),
                    ] {
                        terms.push((format!("command_t+{k}.{name}"), n));
                    }
                }
                for (name, n) in [
                    ("base_ang_vel", 3),
                    ("projected_gravity", 3),
                    ("joint_pos-default", NUM_JOINTS),
                    ("joint_vel", NUM_JOINTS),
                    ("last_action", NUM_JOINTS),
                ] {
                    terms.push((name.to_owned(), n));
                }
                if self == ActorLayout::LookaheadLinVel {
                    terms.push(("base_lin_vel".to_owned(), 3));
                }
                terms
            }
            ActorLayout::Holosoma => [
                ("actions", NUM_JOINTS),
                ("base_ang_vel", 3),
                ("dof_pos", NUM_JOINTS),
                ("dof_vel", NUM_JOINTS),
                ("motion_command", 2 * NUM_JOINTS),
                ("motion_ref_ori_b", 6),
            ]
            .map(|(n, k)| (n.to_owned(), k))
            .to_vec(),
        }
    }

    /// What a tracker checkpoint for this layout says its numbers mean (a loader compares it).
    pub fn layout(self) -> Layout {
        self.described(&format!(
            "actor + 14 bodies ({}) x (pos in anchor 3, rot6 in anchor 6) + base_lin_vel 3 = {CRITIC_OBS}",
            TRACKED_BODIES.map(|b| BODY_NAMES[b]).join(",")
        ))
    }

    /// The layout a checkpoint from before the critic saw the pelvis's velocity says.
    pub(crate) fn legacy_layout(self) -> Layout {
        self.described(&format!(
            "actor + 14 bodies ({}) x (pos in anchor 3, rot6 in anchor 6) = {LEGACY_CRITIC_OBS}",
            TRACKED_BODIES.map(|b| BODY_NAMES[b]).join(",")
        ))
    }

    fn described(self, critic: &str) -> Layout {
        let names: Vec<&str> = JOINTS.iter().map(|j| j.name).collect();
        let join = |v: Vec<String>| v.join(",");
        let actor = match self {
            ActorLayout::Lookahead => format!(
                "command steps {:?} x (joint_pos 29, joint_vel 29, anchor_pos_yaw 3, anchor_rot6 6), base_ang_vel 3, projected_gravity 3, joint_pos-default 29, joint_vel 29, last_action 29 = {LOOKAHEAD_OBS}",
                task::COMMAND_STEPS
            ),
            ActorLayout::LookaheadLinVel => format!(
                "command steps {:?} x (joint_pos 29, joint_vel 29, anchor_pos_yaw 3, anchor_rot6 6), base_ang_vel 3, projected_gravity 3, joint_pos-default 29, joint_vel 29, last_action 29, base_lin_vel 3 = {LOOKAHEAD_LIN_VEL_OBS}",
                task::COMMAND_STEPS
            ),
            ActorLayout::Holosoma => format!(
                "holosoma wbt: actions 29 (clip {ACTION_CLIP}), base_ang_vel 3, dof_pos 29, dof_vel 29, motion_command 58 (joint_pos, joint_vel at frame t), motion_ref_ori_b 6 (row-major) = {HOLOSOMA_OBS}"
            ),
        };
        Layout::from([
            ("joints".to_owned(), names.join(",")),
            (
                "kp".to_owned(),
                join(
                    JOINTS
                        .iter()
                        .map(|j| format!("{:.6}", j.motor.kp()))
                        .collect(),
                ),
            ),
            (
                "kd".to_owned(),
                join(
                    JOINTS
                        .iter()
                        .map(|j| format!("{:.6}", j.motor.kd()))
                        .collect(),
                ),
            ),
            (
                "action_scale".to_owned(),
                join(
                    JOINTS
                        .iter()
                        .map(|j| format!("{:.6}", j.motor.action_scale()))
                        .collect(),
                ),
            ),
            (
                "default_pose".to_owned(),
                join(JOINTS.iter().map(|j| format!("{:.6}", j.default)).collect()),
            ),
            ("actor_observation".to_owned(), actor),
            ("critic_observation".to_owned(), critic.to_owned()),
            ("anchor".to_owned(), BODY_NAMES[ANCHOR_BODY].to_owned()),
            ("control_hz".to_owned(), "50".to_owned()),
        ])
    }
}

/// How raw actions become PD targets: an offset, `action_scale * clip(a, +-100)`, from a base
/// pose.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum ActionMode {
    /// From the default pose (SPEC.md section 2).
    #[default]
    DefaultOffset,
    /// From the reference's joint positions at the frame the step goes into.
    ReferenceResidual,
}

impl ActionMode {
    pub const ALL: [ActionMode; 2] = [ActionMode::DefaultOffset, ActionMode::ReferenceResidual];

    pub fn name(self) -> &'static str {
        match self {
            ActionMode::DefaultOffset => "default-offset",
            ActionMode::ReferenceResidual => "reference-residual",
        }
    }

    /// The mode a name ([`ActionMode::name`]) stands for.
    pub fn named(name: &str) -> Option<ActionMode> {
        ActionMode::ALL.into_iter().find(|m| m.name() == name)
    }

    /// Joint `j`'s base pose, given the reference's joint positions `next` at the frame the
    /// step goes into.
    fn base(self, next: &[f64; NUM_JOINTS], j: usize) -> f64 {
        match self {
            ActionMode::DefaultOffset => JOINTS[j].default,
            ActionMode::ReferenceResidual => next[j],
        }
    }

    /// PD targets of the raw `action` for the step into the reference frame whose joint
    /// positions are `next`.
    pub fn targets(self, next: &[f64; NUM_JOINTS], action: &[f32]) -> [f64; NUM_JOINTS] {
        std::array::from_fn(|j| {
            self.base(next, j)
                + JOINTS[j].motor.action_scale() * action[j].clamp(-ACTION_CLIP, ACTION_CLIP) as f64
        })
    }

    /// Rewrites `action`, a raw action in this mode for the step into `next`, as the raw
    /// action in `to` with the same PD targets (before clipping): how a teacher in one mode
    /// labels, and is shown, a student's actions in another.
    pub fn convert(self, to: ActionMode, next: &[f64; NUM_JOINTS], action: &mut [f32]) {
        if self == to {
            return;
        }
        for (j, a) in action.iter_mut().enumerate() {
            let shift = (self.base(next, j) - to.base(next, j)) / JOINTS[j].motor.action_scale();
            *a = (f64::from(*a) + shift) as f32;
        }
    }

    /// What a checkpoint's layout says of its actions; `None` for the default offset, which
    /// every checkpoint from before the option means without saying it.
    fn described(self) -> Option<String> {
        match self {
            ActionMode::DefaultOffset => None,
            ActionMode::ReferenceResidual => Some(format!(
                "reference joint positions at t+1 + action_scale * clip(a, +-{ACTION_CLIP})"
            )),
        }
    }
}

impl std::str::FromStr for ActionMode {
    type Err = String;
    fn from_str(s: &str) -> Result<ActionMode, String> {
        ActionMode::named(s).ok_or_else(|| {
            let names: Vec<&str> = ActionMode::ALL.iter().map(|m| m.name()).collect();
            format!("`{s}`: one of {}", names.join(", "))
        })
    }
}

/// A tracker's interface: what its actor observes and what its actions mean. A checkpoint's
/// layout description ([`TrackerLayout::layout`]) says both, so a loader knows both.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
pub struct TrackerLayout {
    pub actor: ActorLayout,
    pub action: ActionMode,
}

impl From<ActorLayout> for TrackerLayout {
    fn from(actor: ActorLayout) -> TrackerLayout {
        TrackerLayout {
            actor,
            action: ActionMode::default(),
        }
    }
}

impl TrackerLayout {
    /// Every layout a checkpoint of this build may have, actor layouts varying fastest.
    pub fn all() -> Vec<TrackerLayout> {
        ActionMode::ALL
            .into_iter()
            .flat_map(|action| {
                ActorLayout::ALL
                    .into_iter()
                    .map(move |actor| TrackerLayout { actor, action })
            })
            .collect()
    }

    /// `actor-layout` for the default offset, `actor-layout+action-mode` otherwise.
    pub fn name(self) -> String {
        match self.action {
            ActionMode::DefaultOffset => self.actor.name().to_owned(),
            action => format!("{}+{}", self.actor.name(), action.name()),
        }
    }

    /// What a tracker checkpoint for this layout says its numbers mean (a loader compares it).
    pub fn layout(self) -> Layout {
        let mut layout = self.actor.layout();
        if let Some(action) = self.action.described() {
            layout.insert("action_target".to_owned(), action);
        }
        layout
    }
}

/// The critic observation's length before the pelvis's velocity joined it.
const LEGACY_CRITIC_OBS: usize = CRITIC_OBS - 3;

/// The actor layouts checkpoints with the legacy critic were made for.
const LEGACY: [ActorLayout; 2] = [ActorLayout::Lookahead, ActorLayout::Holosoma];

impl std::str::FromStr for ActorLayout {
    type Err = String;
    fn from_str(s: &str) -> Result<ActorLayout, String> {
        ActorLayout::named(s).ok_or_else(|| {
            let names: Vec<&str> = ActorLayout::ALL.iter().map(|l| l.name()).collect();
            format!("`{s}`: one of {}", names.join(", "))
        })
    }
}

/// The layouts' checkpoint descriptions, in [`TrackerLayout::all`]'s order.
pub fn layouts() -> Vec<Layout> {
    TrackerLayout::all().iter().map(|l| l.layout()).collect()
}

/// Loads a tracker checkpoint of any layout and says which. A checkpoint with the legacy
/// critic (the module docs) comes back with its critic widened and this build's layout.
pub fn load_tracker(
    path: &std::path::Path,
) -> Result<(gentrack_policy::Checkpoint, TrackerLayout), gentrack_policy::PolicyError> {
    let device = gentrack_policy::candle_device();
    let all = TrackerLayout::all();
    let mut candidates = layouts();
    candidates.extend(LEGACY.iter().map(|l| l.legacy_layout()));
    let (mut ck, i) = gentrack_policy::Checkpoint::load_any(path, &candidates, &device)?;
    let Some(&legacy) = i.checked_sub(all.len()).map(|k| &LEGACY[k]) else {
        return Ok((ck, all[i]));
    };
    ck.policy = ck.policy.with_critic_inputs(CRITIC_OBS)?;
    ck.layout = legacy.layout();
    Ok((ck, legacy.into()))
}

/// One reference frame as holosoma's command carries it.
#[derive(Debug, Clone, Copy)]
pub struct MotionCommand<'a> {
    pub joint_pos: &'a [f64; NUM_JOINTS],
    pub joint_vel: &'a [f64; NUM_JOINTS],
    /// World orientation of the reference's anchor (`torso_link`).
    pub anchor_rot: UnitQuaternion<f64>,
}

/// Appends holosoma's 154-number observation (the module docs) of a robot whose anchor
/// (`torso_link`) has world orientation `anchor_rot`, with `command` the reference frame it
/// tracks now.
pub fn holosoma_observation(
    robot: &RobotState,
    anchor_rot: &UnitQuaternion<f64>,
    last_action: &[f32; NUM_JOINTS],
    command: &MotionCommand,
    out: &mut Vec<f32>,
) {
    let start = out.len();
    let default = default_pose();
    out.extend(
        last_action
            .iter()
            .map(|a| a.clamp(-ACTION_CLIP, ACTION_CLIP)),
    );
    let w = robot.root_rot.inverse() * robot.root_ang_vel;
    out.extend([w.x as f32, w.y as f32, w.z as f32]);
    out.extend((0..NUM_JOINTS).map(|j| (robot.q[j] - default[j]) as f32));
    out.extend(robot.qd.iter().map(|v| *v as f32));
    out.extend(command.joint_pos.iter().map(|v| *v as f32));
    out.extend(command.joint_vel.iter().map(|v| *v as f32));
    let rel = (anchor_rot.inverse() * command.anchor_rot).to_rotation_matrix();
    let m = rel.matrix();
    for (r, c) in [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)] {
        out.push(m[(r, c)] as f32);
    }
    debug_assert_eq!(out.len() - start, HOLOSOMA_OBS);
}
