//! rapier's default engine against MuJoCo, from the same state under the same PD targets: the two
//! must simulate one robot. In the air only the articulated dynamics (mass matrix, bias, armature,
//! PD) act; on the floor contacts and friction join in.
#![cfg(feature = "mujoco")]

use gentrack_robot::Model;
use gentrack_robot::constants::{JOINTS, NUM_JOINTS};
use gentrack_sim::conformance::standing_state;
use gentrack_sim::{Engine, RobotState, SimConfig};
use gentrack_sim_mujoco::MujocoEngine;
use gentrack_sim_rapier::RapierEngine;

fn g1() -> Model {
    Model::load_g1().expect("G1 model (run deploy/setup.sh)")
}

/// Targets sweeping every joint through the middle of its range, out of phase per joint.
fn sweep(k: usize) -> [f64; NUM_JOINTS] {
    std::array::from_fn(|j| {
        let (lo, hi) = JOINTS[j].soft_limits();
        let mid = 0.5 * (lo + hi);
        let amp = 0.25 * (hi - lo).min(1.5);
        mid + amp * (0.15 * k as f64 + j as f64).sin()
    })
}

/// Runs both engines `steps` control steps from `state`; the worst joint-angle difference (rad)
/// and the final root position difference (m).
fn compare(
    state: &RobotState,
    steps: usize,
    target: impl Fn(usize) -> [f64; NUM_JOINTS],
) -> (f64, f64) {
    let model = g1();
    let mut rapier = RapierEngine::new(&model, SimConfig::default()).unwrap();
    let mut mujoco = MujocoEngine::new(SimConfig::default()).unwrap();
    let engines: [&mut dyn Engine; 2] = [&mut rapier, &mut mujoco];
    let mut runs = Vec::new();
    for e in engines {
        e.reset(0, state);
        let mut q = Vec::new();
        for k in 0..steps {
            e.set_targets(0, &target(k));
            e.step();
            q.push(e.robot_state(0));
        }
        runs.push(q);
    }
    let mut worst: f64 = 0.0;
    for (a, b) in runs[0].iter().zip(&runs[1]) {
        for j in 0..NUM_JOINTS {
            worst = worst.max((a.q[j] - b.q[j]).abs());
        }
    }
    let root = (runs[0][steps - 1].root_pos - runs[1][steps - 1].root_pos).norm();
    (worst, root)
}

#[test]
fn in_the_air_the_articulated_dynamics_agree() {
    let mut state = standing_state(&g1());
    state.root_pos.z += 5.0;
    // 0.5 s of free fall while every joint tracks its sweep. The engines differ only by
    // MuJoCo's joint frictionloss (0.1 N m, absent from the URDF) and f64 rounding.
    let (worst, root) = compare(&state, 25, sweep);
    eprintln!("air: joints {worst} rad, root {root} m");
    assert!(worst < 0.02, "joints differ by up to {worst} rad");
    assert!(root < 0.005, "roots {root} m apart");
}

#[test]
fn standing_on_the_floor_agrees() {
    let state = standing_state(&g1());
    // 0.3 s on the floor under the default pose's PD (open-loop PD cannot balance the G1 for
    // longer, see the conformance suite): contacts (hard here, soft in MuJoCo), friction, PD.
    let (worst, root) = compare(&state, 15, |_| state.q);
    eprintln!("floor: joints {worst} rad, root {root} m");
    assert!(worst < 0.05, "joints differ by up to {worst} rad");
    assert!(root < 0.03, "roots {root} m apart");
}
