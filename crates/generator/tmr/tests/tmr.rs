//! TMR-G1 end to end on synthetic G1 motions: it learns to retrieve, resumes exactly and refuses
//! checkpoints made for something else.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use gentrack_motion::rep38::{DX, FRAME_DIM, Motion38, Q, R6, Z};
use gentrack_rng::Noise;
use gentrack_robot::constants::default_pose;
use gentrack_tmr::checkpoint::{self, optimiser_path};
use gentrack_tmr::metrics::{R_PRECISION_BATCH, r_precision};
use gentrack_tmr::{FrameStats, MOTION_FPS, TEXT_DIM, Tmr, TmrConfig, TmrTrainer};

const CLASSES: usize = 8;

fn tiny() -> TmrConfig {
    TmrConfig {
        d_model: 32,
        layers: 1,
        heads: 2,
        ff_dim: 64,
        max_frames: 60,
        text_hidden: 64,
        latent_dim: 32,
        learning_rate: 1e-3,
        ..TmrConfig::default()
    }
}

/// A synthetic clip of class `c`: joints of group `c / 2` oscillate (knees, shoulders, waist yaw or
/// elbows), and odd classes walk forward at 0.6 m/s; amplitude, frequency, phase, speed, length
/// and noise vary per sample.
fn synthetic(c: usize, noise: &mut Noise) -> Motion38 {
    let groups: [&[(usize, f64)]; 4] = [
        &[(3, 1.0), (9, -1.0)],
        &[(15, 1.0), (22, -1.0)],
        &[(12, 1.0)],
        &[(18, 1.0), (25, 1.0)],
    ];
    let frames = 40 + (noise.unit() * 40.0) as usize;
    let amplitude = 0.6 * (0.8 + 0.4 * noise.unit());
    let hz = 1.0 * (0.9 + 0.2 * noise.unit());
    let phase = std::f64::consts::TAU * noise.unit();
    let speed = if c % 2 == 1 {
        0.6 * (0.9 + 0.2 * noise.unit())
    } else {
        0.0
    };
    let base = default_pose();
    let data = (0..frames)
        .map(|t| {
            let s = t as f64 / MOTION_FPS;
            let mut f = [0.0; FRAME_DIM];
            if t > 0 {
                f[DX] = speed / MOTION_FPS + 0.001 * noise.normal();
            }
            f[Z] = 0.76 + 0.005 * noise.normal();
            f[R6..R6 + 6].copy_from_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
            for (j, q) in base.iter().enumerate() {
                f[Q + j] = q + 0.02 * noise.normal();
            }
            for &(j, sign) in groups[c / 2] {
                f[Q + j] += sign * amplitude * (std::f64::consts::TAU * hz * s + phase).sin();
            }
            f
        })
        .collect();
    Motion38 {
        fps: MOTION_FPS,
        data,
    }
}

/// Near-orthogonal unit vectors standing in for the sentence embeddings of eight captions.
fn captions(seed: u64) -> Vec<Vec<f32>> {
    let mut noise = Noise::new(seed);
    (0..CLASSES)
        .map(|_| {
            let v: Vec<f64> = (0..TEXT_DIM).map(|_| noise.normal()).collect();
            let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v.iter().map(|x| (x / n) as f32).collect()
        })
        .collect()
}

fn dataset(per_class: usize, seed: u64) -> (Vec<Motion38>, Vec<usize>) {
    let mut noise = Noise::new(seed);
    let mut motions = Vec::new();
    let mut labels = Vec::new();
    for k in 0..per_class * CLASSES {
        let c = k % CLASSES;
        motions.push(synthetic(c, &mut noise));
        labels.push(c);
    }
    (motions, labels)
}

#[test]
fn a_tiny_tmr_learns_to_retrieve_held_out_motions() {
    let texts = captions(11);
    let (train, labels) = dataset(16, 1);
    let stats = FrameStats::from_motions(&train).unwrap();
    let mut trainer = TmrTrainer::new(tiny(), stats, 5, &Device::Cpu).unwrap();
    let mut pick = Noise::new(2);
    let batch = 16;
    let mut losses = Vec::new();
    for _ in 0..300 {
        // Random batches: a class appears more than once, its caption then a filtered negative.
        let idx: Vec<usize> = (0..batch)
            .map(|_| ((pick.unit() * train.len() as f64) as usize).min(train.len() - 1))
            .collect();
        let motions: Vec<Motion38> = idx.iter().map(|&i| train[i].clone()).collect();
        let embs: Vec<&[f32]> = idx.iter().map(|&i| texts[labels[i]].as_slice()).collect();
        losses.push(trainer.train_step(&motions, &embs).unwrap());
    }
    let early: f32 = losses[..20].iter().sum::<f32>() / 20.0;
    let late: f32 = losses[losses.len() - 20..].iter().sum::<f32>() / 20.0;
    eprintln!("loss {early:.3} -> {late:.3}");
    assert!(late < 0.5 * early, "loss {early} -> {late}");

    // Held-out samples of the same classes: 32 of them, one R-Precision batch with 8 distinct
    // captions (a same-class caption ties with the own one and counts for it).
    let (test, test_labels) = dataset(4, 99);
    let tmr = trainer.model();
    let m = tmr.encode_motions(&test).unwrap();
    let embs: Vec<&[f32]> = test_labels.iter().map(|&c| texts[c].as_slice()).collect();
    let t = tmr.encode_texts(&embs).unwrap();
    let r = r_precision(&m, &t, R_PRECISION_BATCH, 0).unwrap();
    eprintln!("held-out R@1/2/3 {:.3}/{:.3}/{:.3}", r.top1, r.top2, r.top3);
    // Chance is 1/8 at R@1.
    assert!(r.top1 >= 0.75, "{r:?}");
    assert!(r.top3 >= r.top1);
}

#[test]
fn near_duplicate_captions_in_a_batch_are_not_contrasted() {
    // Captions 0 and 1 are near-duplicates (cosine ~0.95), caption 2 is unrelated; motions 0 and 1
    // are of one class. Filtering at 0.8 leaves 0 and 1 out of each other's denominators, which
    // only lowers the loss; at 0.99 they are negatives of each other.
    let texts = captions(5);
    let near: Vec<f32> = {
        let v: Vec<f32> = texts[0]
            .iter()
            .zip(&texts[1])
            .map(|(a, b)| a + 0.33 * b)
            .collect();
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter().map(|x| x / n).collect()
    };
    let cos: f32 = texts[0].iter().zip(&near).map(|(a, b)| a * b).sum();
    assert!(cos > 0.9 && cos < 0.99, "{cos}");
    let mut noise = Noise::new(3);
    let motions = vec![
        synthetic(2, &mut noise),
        synthetic(2, &mut noise),
        synthetic(5, &mut noise),
    ];
    let embs: Vec<&[f32]> = vec![&texts[0], &near, &texts[2]];
    let stats = FrameStats::from_motions(&motions).unwrap();
    let loss = |threshold: f64| {
        let config = TmrConfig {
            text_filter_threshold: threshold,
            ..tiny()
        };
        TmrTrainer::new(config, stats.clone(), 4, &Device::Cpu)
            .unwrap()
            .loss(&motions, &embs)
            .unwrap()
    };
    let (filtered, contrasted) = (loss(0.8), loss(0.99));
    assert!(filtered < contrasted, "{filtered} vs {contrasted}");
}

fn small_run(steps: usize, trainer: &mut TmrTrainer, texts: &[Vec<f32>], from: usize) {
    let (motions, labels) = dataset(1, 7);
    for s in from..from + steps {
        // Long motions (up to 80 frames, windows of 60): the crops are drawn per step.
        let pick: Vec<usize> = (0..4).map(|k| (s + k) % motions.len()).collect();
        let m: Vec<Motion38> = pick.iter().map(|&i| motions[i].clone()).collect();
        let e: Vec<&[f32]> = pick.iter().map(|&i| texts[labels[i]].as_slice()).collect();
        trainer.train_step(&m, &e).unwrap();
    }
}

fn probe(tmr: &Tmr, texts: &[Vec<f32>]) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let (motions, _) = dataset(1, 8);
    let embs: Vec<&[f32]> = texts.iter().map(|t| t.as_slice()).collect();
    (
        tmr.encode_motions(&motions).unwrap(),
        tmr.encode_texts(&embs).unwrap(),
    )
}

#[test]
fn a_resumed_run_continues_bit_for_bit_and_records_its_provenance() {
    let texts = captions(3);
    let stats = FrameStats::from_motions(&dataset(2, 4).0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tmr.safetensors");

    let mut straight = TmrTrainer::new(tiny(), stats.clone(), 21, &Device::Cpu).unwrap();
    small_run(4, &mut straight, &texts, 0);

    let mut first = TmrTrainer::new(tiny(), stats, 21, &Device::Cpu).unwrap();
    small_run(2, &mut first, &texts, 0);
    first.save(&path, "gentrack tmr train --seed 21").unwrap();
    assert!(optimiser_path(&path).is_file());
    let mut resumed = TmrTrainer::resume(&path, &Device::Cpu).unwrap();
    assert_eq!((resumed.steps(), resumed.seed()), (2, 21));
    small_run(2, &mut resumed, &texts, 2);

    assert_eq!(
        probe(straight.model(), &texts),
        probe(resumed.model(), &texts)
    );

    // The evaluator loads the weights alone and encodes exactly as the trainer did.
    let (tmr, provenance) = checkpoint::load_model(&path, &Device::Cpu).unwrap();
    assert_eq!(probe(&tmr, &texts), probe(first.model(), &texts));
    assert_eq!(tmr.stats(), first.model().stats());
    assert_eq!(tmr.config(), &tiny());
    assert_eq!(provenance.command, "gentrack tmr train --seed 21");
    assert_eq!((provenance.seed, provenance.steps), (21, 2));
}

fn rewrite(
    path: &Path,
    edit: impl FnOnce(&mut HashMap<String, String>, &mut HashMap<String, Tensor>),
) {
    let bytes = std::fs::read(path).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = meta.metadata().clone().unwrap();
    let mut tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).unwrap();
    edit(&mut meta, &mut tensors);
    let out =
        safetensors::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(meta)).unwrap();
    std::fs::write(path, out).unwrap();
}

#[test]
fn checkpoints_for_other_inputs_networks_or_saves_are_refused_by_field() {
    let stats = FrameStats::from_motions(&dataset(1, 4).0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let save = |name: &str, steps: usize| {
        let path = dir.path().join(name);
        let mut t = TmrTrainer::new(tiny(), stats.clone(), 1, &Device::Cpu).unwrap();
        small_run(steps, &mut t, &captions(1), 0);
        t.save(&path, "test").unwrap();
        path
    };
    let err = |path: &Path| Tmr::load(path, &Device::Cpu).unwrap_err().to_string();

    // Another sentence encoder.
    let p = save("text.safetensors", 0);
    rewrite(&p, |m, _| {
        let layout = m["layout"].replace("all-MiniLM-L6-v2", "all-mpnet-base-v2");
        m.insert("layout".into(), layout);
    });
    let e = err(&p);
    assert!(
        e.contains("text.safetensors")
            && e.contains("layout.text")
            && e.contains("all-mpnet-base-v2"),
        "{e}"
    );

    // A config whose network the tensors do not fit.
    let p = save("config.safetensors", 0);
    rewrite(&p, |m, _| {
        let c = m["config"].replace("\"latent_dim\":32", "\"latent_dim\":64");
        m.insert("config".into(), c);
    });
    let e = err(&p);
    assert!(
        e.contains("config.safetensors") && e.contains("shape"),
        "{e}"
    );

    // Stats for another frame width.
    let p = save("stats.safetensors", 0);
    rewrite(&p, |m, _| {
        let s: FrameStats = serde_json::from_str(&m["stats"]).unwrap();
        let short = FrameStats {
            mean: s.mean[..36].to_vec(),
            std: s.std[..36].to_vec(),
        };
        m.insert("stats".into(), serde_json::to_string(&short).unwrap());
    });
    let e = err(&p);
    assert!(e.contains(": stats: ") && e.contains("36 means"), "{e}");

    // A missing tensor, and a file that is not a TMR checkpoint.
    let p = save("tensor.safetensors", 0);
    rewrite(&p, |_, t| {
        t.remove("text.out.bias");
    });
    let e = err(&p);
    assert!(
        e.contains("tensor text.out.bias") && e.contains("missing"),
        "{e}"
    );
    let p = save("format.safetensors", 0);
    rewrite(&p, |m, _| {
        m.insert("format".into(), "gentrack-policy-v1".into());
    });
    let e = err(&p);
    assert!(
        e.contains(": format: ") && e.contains("gentrack-policy-v1"),
        "{e}"
    );

    // An optimiser sidecar from another save: refused on resume, with both files named.
    let a = save("a.safetensors", 1);
    let b = save("b.safetensors", 2);
    std::fs::copy(optimiser_path(&b), optimiser_path(&a)).unwrap();
    let e = TmrTrainer::resume(&a, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("a.safetensors.optim.safetensors")
            && e.contains("steps")
            && e.contains("another save"),
        "{e}"
    );
}
