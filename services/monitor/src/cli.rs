/// Attach to a running service set, show it, and detach (Ctrl-C, `--seconds`, or when the set
/// shuts down) without disturbing it.
#[derive(Debug, clap::Parser)]
#[command(name = "gentrack-monitor", version)]
pub struct Args {
    /// The set's name (`set.name` in its config).
    #[arg(long)]
    pub set: String,
    /// One plain log line a second instead of the terminal view.
    #[arg(long)]
    pub log: bool,
    /// Detach after this many seconds.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// This monitor's number (several may attach at once).
    #[arg(long, default_value_t = 0)]
    pub id: u32,
    /// Print nothing while attached, then what was seen as one JSON object.
    #[arg(long)]
    pub json: bool,
}
