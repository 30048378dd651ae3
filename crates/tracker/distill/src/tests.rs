use super::*;
use gentrack_motion::Clip;
use gentrack_robot::constants::default_pose;
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::SimConfig;
use gentrack_sim_rapier::RapierEngine;
use gentrack_tracking::task::Randomization;
use gentrack_tracking::{Pool, Reference};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};

fn model() -> Model {
    Model::load_g1().expect("G1 model (run deploy/setup.sh)")
}

/// A robot standing at the default pose for `seconds`, on `robots` rapier robots.
fn env(model: &Model, robots: usize, seed: u64) -> TrackingEnv {
    let kin = Kinematics::new(model);
    let q = default_pose();
    let lowest = model.lowest_collider_z(&kin.body_poses(&Isometry3::identity(), &q));
    let frames = 101;
    let clip = Clip {
        fps: 50.0,
        root_pos: vec![Vector3::new(0.0, 0.0, -lowest); frames],
        root_rot: vec![UnitQuaternion::identity(); frames],
        joints: vec![q; frames],
        scene: Vec::new(),
    };
    let reference = Reference::new("stand", &clip, 50.0, &kin);
    let cfg = SimConfig {
        num_envs: robots,
        ..SimConfig::default()
    };
    let engine = Box::new(RapierEngine::new(model, cfg).unwrap());
    TrackingEnv::new(
        engine,
        model,
        Pool::new(vec![reference]),
        Randomization::NONE,
        seed,
    )
    .unwrap()
}

/// A teacher in holosoma's layout whose normaliser has seen the task's observations.
fn teacher(model: &Model, dir: &Path) -> PathBuf {
    let mut net = ActorLayout::Holosoma.spec_net();
    net.hidden = vec![32];
    let mut policy = ActorCritic::new(net, &gentrack_policy::candle_device(), 7).unwrap();
    let seen = env(model, 4, 3);
    let mut obs = Vec::new();
    seen.observe_actor_in(ActorLayout::Holosoma.into(), &mut obs);
    policy.actor_norm.update(&obs);
    let path = dir.join("teacher.safetensors");
    gentrack_policy::save_policy(
        &policy,
        &ActorLayout::Holosoma.layout(),
        &BTreeMap::new(),
        &path,
    )
    .unwrap();
    path
}

fn settings(budget: usize) -> DistillSettings {
    DistillSettings {
        budget_env_steps: budget,
        seed: 1,
        save_every: 2,
        net: NetConfig {
            hidden: vec![32],
            ..ActorLayout::Lookahead.spec_net()
        },
        steps_per_env: 8,
        learning_rate: 3e-3,
        updates: 25,
        minibatch: 64,
        beta_iterations: 4,
        ..DistillSettings::default()
    }
}

#[test]
fn beta_falls_from_the_teacher_to_the_student() {
    let s = DistillSettings {
        beta_iterations: 4,
        ..DistillSettings::default()
    };
    let betas: Vec<f64> = (0..6).map(|i| s.beta(i)).collect();
    assert_eq!(betas, [1.0, 0.75, 0.5, 0.25, 0.0, 0.0]);
    let none = DistillSettings {
        beta_iterations: 0,
        ..s
    };
    assert_eq!(none.beta(0), 0.0);
}

#[test]
fn the_student_learns_the_teachers_actions_and_the_run_resumes() {
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    let teacher = teacher(&model, dir.path());
    let out = dir.path().join("student.safetensors");
    let robots = 4;
    let per_iteration = robots * 8;
    let provenance = BTreeMap::from([("command".to_owned(), "test".to_owned())]);
    let mut run = Distiller::new_or_resume(
        &out,
        &teacher,
        env(&model, robots, 1),
        settings(8 * per_iteration),
        provenance.clone(),
    )
    .unwrap();
    while !run.done() {
        run.iterate().unwrap();
    }
    let h = &run.history;
    assert_eq!(h.len(), 8);
    assert_eq!(h[0].beta, 1.0);
    assert_eq!(h[7].beta, 0.0);
    // On states it has not trained on yet, the student's error falls as it learns.
    assert!(
        h[7].fresh_loss < 0.5 * h[0].fresh_loss,
        "fresh-state loss {} -> {}",
        h[0].fresh_loss,
        h[7].fresh_loss
    );
    // The checkpoint is a tracker in the student's layout that acts as the student does.
    let (ck, layout) = gentrack_tracking::load_tracker(&out).unwrap();
    assert_eq!(layout, ActorLayout::Lookahead.into());
    assert_eq!(ck.provenance[DISTILLED_KEY], "dagger");
    assert_eq!(ck.provenance["iterations"], "8");
    let (mut obs, mut critic) = (Vec::new(), Vec::new());
    run.env.observe(&mut obs, &mut critic);
    let want = run.student_actions(&obs);
    let got = ck.policy.act_mean(&obs).unwrap();
    for (a, b) in got.iter().zip(&want) {
        assert!((a - b).abs() < 1e-4 * b.abs().max(1.0), "{a} vs {b}");
    }
    let std = ck.policy.std().unwrap();
    assert!(std.iter().all(|s| (s - 0.1).abs() < 1e-6));
    drop(run);
    // Resuming goes on to the larger budget from the counters and the metrics.
    let mut again = Distiller::new_or_resume(
        &out,
        &teacher,
        env(&model, robots, 1),
        settings(10 * per_iteration),
        provenance,
    )
    .unwrap();
    assert_eq!((again.iterations, again.history.len()), (8, 8));
    while !again.done() {
        again.iterate().unwrap();
    }
    assert_eq!(again.history.len(), 10);
    let lines: Vec<DistillIteration> = gentrack_records::read_lines(&again.metrics_path()).unwrap();
    assert_eq!(lines.len(), 10);
    assert_eq!(lines[9].total_env_steps, 10 * per_iteration);
}

#[test]
fn a_checkpoint_that_is_not_a_distillation_is_not_resumed_as_one() {
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    let teacher = teacher(&model, dir.path());
    let err = Distiller::new_or_resume(
        &teacher,
        &teacher,
        env(&model, 2, 1),
        settings(64),
        BTreeMap::new(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("not a distillation run"), "{err}");
}
