//! The processes of the service set as library code: each `services/*` binary parses its
//! arguments and calls one of these, and a test can run them as threads of one process.
//!
//! - [`actor`]: simulated G1s collecting PPO segments with the announced tracker, and running
//!   execution jobs with a named frozen tracker;
//! - [`learner`]: the tracker-learner, PPO on the streamed segments with a bounded, measured
//!   policy lag, publishing sealed checkpoints;
//! - [`generator_learner`]: the loop's generator branch: candidates, FlowGRPO, the generated
//!   pool;
//! - [`coordinator`]: the schedule (tracker training, periodic frozen evaluation), the judge's
//!   version, explicit job assignment, and supervision of the other processes (a dead actor is
//!   cleaned up, restarted and its jobs reassigned), over two parts a test drives alone: a loop
//!   round's steps (`round`) and the execution jobs in flight (`jobs`);
//! - [`join`]: actors on another host joining the set through a spoke bridge;
//! - [`scores`]: a round's execution results as a sealed file (the generator's rewards);
//! - [`monitor`]: attaches to a running set, shows it, detaches without a trace;
//! - [`config`]: the one config file every process reads.
//!
//! Who talks to whom is in `proto/README.md`.

pub mod actor;
pub mod bench;
pub mod config;
pub mod coordinator;
pub mod generator_learner;
mod jobs;
pub mod join;
pub mod learner;
pub mod monitor;
mod node_loop;
mod round;
pub mod scores;
pub mod supervisor;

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
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{0}")]
    Job(String),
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
        }
    }
}

/// A flag that SIGINT or SIGTERM sets: every process of the set stops cleanly on either.
pub fn stop_on_signal() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>, NodeError> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed))
        .map_err(|e| NodeError::Supervision(format!("installing the signal handler: {e}")))?;
    Ok(stop)
}

pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> NodeError + '_ {
    move |source| NodeError::Io {
        path: path.to_owned(),
        source,
    }
}

#[cfg(test)]
mod tests;
