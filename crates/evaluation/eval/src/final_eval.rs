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

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use gentrack_metrics::Summary;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::generator::{GeneratorEvaluation, PROMPT_SECONDS, evaluate_generator};
use crate::run::{RunError, TrackerChoice, TrackerRun, evaluate_tracker, write_report};
use gentrack_flow::SampleOptions;

/// Held-out prompts each generator is measured on (the suite's first; R-precision needs
/// batches of 32).
pub const PROMPTS: usize = 64;
/// Of those, how many the fixed executor runs in physics.
pub const EXECUTE: usize = 32;

/// How every row of the paper tables is measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    pub fn new(executor: &Path, guidance: f64) -> Result<Protocol, RunError> {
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

/// The sha256 of a measured file, as the caches key it.
pub fn digest(path: &Path) -> Result<String, RunError> {
    gentrack_assets::sha256_file(path).map_err(|e| RunError::Load {
        path: path.to_owned(),
        source: Box::new(e),
    })
}

/// Where to find the data the evaluations read.
#[derive(Debug, Clone)]
pub struct Sources {
    pub library: Option<PathBuf>,
    pub corpus: PathBuf,
    /// The prompt suite (its first [`PROMPTS`]) and the text-motion evaluator.
    pub suite: PathBuf,
    pub tmr: PathBuf,
}

/// A tracker's row of the paper's tracker table: the pooled errors over every test split, and
/// each split's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackerRow {
    pub controller: String,
    pub all: Summary,
    pub splits: BTreeMap<String, Summary>,
}

/// A generator's row of the generator table: the fixed executor's numbers (absent where the
/// protocol executes nothing) and TMR-G1's (absent without a full R-precision batch).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeneratorRow {
    pub succ_percent: Option<f64>,
    pub e_joint_rad: Option<f64>,
    pub e_key_m: Option<f64>,
    pub r_precision_top1: Option<f64>,
    pub r_precision_top2: Option<f64>,
    pub r_precision_top3: Option<f64>,
    pub mm_dist: Option<f64>,
    pub fid: Option<f64>,
    pub diversity: Option<f64>,
    pub valid_frac: f64,
}

/// A finished run's final tracker and generator, measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FinalRow {
    pub tracker: TrackerRow,
    pub generator: GeneratorRow,
}

/// What every table starts from: T_0 and the external policy (tracker table), G_0 (generator
/// table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Baselines {
    pub t0: TrackerRow,
    pub g0: GeneratorRow,
    pub external: TrackerRow,
}

/// A cached result: what was measured (the protocol and the measured files' digests), the
/// result, and how long it took.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Cached<T> {
    key: Value,
    result: T,
    wall_s: f64,
}

/// The result a cache file holds, whatever it was measured for; `None` when there is none or it
/// is of an older form (a later `--evaluate` measures it again).
pub fn read_cached<T: DeserializeOwned>(cache: &Path) -> Option<T> {
    read_record(cache).map(|c| c.result)
}

fn read_record<T: DeserializeOwned>(cache: &Path) -> Option<Cached<T>> {
    let text = std::fs::read_to_string(cache).ok()?;
    serde_json::from_str(&text).ok()
}

/// A tracker on every test split: the splits' SR and the pooled errors.
pub fn tracker_row(
    ckpt: Option<&Path>,
    controller: &str,
    sources: &Sources,
    protocol: &Protocol,
    out: &Path,
) -> Result<TrackerRow, RunError> {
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
    Ok(TrackerRow {
        controller: report.controller,
        all: report.all,
        splits: report.splits,
    })
}

/// A generator on the protocol's prompts, executed by its executor: the generator's row.
pub fn generator_row(
    ckpt: &Path,
    sources: &Sources,
    protocol: &Protocol,
    out: &Path,
) -> Result<GeneratorRow, RunError> {
    let evaluation = GeneratorEvaluation {
        generator: ckpt.to_owned(),
        split: crate::generator::PromptSplit::Test,
        suite: sources.suite.clone(),
        prompts: Some(protocol.prompts),
        tmr: sources.tmr.clone(),
        corpus: sources.corpus.clone(),
        seconds: PROMPT_SECONDS,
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
    let row = report.generator_row().ok_or_else(|| RunError::Input {
        path: ckpt.to_owned(),
        reason: format!("no generator row in its evaluation ({})", out.display()),
    })?;
    let e = row.execution.as_ref();
    Ok(GeneratorRow {
        succ_percent: e.map(|e| e.succ_percent),
        e_joint_rad: e.map(|e| e.e_joint_rad),
        e_key_m: e.map(|e| e.e_key_m),
        r_precision_top1: row.r_precision_top1,
        r_precision_top2: row.r_precision_top2,
        r_precision_top3: row.r_precision_top3,
        mm_dist: row.mm_dist,
        fid: row.fid,
        diversity: row.diversity,
        valid_frac: row.valid_frac,
    })
}

/// `compute` unless `cache` holds a result for the same `key` (protocol and measured files).
pub fn cached<T: Serialize + DeserializeOwned>(
    cache: &Path,
    key: &Value,
    what: &str,
    compute: impl FnOnce() -> Result<T, RunError>,
) -> Result<T, RunError> {
    if let Some(c) = read_record::<T>(cache).filter(|c| &c.key == key) {
        return Ok(c.result);
    }
    eprintln!("evaluating {what} (cached in {})", cache.display());
    let clock = std::time::Instant::now();
    let record = Cached {
        key: key.clone(),
        result: compute()?,
        wall_s: clock.elapsed().as_secs_f64(),
    };
    if let Some(dir) = cache.parent() {
        std::fs::create_dir_all(dir).map_err(|source| RunError::Io {
            path: dir.to_owned(),
            source,
        })?;
    }
    gentrack_records::write_json(cache, &record)?;
    Ok(record.result)
}

/// The final evaluation of a finished run: the tracker and generator it left in `dir` (its
/// `final/` folder), cached there.
pub fn evaluate_final(
    dir: &Path,
    sources: &Sources,
    protocol: &Protocol,
) -> Result<FinalRow, RunError> {
    let tracker = dir.join("tracker.safetensors");
    let generator = dir.join("generator.safetensors");
    if !(tracker.is_file() && generator.is_file()) {
        return Err(RunError::Input {
            path: dir.to_owned(),
            reason: "no final tracker and generator (the run has not finished its rounds)".into(),
        });
    }
    let key = json!({
        "protocol": protocol,
        "tracker_sha256": digest(&tracker)?,
        "generator_sha256": digest(&generator)?,
    });
    cached(
        &dir.join(FINAL_EVALUATION),
        &key,
        &format!("the final tracker and generator in {}", dir.display()),
        || {
            Ok(FinalRow {
                tracker: tracker_row(
                    Some(&tracker),
                    "pd",
                    sources,
                    protocol,
                    &dir.join("tracker.eval"),
                )?,
                generator: generator_row(
                    &generator,
                    sources,
                    protocol,
                    &dir.join("generator.eval"),
                )?,
            })
        },
    )
}

/// The cache files of a run's `final/` folder: its final evaluation, every round's generator.
pub const FINAL_EVALUATION: &str = "evaluation.json";
pub const ROUND_GENERATORS: &str = "rounds.json";
/// The baselines' cache files (in the report's baseline folder) and the protocol beside them.
pub const T0_CACHE: &str = "t0.json";
pub const G0_CACHE: &str = "g0.json";
pub const EXTERNAL_CACHE: &str = "external.json";
pub const PROTOCOL: &str = "protocol.json";

/// Each round's generator (`generators`: round and file) on the protocol's prompts, without
/// execution (the per-round semantic curves: R@k, MM-Dist, FID, diversity), keyed by round;
/// cached in `dir/rounds.json`.
pub fn evaluate_rounds(
    generators: &[(u64, PathBuf)],
    dir: &Path,
    sources: &Sources,
    protocol: &Protocol,
) -> Result<BTreeMap<u64, GeneratorRow>, RunError> {
    let digests = generators
        .iter()
        .map(|(_, f)| digest(f))
        .collect::<Result<Vec<_>, _>>()?;
    let semantic = Protocol {
        execute: 0,
        ..protocol.clone()
    };
    cached(
        &dir.join(ROUND_GENERATORS),
        &json!({ "protocol": semantic, "generators": digests }),
        &format!("every round's generator ({})", dir.display()),
        || {
            generators
                .iter()
                .map(|(v, file)| {
                    let out = dir.join(format!("rounds/v{v}"));
                    Ok((*v, generator_row(file, sources, &semantic, &out)?))
                })
                .collect()
        },
    )
}

/// The baselines every table starts from, measured by the same protocol and cached in `out`.
pub fn baselines(
    t0: &Path,
    g0: &Path,
    sources: &Sources,
    protocol: &Protocol,
    out: &Path,
) -> Result<Baselines, RunError> {
    let t0_row = cached(
        &out.join(T0_CACHE),
        &json!({ "protocol": protocol, "sha256": digest(t0)? }),
        "T_0",
        || tracker_row(Some(t0), "pd", sources, protocol, &out.join("t0.eval")),
    )?;
    let g0_row = cached(
        &out.join(G0_CACHE),
        &json!({ "protocol": protocol, "sha256": digest(g0)? }),
        "G_0",
        || generator_row(g0, sources, protocol, &out.join("g0.eval")),
    )?;
    // The external policy on every split, its command built from each reference.
    let external = cached(
        &out.join(EXTERNAL_CACHE),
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
    Ok(Baselines {
        t0: t0_row,
        g0: g0_row,
        external,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cached_result_is_reused_for_its_key_and_measured_again_for_another() {
        let dir = tempfile::tempdir().unwrap();
        let cache = dir.path().join("nested").join("g0.json");
        let measured = std::cell::Cell::new(0);
        let measure = |fid: f64| {
            measured.set(measured.get() + 1);
            Ok(GeneratorRow {
                succ_percent: None,
                e_joint_rad: None,
                e_key_m: None,
                r_precision_top1: Some(0.5),
                r_precision_top2: None,
                r_precision_top3: None,
                mm_dist: None,
                fid: Some(fid),
                diversity: None,
                valid_frac: 1.0,
            })
        };
        let key = json!({ "sha256": "a" });
        let first = cached(&cache, &key, "G_0", || measure(3.0)).unwrap();
        let again = cached(&cache, &key, "G_0", || measure(4.0)).unwrap();
        assert_eq!(first, again);
        assert_eq!(read_cached::<GeneratorRow>(&cache), Some(first.clone()));
        let other = cached(&cache, &json!({ "sha256": "b" }), "G_0", || measure(4.0)).unwrap();
        assert_eq!(other.fid, Some(4.0));
        assert_eq!(measured.get(), 2);
        // A file of another form is no cached result: it is measured again, never misread.
        std::fs::write(
            &cache,
            r#"{"key": {"sha256": "b"}, "result": {"fid": "x"}}"#,
        )
        .unwrap();
        assert_eq!(read_cached::<GeneratorRow>(&cache), None);
        let remeasured = cached(&cache, &json!({ "sha256": "b" }), "G_0", || measure(5.0));
        assert_eq!(remeasured.unwrap().fid, Some(5.0));
        assert_eq!(measured.get(), 3);
    }
}
