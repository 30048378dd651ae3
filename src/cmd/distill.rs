//! `gentrack train distill`: a tracker learned from a teacher by DAgger, resumable, with metrics
//! and curves (`gentrack_distill`).

use anyhow::Context;
use gentrack_distill::{DistillSettings, Distiller};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use crate::cli::TrainDistillArgs;

pub fn run(args: TrainDistillArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.budget > 0,
        "--budget: must be at least 1 environment step"
    );
    anyhow::ensure!(
        args.actor_layout != gentrack_tracking::ActorLayout::Holosoma,
        "--actor-layout: the student observes in one of the project's own layouts \
         (lookahead, lookahead-lin-vel)"
    );
    for (flag, v) in [
        ("--steps-per-env", args.steps_per_env),
        ("--updates", args.updates),
        ("--minibatch", args.minibatch),
        ("--buffer-iterations", args.buffer_iterations),
    ] {
        anyhow::ensure!(v > 0, "{flag}: must be at least 1");
    }
    for (flag, v) in [
        ("--learning-rate", args.learning_rate),
        ("--student-std", args.student_std),
    ] {
        anyhow::ensure!(
            v.is_finite() && v > 0.0,
            "{flag}: must be positive, got {v}"
        );
    }
    anyhow::ensure!(
        args.teacher.exists(),
        "--teacher {}: no such checkpoint (`gentrack tracker import --out {}` makes the released one)",
        args.teacher.display(),
        args.teacher.display()
    );
    let setup = super::train::training_setup(
        &args.pool,
        &args.library,
        args.robots,
        args.seed,
        &args.engine,
        args.threads,
    )?;
    let mut net = args.actor_layout.spec_net();
    if let Some(h) = &args.hidden {
        net.hidden = h.clone();
    }
    let settings = DistillSettings {
        budget_env_steps: args.budget,
        seed: args.seed,
        save_every: args.save_every,
        net,
        layout: gentrack_tracking::TrackerLayout {
            actor: args.actor_layout,
            action: args.action_mode,
        },
        steps_per_env: args.steps_per_env,
        learning_rate: args.learning_rate,
        updates: args.updates,
        minibatch: args.minibatch,
        buffer_iterations: args.buffer_iterations,
        beta_iterations: args.beta_iterations,
        student_std: args.student_std,
        ..DistillSettings::default()
    };
    let provenance = setup.provenance(args.robots)?;
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let mut run =
        Distiller::new_or_resume(&args.out, &args.teacher, setup.env, settings, provenance)?;
    let resumed = run.iterations;
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(args.budget as u64).with_style(
            ProgressStyle::with_template(
                "distill [{bar:40}] {pos}/{len} env steps {per_sec} eta {eta} {msg}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        )
    };
    bar.set_position(run.env_steps as u64);
    while !run.done() {
        let r = run.iterate()?;
        bar.set_message(format!(
            "it {} beta {:.2} mse {:.4} (new states {:.4}) len {} falls {}",
            r.iteration,
            r.beta,
            r.loss,
            r.fresh_loss,
            r.mean_episode_length
                .map_or("-".into(), |v| format!("{v:.0}")),
            r.falls
        ));
        bar.set_position(run.env_steps as u64);
    }
    run.save()?;
    bar.finish_and_clear();
    let (curves, with_text) =
        gentrack_report::training::distillation_curves(&run.history, &args.out)?;
    if !with_text {
        eprintln!(
            "warning: no TrueType font found ({}): {} has no text",
            gentrack_plot::FONT_CANDIDATES.join(", "),
            curves.display()
        );
    }
    let report = json!({
        "checkpoint": args.out,
        "metrics": run.metrics_path(),
        "curves_png": curves,
        "resumed_at_iteration": resumed,
        "iterations": run.iterations,
        "env_steps": run.env_steps,
        "actor_layout": run.env.layout().actor,
        "action_mode": run.env.layout().action,
        "last": run.history.last(),
    });
    if args.json {
        super::print_json(&report);
    } else {
        println!(
            "distilled {} iterations ({} env steps, resumed at {resumed}); checkpoint {}, metrics {}, curves {}",
            run.iterations,
            run.env_steps,
            args.out.display(),
            run.metrics_path().display(),
            curves.display()
        );
    }
    Ok(())
}
