//! The engine conformance suite of `gentrack_sim::conformance`, run against rapier.

use gentrack_robot::Model;
use gentrack_sim::conformance;
use gentrack_sim::{Engine, SimConfig};
use gentrack_sim_rapier::RapierEngine;

fn model() -> Model {
    Model::load_g1().expect("G1 model (run deploy/setup.sh)")
}

fn run(body: fn(conformance::Factory)) {
    let model = model();
    let make =
        |cfg: SimConfig| -> Box<dyn Engine> { Box::new(RapierEngine::new(&model, cfg).unwrap()) };
    body(&make);
}

#[test]
fn reset_reports_the_state_given() {
    run(conformance::reset_reports_the_state_given);
}

#[test]
fn falls_under_gravity() {
    run(conformance::falls_under_gravity);
}

#[test]
fn stands_under_default_pd() {
    run(conformance::stands_under_default_pd);
}

#[test]
fn torques_are_clipped_to_effort() {
    run(conformance::torques_are_clipped_to_effort);
}

#[test]
fn robots_are_isolated() {
    run(conformance::robots_are_isolated);
}

#[test]
fn is_deterministic() {
    run(conformance::is_deterministic);
}

#[test]
fn friction_is_per_robot() {
    run(conformance::friction_is_per_robot);
}

#[test]
fn torso_com_offset_loads_the_waist() {
    run(conformance::torso_com_offset_loads_the_waist);
}
