use std::path::PathBuf;

/// The coordinator of a service set: starts and supervises the learner and the actors, runs
/// the schedule, and stops the set cleanly on SIGINT or SIGTERM.
#[derive(Debug, clap::Parser)]
#[command(name = "gentrack-coordinator", version)]
pub struct Args {
    /// The set's config file.
    #[arg(long)]
    pub config: PathBuf,
    /// Actors to start (default: the config's `actors.count`, 0 there meaning one per core).
    #[arg(long)]
    pub actors: Option<usize>,
    /// Print the run summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}
