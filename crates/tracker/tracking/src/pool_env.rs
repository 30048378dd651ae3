//! The environments a training pool makes: what `gentrack train tracker` and every actor of
//! the service set train on.

use gentrack_engines::{EngineKind, EngineSpec};
use gentrack_robot::{Kinematics, Model};
use gentrack_sim::SimConfig;

use crate::{Pool, Reference, TrackingEnv};

/// Why a pool's environments could not be built.
#[derive(Debug, thiserror::Error)]
pub enum PoolEnvError {
    /// The pool does not match the library (a clip missing or changed).
    #[error(transparent)]
    Split(#[from] gentrack_splits::SplitError),
    #[error(transparent)]
    Library(#[from] gentrack_library::LibraryError),
    #[error(transparent)]
    Engine(#[from] gentrack_engines::EngineError),
    #[error(transparent)]
    Sim(#[from] gentrack_sim::SimError),
    #[error(transparent)]
    Corpus(Box<gentrack_corpus::CorpusError>),
    /// The pool names corpus motions and no corpus was given.
    #[error(
        "{path}: corpus[0]: the pool names corpus motions, and no corpus is loaded (run `gentrack corpus build`)"
    )]
    NoCorpus { path: std::path::PathBuf },
}

/// The tracking environments of a training pool (checked against the library, and its corpus
/// motions against `corpus`, [`gentrack_corpus::Corpus::training_clip`]) on `robots` robots of
/// an engine with `threads` physics threads, and the engine's description.
#[allow(clippy::too_many_arguments)]
pub fn pool_env(
    pool: &gentrack_splits::Split,
    library: &gentrack_library::Library,
    corpus: Option<&gentrack_corpus::Corpus>,
    robots: usize,
    kind: EngineKind,
    threads: usize,
    model: &Model,
    seed: u64,
) -> Result<(TrackingEnv, String), PoolEnvError> {
    pool.verify(library)?;
    let kin = Kinematics::new(model);
    let sim = SimConfig {
        num_envs: robots,
        ..SimConfig::default()
    };
    let control_hz = 1.0 / sim.control_dt();
    let mut references = pool
        .clips
        .iter()
        .map(|c| {
            Ok(Reference::new(
                &c.id,
                &library.load(&c.id)?,
                control_hz,
                &kin,
            ))
        })
        .collect::<Result<Vec<_>, PoolEnvError>>()?;
    let mut weights: Vec<f64> = pool.clips.iter().map(|c| c.weight).collect();
    if !pool.corpus.is_empty() {
        let corpus = corpus.ok_or_else(|| PoolEnvError::NoCorpus {
            path: pool.path.clone(),
        })?;
        for (k, c) in pool.corpus.iter().enumerate() {
            let clip = corpus
                .training_clip(c, &pool.path, &format!("corpus[{k}]"))
                .map_err(|e| PoolEnvError::Corpus(Box::new(e)))?;
            references.push(Reference::new(&c.id, &clip, control_hz, &kin));
            weights.push(c.weight);
        }
    }
    let mut spec = EngineSpec::new(kind, sim);
    spec.rapier.threads = threads.max(1);
    let env = TrackingEnv::new(
        spec.build(model)?,
        model,
        Pool::weighted(references, weights),
        crate::task::RANDOMIZATION,
        seed,
    )?;
    Ok((env, spec.describe()))
}
