//! `gentrack corpus`: build the generator's corpus and its prompt suite, report statistics, and
//! split a suite by what its test motions hold out.

use std::path::PathBuf;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use gentrack_compose::Composer;
use gentrack_corpus::{Corpus, CorpusConfig, HeldOut, RegistryCaptions, Role};
use gentrack_splits::SplitSet;

use crate::cli::{CorpusBuildArgs, CorpusStatsArgs, CorpusSuiteArgs};

pub(crate) fn default_dir() -> anyhow::Result<PathBuf> {
    Ok(gentrack_assets::project_root()?.join("data").join("corpus"))
}

pub fn build(args: CorpusBuildArgs) -> anyhow::Result<()> {
    let library = super::motions::open(&args.library)?;
    if library.is_empty() {
        anyhow::bail!(
            "library {} is empty: run `gentrack motions import --registry` first",
            library.root().display()
        );
    }
    let out = match args.out {
        Some(p) => p,
        None => default_dir()?,
    };
    let captions = RegistryCaptions::committed()?;
    let splits = SplitSet::committed()?;
    let composer = Composer::new(gentrack_motion::g1_model()?);
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(args.procedural).with_style(
            ProgressStyle::with_template("composing {bar:30} {pos}/{len} {eta}")
                .expect("valid template"),
        )
    };
    let clock = std::time::Instant::now();
    let config = CorpusConfig {
        seed: args.seed,
        procedural: args.procedural,
    };
    let corpus = Corpus::build(
        &library,
        &captions,
        &splits,
        &composer,
        config,
        threads,
        &|done| bar.set_position(done),
    )?;
    bar.finish_and_clear();
    let build_s = clock.elapsed().as_secs_f64();
    corpus
        .save(&out)
        .with_context(|| format!("writing the corpus to {}", out.display()))?;
    let suite = corpus.suite(args.seed);
    let suite_path = args.suite.unwrap_or_else(|| out.join("suite.txt"));
    let mut text = suite.join("\n");
    text.push('\n');
    gentrack_atomic::write_bytes(&suite_path, text.as_bytes())
        .with_context(|| format!("writing {}", suite_path.display()))?;
    let wild_path = args.wild.unwrap_or_else(|| out.join("wild.toml"));
    let wild = corpus.wild_split()?;
    let header = format!(
        "The Wild split (the paper's Wild-G1 analogue): {} motions of compositions the generator's corpus\n\
         holds out, one per composition. Evaluation-only: no training pool holds these motions or their compositions.\n\
         Made by `gentrack corpus build` (seed {}, {} procedural motions); the motions are the corpus's,\n\
         so `gentrack eval tracker` needs that corpus built. Hashes: see crates/motion/splits.",
        wild.corpus.len(),
        args.seed,
        args.procedural
    );
    gentrack_atomic::write_bytes(&wild_path, wild.to_manifest(&header).as_bytes())
        .with_context(|| format!("writing {}", wild_path.display()))?;
    let pool_path =
        wild_path.with_file_name(format!("{}.toml", gentrack_corpus::TRACKER_POOL_SPLIT));
    let base = gentrack_splits::SplitSet::committed()?;
    let pool = corpus.tracker_pool(base.training_pool("base")?)?;
    let header = format!(
        "The tracker's wider training pool: the base pool's {} clips and {} procedural training motions of\n\
         the generator's corpus (the first by index; weight {} each), as references only. No motion's\n\
         composition is held out (the Wild split's compositions are), nor its phrasing. Made by\n\
         `gentrack corpus build` (seed {}, {} procedural motions); training on it needs that corpus built.",
        pool.clips.len(),
        pool.corpus.len(),
        gentrack_corpus::TRACKER_POOL_WEIGHT,
        args.seed,
        args.procedural
    );
    gentrack_atomic::write_bytes(&pool_path, pool.to_manifest(&header).as_bytes())
        .with_context(|| format!("writing {}", pool_path.display()))?;
    // Beside the corpus only: a manifest of assets/splits would be a training pool.
    let validation_path = out.join(format!(
        "{}.toml",
        gentrack_corpus::TRACKER_VALIDATION_SPLIT
    ));
    let validation = corpus.tracker_validation()?;
    let header = format!(
        "The tracker's validation references: {} procedural training motions of the corpus after the wider\n\
         pool's, in no training pool and no test split; where trackers are compared and chosen\n\
         (`gentrack eval tracker --split {}`). Made by `gentrack corpus build`.",
        validation.corpus.len(),
        validation_path.display()
    );
    gentrack_atomic::write_bytes(&validation_path, validation.to_manifest(&header).as_bytes())
        .with_context(|| format!("writing {}", validation_path.display()))?;
    let stats = corpus.stats();
    if args.json {
        let mut v = serde_json::to_value(&stats)?;
        v["out"] = serde_json::json!(out.display().to_string());
        v["suite"] = serde_json::json!(suite_path.display().to_string());
        v["suite_prompts"] = serde_json::json!(suite.len());
        v["wild_split"] = serde_json::json!(wild_path.display().to_string());
        v["wild_clips"] = serde_json::json!(wild.corpus.len());
        v["tracker_pool"] = serde_json::json!(pool_path.display().to_string());
        v["tracker_validation"] = serde_json::json!(validation_path.display().to_string());
        v["build_s"] = serde_json::json!(build_s);
        println!("{v}");
    } else {
        print_stats(&stats);
        println!(
            "wrote {}, {} prompts to {}, the Wild split ({} motions) to {} and the tracker's wider pool to {} in {build_s:.0} s",
            out.display(),
            suite.len(),
            suite_path.display(),
            wild.corpus.len(),
            wild_path.display(),
            pool_path.display()
        );
    }
    Ok(())
}

fn print_stats(s: &gentrack_corpus::CorpusStats) {
    println!("| | |\n|---|---|");
    println!(
        "| motions (train / test) | {} ({} / {}) |",
        s.motions, s.train_motions, s.test_motions
    );
    println!(
        "| registry windows / procedural motions | {} / {} |",
        s.registry_windows, s.procedural_motions
    );
    println!("| hours | {:.2} |", s.hours);
    println!(
        "| captions (hand-written) | {} ({}) |",
        s.captions, s.hand_written_captions
    );
    println!(
        "| distinct actions / compositions | {} / {} |",
        s.distinct_actions, s.distinct_compositions
    );
    println!("| words (vocabulary) | {} ({}) |", s.words, s.vocabulary);
}

pub fn stats(args: CorpusStatsArgs) -> anyhow::Result<()> {
    let dir = match args.corpus {
        Some(p) => p,
        None => default_dir()?,
    };
    let corpus = Corpus::load(&dir)?;
    let stats = corpus.stats();
    if args.json {
        println!("{}", serde_json::to_string(&stats)?);
    } else {
        print_stats(&stats);
    }
    Ok(())
}

/// The suite's prompts whose test motion (the first test item with the prompt as a caption, as
/// `eval generator` finds the ground truth) holds out `args.held_out`; a prompt that is no test
/// item's caption is refused, naming its line.
pub fn suite(args: CorpusSuiteArgs) -> anyhow::Result<()> {
    let dir = match args.corpus {
        Some(p) => p,
        None => default_dir()?,
    };
    let corpus = Corpus::load(&dir)?;
    let path = match args.suite {
        Some(p) => p,
        None => gentrack_assets::project_root()?.join(gentrack_eval::generator::SUITE),
    };
    let prompts = gentrack_eval::generator::read_suite(&path)?;
    let item_of = gentrack_corpus::first_item_by_caption(corpus.items_of(Role::Test));
    let want = HeldOut::from(args.held_out);
    let mut kept = Vec::new();
    for (line, prompt) in prompts.iter().enumerate() {
        let item = item_of.get(prompt.as_str()).with_context(|| {
            format!(
                "{}: prompt {} ({prompt:?}) is the caption of no test item of the corpus at {}",
                path.display(),
                line + 1,
                dir.display()
            )
        })?;
        if item.held_out() == Some(want) {
            kept.push(prompt.as_str());
        }
    }
    anyhow::ensure!(
        !kept.is_empty(),
        "{}: no prompt's test motion holds out a {want:?}",
        path.display()
    );
    let mut text = kept.join("\n");
    text.push('\n');
    gentrack_atomic::write_bytes(&args.out, text.as_bytes())
        .with_context(|| format!("writing {}", args.out.display()))?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "suite": path.display().to_string(),
                "held_out": want,
                "prompts": prompts.len(),
                "kept_prompts": kept.len(),
                "out": args.out.display().to_string(),
            })
        );
    } else {
        println!(
            "{} of {} prompts of {} hold out a {want:?}: {}",
            kept.len(),
            prompts.len(),
            path.display(),
            args.out.display()
        );
    }
    Ok(())
}
