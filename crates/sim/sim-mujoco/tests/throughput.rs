//! Simulation speed, printed rather than asserted (tests never assert wall-clock limits). Run in
//! release mode:
//! `cargo test --release -p gentrack-sim-mujoco --features mujoco --test throughput -- --ignored --nocapture`
#![cfg(feature = "mujoco")]

use std::time::Instant;

use gentrack_sim::conformance::standing_state;
use gentrack_sim::{Engine, SimConfig};
use gentrack_sim_mujoco::MujocoEngine;

fn measure(num_envs: usize, control_steps: usize) {
    let model = gentrack_robot::Model::load_g1().unwrap();
    let state = standing_state(&model);
    let mut engine = MujocoEngine::new(SimConfig {
        num_envs,
        ..SimConfig::default()
    })
    .unwrap();
    let reset = |engine: &mut MujocoEngine| {
        for env in 0..num_envs {
            engine.reset(env, &state);
        }
    };
    reset(&mut engine);
    let start = Instant::now();
    for k in 0..control_steps {
        // Open-loop PD does not keep the G1 up for long: restart every 0.5 s, while it stands.
        if k % 25 == 0 {
            reset(&mut engine);
        }
        for env in 0..num_envs {
            engine.set_targets(env, &state.q);
        }
        engine.step();
    }
    let secs = start.elapsed().as_secs_f64();
    let control = (control_steps * num_envs) as f64 / secs;
    let physics = control * engine.config().decimation as f64;
    println!(
        "{num_envs} robot(s): {control:.0} robot control steps/s ({:.0} batch steps/s), \
         {physics:.0} robot physics steps/s, {:.1}x real time per robot",
        control_steps as f64 / secs,
        control * engine.config().control_dt() / num_envs as f64,
    );
}

#[test]
#[ignore = "a measurement: run in release mode with --ignored --nocapture"]
fn control_steps_per_second() {
    measure(1, 5000);
    measure(8, 1000);
}
