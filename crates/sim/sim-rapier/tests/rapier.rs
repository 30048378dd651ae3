//! rapier-specific checks beyond the conformance suite: joint readout, velocity composition on
//! reset, and a benchmark (ignored by default; run it in release).

use std::time::Instant;

use gentrack_robot::constants::{JOINTS, NUM_BODIES, NUM_JOINTS};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::conformance::standing_state;
use gentrack_sim::{Engine, RobotState, SimConfig};
use gentrack_sim_rapier::{JointModel, RapierConfig, RapierEngine};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};

fn model() -> Model {
    Model::load_g1().expect("G1 model (run deploy/setup.sh)")
}

/// A small deterministic generator, so the poses are the same on every run.
struct Lcg(u64);

impl Lcg {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
}

fn random_state(rng: &mut Lcg) -> RobotState {
    let q = JOINTS.map(|j| rng.range(j.lower, j.upper));
    let root = Isometry3::from_parts(
        Vector3::new(
            rng.range(-2.0, 2.0),
            rng.range(-2.0, 2.0),
            rng.range(1.5, 2.5),
        )
        .into(),
        UnitQuaternion::from_euler_angles(
            rng.range(-3.0, 3.0),
            rng.range(-1.5, 1.5),
            rng.range(-3.0, 3.0),
        ),
    );
    let mut state = RobotState::at_rest(root, q);
    state.root_lin_vel = Vector3::new(
        rng.range(-1.0, 1.0),
        rng.range(-1.0, 1.0),
        rng.range(-1.0, 1.0),
    );
    state.root_ang_vel = Vector3::new(
        rng.range(-2.0, 2.0),
        rng.range(-2.0, 2.0),
        rng.range(-2.0, 2.0),
    );
    state.qd = std::array::from_fn(|_| rng.range(-3.0, 3.0));
    state
}

#[test]
fn joint_readout_equals_the_reset_angles_for_random_poses() {
    let model = model();
    let mut engine = RapierEngine::new(&model, SimConfig::default()).unwrap();
    let mut rng = Lcg(7);
    let mut worst_q: f64 = 0.0;
    let mut worst_qd: f64 = 0.0;
    for _ in 0..200 {
        let state = random_state(&mut rng);
        engine.reset(0, &state);
        let got = engine.robot_state(0);
        for j in 0..NUM_JOINTS {
            worst_q = worst_q.max((got.q[j] - state.q[j]).abs());
            // f32 velocities: relative rounding of the larger body speeds involved.
            worst_qd = worst_qd.max((got.qd[j] - state.qd[j]).abs());
        }
        assert!((got.root_lin_vel - state.root_lin_vel).norm() < 1e-5);
        assert!((got.root_ang_vel - state.root_ang_vel).norm() < 1e-5);
    }
    assert!(
        worst_q < 1e-5,
        "worst joint angle readout error {worst_q} rad"
    );
    assert!(
        worst_qd < 1e-4,
        "worst joint velocity readout error {worst_qd} rad/s"
    );
}

/// Body velocities after a reset equal the finite difference of FK along the state's velocities.
#[test]
fn reset_body_velocities_match_differentiated_kinematics() {
    let model = model();
    let kin = Kinematics::new(&model);
    let mut engine = RapierEngine::new(&model, SimConfig::default()).unwrap();
    let mut rng = Lcg(11);
    for _ in 0..20 {
        let state = random_state(&mut rng);
        engine.reset(0, &state);
        let bodies = engine.body_states(0);
        // Central difference of FK with the root moved along its twist and joints along qd.
        let eps = 1e-6;
        let poses_at = |h: f64| {
            let mut s = state.clone();
            s.root_pos += state.root_lin_vel * h;
            s.root_rot = UnitQuaternion::from_scaled_axis(state.root_ang_vel * h) * state.root_rot;
            s.q = std::array::from_fn(|j| state.q[j] + state.qd[j] * h);
            s.body_poses(&kin)
        };
        let (ahead, behind) = (poses_at(eps), poses_at(-eps));
        for b in 0..NUM_BODIES {
            let lin = (ahead[b].translation.vector - behind[b].translation.vector) / (2.0 * eps);
            let ang =
                (ahead[b].rotation * behind[b].rotation.inverse()).scaled_axis() / (2.0 * eps);
            let scale = 1.0 + lin.norm() + ang.norm();
            assert!(
                (bodies[b].lin_vel - lin).norm() < 1e-4 * scale,
                "body {b} linear {} vs {lin}",
                bodies[b].lin_vel
            );
            assert!(
                (bodies[b].ang_vel - ang).norm() < 1e-4 * scale,
                "body {b} angular {} vs {ang}",
                bodies[b].ang_vel
            );
        }
    }
}

/// Stepping a batch on several threads gives the same bits as on one.
#[test]
fn threads_do_not_change_results() {
    let model = model();
    let mut rng = Lcg(3);
    let states: Vec<RobotState> = (0..3).map(|_| random_state(&mut rng)).collect();
    let run = |threads: usize| {
        let cfg = SimConfig {
            num_envs: states.len(),
            ..SimConfig::default()
        };
        let rapier = RapierConfig {
            threads,
            ..RapierConfig::default()
        };
        let mut engine = RapierEngine::with_config(&model, cfg, rapier).unwrap();
        for (env, state) in states.iter().enumerate() {
            engine.reset(env, state);
            engine.set_targets(env, &state.q);
        }
        for _ in 0..5 {
            engine.step();
        }
        (0..states.len())
            .map(|env| engine.robot_state(env).q.map(f64::to_bits))
            .collect::<Vec<_>>()
    };
    assert_eq!(run(1), run(2));
}

/// Every joint driven 0.5 rad past its upper or lower limit, switching every `period` control steps
/// and alternating between neighbours: full effort against the limits.
fn past_limits(k: usize, period: usize) -> [f64; NUM_JOINTS] {
    std::array::from_fn(|j| {
        if (k / period + j).is_multiple_of(2) {
            JOINTS[j].upper + 0.5
        } else {
            JOINTS[j].lower - 0.5
        }
    })
}

/// Robots stepped under PD from `state`, with targets from `target(step, env)`: control steps per
/// second and the worst joint-limit overshoot seen after any control step.
fn run(
    model: &Model,
    num_envs: usize,
    control_steps: usize,
    rapier: RapierConfig,
    state: &RobotState,
    target: impl Fn(usize) -> [f64; NUM_JOINTS],
) -> (f64, f64) {
    let cfg = SimConfig {
        num_envs,
        ..SimConfig::default()
    };
    let mut engine = RapierEngine::with_config(model, cfg, rapier).unwrap();
    for env in 0..num_envs {
        engine.reset(env, state);
    }
    let mut worst: f64 = 0.0;
    let start = Instant::now();
    for k in 0..control_steps {
        let q = target(k);
        for env in 0..num_envs {
            engine.set_targets(env, &q);
        }
        engine.step();
        for env in 0..num_envs {
            let s = engine.robot_state(env);
            for (j, spec) in JOINTS.iter().enumerate() {
                worst = worst.max((spec.lower - s.q[j]).max(s.q[j] - spec.upper));
            }
        }
    }
    (control_steps as f64 / start.elapsed().as_secs_f64(), worst)
}

#[test]
#[ignore = "benchmark: cargo test --release -p gentrack-sim-rapier -- --ignored --nocapture"]
fn benchmark_standing_under_pd() {
    let model = model();
    let standing = standing_state(&model);
    let decimation = SimConfig::default().decimation as f64;
    // Every joint driven 0.5 rad past alternating limits at full effort, high in the air (1 s).
    let mut flailing = standing.clone();
    flailing.root_pos.z += 10.0;
    let past_limits = |k: usize| past_limits(k, 25);
    let with = |joints: JointModel, solver_iterations: usize| RapierConfig {
        joints,
        solver_iterations,
        ..RapierConfig::default()
    };
    let configs = [
        ("tree, 10 sweeps (default)", RapierConfig::default()),
        ("multibody, 2 iterations", with(JointModel::Multibody, 2)),
        ("multibody, 1 iteration", with(JointModel::Multibody, 1)),
        ("multibody, 4 iterations", with(JointModel::Multibody, 4)),
        ("limbs, 2 iterations", with(JointModel::Limbs, 2)),
        ("limbs, 1 iteration", with(JointModel::Limbs, 1)),
        ("impulse, 4 iterations", with(JointModel::Impulse, 4)),
    ];
    for (name, rapier) in configs {
        // 3 s for one robot (it topples after about 1 s: open-loop PD does not balance), 1 s for 8.
        for (envs, steps) in [(1, 150), (8, 50)] {
            let (rate, worst) = run(&model, envs, steps, rapier.clone(), &standing, |_| {
                standing.q
            });
            println!(
                "{name}, {envs} robot(s) standing {:.0} s: {rate:.0} control steps/s ({:.0} robot physics steps/s); worst limit overshoot {worst:.4} rad",
                steps as f64 * SimConfig::default().control_dt(),
                rate * decimation * envs as f64,
            );
        }
        let (rate, worst) = run(&model, 1, 50, rapier.clone(), &flailing, past_limits);
        println!(
            "{name}, 1 robot pushed 0.5 rad past its limits: {rate:.0} control steps/s; worst limit overshoot {worst:.4} rad"
        );
    }
    let threaded = RapierConfig {
        threads: 2,
        ..RapierConfig::default()
    };
    let (rate, _) = run(&model, 8, 50, threaded, &standing, |_| standing.q);
    println!(
        "default, 8 robots on 2 threads: {rate:.0} control steps/s ({:.0} robot physics steps/s)",
        rate * decimation * 8.0
    );
    let start = Instant::now();
    let mut engine = RapierEngine::new(&model, SimConfig::default()).unwrap();
    for _ in 0..100 {
        engine.reset(0, &standing);
    }
    println!("reset: {:.0} us", start.elapsed().as_secs_f64() * 1e4);
}

/// The default (tree) joint model holds every limit within 0.01 rad while each joint is driven
/// 0.5 rad past alternating limits at full effort, in the air, and while it lands.
#[test]
fn tree_holds_the_limits_under_full_effort() {
    let model = model();
    let mut flailing = standing_state(&model);
    flailing.root_pos.z += 0.4;
    let past_limits = |k: usize| past_limits(k, 10);
    let (_, worst) = run(
        &model,
        1,
        100,
        RapierConfig::default(),
        &flailing,
        past_limits,
    );
    assert!(worst < 0.01, "worst limit overshoot {worst} rad");
    // The same run with rows only for joints about to cross shows what the margin is for.
    let mut no_margin = RapierConfig::default();
    no_margin.tree.limit_margin = 0.0;
    let (_, loose) = run(&model, 1, 100, no_margin, &flailing, past_limits);
    assert!(loose >= worst, "{loose} < {worst}");
}
