use std::path::PathBuf;

/// The generator-learner of a loop set (the coordinator starts it when the config has `[loop]`).
#[derive(Debug, clap::Parser)]
#[command(name = "gentrack-generator-learner", version)]
pub struct Args {
    /// The set's config file (with a `[loop]` section).
    #[arg(long)]
    pub config: PathBuf,
    /// Always 0 (one generator-learner a set); accepted so every supervised binary takes the same flags.
    #[arg(long, default_value_t = 0)]
    pub id: u32,
    /// How many times it was restarted (it resumes from its last finished round either way).
    #[arg(long, default_value_t = 0)]
    pub incarnation: u32,
}
