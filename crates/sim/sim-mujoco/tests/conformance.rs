//! The engine conformance suite of `gentrack_sim::conformance`, run against MuJoCo: one test per
//! conformance body, none of them changed here.
#![cfg(feature = "mujoco")]

use gentrack_sim::conformance;
use gentrack_sim::{Engine, SimConfig};
use gentrack_sim_mujoco::MujocoEngine;

fn make(cfg: SimConfig) -> Box<dyn Engine> {
    Box::new(MujocoEngine::new(cfg).unwrap())
}

#[test]
fn reset_reports_the_state_given() {
    conformance::reset_reports_the_state_given(&make);
}

#[test]
fn falls_under_gravity() {
    conformance::falls_under_gravity(&make);
}

#[test]
fn stands_under_default_pd() {
    conformance::stands_under_default_pd(&make);
}

#[test]
fn torques_are_clipped_to_effort() {
    conformance::torques_are_clipped_to_effort(&make);
}

#[test]
fn robots_are_isolated() {
    conformance::robots_are_isolated(&make);
}

#[test]
fn is_deterministic() {
    conformance::is_deterministic(&make);
}

#[test]
fn friction_is_per_robot() {
    conformance::friction_is_per_robot(&make);
}

#[test]
fn torso_com_offset_loads_the_waist() {
    conformance::torso_com_offset_loads_the_waist(&make);
}
