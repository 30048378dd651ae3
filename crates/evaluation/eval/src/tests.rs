use super::*;
use gentrack_sim::SimConfig;
use gentrack_sim_rapier::RapierEngine;

fn standing_case(seconds: f64) -> Case {
    // The default pose held still, on the floor: any reasonable controller keeps it a while.
    let q = gentrack_robot::constants::default_pose();
    let frames = (seconds * 30.0) as usize + 1;
    Case {
        split: "constructed".into(),
        id: "stand".into(),
        clip: Clip {
            fps: 30.0,
            root_pos: vec![Vector3::new(0.0, 0.0, 0.78); frames],
            root_rot: vec![nalgebra::UnitQuaternion::identity(); frames],
            joints: vec![q; frames],
            scene: Vec::new(),
        },
    }
}

#[test]
fn the_pd_baseline_is_measured_on_the_floor_from_frame_0_to_the_end() {
    let model = Model::load_g1().unwrap();
    let mut engine = RapierEngine::new(&model, SimConfig::default()).unwrap();
    let case = standing_case(0.2);
    let mut pd = HoldReference::default();
    let report = evaluate(&mut engine, &model, &mut pd, &[case], &mut |_| {}).unwrap();
    let c = &report.cases[0];
    // 0.2 s at 30 FPS: 7 frames compared, the robot placed on the floor with the reference.
    assert_eq!(c.metrics.frames, 7);
    assert!(!c.metrics.fell && c.completion == 1.0);
    assert!(c.metrics.mpjpe_mm() < 20.0, "{}", c.metrics.mpjpe_mm());
    assert_eq!(report.all.cases, 1);
    assert!(
        report
            .markdown()
            .contains("| constructed | 1 | 7 | 100.0 |"),
        "{}",
        report.markdown()
    );
}

#[test]
fn open_loop_pd_falls_within_a_few_seconds_and_the_fall_rule_sees_it() {
    // Open-loop PD cannot balance the G1 (see the conformance suite): held for 6 s it topples.
    let model = Model::load_g1().unwrap();
    let mut engine = RapierEngine::new(&model, SimConfig::default()).unwrap();
    let mut pd = HoldReference::default();
    let report = evaluate(
        &mut engine,
        &model,
        &mut pd,
        &[standing_case(6.0)],
        &mut |_| {},
    )
    .unwrap();
    let c = &report.cases[0];
    assert!(
        c.metrics.fell,
        "max height error {}",
        c.metrics.max_height_error_m
    );
    assert!(c.completion < 1.0);
    assert_eq!(report.all.sr_percent, 0.0);
}
