//! The MuJoCo model against GenTrack's own G1: the MJCF and the URDF must describe one robot (mass,
//! kinematics, armature), and the engine must report states in the frames the interface promises.
#![cfg(feature = "mujoco")]

use gentrack_robot::constants::{BODY_NAMES, JOINTS, NUM_BODIES, NUM_JOINTS, TOTAL_MASS_KG};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::conformance::standing_state;
use gentrack_sim::{Engine, RobotState, SimConfig, SimError};
use gentrack_sim_mujoco::MujocoEngine;
use gentrack_sim_mujoco::mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn g1() -> Model {
    Model::load_g1().expect("G1 model (run deploy/setup.sh)")
}

fn engine(cfg: SimConfig) -> MujocoEngine {
    MujocoEngine::new(cfg).expect("MuJoCo G1 (run deploy/setup.sh)")
}

/// Joint angles spread over each joint's range, different per joint and per `seed`.
fn spread_pose(seed: usize) -> [f64; NUM_JOINTS] {
    std::array::from_fn(|j| {
        let (lo, hi) = JOINTS[j].soft_limits();
        let t = ((j * 7 + seed * 13) % 17) as f64 / 16.0;
        lo + t * (hi - lo)
    })
}

#[test]
fn body_masses_sum_to_the_g1s() {
    let mj = engine(SimConfig::default()).total_mass();
    let urdf = g1().mass();
    println!("MuJoCo bodies: {mj:.6} kg, URDF model: {urdf:.6} kg");
    assert!((mj - 33.34).abs() < 0.005, "MuJoCo mass {mj} kg");
    assert!(
        (mj - TOTAL_MASS_KG).abs() < 0.005,
        "{mj} vs {TOTAL_MASS_KG}"
    );
    assert!((mj - urdf).abs() < 0.005, "MJCF {mj} kg vs URDF {urdf} kg");
}

#[test]
fn body_poses_at_reset_match_urdf_forward_kinematics() {
    let model = g1();
    let kin = Kinematics::new(&model);
    let mut engine = engine(SimConfig::default());
    let (mut worst_pos, mut worst_rot) = (0.0_f64, 0.0_f64);
    for seed in 0..6 {
        let root = Isometry3::from_parts(
            Translation3::new(0.3 * seed as f64, -0.2, 1.0 + 0.1 * seed as f64),
            UnitQuaternion::from_euler_angles(0.3 * seed as f64, -0.2, 1.1 * seed as f64),
        );
        let state = RobotState::at_rest(root, spread_pose(seed));
        engine.reset(0, &state);
        let got = engine.body_states(0);
        let want = state.body_poses(&kin);
        for b in 0..NUM_BODIES {
            let pos = (got[b].pose.translation.vector - want[b].translation.vector).norm();
            let rot = got[b].pose.rotation.angle_to(&want[b].rotation);
            assert!(
                pos < 1e-5,
                "seed {seed}, {}: {pos} m from FK",
                BODY_NAMES[b]
            );
            assert!(
                rot < 1e-5,
                "seed {seed}, {}: {rot} rad from FK",
                BODY_NAMES[b]
            );
            worst_pos = worst_pos.max(pos);
            worst_rot = worst_rot.max(rot);
        }
    }
    println!("worst body error against FK: {worst_pos:.2e} m, {worst_rot:.2e} rad");
}

#[test]
fn armature_is_the_specs_and_the_motors_never_act() {
    let engine = engine(SimConfig::default());
    let m = engine.model();
    for spec in &JOINTS {
        let id = m.name_to_id(MjtObjBase::mjOBJ_JOINT, spec.name).unwrap();
        let dof = m.jnt_dofadr()[id] as usize;
        let armature = m.dof_armature()[dof];
        assert!(
            (armature - spec.motor.armature()).abs() < 1e-9,
            "{}: armature {armature}, spec {}",
            spec.name,
            spec.motor.armature()
        );
    }
    // The MJCF's 29 motors stay in the model but at zero control (torques go to qfrc_applied).
    assert_eq!(m.ffi().nu as usize, NUM_JOINTS);
}

#[test]
fn the_floor_carries_the_configured_friction() {
    let engine = engine(SimConfig {
        friction: 0.6,
        ..SimConfig::default()
    });
    let m = engine.model();
    let floor = m.name_to_id(MjtObjBase::mjOBJ_GEOM, "floor").unwrap();
    assert_eq!(m.geom_type()[floor], MjtGeomBase::mjGEOM_PLANE);
    assert_eq!(m.geom_bodyid()[floor], 0, "the floor belongs to the world");
    assert_eq!(m.geom_friction()[floor][0], 0.6);
    let floor_priority = m.geom_priority()[floor];
    assert!(
        m.geom_priority()
            .iter()
            .enumerate()
            .all(|(g, &p)| g == floor || p < floor_priority),
        "the floor's friction must win over the robot's geoms"
    );
    assert_eq!(m.ffi().npair, 14, "the MJCF's seven foot capsules per foot");
    for pair in m.pair_friction() {
        assert_eq!(&pair[..2], &[0.6, 0.6]);
    }
    assert_eq!(m.opt().timestep, 0.005);
}

#[test]
fn velocities_are_world_frame_for_root_and_bodies() {
    let mut engine = engine(SimConfig::default());
    let mut state = RobotState::at_rest(
        Isometry3::from_parts(
            Translation3::new(0.1, 0.2, 1.5),
            UnitQuaternion::from_euler_angles(0.4, -0.3, 2.0),
        ),
        spread_pose(1),
    );
    state.root_lin_vel = Vector3::new(0.5, -0.25, 1.0);
    state.root_ang_vel = Vector3::new(0.3, -0.7, 1.2);
    state.qd = std::array::from_fn(|j| 0.1 * j as f64 - 1.4);
    engine.reset(0, &state);
    let got = engine.robot_state(0);
    assert!((got.root_lin_vel - state.root_lin_vel).norm() < 1e-12);
    assert!(
        (got.root_ang_vel - state.root_ang_vel).norm() < 1e-12,
        "{} vs {}",
        got.root_ang_vel,
        state.root_ang_vel
    );
    assert_eq!(got.qd, state.qd);
    let pelvis = engine.body_states(0)[0];
    assert!((pelvis.lin_vel - state.root_lin_vel).norm() < 1e-12);
    assert!((pelvis.ang_vel - state.root_ang_vel).norm() < 1e-12);
}

#[test]
fn body_velocities_match_finite_differences_of_body_positions() {
    // One 5 ms physics step per call, in the air so that no contact jolts the bodies.
    let cfg = SimConfig {
        decimation: 1,
        ..SimConfig::default()
    };
    let mut probe = engine(cfg.clone());
    let mut engine = engine(cfg);
    let mut state = RobotState::at_rest(Isometry3::translation(0.0, 0.0, 2.0), spread_pose(2));
    state.root_lin_vel = Vector3::new(0.4, 0.0, 0.2);
    state.root_ang_vel = Vector3::new(0.0, 0.5, -0.3);
    state.qd = std::array::from_fn(|j| if j % 2 == 0 { 1.0 } else { -0.5 });
    engine.reset(0, &state);
    engine.set_targets(0, &state.q);
    let dt = engine.config().physics_dt;
    let mut worst: f64 = 0.0;
    for _ in 0..10 {
        let (s0, before) = (engine.robot_state(0), engine.body_states(0));
        engine.step();
        let (s1, after) = (engine.robot_state(0), engine.body_states(0));
        // Semi-implicit Euler moves every coordinate with the step's final velocity, so the body
        // displacements are those of that velocity held over the step: evaluated half-way, it
        // matches the finite difference to second order in dt.
        let mid = RobotState {
            root_pos: 0.5 * (s0.root_pos + s1.root_pos),
            root_rot: s0.root_rot.slerp(&s1.root_rot, 0.5),
            q: std::array::from_fn(|j| 0.5 * (s0.q[j] + s1.q[j])),
            ..s1.clone()
        };
        probe.reset(0, &mid);
        let at_mid = probe.body_states(0);
        let w = at_mid.iter().map(|b| b.ang_vel.norm()).fold(0.0, f64::max);
        for b in 0..NUM_BODIES {
            let fd = (after[b].pose.translation.vector - before[b].pose.translation.vector) / dt;
            let v = at_mid[b].lin_vel;
            let err = (fd - v).norm();
            worst = worst.max(err);
            // The midpoint rule's remainder, dt^2/24 times the third derivative, which is of order
            // w^2 |v| with w the fastest turning in the chain; the arms spin up to 15 rad/s here,
            // where it is 5e-4 m/s. Velocities of another point (the centre of mass: w x 5 cm) or
            // in another frame would be off by tenths of a m/s.
            let bound = dt * dt * w * w * v.norm() / 6.0 + 1e-6;
            assert!(
                err < bound,
                "{}: finite difference {fd}, reported {v} (bound {bound:.1e})",
                BODY_NAMES[b]
            );
        }
    }
    println!("worst finite-difference mismatch: {worst:.2e} m/s");
}

#[test]
fn standing_robot_is_carried_by_its_feet_alone() {
    let model = g1();
    let mut engine = engine(SimConfig::default());
    let state = standing_state(&model);
    engine.reset(0, &state);
    // 0.1 s: long enough to settle into the floor, short of the slow forward fall that open-loop
    // PD at these gains cannot stop (see `conformance.rs`).
    for _ in 0..5 {
        engine.set_targets(0, &state.q);
        engine.step();
    }
    let c = engine.contacts(0);
    assert_eq!(c.feet, [true, true]);
    let weight = model.mass() * 9.81;
    let support: f64 = c.body_force.iter().sum();
    assert!(
        (support - weight).abs() < 0.2 * weight,
        "{support} N of {weight} N"
    );
    for (b, f) in c.body_force.iter().enumerate() {
        if !gentrack_robot::constants::FOOT_BODIES.contains(&b) {
            assert_eq!(*f, 0.0, "{} touches the floor", BODY_NAMES[b]);
        }
    }

    // Lifted 1 m, nothing touches.
    let mut high = state.clone();
    high.root_pos.z += 1.0;
    engine.reset(0, &high);
    engine.step();
    assert_eq!(engine.contacts(0), gentrack_sim::Contacts::default());
}

#[test]
fn bad_configurations_are_refused_and_bad_envs_named() {
    for cfg in [
        SimConfig {
            physics_dt: 0.0,
            ..SimConfig::default()
        },
        SimConfig {
            decimation: 0,
            ..SimConfig::default()
        },
        SimConfig {
            num_envs: 0,
            ..SimConfig::default()
        },
        SimConfig {
            friction: f64::NAN,
            ..SimConfig::default()
        },
    ] {
        let err = MujocoEngine::new(cfg.clone()).unwrap_err();
        assert!(matches!(err, SimError::Other { .. }), "{cfg:?}: {err}");
        assert!(err.to_string().starts_with("mujoco: "), "{err}");
    }
    let err = MujocoEngine::from_mjcf(
        std::path::Path::new("/nonexistent/g1.xml"),
        SimConfig::default(),
    )
    .unwrap_err();
    assert!(
        matches!(err, SimError::Build { .. }) && err.to_string().contains("/nonexistent/g1.xml"),
        "{err}"
    );

    let engine = engine(SimConfig {
        num_envs: 2,
        ..SimConfig::default()
    });
    let panic = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| engine.robot_state(2)))
        .unwrap_err();
    let msg = panic.downcast_ref::<String>().unwrap();
    assert!(
        msg.contains("environment 2 out of range (batch of 2)"),
        "{msg}"
    );
}
