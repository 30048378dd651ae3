//! The numbers of the tracking task (SPEC.md section 4), cited once: reward weights and sigmas,
//! termination thresholds, reset noise, adaptive sampling, and the command's future frames.

/// One `w * exp(-err / sigma^2)` term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kernel {
    pub weight: f64,
    pub sigma: f64,
}

pub const ANCHOR_POS: Kernel = Kernel {
    weight: 0.5,
    sigma: 0.3,
};
pub const ANCHOR_ORI: Kernel = Kernel {
    weight: 0.5,
    sigma: 0.4,
};
pub const BODY_POS: Kernel = Kernel {
    weight: 1.0,
    sigma: 0.3,
};
pub const BODY_ORI: Kernel = Kernel {
    weight: 1.0,
    sigma: 0.4,
};
pub const BODY_LIN_VEL: Kernel = Kernel {
    weight: 1.0,
    sigma: 1.0,
};
// SPEC.md (and BeyondMimic) write 3.14, not pi.
#[allow(clippy::approx_constant)]
pub const BODY_ANG_VEL: Kernel = Kernel {
    weight: 1.0,
    sigma: 3.14,
};
/// Weight of `sum (a - a_prev)^2`.
pub const ACTION_RATE_WEIGHT: f64 = -0.1;
/// Weight of the summed excursion beyond the joints' soft limits (rad).
pub const JOINT_LIMIT_WEIGHT: f64 = -10.0;
/// Weight of the number of bodies other than ankle-roll and wrist-yaw links pushed by more than
/// [`UNDESIRED_CONTACT_N`].
pub const UNDESIRED_CONTACT_WEIGHT: f64 = -0.1;
pub const UNDESIRED_CONTACT_N: f64 = 1.0;

/// Training terminations.
pub const ANCHOR_HEIGHT_ERROR_M: f64 = 0.25;
pub const GRAVITY_Z_ERROR: f64 = 0.8;
pub const END_EFFECTOR_HEIGHT_ERROR_M: f64 = 0.25;

/// Reference-state initialisation noise (uniform half-ranges).
pub const RESET_XY_M: f64 = 0.05;
pub const RESET_Z_M: f64 = 0.01;
pub const RESET_ROLL_PITCH_RAD: f64 = 0.1;
pub const RESET_YAW_RAD: f64 = 0.2;
pub const RESET_JOINT_RAD: f64 = 0.1;

/// Half-ranges of the root velocity change a start and a push draw: x, y, z (m/s), roll, pitch,
/// yaw (rad/s), world frame. SPEC.md gives none; BeyondMimic draws these (its `VELOCITY_RANGE`)
/// for both, added to the reference's velocity at a start.
pub const VELOCITY_RANGE: [f64; 6] = [0.5, 0.5, 0.2, 0.52, 0.52, 0.78];

/// An episode that neither falls nor reaches its reference's end is cut (truncated, its value
/// bootstrapped) after this long. SPEC.md gives none; BeyondMimic's `episode_length_s`.
pub const EPISODE_S: f64 = 10.0;

/// Adaptive start sampling: bin width (s), uniform share (SPEC.md section 4), and the failure
/// EMA's rate per control step (SPEC.md names no rate: BeyondMimic's `adaptive_alpha`, a bin's
/// falls of the last ~1,000 steps, i.e. 20 s of every robot).
pub const SAMPLING_BIN_S: f64 = 1.0;
pub const SAMPLING_UNIFORM: f64 = 0.1;
pub const SAMPLING_EMA_PER_STEP: f64 = 0.001;

/// Future reference frames in the command, in control steps (ProtoMotions' G1 choice).
pub const COMMAND_STEPS: [usize; 4] = [1, 2, 4, 8];

/// Domain randomisation (SPEC.md section 4; the ranges and the push schedule SPEC.md leaves open
/// are BeyondMimic's `EventCfg`). Friction, joint offsets and the torso's centre of mass are drawn
/// once per robot when the batch is built (Isaac Lab's `startup` events), pushes on a timer.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Randomization {
    /// Ground friction, uniform in this range.
    pub friction: (f64, f64),
    /// Half-range of each joint's calibration offset (rad): the encoders read `q - offset` and
    /// the action's zero is `default + offset`.
    pub joint_offset_rad: f64,
    /// Half-ranges of the torso centre-of-mass shift (m), x, y, z in the torso frame.
    pub torso_com_m: [f64; 3],
    /// Seconds between pushes, uniform in this range.
    pub push_interval_s: (f64, f64),
    /// Half-ranges of a push's root velocity change: x, y, z (m/s), roll, pitch, yaw (rad/s).
    pub push_velocity: [f64; 6],
}

/// The randomisation tracker training uses.
pub const RANDOMIZATION: Randomization = Randomization {
    friction: (0.3, 1.6),
    joint_offset_rad: 0.01,
    torso_com_m: [0.025, 0.05, 0.05],
    push_interval_s: (1.0, 3.0),
    push_velocity: VELOCITY_RANGE,
};

impl Randomization {
    /// Nothing randomised: the nominal robot, never pushed (evaluation, tests).
    pub const NONE: Randomization = Randomization {
        friction: (1.0, 1.0),
        joint_offset_rad: 0.0,
        torso_com_m: [0.0; 3],
        push_interval_s: (f64::INFINITY, f64::INFINITY),
        push_velocity: [0.0; 6],
    };
}
