use std::path::PathBuf;

/// Forwards a set's services between hosts over zenoh. Without `--connect` it is the hub
/// (started by the coordinator, listening on the config's `bridge.listen`); with it, a spoke
/// beside actors on another host (started by `gentrack join`).
#[derive(Debug, clap::Parser)]
#[command(name = "gentrack-bridge", version)]
pub struct Args {
    /// The set's config file.
    #[arg(long)]
    pub config: PathBuf,
    /// This bridge's id (its node name): 0 for the hub, the host's first actor id for a spoke.
    #[arg(long, default_value_t = 0)]
    pub id: u32,
    /// Restarts so far (the supervisor passes it; a bridge keeps no state between starts).
    #[arg(long, default_value_t = 0)]
    pub incarnation: u32,
    /// Be a spoke connecting to this hub endpoint (`tcp/<host>:<port>`).
    #[arg(long)]
    pub connect: Option<String>,
    /// The set's name at the hub, when this host's set is named differently.
    #[arg(long)]
    pub link_set: Option<String>,
}
