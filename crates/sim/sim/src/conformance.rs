//! Engine conformance: test bodies written once and run against every engine (as iceoryx2 does for
//! its backends). An engine crate calls each function from a `#[test]` with a factory for itself.
//!
//! ```ignore
//! #[test]
//! fn stands() { gentrack_sim::conformance::stands_under_default_pd(&|cfg| Box::new(MyEngine::new(cfg).unwrap())) }
//! ```

use gentrack_robot::constants::{JOINTS, NUM_BODIES, default_pose};
use gentrack_robot::{Kinematics, Model};
use nalgebra::Isometry3;

use crate::{Engine, RobotState, SimConfig};

/// Builds an engine for a configuration.
pub type Factory<'a> = &'a dyn Fn(SimConfig) -> Box<dyn Engine>;

fn model() -> Model {
    Model::load_g1().expect("G1 model (run deploy/setup.sh)")
}

/// The default pose, standing with the lowest collision point on the floor.
pub fn standing_state(model: &Model) -> RobotState {
    let q = default_pose();
    let kin = Kinematics::new(model);
    let poses = kin.body_poses(&Isometry3::identity(), &q);
    let lowest = model.lowest_collider_z(&poses);
    RobotState::at_rest(Isometry3::translation(0.0, 0.0, -lowest), q)
}

/// Reset puts the robot exactly where it was asked, and the bodies where FK says.
pub fn reset_reports_the_state_given(make: Factory) {
    let model = model();
    let kin = Kinematics::new(&model);
    let mut engine = make(SimConfig::default());
    let mut state = standing_state(&model);
    state.root_pos.z += 0.3;
    state.q[3] += 0.2;
    engine.reset(0, &state);
    let got = engine.robot_state(0);
    assert!(
        (got.root_pos - state.root_pos).norm() < 1e-5,
        "root {} vs {}",
        got.root_pos,
        state.root_pos
    );
    assert!(got.root_rot.angle_to(&state.root_rot) < 1e-5);
    for j in 0..JOINTS.len() {
        assert!(
            (got.q[j] - state.q[j]).abs() < 1e-5,
            "joint {j}: {} vs {}",
            got.q[j],
            state.q[j]
        );
    }
    let fk = state.body_poses(&kin);
    let bodies = engine.body_states(0);
    for b in 0..NUM_BODIES {
        let err = (bodies[b].pose.translation.vector - fk[b].translation.vector).norm();
        assert!(err < 1e-4, "body {b}: {err} m from FK");
    }
}

/// Dropped from 1 m above the floor, the robot falls as g says until it lands.
pub fn falls_under_gravity(make: Factory) {
    let model = model();
    let mut engine = make(SimConfig::default());
    let mut state = standing_state(&model);
    state.root_pos.z += 1.0;
    engine.reset(0, &state);
    engine.set_targets(0, &state.q);
    let steps = 10; // 0.2 s: 0.196 m of free fall
    for _ in 0..steps {
        engine.step();
    }
    let t = steps as f64 * engine.config().control_dt();
    let drop = state.root_pos.z - engine.robot_state(0).root_pos.z;
    let want = 0.5 * crate::GRAVITY * t * t;
    assert!(
        (drop - want).abs() < 0.01,
        "fell {drop} m in {t} s, expected {want}"
    );
}

/// Holding the default pose under PD, the robot rests on both feet, the floor carrying its weight,
/// within the joint limits. Only for 0.3 s: with the SPEC gains the default pose is not a stable
/// stance (the two ankles resist a lean with 2 x 28.5 N m/rad, gravity pushes it with about
/// m g h = 206 N m/rad), so open-loop PD topples after about a second in any faithful simulator;
/// balance is the tracker's job.
pub fn stands_under_default_pd(make: Factory) {
    let model = model();
    let mut engine = make(SimConfig::default());
    let state = standing_state(&model);
    engine.reset(0, &state);
    let mut worst_overshoot: f64 = 0.0;
    for _ in 0..15 {
        engine.set_targets(0, &state.q);
        engine.step();
        let s = engine.robot_state(0);
        for (j, spec) in JOINTS.iter().enumerate() {
            worst_overshoot = worst_overshoot.max((spec.lower - s.q[j]).max(s.q[j] - spec.upper));
        }
    }
    let s = engine.robot_state(0);
    assert!(
        (s.root_pos.z - state.root_pos.z).abs() < 0.05,
        "pelvis at {} m, started at {}",
        s.root_pos.z,
        state.root_pos.z
    );
    assert!(
        s.root_pos.xy().norm() < 0.05,
        "drifted {} m",
        s.root_pos.xy().norm()
    );
    let up = s.root_rot * nalgebra::Vector3::z();
    assert!(up.z > 0.98, "pelvis tilted: up = {up}");
    let c = engine.contacts(0);
    assert_eq!(c.feet, [true, true], "both feet on the ground");
    let weight = model.mass() * crate::GRAVITY;
    let support: f64 = c.body_force.iter().sum();
    assert!(
        (support - weight).abs() < 0.3 * weight,
        "ground carries {support} N of {weight} N"
    );
    assert!(
        worst_overshoot < 0.01,
        "joint limit overshoot {worst_overshoot} rad"
    );
}

/// A target far from the current angle saturates the actuator at its effort limit.
pub fn torques_are_clipped_to_effort(make: Factory) {
    let model = model();
    let mut engine = make(SimConfig::default());
    let state = standing_state(&model);
    engine.reset(0, &state);
    let mut target = state.q;
    target[15] = state.q[15] + 2.5; // left shoulder pitch: kp 14.25 * 2.5 rad = 35.6 N m > 25 N m
    engine.set_targets(0, &target);
    engine.step();
    let tau = engine.applied_torques(0);
    assert!(
        (tau[15].abs() - JOINTS[15].motor.effort()).abs() < 1e-6,
        "shoulder torque {}",
        tau[15]
    );
    for (j, spec) in JOINTS.iter().enumerate() {
        assert!(
            tau[j].abs() <= spec.motor.effort() + 1e-9,
            "joint {j} torque {}",
            tau[j]
        );
    }
}

/// Robots in one batch do not touch each other: robot 0 moves the same whatever robot 1 does.
pub fn robots_are_isolated(make: Factory) {
    let model = model();
    let state = standing_state(&model);
    let run = |n: usize| {
        let mut engine = make(SimConfig {
            num_envs: n,
            ..SimConfig::default()
        });
        for env in 0..n {
            engine.reset(env, &state);
        }
        if n > 1 {
            let mut other = state.clone();
            other.root_pos.z += 0.4; // robot 1 drops onto "its" floor at the same place
            engine.reset(1, &other);
        }
        for _ in 0..25 {
            for env in 0..n {
                engine.set_targets(env, &state.q);
            }
            engine.step();
        }
        engine.robot_state(0)
    };
    let alone = run(1);
    let together = run(2);
    assert!(
        (alone.root_pos - together.root_pos).norm() < 1e-6,
        "{} vs {}",
        alone.root_pos,
        together.root_pos
    );
}

/// The same inputs give the same bits.
pub fn is_deterministic(make: Factory) {
    let model = model();
    let state = standing_state(&model);
    let run = || {
        let mut engine = make(SimConfig::default());
        engine.reset(0, &state);
        let mut target = state.q;
        for k in 0..40 {
            target[16] = 0.2 + 0.5 * (k as f64 * 0.1).sin();
            engine.set_targets(0, &target);
            engine.step();
        }
        let s = engine.robot_state(0);
        (s.root_pos.map(f64::to_bits), s.q.map(f64::to_bits))
    };
    assert_eq!(run(), run());
}

/// Friction is the robot's own: pushed sideways at 1 m/s, a robot on ice slides on, one on rubber
/// stops its feet; and the parameters survive a reset.
pub fn friction_is_per_robot(make: Factory) {
    let model = model();
    let state = standing_state(&model);
    let mut engine = make(SimConfig {
        num_envs: 2,
        ..SimConfig::default()
    });
    let ice = crate::RobotPhysics {
        friction: 0.02,
        ..engine.robot_physics(0)
    };
    engine
        .set_robot_physics(0, &ice)
        .expect("friction is supported");
    for env in 0..2 {
        engine.reset(env, &state);
    }
    assert_eq!(
        engine.robot_physics(0),
        ice,
        "a reset keeps the robot's physics"
    );
    assert_eq!(engine.robot_physics(1).friction, 1.0);
    for _ in 0..5 {
        for env in 0..2 {
            engine.set_targets(env, &state.q);
        }
        engine.step();
    }
    let feet = |e: &dyn Engine, env: usize| {
        let b = e.body_states(env);
        let [l, r] = gentrack_robot::constants::FOOT_BODIES;
        (b[l].pose.translation.vector + b[r].pose.translation.vector).xy() / 2.0
    };
    let before = [feet(&*engine, 0), feet(&*engine, 1)];
    for env in 0..2 {
        engine.push(
            env,
            &nalgebra::Vector3::new(0.0, 1.0, 0.0),
            &nalgebra::Vector3::zeros(),
        );
    }
    for _ in 0..10 {
        for env in 0..2 {
            engine.set_targets(env, &state.q);
        }
        engine.step();
    }
    let slide = |env: usize| (feet(&*engine, env) - before[env]).norm();
    // 0.2 s at 1 m/s, decelerated by 0.02 g: about 0.2 m on ice.
    assert!(slide(0) > 0.12, "on ice the feet slid only {} m", slide(0));
    assert!(
        slide(1) < 0.05,
        "at friction 1 the feet slid {} m",
        slide(1)
    );
}

/// Moving the torso's centre of mass forward by 5 cm loads the waist pitch joint with the torso's
/// weight times 5 cm, against the forward pitch (negative about y). Within a factor: the stance
/// under open-loop PD is already tipping, and tips faster with the load forward.
pub fn torso_com_offset_loads_the_waist(make: Factory) {
    use gentrack_robot::constants::{ANCHOR_BODY, joint_index};
    let model = model();
    let state = standing_state(&model);
    let waist = joint_index("waist_pitch_joint").expect("G1 waist pitch");
    let mut engine = make(SimConfig {
        num_envs: 2,
        ..SimConfig::default()
    });
    let shift = 0.05;
    let forward = crate::RobotPhysics {
        torso_com_offset: nalgebra::Vector3::new(shift, 0.0, 0.0),
        ..engine.robot_physics(0)
    };
    engine
        .set_robot_physics(1, &forward)
        .expect("torso CoM shifts are supported");
    let (mut tau, mut n) = ([0.0; 2], 0.0);
    for env in 0..2 {
        engine.reset(env, &state);
    }
    for k in 0..15 {
        for env in 0..2 {
            engine.set_targets(env, &state.q);
        }
        engine.step();
        if k >= 5 {
            for (env, t) in tau.iter_mut().enumerate() {
                *t += engine.applied_torques(env)[waist];
            }
            n += 1.0;
        }
    }
    let got = (tau[1] - tau[0]) / n;
    let want = model.bodies[ANCHOR_BODY].inertial.mass * crate::GRAVITY * shift;
    assert!(
        -1.6 * want < got && got < -0.7 * want,
        "waist pitch torque changed by {got} N m, the shifted weight makes -{want}"
    );
}
