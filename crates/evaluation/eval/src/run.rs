//! A tracker evaluation as `gentrack eval tracker` and the final evaluation run it: which
//! controller, on which splits, from which library, on which engine; and the error every
//! evaluation run (tracker or generator) reports.

use std::path::{Path, PathBuf};

use gentrack_engines::{EngineKind, EngineSpec};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::SimConfig;
use gentrack_splits::{Split, SplitSet};
use indicatif::{ProgressBar, ProgressStyle};

use crate::{Controller, EvalError, External, HoldReference, Report, Tracker, load_cases};

/// Why an evaluation run could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{}: {reason}", path.display())]
    Input { path: PathBuf, reason: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("loading {}: {source}", path.display())]
    Load {
        path: PathBuf,
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("{0}")]
    Setting(String),
    #[error(transparent)]
    Flow(Box<gentrack_flow::FlowError>),
    #[error(transparent)]
    Tmr(Box<gentrack_tmr::TmrError>),
    #[error(transparent)]
    Text(Box<gentrack_text::TextError>),
    #[error(transparent)]
    Eval(Box<EvalError>),
    #[error(transparent)]
    Motion(Box<gentrack_motion::MotionError>),
    #[error(transparent)]
    Reference(Box<gentrack_metrics::reference::ReferenceError>),
    #[error(transparent)]
    Robot(Box<gentrack_robot::RobotError>),
    #[error(transparent)]
    Engine(Box<gentrack_engines::EngineError>),
    #[error(transparent)]
    Split(Box<gentrack_splits::SplitError>),
    #[error(transparent)]
    Library(Box<gentrack_library::LibraryError>),
    #[error(transparent)]
    External(Box<gentrack_extpolicy::PolicyError>),
    #[error(transparent)]
    Policy(Box<gentrack_policy::PolicyError>),
    #[error(transparent)]
    Record(Box<gentrack_records::RecordError>),
}

// The crates' errors are boxed: some are large, and an evaluation's error path is cold.
macro_rules! boxed_from {
    ($($variant:ident($ty:ty)),* $(,)?) => {
        $(impl From<$ty> for RunError {
            fn from(e: $ty) -> RunError {
                RunError::$variant(Box::new(e))
            }
        })*
    };
}

boxed_from!(
    Flow(gentrack_flow::FlowError),
    Tmr(gentrack_tmr::TmrError),
    Text(gentrack_text::TextError),
    Eval(EvalError),
    Motion(gentrack_motion::MotionError),
    Reference(gentrack_metrics::reference::ReferenceError),
    Robot(gentrack_robot::RobotError),
    Engine(gentrack_engines::EngineError),
    Split(gentrack_splits::SplitError),
    Library(gentrack_library::LibraryError),
    External(gentrack_extpolicy::PolicyError),
    Policy(gentrack_policy::PolicyError),
    Record(gentrack_records::RecordError),
);

/// Who tracks.
#[derive(Debug, Clone, PartialEq)]
pub enum TrackerChoice {
    /// A tracker checkpoint (trained here or imported).
    Checkpoint(PathBuf),
    /// PD holding the reference joints.
    HoldReference,
    /// The SPEC networks as `train tracker --seed` starts them.
    Untrained { seed: u64 },
    /// holosoma's released PPO policy, its command built from each reference.
    External,
    /// holosoma's released FastSAC policy, likewise.
    ExternalFastSac,
}

impl TrackerChoice {
    /// `controller` by its command-line name (`pd`, `external`, `external-fastsac`,
    /// `untrained`), or the checkpoint `ckpt`, which takes precedence.
    pub fn parse(controller: &str, ckpt: Option<&Path>, seed: u64) -> Result<Self, RunError> {
        if let Some(p) = ckpt {
            return Ok(TrackerChoice::Checkpoint(p.to_owned()));
        }
        match controller {
            "pd" => Ok(TrackerChoice::HoldReference),
            "untrained" => Ok(TrackerChoice::Untrained { seed }),
            "external" => Ok(TrackerChoice::External),
            "external-fastsac" => Ok(TrackerChoice::ExternalFastSac),
            other => Err(RunError::Setting(format!(
                "--controller: unknown controller `{other}` (pd, external, external-fastsac or untrained)"
            ))),
        }
    }
}

/// A split by its committed name, or a manifest file.
#[derive(Debug, Clone, PartialEq)]
pub enum SplitChoice {
    Named(String),
    Manifest(PathBuf),
}

impl SplitChoice {
    /// A name, or a path when it ends in `.toml`.
    pub fn parse(s: &str) -> SplitChoice {
        if s.ends_with(".toml") {
            SplitChoice::Manifest(PathBuf::from(s))
        } else {
            SplitChoice::Named(s.to_owned())
        }
    }
}

/// What a tracker evaluation runs.
#[derive(Debug, Clone)]
pub struct TrackerRun {
    pub tracker: TrackerChoice,
    /// Empty: every committed test split.
    pub splits: Vec<SplitChoice>,
    pub library: PathBuf,
    /// The generator corpus, read only when a split holds its motions (the Wild split).
    pub corpus: PathBuf,
    pub engine: EngineKind,
    /// A progress bar on stderr.
    pub progress: bool,
}

/// Runs the evaluation of `run`.
pub fn evaluate_tracker(run: &TrackerRun) -> Result<Report, RunError> {
    let set = SplitSet::committed()?;
    let loaded: Vec<Split> = run
        .splits
        .iter()
        .map(|s| match s {
            SplitChoice::Manifest(p) => Split::load(p),
            SplitChoice::Named(n) => set.get(n).cloned(),
        })
        .collect::<Result<_, _>>()?;
    let splits: Vec<&Split> = if run.splits.is_empty() {
        set.test_splits().collect()
    } else {
        loaded.iter().collect()
    };
    let library = gentrack_library::Library::open(&run.library)?;
    let model = Model::load_g1()?;
    let kin = Kinematics::new(&model);
    let corpus = if splits.iter().any(|s| !s.corpus.is_empty()) {
        Some(
            gentrack_corpus::Corpus::load(&run.corpus).map_err(|e| RunError::Input {
                path: run.corpus.clone(),
                reason: format!(
                    "the Wild split's motions are the generator corpus's: {e} (build it with `gentrack corpus build`)"
                ),
            })?,
        )
    } else {
        None
    };
    // The dance split's reference is the released policy's baked clip: loaded when a split
    // names it, whoever tracks.
    let mut policy = None;
    let cases = load_cases(&splits, &library, &mut policy, corpus.as_ref(), &kin).map_err(|e| {
        RunError::Input {
            path: run.library.clone(),
            reason: format!(
                "loading the splits' references: {e} (the library needs `gentrack motions import --registry`)"
            ),
        }
    })?;
    let external = match run.tracker {
        TrackerChoice::External => Some((
            gentrack_extpolicy::ExternalPolicy::load_dance()?,
            "holosoma PPO policy (external)",
        )),
        TrackerChoice::ExternalFastSac => Some((
            gentrack_extpolicy::ExternalPolicy::load_fastsac()?,
            "holosoma FastSAC policy (external)",
        )),
        _ => None,
    };
    let mut pd = HoldReference::default();
    let mut runner;
    let mut tracker;
    let controller: &mut dyn Controller = match &run.tracker {
        TrackerChoice::Checkpoint(path) => {
            tracker = Tracker::load(path, &model)?;
            &mut tracker
        }
        TrackerChoice::HoldReference => &mut pd,
        TrackerChoice::Untrained { seed } => {
            // T_0 before its first update. Evaluation acts on the mean, so the initial
            // deviation does not matter.
            let policy = gentrack_policy::ActorCritic::new(
                gentrack_tracking::train::spec_net(),
                &gentrack_policy::candle_device(),
                *seed,
            )?;
            tracker = Tracker::new(
                policy,
                gentrack_tracking::ActorLayout::Lookahead.into(),
                &format!("untrained (seed {seed})"),
                &model,
            );
            &mut tracker
        }
        TrackerChoice::External | TrackerChoice::ExternalFastSac => {
            let (p, label) = external.as_ref().expect("loaded above");
            runner = External::new(p, label, &model);
            &mut runner
        }
    };
    let mut engine = EngineSpec::new(run.engine, SimConfig::default()).build(&model)?;
    let runnable = cases.iter().filter(|c| controller.accepts(c)).count();
    let bar = if run.progress {
        ProgressBar::new(runnable as u64).with_style(
            ProgressStyle::with_template("eval [{bar:40}] {pos}/{len} {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        )
    } else {
        ProgressBar::hidden()
    };
    let report = crate::evaluate(engine.as_mut(), &model, controller, &cases, &mut |r| {
        bar.set_message(r.id.clone());
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    Ok(report)
}

/// Writes `report` into `out`: the recordings, `report.md` and `report.json`, each atomically.
pub fn write_report(report: &Report, out: &Path) -> Result<(), RunError> {
    write_json_and_markdown(out, report, &report.markdown())?;
    report.write_recordings(out)?;
    Ok(())
}

/// `report.json` and `report.md` of an evaluation into `out` (created), each atomically.
pub(crate) fn write_json_and_markdown(
    out: &Path,
    report: &impl serde::Serialize,
    markdown: &str,
) -> Result<(), RunError> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| RunError::Io { path, source }
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    gentrack_records::write_json(&out.join("report.json"), report)?;
    let md = out.join("report.md");
    gentrack_atomic::write_bytes(&md, markdown.as_bytes()).map_err(io(&md))
}
