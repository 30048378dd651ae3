//! What every process of the service set shares: the one config file ([`config`]), the error
//! type, the node loop (stop, shutdown, coordinator watch, busy clock, heartbeats:
//! [`node_loop`]), a round's sealed execution results ([`scores`]), the run folder's layout and
//! round boundary ([`run_dir`]), a job's reference on the wire ([`job`]), a PPO segment as a
//! transition batch ([`segment`]) and loading an announced tracker. Each process is its own
//! crate above this one (`gentrack-actor`, `gentrack-tracker-learner`,
//! `gentrack-generator-learner`, `gentrack-coordinator`, `gentrack-monitor`); `gentrack-set` runs
//! them together in one process.
//!
//! Who talks to whom is in `proto/README.md`.

pub mod config;
pub mod job;
pub mod node_loop;
pub mod run_dir;
pub mod scores;
pub mod segment;

use std::time::Duration;

pub use config::{ConfigError, SetConfig};

/// How often every node says it is alive and re-sends its status.
pub fn heartbeat_every() -> Duration {
    Duration::from_millis(250)
}

#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Transport(Box<gentrack_transport::TransportError>),
    #[error(transparent)]
    Checkpoint(Box<gentrack_transport::CheckpointError>),
    #[error(transparent)]
    Proto(Box<gentrack_proto::ProtoError>),
    #[error(transparent)]
    Config(Box<ConfigError>),
    #[error(transparent)]
    Policy(Box<gentrack_policy::PolicyError>),
    #[error(transparent)]
    Split(Box<gentrack_splits::SplitError>),
    #[error(transparent)]
    Library(Box<gentrack_library::LibraryError>),
    #[error(transparent)]
    Engine(Box<gentrack_engines::EngineError>),
    #[error(transparent)]
    Sim(Box<gentrack_sim::SimError>),
    #[error(transparent)]
    Robot(Box<gentrack_robot::RobotError>),
    #[error(transparent)]
    Eval(Box<gentrack_eval::EvalError>),
    #[error(transparent)]
    Record(Box<gentrack_records::RecordError>),
    /// A training pool's corpus motions: the corpus missing, or a motion it does not hold as a
    /// training motion.
    #[error(transparent)]
    Pool(Box<gentrack_tracking::PoolEnvError>),
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{0}")]
    Job(String),
    #[error("transition batch: {0}")]
    Batch(String),
    #[error("{0}")]
    Supervision(String),
}

macro_rules! boxed_from {
    ($($variant:ident($ty:ty)),* $(,)?) => {
        $(impl From<$ty> for NodeError {
            fn from(e: $ty) -> NodeError {
                NodeError::$variant(Box::new(e))
            }
        })*
    };
}

boxed_from!(
    Transport(gentrack_transport::TransportError),
    Checkpoint(gentrack_transport::CheckpointError),
    Proto(gentrack_proto::ProtoError),
    Config(ConfigError),
    Policy(gentrack_policy::PolicyError),
    Split(gentrack_splits::SplitError),
    Library(gentrack_library::LibraryError),
    Engine(gentrack_engines::EngineError),
    Sim(gentrack_sim::SimError),
    Robot(gentrack_robot::RobotError),
    Eval(gentrack_eval::EvalError),
    Record(gentrack_records::RecordError),
);

impl From<gentrack_tracking::PoolEnvError> for NodeError {
    fn from(e: gentrack_tracking::PoolEnvError) -> NodeError {
        use gentrack_tracking::PoolEnvError as P;
        match e {
            P::Split(e) => e.into(),
            P::Library(e) => e.into(),
            P::Engine(e) => e.into(),
            P::Sim(e) => e.into(),
            e @ (P::Corpus(_) | P::NoCorpus { .. }) => NodeError::Pool(Box::new(e)),
        }
    }
}

/// The corpus a split's corpus motions are read from: the set's loop corpus; `None` where the
/// split names none, an error naming the split where it names some and the set has no [loop].
pub fn split_corpus(
    config: &config::SetConfig,
    split: &gentrack_splits::Split,
) -> Result<Option<gentrack_corpus::Corpus>, NodeError> {
    use gentrack_tracking::PoolEnvError as P;
    if split.corpus.is_empty() {
        return Ok(None);
    }
    let l = config.cotrain.as_ref().ok_or_else(|| P::NoCorpus {
        path: split.path.clone(),
    })?;
    Ok(Some(
        gentrack_corpus::Corpus::load(&l.corpus).map_err(|e| P::Corpus(Box::new(e)))?,
    ))
}

/// A flag that SIGINT or SIGTERM sets: every process of the set stops cleanly on either.
pub fn stop_on_signal() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>, NodeError> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed))
        .map_err(|e| NodeError::Supervision(format!("installing the signal handler: {e}")))?;
    Ok(stop)
}

/// An I/O error's mapping into [`NodeError`], naming the file.
pub fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> NodeError + '_ {
    move |source| NodeError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Loads a tracker checkpoint (any layout) after checking the bytes against their
/// announcement.
pub fn load_verified(
    announcement: &gentrack_proto::Checkpoint,
) -> Result<
    (
        gentrack_policy::ActorCritic,
        gentrack_tracking::TrackerLayout,
    ),
    NodeError,
> {
    gentrack_transport::checkpoint::verified_bytes(announcement)?;
    let (ck, layout) =
        gentrack_tracking::load_tracker(std::path::Path::new(announcement.path.as_str()))?;
    Ok((ck.policy, layout))
}
