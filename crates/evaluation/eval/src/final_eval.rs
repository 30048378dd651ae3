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

/// Held-out prompts each generator is measured on by default (the suite's first; R-precision
/// needs batches of 32): the main job's quick look. The experiments measure the whole suite
/// ([`Scale`]).
pub const PROMPTS: usize = 64;
/// Of those, how many the fixed executor runs in physics by default.
pub const EXECUTE: usize = 32;
/// The most prompts each round's generator is measured on (the per-round curves, without
/// execution): a loop of many rounds would otherwise sample the whole suite every round.
pub const ROUND_PROMPTS: usize = 256;

/// How much of the held-out suite a generator row is measured on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Scale {
    /// The suite's first prompts (at least one R-precision batch).
    pub prompts: usize,
    /// Of those, how many the fixed executor runs.
    pub execute: usize,
    /// How many each round's generator is measured on, at most (0: none; the per-round semantic
    /// curves cost a generator evaluation a round).
    pub round_prompts: usize,
}

impl Default for Scale {
    fn default() -> Scale {
        Scale {
            prompts: PROMPTS,
            execute: EXECUTE,
            round_prompts: ROUND_PROMPTS,
        }
    }
}

impl Scale {
    /// A scale, refused (naming the flag) below one R-precision batch or executing more than it
    /// measures; each round's generator on the first `round_prompts` of the prompts (0: none).
    pub fn new(prompts: usize, execute: usize, round_prompts: usize) -> Result<Scale, String> {
        let batch = gentrack_tmr::metrics::R_PRECISION_BATCH;
        if prompts < batch {
            return Err(format!(
                "--prompts: {prompts} is below one R-precision batch ({batch})"
            ));
        }
        if execute > prompts {
            return Err(format!(
                "--execute: {execute} is more than the {prompts} prompts measured"
            ));
        }
        if round_prompts != 0 && round_prompts < batch {
            return Err(format!(
                "--round-prompts: {round_prompts} is below one R-precision batch ({batch}); 0 measures no round"
            ));
        }
        Ok(Scale {
            prompts,
            execute,
            round_prompts,
        })
    }
}

/// What a row's numbers mean, as the caches key them: raised whenever a measure changes, so a
/// cached row of an older meaning is measured again. 2: E_joint wrapped at 30 FPS and pooled
/// frame-micro, the admitted share, the Unexpected-Fall share (the ODE steps are keyed apart,
/// [`Protocol::ode_steps`]).
pub const MEASURES: u32 = 2;

fn evaluation_steps() -> usize {
    gentrack_flow::EVALUATION_STEPS
}

/// How every row of the paper tables is measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Protocol {
    /// [`MEASURES`] when measured (older caches have none).
    #[serde(default)]
    pub measures: u32,
    /// Euler steps of every generator's ODE sampling (caches of measures 2 used the current
    /// [`gentrack_flow::EVALUATION_STEPS`] before it was recorded).
    #[serde(default = "evaluation_steps")]
    pub ode_steps: usize,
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
    pub fn new(executor: &Path, guidance: f64, scale: Scale) -> Result<Protocol, RunError> {
        Ok(Protocol {
            measures: MEASURES,
            ode_steps: gentrack_flow::EVALUATION_STEPS,
            prompts: scale.prompts,
            execute: scale.execute,
            executor: executor.to_owned(),
            executor_sha256: digest(executor)?,
            engine: "rapier".into(),
            guidance,
            seed: 0,
        })
    }
}

/// The generator tables' fixed executor (the paper's frozen SONIC), relative to the project's
/// root: holosoma's released tracker imported into the project's networks from the pinned wheel,
/// never trained, one file for every branch and row, named in each table by its sha256. It is
/// what `deploy/released.sh` imports before warming the released branch's critic (execution acts
/// on the actor's means, so the critic never matters) and what the strong-judge row judges with.
pub const EXECUTOR: &str = "data/trackers/released.safetensors";

/// The fixed executor at `path`, imported from the pinned wheel first when it is missing.
pub fn fixed_executor(path: &Path) -> Result<PathBuf, RunError> {
    if !path.is_file() {
        let options = gentrack_extpolicy::import::ImportOptions {
            origin: [(
                "made_by".to_owned(),
                "the generator tables' fixed executor".to_owned(),
            )]
            .into(),
            ..Default::default()
        };
        let imported = gentrack_extpolicy::import::import_released(
            gentrack_extpolicy::DANCE_MEMBER,
            &options,
        )?;
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|source| RunError::Io {
                path: parent.to_owned(),
                source,
            })?;
        }
        imported.save(path)?;
    }
    Ok(path.to_owned())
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
    /// The paper's admission rule's share ([`crate::generator::SourceRow::admitted_frac`]).
    #[serde(default)]
    pub admitted_frac: Option<f64>,
    #[serde(default)]
    pub unexpected_fall_percent: Option<f64>,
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
        // The ODE with the sampler's Euler solver.
        sample: SampleOptions {
            steps: protocol.ode_steps,
            guidance: protocol.guidance,
            seed: protocol.seed,
            ..SampleOptions::default()
        },
        settle_on_ground: false,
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
        admitted_frac: row.admitted_frac,
        unexpected_fall_percent: e.and_then(|e| e.unexpected_fall_percent),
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

/// Rows a run shares with its start, given instead of measured: the tracker of a run that never
/// trains it is T_0's, the generator of one that never updates it its starting generator's.
#[derive(Debug, Clone, Default)]
pub struct Unchanged {
    pub tracker: Option<TrackerRow>,
    pub generator: Option<GeneratorRow>,
}

/// The final evaluation of a finished run: the tracker and generator it left in `dir` (its
/// `final/` folder), cached there; what `unchanged` gives is taken as it is.
pub fn evaluate_final(
    dir: &Path,
    sources: &Sources,
    protocol: &Protocol,
    unchanged: &Unchanged,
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
        "tracker_given": unchanged.tracker,
        "generator_given": unchanged.generator,
    });
    cached(
        &dir.join(FINAL_EVALUATION),
        &key,
        &format!("the final tracker and generator in {}", dir.display()),
        || {
            Ok(FinalRow {
                tracker: match &unchanged.tracker {
                    Some(row) => row.clone(),
                    None => tracker_row(
                        Some(&tracker),
                        "pd",
                        sources,
                        protocol,
                        &dir.join("tracker.eval"),
                    )?,
                },
                generator: match &unchanged.generator {
                    Some(row) => row.clone(),
                    None => {
                        generator_row(&generator, sources, protocol, &dir.join("generator.eval"))?
                    }
                },
            })
        },
    )
}

/// The cache files of a run's `final/` folder: its final evaluation, every round's generator
/// and every round's exported tracker.
pub const FINAL_EVALUATION: &str = "evaluation.json";
pub const ROUND_GENERATORS: &str = "rounds.json";
pub const ROUND_TRACKERS: &str = "round-trackers.json";
/// The baselines' cache files (in the report's baseline folder) and the protocol beside them.
pub const T0_CACHE: &str = "t0.json";
pub const G0_CACHE: &str = "g0.json";
pub const EXTERNAL_CACHE: &str = "external.json";
pub const PROTOCOL: &str = "protocol.json";

/// Each round's exported tracker (`trackers`: round and file) on every test split, as the
/// tracker table measures the final one (the per-round tracker curves), keyed by round; cached
/// in `dir/round-trackers.json`.
pub fn evaluate_round_trackers(
    trackers: &[(u64, PathBuf)],
    dir: &Path,
    sources: &Sources,
    protocol: &Protocol,
) -> Result<BTreeMap<u64, TrackerRow>, RunError> {
    per_round(
        trackers,
        &dir.join(ROUND_TRACKERS),
        protocol,
        "trackers",
        &format!("every round's tracker ({})", dir.display()),
        |round, file| {
            let out = dir.join(format!("rounds/tracker-r{round}"));
            tracker_row(Some(file), "pd", sources, protocol, &out)
        },
    )
}

/// Each round's generator (`generators`: round and file) on the protocol's first `prompts`
/// prompts, without execution (the per-round semantic curves: R@k, MM-Dist, FID, diversity),
/// keyed by round; cached in `dir/rounds.json`.
pub fn evaluate_rounds(
    generators: &[(u64, PathBuf)],
    dir: &Path,
    sources: &Sources,
    protocol: &Protocol,
    prompts: usize,
) -> Result<BTreeMap<u64, GeneratorRow>, RunError> {
    let semantic = Protocol {
        prompts: protocol.prompts.min(prompts),
        execute: 0,
        ..protocol.clone()
    };
    per_round(
        generators,
        &dir.join(ROUND_GENERATORS),
        &semantic,
        "generators",
        &format!("every round's generator ({})", dir.display()),
        |v, file| generator_row(file, sources, &semantic, &dir.join(format!("rounds/v{v}"))),
    )
}

/// `row` of every round's file, cached in `cache` under the protocol and the files' digests
/// (`files_key` names them in the key).
fn per_round<T: Serialize + DeserializeOwned>(
    files: &[(u64, PathBuf)],
    cache: &Path,
    protocol: &Protocol,
    files_key: &str,
    what: &str,
    row: impl Fn(u64, &Path) -> Result<T, RunError>,
) -> Result<BTreeMap<u64, T>, RunError> {
    let digests = files
        .iter()
        .map(|(_, f)| digest(f))
        .collect::<Result<Vec<_>, _>>()?;
    let mut key = serde_json::Map::new();
    key.insert("protocol".into(), json!(protocol));
    key.insert(files_key.into(), json!(digests));
    cached(cache, &Value::Object(key), what, || {
        files
            .iter()
            .map(|(round, file)| Ok((*round, row(*round, file)?)))
            .collect()
    })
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
    fn the_fixed_executor_is_the_released_policy_imported_once_and_the_same_everywhere() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (
            dir.path().join("a/x.safetensors"),
            dir.path().join("b.safetensors"),
        );
        let made = fixed_executor(&a).unwrap();
        assert_eq!(made, a);
        fixed_executor(&b).unwrap();
        // Deterministic weights: the tensors after the header (whose metadata order may vary)
        // are the same bytes on every import.
        let tensors = |p: &Path| {
            let bytes = std::fs::read(p).unwrap();
            let header = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
            bytes[8 + header..].to_vec()
        };
        assert_eq!(tensors(&a), tensors(&b));
        // An existing file is used as it is, never re-imported.
        std::fs::write(&b, b"not a tracker").unwrap();
        fixed_executor(&b).unwrap();
        assert_eq!(std::fs::read(&b).unwrap(), b"not a tracker");
        let model = gentrack_robot::Model::load_g1().unwrap();
        crate::Tracker::load(&a, &model).unwrap();
    }

    #[test]
    fn a_scale_below_one_batch_or_executing_more_than_it_measures_is_refused_by_flag() {
        assert_eq!(
            Scale::new(1024, 1024, 0),
            Ok(Scale {
                prompts: 1024,
                execute: 1024,
                round_prompts: 0
            })
        );
        assert_eq!(
            Scale::new(PROMPTS, EXECUTE, ROUND_PROMPTS),
            Ok(Scale::default())
        );
        assert!(
            Scale::new(31, 0, 0)
                .unwrap_err()
                .starts_with("--prompts: 31")
        );
        assert!(
            Scale::new(64, 65, 0)
                .unwrap_err()
                .starts_with("--execute: 65")
        );
        assert!(
            Scale::new(64, 0, 16)
                .unwrap_err()
                .starts_with("--round-prompts: 16")
        );
    }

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
                admitted_frac: Some(1.0),
                unexpected_fall_percent: None,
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
