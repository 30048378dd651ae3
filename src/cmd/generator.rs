//! `gentrack train generator` and `gentrack generate`: the flow-matching generator on the corpus,
//! and text to motion with a trained checkpoint.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};

use gentrack_flow::{
    FlowConfig, FlowExample, FlowTrainer, Frame, FrameStats, Generator, PromptEmbedding,
    SampleOptions, Solver,
};
use gentrack_motion::{Motion38, formats, rep38};
use gentrack_rng::Noise;

use super::loss_log::{CaptionRows, LossLog, step_bar};
use crate::cli::{GenerateArgs, JointLimits, SamplingArgs, TrainGeneratorArgs};
use gentrack_records::TrainRate;

/// The shipped generator `generate` and `eval generator` use: G_0 v3, better than G_0 v2 and G_0
/// on the generator-validation prompts (assets/generator/README.md).
pub(crate) fn default_generator() -> anyhow::Result<PathBuf> {
    Ok(gentrack_assets::project_root()?.join("assets/generator/g0v3.safetensors"))
}

/// How a config reads one of its training choices, as the flag writes it.
type ReadChoice = fn(&FlowConfig) -> String;

/// The loss's choices `train generator` sets by flag, each with how a config reads it: a new run
/// takes them, a resumed one must ask for its own or nothing.
const TRAINING_CHOICES: [(&str, ReadChoice); 7] = [
    ("--joint-velocity-weight", |c| {
        c.joint_velocity_weight.to_string()
    }),
    ("--joint-acceleration-weight", |c| {
        c.joint_acceleration_weight.to_string()
    }),
    ("--smoothness-space", |c| {
        format!("{:?}", c.smoothness_space).to_lowercase()
    }),
    ("--cond-dropout", |c| c.cond_dropout.to_string()),
    ("--time-sampling", |c| c.time_sampling.to_string()),
    ("--text-noise", |c| c.text_noise.to_string()),
    ("--token-dropout", |c| c.token_dropout.to_string()),
];

/// The choices the flags name, over `c`.
fn apply_training_choices(args: &TrainGeneratorArgs, c: &mut FlowConfig) {
    if let Some(space) = args.smoothness_space {
        c.smoothness_space = space;
    }
    if let Some(w) = args.joint_velocity_weight {
        c.joint_velocity_weight = w;
    }
    if let Some(w) = args.joint_acceleration_weight {
        c.joint_acceleration_weight = w;
    }
    if let Some(p) = args.cond_dropout {
        c.cond_dropout = p;
    }
    if let Some(t) = args.time_sampling {
        c.time_sampling = t;
    }
    if let Some(s) = args.text_noise {
        c.text_noise = s;
    }
    if let Some(p) = args.token_dropout {
        c.token_dropout = p;
    }
}

pub fn train(args: TrainGeneratorArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.batch >= 1, "--batch: must be positive");
    anyhow::ensure!(args.save_every > 0, "--save-every: must be positive");
    let (dir, corpus) = super::loss_log::load_corpus(&args.corpus)?;
    // Less the validation items, where recipes and sampling settings are chosen.
    let train = corpus.generator_training();
    anyhow::ensure!(!train.is_empty(), "{}: no training items", dir.display());
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let device = gentrack_policy::candle_device();
    let backend = args
        .update
        .unwrap_or_else(|| gentrack_policy::Backend::for_device(&device));
    let mut trainer = if args.out.exists() {
        let trainer = FlowTrainer::resume_with(&args.out, &device, backend)?;
        let kept = trainer.average().map(|a| a.decay);
        anyhow::ensure!(
            args.ema_decay.is_none() || args.ema_decay == kept,
            "--ema-decay {}: the run at {} keeps {}; a resumed run keeps its own",
            args.ema_decay.unwrap_or_default(),
            args.out.display(),
            kept.map_or_else(|| "no average".to_owned(), |d| format!("a decay of {d}"))
        );
        // The flags' choices over the run's own: any that differ are refused, by flag.
        let kept = trainer.generator().config().clone();
        let mut asked = kept.clone();
        apply_training_choices(&args, &mut asked);
        for (flag, value) in TRAINING_CHOICES {
            anyhow::ensure!(
                value(&asked) == value(&kept),
                "{flag} {}: the run at {} trains with {}; a resumed run keeps its own",
                value(&asked),
                args.out.display(),
                value(&kept)
            );
        }
        if let Some(n) = args.text_tokens {
            anyhow::ensure!(
                n == kept.text_tokens,
                "--text-tokens {n}: the run at {} reads {}; a resumed run keeps its network",
                args.out.display(),
                kept.text_tokens
            );
        }
        trainer
    } else {
        let mut generator = match &args.init {
            Some(init) => Generator::load(init, &device)
                .with_context(|| format!("--init {}", init.display()))?,
            None => {
                let config = FlowConfig {
                    d_model: args.d_model,
                    layers: args.layers,
                    text_tokens: args.text_tokens.unwrap_or(0),
                    ..FlowConfig::default()
                };
                let motions: Vec<Motion38> = train.iter().map(|i| corpus.motion(i)).collect();
                let stats = FrameStats::from_motions(&motions);
                Generator::new(config, stats, &device, args.seed)?
            }
        };
        if let Some(n) = args.text_tokens
            && n != generator.config().text_tokens
        {
            generator = generator
                .with_text_tokens(n, args.seed)
                .context("--text-tokens")?;
        }
        generator
            .model
            .set_training_choices(|c| apply_training_choices(&args, c))
            .context(
                "--joint-velocity-weight / --joint-acceleration-weight / --smoothness-space / \
                 --cond-dropout / --time-sampling / --text-noise / --token-dropout",
            )?;
        let mut trainer =
            FlowTrainer::with_backend(generator, args.learning_rate, args.seed, backend)?;
        if let Some(decay) = args.ema_decay {
            trainer.average_weights(decay)?;
        }
        trainer
    };
    let captions = CaptionRows::embed_with(&dir, &train, trainer.generator().config().text_tokens)?;
    let max_frames = trainer.generator().config().max_frames;
    // Normalised once; a window longer than the model's is cut to its first `max_frames` frames.
    let frames: Vec<Vec<Frame>> = train
        .iter()
        .map(|i| {
            let mut m = corpus.motion(i);
            m.data.truncate(max_frames);
            trainer.generator().stats.normalize(&m)
        })
        .collect();
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let revision = super::train::git_revision();
    let start = trainer.steps();
    let mut log = LossLog::open(&args.out, args.batch, TrainRate::ClipsPerS)?;
    let bar = step_bar("generator", args.steps, start, args.json);
    let clock = std::time::Instant::now();
    let mut last_loss = f64::NAN;
    for step in start..args.steps {
        // A batch is a function of the seed and the step, so a resumed run draws what it would have.
        let mut noise = Noise::fork(trainer.seed() ^ 0xB47C, step as u64);
        let batch: Vec<FlowExample> = (0..args.batch)
            .map(|_| {
                let k = noise.below(train.len());
                let row = captions.pick(k, &mut noise);
                FlowExample {
                    frames: frames[k].clone(),
                    text: captions.pooled(row).to_vec(),
                    tokens: captions.tokens(row).to_vec(),
                }
            })
            .collect();
        log.add(step, trainer.train_step(&batch)?)?;
        let done = step + 1;
        if done % args.save_every == 0 || done == args.steps {
            trainer.save(&args.out, &command, Some(&revision))?;
            last_loss = log.record(done)?;
            bar.set_message(format!("{last_loss:.3}"));
        }
        bar.set_position(done as u64);
    }
    bar.finish_and_clear();
    if !args.out.exists() {
        trainer.save(&args.out, &command, Some(&revision))?;
    }
    super::loss_log::finish(
        &log,
        &args.out,
        "generator",
        "flow-matching loss",
        trainer.steps(),
        train.len(),
        last_loss,
        clock.elapsed().as_secs_f64(),
        trainer.backend(),
        args.json,
    )
}

fn solver(name: &str) -> anyhow::Result<Solver> {
    match name {
        "euler" => Ok(Solver::Euler),
        "heun" => Ok(Solver::Heun),
        other => bail!("--solver {other}: expected euler or heun"),
    }
}

/// The sampling flags as the generator's options.
pub(crate) fn sample_options(args: &SamplingArgs) -> anyhow::Result<SampleOptions> {
    anyhow::ensure!(args.steps >= 1, "--steps: must be positive");
    Ok(SampleOptions {
        steps: args.steps,
        solver: solver(&args.solver)?,
        guidance: args.guidance,
        guidance_interval: args.guidance_interval,
        hold_joint_limits: args.joint_limits == JointLimits::Hold,
        smoothing_frames: args.smooth_frames,
        seed: args.seed,
    })
}

/// Writes a generated motion in the format its extension names.
pub(crate) fn write_motion(
    motion: &Motion38,
    path: &Path,
    meta: &[(&str, String)],
) -> anyhow::Result<()> {
    let clip = rep38::decode(motion)?;
    super::pictures::check_motion_out(path)?;
    match super::pictures::extension(path).as_str() {
        "npz" => formats::write_mjlab_npz(&clip, path)?,
        "csv" => formats::write_lafan1_csv(&clip, path)?,
        "mcap" => {
            let meta = meta
                .iter()
                .map(|(k, v)| ((*k).to_owned(), v.clone()))
                .collect();
            formats::write_mcap(&clip, path, "generated", &meta)?;
        }
        _ => {
            let text = meta
                .iter()
                .find(|(k, _)| *k == "text")
                .map_or("generated", |(_, v)| v.as_str());
            super::pictures::write_pictures(&clip, &format!("\"{text}\""), path, true)?;
        }
    }
    Ok(())
}

pub fn generate(args: GenerateArgs) -> anyhow::Result<()> {
    let options = sample_options(&args.sampling)?;
    anyhow::ensure!(!args.text.trim().is_empty(), "the text is empty");
    for out in &args.out {
        super::pictures::check_motion_out(out)?;
    }
    let ckpt = match &args.ckpt {
        Some(p) => p.clone(),
        None => default_generator()?,
    };
    let device = gentrack_policy::candle_device();
    let generator = Generator::load(&ckpt, &device)
        .with_context(|| format!("loading the generator {}", ckpt.display()))?;
    let max = generator.config().max_frames;
    let frames = (args.seconds * gentrack_robot::constants::MOTION_FPS).round() as usize + 1;
    if args.seconds.is_nan() || args.seconds <= 0.0 || frames > max {
        bail!(
            "--seconds {}: must be above 0 and at most {:.2} s (this generator's {max} frames)",
            args.seconds,
            (max - 1) as f64 / gentrack_robot::constants::MOTION_FPS
        );
    }
    let (pooled, mut tokens) = gentrack_text::SentenceEncoder::load()?
        .encode_with_tokens(&[args.text.as_str()])?
        .remove(0);
    if generator.config().text_tokens == 0 {
        tokens.clear();
    }
    let text = [PromptEmbedding { pooled, tokens }];
    let clock = std::time::Instant::now();
    let mut motion = generator
        .sample(&text, &[frames], &options)?
        .pop()
        .expect("one motion per text");
    let settle = args.sampling.ground == crate::cli::Ground::Settle;
    if settle {
        motion = gentrack_motion::contact::settle_on_ground(
            &motion,
            gentrack_motion::g1_model()?,
            gentrack_motion::g1()?,
        )?;
    }
    let generate_ms = clock.elapsed().as_secs_f64() * 1e3;
    let reasons = gentrack_motion::validity::check_motion38(
        &motion,
        gentrack_motion::g1()?,
        &gentrack_motion::ValidityConfig::default(),
    );
    let meta = [
        ("text", args.text.clone()),
        ("seed", options.seed.to_string()),
        ("generator", ckpt.display().to_string()),
    ];
    for out in &args.out {
        write_motion(&motion, out, &meta)?;
    }
    let report = serde_json::json!({
        "text": args.text,
        "frames": motion.data.len(),
        "seconds": (motion.data.len() - 1) as f64 / gentrack_robot::constants::MOTION_FPS,
        "seed": options.seed,
        "steps": options.steps,
        "hold_joint_limits": options.hold_joint_limits,
        "smoothing_frames": options.smoothing_frames,
        "settle_on_ground": settle,
        "generate_ms": generate_ms,
        "valid": reasons.is_empty(),
        "admitted": gentrack_motion::validity::admits(&reasons),
        "reasons": reasons.iter().map(|r| r.to_string()).collect::<Vec<_>>(),
        "out": args.out.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
    });
    if args.json {
        println!("{report}");
    } else {
        for out in &args.out {
            eprintln!("wrote {}", out.display());
        }
        println!(
            "{} frames in {generate_ms:.0} ms; {}",
            motion.data.len(),
            if reasons.is_empty() {
                "valid".to_owned()
            } else if gentrack_motion::validity::admits(&reasons) {
                format!(
                    "admissible to the tracker's pool, but implausible: {}",
                    report["reasons"]
                )
            } else {
                format!("invalid: {}", report["reasons"])
            }
        );
    }
    Ok(())
}
