//! `gentrack eval tracker`: a controller on frozen splits, measured as the paper's protocol says.

use std::path::Path;

use anyhow::Context;
use gentrack_engines::{EngineKind, EngineSpec};
use gentrack_eval::{Controller, External, HoldReference, load_cases};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::SimConfig;
use gentrack_splits::{Split, SplitSet};
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::EvalTrackerArgs;

pub fn tracker(args: EvalTrackerArgs) -> anyhow::Result<()> {
    let report = tracker_report(&args)?;
    if args.json {
        super::print_json(&serde_json::to_value(&report)?);
        return Ok(());
    }
    print!("{}", report.markdown());
    if !report.skipped.is_empty() {
        println!(
            "\nskipped {} case(s) this controller cannot run: {}",
            report.skipped.len(),
            report.skipped.join(", ")
        );
    }
    println!("\nper case (diagnostics apart from the table: completion, mean joint error):");
    for c in &report.cases {
        println!(
            "  {:<18} {:<48} {:>5} frames  {}  MPJPE {:>6.1} mm  E_g {:>7.1} mm  completion {:>5.1} %  joints {:.3} rad",
            c.split,
            c.id,
            c.metrics.frames,
            if c.metrics.fell { "FELL" } else { "ok  " },
            c.metrics.mpjpe_mm(),
            c.metrics.e_g_mm(),
            100.0 * c.completion,
            c.joint_error_rad
        );
    }
    Ok(())
}

/// The evaluation `gentrack eval tracker` prints: run, and written to `args.out` when given.
pub fn tracker_report(args: &EvalTrackerArgs) -> anyhow::Result<gentrack_eval::Report> {
    let set = SplitSet::committed()?;
    let loaded: Vec<Split>;
    let splits: Vec<&Split> = if args.split.is_empty() {
        set.test_splits().collect()
    } else {
        loaded = args
            .split
            .iter()
            .map(|s| {
                if s.ends_with(".toml") {
                    Ok(Split::load(Path::new(s))?)
                } else {
                    Ok(set.get(s)?.clone())
                }
            })
            .collect::<anyhow::Result<_>>()?;
        loaded.iter().collect()
    };
    let library = super::motions::open(&args.library)?;
    let model = Model::load_g1()?;
    let kin = Kinematics::new(&model);
    // The dance split's reference is the released policy's baked clip: loaded when a split
    // names it, whoever tracks.
    let mut policy = None;
    let external = match (args.ckpt.is_some(), args.controller.as_str()) {
        (false, "external") => Some((
            gentrack_extpolicy::ExternalPolicy::load_dance()?,
            "holosoma PPO policy (external)",
        )),
        (false, "external-fastsac") => Some((
            gentrack_extpolicy::ExternalPolicy::load_fastsac()?,
            "holosoma FastSAC policy (external)",
        )),
        _ => None,
    };
    let corpus = if splits.iter().any(|s| !s.corpus.is_empty()) {
        Some(
            super::loss_log::load_corpus(&args.corpus)
                .context("the Wild split's motions are the generator corpus's")?
                .1,
        )
    } else {
        None
    };
    let cases = load_cases(&splits, &library, &mut policy, corpus.as_ref(), &kin).context(
        "loading the splits' references (the library needs `gentrack motions import --registry`)",
    )?;
    let mut pd = HoldReference::default();
    let mut runner;
    let mut tracker;
    let controller: &mut dyn Controller = match args.controller.as_str() {
        _ if args.ckpt.is_some() => {
            tracker = gentrack_eval::Tracker::load(args.ckpt.as_deref().expect("checked"), &model)?;
            &mut tracker
        }
        "pd" => &mut pd,
        "untrained" => {
            // T_0 before its first update: the networks `train tracker` starts from for this seed.
            // Evaluation acts on the mean, so the initial deviation does not matter.
            let policy = gentrack_policy::ActorCritic::new(
                gentrack_tracking::train::spec_net(),
                &gentrack_policy::candle_device(),
                args.seed,
            )?;
            tracker = gentrack_eval::Tracker::new(
                policy,
                gentrack_tracking::ActorLayout::Lookahead,
                &format!("untrained (seed {})", args.seed),
                &model,
            );
            &mut tracker
        }
        "external" | "external-fastsac" => {
            let (p, label) = external.as_ref().expect("loaded above");
            runner = External::new(p, label, &model);
            &mut runner
        }
        other => {
            anyhow::bail!(
                "--controller: unknown controller `{other}` (pd, external, external-fastsac or untrained)"
            )
        }
    };
    let kind: EngineKind = args.engine.parse()?;
    let mut engine = EngineSpec::new(kind, SimConfig::default()).build(&model)?;

    let runnable = cases.iter().filter(|c| controller.accepts(c)).count();
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(runnable as u64).with_style(
            ProgressStyle::with_template("eval [{bar:40}] {pos}/{len} {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        )
    };
    let report = gentrack_eval::evaluate(engine.as_mut(), &model, controller, &cases, &mut |r| {
        bar.set_message(r.id.clone());
        bar.inc(1);
    })?;
    bar.finish_and_clear();

    if let Some(out) = &args.out {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        report.write_recordings(out)?;
        gentrack_atomic::write_bytes(&out.join("report.md"), report.markdown().as_bytes())?;
        gentrack_atomic::write_bytes(
            &out.join("report.json"),
            serde_json::to_string_pretty(&serde_json::to_value(&report)?)?.as_bytes(),
        )?;
    }
    Ok(report)
}
