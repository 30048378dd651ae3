//! What a report can fail on: a run folder or a file it reads, an evaluation (the rollouts and
//! the generators the figures run fail as evaluations do: [`RunError`]), or the records, config,
//! store and pictures it reads and writes. Each names the file it is about.

use std::path::{Path, PathBuf};

use gentrack_eval::run::RunError;

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: {reason}", path.display())]
    Input { path: PathBuf, reason: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Run(Box<RunError>),
    #[error(transparent)]
    Record(Box<gentrack_records::RecordError>),
    #[error(transparent)]
    Config(Box<gentrack_node::ConfigError>),
    #[error(transparent)]
    Checkpoint(Box<gentrack_transport::CheckpointError>),
    #[error(transparent)]
    Plot(Box<gentrack_plot::PlotError>),
    #[error(transparent)]
    Gap(Box<gentrack_gap::GapError>),
    #[error(transparent)]
    Asset(Box<gentrack_assets::AssetError>),
    #[error(transparent)]
    Render(Box<gentrack_render::RenderError>),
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
    Run(RunError),
    Record(gentrack_records::RecordError),
    Config(gentrack_node::ConfigError),
    Checkpoint(gentrack_transport::CheckpointError),
    Plot(gentrack_plot::PlotError),
    Gap(gentrack_gap::GapError),
    Asset(gentrack_assets::AssetError),
    Render(gentrack_render::RenderError),
);

/// An I/O error's mapping into [`ReportError`], naming the file.
pub(crate) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io {
        path: path.to_owned(),
        source,
    }
}
