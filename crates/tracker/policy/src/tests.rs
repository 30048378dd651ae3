use super::*;

fn small() -> ActorCritic {
    ActorCritic::new(
        NetConfig {
            actor_obs: 3,
            critic_obs: 4,
            actions: 2,
            hidden: vec![16, 8],
            init_std: 0.5,
        },
        &Device::Cpu,
        1,
    )
    .unwrap()
}

#[test]
fn initial_weights_follow_the_seed() {
    let obs = [0.3f32, -1.0, 2.0];
    let a = small().act_mean(&obs).unwrap();
    assert_eq!(small().act_mean(&obs).unwrap(), a);
    let cfg = small().config.clone();
    let other = ActorCritic::new(cfg, &Device::Cpu, 2).unwrap();
    assert_ne!(other.act_mean(&obs).unwrap(), a);
}

#[test]
fn log_prob_and_entropy_are_the_diagonal_gaussians() {
    let p = small();
    let mean = Tensor::new(&[[0.1f32, -0.2]], &Device::Cpu).unwrap();
    let a = Tensor::new(&[[0.6f32, 0.3]], &Device::Cpu).unwrap();
    let lp: Vec<f32> = p.log_prob(&mean, &a).unwrap().to_vec1().unwrap();
    let s = 0.5f64;
    let want: f64 = [(0.6 - 0.1f64), (0.3 + 0.2f64)]
        .iter()
        .map(|d| -0.5 * (d / s).powi(2) - s.ln() - HALF_LN_2PI)
        .sum();
    assert!((lp[0] as f64 - want).abs() < 1e-5, "{} vs {want}", lp[0]);
    let h: f32 = p.entropy().unwrap().to_scalar().unwrap();
    let want = 2.0 * (0.5 + HALF_LN_2PI + s.ln());
    assert!((h as f64 - want).abs() < 1e-5);
    assert_eq!(p.std().unwrap(), vec![0.5, 0.5]);
}

#[test]
fn batched_normaliser_updates_equal_the_whole_data_statistics() {
    let mut noise = Noise::new(3);
    let data: Vec<f32> = (0..3000)
        .map(|i| (noise.normal() * (1.0 + (i % 3) as f64) + (i % 3) as f64 * 10.0) as f32)
        .collect();
    let mut n = Normalizer::new(3);
    for chunk in data.chunks(3 * 77) {
        n.update(chunk);
    }
    for k in 0..3 {
        let col: Vec<f64> = data.iter().skip(k).step_by(3).map(|x| *x as f64).collect();
        let m = col.iter().sum::<f64>() / col.len() as f64;
        let v = col.iter().map(|x| (x - m).powi(2)).sum::<f64>() / col.len() as f64;
        assert!((n.mean[k] - m).abs() < 1e-9, "mean {k}");
        assert!((n.var[k] - v).abs() < 1e-6 * v, "var {k}");
    }
    assert_eq!(n.count, 1000.0);
    let one_std = |k: usize| (n.mean[k] + n.var[k].sqrt()) as f32;
    let z = n.normalize(&[n.mean[0] as f32, one_std(1), one_std(2)]);
    assert!(z[0].abs() < 1e-6, "the mean maps to 0");
    for (k, zk) in z.iter().enumerate().skip(1) {
        let s = n.var[k].sqrt();
        let want = s / (s + normalizer::STD_EPS);
        assert!((*zk as f64 - want).abs() < 1e-5, "one std maps to {zk}");
    }
    // A feature that never varies stays at its offset from the mean, not blown up.
    let mut flat = Normalizer::new(1);
    flat.update(&[2.0; 10]);
    assert!((flat.normalize(&[2.001])[0] - 0.1).abs() < 1e-4);
}

#[test]
fn noise_is_standard_normal_and_reproducible() {
    let mut a = Noise::new(42);
    let xs: Vec<f64> = (0..200_000).map(|_| a.normal()).collect();
    let m = xs.iter().sum::<f64>() / xs.len() as f64;
    let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64;
    assert!(m.abs() < 0.01 && (v - 1.0).abs() < 0.01, "{m} {v}");
    let mut b = Noise::new(42);
    assert_eq!(b.normal(), xs[0]);
    assert_ne!(Noise::new(43).normal(), xs[0]);
}

fn layout() -> Layout {
    Layout::from([
        ("joints".to_owned(), "a,b".to_owned()),
        ("observation".to_owned(), "x,y,z".to_owned()),
    ])
}

#[test]
fn checkpoints_round_trip_and_refuse_another_layout() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.safetensors");
    let mut p = small();
    p.actor_norm.update(&[1.0, 2.0, 3.0, 3.0, 2.0, 1.0]);
    let obs = [0.3f32, -1.0, 2.0];
    let before = p.act_mean(&obs).unwrap();
    let ck = Checkpoint {
        policy: p,
        layout: layout(),
        provenance: BTreeMap::from([("seed".to_owned(), "7".to_owned())]),
    };
    ck.save(&path).unwrap();
    let back = Checkpoint::load(&path, &layout(), &Device::Cpu).unwrap();
    assert_eq!(back.policy.act_mean(&obs).unwrap(), before);
    assert_eq!(back.policy.actor_norm, ck.policy.actor_norm);
    assert_eq!(back.provenance["seed"], "7");
    assert_eq!(back.policy.std().unwrap(), vec![0.5, 0.5]);

    let mut other = layout();
    other.insert("joints".into(), "b,a".into());
    let err = Checkpoint::load(&path, &other, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("p.safetensors") && err.contains("`joints`") && err.contains("another layout"),
        "{err}"
    );
    let mut more = layout();
    more.insert("gains".into(), "1,2".into());
    let err = Checkpoint::load(&path, &more, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(err.contains("`gains` missing"), "{err}");

    std::fs::write(&path, b"not a checkpoint").unwrap();
    let err = Checkpoint::load(&path, &layout(), &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("p.safetensors") && err.contains("safetensors"),
        "{err}"
    );
}

#[test]
fn multiply_accumulates_follow_the_layer_widths() {
    let net = NetConfig {
        actor_obs: 10,
        critic_obs: 12,
        actions: 3,
        hidden: vec![8, 4],
        init_std: 1.0,
    };
    assert_eq!(
        net.macs_per_sample(),
        (10 * 8 + 8 * 4 + 4 * 3, 12 * 8 + 8 * 4 + 4)
    );
    let rate = matmul_gflops(&Device::Cpu, 64, 64, 64, 0.0).unwrap();
    assert!(rate.is_finite() && rate > 0.0);
}
