//! Turning a [`Program`] into a G1 [`Clip`]: per frame, a plan of the pelvis pose, both sole poses
//! and the waist and arm angles; leg inverse kinematics then finds the leg joints that realise the
//! plan, so a planted sole stays where it was put.
//!
//! Every segment starts and ends in a neutral stance (both soles flat under the hips, pelvis at its
//! standing height), which is what lets any sequence of segments follow any other.

use std::f64::consts::{PI, TAU};

use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};

use gentrack_motion::Clip;
use gentrack_robot::constants::{FOOT_BODIES, MOTION_FPS, NUM_JOINTS, default_pose};
use gentrack_robot::{Kinematics, Model};

use crate::ik::{Side, clamp_joint, flat_foot, solve_leg};
use crate::program::{Base, Direction, Gait, Pace, Program, Segment, Upper};

/// First canonical joint of the waist; waist and arms (17 joints) follow it.
const UPPER_FIRST: usize = 12;
const UPPER: usize = NUM_JOINTS - UPPER_FIRST;
/// First joint of each arm within the upper block.
const ARM_FIRST: [usize; 2] = [3, 10];
/// Time over which an action fades in and out (s).
const FADE_S: f64 = 0.4;
/// Time over which locomotion speeds up and slows down (s).
const RAMP_S: f64 = 0.6;
/// Farthest the pelvis travels in one step (m): a foot then lands half of it ahead of the hips.
const MAX_STEP_M: f64 = 0.5;
/// Most a foot turns in one step (rad): the hip yaw of the stance leg takes the difference.
const MAX_TURN_PER_STEP: f64 = 0.5;

/// A planted (or last planted) sole: ground position and heading.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Foot {
    xy: Vector2<f64>,
    yaw: f64,
}

/// Where one segment hands over to the next.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Stance {
    xy: Vector2<f64>,
    yaw: f64,
    feet: [Foot; 2],
}

/// What one frame should look like before inverse kinematics.
#[derive(Debug, Clone, Copy)]
struct Plan {
    pelvis: Isometry3<f64>,
    feet: [Isometry3<f64>; 2],
    upper: [f64; UPPER],
}

/// A rendered program and how well the legs realised it.
#[derive(Debug, Clone)]
pub struct Rendered {
    pub clip: Clip,
    /// Worst distance between a planned and the realised sole position (m).
    pub worst_foot_error_m: f64,
}

/// Renders programs with one robot model.
#[derive(Debug, Clone)]
pub struct Composer {
    kin: Kinematics,
    /// Pelvis height at which the default pose touches the floor (m).
    pelvis_z: f64,
    /// Sole link origin height when the sole is on the floor (m).
    foot_z: f64,
    /// Sole positions under the hips in the default pose, in the pelvis's heading frame.
    foot_offset: [Vector2<f64>; 2],
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// 0 at both ends of `[0, d]`, 1 in between, with smooth ramps of `ramp` seconds.
fn envelope(t: f64, d: f64, ramp: f64) -> f64 {
    let ramp = ramp.min(d / 2.0).max(1e-6);
    smoothstep(t / ramp) * smoothstep((d - t) / ramp)
}

/// Rises over `[a, b]`, holds, falls over `[c, e]` (fractions of the segment).
fn hold(u: f64, a: f64, b: f64, c: f64, e: f64) -> f64 {
    smoothstep((u - a) / (b - a)) * (1.0 - smoothstep((u - c) / (e - c)))
}

fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(TAU) - PI
}

fn rot(yaw: f64, v: Vector2<f64>) -> Vector2<f64> {
    let (s, c) = yaw.sin_cos();
    Vector2::new(c * v.x - s * v.y, s * v.x + c * v.y)
}

/// The left arm's seven angles for a pose; [`mirror`] gives the right arm's. The G1's elbow is bent
/// at right angles at zero and straight at about +1.5 rad.
type Arm = [f64; 7];

/// Default (knees-bent) pose of the left arm.
const ARM_NEUTRAL: Arm = [0.2, 0.2, 0.0, 0.6, 0.0, 0.0, 0.0];

/// A left-arm pose as the right arm's: roll and yaw axes flip sign across the sagittal plane.
fn mirror(a: Arm) -> Arm {
    [a[0], -a[1], -a[2], a[3], -a[4], a[5], -a[6]]
}

fn lerp_arm(a: Arm, b: Arm, w: f64) -> Arm {
    std::array::from_fn(|k| a[k] + (b[k] - a[k]) * w)
}

fn set_arm(upper: &mut [f64; UPPER], side: Side, left_frame: Arm) {
    let a = match side {
        Side::Left => left_frame,
        Side::Right => mirror(left_frame),
    };
    upper[ARM_FIRST[side.index()]..ARM_FIRST[side.index()] + 7].copy_from_slice(&a);
}

fn get_arm(upper: &[f64; UPPER], side: Side) -> Arm {
    let s = &upper[ARM_FIRST[side.index()]..ARM_FIRST[side.index()] + 7];
    let a: Arm = std::array::from_fn(|k| s[k]);
    match side {
        Side::Left => a,
        Side::Right => mirror(a),
    }
}

fn neutral_upper() -> [f64; UPPER] {
    let d = default_pose();
    std::array::from_fn(|k| d[UPPER_FIRST + k])
}

/// Arm poses of an overlay at time `t` (s), per side in the left arm's frame, and its waist yaw.
fn overlay_arms(u: Upper, t: f64, amount: f64, rate: f64) -> ([Option<Arm>; 2], f64) {
    let both = |s: Option<Side>, a: Arm| -> [Option<Arm>; 2] {
        match s {
            None => [Some(a), Some(a)],
            Some(Side::Left) => [Some(a), None],
            Some(Side::Right) => [None, Some(a)],
        }
    };
    match u {
        Upper::Wave { side } => {
            let w = TAU * 1.6 * rate * t;
            let a = [
                -2.2 * amount.min(1.05),
                0.35 + 0.35 * w.sin(),
                0.0,
                0.6 + 0.3 * (w + 0.5).sin(),
                0.0,
                0.0,
                0.0,
            ];
            (both(side, a), 0.0)
        }
        Upper::Reach { side, up } => {
            let a = if up {
                [-2.9 * amount.min(1.05), 0.15, 0.0, 1.45, 0.0, 0.0, 0.0]
            } else {
                [-1.5 * amount, 0.1, 0.0, 1.45, 0.0, 0.0, 0.0]
            };
            (both(side, a), 0.0)
        }
        Upper::Raise { side } => {
            let a = [0.0, 1.45 * amount, 0.0, 1.45, 0.0, 0.0, 0.0];
            (both(side, a), 0.0)
        }
        Upper::Punch => {
            let f = 1.2 * rate;
            let guard = [-0.9, 0.15, 0.0, 0.0, 0.0, 0.0, 0.0];
            let strike = [-1.5, 0.05, 0.0, 1.45, 0.0, 0.0, 0.0];
            let p = |phase: f64| (TAU * (f * t + phase)).sin().max(0.0).powi(2);
            let (pl, pr) = (p(0.0), p(0.5));
            (
                [
                    Some(lerp_arm(guard, strike, pl)),
                    Some(lerp_arm(guard, strike, pr)),
                ],
                -0.25 * amount * (pl - pr),
            )
        }
        Upper::Clap => {
            let c = 0.5 * (1.0 - (TAU * 1.8 * rate * t).cos());
            let a = [-1.25, 0.35 - 0.45 * c, 0.0, 1.0, 0.0, 0.0, 0.0];
            (both(None, a), 0.0)
        }
        Upper::Point { side } => {
            let a = [-1.5, 0.0, 0.0, 1.5, 0.0, 0.0, 0.0];
            (both(Some(side), a), 0.0)
        }
        Upper::ArmCircles => {
            let w = TAU * 0.9 * rate * t;
            let a = [
                -0.1 + 0.55 * amount * w.sin(),
                1.2 + 0.3 * w.cos(),
                0.0,
                1.45,
                0.0,
                0.0,
                0.0,
            ];
            (both(None, a), 0.0)
        }
    }
}

/// Numbers of a gait, from its kind, pace and the segment's rate and amount.
#[derive(Debug, Clone, Copy)]
struct GaitParams {
    speed: f64,
    step_s: f64,
    lift: f64,
    drop: f64,
    bob: f64,
    sway: f64,
    double_support: f64,
    arm_swing: f64,
    elbow: f64,
}

fn gait_params(gait: Gait, pace: Pace, direction: Direction, seg: &Segment) -> GaitParams {
    let pace_k: f64 = match pace {
        Pace::Slow => 0.65,
        Pace::Normal => 1.0,
        Pace::Fast => 1.3,
    };
    let sideways = matches!(direction, Direction::Left | Direction::Right);
    let backward = direction == Direction::Backward;
    let (speed, step_s, lift, drop, bob, sway, ds, arm, elbow) = match gait {
        Gait::Walk => (0.75, 0.5, 0.07, 0.02, 0.012, 0.03, 0.2, 0.3, 0.0),
        Gait::Jog => (1.4, 0.36, 0.1, 0.05, 0.02, 0.015, 0.05, 0.45, -0.45),
        Gait::Run => (2.0, 0.3, 0.12, 0.08, 0.025, 0.01, 0.02, 0.6, -0.55),
    };
    // Sideways and backward steps are shorter: the hips reach less far that way.
    let dir_k = if sideways {
        0.5
    } else if backward {
        0.75
    } else {
        1.0
    };
    let speed = speed * pace_k.min(1.15) * dir_k * seg.rate;
    // Steps no longer than the legs reach at that pelvis height: faster means quicker steps.
    let step_s = (step_s / pace_k.sqrt() / seg.rate.sqrt()).min(MAX_STEP_M * dir_k / speed);
    GaitParams {
        speed,
        step_s,
        lift: lift * seg.amount,
        drop,
        bob,
        sway,
        double_support: ds,
        arm_swing: if sideways { 0.05 } else { arm * pace_k },
        elbow,
    }
}

impl Composer {
    pub fn new(model: &Model) -> Composer {
        let kin = Kinematics::new(model);
        let poses = kin.body_poses(&Isometry3::identity(), &default_pose());
        let pelvis_z = -model.lowest_collider_z(&poses);
        let foot = |s: usize| poses[FOOT_BODIES[s]].translation.vector;
        Composer {
            foot_z: foot(0).z + pelvis_z,
            foot_offset: [foot(0).xy(), foot(1).xy()],
            pelvis_z,
            kin,
        }
    }

    /// Pelvis height of the neutral stance (m).
    pub fn standing_pelvis_z(&self) -> f64 {
        self.pelvis_z
    }

    /// Sole link origin height on the floor (m).
    pub fn sole_z(&self) -> f64 {
        self.foot_z
    }

    fn neutral_feet(&self, xy: Vector2<f64>, yaw: f64) -> [Foot; 2] {
        std::array::from_fn(|s| Foot {
            xy: xy + rot(yaw, self.foot_offset[s]),
            yaw,
        })
    }

    fn sole(&self, f: Foot, lift: f64) -> Isometry3<f64> {
        flat_foot(f.xy.x, f.xy.y, self.foot_z + lift, f.yaw)
    }

    /// Renders a program at 30 FPS.
    pub fn render(&self, program: &Program) -> Rendered {
        let mut stance = Stance {
            xy: Vector2::zeros(),
            yaw: 0.0,
            feet: self.neutral_feet(Vector2::zeros(), 0.0),
        };
        let mut plans: Vec<Plan> = Vec::new();
        for seg in &program.segments {
            stance = self.segment(seg, stance, &mut plans);
        }
        let mut q = default_pose();
        let mut clip = Clip {
            fps: MOTION_FPS,
            root_pos: Vec::with_capacity(plans.len()),
            root_rot: Vec::with_capacity(plans.len()),
            joints: Vec::with_capacity(plans.len()),
            scene: Vec::new(),
        };
        let mut worst = 0.0f64;
        for plan in &plans {
            for (k, v) in plan.upper.iter().enumerate() {
                q[UPPER_FIRST + k] = clamp_joint(UPPER_FIRST + k, *v);
            }
            for side in [Side::Left, Side::Right] {
                let e = solve_leg(
                    &self.kin,
                    &plan.pelvis,
                    &mut q,
                    side,
                    &plan.feet[side.index()],
                );
                worst = worst.max(e);
            }
            clip.root_pos.push(plan.pelvis.translation.vector);
            clip.root_rot.push(plan.pelvis.rotation);
            clip.joints.push(q);
        }
        Rendered {
            clip,
            worst_foot_error_m: worst,
        }
    }

    fn frames(seg: &Segment) -> usize {
        ((seg.duration_s * MOTION_FPS).round() as usize).max(2)
    }

    fn pelvis(&self, xy: Vector2<f64>, dz: f64, roll: f64, pitch: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Vector3::new(xy.x, xy.y, self.pelvis_z + dz).into(),
            UnitQuaternion::from_euler_angles(roll, pitch, yaw),
        )
    }

    /// Appends a segment's plans and returns the stance it ends in.
    fn segment(&self, seg: &Segment, start: Stance, out: &mut Vec<Plan>) -> Stance {
        let first = out.len();
        let end = match seg.base {
            Base::Locomote {
                gait,
                direction,
                pace,
                turn,
                circle,
            } => {
                let p = gait_params(gait, pace, direction, seg);
                let dir = match direction {
                    Direction::Forward => Vector2::new(1.0, 0.0),
                    Direction::Backward => Vector2::new(-1.0, 0.0),
                    Direction::Left => Vector2::new(0.0, 1.0),
                    Direction::Right => Vector2::new(0.0, -1.0),
                };
                let turn_rad = turn.map(|s| {
                    let amount = if circle {
                        TAU * (0.8 + 0.2 * (seg.amount - 0.85) / 0.3)
                    } else {
                        0.5 * seg.rate * seg.duration_s
                    };
                    s.sign() * amount
                });
                let lead = match direction {
                    Direction::Right => Side::Right,
                    _ => match turn {
                        Some(Side::Right) => Side::Right,
                        _ => Side::Left,
                    },
                };
                self.locomote(seg, start, p, dir, turn_rad.unwrap_or(0.0), lead, out)
            }
            Base::TurnInPlace { side, degrees } => {
                let p = GaitParams {
                    speed: 0.0,
                    step_s: 0.55 / seg.rate.sqrt(),
                    lift: 0.05 * seg.amount,
                    drop: 0.02,
                    bob: 0.008,
                    sway: 0.025,
                    double_support: 0.25,
                    arm_swing: 0.05,
                    elbow: 0.0,
                };
                let turn = side.sign() * degrees.to_radians();
                self.locomote(seg, start, p, Vector2::zeros(), turn, side, out)
            }
            _ => self.in_place(seg, start, out),
        };
        self.lay_overlay(seg, &mut out[first..]);
        end
    }

    #[allow(clippy::too_many_arguments)]
    fn locomote(
        &self,
        seg: &Segment,
        start: Stance,
        p: GaitParams,
        dir: Vector2<f64>,
        turn_rad: f64,
        lead: Side,
        out: &mut Vec<Plan>,
    ) -> Stance {
        let n = Self::frames(seg);
        let dt = 1.0 / MOTION_FPS;
        let d = seg.duration_s;
        // Whole steps that fit, the last two of which bring the feet back under the hips; more
        // and quicker ones when turning, so that no step turns a foot by more than the hips allow.
        let span = (d - 0.2).max(0.9);
        let mut steps = ((span / p.step_s).floor() as usize).max(3);
        while steps < 64 {
            let step_s = span / steps as f64;
            let moving_s = (steps - 1) as f64 * step_s;
            let peak_rate = turn_rad.abs() / (moving_s - RAMP_S.min(moving_s / 2.0)).max(1e-3);
            if peak_rate * step_s <= MAX_TURN_PER_STEP {
                break;
            }
            steps += 1;
        }
        let step_s = span / steps as f64;
        let moving_s = (steps - 1) as f64 * step_s;
        let ramp = |t: f64| {
            if t >= moving_s {
                0.0
            } else {
                envelope(t, moving_s, RAMP_S)
            }
        };
        let ramp_area: f64 = (0..n)
            .map(|k| ramp(k as f64 * dt) * dt)
            .sum::<f64>()
            .max(1e-9);
        let omega = turn_rad / ramp_area;
        // The pelvis path first: the feet are placed along it.
        let mut xy = vec![start.xy; n + 1];
        let mut yaw = vec![start.yaw; n + 1];
        for k in 0..n {
            let r = ramp(k as f64 * dt);
            yaw[k + 1] = yaw[k] + omega * r * dt;
            let mid = 0.5 * (yaw[k] + yaw[k + 1]);
            xy[k + 1] = xy[k] + rot(mid, dir * (p.speed * r * dt));
        }
        let at = |t: f64| ((t * MOTION_FPS).round() as usize).min(n);
        let mut feet = start.feet;
        let mut step_plan: Vec<(Side, Foot, Foot)> = Vec::with_capacity(steps);
        for k in 0..steps {
            let side = if k % 2 == 0 { lead } else { lead.other() };
            let land_t = (k + 1) as f64 * step_s;
            let f = at(land_t);
            let ahead = if k + 2 >= steps {
                Vector2::zeros()
            } else {
                let g = (f + 1).min(n);
                (xy[g] - xy[g - 1]) * MOTION_FPS * (step_s / 2.0)
            };
            let land = Foot {
                xy: xy[f] + rot(yaw[f], self.foot_offset[side.index()]) + ahead,
                yaw: yaw[f],
            };
            step_plan.push((side, feet[side.index()], land));
            feet[side.index()] = land;
        }
        let mut upper_neutral = neutral_upper();
        upper_neutral[ARM_FIRST[0] + 3] += p.elbow;
        upper_neutral[ARM_FIRST[1] + 3] += p.elbow;
        let mut planted = start.feet;
        for k in 0..n {
            let t = k as f64 * dt;
            let r = ramp(t);
            let idx = ((t / step_s).floor() as usize).min(steps);
            let mut soles = [self.sole(planted[0], 0.0), self.sole(planted[1], 0.0)];
            let (mut dz, mut sway) = (0.0, Vector2::zeros());
            let mut swing_sign = 0.0;
            if idx < steps {
                let (side, lift, land) = step_plan[idx];
                let phase = t / step_s - idx as f64;
                let u =
                    ((phase - p.double_support / 2.0) / (1.0 - p.double_support)).clamp(0.0, 1.0);
                let s = smoothstep(u);
                let foot = Foot {
                    xy: lift.xy + (land.xy - lift.xy) * s,
                    yaw: lift.yaw + wrap(land.yaw - lift.yaw) * s,
                };
                soles[side.index()] = self.sole(foot, p.lift * (PI * u).sin());
                if phase + dt / step_s >= 1.0 - 1e-9 {
                    planted[side.index()] = land;
                }
                // Weight over the stance foot, lowest in double support: a walking pelvis.
                let active = (r + if idx + 2 >= steps { 0.3 } else { 0.0 }).min(1.0);
                dz = -active * (p.drop + p.bob * 0.5 * (1.0 + (TAU * phase).cos()));
                sway = rot(
                    yaw[k],
                    Vector2::new(
                        0.0,
                        side.other().sign() * p.sway * (PI * phase).sin() * active,
                    ),
                );
                swing_sign = if side == lead { 1.0 } else { -1.0 } * (PI * phase).sin();
            }
            let lean = 0.05 * p.speed * dir.x * r;
            let mut upper = upper_neutral;
            // Arms swing against the legs: the arm opposite the swinging leg comes forward.
            let swing = p.arm_swing * r * swing_sign;
            let lead_arm = ARM_FIRST[lead.index()];
            let other_arm = ARM_FIRST[lead.other().index()];
            upper[lead_arm] += swing * dir.x;
            upper[other_arm] -= swing * dir.x;
            out.push(Plan {
                pelvis: self.pelvis(xy[k] + sway, dz, 0.0, lean, yaw[k]),
                feet: soles,
                upper,
            });
        }
        Stance {
            xy: xy[n],
            yaw: yaw[n],
            feet,
        }
    }

    /// Whole-body actions that keep the stance where it is (a forward jump moves it).
    fn in_place(&self, seg: &Segment, start: Stance, out: &mut Vec<Plan>) -> Stance {
        let n = Self::frames(seg);
        let d = seg.duration_s;
        let (a, rate) = (seg.amount, seg.rate);
        let mut end = start;
        for k in 0..n {
            let t = k as f64 / MOTION_FPS;
            let u = t / d;
            // Offsets in the heading frame: pelvis (x, y, z, roll, pitch, yaw), soles (x, y, lift).
            let mut pel = [0.0; 6];
            let mut sole = [[0.0; 3]; 2];
            let mut upper = neutral_upper();
            let mut arms: Option<Arm> = None;
            match seg.base {
                Base::Stand => {
                    pel[2] = -0.005 * (1.0 - (TAU * 0.3 * t).cos());
                }
                Base::Squat { repeats } => {
                    let b = 0.5 * (1.0 - (TAU * repeats as f64 * u).cos()) * envelope(t, d, 0.2);
                    pel[2] = -0.3 * a * b;
                    pel[0] = -0.06 * b;
                    pel[4] = 0.35 * b;
                    upper[2] = 0.15 * b;
                    arms = Some(lerp_arm(
                        ARM_NEUTRAL,
                        [-1.3, 0.2, 0.0, 1.3, 0.0, 0.0, 0.0],
                        b,
                    ));
                }
                Base::Lunge { side } => {
                    let step = hold(u, 0.05, 0.3, 0.7, 0.95);
                    let lift = (PI * ((u - 0.05) / 0.25).clamp(0.0, 1.0)).sin()
                        + (PI * ((u - 0.7) / 0.25).clamp(0.0, 1.0)).sin();
                    let sink = hold(u, 0.3, 0.45, 0.55, 0.7);
                    sole[side.index()] = [0.4 * a * step, 0.0, 0.06 * lift];
                    pel[0] = 0.2 * a * step;
                    pel[2] = -0.02 * step - 0.16 * a * sink;
                }
                Base::Bow => {
                    let b = hold(u, 0.1, 0.4, 0.65, 0.95);
                    upper[2] = 0.45 * a * b;
                    pel[4] = 0.4 * a * b;
                    pel[0] = -0.08 * b;
                    pel[2] = -0.04 * b;
                }
                Base::Kick { side } => {
                    let shift = hold(u, 0.0, 0.25, 0.8, 1.0);
                    let stance = side.other();
                    pel[1] = stance.sign() * 0.07 * shift;
                    pel[2] = -0.02 * shift;
                    let kick = hold(u, 0.3, 0.5, 0.5, 0.75);
                    let up = hold(u, 0.25, 0.5, 0.55, 0.8);
                    sole[side.index()] = [0.35 * a * kick, 0.0, 0.04 * up + 0.22 * a * kick];
                    pel[4] = -0.1 * kick;
                    arms = Some(lerp_arm(
                        ARM_NEUTRAL,
                        [0.0, 0.6, 0.0, 1.2, 0.0, 0.0, 0.0],
                        shift,
                    ));
                }
                Base::Lean { side } => {
                    let b = hold(u, 0.1, 0.4, 0.65, 0.95);
                    upper[1] = -side.sign() * 0.4 * a * b;
                    pel[3] = -side.sign() * 0.08 * b;
                    pel[1] = -side.sign() * 0.02 * b;
                }
                Base::Twist => {
                    let e = envelope(t, d, 0.5);
                    upper[0] = 0.8 * a * (TAU * 0.5 * rate * t).sin() * e;
                    arms = Some(lerp_arm(
                        ARM_NEUTRAL,
                        [0.2, 0.5, 0.0, 0.3, 0.0, 0.0, 0.0],
                        e,
                    ));
                }
                Base::OneLeg { side } => {
                    let shift = hold(u, 0.0, 0.2, 0.8, 1.0);
                    let up = hold(u, 0.2, 0.35, 0.7, 0.85);
                    pel[1] = side.other().sign() * 0.08 * shift;
                    pel[2] = -0.03 * shift;
                    sole[side.index()] = [0.08 * up, 0.0, 0.25 * a * up];
                    arms = Some(lerp_arm(
                        ARM_NEUTRAL,
                        [0.0, 1.1, 0.0, 1.3, 0.0, 0.0, 0.0],
                        shift,
                    ));
                }
                Base::Jump { forward } => {
                    let crouch = hold(u, 0.05, 0.35, 0.35, 0.45) + hold(u, 0.6, 0.65, 0.7, 0.9);
                    let flight = ((u - 0.42) / 0.2).clamp(0.0, 1.0);
                    let air = (PI * flight).sin();
                    let ahead = if forward {
                        0.4 * a * smoothstep(flight)
                    } else {
                        0.0
                    };
                    pel[2] = -0.15 * crouch + 0.1 * a * air;
                    pel[0] = ahead;
                    pel[4] = 0.25 * crouch;
                    sole.fill([ahead, 0.0, 0.12 * a * air]);
                    let back = [0.7, 0.2, 0.0, 1.2, 0.0, 0.0, 0.0];
                    let up = [-1.6, 0.2, 0.0, 1.3, 0.0, 0.0, 0.0];
                    let w_back = hold(u, 0.05, 0.35, 0.38, 0.42);
                    let w_up = hold(u, 0.38, 0.45, 0.6, 0.8);
                    arms = Some(lerp_arm(lerp_arm(ARM_NEUTRAL, back, w_back), up, w_up));
                }
                Base::Locomote { .. } | Base::TurnInPlace { .. } => {
                    unreachable!("locomotion is rendered by Composer::locomote")
                }
            }
            if let Some(arm) = arms {
                set_arm(&mut upper, Side::Left, arm);
                set_arm(&mut upper, Side::Right, arm);
            }
            let xy = start.xy + rot(start.yaw, Vector2::new(pel[0], pel[1]));
            let feet: [Isometry3<f64>; 2] = std::array::from_fn(|s| {
                let f = start.feet[s];
                let shifted = Foot {
                    xy: f.xy + rot(start.yaw, Vector2::new(sole[s][0], sole[s][1])),
                    yaw: f.yaw,
                };
                if k + 1 == n {
                    end.feet[s] = shifted;
                }
                self.sole(shifted, sole[s][2])
            });
            if k + 1 == n {
                end.xy = xy;
            }
            out.push(Plan {
                pelvis: self.pelvis(xy, pel[2], pel[3], pel[4], start.yaw + pel[5]),
                feet,
                upper,
            });
        }
        end
    }

    /// Blends the overlay's arm poses in over the base's, fading in and out.
    fn lay_overlay(&self, seg: &Segment, plans: &mut [Plan]) {
        let Some(upper) = seg.overlay else {
            return;
        };
        let d = seg.duration_s;
        for (k, plan) in plans.iter_mut().enumerate() {
            let t = k as f64 / MOTION_FPS;
            let w = envelope(t, d, FADE_S);
            let (arms, waist_yaw) = overlay_arms(upper, t, seg.amount, seg.rate);
            for side in [Side::Left, Side::Right] {
                if let Some(target) = arms[side.index()] {
                    let base = get_arm(&plan.upper, side);
                    set_arm(&mut plan.upper, side, lerp_arm(base, target, w));
                }
            }
            plan.upper[0] += waist_yaw * w;
        }
    }
}
