//! `gentrack-bridge`: a thin shell over `gentrack_link::Bridge`.

mod cli;

use clap::Parser;
use gentrack_link::{Bridge, BridgeSpec, Side};

fn run() -> anyhow::Result<()> {
    let args = cli::Args::parse();
    let config = gentrack_node::SetConfig::load(&args.config)?;
    let (side, endpoints) = match (&args.connect, &config.bridge) {
        (Some(hub), _) => (Side::Spoke, vec![hub.clone()]),
        (None, Some(bridge)) => (Side::Hub, vec![bridge.listen.clone()]),
        (None, None) => anyhow::bail!(
            "{}: no `[bridge] listen` to be a hub on, and no --connect to be a spoke",
            args.config.display()
        ),
    };
    let link_set = match &args.link_set {
        Some(name) => gentrack_proto::SetName::new(name)?,
        None => config.set_name(),
    };
    let spec = BridgeSpec {
        side,
        set: config.set_name(),
        link_set,
        id: args.id,
        endpoints,
        checkpoint_dir: config.checkpoint_dir(),
    };
    let stop = gentrack_node::stop_on_signal()?;
    let mut bridge = Bridge::new(&spec)?;
    eprintln!(
        "gentrack-bridge: {side:?} of set `{}` on {:?}",
        config.set.name, spec.endpoints
    );
    let summary = bridge.run(&stop)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gentrack-bridge: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
