use super::*;
use gentrack_policy::{ActorCritic, NetConfig};
use gentrack_ppo::{Ppo, PpoConfig};
use gentrack_sim::SimConfig;
use gentrack_sim_rapier::RapierEngine;

fn model() -> Model {
    Model::load_g1().expect("G1 model (run deploy/setup.sh)")
}

/// The default pose held on the floor for `seconds`.
fn standing(model: &Model, seconds: f64) -> Reference {
    let kin = Kinematics::new(model);
    let q = default_pose();
    let lowest = model.lowest_collider_z(&kin.body_poses(&Isometry3::identity(), &q));
    let frames = (seconds * 50.0) as usize + 1;
    let clip = Clip {
        fps: 50.0,
        root_pos: vec![Vector3::new(0.0, 0.0, -lowest); frames],
        root_rot: vec![UnitQuaternion::identity(); frames],
        joints: vec![q; frames],
        scene: Vec::new(),
    };
    Reference::new("stand", &clip, 50.0, &kin)
}

fn env(model: &Model, robots: usize, seconds: f64, seed: u64) -> TrackingEnv {
    randomized_env(model, robots, seconds, Randomization::NONE, seed)
}

fn randomized_env(
    model: &Model,
    robots: usize,
    seconds: f64,
    randomization: Randomization,
    seed: u64,
) -> TrackingEnv {
    let cfg = SimConfig {
        num_envs: robots,
        ..SimConfig::default()
    };
    let engine = Box::new(RapierEngine::new(model, cfg).unwrap());
    TrackingEnv::new(
        engine,
        model,
        Pool::new(vec![standing(model, seconds)]),
        randomization,
        seed,
    )
    .unwrap()
}

#[test]
fn every_robot_gets_its_own_physics_within_the_ranges() {
    let model = model();
    let r = crate::task::RANDOMIZATION;
    let e = randomized_env(&model, 8, 2.0, r.clone(), 3);
    let frictions: Vec<f64> = (0..8)
        .map(|k| e.engine().robot_physics(k).friction)
        .collect();
    assert!(
        frictions
            .iter()
            .all(|f| (r.friction.0..=r.friction.1).contains(f))
    );
    let spread = frictions.iter().cloned().fold(f64::NAN, f64::max)
        - frictions.iter().cloned().fold(f64::NAN, f64::min);
    assert!(spread > 0.3, "frictions {frictions:?}");
    for k in 0..8 {
        let com = e.engine().robot_physics(k).torso_com_offset;
        assert!((0..3).all(|i| com[i].abs() <= r.torso_com_m[i]), "{com}");
        assert!(com.norm() > 0.0);
        let offset = e.joint_offset(k);
        assert!(offset.iter().all(|o| o.abs() <= r.joint_offset_rad));
        assert!(offset.iter().any(|o| *o != 0.0));
    }
    // The encoders read the calibration error: the observed joint positions are off by it.
    let (mut a, mut c) = (Vec::new(), Vec::new());
    let mut e = e;
    e.observe(&mut a, &mut c);
    let q = e.engine().robot_state(0).q;
    let base = task::COMMAND_STEPS.len() * (2 * NUM_JOINTS + 9) + 6;
    for j in 0..NUM_JOINTS {
        let seen = a[base + j] as f64;
        let want = q[j] - e.joint_offset(0)[j] - JOINTS[j].default;
        assert!((seen - want).abs() < 1e-5, "joint {j}: {seen} vs {want}");
    }
}

#[test]
fn pushes_change_the_root_velocity_on_their_timer() {
    let model = model();
    let every_step = |push: [f64; 6]| Randomization {
        push_interval_s: (0.02, 0.02),
        push_velocity: push,
        ..Randomization::NONE
    };
    let mut calm = randomized_env(&model, 2, 2.0, every_step([0.0; 6]), 4);
    let mut pushed = randomized_env(
        &model,
        2,
        2.0,
        every_step([0.5, 0.5, 0.0, 0.0, 0.0, 0.0]),
        4,
    );
    let zero = vec![0.0f32; 2 * NUM_JOINTS];
    calm.step(&zero);
    pushed.step(&zero);
    for k in 0..2 {
        let dv = (pushed.engine().robot_state(k).root_lin_vel
            - calm.engine().robot_state(k).root_lin_vel)
            .xy()
            .norm();
        assert!(
            dv > 1e-3 && dv < 0.75,
            "robot {k}: push changed the velocity by {dv}"
        );
    }
}

#[test]
fn observations_have_the_layouts_sizes_and_a_robot_on_its_reference_scores_high() {
    let model = model();
    let mut e = env(&model, 2, 2.0, 1);
    let (mut a, mut c) = (Vec::new(), Vec::new());
    e.observe(&mut a, &mut c);
    assert_eq!((a.len(), c.len()), (2 * ACTOR_OBS, 2 * CRITIC_OBS));
    assert!(ActorLayout::Lookahead.layout()["actor_observation"].ends_with(&ACTOR_OBS.to_string()));
    // Put robot 0 exactly on its reference frame and judge it with a zero action.
    let r = &e.pool.references[0];
    let state = RobotState::from_clip(&r.clip, 10);
    e.engine.reset(0, &state);
    e.slots[0].frame = 10;
    e.slots[0].last_action = [0.0; NUM_JOINTS];
    let mut terms = BTreeMap::new();
    let (reward, fell) = e.judge(0, &[0.0; NUM_JOINTS], &mut terms);
    assert!(!fell);
    // The six tracking kernels are at their maxima (weights 0.5 + 0.5 + 4 x 1, times 0.02 s).
    assert!((reward - 5.0 * 0.02).abs() < 1e-3, "{reward} {terms:?}");
    // 30 cm lower is a fall.
    let mut low = state.clone();
    low.root_pos.z -= 0.3;
    e.engine.reset(0, &low);
    let (_, fell) = e.judge(0, &[0.0; NUM_JOINTS], &mut terms);
    assert!(fell);
}

#[test]
fn starts_favour_the_bins_that_fail() {
    let model = model();
    let mut pool = Pool::new(vec![standing(&model, 4.0)]);
    assert_eq!(pool.bins(), 4);
    // Robots falling at 2.5 s of the reference, one a step.
    for _ in 0..50 {
        pool.fell_at(0, 125);
        pool.fold_step();
    }
    let mut noise = Noise::new(9);
    let mut count = [0usize; 4];
    for _ in 0..4000 {
        let (r, frame) = pool.sample(&mut noise);
        count[pool.bin_of(r, frame)] += 1;
    }
    // 90 % on the failing bin, 10 % spread uniformly.
    assert!(
        count[2] > 3500 && count.iter().all(|c| *c > 50),
        "{count:?}"
    );
}

#[test]
fn a_fall_is_blamed_on_the_bin_it_happened_in_and_a_bin_nobody_falls_in_decays() {
    let model = model();
    let mut e = env(&model, 1, 4.0, 2);
    // An episode that started in the first second fails in the second: half a metre off its
    // reference at frame 70 (in the air, so one step cannot undo it).
    let mut off = RobotState::from_clip(&e.pool.references[0].clip, 70);
    off.root_pos.z += 0.5;
    e.engine.reset(0, &off);
    e.slots[0] = Slot {
        generated: false,
        reference: 0,
        frame: 70,
        steps: 0,
        last_action: [0.0; NUM_JOINTS],
    };
    let out = e.step(&[0.0; NUM_JOINTS]);
    assert!(out.terminated[0]);
    let blamed = e.pool.failure.clone();
    assert!(blamed[1] > 0.0, "{blamed:?}");
    assert!(
        blamed.iter().enumerate().all(|(b, f)| b == 1 || *f == 0.0),
        "only the bin it fell in: {blamed:?}"
    );
    // Without falls the EMA decays step by step (1,000 steps: to about 1/e).
    let mut pool = e.pool.clone();
    for _ in 0..1000 {
        pool.fold_step();
    }
    let ratio = pool.failure[1] / blamed[1];
    assert!((ratio - (-1.0f64).exp()).abs() < 0.01, "{ratio}");
}

#[test]
fn starts_follow_the_references_weights() {
    let model = model();
    // Two references of the same length, one weighted three times the other.
    let pool = Pool::weighted(
        vec![standing(&model, 2.0), standing(&model, 2.0)],
        vec![1.0, 3.0],
    );
    let mut noise = Noise::new(4);
    let mut count = [0usize; 2];
    for _ in 0..4000 {
        count[pool.sample(&mut noise).0] += 1;
    }
    let share = count[1] as f64 / 4000.0;
    assert!((share - 0.75).abs() < 0.03, "{count:?}");
}

/// The learning check of the tracker issue: on one easy reference (standing), the return rises and
/// the episodes lengthen. It starts from a standard deviation of 0.3, not the recipe's 1.0: at 1.0
/// the action-rate penalty (-0.1 x 29 x 2 sigma^2 per second) outweighs every tracking term at
/// first, and a run this short learns to end its episodes sooner (return -3.0 -> -1.1, length
/// 40 -> 17 steps, measured) before the deviation has shrunk. 64 robots, not fewer: with 16 the
/// minibatch gradients are too noisy for 80 iterations to show a trend (lengths wander 42-62).
/// Measured (first vs last quarter of 60 iterations, deterministic from the seeds, with candle's
/// AdamW before gentrack-ppo's Adam replaced it): return 2.4 -> 3.0, length 47 -> 54 steps.
#[test]
fn ppo_learns_to_stand_longer() {
    let model = model();
    let mut env = env(&model, 64, 10.0, 3);
    let policy = ActorCritic::new(
        NetConfig {
            actor_obs: ACTOR_OBS,
            critic_obs: CRITIC_OBS,
            actions: NUM_JOINTS,
            hidden: vec![128, 64],
            init_std: 0.3,
        },
        &gentrack_policy::candle_device(),
        3,
    )
    .unwrap();
    let mut ppo = Ppo::new(policy, PpoConfig::default(), 3).unwrap();
    let mut returns = Vec::new();
    let mut lengths = Vec::new();
    for _ in 0..60 {
        let s = ppo.iterate(&mut env).unwrap();
        if let (Some(r), Some(l)) = (s.mean_episode_return, s.mean_episode_length) {
            returns.push(r);
            lengths.push(l);
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let k = (returns.len() / 4).max(1);
    let (r0, r1) = (mean(&returns[..k]), mean(&returns[returns.len() - k..]));
    let (l0, l1) = (mean(&lengths[..k]), mean(&lengths[lengths.len() - k..]));
    assert!(
        r1 > r0 && l1 > l0,
        "return {r0:.3} -> {r1:.3}, length {l0:.1} -> {l1:.1}"
    );
}

#[test]
fn a_run_resumes_from_its_checkpoint_and_keeps_one_metrics_line_per_iteration() {
    use crate::train::{TrainSettings, Trainer};
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t.safetensors");
    let settings = |budget| TrainSettings {
        budget_env_steps: budget,
        seed: 5,
        save_every: 1,
        net: NetConfig {
            hidden: vec![32],
            ..train::spec_net()
        },
        ppo: PpoConfig {
            steps_per_env: 4,
            epochs: 1,
            minibatches: 1,
            ..PpoConfig::default()
        },
        layout: ActorLayout::Lookahead.into(),
        actor_output_gain: train::ACTOR_OUTPUT_GAIN,
        fit_rates_to_std: true,
        fit_init_rates_to_std: false,
        backend: None,
        init: None,
        critic_warmup: None,
    };
    let provenance = BTreeMap::from([("command".to_owned(), "test".to_owned())]);
    let mut first = Trainer::new_or_resume(
        &out,
        env(&model, 2, 2.0, 1),
        settings(16),
        provenance.clone(),
    )
    .unwrap();
    while !first.done() {
        first.iterate().unwrap();
    }
    assert_eq!((first.iterations, first.env_steps), (2, 16));
    for record in &first.history {
        let cpu = record
            .cpu_s
            .expect("each iteration records its CPU seconds");
        assert!(cpu >= 0.0, "{record:?}");
    }
    let lr = first.ppo.learning_rate;
    drop(first);
    let optim = dir.path().join("t.safetensors.optim.safetensors");
    assert!(
        optim.exists(),
        "the optimiser state is saved beside the checkpoint"
    );
    let mut second = Trainer::new_or_resume(
        &out,
        env(&model, 2, 2.0, 1),
        settings(32),
        provenance.clone(),
    )
    .unwrap();
    assert_eq!((second.iterations, second.env_steps), (2, 16));
    assert_eq!(
        second.ppo.learning_rate, lr,
        "the adapted learning rate carries over"
    );
    while !second.done() {
        second.iterate().unwrap();
    }
    assert_eq!(second.iterations, 4);
    // Optimiser state from another iteration is not used; the logged learning rate is.
    let lr = second.ppo.learning_rate;
    drop(second);
    std::fs::copy(&optim, dir.path().join("stale")).unwrap();
    let mut third = Trainer::new_or_resume(
        &out,
        env(&model, 2, 2.0, 1),
        settings(40),
        provenance.clone(),
    )
    .unwrap();
    assert_eq!(third.ppo.learning_rate, lr);
    third.iterate().unwrap();
    std::fs::copy(dir.path().join("stale"), &optim).unwrap();
    let resumed =
        Trainer::new_or_resume(&out, env(&model, 2, 2.0, 1), settings(48), provenance).unwrap();
    assert_eq!(resumed.iterations, 5);
    assert_eq!(
        resumed.ppo.learning_rate,
        third.history.last().unwrap().ppo.learning_rate
    );
    let records: Vec<gentrack_records::TrackerIteration> =
        gentrack_records::read_lines(&resumed.metrics_path()).unwrap();
    let iterations: Vec<usize> = records.iter().map(|r| r.iteration).collect();
    assert_eq!(iterations, vec![1, 2, 3, 4, 5]);
    let (ck, layout) = crate::load_tracker(&out).unwrap();
    assert_eq!(layout, ActorLayout::Lookahead.into());
    assert_eq!(ck.provenance["iterations"], "5");
    assert_eq!(ck.provenance["command"], "test");
}

#[test]
fn a_generated_pool_takes_the_upper_half_of_the_robots() {
    let model = model();
    let mut e = env(&model, 5, 0.5, 2);
    // A second reference (a different id, a shorter clip) stands for the generated pool.
    let short = standing(&model, 0.3);
    let generated = Pool::new(vec![Reference {
        id: "generated-0".into(),
        ..short
    }]);
    e.set_generated(Some(generated));
    // 5 robots: 3 on the base pool, 2 on the generated one, at once and after many resets.
    let sources = |e: &TrackingEnv| -> Vec<(bool, String)> {
        e.slots
            .iter()
            .map(|s| (s.generated, e.reference_of(s).id.clone()))
            .collect()
    };
    let want: Vec<(bool, String)> = (0..5)
        .map(|k| {
            let g = k >= 3;
            (g, if g { "generated-0" } else { "stand" }.to_owned())
        })
        .collect();
    assert_eq!(sources(&e), want);
    assert_eq!((0..5).filter(|&k| e.tracks_generated(k)).count(), 2);
    let zero = vec![0.0f32; 5 * NUM_JOINTS];
    let mut ends = 0;
    for _ in 0..60 {
        let out = e.step(&zero);
        ends += out
            .truncated
            .iter()
            .chain(&out.terminated)
            .filter(|x| **x)
            .count();
    }
    assert!(ends >= 5, "episodes must have restarted ({ends})");
    assert_eq!(sources(&e), want);
    // Back to the base pool only: every robot starts on it again.
    e.set_generated(None);
    assert!(sources(&e).iter().all(|(g, id)| !g && id == "stand"));
    assert!(e.generated().is_none());
}

#[test]
fn the_holosoma_layout_observes_the_current_frame_and_the_same_critic() {
    let model = model();
    let mut e = env(&model, 2, 2.0, 4);
    let (mut a, mut c) = (Vec::new(), Vec::new());
    e.observe(&mut a, &mut c);
    e.set_layout(ActorLayout::Holosoma.into());
    assert_eq!(e.actor_obs_dim(), layout::HOLOSOMA_OBS);
    let (mut ha, mut hc) = (Vec::new(), Vec::new());
    e.observe(&mut ha, &mut hc);
    assert_eq!(ha.len(), 2 * layout::HOLOSOMA_OBS);
    assert_eq!(hc, c, "the critic observes the same in both layouts");
    // Robot 0: joints minus default and velocities as in the own layout's proprioception; the
    // command is the reference's current frame; standing on the reference, the torso's relative
    // orientation is close to identity.
    let own_q = ACTOR_OBS - 3 * NUM_JOINTS;
    assert_eq!(&ha[32..61], &a[own_q..own_q + NUM_JOINTS]);
    assert_eq!(&ha[61..90], &a[own_q + NUM_JOINTS..own_q + 2 * NUM_JOINTS]);
    let r = &e.pool.references[0];
    for j in 0..NUM_JOINTS {
        assert_eq!(ha[90 + j], r.clip.joints[0][j] as f32);
    }
    let ori = &ha[148..154];
    for (got, want) in ori.iter().zip([1.0, 0.0, 0.0, 1.0, 0.0, 0.0]) {
        assert!((got - want).abs() < 0.25, "{ori:?}");
    }
    assert_eq!(
        ActorLayout::Holosoma
            .terms()
            .iter()
            .map(|(_, n)| n)
            .sum::<usize>(),
        layout::HOLOSOMA_OBS
    );
    assert_eq!(
        ActorLayout::Lookahead
            .terms()
            .iter()
            .map(|(_, n)| n)
            .sum::<usize>(),
        ACTOR_OBS
    );
}

#[test]
fn a_critic_warm_up_leaves_the_actor_bit_identical_and_fits_the_critic() {
    use crate::train::{CriticWarmup, TrainSettings, Trainer, WARMUP_KEY};
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    // A "released" actor in the holosoma layout under a fresh critic.
    let init = dir.path().join("init.safetensors");
    let mut net = ActorLayout::Holosoma.spec_net();
    net.hidden = vec![32, 16];
    net.init_std = 0.1;
    let mut policy = ActorCritic::new(net, &gentrack_policy::candle_device(), 11).unwrap();
    // Observations of the task, so that the actor's actions are of a trained policy's size.
    let mut seen = env(&model, 4, 2.0, 3);
    seen.set_layout(ActorLayout::Holosoma.into());
    let (mut a, mut c) = (Vec::new(), Vec::new());
    seen.observe(&mut a, &mut c);
    policy.actor_norm.update(&a);
    gentrack_policy::save_policy(
        &policy,
        &ActorLayout::Holosoma.layout(),
        &Default::default(),
        &init,
    )
    .unwrap();
    let bits = |p: &ActorCritic| {
        let layers: Vec<u32> = p
            .actor_layers()
            .unwrap()
            .iter()
            .flat_map(|l| l.weight.iter().chain(&l.bias).map(|v| v.to_bits()))
            .collect();
        let log_std: Vec<u32> = p
            .log_std()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|v| v.to_bits())
            .collect();
        (layers, log_std, p.actor_norm.clone())
    };
    let before = bits(&policy);
    let critic_before = policy.critic_norm.clone();
    let warmup = CriticWarmup {
        min_iterations: 3,
        max_iterations: 3,
        ..CriticWarmup::default()
    };
    let settings = TrainSettings {
        budget_env_steps: 10_000,
        seed: 2,
        save_every: 1,
        net: train::spec_net(),
        ppo: PpoConfig {
            steps_per_env: 8,
            epochs: 2,
            minibatches: 2,
            learning_rate: 1e-4,
            ..PpoConfig::default()
        },
        layout: ActorLayout::Lookahead.into(),
        actor_output_gain: train::ACTOR_OUTPUT_GAIN,
        fit_rates_to_std: true,
        fit_init_rates_to_std: false,
        backend: None,
        init: Some(init.clone()),
        critic_warmup: Some(warmup),
    };
    let out = dir.path().join("t0.safetensors");
    let mut trainer = Trainer::new_or_resume(
        &out,
        env(&model, 4, 2.0, 1),
        settings.clone(),
        Default::default(),
    )
    .unwrap();
    assert_eq!(trainer.env.layout(), ActorLayout::Holosoma.into());
    assert!(trainer.warming_up());
    let mut value_losses = Vec::new();
    while trainer.warming_up() {
        let r = trainer.iterate().unwrap();
        assert_eq!(r.critic_warmup, Some(true));
        value_losses.push(r.ppo.value_loss);
    }
    assert_eq!(trainer.warmup_iterations, Some(3));
    let after = bits(&trainer.ppo.policy);
    assert!(before == after, "the warm-up moved the actor");
    assert_ne!(
        trainer.ppo.policy.critic_norm, critic_before,
        "the critic's normaliser follows the observations"
    );
    assert!(
        value_losses[2] < value_losses[0],
        "the critic learns: value losses {value_losses:?}"
    );
    // The actor trains from the run's own learning rate once the critic is warm.
    assert_eq!(trainer.ppo.learning_rate, 1e-4);
    trainer.iterate().unwrap();
    assert!(bits(&trainer.ppo.policy) != before, "then the actor trains");
    trainer.save().unwrap();
    drop(trainer);
    let (ck, layout) = crate::load_tracker(&out).unwrap();
    assert_eq!(layout, ActorLayout::Holosoma.into());
    assert_eq!(ck.provenance[WARMUP_KEY], "3");
    assert_eq!(ck.provenance["init"], init.display().to_string());
    // A resumed run does not warm up again.
    let resumed = Trainer::new_or_resume(
        &out,
        env(&model, 4, 2.0, 1),
        settings.clone(),
        Default::default(),
    )
    .unwrap();
    assert!(!resumed.warming_up());
    assert_eq!(resumed.env.layout(), ActorLayout::Holosoma.into());
    assert_eq!(
        resumed.ppo.config.learning_rate, 1e-4,
        "an init run keeps its rates"
    );
    // Asked to, a run from `init` refits them to the checkpoint's std (0.1 here).
    let refit = Trainer::new_or_resume(
        &dir.path().join("refit.safetensors"),
        env(&model, 4, 2.0, 1),
        TrainSettings {
            fit_init_rates_to_std: true,
            ..settings
        },
        Default::default(),
    )
    .unwrap();
    let c = &refit.ppo.config;
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b;
    assert!(
        close(c.learning_rate, 1e-5) && close(c.learning_rate_bounds.0, 1e-6),
        "{c:?}"
    );
}

#[test]
fn a_warm_up_ends_when_the_value_loss_settles() {
    let rule = crate::train::CriticWarmup {
        min_iterations: 4,
        max_iterations: 50,
        window: 2,
        tolerance: 0.05,
        learning_rate: 1e-3,
    };
    assert!(!rule.settled(&[10.0, 5.0, 2.0]));
    assert!(!rule.settled(&[10.0, 5.0, 2.0, 1.0]), "still falling");
    assert!(rule.settled(&[10.0, 5.0, 1.0, 1.0, 1.02, 0.99]));
    assert!(rule.settled(&vec![9.0; 50]), "the cap ends it");
}

#[test]
fn an_episode_that_neither_falls_nor_ends_its_reference_times_out_at_ten_seconds() {
    let model = model();
    let robots = 4;
    let mut e = env(&model, robots, 40.0, 2);
    let limit = (task::EPISODE_S * 50.0).round() as usize;
    // Every robot is put back on its (standing) reference before each step, so none falls.
    let zeros = vec![0.0f32; robots * NUM_JOINTS];
    let mut length = vec![0usize; robots];
    let mut timed_out = 0;
    for _ in 0..limit + 10 {
        for k in 0..robots {
            let slot = &e.slots[k];
            let on = RobotState::from_clip(&e.pool.references[0].clip, slot.frame);
            e.engine.reset(k, &on);
        }
        let s = e.step(&zeros);
        for (k, n) in length.iter_mut().enumerate() {
            *n += 1;
            assert!(*n <= limit, "robot {k} ran {n} steps");
            if s.terminated[k] || s.truncated[k] {
                timed_out += usize::from(s.truncated[k] && *n == limit);
                *n = 0;
            }
        }
    }
    assert!(timed_out > 0, "no episode reached the time-out");
}

#[test]
fn a_start_draws_the_root_velocity_around_the_references() {
    let model = model();
    let robots = 16;
    let e = env(&model, robots, 2.0, 6);
    // The standing reference is at rest: each start's root velocity is the noise alone.
    let r = task::VELOCITY_RANGE;
    let mut fastest: f64 = 0.0;
    for k in 0..robots {
        let s = e.engine().robot_state(k);
        let (v, w) = (s.root_lin_vel, s.root_ang_vel);
        for (i, x) in [v.x, v.y, v.z, w.x, w.y, w.z].into_iter().enumerate() {
            assert!(x.abs() <= r[i] + 1e-6, "robot {k}: component {i} is {x}");
        }
        fastest = fastest.max(v.norm());
    }
    assert!(fastest > 0.2, "no start moved faster than {fastest} m/s");
}

#[test]
fn the_critic_and_the_lin_vel_layout_see_the_pelvis_velocity() {
    let model = model();
    let robots = 2;
    let mut e = env(&model, robots, 2.0, 4);
    let (mut a, mut c) = (Vec::new(), Vec::new());
    e.observe(&mut a, &mut c);
    e.set_layout(ActorLayout::LookaheadLinVel.into());
    assert_eq!(e.actor_obs_dim(), layout::LOOKAHEAD_LIN_VEL_OBS);
    let (mut la, mut lc) = (Vec::new(), Vec::new());
    e.observe(&mut la, &mut lc);
    assert_eq!(lc, c, "the critic observes the same in every layout");
    let w = layout::LOOKAHEAD_LIN_VEL_OBS;
    for k in 0..robots {
        let s = e.engine().robot_state(k);
        let v = s.root_rot.inverse() * s.root_lin_vel;
        assert!(
            v.norm() > 1e-3,
            "the start's velocity noise moves robot {k}"
        );
        let critic_tail = &c[(k + 1) * CRITIC_OBS - 3..(k + 1) * CRITIC_OBS];
        for (got, want) in critic_tail.iter().zip([v.x, v.y, v.z]) {
            assert!((*got as f64 - want).abs() < 1e-5, "{critic_tail:?} vs {v}");
        }
        assert_eq!(
            &la[k * w..k * w + ACTOR_OBS],
            &a[k * ACTOR_OBS..(k + 1) * ACTOR_OBS]
        );
        assert_eq!(&la[k * w + ACTOR_OBS..(k + 1) * w], critic_tail);
    }
    let size = |l: ActorLayout| l.terms().iter().map(|(_, n)| n).sum::<usize>();
    assert_eq!(size(ActorLayout::LookaheadLinVel), w);
    assert_eq!(
        "lookahead-lin-vel".parse(),
        Ok(ActorLayout::LookaheadLinVel)
    );
}

#[test]
fn a_checkpoint_with_the_legacy_critic_loads_widened_with_the_same_values() {
    let device = gentrack_policy::candle_device();
    let net = NetConfig {
        critic_obs: CRITIC_OBS - 3,
        hidden: vec![16],
        ..ActorLayout::Holosoma.spec_net()
    };
    let mut policy = ActorCritic::new(net, &device, 9).unwrap();
    let mut noise = Noise::new(1);
    let rows: Vec<f32> = (0..8 * (CRITIC_OBS - 3))
        .map(|_| noise.normal() as f32)
        .collect();
    policy.critic_norm.update(&rows);
    let value = |p: &ActorCritic, raw: &[f32], width: usize| -> Vec<f32> {
        let x = p.critic_norm.normalize(raw);
        let x = candle_core::Tensor::from_vec(x, (raw.len() / width, width), &device).unwrap();
        p.value(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    };
    let before = value(&policy, &rows, CRITIC_OBS - 3);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("legacy.safetensors");
    gentrack_policy::Checkpoint {
        policy,
        layout: ActorLayout::Holosoma.legacy_layout(),
        provenance: BTreeMap::new(),
    }
    .save(&path)
    .unwrap();
    let (ck, layout) = load_tracker(&path).unwrap();
    assert_eq!(layout, ActorLayout::Holosoma.into());
    assert_eq!(ck.layout, ActorLayout::Holosoma.layout());
    assert_eq!(ck.policy.config.critic_obs, CRITIC_OBS);
    // Whatever the pelvis's velocity, the widened critic values a state as the old one did.
    let wide: Vec<f32> = rows
        .chunks(CRITIC_OBS - 3)
        .flat_map(|r| r.iter().copied().chain([0.7, -1.3, 2.0]))
        .collect();
    let after = value(&ck.policy, &wide, CRITIC_OBS);
    for (a, b) in before.iter().zip(&after) {
        assert!((a - b).abs() < 1e-5, "{before:?} vs {after:?}");
    }
}

#[test]
fn a_fresh_run_starts_at_the_default_pose_with_rates_fitted_to_its_std() {
    use crate::train::{TrainSettings, Trainer};
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    let settings = |gain: f32| TrainSettings {
        budget_env_steps: 64,
        seed: 5,
        save_every: 1,
        net: NetConfig {
            init_std: 0.3,
            ..train::spec_net()
        },
        layout: ActorLayout::Lookahead.into(),
        actor_output_gain: gain,
        ppo: PpoConfig::default(),
        fit_rates_to_std: true,
        fit_init_rates_to_std: false,
        backend: None,
        init: None,
        critic_warmup: None,
    };
    let widest_mean = |gain: f32| {
        let out = dir.path().join(format!("g{gain}.safetensors"));
        let mut t = Trainer::new_or_resume(
            &out,
            env(&model, 2, 2.0, 1),
            settings(gain),
            BTreeMap::new(),
        )
        .unwrap();
        assert!((t.ppo.config.learning_rate - 3e-4).abs() < 1e-12);
        let (mut a, mut c) = (Vec::new(), Vec::new());
        t.env.observe(&mut a, &mut c);
        t.ppo.policy.actor_norm.update(&a);
        let means = t.ppo.policy.act_mean(&a).unwrap();
        means.iter().fold(0.0f32, |m, x| m.max(x.abs()))
    };
    let (small, default) = (widest_mean(train::ACTOR_OUTPUT_GAIN), widest_mean(1.0));
    assert!(small < 0.02 && default > 0.1, "{small} vs {default}");
}

/// The default pose with the shoulders swinging (pitch `0.3 sin(t / 0.4 s)`), on the floor.
fn swinging_arms(model: &Model, seconds: f64) -> Reference {
    let kin = Kinematics::new(model);
    let shoulders: Vec<usize> = (0..NUM_JOINTS)
        .filter(|j| JOINTS[*j].name.contains("shoulder_pitch"))
        .collect();
    assert_eq!(shoulders.len(), 2);
    let frames = (seconds * 50.0) as usize + 1;
    let joints: Vec<[f64; NUM_JOINTS]> = (0..frames)
        .map(|t| {
            let mut q = default_pose();
            for j in &shoulders {
                q[*j] += 0.3 * (t as f64 / 20.0).sin();
            }
            q
        })
        .collect();
    let lowest = model.lowest_collider_z(&kin.body_poses(&Isometry3::identity(), &joints[0]));
    let clip = Clip {
        fps: 50.0,
        root_pos: vec![Vector3::new(0.0, 0.0, -lowest); frames],
        root_rot: vec![UnitQuaternion::identity(); frames],
        joints,
        scene: Vec::new(),
    };
    Reference::new("swing", &clip, 50.0, &kin)
}

#[test]
fn residual_actions_add_to_the_references_next_joints_and_convert_to_the_default_offset() {
    let model = model();
    let reference = swinging_arms(&model, 2.0);
    assert_eq!(reference.next_joints(3), &reference.clip.joints[4]);
    let last = reference.frames() - 1;
    assert_eq!(reference.next_joints(last), &reference.clip.joints[last]);
    let next = reference.next_joints(10);
    assert_eq!(
        &ActionMode::ReferenceResidual.targets(next, &[0.0; NUM_JOINTS]),
        next
    );
    assert_eq!(
        ActionMode::DefaultOffset.targets(next, &[0.0; NUM_JOINTS]),
        default_pose()
    );
    let env_in = |action: ActionMode| {
        let cfg = SimConfig {
            num_envs: 2,
            ..SimConfig::default()
        };
        let engine = Box::new(RapierEngine::new(&model, cfg).unwrap());
        let pool = Pool::new(vec![reference.clone()]);
        let mut e = TrackingEnv::new(engine, &model, pool, Randomization::NONE, 6).unwrap();
        e.set_layout(TrackerLayout {
            actor: ActorLayout::Lookahead,
            action,
        });
        e
    };
    let (mut residual, mut offset) = (
        env_in(ActionMode::ReferenceResidual),
        env_in(ActionMode::DefaultOffset),
    );
    let zeros = vec![0.0f32; 2 * NUM_JOINTS];
    let (mut seen, mut a, mut c) = (Vec::new(), Vec::new(), Vec::new());
    let mut moved = 0.0f64;
    let last_action = ACTOR_OBS - NUM_JOINTS..ACTOR_OBS;
    for _ in 0..30 {
        // Zero residuals replay the reference's joints: the same targets as these offsets.
        let mut same = zeros.clone();
        offset.actions_from(ActionMode::ReferenceResidual, &mut same);
        moved = moved.max(same.iter().fold(0.0, |m, x| m.max(x.abs() as f64)));
        let (want, got) = (residual.pd_targets(&zeros), offset.pd_targets(&same));
        for (w, g) in want.iter().zip(&got) {
            for j in 0..NUM_JOINTS {
                // Up to the converted action's f32 rounding.
                assert!(
                    (w[j] - g[j]).abs() < 1e-6,
                    "joint {j}: {} vs {}",
                    w[j],
                    g[j]
                );
            }
        }
        residual.step(&zeros);
        offset.step(&same);
        // A teacher acting by default offsets is shown the last action as its own.
        residual.observe_actor_in(ActorLayout::Lookahead.into(), &mut seen);
        offset.observe(&mut a, &mut c);
        for r in 0..2 {
            let (x, y) = (&seen[r * ACTOR_OBS..], &a[r * ACTOR_OBS..]);
            for k in last_action.clone() {
                assert!((x[k] - y[k]).abs() < 1e-5, "{} vs {}", x[k], y[k]);
            }
        }
    }
    assert!(
        moved > 0.5,
        "the swing is worth half an action unit and more: {moved}"
    );
}

#[test]
fn a_checkpoint_says_its_action_mode_and_loads_with_it() {
    let dir = tempfile::tempdir().unwrap();
    for layout in TrackerLayout::all() {
        let policy = ActorCritic::new(
            layout.actor.spec_net(),
            &gentrack_policy::candle_device(),
            1,
        )
        .unwrap();
        let path = dir.path().join(format!("{}.safetensors", layout.name()));
        gentrack_policy::save_policy(&policy, &layout.layout(), &BTreeMap::new(), &path).unwrap();
        assert_eq!(load_tracker(&path).unwrap().1, layout);
    }
    // Every checkpoint from before the option offsets the default pose and says nothing of it.
    assert_eq!(
        TrackerLayout::from(ActorLayout::Holosoma).layout(),
        ActorLayout::Holosoma.layout()
    );
    assert!(
        TrackerLayout {
            actor: ActorLayout::Lookahead,
            action: ActionMode::ReferenceResidual
        }
        .layout()
        .contains_key("action_target")
    );
}

#[test]
fn a_reference_keeps_the_tracked_bodies_poses_and_differences_them_at_the_control_rate() {
    let model = model();
    let kin = Kinematics::new(&model);
    let reference = swinging_arms(&model, 1.0);
    let full = reference.clip.body_poses(&kin);
    let n = reference.frames();
    for f in [0, 1, n / 2, n - 1] {
        let (a, b) = (f.saturating_sub(1), (f + 1).min(n - 1));
        let dt = (b - a) as f64 / 50.0;
        for body in TRACKED_BODIES {
            assert_eq!(reference.pose(f, body), &full[f][body], "{f} {body}");
            let lin = (full[b][body].translation.vector - full[a][body].translation.vector) / dt;
            let ang =
                (full[b][body].rotation * full[a][body].rotation.inverse()).scaled_axis() / dt;
            assert_eq!(reference.lin_vel(f, body), lin, "{f} {body}");
            assert_eq!(reference.ang_vel(f, body), ang, "{f} {body}");
        }
    }
    // The swinging shoulders carry the arms: a wrist moves, the pelvis does not.
    assert!(reference.ang_vel(n / 2, 22).norm() > 0.01);
    assert_eq!(reference.lin_vel(n / 2, 0).norm(), 0.0);
    let untracked = (0..NUM_BODIES)
        .find(|b| !TRACKED_BODIES.contains(b))
        .unwrap();
    let outside = std::panic::catch_unwind(|| *reference.pose(0, untracked));
    assert!(outside.is_err(), "body {untracked} is not tracked");
}

#[test]
fn a_replaced_generated_pool_hands_its_references_to_the_new_one() {
    let model = model();
    let mut e = env(&model, 4, 0.5, 3);
    let short = standing(&model, 0.3);
    let generated = |id: &str| Reference {
        id: id.into(),
        ..short.clone()
    };
    e.set_generated(Some(Pool::new(vec![generated("g-0")])));
    let mut handed = Vec::new();
    e.replace_generated(|old| {
        handed = old
            .map(Pool::into_references)
            .unwrap_or_default()
            .iter()
            .map(|r| r.id.clone())
            .collect();
        Pool::new(vec![generated("g-0"), generated("g-1")])
    });
    assert_eq!(handed, ["g-0"]);
    assert_eq!(e.generated().unwrap().references.len(), 2);
    assert!((2..4).all(|r| e.slots[r].generated) && !e.slots[0].generated);
}
