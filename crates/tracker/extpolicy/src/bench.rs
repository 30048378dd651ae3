//! Physics throughput under the external policy: G1s in contact, dancing, as the tracker will see them.
//!
//! Each robot of a batch runs the dance policy from frame 0 (the same start, so every robot is in
//! contact and none has fallen). The clock runs around [`Engine::step`] only, so the policy's
//! inference cost is reported apart and the number is the physics cost per control step.

use std::time::Instant;

use gentrack_robot::constants::{ANCHOR_BODY, JOINTS, NUM_JOINTS};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::Engine;

use crate::sim2sim::start_state;
use crate::{ExternalPolicy, PolicyError, observation};

/// One measurement: an engine with `robots` robots stepped `steps` control steps.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PhysicsSample {
    pub engine: String,
    pub robots: usize,
    pub control_steps: usize,
    /// Robot control steps (one robot, one 50 Hz step = `decimation` physics steps) per second of
    /// physics wall time, on one core.
    pub robot_steps_per_s: f64,
    /// Physics steps (200 Hz) per second: `robot_steps_per_s * decimation`.
    pub physics_steps_per_s: f64,
    /// Share of the loop's time spent in the policy (inference and observation).
    pub policy_share: f64,
    /// Worst excursion of any joint beyond its hard limit (rad).
    pub worst_limit_overshoot_rad: f64,
    /// Robots whose pelvis fell more than 0.25 m below the reference during the run.
    pub fallen: usize,
}

/// Runs `robots` robots under the policy for `steps` control steps in `engine`.
pub fn measure(
    engine: &mut dyn Engine,
    policy: &ExternalPolicy,
    model: &Model,
    steps: usize,
) -> Result<PhysicsSample, PolicyError> {
    let kin = Kinematics::new(model);
    let robots = engine.num_envs();
    let (start, floor_shift) = start_state(&kin, model, &policy.reference);
    for env in 0..robots {
        engine.reset(env, &start);
    }
    let r = &policy.reference;
    let mut last = vec![[0.0f32; NUM_JOINTS]; robots];
    let (mut physics_s, mut policy_s) = (0.0, 0.0);
    let mut overshoot: f64 = 0.0;
    let mut fallen = vec![false; robots];
    for t in 0..steps.min(r.frames()) {
        let clock = Instant::now();
        let ref_z = crate::sim2sim::reference_root(&kin, r, t).translation.z + floor_shift;
        for env in 0..robots {
            let state = engine.robot_state(env);
            for (j, spec) in JOINTS.iter().enumerate() {
                overshoot = overshoot.max((spec.lower - state.q[j]).max(state.q[j] - spec.upper));
            }
            fallen[env] |=
                ref_z - state.root_pos.z > gentrack_metrics::protocol::FALL_HEIGHT_ERROR_M;
            let bodies = engine.body_states(env);
            let torso = bodies[ANCHOR_BODY].pose.rotation;
            let action = policy.act(&observation(&state, &torso, &last[env], r, t), t)?;
            engine.set_targets(env, &policy.targets(&action));
            last[env] = action;
        }
        let stepped = Instant::now();
        engine.step();
        physics_s += stepped.elapsed().as_secs_f64();
        policy_s += (stepped - clock).as_secs_f64();
    }
    let robot_steps = (steps * robots) as f64;
    let rate = robot_steps / physics_s.max(1e-12);
    Ok(PhysicsSample {
        engine: engine.name().to_owned(),
        robots,
        control_steps: steps,
        robot_steps_per_s: rate,
        physics_steps_per_s: rate * engine.config().decimation as f64,
        policy_share: policy_s / (policy_s + physics_s).max(1e-12),
        worst_limit_overshoot_rad: overshoot.max(0.0),
        fallen: fallen.iter().filter(|&&f| f).count(),
    })
}

/// What `cores` threads measured side by side, each stepping its own engine.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ParallelSample {
    pub cores: usize,
    /// One sample per thread, measured while all threads ran.
    pub per_core: Vec<PhysicsSample>,
    /// Sum of the threads' robot control steps per second of physics time.
    pub robot_steps_per_s: f64,
    /// Mean over threads: the per-core rate when `cores` cores are busy.
    pub robot_steps_per_s_per_core: f64,
}

/// Runs [`measure`] on `cores` threads at once, each on an engine from `build`.
pub fn measure_parallel(
    build: &(dyn Fn() -> Result<Box<dyn Engine>, String> + Sync),
    policy: &ExternalPolicy,
    model: &Model,
    steps: usize,
    cores: usize,
) -> Result<ParallelSample, String> {
    let cores = cores.max(1);
    let results: Vec<Result<PhysicsSample, String>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..cores)
            .map(|_| {
                scope.spawn(|| {
                    let mut engine = build()?;
                    measure(engine.as_mut(), policy, model, steps).map_err(|e| e.to_string())
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err("a bench thread panicked".into()))
            })
            .collect()
    });
    let per_core = results.into_iter().collect::<Result<Vec<_>, _>>()?;
    let total: f64 = per_core.iter().map(|s| s.robot_steps_per_s).sum();
    Ok(ParallelSample {
        cores,
        robot_steps_per_s: total,
        robot_steps_per_s_per_core: total / cores as f64,
        per_core,
    })
}
