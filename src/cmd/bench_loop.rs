//! `gentrack bench loop`: where a round's time goes. Runs a loop config to its end in a set and
//! folder of its own (`<out>-run/`, with `<out>-run.toml`: a config that `extends` the named one,
//! so the budgets are the same), then
//! reads the coordinator's round records (wall time per phase, the actors' working share from
//! their heartbeats' busy seconds) and the generator-learner's (its own sampling and update
//! times): candidates sampled per second of sampling, execution jobs per second of execution.
//! Two targets are checked and reported as ratios: actors busy at least 90 % of a round, and the
//! generator's sampling and update under a fifth of it, both as the time the round waited on
//! the generator (what the schedule exposes) and as the generator's own compute time.

use anyhow::Context;
use gentrack_records::{GeneratorRound, RoundRecord};
use serde_json::json;

use crate::cli::BenchLoopArgs;

use gentrack_coordinator::{GENERATOR_PHASES, ROUND_PHASES as PHASES};

/// The targets (section 7): actors busy at least this share of a round, and the
/// generator's sampling and update at most this share of it.
const ACTOR_BUSY_TARGET: f64 = 0.9;
const GENERATOR_SHARE_TARGET: f64 = 0.2;

pub fn run(args: BenchLoopArgs) -> anyhow::Result<()> {
    let base = std::fs::canonicalize(&args.config)
        .with_context(|| format!("{}", args.config.display()))?;
    let run_dir = std::path::PathBuf::from(format!("{}-run", args.out.display()));
    if let Some(parent) = args.out.parent() {
        std::fs::create_dir_all(parent)?;
    }
    // A finished run would resume to nothing: the bench always measures a fresh one.
    if run_dir.exists() {
        std::fs::remove_dir_all(&run_dir)
            .with_context(|| format!("clearing {}", run_dir.display()))?;
    }
    // Beside the run folder, not the report: it names this machine's absolute paths.
    let derived = std::path::PathBuf::from(format!("{}-run.toml", args.out.display()));
    let set_name = format!("bench-loop-{}", std::process::id());
    let text = match args.tracker_steps_per_round {
        None => format!(
            "# Written by `gentrack bench loop`: {} in the bench's own set and folder.\nextends = \"{}\"\n\n[set]\nname = \"{set_name}\"\nrun_dir = \"{}\"\n",
            args.config.display(),
            base.display(),
            run_dir.display()
        ),
        // Another tracker budget is another experiment, which `extends` refuses: the whole
        // config, written out with the new budget.
        Some(steps) => {
            let mut config = gentrack_node::SetConfig::load(&base)?;
            let lp = config
                .cotrain
                .as_mut()
                .with_context(|| format!("{}: not a loop config", args.config.display()))?;
            lp.tracker_env_steps_per_round = steps;
            config.tracker.budget_env_steps = lp.rounds as usize * steps;
            config.set.name = set_name;
            config.set.run_dir = run_dir.clone();
            format!(
                "# Written by `gentrack bench loop --tracker-steps-per-round {steps}`: {} with that tracker budget, in the bench's own set and folder.\n{}",
                args.config.display(),
                config.to_toml()?
            )
        }
    };
    gentrack_atomic::write_bytes(&derived, text.as_bytes())?;
    let clock = std::time::Instant::now();
    let (config, summary) = super::launch::run_loop_set(&derived, args.actors)?;
    let wall_s = clock.elapsed().as_secs_f64();
    let rounds: Vec<&RoundRecord> = summary.rounds.iter().filter(|r| r.round > 0).collect();
    anyhow::ensure!(
        !rounds.is_empty(),
        "the run recorded no rounds: {summary:?}"
    );
    let lp = config.cotrain.as_ref().expect("a loop config");
    let generator: Vec<GeneratorRound> =
        gentrack_records::read_lines(&gentrack_generator_learner::metrics_path(&config))?;
    let mut rows = Vec::new();
    for r in rounds {
        let t = |k: &str| r.phase(k);
        let total = r.wall_s;
        let g = generator
            .iter()
            .find(|g| g.round == r.round)
            .with_context(|| format!("no generator record of round {}", r.round))?;
        let (g_sampling, g_update) = (g.sampling_s, g.update_s);
        let sampled = (lp.prompts_per_round * lp.candidates + lp.validation_prompts) as f64;
        let jobs = r.candidates_executed.unwrap_or(0) as f64;
        let waited: f64 = GENERATOR_PHASES.iter().map(|k| t(k)).sum();
        let mut row = json!({
            "round": r.round,
            "round_s": total,
            "generator_sampling_s": g_sampling,
            "generator_update_compute_s": g_update,
            "candidates_per_s": sampled / g_sampling.max(1e-9),
            "jobs_per_s": jobs / t("execution").max(1e-9),
            "actor_busy_share": r.actor_busy,
            "actor_busy_tracker_update_share": r.actor_busy_phase.get("tracker_update"),
            "generator_wait_share": waited / total.max(1e-9),
            "generator_compute_share": (g_sampling + g_update) / total.max(1e-9),
        });
        for k in PHASES {
            row[format!("{k}_s")] = json!(t(k));
        }
        rows.push(row);
    }
    let mean = |k: &str| rows.iter().filter_map(|r| r[k].as_f64()).sum::<f64>() / rows.len() as f64;
    let busy = mean("actor_busy_share");
    let busy_training = mean("actor_busy_tracker_update_share");
    let waited = mean("generator_wait_share");
    let compute = mean("generator_compute_share");
    let report = json!({
        "config": args.config.display().to_string(),
        "actors": summary.actors,
        "rounds": rows,
        "wall_s": wall_s,
        "mean_round_s": mean("round_s"),
        "candidates_per_s": mean("candidates_per_s"),
        "jobs_per_s": mean("jobs_per_s"),
        "actor_busy_share": busy,
        "actor_busy_target": ACTOR_BUSY_TARGET,
        "actor_busy_ratio_to_target": busy / ACTOR_BUSY_TARGET,
        "actor_busy_tracker_update_share": busy_training,
        "generator_wait_share": waited,
        "generator_compute_share": compute,
        "generator_share_target": GENERATOR_SHARE_TARGET,
        "generator_wait_ratio_to_target": waited / GENERATOR_SHARE_TARGET,
        "generator_compute_ratio_to_target": compute / GENERATOR_SHARE_TARGET,
        "run_dir": run_dir.display().to_string(),
    });
    let mut md = format!(
        "# `gentrack bench loop --config {}`\n\n{} actors, {} rounds of {} prompts x {} candidates ({} s each), {} tracker steps a round; {:.0} s in all.\n\nThe round's steps (s): the waits on the generator-learner (sampling, pooling, generator update) and the actors' work (execution, tracker update, validation); then the generator-learner's own times, which overlap the tracker update.\n\n| round | sampling wait | execution | pooling | tracker update | validation | generator wait | round (s) | G sampling (s) | G update (s) | candidates/s | jobs/s | actors busy | actors busy in tracker update | round waits on G | G compute / round |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        args.config.display(),
        summary.actors,
        rows.len(),
        lp.prompts_per_round,
        lp.candidates,
        lp.seconds,
        lp.tracker_env_steps_per_round,
        wall_s
    );
    for r in &rows {
        let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        md += &format!(
            "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.0} % | {:.0} % | {:.0} % | {:.0} % |\n",
            r["round"],
            f("sampling_s"),
            f("execution_s"),
            f("pooling_s"),
            f("tracker_update_s"),
            f("validation_s"),
            f("generator_update_s"),
            f("round_s"),
            f("generator_sampling_s"),
            f("generator_update_compute_s"),
            f("candidates_per_s"),
            f("jobs_per_s"),
            100.0 * f("actor_busy_share"),
            100.0 * f("actor_busy_tracker_update_share"),
            100.0 * f("generator_wait_share"),
            100.0 * f("generator_compute_share"),
        );
    }
    md += &format!(
        "\nTargets: actors busy {:.0} % of a round against at least {:.0} % (ratio {:.2}; {:.0} % within the tracker update, where they wait only on the tracker-learner's flow control); the round waits on the generator {:.0} % of its time (ratio {:.2} to the {:.0} % target, lower is better), and the generator's sampling and update take {:.0} % of a round's wall time in compute (ratio {:.2}).\n",
        100.0 * busy,
        100.0 * ACTOR_BUSY_TARGET,
        busy / ACTOR_BUSY_TARGET,
        100.0 * busy_training,
        100.0 * waited,
        waited / GENERATOR_SHARE_TARGET,
        100.0 * GENERATOR_SHARE_TARGET,
        100.0 * compute,
        compute / GENERATOR_SHARE_TARGET
    );
    gentrack_atomic::write_bytes(
        std::path::Path::new(&format!("{}.md", args.out.display())),
        md.as_bytes(),
    )?;
    gentrack_atomic::write_bytes(
        std::path::Path::new(&format!("{}.json", args.out.display())),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    if args.json {
        println!("{report}");
    } else {
        print!("{md}");
    }
    Ok(())
}
