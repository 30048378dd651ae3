//! The final evaluation of a loop run, the numbers of the report's paper tables: the run's final
//! tracker on every test split (`gentrack eval tracker`: SR per split, MPJPE, E_g, MPJVE,
//! RootVelErr), and its final generator on the first prompts of the held-out suite, executed by
//! one fixed frozen executor (`gentrack eval generator`: Succ, E_joint, E_key, R@1/2/3,
//! MM-Dist, FID, diversity). Every run, and the T_0 / G_0 / external-policy baselines, go through
//! the same [`Protocol`], so their rows compare.
//!
//! The results are cached beside what they measure (`<run>/final/evaluation.json`, the
//! baselines in the report folder) and reused while the protocol and the measured files are the
//! same.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde_json::{Value, json};

use gentrack_eval::generator::{GeneratorEvaluation, evaluate_generator};
use gentrack_eval::run::{TrackerChoice, TrackerRun, evaluate_tracker, write_report};
use gentrack_flow::SampleOptions;

/// Held-out prompts each generator is measured on (the suite's first; R-precision needs
/// batches of 32).
pub const PROMPTS: usize = 64;
/// Of those, how many the fixed executor runs in physics.
pub const EXECUTE: usize = 32;

/// How every row of the paper tables is measured.
#[derive(Debug, Clone, serde::Serialize, PartialEq)]
pub struct Protocol {
    pub prompts: usize,
    pub execute: usize,
    /// The one frozen tracker that executes every generator's motions.
    pub executor: PathBuf,
    pub executor_sha256: String,
    pub engine: String,
    pub guidance: f64,
    pub seed: u64,
}

impl Protocol {
    pub fn new(executor: &Path, guidance: f64) -> anyhow::Result<Protocol> {
        Ok(Protocol {
            prompts: PROMPTS,
            execute: EXECUTE,
            executor: executor.to_owned(),
            executor_sha256: digest(executor)?,
            engine: "rapier".into(),
            guidance,
            seed: 0,
        })
    }
}

fn digest(path: &Path) -> anyhow::Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(gentrack_transport::checkpoint::hex(
        &gentrack_transport::checkpoint::sha256(&bytes),
    ))
}

/// Where to find the data the evaluations read.
#[derive(Debug, Clone)]
pub struct Sources {
    pub library: Option<PathBuf>,
    pub corpus: PathBuf,
}

/// A tracker on every test split: the splits' SR and the pooled errors.
pub fn tracker_row(
    ckpt: Option<&Path>,
    controller: &str,
    sources: &Sources,
    protocol: &Protocol,
    out: &Path,
) -> anyhow::Result<Value> {
    let run = TrackerRun {
        tracker: TrackerChoice::parse(controller, ckpt, 0)?,
        splits: Vec::new(),
        library: gentrack_library::Library::root_or_default(sources.library.as_deref())?,
        corpus: sources.corpus.clone(),
        engine: protocol.engine.parse()?,
        progress: false,
    };
    let report = evaluate_tracker(&run)?;
    write_report(&report, out)?;
    let v = serde_json::to_value(&report)?;
    Ok(json!({ "all": v["all"], "splits": v["splits"], "controller": v["controller"] }))
}

/// A generator on the protocol's prompts, executed by its executor: the generator's row.
pub fn generator_row(
    ckpt: &Path,
    sources: &Sources,
    protocol: &Protocol,
    out: &Path,
) -> anyhow::Result<Value> {
    use super::eval_generator::{SUITE, TMR, asset};
    let evaluation = GeneratorEvaluation {
        generator: ckpt.to_owned(),
        suite: asset(SUITE)?,
        prompts: Some(protocol.prompts),
        tmr: asset(TMR)?,
        corpus: sources.corpus.clone(),
        seconds: 4.0,
        // The ODE with the sampler's defaults (10 Euler steps).
        sample: SampleOptions {
            guidance: protocol.guidance,
            seed: protocol.seed,
            ..SampleOptions::default()
        },
        execute: protocol.execute,
        tracker: protocol.executor.clone(),
        engine: protocol.engine.parse()?,
        progress: false,
    };
    let report = evaluate_generator(&evaluation)?;
    report.write(out)?;
    let row = report
        .generator_row()
        .with_context(|| format!("{}: no row for {}", out.display(), ckpt.display()))?;
    let e = row.execution.as_ref();
    Ok(json!({
        "succ_percent": e.map(|e| e.succ_percent),
        "e_joint_rad": e.map(|e| e.e_joint_rad),
        "e_key_m": e.map(|e| e.e_key_m),
        "r_precision_top1": row.r_precision_top1,
        "r_precision_top2": row.r_precision_top2,
        "r_precision_top3": row.r_precision_top3,
        "mm_dist": row.mm_dist,
        "fid": row.fid,
        "diversity": row.diversity,
        "valid_frac": row.valid_frac,
    }))
}

/// `compute` unless `cache` holds a result for the same `key` (protocol and measured files).
pub fn cached(
    cache: &Path,
    key: &Value,
    what: &str,
    compute: impl FnOnce() -> anyhow::Result<Value>,
) -> anyhow::Result<Value> {
    if let Ok(text) = std::fs::read_to_string(cache)
        && let Ok(v) = serde_json::from_str::<Value>(&text)
        && &v["key"] == key
    {
        return Ok(v["result"].clone());
    }
    eprintln!("evaluating {what} (cached in {})", cache.display());
    let clock = std::time::Instant::now();
    let result = compute()?;
    let record = json!({ "key": key, "result": result, "wall_s": clock.elapsed().as_secs_f64() });
    if let Some(dir) = cache.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    gentrack_atomic::write_bytes(cache, serde_json::to_string_pretty(&record)?.as_bytes())?;
    Ok(result)
}

/// The final evaluation of the finished run in `run` (its `final/` files).
pub fn evaluate_run(run: &Path, sources: &Sources, protocol: &Protocol) -> anyhow::Result<Value> {
    let dir = run.join(gentrack_node::run_dir::FINAL_DIR);
    let tracker = dir.join("tracker.safetensors");
    let generator = dir.join("generator.safetensors");
    anyhow::ensure!(
        tracker.is_file() && generator.is_file(),
        "{}: no final tracker and generator (the run has not finished its rounds)",
        dir.display()
    );
    let key = json!({
        "protocol": protocol,
        "tracker_sha256": digest(&tracker)?,
        "generator_sha256": digest(&generator)?,
    });
    cached(
        &dir.join("evaluation.json"),
        &key,
        &format!("the final tracker and generator of {}", run.display()),
        || {
            Ok(json!({
                "tracker": tracker_row(Some(&tracker), "pd", sources, protocol, &dir.join("tracker.eval"))?,
                "generator": generator_row(&generator, sources, protocol, &dir.join("generator.eval"))?,
            }))
        },
    )
}

/// Each round's generator (`generator-v<R>` of the run's store) on the protocol's prompts,
/// without execution (the per-round semantic curves: R@k, MM-Dist, FID, diversity), keyed by
/// round; cached in `<run>/final/rounds.json`.
pub fn evaluate_rounds(
    run: &Path,
    sources: &Sources,
    protocol: &Protocol,
) -> anyhow::Result<Value> {
    let store = gentrack_transport::CheckpointStore::new(&run.join("checkpoints"))?;
    let rounds = store.versions(gentrack_proto::CheckpointKind::Generator)?;
    let files: Vec<PathBuf> = rounds
        .iter()
        .map(|v| store.path(gentrack_proto::CheckpointKind::Generator, *v))
        .collect();
    let digests = files
        .iter()
        .map(|f| digest(f))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let semantic = Protocol {
        execute: 0,
        ..protocol.clone()
    };
    let dir = run.join(gentrack_node::run_dir::FINAL_DIR);
    cached(
        &dir.join("rounds.json"),
        &json!({ "protocol": semantic, "generators": digests }),
        &format!("every round's generator of {}", run.display()),
        || {
            let mut out = json!({});
            for (v, file) in rounds.iter().zip(&files) {
                let row =
                    generator_row(file, sources, &semantic, &dir.join(format!("rounds/v{v}")))?;
                out[v.to_string()] = row;
            }
            Ok(out)
        },
    )
}

/// The baselines every table starts from, measured by the same protocol and cached in `out`:
/// T_0 and the external policy (tracker table), G_0 (generator table).
pub fn baselines(
    t0: &Path,
    g0: &Path,
    sources: &Sources,
    protocol: &Protocol,
    out: &Path,
) -> anyhow::Result<Value> {
    let t0_row = cached(
        &out.join("t0.json"),
        &json!({ "protocol": protocol, "sha256": digest(t0)? }),
        "T_0",
        || tracker_row(Some(t0), "pd", sources, protocol, &out.join("t0.eval")),
    )?;
    let g0_row = cached(
        &out.join("g0.json"),
        &json!({ "protocol": protocol, "sha256": digest(g0)? }),
        "G_0",
        || generator_row(g0, sources, protocol, &out.join("g0.eval")),
    )?;
    // The external policy on every split, its command built from each reference.
    let external = cached(
        &out.join("external.json"),
        &json!({ "protocol": protocol, "command": "from each reference" }),
        "the external policy",
        || {
            tracker_row(
                None,
                "external",
                sources,
                protocol,
                &out.join("external.eval"),
            )
        },
    )?;
    Ok(json!({ "t0": t0_row, "g0": g0_row, "external": external }))
}
