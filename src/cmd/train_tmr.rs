//! `gentrack train tmr`: contrastive training of the TMR-G1 evaluator on the corpus's training
//! split only, resumable, with a metrics file and a loss curve beside the checkpoint.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use gentrack_corpus::{Corpus, Role};
use gentrack_motion::Motion38;
use gentrack_plot::{Chart, Series};
use gentrack_rng::Noise;
use gentrack_text::{EmbeddingCache, SentenceEncoder};
use gentrack_tmr::{FrameStats, TmrConfig, TmrTrainer};

use crate::cli::TrainTmrArgs;

/// Every caption of `items` embedded once, through the corpus folder's cache.
pub(crate) fn embed_captions(corpus_dir: &Path, texts: &[&str]) -> anyhow::Result<Vec<Vec<f32>>> {
    let encoder = SentenceEncoder::load()?;
    let mut cache = EmbeddingCache::open(
        &corpus_dir.join("embeddings.safetensors"),
        encoder.model_hash(),
    )?;
    let out = cache.embed(&encoder, texts)?;
    cache.save()?;
    Ok(out)
}

fn sidecar(out: &Path, suffix: &str) -> PathBuf {
    let mut p = out.as_os_str().to_owned();
    p.push(suffix);
    PathBuf::from(p)
}

pub fn run(args: TrainTmrArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.batch >= 2,
        "--batch: a contrastive batch needs at least 2 pairs"
    );
    anyhow::ensure!(args.save_every > 0, "--save-every: must be positive");
    let dir = match &args.corpus {
        Some(p) => p.clone(),
        None => super::corpus::default_dir()?,
    };
    let corpus = Corpus::load(&dir)
        .with_context(|| format!("{}: build it with `gentrack corpus build`", dir.display()))?;
    let train: Vec<&gentrack_corpus::Item> = corpus.items_of(Role::Train).collect();
    anyhow::ensure!(
        train.len() >= args.batch,
        "{}: {} training items, fewer than one batch",
        dir.display(),
        train.len()
    );
    let motions: Vec<Motion38> = train.iter().map(|i| corpus.motion(i)).collect();
    let texts: Vec<&str> = train
        .iter()
        .flat_map(|i| i.captions.iter().map(String::as_str))
        .collect();
    let embeddings = embed_captions(&dir, &texts)?;
    // Caption rows of item k: first[k] .. first[k + 1].
    let mut first = Vec::with_capacity(train.len() + 1);
    let mut row = 0;
    for item in &train {
        first.push(row);
        row += item.captions.len();
    }
    first.push(row);

    let device = gentrack_policy::candle_device();
    let mut trainer = if args.out.exists() {
        TmrTrainer::resume(&args.out, &device)?
    } else {
        let config = TmrConfig {
            d_model: args.d_model,
            layers: args.layers,
            patch: args.patch,
            ff_dim: 4 * args.d_model,
            ..TmrConfig::default()
        };
        TmrTrainer::new(
            config,
            FrameStats::from_motions(&motions)?,
            args.seed,
            &device,
        )?
    };
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let metrics_path = sidecar(&args.out, ".metrics.jsonl");
    let mut history: Vec<(f64, f64)> = std::fs::read_to_string(&metrics_path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| Some((v["step"].as_f64()?, v["loss"].as_f64()?)))
        .collect();
    let start = trainer.steps();
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(args.steps as u64).with_style(
            ProgressStyle::with_template("tmr {bar:30} {pos}/{len} loss {msg} {eta}")
                .expect("valid template"),
        )
    };
    bar.set_position(start as u64);
    let clock = std::time::Instant::now();
    // Each record is the mean over the steps since the previous one, and their rate.
    let mut interval = std::time::Instant::now();
    let (mut sum, mut count) = (0.0f64, 0usize);
    let mut last_loss = f64::NAN;
    for step in start..args.steps {
        // Batches depend on the seed and the step alone, so a resumed run draws what it would have.
        let mut noise = Noise::fork(trainer.seed(), step as u64);
        let mut idx: Vec<usize> = (0..train.len()).collect();
        noise.shuffle(&mut idx);
        idx.truncate(args.batch);
        let batch_motions: Vec<Motion38> = idx.iter().map(|&k| motions[k].clone()).collect();
        let batch_texts: Vec<&[f32]> = idx
            .iter()
            .map(|&k| embeddings[first[k] + noise.below(first[k + 1] - first[k])].as_slice())
            .collect();
        let loss = trainer.train_step(&batch_motions, &batch_texts)?;
        anyhow::ensure!(loss.is_finite(), "step {step}: the loss is {loss}");
        sum += f64::from(loss);
        count += 1;
        let done = step + 1;
        if done % args.save_every == 0 || done == args.steps {
            last_loss = sum / count as f64;
            trainer.save(&args.out, &command)?;
            let record = serde_json::json!({
                "step": done,
                "loss": last_loss,
                "pairs_per_s": (count * args.batch) as f64 / interval.elapsed().as_secs_f64().max(1e-9),
            });
            let mut f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&metrics_path)
                .with_context(|| metrics_path.display().to_string())?;
            writeln!(f, "{record}")?;
            history.push((done as f64, last_loss));
            (sum, count, interval) = (0.0, 0, std::time::Instant::now());
            bar.set_message(format!("{last_loss:.3}"));
        }
        bar.set_position(done as u64);
    }
    bar.finish_and_clear();
    if trainer.steps() == start && !args.out.exists() {
        trainer.save(&args.out, &command)?;
    }
    let curve = sidecar(&args.out, ".curves.png");
    Chart {
        title: format!("TMR-G1 training: {}", args.out.display()),
        x_label: "optimiser steps".into(),
        columns: 1,
        series: vec![Series {
            title: "InfoNCE loss (mean since the last record)".into(),
            points: history.clone(),
        }],
    }
    .write_png(&curve)?;
    let report = serde_json::json!({
        "out": args.out.display().to_string(),
        "steps": trainer.steps(),
        "train_items": train.len(),
        "loss": last_loss,
        "wall_s": clock.elapsed().as_secs_f64(),
        "curves": curve.display().to_string(),
    });
    if args.json {
        println!("{report}");
    } else {
        println!(
            "TMR-G1: {} steps, loss {last_loss:.3}, {} training items; wrote {} and {}",
            trainer.steps(),
            train.len(),
            args.out.display(),
            curve.display()
        );
    }
    Ok(())
}
