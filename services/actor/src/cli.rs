use std::path::PathBuf;

/// One rollout actor of a service set (the coordinator starts it; see `gentrack launch`).
#[derive(Debug, clap::Parser)]
#[command(name = "gentrack-actor", version)]
pub struct Args {
    /// The set's config file.
    #[arg(long)]
    pub config: PathBuf,
    /// This actor's number in the set (0-based).
    #[arg(long)]
    pub id: u32,
    /// How many times this actor was restarted (its noise streams differ).
    #[arg(long, default_value_t = 0)]
    pub incarnation: u32,
    /// Pin this process to one core.
    #[arg(long)]
    pub pin_core: Option<usize>,
}
