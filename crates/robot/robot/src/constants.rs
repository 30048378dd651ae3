//! The G1's numbers, in one table (SPEC.md sections 1-2).
//!
//! Joint limits and axes are those of mjlab's `g1.xml`, which equal the unitree_ros URDF and the
//! holosoma URDF the project loads (a test checks the loaded URDF against this table). Motor classes,
//! armature and effort follow BeyondMimic `robots/g1.py` (= mjlab `g1_constants.py`); the default pose is
//! BeyondMimic's `G1_CYLINDER_CFG.init_state`.
//!
//! Gains are not tabulated but derived, as BeyondMimic does, from the reflected rotor inertia:
//! with natural frequency `w = 2 pi 10 Hz` and damping ratio `zeta = 2`,
//! `kp = armature * w^2`, `kd = 2 * zeta * armature * w`; the action maps to a target by
//! `q_target = q_default + scale * a` with `scale = 0.25 * effort / kp`.
//!
//! Where sources disagree, this table picks one and says so here, once:
//! - the unitree_ros URDF gives the 4-bar ankles and waist roll/pitch 35 Nm and 30 rad/s; we use
//!   BeyondMimic's doubled 5020 (50 Nm, 37 rad/s), which the holosoma URDF also carries;
//! - SONIC treats hip pitch as a 7520-22 (139 Nm, 20 rad/s); we keep BeyondMimic's 7520-14;
//! - holosoma's MJCF hip-roll motor `ctrlrange` says +-88 Nm while training used 139 Nm; we use 139.

use std::f64::consts::PI;

/// Actuated joints.
pub const NUM_JOINTS: usize = 29;
/// Movable bodies: the floating pelvis plus one per joint.
pub const NUM_BODIES: usize = NUM_JOINTS + 1;

/// Physics step (s): 200 Hz.
pub const PHYSICS_DT: f64 = 0.005;
/// Physics steps per policy step: the policy runs at 50 Hz.
pub const DECIMATION: usize = 4;
/// Frame rate at which motions are stored and generated.
pub const MOTION_FPS: f64 = 30.0;

/// PD natural frequency (rad/s) used to derive gains from armature.
pub const PD_NATURAL_FREQUENCY: f64 = 2.0 * PI * 10.0;
/// PD damping ratio used to derive `kd`.
pub const PD_DAMPING_RATIO: f64 = 2.0;
/// Fraction of `effort / kp` that one unit of action moves the target.
pub const ACTION_SCALE_FRACTION: f64 = 0.25;
/// Soft joint limits span this fraction of the hard range, centred on it.
pub const SOFT_LIMIT_FRACTION: f64 = 0.9;

/// Total mass of the G1 (kg).
pub const TOTAL_MASS_KG: f64 = 33.341;
/// Pelvis height with every joint at zero (m).
pub const PELVIS_HEIGHT_ZERO_POSE: f64 = 0.793;
/// Pelvis height in the knees-bent default pose (m).
pub const PELVIS_HEIGHT_DEFAULT_POSE: f64 = 0.76;

/// The rotor classes of the G1 and their reflected inertia, peak torque and speed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motor {
    /// Unitree 5020 (arms).
    M5020,
    /// Unitree 7520 with the 14.3 gear (hip pitch/yaw, waist yaw).
    M7520x14,
    /// Unitree 7520 with the 22.5 gear (hip roll, knee).
    M7520x22,
    /// Unitree 4010 (wrist pitch/yaw).
    M4010,
    /// Two 5020s driving a 4-bar linkage (ankles, waist roll/pitch): twice the 5020's armature and effort.
    Dual5020,
}

impl Motor {
    /// Reflected rotor inertia (kg m^2).
    pub const fn armature(self) -> f64 {
        match self {
            Motor::M5020 => 0.003609725,
            Motor::M7520x14 => 0.010177520,
            Motor::M7520x22 => 0.025101925,
            Motor::M4010 => 0.00425,
            Motor::Dual5020 => 2.0 * 0.003609725,
        }
    }

    /// Torque limit (N m).
    pub const fn effort(self) -> f64 {
        match self {
            Motor::M5020 => 25.0,
            Motor::M7520x14 => 88.0,
            Motor::M7520x22 => 139.0,
            Motor::M4010 => 5.0,
            Motor::Dual5020 => 50.0,
        }
    }

    /// Speed limit (rad/s).
    pub const fn velocity(self) -> f64 {
        match self {
            Motor::M5020 | Motor::Dual5020 => 37.0,
            Motor::M7520x14 => 32.0,
            Motor::M7520x22 => 20.0,
            Motor::M4010 => 22.0,
        }
    }

    /// Proportional gain (N m / rad).
    pub fn kp(self) -> f64 {
        self.armature() * PD_NATURAL_FREQUENCY * PD_NATURAL_FREQUENCY
    }

    /// Derivative gain (N m s / rad).
    pub fn kd(self) -> f64 {
        2.0 * PD_DAMPING_RATIO * self.armature() * PD_NATURAL_FREQUENCY
    }

    /// Radians of target offset per unit of action.
    pub fn action_scale(self) -> f64 {
        ACTION_SCALE_FRACTION * self.effort() / self.kp()
    }
}

/// The axis a revolute joint turns about, in its own frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    pub const fn unit(self) -> [f64; 3] {
        match self {
            Axis::X => [1.0, 0.0, 0.0],
            Axis::Y => [0.0, 1.0, 0.0],
            Axis::Z => [0.0, 0.0, 1.0],
        }
    }
}

/// One actuated joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointSpec {
    /// URDF/MJCF name, with the `_joint` suffix.
    pub name: &'static str,
    pub axis: Axis,
    /// Hard position limits (rad).
    pub lower: f64,
    pub upper: f64,
    pub motor: Motor,
    /// Default (knees-bent) pose angle (rad): the action's zero.
    pub default: f64,
}

impl JointSpec {
    /// Soft limits: [`SOFT_LIMIT_FRACTION`] of the range around its middle.
    pub fn soft_limits(&self) -> (f64, f64) {
        let mid = 0.5 * (self.lower + self.upper);
        let half = 0.5 * (self.upper - self.lower) * SOFT_LIMIT_FRACTION;
        (mid - half, mid + half)
    }
}

const fn j(
    name: &'static str,
    axis: Axis,
    lower: f64,
    upper: f64,
    motor: Motor,
    default: f64,
) -> JointSpec {
    JointSpec {
        name,
        axis,
        lower,
        upper,
        motor,
        default,
    }
}

use Axis::{X, Y, Z};
use Motor::{Dual5020, M4010, M5020, M7520x14, M7520x22};

/// The 29 joints in canonical order (URDF/MuJoCo depth-first = Unitree SDK motor index).
// Limits such as 0.5236 are the published decimals, not pi/6: they must match the URDF digit for digit.
#[allow(clippy::approx_constant)]
#[rustfmt::skip]
pub const JOINTS: [JointSpec; NUM_JOINTS] = [
    j("left_hip_pitch_joint",       Y, -2.5307,   2.8798,   M7520x14, -0.312),
    j("left_hip_roll_joint",        X, -0.5236,   2.9671,   M7520x22,  0.0),
    j("left_hip_yaw_joint",         Z, -2.7576,   2.7576,   M7520x14,  0.0),
    j("left_knee_joint",            Y, -0.087267, 2.8798,   M7520x22,  0.669),
    j("left_ankle_pitch_joint",     Y, -0.87267,  0.5236,   Dual5020, -0.363),
    j("left_ankle_roll_joint",      X, -0.2618,   0.2618,   Dual5020,  0.0),
    j("right_hip_pitch_joint",      Y, -2.5307,   2.8798,   M7520x14, -0.312),
    j("right_hip_roll_joint",       X, -2.9671,   0.5236,   M7520x22,  0.0),
    j("right_hip_yaw_joint",        Z, -2.7576,   2.7576,   M7520x14,  0.0),
    j("right_knee_joint",           Y, -0.087267, 2.8798,   M7520x22,  0.669),
    j("right_ankle_pitch_joint",    Y, -0.87267,  0.5236,   Dual5020, -0.363),
    j("right_ankle_roll_joint",     X, -0.2618,   0.2618,   Dual5020,  0.0),
    j("waist_yaw_joint",            Z, -2.618,    2.618,    M7520x14,  0.0),
    j("waist_roll_joint",           X, -0.52,     0.52,     Dual5020,  0.0),
    j("waist_pitch_joint",          Y, -0.52,     0.52,     Dual5020,  0.0),
    j("left_shoulder_pitch_joint",  Y, -3.0892,   2.6704,   M5020,     0.2),
    j("left_shoulder_roll_joint",   X, -1.5882,   2.2515,   M5020,     0.2),
    j("left_shoulder_yaw_joint",    Z, -2.618,    2.618,    M5020,     0.0),
    j("left_elbow_joint",           Y, -1.0472,   2.0944,   M5020,     0.6),
    j("left_wrist_roll_joint",      X, -1.97222,  1.97222,  M5020,     0.0),
    j("left_wrist_pitch_joint",     Y, -1.61443,  1.61443,  M4010,     0.0),
    j("left_wrist_yaw_joint",       Z, -1.61443,  1.61443,  M4010,     0.0),
    j("right_shoulder_pitch_joint", Y, -3.0892,   2.6704,   M5020,     0.2),
    j("right_shoulder_roll_joint",  X, -2.2515,   1.5882,   M5020,    -0.2),
    j("right_shoulder_yaw_joint",   Z, -2.618,    2.618,    M5020,     0.0),
    j("right_elbow_joint",          Y, -1.0472,   2.0944,   M5020,     0.6),
    j("right_wrist_roll_joint",     X, -1.97222,  1.97222,  M5020,     0.0),
    j("right_wrist_pitch_joint",    Y, -1.61443,  1.61443,  M4010,     0.0),
    j("right_wrist_yaw_joint",      Z, -1.61443,  1.61443,  M4010,     0.0),
];

/// The 30 movable bodies in canonical depth-first order; body `i + 1` is moved by joint `i`
/// (`<name>_joint` moves `<name>_link`, except that `waist_pitch_joint` moves `torso_link`).
#[rustfmt::skip]
pub const BODY_NAMES: [&str; NUM_BODIES] = [
    "pelvis",
    "left_hip_pitch_link", "left_hip_roll_link", "left_hip_yaw_link", "left_knee_link",
    "left_ankle_pitch_link", "left_ankle_roll_link",
    "right_hip_pitch_link", "right_hip_roll_link", "right_hip_yaw_link", "right_knee_link",
    "right_ankle_pitch_link", "right_ankle_roll_link",
    "waist_yaw_link", "waist_roll_link", "torso_link",
    "left_shoulder_pitch_link", "left_shoulder_roll_link", "left_shoulder_yaw_link", "left_elbow_link",
    "left_wrist_roll_link", "left_wrist_pitch_link", "left_wrist_yaw_link",
    "right_shoulder_pitch_link", "right_shoulder_roll_link", "right_shoulder_yaw_link", "right_elbow_link",
    "right_wrist_roll_link", "right_wrist_pitch_link", "right_wrist_yaw_link",
];

/// The fixed 14-body tracked set (BeyondMimic = SONIC), as indices into [`BODY_NAMES`].
pub const TRACKED_BODIES: [usize; 14] = [0, 2, 4, 6, 8, 10, 12, 15, 17, 19, 22, 24, 26, 29];

/// The anchor body of the tracking command (BeyondMimic, mjlab, holosoma): `torso_link`.
pub const ANCHOR_BODY: usize = 15;

/// Feet: the ankle-roll links carry the soles.
pub const FOOT_BODIES: [usize; 2] = [6, 12];

/// IsaacLab/PhysX articulation order (BeyondMimic npz, SONIC, ProtoMotions), as canonical indices:
/// `isaaclab[k]` is the canonical index of the k-th IsaacLab joint.
pub const ISAACLAB_JOINT_ORDER: [usize; NUM_JOINTS] = [
    0, 6, 12, 1, 7, 13, 2, 8, 14, 3, 9, 15, 22, 4, 10, 16, 23, 5, 11, 17, 24, 18, 25, 19, 26, 20,
    27, 21, 28,
];

/// Canonical index of a joint by name (with or without the `_joint` suffix).
pub fn joint_index(name: &str) -> Option<usize> {
    JOINTS
        .iter()
        .position(|j| j.name == name || j.name.strip_suffix("_joint") == Some(name))
}

/// Canonical index of a body by name.
pub fn body_index(name: &str) -> Option<usize> {
    BODY_NAMES.iter().position(|b| *b == name)
}

/// The default (knees-bent) joint angles in canonical order.
pub fn default_pose() -> [f64; NUM_JOINTS] {
    JOINTS.map(|j| j.default)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derived_gains_match_the_published_table() {
        // SPEC.md's table prints kp/kd/scale rounded; derived values must agree with it.
        let printed = [
            (M7520x14, 40.18, 2.558, 0.5475),
            (M7520x22, 99.10, 6.309, 0.3507),
            (Dual5020, 28.50, 1.814, 0.4386),
            (M5020, 14.25, 0.907, 0.4386),
            (M4010, 16.78, 1.068, 0.0745),
        ];
        for (motor, kp, kd, scale) in printed {
            assert!(
                (motor.kp() - kp).abs() < 0.01,
                "{motor:?} kp {}",
                motor.kp()
            );
            assert!(
                (motor.kd() - kd).abs() < 0.001,
                "{motor:?} kd {}",
                motor.kd()
            );
            assert!(
                (motor.action_scale() - scale).abs() < 0.0005,
                "{motor:?} scale {}",
                motor.action_scale()
            );
        }
    }

    #[test]
    fn isaaclab_order_is_a_permutation() {
        let mut seen = [false; NUM_JOINTS];
        for &i in &ISAACLAB_JOINT_ORDER {
            assert!(!seen[i]);
            seen[i] = true;
        }
    }

    #[test]
    fn tracked_bodies_are_the_named_fourteen() {
        let names: Vec<_> = TRACKED_BODIES.iter().map(|&i| BODY_NAMES[i]).collect();
        assert_eq!(
            names,
            [
                "pelvis",
                "left_hip_roll_link",
                "left_knee_link",
                "left_ankle_roll_link",
                "right_hip_roll_link",
                "right_knee_link",
                "right_ankle_roll_link",
                "torso_link",
                "left_shoulder_roll_link",
                "left_elbow_link",
                "left_wrist_yaw_link",
                "right_shoulder_roll_link",
                "right_elbow_link",
                "right_wrist_yaw_link",
            ]
        );
        assert_eq!(BODY_NAMES[ANCHOR_BODY], "torso_link");
        assert_eq!(
            FOOT_BODIES.map(|i| BODY_NAMES[i]),
            ["left_ankle_roll_link", "right_ankle_roll_link"]
        );
    }

    #[test]
    fn body_i_plus_one_is_moved_by_joint_i() {
        for (i, joint) in JOINTS.iter().enumerate() {
            let stem = joint.name.strip_suffix("_joint").unwrap();
            // The one exception to the naming: the waist pitch joint carries the torso.
            let want = if stem == "waist_pitch" {
                "torso_link".to_owned()
            } else {
                format!("{stem}_link")
            };
            assert_eq!(BODY_NAMES[i + 1], want);
        }
    }

    #[test]
    fn default_pose_lies_within_soft_limits() {
        for joint in &JOINTS {
            let (lo, hi) = joint.soft_limits();
            assert!(lo <= joint.default && joint.default <= hi, "{}", joint.name);
        }
        assert_eq!(joint_index("waist_pitch"), Some(14));
        assert_eq!(joint_index("right_wrist_yaw_joint"), Some(28));
    }
}
