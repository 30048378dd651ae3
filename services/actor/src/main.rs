//! `gentrack-actor`: a thin shell over `gentrack_actor`.

mod cli;

use clap::Parser;

fn run() -> anyhow::Result<()> {
    let args = cli::Args::parse();
    let config = gentrack_node::SetConfig::load(&args.config)?;
    if let Some(core) = args.pin_core {
        let ids = core_affinity::get_core_ids().unwrap_or_default();
        let Some(id) = ids.get(core % ids.len().max(1)) else {
            anyhow::bail!("--pin-core {core}: this machine reports no cores to pin to");
        };
        anyhow::ensure!(
            core_affinity::set_for_current(*id),
            "--pin-core {core}: pinning failed"
        );
    }
    let stop = gentrack_node::stop_on_signal()?;
    let mut actor = gentrack_actor::Actor::new(&config, args.id, args.incarnation)?;
    let summary = actor.run(&stop)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gentrack-actor: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
