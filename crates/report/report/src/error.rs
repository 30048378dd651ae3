//! What a report can fail on: a run folder or a file it reads, or one of the libraries it
//! measures and draws with. Each names the file it is about.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: {reason}", path.display())]
    Input { path: PathBuf, reason: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error(transparent)]
    Run(Box<gentrack_eval::run::RunError>),
    #[error(transparent)]
    Eval(Box<gentrack_eval::EvalError>),
    #[error(transparent)]
    Record(Box<gentrack_records::RecordError>),
    #[error(transparent)]
    Config(Box<gentrack_node::ConfigError>),
    #[error(transparent)]
    Plot(Box<gentrack_plot::PlotError>),
    #[error(transparent)]
    Robot(Box<gentrack_robot::RobotError>),
    #[error(transparent)]
    Engine(Box<gentrack_engines::EngineError>),
    #[error(transparent)]
    Flow(Box<gentrack_flow::FlowError>),
    #[error(transparent)]
    Text(Box<gentrack_text::TextError>),
    #[error(transparent)]
    Motion(Box<gentrack_motion::MotionError>),
    #[error(transparent)]
    Split(Box<gentrack_splits::SplitError>),
    #[error(transparent)]
    Library(Box<gentrack_library::LibraryError>),
    #[error(transparent)]
    Gap(Box<gentrack_gap::GapError>),
    #[error(transparent)]
    Asset(Box<gentrack_assets::AssetError>),
}

// Boxed: some of the crates' errors are large, and a report's error path is cold.
macro_rules! boxed_from {
    ($($variant:ident($ty:ty)),* $(,)?) => {
        $(impl From<$ty> for ReportError {
            fn from(e: $ty) -> ReportError {
                ReportError::$variant(Box::new(e))
            }
        })*
    };
}

boxed_from!(
    Run(gentrack_eval::run::RunError),
    Eval(gentrack_eval::EvalError),
    Record(gentrack_records::RecordError),
    Config(gentrack_node::ConfigError),
    Plot(gentrack_plot::PlotError),
    Robot(gentrack_robot::RobotError),
    Engine(gentrack_engines::EngineError),
    Flow(gentrack_flow::FlowError),
    Text(gentrack_text::TextError),
    Motion(gentrack_motion::MotionError),
    Split(gentrack_splits::SplitError),
    Library(gentrack_library::LibraryError),
    Gap(gentrack_gap::GapError),
    Asset(gentrack_assets::AssetError),
);

/// An I/O error's mapping into [`ReportError`], naming the file.
pub(crate) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io {
        path: path.to_owned(),
        source,
    }
}
