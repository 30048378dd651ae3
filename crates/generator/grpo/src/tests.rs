use super::*;
use candle_core::Device;
use gentrack_flow::{FlowConfig, FrameStats, Generator, SdeConfig, TEXT_DIM};

#[test]
fn advantages_are_normalised_within_each_group_and_clipped() {
    // Group 0: rewards 1, 2, 3 (mean 2, population std sqrt(2/3)); group 1 all equal; group 2 one
    // outlier among 30 (z = sqrt(29) > 5); candidate 5 rejected.
    let mut rewards = vec![
        Some(1.0),
        Some(2.0),
        Some(3.0),
        Some(-4.0),
        Some(-4.0),
        None,
    ];
    let mut groups = vec![0, 0, 0, 1, 1, 1];
    rewards.push(Some(1.0));
    groups.push(2);
    for _ in 0..29 {
        rewards.push(Some(0.0));
        groups.push(2);
    }
    let a = group_advantages(&rewards, &groups, 5.0);
    let z = 1.0 / ((2.0f64 / 3.0).sqrt() + 1e-4);
    assert!(
        (a.values[0] + z).abs() < 1e-12 && a.values[1] == 0.0,
        "{a:?}"
    );
    assert!((a.values[2] - z).abs() < 1e-12);
    assert_eq!(&a.values[3..6], &[0.0, 0.0, 0.0]);
    assert_eq!(a.values[6], 5.0, "clipped");
    assert!(a.values[7] < 0.0 && a.values[7] > -0.2);
    assert_eq!((a.groups, a.zero_variance_groups), (3, 1));
    assert_eq!(a.accepted, rewards.len() - 1);
    assert!(!a.scored[5] && a.scored[4]);
    // A group with a single survivor has nothing to compare against.
    let lone = group_advantages(&[Some(1.0), None], &[0, 0], 5.0);
    assert_eq!(
        (lone.values.clone(), lone.zero_variance_groups),
        (vec![0.0, 0.0], 1)
    );
}

#[test]
fn rehearsal_comes_every_few_iterations() {
    let c = GrpoConfig::default();
    let when: Vec<usize> = (0..7).filter(|&i| c.rehearse_now(i)).collect();
    assert_eq!(when, [2, 4, 6]);
    let off = GrpoConfig {
        rehearse_every: 0,
        ..c
    };
    assert!((0..10).all(|i| !off.rehearse_now(i)));
}

fn tiny() -> FlowConfig {
    FlowConfig {
        d_model: 80,
        layers: 2,
        heads: 2,
        ff_mult: 2,
        patch: 2,
        max_frames: 32,
        ..FlowConfig::default()
    }
}

/// A generator with small non-zero weights (a fresh one's zero-initialised head gives a zero
/// velocity), and an independent copy of it as the frozen reference.
fn generator_and_reference() -> (Generator, Generator) {
    let g = Generator::new(tiny(), FrameStats::identity(), &Device::Cpu, 3).unwrap();
    for (n, (_, var)) in g.model.vars().iter().enumerate() {
        let v: Vec<f32> = (0..var.elem_count())
            .map(|i| 0.15 * ((i * 7919 + n * 104_729) as f32 * 0.618).sin())
            .collect();
        var.set(&Tensor::from_vec(v, var.dims(), var.device()).unwrap())
            .unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.safetensors");
    g.save(&path).unwrap();
    let reference = Generator::load(&path, &Device::Cpu).unwrap();
    (g, reference)
}

fn text() -> Vec<f32> {
    (0..TEXT_DIM).map(|i| (i as f32 * 0.37).cos()).collect()
}

fn weights(model: &FlowModel) -> Vec<f32> {
    model
        .vars()
        .iter()
        .flat_map(|(_, v)| {
            v.as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        })
        .collect()
}

/// Mean over stochastic steps of each candidate's per-element log-probability under `model`.
fn log_probs(sample: &SdeSample, model: &FlowModel) -> Vec<f64> {
    let counts: Vec<f32> = sample.padding.counts(38).unwrap().to_vec1().unwrap();
    let steps: Vec<usize> = (0..sample.trajectory.steps.len())
        .filter(|&k| sample.trajectory.steps[k].stochastic)
        .collect();
    let mut out = vec![0.0; counts.len()];
    for &k in &steps {
        let lp: Vec<f32> = sample.recompute(model, k).unwrap().1.to_vec1().unwrap();
        for (o, (l, c)) in out.iter_mut().zip(lp.iter().zip(&counts)) {
            *o += f64::from(l / c) / steps.len() as f64;
        }
    }
    out
}

#[test]
fn an_update_moves_probability_toward_the_better_candidate_and_away_from_g0() {
    let (g, reference) = generator_and_reference();
    let sample = g
        .sample_sde(&vec![text(); 4], &[16; 4], &SdeConfig::default(), 1.0, 11)
        .unwrap();
    let before = log_probs(&sample, &g.model);
    let a = group_advantages(&[Some(1.0), Some(-1.0), Some(0.0), None], &[0; 4], 5.0);
    let mut trainer = FlowTrainer::new(g, 1e-3, 0).unwrap();
    let mut grpo = FlowGrpo::new(GrpoConfig::default(), reference);
    let stats = grpo.update(&mut trainer, &sample, &a).unwrap();
    assert_eq!((stats.replays, grpo.iterations, trainer.steps()), (4, 1, 4));
    assert_eq!(stats.sde_steps, 9, "every step but the deterministic last");
    // The recorded log-probabilities were the sampling model's: the first replay starts at
    // ratio 1, the later ones have moved.
    assert!(stats.ratio_movement > 0.0 && stats.kl > 0.0, "{stats:?}");
    assert!((0.0..=1.0).contains(&stats.clip_fraction));
    let after = log_probs(&sample, &trainer.generator().model);
    let delta: Vec<f64> = before.iter().zip(&after).map(|(b, a)| a - b).collect();
    assert!(
        delta[0] > delta[1],
        "the better candidate must gain against the worse: {delta:?}"
    );
}

#[test]
fn a_fast_update_trains_on_its_sde_window_alone() {
    let fast = GrpoConfig {
        sde_window: 2,
        ..GrpoConfig::default()
    };
    assert_eq!(GrpoConfig::default().window(10, 0), None, "full FlowGRPO");
    let starts: std::collections::BTreeSet<usize> = (0..64)
        .map(|seed| {
            let w = fast.window(10, seed).unwrap();
            assert_eq!(w.len, 2);
            w.start
        })
        .collect();
    assert_eq!(
        starts,
        (0..5).collect(),
        "starts drawn from the first five steps"
    );
    let (g, reference) = generator_and_reference();
    let config = SdeConfig {
        window: fast.window(10, 7),
        ..SdeConfig::default()
    };
    let sample = g
        .sample_sde(&vec![text(); 4], &[16; 4], &config, 1.0, 11)
        .unwrap();
    let stochastic = sample
        .trajectory
        .steps
        .iter()
        .filter(|s| s.stochastic)
        .count();
    assert_eq!(stochastic, 2);
    let before = log_probs(&sample, &g.model);
    let a = group_advantages(&[Some(1.0), Some(-1.0), Some(0.0), None], &[0; 4], 5.0);
    let mut trainer = FlowTrainer::new(g, 1e-3, 0).unwrap();
    let mut grpo = FlowGrpo::new(fast, reference);
    assert_eq!(grpo.update(&mut trainer, &sample, &a).unwrap().sde_steps, 2);
    let after = log_probs(&sample, &trainer.generator().model);
    assert!(
        after[0] - before[0] > after[1] - before[1],
        "the better candidate gains on the window's steps: {before:?} -> {after:?}"
    );
}

#[test]
fn without_a_reward_signal_or_an_anchor_nothing_moves() {
    let (g, reference) = generator_and_reference();
    let sample = g
        .sample_sde(&vec![text(); 3], &[12; 3], &SdeConfig::default(), 1.0, 5)
        .unwrap();
    // Equal rewards: every advantage is zero; with the KL off the gradient is zero.
    let a = group_advantages(&[Some(-2.0), Some(-2.0), Some(-2.0)], &[0; 3], 5.0);
    assert_eq!(a.zero_variance_groups, 1);
    let before = weights(&g.model);
    let mut trainer = FlowTrainer::new(g, 1e-3, 0).unwrap();
    let config = GrpoConfig {
        kl_weight: 0.0,
        ..GrpoConfig::default()
    };
    let mut grpo = FlowGrpo::new(config, reference);
    grpo.update(&mut trainer, &sample, &a).unwrap();
    assert_eq!(weights(&trainer.generator().model), before);
    // The wrong number of advantages is refused.
    let short = group_advantages(&[Some(1.0)], &[0], 5.0);
    assert!(grpo.update(&mut trainer, &sample, &short).is_err());
}

#[test]
fn rehearsal_lowers_the_flow_matching_loss_on_its_pairs() {
    let (g, reference) = generator_and_reference();
    let batch: Vec<FlowExample> = (0..4)
        .map(|b| FlowExample {
            frames: (0..12)
                .map(|t| std::array::from_fn(|k| ((t * 3 + k + b) as f32 * 0.2).sin()))
                .collect(),
            text: text(),
            tokens: Vec::new(),
        })
        .collect();
    let mut trainer = FlowTrainer::new(g, 1e-3, 0).unwrap();
    let mut grpo = FlowGrpo::new(GrpoConfig::default(), reference);
    let first = grpo.rehearse(&mut trainer, &batch, 1).unwrap();
    for _ in 0..20 {
        grpo.rehearse(&mut trainer, &batch, 1).unwrap();
    }
    let last = grpo.rehearse(&mut trainer, &batch, 1).unwrap();
    assert!(last < first, "{first} -> {last}");
}

fn clip(offset: usize, frames: usize) -> FlowExample {
    FlowExample {
        frames: (0..frames)
            .map(|t| std::array::from_fn(|k| ((t * 5 + k * 3 + offset) as f32 * 0.21).sin()))
            .collect(),
        text: text(),
        tokens: Vec::new(),
    }
}

/// Each clip's flow-matching error under `model`, at fixed draws.
fn errors(model: &FlowModel, batch: &[FlowExample]) -> Vec<f32> {
    gentrack_flow::flow_matching_loss(model, batch, 99)
        .unwrap()
        .per_clip
        .to_vec1()
        .unwrap()
}

#[test]
fn weighted_sft_fits_the_heavily_weighted_clip_first() {
    let (g, reference) = generator_and_reference();
    let batch = [clip(0, 12), clip(40, 12)];
    let before = errors(&g.model, &batch);
    let mut trainer = FlowTrainer::new(g, 1e-3, 0).unwrap();
    let mut grpo = FlowGrpo::new(GrpoConfig::default(), reference);
    for i in 0..10 {
        let s = grpo.sft(&mut trainer, &batch, &[1.0, 1e-3], i).unwrap();
        assert_eq!((s.replays, s.examples), (4, 2));
    }
    assert_eq!((grpo.iterations, trainer.steps()), (10, 40));
    let after = errors(&trainer.generator().model, &batch);
    let gain: Vec<f32> = before.iter().zip(&after).map(|(b, a)| b - a).collect();
    assert!(
        gain[0] > 0.0 && gain[0] > gain[1],
        "the weighted clip must gain the most: {before:?} -> {after:?}"
    );
    // Weights must be positive and one per example.
    assert!(grpo.sft(&mut trainer, &batch, &[1.0, 0.0], 0).is_err());
    assert!(grpo.sft(&mut trainer, &batch, &[1.0], 0).is_err());
    assert!(grpo.sft(&mut trainer, &[], &[], 0).is_err());
}

#[test]
fn dpo_prefers_the_winner_relative_to_the_reference() {
    let (g, reference) = generator_and_reference();
    let pairs = vec![(clip(0, 12), clip(40, 12)), (clip(7, 12), clip(90, 12))];
    let (w, l): (Vec<FlowExample>, Vec<FlowExample>) = pairs.iter().cloned().unzip();
    // The implicit reward gap (e_w - e_w^ref) - (e_l - e_l^ref) starts at 0 (model = reference).
    let (rw, rl) = (errors(&reference.model, &w), errors(&reference.model, &l));
    let gap = |m: &FlowModel| -> Vec<f32> {
        let (ew, el) = (errors(m, &w), errors(m, &l));
        (0..ew.len())
            .map(|i| (ew[i] - rw[i]) - (el[i] - rl[i]))
            .collect()
    };
    assert!(gap(&g.model).iter().all(|x| x.abs() < 1e-6));
    let mut trainer = FlowTrainer::new(g, 1e-3, 0).unwrap();
    let mut grpo = FlowGrpo::new(GrpoConfig::default(), reference);
    let first = grpo.dpo(&mut trainer, &pairs, 1).unwrap();
    assert_eq!((first.replays, first.pairs), (4, 2));
    let mut last = first.clone();
    for i in 0..10 {
        last = grpo.dpo(&mut trainer, &pairs, 2 + i).unwrap();
    }
    assert!(last.loss < first.loss, "{first:?} -> {last:?}");
    let after = gap(&trainer.generator().model);
    assert!(
        after.iter().all(|x| *x < 0.0),
        "the winners' error must fall against the losers', relative to G_0: {after:?}"
    );
    // A pair shares its draws, so its two clips must be equally long.
    assert!(
        grpo.dpo(&mut trainer, &[(clip(0, 12), clip(1, 10))], 0)
            .is_err()
    );
    assert!(grpo.dpo(&mut trainer, &[], 0).is_err());
}

/// Both update paths from the same generator and reference.
fn both_paths() -> [(FlowTrainer, FlowGrpo); 2] {
    [
        gentrack_device::Backend::Candle,
        gentrack_device::Backend::Cpu,
    ]
    .map(|backend| {
        let (g, reference) = generator_and_reference();
        (
            FlowTrainer::with_backend(g, 1e-3, 0, backend).unwrap(),
            FlowGrpo::new(GrpoConfig::default(), reference),
        )
    })
}

/// The two paths' weights agree to a share of one Adam step (`lr` a step whatever the
/// gradient's size), but for the attention keys' bias, whose true gradient is 0 and whose
/// steps are each path's rounding noise (the softmax cancels a shift shared by every key).
fn assert_same_weights(candle: &FlowTrainer, cpu: &FlowTrainer) {
    let d = tiny().d_model;
    for ((name, a), (_, b)) in candle
        .generator()
        .model
        .vars()
        .iter()
        .zip(cpu.generator().model.vars())
    {
        let a: Vec<f32> = a.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f32> = b.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let keys = if name.ends_with("attn.qkv.bias") {
            d..2 * d
        } else {
            0..0
        };
        let worst = (0..a.len())
            .filter(|i| !keys.contains(i))
            .map(|i| (a[i] - b[i]).abs())
            .fold(0f32, f32::max);
        assert!(worst < 2e-4, "`{name}` differs by {worst}");
    }
}

#[test]
fn every_objective_on_the_cpu_path_is_the_candle_paths() {
    let close = |a: f64, b: f64, what: &str| {
        assert!(
            (a - b).abs() <= 1e-3 * b.abs().max(1e-3),
            "{what}: {a} against {b}"
        );
    };
    // FlowGRPO with guidance (both branches through the update) and a rehearsal.
    let [(mut t0, mut g0), (mut t1, mut g1)] = both_paths();
    let sample = t0
        .generator()
        .sample_sde(
            &vec![text(); 4],
            &[16, 11, 16, 9],
            &SdeConfig::default(),
            2.5,
            11,
        )
        .unwrap();
    let a = group_advantages(&[Some(1.0), Some(-1.0), Some(0.3), None], &[0; 4], 5.0);
    let (s0, s1) = (
        g0.update(&mut t0, &sample, &a).unwrap(),
        g1.update(&mut t1, &sample, &a).unwrap(),
    );
    assert_eq!((s1.replays, s1.sde_steps, t1.steps()), (4, 9, 4));
    close(s1.policy_loss, s0.policy_loss, "policy loss");
    close(s1.kl, s0.kl, "KL");
    close(s1.ratio_movement, s0.ratio_movement, "ratio movement");
    assert!(s1.kl > 0.0 && s1.ratio_movement > 0.0, "{s1:?}");
    assert_same_weights(&t0, &t1);
    let batch = [clip(0, 12), clip(40, 9)];
    close(
        g1.rehearse(&mut t1, &batch, 3).unwrap(),
        g0.rehearse(&mut t0, &batch, 3).unwrap(),
        "rehearsal loss",
    );
    assert_same_weights(&t0, &t1);

    // Weighted SFT and Diffusion-DPO.
    let [(mut t0, mut g0), (mut t1, mut g1)] = both_paths();
    let (s0, s1) = (
        g0.sft(&mut t0, &batch, &[1.0, 0.25], 4).unwrap(),
        g1.sft(&mut t1, &batch, &[1.0, 0.25], 4).unwrap(),
    );
    close(s1.loss, s0.loss, "SFT loss");
    assert_same_weights(&t0, &t1);
    let pairs = vec![(clip(0, 12), clip(40, 12)), (clip(7, 10), clip(90, 10))];
    for seed in 0..2 {
        let (d0, d1) = (
            g0.dpo(&mut t0, &pairs, seed).unwrap(),
            g1.dpo(&mut t1, &pairs, seed).unwrap(),
        );
        close(d1.loss, d0.loss, "DPO loss");
        assert_eq!(d1.accuracy, d0.accuracy);
    }
    assert_eq!(t1.steps(), 4 + 8);
    assert_same_weights(&t0, &t1);
}
