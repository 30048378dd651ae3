//! `gentrack eval generator`: a generator on a prompt suite beside the ground-truth test motions
//! and the nearest training clip (`gentrack_eval::generator` measures it).

use std::path::PathBuf;

use gentrack_eval::generator::{
    FRESH, GeneratorEvaluation, GeneratorReport, PromptSplit, SUITE, TMR, evaluate_generator,
};

use crate::cli::{EvalGeneratorArgs, GeneratorCurvesArgs};

/// The shipped tracker, as the project's files name it.
pub(crate) const T0: &str = "assets/tracker/t0.safetensors";
/// The judge that executes (`deploy/judge.sh`: T_0 v2 over the released T_0 on tracker
/// validation), what `eval generator` executes with by default.
pub(crate) const JUDGE: &str = "assets/tracker/t0v2.safetensors";

/// A file of the project (`rel` from its root).
pub(crate) fn asset(rel: &str) -> anyhow::Result<PathBuf> {
    Ok(gentrack_assets::project_root()?.join(rel))
}

pub fn run(args: EvalGeneratorArgs) -> anyhow::Result<()> {
    let report = evaluate(&args)?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.markdown());
    }
    Ok(())
}

/// The flags as the evaluation's settings (the shipped generator, suite, TMR-G1, corpus and
/// T_0 where a flag is absent).
fn settings(args: &EvalGeneratorArgs) -> anyhow::Result<GeneratorEvaluation> {
    anyhow::ensure!(
        args.prompts != Some(0),
        "--prompts: at least 1 (or leave it out for every prompt of the suite)"
    );
    let split: PromptSplit = args
        .split
        .parse()
        .map_err(|e| anyhow::anyhow!("--split {e}"))?;
    anyhow::ensure!(
        !matches!(
            split,
            PromptSplit::Validation | PromptSplit::ValidationWording
        ) || args.suite.is_none(),
        "--suite: the validation splits' prompts are the corpus's own; leave --suite out"
    );
    let or_asset = |flag: &Option<PathBuf>, rel: &str| match flag {
        Some(p) => Ok(p.clone()),
        None => asset(rel),
    };
    Ok(GeneratorEvaluation {
        generator: match &args.ckpt {
            Some(p) => p.clone(),
            None => super::generator::default_generator()?,
        },
        split,
        suite: or_asset(
            &args.suite,
            if split == PromptSplit::Fresh {
                FRESH
            } else {
                SUITE
            },
        )?,
        prompts: args.prompts,
        tmr: or_asset(&args.tmr, TMR)?,
        corpus: match &args.corpus {
            Some(p) => p.clone(),
            None => super::corpus::default_dir()?,
        },
        seconds: args.seconds,
        sample: super::generator::sample_options(&args.sampling)?,
        settle_on_ground: args.sampling.ground == crate::cli::Ground::Settle,
        execute: args.execute,
        tracker: or_asset(&args.tracker, JUDGE)?,
        engine: args.engine.parse()?,
        progress: !args.json,
    })
}

/// The evaluation `gentrack eval generator` prints, written to `args.out` (`report.json`,
/// `report.md`) when given.
pub fn evaluate(args: &EvalGeneratorArgs) -> anyhow::Result<GeneratorReport> {
    let report = evaluate_generator(&settings(args)?)?;
    if let Some(out) = &args.out {
        report.write(out)?;
    }
    Ok(report)
}

/// `gentrack eval generator-curves`: the points, grouped by run in the order first named.
pub fn curves(args: GeneratorCurvesArgs) -> anyhow::Result<()> {
    use gentrack_report::training::{GeneratorPoint, generator_curves};
    let mut runs: Vec<(String, Vec<GeneratorPoint>)> = Vec::new();
    for spec in &args.point {
        let parsed = spec.split_once('=').and_then(|(head, path)| {
            let (run, steps) = head.rsplit_once('@')?;
            Some((run, steps.parse::<usize>().ok()?, PathBuf::from(path)))
        });
        let Some((run, steps, path)) = parsed else {
            anyhow::bail!("--point `{spec}`: expected RUN@STEPS=REPORT");
        };
        let report: GeneratorReport = gentrack_records::read_json(&path)?;
        let point = GeneratorPoint::from_report(steps, &report, &path)?;
        match runs.iter_mut().find(|(name, _)| name == run) {
            Some((_, points)) => points.push(point),
            None => runs.push((run.to_owned(), vec![point])),
        }
    }
    let with_text = generator_curves(&runs, &args.out)?;
    if args.json {
        super::print_json(&serde_json::json!({
            "png": args.out.display().to_string(),
            "text_drawn": with_text,
            "runs": runs.iter().map(|(name, points)| serde_json::json!({"run": name, "points": points})).collect::<Vec<_>>(),
        }));
    } else {
        println!("{} runs drawn into {}", runs.len(), args.out.display());
    }
    Ok(())
}
