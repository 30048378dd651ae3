//! `gentrack train tmr`: contrastive training of the TMR-G1 evaluator on the corpus's training
//! split only, resumable, with a metrics file and a loss curve beside the checkpoint.

use gentrack_corpus::Role;
use gentrack_motion::Motion38;
use gentrack_rng::Noise;
use gentrack_tmr::{FrameStats, TmrConfig, TmrTrainer};

use super::loss_log::{CaptionRows, LossLog, step_bar};
use crate::cli::TrainTmrArgs;
use gentrack_records::TrainRate;

pub fn run(args: TrainTmrArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.batch >= 2,
        "--batch: a contrastive batch needs at least 2 pairs"
    );
    anyhow::ensure!(args.save_every > 0, "--save-every: must be positive");
    let (dir, corpus) = super::loss_log::load_corpus(&args.corpus)?;
    let train: Vec<&gentrack_corpus::Item> = corpus.items_of(Role::Train).collect();
    anyhow::ensure!(
        train.len() >= args.batch,
        "{}: {} training items, fewer than one batch",
        dir.display(),
        train.len()
    );
    let motions: Vec<Motion38> = train.iter().map(|i| corpus.motion(i)).collect();
    let captions = CaptionRows::embed(&dir, &train)?;

    let device = gentrack_policy::candle_device();
    let backend = args
        .update
        .unwrap_or_else(|| gentrack_policy::Backend::for_device(&device));
    let mut trainer = if args.out.exists() {
        TmrTrainer::resume_with(&args.out, &device, backend)?
    } else {
        let config = TmrConfig {
            d_model: args.d_model,
            layers: args.layers,
            patch: args.patch,
            ff_dim: 4 * args.d_model,
            ..TmrConfig::default()
        };
        TmrTrainer::with_backend(
            config,
            FrameStats::from_motions(&motions)?,
            args.seed,
            &device,
            backend,
        )?
    };
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let start = trainer.steps();
    let mut log = LossLog::open(&args.out, args.batch, TrainRate::PairsPerS)?;
    let bar = step_bar("tmr", args.steps, start, args.json);
    let clock = std::time::Instant::now();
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
            .map(|&k| captions.pooled(captions.pick(k, &mut noise)))
            .collect();
        log.add(step, trainer.train_step(&batch_motions, &batch_texts)?)?;
        let done = step + 1;
        if done % args.save_every == 0 || done == args.steps {
            trainer.save(&args.out, &command)?;
            last_loss = log.record(done)?;
            bar.set_message(format!("{last_loss:.3}"));
        }
        bar.set_position(done as u64);
    }
    bar.finish_and_clear();
    if trainer.steps() == start && !args.out.exists() {
        trainer.save(&args.out, &command)?;
    }
    super::loss_log::finish(
        &log,
        &args.out,
        "TMR-G1",
        "InfoNCE loss",
        trainer.steps(),
        train.len(),
        last_loss,
        clock.elapsed().as_secs_f64(),
        trainer.backend(),
        args.json,
    )
}
