use std::path::PathBuf;

/// The tracker-learner of a service set (the coordinator starts it; see `gentrack launch`).
#[derive(Debug, clap::Parser)]
#[command(name = "gentrack-tracker-learner", version)]
pub struct Args {
    /// The set's config file.
    #[arg(long)]
    pub config: PathBuf,
    /// Always 0 (one tracker-learner a set); accepted so every supervised binary takes the same flags.
    #[arg(long, default_value_t = 0)]
    pub id: u32,
    /// How many times it was restarted (it resumes from the last sealed checkpoint either way).
    #[arg(long, default_value_t = 0)]
    pub incarnation: u32,
}
