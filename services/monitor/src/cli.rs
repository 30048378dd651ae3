/// Attach to a running service set, show it, and detach (Ctrl-C, `--seconds`, or when the set
/// shuts down) without disturbing it.
#[derive(Debug, clap::Parser)]
#[command(name = "gentrack-monitor", version)]
pub struct Args {
    #[command(flatten)]
    pub monitor: gentrack_monitor::MonitorArgs,
}
