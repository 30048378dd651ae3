//! The tracking task of SPEC.md section 4 (BeyondMimic's MDP) as a batch of environments
//! ([`gentrack_ppo::VecEnv`]) over any physics [`Engine`]: many references at once, each robot
//! tracking its own clip from a sampled start.
//!
//! - [`Pool`]: the references at the control rate with FK body poses and finite-difference
//!   velocities, precomputed once.
//! - Observation (actor): the command, i.e. for each of [`task::COMMAND_STEPS`] future frames the
//!   reference joint positions and velocities and the reference anchor (torso) pose relative to the
//!   robot's anchor, position in its yaw frame and orientation as a 6-D rotation; then
//!   proprioception: pelvis angular velocity (pelvis frame), projected gravity, joint positions
//!   minus default, joint velocities, last action. The critic also sees the 14 tracked bodies'
//!   poses in the anchor frame and the pelvis's linear velocity (privileged, as BeyondMimic's
//!   critic does). Other actor layouts ([`layout`]): the same with the pelvis's linear velocity
//!   (BeyondMimic's actor with state estimation), and holosoma-inference's (the current frame's
//!   command), which lets a tracker trained elsewhere train here.
//! - Rewards, terminations, reset noise and adaptive start sampling: [`task`], one table. Rewards
//!   are summed as IsaacLab's manager does, each term times the control step (0.02 s).
//! - Actions: PD targets `default + action_scale * a` (SPEC.md section 2), raw actions clipped to
//!   +-100; or, as a layout option ([`ActionMode`]), `q_ref(t + 1) + action_scale * a`, residual
//!   to the reference's next joint positions.
//!
//! - Domain randomisation ([`task::Randomization`]): per-robot friction, joint calibration offsets
//!   and torso centre of mass drawn when the batch is built, and pushes on a per-robot timer.

mod checkpoint;
pub mod layout;
mod pool_env;
pub mod task;
pub mod train;

pub use checkpoint::{Resume, save_tracker, start_ppo};
pub use pool_env::{PoolEnvError, pool_env};

use std::collections::BTreeMap;

use gentrack_motion::Clip;
use gentrack_policy::Noise;
use gentrack_ppo::{StepResult, VecEnv};
use gentrack_robot::constants::{
    ANCHOR_BODY, JOINTS, NUM_BODIES, NUM_JOINTS, TRACKED_BODIES, default_pose,
};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::{BodyState, Engine, RobotState, SimError};
use nalgebra::{Isometry3, Rotation3, UnitQuaternion, Vector3};

use crate::task::{Kernel, Randomization};

/// Bodies whose ground contact is expected (ankle-roll and wrist-yaw links).
const CONTACT_ALLOWED: [usize; 4] = [6, 12, 22, 29];
/// Bodies whose height error ends an episode (the same end effectors).
const END_EFFECTORS: [usize; 4] = [6, 12, 22, 29];

pub use layout::{
    ActionMode, ActorLayout, MotionCommand, TrackerLayout, holosoma_observation, load_tracker,
};

/// The own (lookahead) actor observation's length.
pub const ACTOR_OBS: usize = layout::LOOKAHEAD_OBS;
/// The critic's privileged observation, the same for every actor layout: the own actor
/// observation, the tracked bodies in the anchor frame, the pelvis's linear velocity.
pub const CRITIC_OBS: usize = ACTOR_OBS + TRACKED_BODIES.len() * 9 + 3;

/// Raw actions are clipped to this before they become targets.
pub const ACTION_CLIP: f32 = 100.0;

/// One reference at the control rate.
#[derive(Debug, Clone)]
pub struct Reference {
    pub id: String,
    pub fps: f64,
    pub qd: Vec<[f64; NUM_JOINTS]>,
    /// Per frame, the poses of the bodies rewards and observations read ([`TRACKED_BODIES`], in
    /// its order): an actor holds every reference of the loop's growing generated pool, and the
    /// other bodies' poses and every velocity would more than double its memory.
    tracked: Vec<[Isometry3<f64>; TRACKED]>,
    pub clip: Clip,
}

const TRACKED: usize = TRACKED_BODIES.len();

/// Each body's place in [`TRACKED_BODIES`]; `usize::MAX` for a body no reward reads.
const TRACKED_SLOT: [usize; NUM_BODIES] = {
    let mut slots = [usize::MAX; NUM_BODIES];
    let mut k = 0;
    while k < TRACKED {
        slots[TRACKED_BODIES[k]] = k;
        k += 1;
    }
    slots
};

impl Reference {
    pub fn new(id: &str, clip: &Clip, control_hz: f64, kin: &Kinematics) -> Reference {
        let clip = clip.resample(control_hz);
        let tracked = clip
            .body_poses(kin)
            .iter()
            .map(|poses| TRACKED_BODIES.map(|b| poses[b]))
            .collect();
        let n = clip.frames();
        let qd = (0..n)
            .map(|t| {
                let (a, b, dt) = span(t, n, control_hz);
                std::array::from_fn(|j| (clip.joints[b][j] - clip.joints[a][j]) / dt)
            })
            .collect();
        Reference {
            id: id.to_owned(),
            fps: control_hz,
            qd,
            tracked,
            clip,
        }
    }

    /// Tracked `body`'s pose at `frame`. Panics for a body outside [`TRACKED_BODIES`].
    pub fn pose(&self, frame: usize, body: usize) -> &Isometry3<f64> {
        let slot = TRACKED_SLOT[body];
        assert!(slot < TRACKED, "body {body} is not a tracked body");
        &self.tracked[frame][slot]
    }

    /// Tracked `body`'s linear velocity at `frame` (central differences, one-sided at the ends).
    pub fn lin_vel(&self, frame: usize, body: usize) -> Vector3<f64> {
        let (a, b, dt) = span(frame, self.frames(), self.fps);
        (self.pose(b, body).translation.vector - self.pose(a, body).translation.vector) / dt
    }

    /// Tracked `body`'s angular velocity at `frame`, as [`Reference::lin_vel`].
    pub fn ang_vel(&self, frame: usize, body: usize) -> Vector3<f64> {
        let (a, b, dt) = span(frame, self.frames(), self.fps);
        (self.pose(b, body).rotation * self.pose(a, body).rotation.inverse()).scaled_axis() / dt
    }

    pub fn frames(&self) -> usize {
        self.clip.frames()
    }

    /// The joint positions of the frame a step from `frame` goes into (the last frame's at the
    /// end): the base of a residual action ([`ActionMode::ReferenceResidual`]).
    pub fn next_joints(&self, frame: usize) -> &[f64; NUM_JOINTS] {
        &self.clip.joints[(frame + 1).min(self.frames() - 1)]
    }
}

/// The frames a difference at frame `t` of `n` spans, and their time apart at `fps`.
fn span(t: usize, n: usize, fps: f64) -> (usize, usize, f64) {
    let (a, b) = (t.saturating_sub(1), (t + 1).min(n - 1));
    (a, b, ((b - a) as f64 / fps).max(1e-9))
}

/// The references a tracker trains on, with the adaptive start sampler's bins over them.
#[derive(Debug, Clone)]
pub struct Pool {
    pub references: Vec<Reference>,
    /// (reference, first frame, frames) of every sampling bin.
    bins: Vec<(usize, usize, usize)>,
    /// Each bin's failure EMA: falls in it per control step, smoothed.
    failure: Vec<f64>,
    /// Falls in each bin since the last [`Pool::fold_step`].
    falls: Vec<u32>,
    /// Each reference's sampling weight.
    weights: Vec<f64>,
}

impl Pool {
    /// The pool's references, given back (its sampler's state is dropped).
    pub fn into_references(self) -> Vec<Reference> {
        self.references
    }

    /// Every reference weighted alike: starts in proportion to length (and failures).
    pub fn new(references: Vec<Reference>) -> Pool {
        let weights = vec![1.0; references.len()];
        Pool::weighted(references, weights)
    }

    /// A bin's chance is its reference's weight times (uniformly, or by failure EMA) its own.
    pub fn weighted(references: Vec<Reference>, weights: Vec<f64>) -> Pool {
        assert_eq!(references.len(), weights.len(), "one weight per reference");
        assert!(
            weights.iter().all(|w| w.is_finite() && *w > 0.0),
            "weights must be positive: {weights:?}"
        );
        let mut bins = Vec::new();
        for (r, reference) in references.iter().enumerate() {
            let width = ((task::SAMPLING_BIN_S * reference.fps).round() as usize).max(1);
            // A start needs at least one step before the reference ends.
            let usable = reference.frames().saturating_sub(1).max(1);
            let mut start = 0;
            while start < usable {
                bins.push((r, start, width.min(usable - start)));
                start += width;
            }
        }
        let failure = vec![0.0; bins.len()];
        let falls = vec![0; bins.len()];
        Pool {
            references,
            bins,
            failure,
            falls,
            weights,
        }
    }

    /// Draws a bin with probability proportional to `mass(bin)`, from `u` in [0, 1).
    fn pick(&self, u: f64, total: f64, mass: impl Fn(usize) -> f64) -> usize {
        let mut x = u * total;
        for b in 0..self.bins.len() {
            let m = mass(b);
            if x < m {
                return b;
            }
            x -= m;
        }
        self.bins.len() - 1
    }

    pub fn bins(&self) -> usize {
        self.bins.len()
    }

    /// A start: (reference, frame), from the failure-weighted mix of SPEC.md section 4.
    fn sample(&self, noise: &mut Noise) -> (usize, usize) {
        let weight = |b: usize| self.weights[self.bins[b].0];
        let failed = |b: usize| weight(b) * self.failure[b];
        let total: f64 = (0..self.bins.len()).map(failed).sum();
        let u = noise.unit();
        let bin = if total <= 0.0 || u < task::SAMPLING_UNIFORM {
            let all: f64 = (0..self.bins.len()).map(weight).sum();
            self.pick(noise.unit(), all, weight)
        } else {
            self.pick(noise.unit(), total, failed)
        };
        let (r, start, width) = self.bins[bin];
        let frame = start + ((noise.unit() * width as f64) as usize).min(width - 1);
        (r, frame)
    }

    /// The sampling bin that holds `frame` of reference `reference`.
    fn bin_of(&self, reference: usize, frame: usize) -> usize {
        self.bins
            .iter()
            .position(|&(r, start, width)| {
                r == reference && (start..start + width).contains(&frame)
            })
            .unwrap_or_else(|| {
                self.bins
                    .iter()
                    .rposition(|&(r, _, _)| r == reference)
                    .expect("every reference has a bin")
            })
    }

    /// Counts a fall at `frame` of `reference` against the bin that holds that frame: where the
    /// reference got too hard, not where the episode began (every bin before a hard segment
    /// would share its failures).
    fn fell_at(&mut self, reference: usize, frame: usize) {
        let bin = self.bin_of(reference, frame);
        self.falls[bin] += 1;
    }

    /// Folds one control step's falls into every bin's failure EMA, so a bin nobody falls in any
    /// more decays (BeyondMimic's per-step rule).
    fn fold_step(&mut self) {
        let a = task::SAMPLING_EMA_PER_STEP;
        for (f, n) in self.failure.iter_mut().zip(&mut self.falls) {
            *f = (1.0 - a) * *f + a * f64::from(*n);
            *n = 0;
        }
    }
}

fn yaw(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let x = q * Vector3::x();
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), x.y.atan2(x.x))
}

fn rot6(q: &UnitQuaternion<f64>, out: &mut Vec<f32>) {
    let m: Rotation3<f64> = q.to_rotation_matrix();
    for c in 0..2 {
        for r in 0..3 {
            out.push(m[(r, c)] as f32);
        }
    }
}

fn kernel(k: Kernel, err: f64) -> f64 {
    k.weight * (-err / (k.sigma * k.sigma)).exp()
}

/// Appends the actor and critic observations of a robot at `frame` of `reference` in the actor
/// `layout` (see the crate docs and [`layout`]): what training and evaluation both feed the
/// policy. The critic's is the same privileged observation for every layout.
#[allow(clippy::too_many_arguments)]
pub fn observe(
    layout: ActorLayout,
    reference: &Reference,
    frame: usize,
    last_action: &[f32; NUM_JOINTS],
    robot: &RobotState,
    bodies: &[BodyState; NUM_BODIES],
    actor: &mut Vec<f32>,
    critic: &mut Vec<f32>,
) {
    let start = critic.len();
    lookahead(reference, frame, last_action, robot, bodies, critic);
    let anchor = bodies[ANCHOR_BODY].pose;
    let v = robot.root_rot.inverse() * robot.root_lin_vel;
    let base_lin_vel = [v.x as f32, v.y as f32, v.z as f32];
    match layout {
        ActorLayout::Lookahead => actor.extend_from_slice(&critic[start..]),
        ActorLayout::LookaheadLinVel => {
            actor.extend_from_slice(&critic[start..]);
            actor.extend(base_lin_vel);
        }
        ActorLayout::Holosoma => {
            let f = frame.min(reference.frames() - 1);
            let command = MotionCommand {
                joint_pos: &reference.clip.joints[f],
                joint_vel: &reference.qd[f],
                anchor_rot: reference.pose(f, ANCHOR_BODY).rotation,
            };
            holosoma_observation(robot, &anchor.rotation, last_action, &command, actor);
        }
    }
    let anchor_inv = anchor.inverse();
    for b in TRACKED_BODIES {
        let p = anchor_inv * bodies[b].pose;
        let t = p.translation.vector;
        critic.extend([t.x as f32, t.y as f32, t.z as f32]);
        rot6(&p.rotation, critic);
    }
    critic.extend(base_lin_vel);
}

/// Appends the own (lookahead) actor observation.
fn lookahead(
    reference: &Reference,
    frame: usize,
    last_action: &[f32; NUM_JOINTS],
    robot: &RobotState,
    bodies: &[BodyState; NUM_BODIES],
    out: &mut Vec<f32>,
) {
    let default = default_pose();
    let anchor = bodies[ANCHOR_BODY].pose;
    let anchor_yaw_inv = yaw(&anchor.rotation).inverse();
    let start = out.len();
    let last = reference.frames() - 1;
    for k in task::COMMAND_STEPS {
        let f = (frame + k).min(last);
        out.extend(reference.clip.joints[f].iter().map(|x| *x as f32));
        out.extend(reference.qd[f].iter().map(|x| *x as f32));
        let ref_anchor = *reference.pose(f, ANCHOR_BODY);
        let d = anchor_yaw_inv * (ref_anchor.translation.vector - anchor.translation.vector);
        out.extend([d.x as f32, d.y as f32, d.z as f32]);
        rot6(&(anchor.rotation.inverse() * ref_anchor.rotation), out);
    }
    let w = robot.root_rot.inverse() * robot.root_ang_vel;
    let g = robot.root_rot.inverse() * -Vector3::z();
    out.extend([
        w.x as f32, w.y as f32, w.z as f32, g.x as f32, g.y as f32, g.z as f32,
    ]);
    out.extend((0..NUM_JOINTS).map(|j| (robot.q[j] - default[j]) as f32));
    out.extend(robot.qd.iter().map(|x| *x as f32));
    out.extend(last_action);
    debug_assert_eq!(out.len() - start, ACTOR_OBS);
}

/// Uniform in `[lo, hi]` (exactly `lo` for an empty or infinite range).
fn between(noise: &mut Noise, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo && (hi - lo).is_finite() {
        lo + (hi - lo) * noise.unit()
    } else {
        lo
    }
}

/// Uniform in `[-h, h]`.
fn symmetric(noise: &mut Noise, h: f64) -> f64 {
    (2.0 * noise.unit() - 1.0) * h
}

/// One robot's episode.
#[derive(Debug, Clone)]
struct Slot {
    /// Whether `reference` indexes the generated pool (else the base pool).
    generated: bool,
    reference: usize,
    frame: usize,
    /// Control steps since the episode began (the time-out's clock).
    steps: usize,
    last_action: [f32; NUM_JOINTS],
}

/// The batch of tracking environments.
pub struct TrackingEnv {
    engine: Box<dyn Engine>,
    pub pool: Pool,
    /// The loop's generated references, which the upper half of the robots track.
    generated: Option<Pool>,
    kin: Kinematics,
    model: Model,
    slots: Vec<Slot>,
    noise: Noise,
    soft: [(f64, f64); NUM_JOINTS],
    dt: f64,
    physics_s: f64,
    randomization: Randomization,
    /// Each robot's joint calibration offset (rad).
    joint_offset: Vec<[f64; NUM_JOINTS]>,
    /// Seconds until each robot's next push.
    next_push: Vec<f64>,
    /// What the actor observes and what its actions mean.
    layout: TrackerLayout,
    /// Control steps after which an episode is cut ([`task::EPISODE_S`]).
    episode_steps: usize,
}

impl std::fmt::Debug for TrackingEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrackingEnv")
            .field("robots", &self.slots.len())
            .field("references", &self.pool.references.len())
            .finish_non_exhaustive()
    }
}

impl TrackingEnv {
    /// Every robot of `engine` gets its randomised physics and starts on a sampled reference
    /// frame. Fails when the engine cannot simulate the randomised parameters.
    pub fn new(
        mut engine: Box<dyn Engine>,
        model: &Model,
        pool: Pool,
        randomization: Randomization,
        seed: u64,
    ) -> Result<TrackingEnv, SimError> {
        assert!(!pool.references.is_empty(), "a pool needs a reference");
        let n = engine.num_envs();
        let dt = engine.config().control_dt();
        let mut noise = Noise::new(seed);
        let mut joint_offset = Vec::with_capacity(n);
        let mut next_push = Vec::with_capacity(n);
        let r = &randomization;
        for e in 0..n {
            let mut physics = engine.robot_physics(e);
            physics.friction = between(&mut noise, r.friction);
            physics.torso_com_offset =
                Vector3::from_fn(|k, _| symmetric(&mut noise, r.torso_com_m[k]));
            engine.set_robot_physics(e, &physics)?;
            joint_offset.push(std::array::from_fn(|_| {
                symmetric(&mut noise, r.joint_offset_rad)
            }));
            next_push.push(between(&mut noise, r.push_interval_s));
        }
        let mut env = TrackingEnv {
            engine,
            pool,
            generated: None,
            kin: Kinematics::new(model),
            model: model.clone(),
            slots: Vec::with_capacity(n),
            noise,
            soft: JOINTS.map(|j| j.soft_limits()),
            dt,
            physics_s: 0.0,
            randomization,
            joint_offset,
            next_push,
            layout: TrackerLayout::default(),
            episode_steps: (task::EPISODE_S / dt).round() as usize,
        };
        for e in 0..n {
            let slot = env.start(e);
            env.slots.push(slot);
        }
        Ok(env)
    }

    /// Gives the upper half of the robots (`e >= n - n / 2`) the references of `generated` (the
    /// loop's pool of generated motions), keeping the rest on the base pool, so that every
    /// segment holds equal numbers of base and generated transitions, whatever the pools' sizes;
    /// `None` returns every robot to the base pool. Robots whose pool changed start a fresh
    /// episode from it now (the old indices are meaningless in a new pool).
    pub fn set_generated(&mut self, generated: Option<Pool>) {
        if let Some(g) = &generated {
            assert!(
                !g.references.is_empty(),
                "a generated pool needs a reference"
            );
        }
        self.generated = generated;
        for e in 0..self.slots.len() {
            if self.slots[e].generated || self.tracks_generated(e) {
                let fresh = self.start(e);
                self.slots[e] = fresh;
            }
        }
    }

    /// Observes and acts in `layout` from now on (the episodes go on: the layout is only what
    /// the actor reads of them and how its actions become targets).
    pub fn set_layout(&mut self, layout: TrackerLayout) {
        self.layout = layout;
    }

    pub fn layout(&self) -> TrackerLayout {
        self.layout
    }

    /// [`TrackingEnv::set_generated`] with the pool `make` builds from the one it replaces, whose
    /// references it may take over (a new version of the loop's pool holds the old one's).
    pub fn replace_generated(&mut self, make: impl FnOnce(Option<Pool>) -> Pool) {
        let old = self.generated.take();
        self.set_generated(Some(make(old)));
    }

    /// Rewrites every robot's raw action in `from`'s action mode (one row of
    /// [`NUM_JOINTS`] per robot, for the step each takes now) as the action in the batch's own
    /// mode with the same PD targets: a teacher's actions, for a student acting another way.
    pub fn actions_from(&self, from: ActionMode, actions: &mut [f32]) {
        for (e, row) in actions.chunks_exact_mut(NUM_JOINTS).enumerate() {
            let slot = &self.slots[e];
            let next = self.reference_of(slot).next_joints(slot.frame);
            from.convert(self.layout.action, next, row);
        }
    }

    /// The generated pool, if the loop has given one.
    pub fn generated(&self) -> Option<&Pool> {
        self.generated.as_ref()
    }

    /// Whether robot `e` draws its references from the generated pool.
    pub fn tracks_generated(&self, e: usize) -> bool {
        let n = self.engine.num_envs();
        self.generated.is_some() && e >= n - n / 2
    }

    fn reference_of(&self, slot: &Slot) -> &Reference {
        let pool = match (&self.generated, slot.generated) {
            (Some(g), true) => g,
            _ => &self.pool,
        };
        &pool.references[slot.reference]
    }

    /// The calibration offsets robot `e` runs with.
    pub fn joint_offset(&self, e: usize) -> &[f64; NUM_JOINTS] {
        &self.joint_offset[e]
    }

    /// Pushes every robot whose timer ran out, and restarts its timer.
    fn push_due(&mut self) {
        let r = &self.randomization;
        for e in 0..self.next_push.len() {
            self.next_push[e] -= self.dt;
            if self.next_push[e] > 0.0 {
                continue;
            }
            let v: [f64; 6] =
                std::array::from_fn(|k| symmetric(&mut self.noise, r.push_velocity[k]));
            self.engine.push(
                e,
                &Vector3::new(v[0], v[1], v[2]),
                &Vector3::new(v[3], v[4], v[5]),
            );
            self.next_push[e] = between(&mut self.noise, r.push_interval_s);
        }
    }

    pub fn engine(&self) -> &dyn Engine {
        self.engine.as_ref()
    }

    /// Starts robot `e` on `frame` of the base pool's reference `reference` exactly, with no
    /// reset noise (lifted out of the floor if it would start in it): an episode whose return
    /// measures the policy on that reference from where evaluation starts it. The episode ends
    /// and the robot restarts as usual.
    pub fn start_exactly(&mut self, e: usize, reference: usize, frame: usize) {
        let r = &self.pool.references[reference];
        let frame = frame.min(r.frames().saturating_sub(2));
        let state = self.out_of_the_floor(RobotState::from_clip(&r.clip, frame));
        self.engine.reset(e, &state);
        self.slots[e] = Slot {
            generated: false,
            reference,
            frame,
            steps: 0,
            last_action: [0.0; NUM_JOINTS],
        };
    }

    /// `state` lifted so that no collider starts inside the floor.
    fn out_of_the_floor(&self, mut state: RobotState) -> RobotState {
        let lowest = self.model.lowest_collider_z(&state.body_poses(&self.kin));
        if lowest < 0.0 {
            state.root_pos.z -= lowest;
        }
        state
    }

    /// Reference-state initialisation with noise at a sampled start; returns the new episode.
    fn start(&mut self, e: usize) -> Slot {
        let generated = self.tracks_generated(e);
        let pool = match (&self.generated, generated) {
            (Some(g), true) => g,
            _ => &self.pool,
        };
        let (r, frame) = pool.sample(&mut self.noise);
        let reference = &pool.references[r];
        let mut state = RobotState::from_clip(&reference.clip, frame);
        let mut u = |h: f64| symmetric(&mut self.noise, h);
        state.root_pos.x += u(task::RESET_XY_M);
        state.root_pos.y += u(task::RESET_XY_M);
        state.root_pos.z += u(task::RESET_Z_M);
        let tilt = UnitQuaternion::from_euler_angles(
            u(task::RESET_ROLL_PITCH_RAD),
            u(task::RESET_ROLL_PITCH_RAD),
            u(task::RESET_YAW_RAD),
        );
        state.root_rot = tilt * state.root_rot;
        for (q, spec) in state.q.iter_mut().zip(JOINTS.iter()) {
            *q = (*q + u(task::RESET_JOINT_RAD)).clamp(spec.lower, spec.upper);
        }
        let v: [f64; 6] = std::array::from_fn(|k| u(task::VELOCITY_RANGE[k]));
        state.root_lin_vel += Vector3::new(v[0], v[1], v[2]);
        state.root_ang_vel += Vector3::new(v[3], v[4], v[5]);
        let state = self.out_of_the_floor(state);
        self.engine.reset(e, &state);
        Slot {
            generated,
            reference: r,
            frame,
            steps: 0,
            last_action: [0.0; NUM_JOINTS],
        }
    }

    /// The PD targets every robot's raw action (one row of [`NUM_JOINTS`] per robot) sets for
    /// the step each takes now: the batch's action mode, then the robot's joint calibration
    /// offset (its encoders' zero is not the joint's).
    pub fn pd_targets(&self, actions: &[f32]) -> Vec<[f64; NUM_JOINTS]> {
        actions
            .chunks_exact(NUM_JOINTS)
            .enumerate()
            .map(|(e, action)| self.pd_target(e, action))
            .collect()
    }

    /// Robot `e`'s PD targets for its raw `action` ([`TrackingEnv::pd_targets`]).
    fn pd_target(&self, e: usize, action: &[f32]) -> [f64; NUM_JOINTS] {
        let slot = &self.slots[e];
        let next = self.reference_of(slot).next_joints(slot.frame);
        let mut targets = self.layout.action.targets(next, action);
        for (t, o) in targets.iter_mut().zip(&self.joint_offset[e]) {
            *t += o;
        }
        targets
    }

    /// Every robot's actor observation in `layout`, whatever the layout the batch observes and
    /// acts in (a teacher's, beside its student's): the last action as `layout`'s action mode
    /// would have said it.
    pub fn observe_actor_in(&self, layout: TrackerLayout, actor: &mut Vec<f32>) {
        actor.clear();
        let mut critic = Vec::with_capacity(CRITIC_OBS);
        for e in 0..self.slots.len() {
            critic.clear();
            self.observe_one(layout, e, actor, &mut critic);
        }
    }

    fn observe_one(
        &self,
        layout: TrackerLayout,
        e: usize,
        actor: &mut Vec<f32>,
        critic: &mut Vec<f32>,
    ) {
        let slot = &self.slots[e];
        let reference = self.reference_of(slot);
        // What the encoders read.
        let mut robot = self.engine.robot_state(e);
        for (q, offset) in robot.q.iter_mut().zip(&self.joint_offset[e]) {
            *q -= offset;
        }
        let mut last_action = slot.last_action;
        // The last action went into this frame; an episode's first has none in any mode.
        if slot.steps > 0 {
            let into = reference.next_joints(slot.frame.saturating_sub(1));
            self.layout
                .action
                .convert(layout.action, into, &mut last_action);
        }
        observe(
            layout.actor,
            reference,
            slot.frame,
            &last_action,
            &robot,
            &self.engine.body_states(e),
            actor,
            critic,
        );
    }

    /// Rewards (per term) and termination of robot `e` after its step into `slot.frame`.
    fn judge(&self, e: usize, action: &[f32], terms: &mut BTreeMap<String, f64>) -> (f64, bool) {
        let slot = &self.slots[e];
        let reference = self.reference_of(slot);
        let f = slot.frame.min(reference.frames() - 1);
        let robot = self.engine.robot_state(e);
        let bodies = self.engine.body_states(e);
        let contacts = self.engine.contacts(e);
        let ref_pose = |b: usize| reference.pose(f, b);
        let (ra, aa) = (ref_pose(ANCHOR_BODY), &bodies[ANCHOR_BODY].pose);
        // BeyondMimic's relative reference: the reference turned by the anchors' yaw difference
        // and moved onto the robot's anchor in x, y (keeping its own height).
        let delta = yaw(&(aa.rotation * ra.rotation.inverse()));
        let mut base = aa.translation.vector;
        base.z = ra.translation.z;
        let n = TRACKED_BODIES.len() as f64;
        let (mut pos, mut ori, mut lin, mut ang) = (0.0, 0.0, 0.0, 0.0);
        for b in TRACKED_BODIES {
            let rel = base + delta * (ref_pose(b).translation.vector - ra.translation.vector);
            pos += (rel - bodies[b].pose.translation.vector).norm_squared() / n;
            ori += (delta * ref_pose(b).rotation)
                .angle_to(&bodies[b].pose.rotation)
                .powi(2)
                / n;
            lin += (reference.lin_vel(f, b) - bodies[b].lin_vel).norm_squared() / n;
            ang += (reference.ang_vel(f, b) - bodies[b].ang_vel).norm_squared() / n;
        }
        let rate: f64 = action
            .iter()
            .zip(&slot.last_action)
            .map(|(a, p)| ((*a - *p) as f64).powi(2))
            .sum();
        let limits: f64 = (0..NUM_JOINTS)
            .map(|j| {
                let (lo, hi) = self.soft[j];
                (lo - robot.q[j]).max(0.0) + (robot.q[j] - hi).max(0.0)
            })
            .sum();
        let undesired = (0..NUM_BODIES)
            .filter(|b| !CONTACT_ALLOWED.contains(b))
            .filter(|b| contacts.body_force[*b] > task::UNDESIRED_CONTACT_N)
            .count() as f64;
        let values = [
            (
                "anchor_pos",
                kernel(
                    task::ANCHOR_POS,
                    (ra.translation.vector - aa.translation.vector).norm_squared(),
                ),
            ),
            (
                "anchor_ori",
                kernel(task::ANCHOR_ORI, ra.rotation.angle_to(&aa.rotation).powi(2)),
            ),
            ("body_pos", kernel(task::BODY_POS, pos)),
            ("body_ori", kernel(task::BODY_ORI, ori)),
            ("body_lin_vel", kernel(task::BODY_LIN_VEL, lin)),
            ("body_ang_vel", kernel(task::BODY_ANG_VEL, ang)),
            ("action_rate", task::ACTION_RATE_WEIGHT * rate),
            ("joint_limit", task::JOINT_LIMIT_WEIGHT * limits),
            (
                "undesired_contacts",
                task::UNDESIRED_CONTACT_WEIGHT * undesired,
            ),
        ];
        let mut reward = 0.0;
        for (name, v) in values {
            let v = v * self.dt;
            reward += v;
            *terms.entry(name.to_owned()).or_insert(0.0) += v;
        }
        let gz = |q: &UnitQuaternion<f64>| (q.inverse() * -Vector3::z()).z;
        let fell = (ra.translation.z - aa.translation.z).abs() > task::ANCHOR_HEIGHT_ERROR_M
            || (gz(&ra.rotation) - gz(&aa.rotation)).abs() > task::GRAVITY_Z_ERROR
            || END_EFFECTORS.iter().any(|b| {
                (ref_pose(*b).translation.z - bodies[*b].pose.translation.z).abs()
                    > task::END_EFFECTOR_HEIGHT_ERROR_M
            });
        (reward, fell)
    }
}

impl VecEnv for TrackingEnv {
    fn num_envs(&self) -> usize {
        self.slots.len()
    }
    fn actor_obs_dim(&self) -> usize {
        self.layout.actor.actor_obs()
    }
    fn critic_obs_dim(&self) -> usize {
        CRITIC_OBS
    }
    fn action_dim(&self) -> usize {
        NUM_JOINTS
    }

    fn observe(&mut self, actor: &mut Vec<f32>, critic: &mut Vec<f32>) {
        actor.clear();
        critic.clear();
        for e in 0..self.slots.len() {
            self.observe_one(self.layout, e, actor, critic);
        }
    }

    fn take_physics_seconds(&mut self) -> f64 {
        std::mem::take(&mut self.physics_s)
    }

    fn step(&mut self, actions: &[f32]) -> StepResult {
        let n = self.slots.len();
        // Per robot, without collecting the batch's targets on the control loop.
        for e in 0..n {
            let targets = self.pd_target(e, &actions[e * NUM_JOINTS..(e + 1) * NUM_JOINTS]);
            self.engine.set_targets(e, &targets);
        }
        self.push_due();
        let clock = std::time::Instant::now();
        self.engine.step();
        self.physics_s += clock.elapsed().as_secs_f64();
        let mut out = StepResult {
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            terms: BTreeMap::new(),
        };
        for e in 0..n {
            self.slots[e].frame += 1;
            self.slots[e].steps += 1;
            let action = &actions[e * NUM_JOINTS..(e + 1) * NUM_JOINTS];
            let (reward, fell) = self.judge(e, action, &mut out.terms);
            out.reward[e] = reward as f32;
            let end = self.slots[e].frame + 1 >= self.reference_of(&self.slots[e]).frames()
                || self.slots[e].steps >= self.episode_steps;
            let slot = &mut self.slots[e];
            slot.last_action = std::array::from_fn(|j| action[j].clamp(-ACTION_CLIP, ACTION_CLIP));
            out.terminated[e] = fell;
            out.truncated[e] = end && !fell;
            if fell {
                let (reference, frame) = (slot.reference, slot.frame);
                match (&mut self.generated, slot.generated) {
                    (Some(g), true) => g.fell_at(reference, frame),
                    _ => self.pool.fell_at(reference, frame),
                }
            }
            if fell || end {
                let fresh = self.start(e);
                self.slots[e] = fresh;
            }
        }
        self.pool.fold_step();
        if let Some(g) = &mut self.generated {
            g.fold_step();
        }
        out
    }
}

#[cfg(test)]
mod tests;
