//! `gentrack train tracker`: PPO on a frozen training pool, resumable, with metrics and curves.

use std::collections::BTreeMap;

use anyhow::Context;
use gentrack_engines::EngineKind;
use gentrack_robot::Model;
use gentrack_splits::SplitSet;
use gentrack_tracking::TrackingEnv;
use gentrack_tracking::train::{CriticWarmup, TrainSettings, Trainer};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use crate::cli::TrainTrackerArgs;

pub(crate) fn git_revision() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        .unwrap_or_else(|| "unknown".into())
}

/// The environments of a training run: the pool's references from the library, on `robots`
/// robots of the chosen engine with `threads` physics threads.
pub(crate) struct TrainingSetup {
    pub env: TrackingEnv,
    pub pool: gentrack_splits::Split,
    pub engine: String,
}

impl TrainingSetup {
    /// What every checkpoint of a run on these environments records: the command, the pool
    /// and its entries' hashes (clips and corpus motions), the revision, the engine, the robots
    /// and the randomisation.
    pub(crate) fn provenance(&self, robots: usize) -> anyhow::Result<BTreeMap<String, String>> {
        let command: Vec<String> = std::env::args().collect();
        let hashes: Vec<String> = (self.pool.clips.iter().map(|c| (&c.id, &c.hash)))
            .chain(self.pool.corpus.iter().map(|c| (&c.id, &c.hash)))
            .map(|(id, hash)| format!("{id}={}", &hash[..16]))
            .collect();
        Ok(BTreeMap::from([
            ("command".to_owned(), command.join(" ")),
            ("pool".to_owned(), self.pool.name.clone()),
            ("pool_hashes".to_owned(), hashes.join(",")),
            ("git_revision".to_owned(), git_revision()),
            ("engine".to_owned(), self.engine.clone()),
            ("robots".to_owned(), robots.to_string()),
            (
                "randomization".to_owned(),
                serde_json::to_string(&gentrack_tracking::task::RANDOMIZATION)?,
            ),
        ]))
    }
}

pub(crate) fn training_setup(
    pool: &str,
    library: &crate::cli::LibraryArg,
    robots: usize,
    seed: u64,
    engine: &str,
    threads: Option<usize>,
) -> anyhow::Result<TrainingSetup> {
    anyhow::ensure!(robots > 0, "--robots: must be at least 1");
    let set = SplitSet::committed()?;
    let pool_split = set.training_pool(pool)?.clone();
    let library = super::motions::open(library)?;
    pool_split.verify(&library).context(
        "the training pool does not match the library (run `gentrack motions import --registry`)",
    )?;
    let model = Model::load_g1()?;
    let kind: EngineKind = engine.parse()?;
    let threads =
        threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    // A pool with corpus motions (the wider pool) reads them from the built corpus.
    let corpus = if pool_split.corpus.is_empty() {
        None
    } else {
        let dir = super::corpus::default_dir()?;
        Some(gentrack_corpus::Corpus::load(&dir).with_context(|| {
            format!(
                "pool `{pool}` names corpus motions: reading the corpus at {} (run `gentrack corpus build`)",
                dir.display()
            )
        })?)
    };
    let (env, engine) = gentrack_tracking::pool_env(
        &pool_split,
        &library,
        corpus.as_ref(),
        robots,
        kind,
        threads,
        &model,
        seed,
    )?;
    Ok(TrainingSetup {
        env,
        pool: pool_split,
        engine,
    })
}

pub fn tracker(args: TrainTrackerArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.budget > 0,
        "--budget: must be at least 1 environment step"
    );
    let setup = training_setup(
        &args.pool,
        &args.library,
        args.robots,
        args.seed,
        &args.engine,
        args.threads,
    )?;
    let provenance = setup.provenance(args.robots)?;
    let env = setup.env;

    let mut net = args.actor_layout.spec_net();
    if let Some(h) = &args.hidden {
        net.hidden = h.clone();
    }
    if let Some(std) = args.init_std {
        anyhow::ensure!(
            std.is_finite() && std > 0.0,
            "--init-std: must be positive, got {std}"
        );
        net.init_std = std;
    }
    let mut ppo = args.recipe.config();
    if let Some(lr) = args.learning_rate {
        anyhow::ensure!(
            lr.is_finite() && lr > 0.0,
            "--learning-rate: must be positive, got {lr}"
        );
        ppo.learning_rate = lr;
    }
    if let Some(e) = args.epochs {
        anyhow::ensure!(e > 0, "--epochs: must be at least 1");
        ppo.epochs = e;
    }
    if let Some(m) = args.minibatches {
        let batch = args.robots * ppo.steps_per_env;
        anyhow::ensure!(
            m > 0 && m <= batch,
            "--minibatches: must be between 1 and the batch ({batch}), got {m}"
        );
        ppo.minibatches = m;
    }
    anyhow::ensure!(
        !args.stop_after_warmup || args.critic_warmup,
        "--stop-after-warmup: needs --critic-warmup"
    );
    let settings = TrainSettings {
        budget_env_steps: args.budget,
        seed: args.seed,
        save_every: args.save_every,
        net,
        layout: gentrack_tracking::TrackerLayout {
            actor: args.actor_layout,
            action: args.action_mode,
        },
        actor_output_gain: args.actor_output_gain,
        ppo,
        fit_rates_to_std: !args.rates_at_spec_std,
        fit_init_rates_to_std: args.fit_init_rates_to_std,
        backend: args.update,
        init: args.init.clone(),
        critic_warmup: args.critic_warmup.then(CriticWarmup::default),
    };
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let mut trainer = Trainer::new_or_resume(&args.out, env, settings, provenance)?;
    let resumed = trainer.iterations;
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(args.budget as u64).with_style(
            ProgressStyle::with_template(
                "train [{bar:40}] {pos}/{len} env steps {per_sec} eta {eta} {msg}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        )
    };
    bar.set_position(trainer.env_steps as u64);
    let stopped = |t: &Trainer| args.stop_after_warmup && !t.warming_up();
    while !trainer.done() && !stopped(&trainer) {
        let r = trainer.iterate()?;
        bar.set_message(format!(
            "it {}{} return {} len {} kl {:.4} value loss {:.4}",
            r.iteration,
            if r.critic_warmup == Some(true) {
                " (critic warm-up)"
            } else {
                ""
            },
            r.ppo
                .mean_episode_return
                .map_or("-".into(), |v| format!("{v:.2}")),
            r.ppo
                .mean_episode_length
                .map_or("-".into(), |v| format!("{v:.0}")),
            r.ppo.kl,
            r.ppo.value_loss
        ));
        bar.set_position(trainer.env_steps as u64);
    }
    trainer.save()?;
    bar.finish_and_clear();
    let (curves, with_text) =
        gentrack_report::training::learning_curves(&trainer.history, &args.out)?;
    if !with_text {
        eprintln!(
            "warning: no TrueType font found ({}): {} has no text",
            gentrack_plot::FONT_CANDIDATES.join(", "),
            curves.display()
        );
    }
    let last = trainer.history.last();
    let report = json!({
        "checkpoint": args.out,
        "metrics": trainer.metrics_path(),
        "curves_png": curves,
        "resumed_at_iteration": resumed,
        "iterations": trainer.iterations,
        "env_steps": trainer.env_steps,
        "critic_warmup_iterations": trainer.warmup_iterations,
        "actor_layout": trainer.env.layout().actor,
        "action_mode": trainer.env.layout().action,
        "device": gentrack_policy::device_name(trainer.ppo.policy.device()),
        "update": trainer.ppo.backend(),
        "last": last,
    });
    if args.json {
        super::print_json(&report);
    } else {
        println!(
            "trained {} iterations ({} env steps, resumed at {resumed}); checkpoint {}, metrics {}, curves {}",
            trainer.iterations,
            trainer.env_steps,
            args.out.display(),
            trainer.metrics_path().display(),
            curves.display()
        );
    }
    Ok(())
}
